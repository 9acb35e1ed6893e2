"""``caal check`` on a target recording: the six-dof test of a stored extrinsic against a new calibration."""

import numpy as np
import pytest
import yaml
from scipy.stats import chi2

from caal.calibration.target_check import TargetCheckConfig, compare_extrinsics, difference_covariance, extrinsic_difference
from caal.cli import main
from caal.geometry import make_transform, rvec_to_matrix
from caal.sim.calibration_session import SessionSpec, simulate_calibration_session


def moved(T, delta):
    return make_transform(rvec_to_matrix(delta[:3]) @ T[:3, :3], T[:3, 3] + delta[3:])


def test_the_difference_inverts_the_move_it_measures():
    rng = np.random.default_rng(4)
    for _ in range(200):
        T = make_transform(rvec_to_matrix(rng.normal(size=3)), rng.normal(size=3))
        delta = np.concatenate([rng.normal(scale=0.05, size=3), rng.normal(scale=0.1, size=3)])
        np.testing.assert_allclose(extrinsic_difference(moved(T, delta), T), delta, atol=1e-9)


def test_a_shift_is_judged_by_its_sigma_and_by_its_size():
    T_given = make_transform(np.eye(3), np.array([0.1, -0.2, 0.05]))
    covariance = np.diag([np.radians(0.1) ** 2] * 3 + [0.01**2] * 3)  # 0.1 deg, 1 cm
    shifted = moved(T_given, np.array([0, 0, 0, 0, 0, 0.05]))
    result = compare_extrinsics(T_given, None, shifted, covariance, 12)
    assert result.mahalanobis2 == pytest.approx(25.0)  # (5 cm / 1 cm)^2
    assert result.threshold == pytest.approx(chi2.ppf(0.99, 6))
    assert result.flagged and result.translation_m == pytest.approx(0.05)
    # the stored calibration's own covariance counts too: 5 cm against sqrt(1 + 1) cm is not significant
    assert not compare_extrinsics(T_given, covariance, shifted, covariance, 12).flagged
    # significant but too small to matter: 1 cm measured to 0.1 mm
    tiny = np.diag([np.radians(0.001) ** 2] * 3 + [1e-4**2] * 3)
    small = compare_extrinsics(T_given, None, moved(T_given, np.array([0, 0, 0, 0, 0.01, 0])), tiny, 12)
    assert small.mahalanobis2 > 1000 and not small.flagged
    turned = compare_extrinsics(T_given, None, moved(T_given, np.radians([0, 0.5, 0, 0, 0, 0])), covariance, 12)
    assert turned.flagged and turned.rotation_deg == pytest.approx(0.5)


def _intrinsics_block(given, noise, sensitivity, prior):
    names = ["fx", "fy"]
    return {"refined": False, "given": dict(zip(names, given)), "parameters": names, "covariance": prior.tolist(),
            "extrinsic_covariance_intrinsics_exact": noise.tolist(), "extrinsic_sensitivity": sensitivity.tolist()}


def test_a_shared_camera_yaml_error_is_taken_out_of_the_difference():
    rng = np.random.default_rng(1)
    noise_a, noise_b = np.diag(rng.uniform(1, 2, 6)) * 1e-6, np.diag(rng.uniform(1, 2, 6)) * 1e-6
    S_a, S_b = rng.normal(size=(6, 2)) * 1e-3, rng.normal(size=(6, 2)) * 1e-3
    prior = np.diag([4.0, 4.0])
    full_a, full_b = noise_a + S_a @ prior @ S_a.T, noise_b + S_b @ prior @ S_b.T
    a = _intrinsics_block([900.0, 901.0], noise_a, S_a, prior)
    b = _intrinsics_block([900.0, 901.0], noise_b, S_b, prior)
    covariance, shared = difference_covariance(full_a, full_b, a, b)
    assert shared
    np.testing.assert_allclose(covariance, noise_a + noise_b + (S_b - S_a) @ prior @ (S_b - S_a).T)
    # another camera.yaml, a refined one, or no stored covariance: both covariances in full
    other = _intrinsics_block([905.0, 901.0], noise_a, S_a, prior)
    for given_block, given_cov in ((other, full_a), (a | {"refined": True}, full_a), (None, full_a)):
        covariance, shared = difference_covariance(given_cov, full_b, given_block, b)
        assert not shared
        np.testing.assert_allclose(covariance, full_a + full_b)
    covariance, shared = difference_covariance(None, full_b, a, b)
    assert not shared
    np.testing.assert_allclose(covariance, full_b)


