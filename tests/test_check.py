"""caal check: a drifted extrinsic is flagged and corrected from drive data alone; a correct one is not."""

import numpy as np
import pytest
import yaml

from caal.cli import main
from caal.geometry import make_transform, matrix_to_rvec, rvec_to_matrix
from caal.sim.labeling_scene import LabelingSceneSpec, simulate_labeling_dataset

DRIFT_RVEC = np.radians([0.6, -1.2, 0.0])  # T_written = drift @ T_true


@pytest.fixture(scope="module")
def drives(tmp_path_factory):
    root = tmp_path_factory.mktemp("drives")
    drifted = make_transform(rvec_to_matrix(DRIFT_RVEC), np.zeros(3))
    simulate_labeling_dataset(root / "drifted", 31, LabelingSceneSpec(num_frames=60, calibration_error=drifted), progress=False)
    simulate_labeling_dataset(root / "correct", 32, LabelingSceneSpec(num_frames=60, calibration_error=np.eye(4)), progress=False)
    return root


def test_a_drift_is_flagged_and_its_correction_restores_the_truth(drives, tmp_path, capsys):
    data = drives / "drifted"
    code = main(["check", str(data), "--masks", str(data / "masks"), "--out", str(tmp_path / "fix"), "--quiet"])
    assert code == 3 and "DRIFT" in capsys.readouterr().out
    check = yaml.safe_load((tmp_path / "fix" / "check.yaml").read_text())
    truth = yaml.safe_load((data / "truth_calibration.json").read_text())
    T_true, T_written = np.array(truth["T_cam_radar_true"]), np.array(truth["T_cam_radar_written"])
    needed = matrix_to_rvec(T_true[:3, :3] @ T_written[:3, :3].T)  # = -DRIFT_RVEC
    error = np.array(check["correction_rvec"]) - needed
    # pitch and yaw move points the most; roll (about the optical axis) is the weak axis
    assert np.degrees(np.abs(error[:2])).max() < 0.3 and np.degrees(np.linalg.norm(error)) < 0.6
    assert error @ np.linalg.solve(np.array(check["correction_covariance"]), error) < 16.3  # chi-square 3 DoF, 99.9 %
    assert check["drift_flagged"] and check["inside_masks_after"] > check["inside_masks_before"]
    corrected = np.array(yaml.safe_load((tmp_path / "fix" / "extrinsics.yaml").read_text())["T_cam_radar"])
    residual = np.degrees(np.linalg.norm(matrix_to_rvec(T_true[:3, :3] @ corrected[:3, :3].T)))
    assert residual < 0.6
    # the corrected calibration, checked again on the same drive, fits
    assert main(["check", str(data), "--masks", str(data / "masks"), "--calibration", str(tmp_path / "fix"), "--quiet"]) == 0


def test_a_correct_extrinsic_is_not_flagged(drives, capsys):
    data = drives / "correct"
    assert main(["check", str(data), "--masks", str(data / "masks"), "--quiet"]) == 0
    assert "no drift detected" in capsys.readouterr().out


def test_too_few_frames_is_one_clear_error(drives, capsys):
    data = drives / "correct"
    assert main(["check", str(data), "--masks", str(data / "masks"), "--frames", "3", "--quiet"]) == 2
    assert "--frames must be at least 10" in capsys.readouterr().err
