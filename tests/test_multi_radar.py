"""A rig with several radars: calibrated jointly against the camera, each radar and the radar-to-radar transforms."""

import numpy as np
import pytest
import yaml

from caal.cli import main
from caal.geometry import invert_transform, matrix_to_rvec, rotation_angle_deg
from caal.io.extrinsics import read_rig_calibration
from caal.io.target import TargetSpec
from caal.sim.calibration_session import SessionSpec, simulate_calibration_session
from caal.sim.rig import CameraSpec

NAMES = ["radar", "radar_2", "radar_3"]


@pytest.fixture(scope="module")
def rig_session(tmp_path_factory):
    """16 poses seen by a front radar and two corner radars (each corner radar sees the poses in its own view)."""
    path = tmp_path_factory.mktemp("rig") / "session"
    spec = SessionSpec(num_poses=16, extra_radars=2, camera=CameraSpec(width_px=960, height_px=540), target=TargetSpec((7, 4), 0.06, (0.6, 0.42)))
    simulate_calibration_session(path, 5, spec, progress=False)
    return path


def test_three_radars_calibrated_jointly(rig_session, tmp_path, capsys):
    out = tmp_path / "rig"
    code = main(["calibrate", str(rig_session), "--radar-dir", "radar", "--radar-dir", "radar_2", "--radar-dir", "radar_3", "--out", str(out), "--quiet"])
    assert code == 0
    truth = {n: np.array(T) for n, T in yaml.safe_load((rig_session / "truth.yaml").read_text())["radars"].items()}
    rig = yaml.safe_load((out / "rig.yaml").read_text())
    assert rig["radars"] == NAMES and np.array(rig["covariance"]).shape == (18, 18)
    for name in NAMES:
        calibration = read_rig_calibration(out / name)  # each radar's folder is a rig calibration of its own
        T = calibration.T_cam_radar
        assert np.allclose(T, rig["T_cam_radar"][name], atol=1e-9)
        assert rotation_angle_deg(truth[name][:3, :3], T[:3, :3]) < 1.0, name
        assert np.linalg.norm(truth[name][:3, 3] - T[:3, 3]) < 0.15, name
        sigma = np.sqrt(np.diag(calibration.covariance))
        assert np.all(sigma > 0) and np.degrees(sigma[:3]).max() < 1.0
        # the error is what the covariance says it may be (chi-square, 6 DoF, 99.9 %: 22.5)
        d = np.concatenate([matrix_to_rvec(truth[name][:3, :3] @ T[:3, :3].T), truth[name][:3, 3] - T[:3, 3]])
        assert d @ np.linalg.solve(calibration.covariance, d) < 22.5, name
    for entry in rig["radar_to_radar"]:
        a, b = entry["reference"], entry["radar"]
        T_ab = np.array(entry["T_reference_radar"])
        # the same as composing the two extrinsics, and close to the truth
        assert np.allclose(T_ab, invert_transform(np.array(rig["T_cam_radar"][a])) @ np.array(rig["T_cam_radar"][b]), atol=1e-9)
        true_ab = invert_transform(truth[a]) @ truth[b]
        assert rotation_angle_deg(true_ab[:3, :3], T_ab[:3, :3]) < 1.5 and np.linalg.norm(true_ab[:3, 3] - T_ab[:3, 3]) < 0.2
        d = np.concatenate([matrix_to_rvec(true_ab[:3, :3] @ T_ab[:3, :3].T), true_ab[:3, 3] - T_ab[:3, 3]])
        assert d @ np.linalg.solve(np.array(entry["covariance"]), d) < 22.5, b
        assert len(entry["sigma_rotation_deg"]) == 3 and min(entry["sigma_translation_m"]) > 0
    printed = capsys.readouterr().out
    assert "T_radar_radar_2" in printed and "T_radar_radar_3" in printed


def test_one_radar_dir_calibrates_that_radar_alone(rig_session, tmp_path):
    assert main(["calibrate", str(rig_session), "--radar-dir", "radar_2", "--out", str(tmp_path / "c"), "--quiet"]) == 0
    truth = np.array(yaml.safe_load((rig_session / "truth.yaml").read_text())["radars"]["radar_2"])
    T = read_rig_calibration(tmp_path / "c").T_cam_radar
    assert rotation_angle_deg(truth[:3, :3], T[:3, :3]) < 1.0 and not (tmp_path / "c" / "rig.yaml").exists()


def test_a_missing_radar_folder_is_one_clear_error(rig_session, tmp_path, capsys):
    code = main(["calibrate", str(rig_session), "--radar-dir", "radar", "--radar-dir", "radar_9", "--out", str(tmp_path / "x"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and "radar_9" in err and "Traceback" not in err