@pytest.fixture(scope="module")
def one_rig_twice(tmp_path_factory):
    """Two recordings of one rig (12 poses of one image each), the earlier one calibrated with caal calibrate."""
    root = tmp_path_factory.mktemp("rig")
    for name, seed in (("earlier", 11), ("later", 12)):
        simulate_calibration_session(root / name, seed, SessionSpec(num_poses=12, images_per_pose=1, rig_seed=5), progress=False)
    assert main(["calibrate", str(root / "earlier"), "--out", str(root / "calibration"), "--quiet"]) == 0
    return root


def test_an_unchanged_rig_passes_and_a_moved_radar_is_caught(one_rig_twice, tmp_path, capsys):
    root = one_rig_twice
    T_true = np.array(yaml.safe_load((root / "later" / "truth.yaml").read_text())["T_cam_radar"])
    assert np.allclose(T_true, yaml.safe_load((root / "earlier" / "truth.yaml").read_text())["T_cam_radar"])
    before = sorted(p.name for p in (root / "calibration").iterdir())
    assert main(["check", str(root / "later"), "--calibration", str(root / "calibration"), "--quiet", "--out", str(tmp_path / "ok")]) == 0
    check = yaml.safe_load((tmp_path / "ok" / "check.yaml").read_text())
    assert check["mode"] == "target" and not check["drift_flagged"] and check["shared_intrinsics"]
    kept = yaml.safe_load((tmp_path / "ok" / "extrinsics.yaml").read_text())
    np.testing.assert_allclose(kept["T_cam_radar"], yaml.safe_load((root / "calibration" / "extrinsics.yaml").read_text())["T_cam_radar"])
    assert kept["checked_by"]["drift_flagged"] is False
    # the radar has since moved 5 cm sideways: the stored calibration describes the old mount
    stored = yaml.safe_load((root / "calibration" / "extrinsics.yaml").read_text())
    old = np.array(stored["T_cam_radar"])
    drifted = tmp_path / "drifted"
    drifted.mkdir()
    stored["T_cam_radar"] = moved(old, np.array([0, 0, 0, 0.05, 0, 0])).tolist()
    for key in ("rotation_rvec", "translation_m", "quaternion_xyzw"):
        stored.pop(key, None)
    (drifted / "extrinsics.yaml").write_text(yaml.safe_dump(stored))
    capsys.readouterr()
    assert main(["check", str(root / "later"), "--calibration", str(drifted), "--quiet", "--out", str(tmp_path / "new")]) == 3
    assert "DRIFT" in capsys.readouterr().out
    written = yaml.safe_load((tmp_path / "new" / "extrinsics.yaml").read_text())
    # the new calibration, not the stored one: the truth within its 3-sigma on every axis
    error = np.array(written["T_cam_radar"])[:3, 3] - T_true[:3, 3]
    assert np.all(np.abs(error) < 3 * np.array(written["sigma_translation_m"]))
    assert "corrected_by" not in written and np.abs(np.array(written["T_cam_radar"]) - stored["T_cam_radar"]).max() > 0.01
    assert (tmp_path / "new" / "report.png").exists()
    assert sorted(p.name for p in (root / "calibration").iterdir()) == before


def test_a_target_check_needs_the_calibration_to_check(one_rig_twice, capsys):
    assert main(["check", str(one_rig_twice / "later"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--calibration" in err


def test_a_target_recording_option_is_refused_with_masks(one_rig_twice, tmp_path, capsys):
    assert main(["check", str(one_rig_twice / "later"), "--masks", str(tmp_path), "--poses", str(tmp_path / "p.csv"), "--quiet"]) == 2
    assert "--poses" in capsys.readouterr().err


def test_the_check_is_sized_by_its_threshold():
    # a difference drawn from the stated covariance exceeds the threshold alpha of the time
    rng = np.random.default_rng(0)
    covariance = np.diag([np.radians(0.2) ** 2] * 3 + [0.03**2] * 3)
    T = make_transform(np.eye(3), np.zeros(3))
    draws = rng.multivariate_normal(np.zeros(6), covariance, size=4000)
    config = TargetCheckConfig(alpha=0.05, min_drift_deg=0.0, min_shift_m=0.0)
    rate = np.mean([compare_extrinsics(T, None, moved(T, d), covariance, 12, config).flagged for d in draws])
    assert 0.04 < rate < 0.06
