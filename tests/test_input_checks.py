"""Inputs that cannot be right are refused or flagged, in words a user can act on (issue: never accept a transform or
threshold that cannot be right); messages say things once and never print NaN as a figure."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import cv2
import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from caal.cli import main
from caal.cli.ablate import ablation_table
from caal.cli.common import percent
from caal.errors import CaalError
from caal.geometry import invert_transform, make_transform, rigid_transform_problem
from caal.sim.labeling_scene import LabelingSceneSpec, simulate_labeling_dataset


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    path = tmp_path_factory.mktemp("checks") / "data"
    simulate_labeling_dataset(path, seed=5, spec=LabelingSceneSpec(num_frames=6), progress=False)
    return path


def _rig(folder, T):
    folder.mkdir()
    (folder / "extrinsics.yaml").write_text(yaml.safe_dump({"T_cam_radar": np.asarray(T).tolist()}))
    return folder


def test_random_rigid_transforms_pass_and_broken_ones_say_why():
    rng = np.random.default_rng(0)
    for rotation in Rotation.random(200, random_state=1):
        T = make_transform(rotation.as_matrix(), rng.normal(size=3))
        assert rigid_transform_problem(T) is None
        assert rigid_transform_problem(invert_transform(T)) is None
        assert rigid_transform_problem(np.round(T, 4)) is None  # a matrix written to 4 decimals is still a rotation
        scaled = T.copy()
        scaled[:3, :3] *= 1.5
        assert "not a rotation" in rigid_transform_problem(scaled) and "1.5 1.5 1.5" in rigid_transform_problem(scaled)
        flipped = T.copy()
        flipped[:3, 0] *= -1
        assert "reflection" in rigid_transform_problem(flipped)
    bad_row = np.eye(4)
    bad_row[3] = [0, 0, 1, 1]
    assert "last row" in rigid_transform_problem(bad_row)
    assert "NaN" in rigid_transform_problem(np.full((4, 4), np.nan))


def test_a_scaled_rotation_is_refused_when_labeling(dataset, tmp_path, capsys):
    T = np.array(json.loads((dataset / "truth_calibration.json").read_text())["T_cam_radar_true"])
    T[:3, :3] *= 1.5
    code = main(["label", str(dataset), "--masks", str(dataset / "masks"), "--calibration", str(_rig(tmp_path / "rig", T)),
                 "--out", str(tmp_path / "labels"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and "T_cam_radar is not a rigid transform" in err and not (tmp_path / "labels").exists()


def test_an_inverted_calibration_is_flagged_and_its_inverse_named(dataset, tmp_path, capsys):
    T = np.array(json.loads((dataset / "truth_calibration.json").read_text())["T_cam_radar_true"])
    args = ["label", str(dataset), "--masks", str(dataset / "masks"), "--quiet"]
    assert main(args + ["--calibration", str(_rig(tmp_path / "right", T)), "--out", str(tmp_path / "l1")]) == 0
    assert "caal: warning" not in capsys.readouterr().err  # the right calibration: no warning
    assert main(args + ["--calibration", str(_rig(tmp_path / "inverse", invert_transform(T))), "--out", str(tmp_path / "l2")]) == 0
    warning = [line for line in capsys.readouterr().err.splitlines() if line.startswith("caal: warning")]
    assert len(warning) == 1 and "only 0.0 % of the radar points" in warning[0] and "its inverse puts" in warning[0], warning


def test_stale_translation_beside_an_edited_transform_is_refused(dataset, tmp_path, capsys):
    T = np.array(json.loads((dataset / "truth_calibration.json").read_text())["T_cam_radar_true"])
    rig = _rig(tmp_path / "rig", T)
    (rig / "extrinsics.yaml").write_text(yaml.safe_dump({"T_cam_radar": T.tolist(), "translation_m": (T[:3, 3] + [1, 0, 0]).tolist()}))
    assert main(["label", str(dataset), "--masks", str(dataset / "masks"), "--calibration", str(rig), "--out", str(tmp_path / "l"), "--quiet"]) == 2
    assert "translation_m" in capsys.readouterr().err


def test_radar_angles_in_degrees_are_named(tmp_path):
    from caal.io.radar_csv import read_radar_csv

    path = tmp_path / "1000.csv"
    path.write_text("range_m,azimuth_rad,elevation_rad,velocity_mps,rcs_dbsm\n5.0,30.0,2.0,0,10\n6.0,-45.0,1.0,0,12\n")
    with pytest.raises(CaalError, match="azimuth values reach 45, more than 2 pi radians can be: they look like degrees"):
        read_radar_csv(path)
    path.write_text("range_m,azimuth_rad,elevation_rad,velocity_mps,rcs_dbsm\n5.0,0.3,2.0,0,10\n")
    with pytest.raises(CaalError, match="elevation values reach 2"):
        read_radar_csv(path)
    path.write_text("x_m,y_m,z_m,velocity_mps,rcs_dbsm\n5000.0,100.0,300.0,0,10\n")
    with pytest.raises(CaalError, match="millimetres"):
        read_radar_csv(path)


def test_a_spreadsheets_csv_and_hidden_files_are_read(tmp_path):
    from caal.io.radar_csv import read_radar_csv
    from caal.sources.folder import stamped_files

    path = tmp_path / "1000.csv"
    path.write_bytes(b"\xef\xbb\xbfx_m,y_m,z_m,velocity_mps,rcs_dbsm\r\n5.0,1.0,0.5,0,10\r\n")
    scan = read_radar_csv(path)
    np.testing.assert_allclose(scan.xyz_radar_m, [[5.0, 1.0, 0.5]])
    (tmp_path / "._1000.csv").write_bytes(b"\x00\x05macOS")
    assert list(stamped_files(tmp_path, (".csv",))) == [1000]


def test_a_transposed_camera_matrix_is_refused(tmp_path):
    from caal.io.camera_info import read_camera_info

    path = tmp_path / "camera.yaml"
    K = [[900, 0, 960], [0, 900, 540], [0, 0, 1]]
    base = {"image_width": 1920, "image_height": 1080, "distortion_model": "plumb_bob", "distortion_coefficients": {"rows": 1, "cols": 5, "data": [0] * 5}}
    path.write_text(yaml.safe_dump(base | {"camera_matrix": {"rows": 3, "cols": 3, "data": np.array(K).T.ravel().tolist()}}))
    with pytest.raises(CaalError, match="written column by column"):
        read_camera_info(path)
    path.write_text(yaml.safe_dump(base | {"camera_matrix": {"rows": 3, "cols": 3, "data": np.array(K).ravel().tolist()}}))
    assert read_camera_info(path).camera_matrix[0, 2] == 960


def test_overlapping_pose_windows_are_refused(tmp_path):
    from caal.io.poses import read_pose_windows

    path = tmp_path / "poses.csv"
    path.write_text("pose_id,start_ns,end_ns\n0,0,100\n1,50,200\n")
    with pytest.raises(CaalError, match="overlaps pose 0"):
        read_pose_windows(path)
    path.write_text("pose_id,start_ns,end_ns\n0,0,100\n0,150,200\n")
    with pytest.raises(CaalError, match="listed twice"):
        read_pose_windows(path)


def test_a_board_in_other_units_is_refused(tmp_path):
    from caal.io.target import read_target

    path = tmp_path / "target.yaml"
    path.write_text("pattern: checkerboard\ninner_corners: [7, 4]\nsquare_size_m: 30\nboard_size_m: [297, 210]\n")
    with pytest.raises(CaalError, match="millimetres"):
        read_target(path)


def test_a_wrong_square_size_is_named_with_the_size_the_radar_implies(small_session, tmp_path, capsys):
    """The simulator prints 30 mm squares; target.yaml says 36 mm: the warning gives ~30 mm from the radar."""
    session = tmp_path / "session"
    shutil.copytree(small_session, session)
    target = yaml.safe_load((session / "target.yaml").read_text())
    target["square_size_m"] = 0.036
    (session / "target.yaml").write_text(yaml.safe_dump(target))
    code = main(["calibrate", str(session), "--out", str(tmp_path / "c"), "--quiet"])
    err = capsys.readouterr().err
    assert code in (2, 3), err
    line = next(line for line in err.splitlines() if "square_size_m" in line)
    implied = float(line.split("the printed squares would be ")[1].split(" mm")[0])
    assert abs(implied - 30.0) < 1.0, line
    assert "36.0 mm" in line


def test_the_right_square_size_is_not_flagged(small_session, tmp_path, capsys):
    from caal.calibration.pipeline import read_session
    from caal.calibration.quality import board_scale, scale_reason
    from caal.calibration.methods import CALIBRATION_METHODS
    from caal.calibration.pipeline import extract_features
    from caal.config import CalibrationConfig

    config = CalibrationConfig()
    session = read_session(small_session, config)
    observations = extract_features(CALIBRATION_METHODS.get("ml")(), session, config, dict.fromkeys(("decode", "corners", "radar", "read", "windows", "solve", "time_offset"), 0.0), False)
    ratio, spread, count = board_scale(observations, session.target, session.camera)
    assert abs(ratio - 1) < 0.02 and count >= 8, (ratio, spread, count)
    assert scale_reason(observations, session.target, session.camera) is None


def test_thresholds_outside_their_range_are_refused(capsys):
    for argv, needle in ((["segment", "x", "--model", "m", "--out", "o", "--threshold", "2"], "--threshold: must be a number from 0 to 1"),
                         (["simulate", "labeling", "--out", "o", "--seed", "-1"], "--seed: must be a whole number >= 0"),
                         (["demo", "o", "--hold-s", "inf"], "--hold-s: must be a number from 0.05 to 60 s"),
                         (["evaluate", "x", "--pred", "p", "--box-margin-m", "nan"], "--box-margin-m")):
        with pytest.raises(SystemExit) as stop:
            main(argv)
        assert stop.value.code == 2 and needle in capsys.readouterr().err


def test_no_nan_is_printed_as_a_figure():
    empty = {"PA": float("nan"), "mIoU": float("nan"), "precision": float("nan"), "recall": float("nan")}
    scores = {"PA": 0.9, "mIoU": 0.5, "precision": 0.75, "recall": 0.6}
    assert percent(empty, "mIoU") == "no instance to score" and percent(scores, "mIoU") == "50.00"
    assert percent(scores, "PA", delta_from={"PA": 0.8}) == "90.00 (+10.00)"
    table = ablation_table({"A0": scores, "full": empty}, "paper")
    assert "nan" not in table.lower() and "no instance to score" in table and "| 90.00 | 50.00 | 75.00 | 60.00 |" in table


def test_a_corrupt_jpeg_is_skipped_and_listed_not_printed_raw(small_session, tmp_path):
    """A JPEG libjpeg decodes only with complaints is an unreadable image: skipped, listed in caal's words."""
    session = tmp_path / "session"
    shutil.copytree(small_session, session)
    image = sorted((session / "images").glob("*.jpg"))[0]
    data = bytearray(image.read_bytes())
    data[len(data) // 2 : len(data) // 2 + 2000] = np.random.default_rng(0).integers(0, 255, 2000, dtype=np.uint8).tobytes()
    image.write_bytes(bytes(data))
    assert cv2.imdecode(np.frombuffer(bytes(data), np.uint8), cv2.IMREAD_GRAYSCALE) is not None  # OpenCV alone decodes it
    run = subprocess.run([sys.executable, "-m", "caal", "calibrate", str(session), "--out", str(tmp_path / "c"), "--quiet"],
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr
    raw = [line for line in run.stderr.splitlines() if line.startswith("Corrupt JPEG") or line.startswith("Premature end")]
    assert not raw, run.stderr
    assert f"skipped image {image}: corrupt JPEG (libjpeg: " in run.stderr and "1 images could not be decoded" in run.stderr


def test_one_reason_of_many_frames_is_said_once(dataset, tmp_path, capsys):
    (tmp_path / "no_masks").mkdir()
    assert main(["label", str(dataset), "--masks", str(tmp_path / "no_masks"), "--out", str(tmp_path / "out"), "--quiet"]) == 2
    lines = capsys.readouterr().err.splitlines()
    skipped = [line for line in lines if line.lstrip().startswith("skipped")]
    assert len(skipped) == 1 and skipped[0].startswith("  skipped 6 frames (00000, 00001, 00002, ...): ") and "<frame>.json" in skipped[0], lines


def test_interrupting_says_whether_a_rerun_resumes(monkeypatch, capsys):
    import caal.cli

    def interrupted(args):
        raise KeyboardInterrupt

    parser = caal.cli.build_parser()
    monkeypatch.setattr(caal.cli, "build_parser", lambda command=None: parser)
    for command in ("label", "calibrate"):
        parser._subparsers._group_actions[0].choices[command].set_defaults(func=interrupted)
    assert main(["label", "d", "--masks", "m", "--out", "o"]) == 130
    assert "rerun the same command to resume" in capsys.readouterr().err
    assert main(["calibrate", "s", "--out", "o"]) == 130
    assert "no file was left half-written" in capsys.readouterr().err


def test_a_truncated_bag_is_said_to_be_truncated(tmp_path, capsys):
    assert main(["simulate", "labeling", "--bag", str(tmp_path / "d.mcap"), "--out", str(tmp_path / "d"), "--frames", "3", "--quiet"]) == 0
    data = (tmp_path / "d.mcap").read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[: len(data) // 2])
    code = main(["label", str(tmp_path / "cut.mcap"), "--image-topic", "/camera/image_raw", "--radar-topic", "/radar/points",
                 "--calibration", str(tmp_path / "d" / "calibration"), "--masks", str(tmp_path / "d" / "masks"), "--out", str(tmp_path / "l")])
    err = capsys.readouterr().err
    assert code == 2 and "the bag is truncated or damaged" in err and "mcap recover" in err
