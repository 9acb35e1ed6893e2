"""ChArUco targets: printed, simulated, found when part of the board is hidden, and calibrated from."""

import re

import cv2
import numpy as np
import pytest
import yaml

from caal.calibration import FeatureNotFound
from caal.calibration.camera_features import detect_charuco
from caal.calibration.pipeline import calibrate_session, read_session
from caal.cli import main
from caal.geometry import project_points, rotation_angle_deg, transform_points
from caal.io.target import TargetSpec, read_target
from caal.sim.calibration_session import SessionSpec, simulate_calibration_session

A1_CHARUCO = TargetSpec((7, 4), 0.1, (0.841, 0.594), pattern="charuco", marker_size_m=0.075, dictionary="DICT_4X4_50")


@pytest.fixture(scope="module")
def charuco_session(tmp_path_factory):
    path = tmp_path_factory.mktemp("charuco") / "session"
    simulate_calibration_session(path, 4, SessionSpec(num_poses=12, images_per_pose=1, target=A1_CHARUCO, range_m=(3.2, 5.5)), progress=False)
    return path


def _truth_corners(session, path, pose_index, ids):
    truth = yaml.safe_load((path / "truth.yaml").read_text())
    T_cam_board = np.array(truth["poses"][pose_index]["T_cam_board"])
    grid = session.target.corner_grid_board_m()
    camera = session.camera
    corners = project_points(transform_points(T_cam_board, grid[ids]), camera.camera_matrix, camera.dist_coeffs)
    centre = project_points(T_cam_board[:3, 3][None], camera.camera_matrix, camera.dist_coeffs)[0]
    return corners, centre


def test_charuco_corners_match_the_rendered_truth_and_survive_a_hidden_half(charuco_session):
    session = read_session(charuco_session)
    full = None
    for k, pose in enumerate(session.poses):
        gray = pose.images[0].gray()
        try:
            detection = detect_charuco(gray, session.target)
        except FeatureNotFound:
            continue
        corners, _ = _truth_corners(session, charuco_session, k, detection.corner_ids)
        assert np.sqrt(np.mean(np.sum((detection.corners_px - corners) ** 2, axis=1))) < 0.8
        if full is None and len(detection.corner_ids) == 28:
            full = (k, gray)
    assert full is not None, "no pose showed the whole board"
    k, gray = full
    corners, centre = _truth_corners(session, charuco_session, k, np.arange(28))
    hidden = gray.copy()
    left = corners[:, 0].min() + 0.45 * np.ptp(corners[:, 0])  # a person standing in front of the left half
    cv2.rectangle(hidden, (0, 0), (int(left), hidden.shape[0]), 90, -1)
    partial = detect_charuco(hidden, session.target)
    assert 6 <= len(partial.corner_ids) < 28
    seen, _ = _truth_corners(session, charuco_session, k, partial.corner_ids)
    assert np.abs(partial.corners_px - seen).max() < 1.5
    assert np.linalg.norm(partial.center_px - centre) < 3.0  # the hidden centre, from the corners seen


def test_calibrate_from_a_charuco_session(charuco_session):
    result = calibrate_session(charuco_session, progress=False)
    truth = np.array(yaml.safe_load((charuco_session / "truth.yaml").read_text())["T_cam_radar"])
    assert len(result.used) >= 7
    assert rotation_angle_deg(truth[:3, :3], result.T_cam_radar[:3, :3]) < 1.5
    assert np.linalg.norm(truth[:3, 3] - result.T_cam_radar[:3, 3]) < 0.1


def test_caal_target_writes_a_charuco_board_and_its_yaml(tmp_path, capsys):
    pdf, description = tmp_path / "a2.pdf", tmp_path / "a2.yaml"
    assert main(["target", "--out", str(pdf), "--paper", "A2", "--pattern", "charuco", "--yaml", str(description)]) == 0
    target = read_target(description)
    assert pdf.read_bytes().startswith(b"%PDF") and target.is_charuco and target.board_size_m == (0.594, 0.42)
    cols, rows = target.inner_corners
    assert (cols + 1) * target.square_size_m <= 0.594 - 0.01 and 0 < target.marker_size_m < target.square_size_m
    # the markers are embedded as drawn, 10 px per mm of the pattern, not resampled to the figure's dpi
    widths = [int(w) for w in re.findall(rb"/Width (\d+)", pdf.read_bytes())]
    assert widths == [round((cols + 1) * target.square_size_m * 10000)]
    assert main(["target", "--out", str(tmp_path / "x.pdf"), "--pattern", "charuco", "--marker-size-m", "0.05"]) == 2  # larger than a 30 mm square
    assert "--marker-size-m must be positive and smaller" in capsys.readouterr().err
    assert main(["target", "--out", str(tmp_path / "y.pdf"), "--pattern", "charuco", "--dictionary", "DICT_FOO"]) == 2
    assert main(["target", "--out", str(tmp_path / "z.pdf"), "--paper", "A2", "--pattern", "charuco", "--inner-corners", "11", "8"]) == 2
    err = capsys.readouterr().err
    assert "not an OpenCV ArUco dictionary" in err and "needs 54 markers; DICT_4X4_50 has 50" in err and "Traceback" not in err
