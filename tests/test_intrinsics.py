"""Intrinsics: camera.yaml's sigma, the ML estimate's check / refinement / covariance, and ``caal intrinsics``."""

from __future__ import annotations

import os
import re
from dataclasses import replace

import numpy as np
import pytest
import yaml

from caal.calibration.intrinsics_refinement import ViewEstimate, consistency, intrinsics_prior
from caal.calibration.ml import board_pose, solve_ml
from caal.cli import main
from caal.config import CalibrationConfig, load_calibration_config
from caal.errors import CaalError
from caal.geometry import rotation_angle_deg
from caal.io.camera_info import camera_info_text, read_camera_info, write_camera_info
from caal.io.target import TargetSpec
from caal.sim.calibration_session import SessionSpec, simulate_calibration_session
from test_ml import CAMERA, T_TRUE, config_known_noise, synthetic_poses


def _with_focal(camera, factor: float, sigma: dict | None = None):
    parameters = camera.parameters
    parameters[:2] *= factor
    return camera.with_parameters(parameters, sigma)


def _poses_seen_by(camera, poses, target):
    """The poses with their board poses re-solved by PnP under ``camera`` (what the pipeline would give)."""
    grid = target.corner_grid_board_m()
    return [replace(p, T_cam_board=board_pose(p.corners_px, grid, camera.camera_matrix, camera.dist_coeffs)) for p in poses]


def test_camera_yaml_sigma_round_trip_and_errors(tmp_path):
    camera = CAMERA.with_parameters(CAMERA.parameters, {"fx": 1.5, "k1": 0.002})
    path = tmp_path / "camera.yaml"
    write_camera_info(path, camera)
    assert read_camera_info(path).intrinsics_sigma == {"fx": 1.5, "k1": 0.002}
    data = yaml.safe_load(camera_info_text(camera))
    data["intrinsics_sigma"] = {"k7": 0.1}
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(CaalError, match="k7.*not a parameter"):
        read_camera_info(path)
    data["intrinsics_sigma"] = {"fx": -1}
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(CaalError, match="fx must be a number >= 0"):
        read_camera_info(path)


def test_default_prior_ties_fx_and_fy_and_a_zero_sigma_holds_a_parameter():
    config = CalibrationConfig()
    prior = intrinsics_prior(CAMERA, config)
    assert prior.names == ("fx", "fy", "cx", "cy", "k1", "k2") and prior.source == "defaults"
    i, j = prior.names.index("fx"), prior.names.index("fy")
    correlation = prior.covariance[i, j] / np.sqrt(prior.covariance[i, i] * prior.covariance[j, j])
    assert correlation > 0.99  # one focal-length error, the aspect known far better
    assert prior.sigma[i] == pytest.approx(0.005 * CAMERA.camera_matrix[0, 0], rel=0.01)
    held = intrinsics_prior(CAMERA.with_parameters(CAMERA.parameters, {"cx": 0.0, "cy": 0.0}), config)
    assert "cx" not in held.names and held.source == "camera.yaml and defaults"


#: a large board 1.5-3 m away: its views fix the focal length by perspective (an A4 board 3-6 m away is
#: nearly an affine view, where only the radar's range ties focal length to depth)
LARGE_BOARD = TargetSpec((9, 6), 0.08, (0.8, 0.56))


def test_refinement_recovers_a_wrong_focal_length_and_the_check_names_it():
    """Noise-free views of the true camera, a camera.yaml 3 % too long (default prior: 0.5 %)."""
    target = LARGE_BOARD
    true_poses = synthetic_poses(target, 0.0, np.random.default_rng(3), count=20, depth_m=(1.5, 3.0))
    wrong = _with_focal(CAMERA, 1.03)
    poses = _poses_seen_by(wrong, true_poses, target)
    results = {}
    for mode in ("off", "on"):
        config = config_known_noise()
        config.intrinsics.refine = mode
        results[mode] = solve_ml(poses, wrong, target, config)
    held, refined = results["off"], results["on"]
    np.testing.assert_array_equal(held.camera.parameters, wrong.parameters)  # held: camera.yaml's values, its sigma inflated
    assert held.camera.intrinsics_sigma["fx"] > 1.5 * intrinsics_prior(wrong, CalibrationConfig()).sigma[0]
    assert abs(refined.camera.camera_matrix[0, 0] / 905.0 - 1) < 0.003  # 3 % -> under 0.3 %
    error = {m: np.linalg.norm(r.T_cam_radar[:3, 3] - T_TRUE[:3, 3]) for m, r in results.items()}
    assert error["off"] > 0.02 and error["on"] < 0.3 * error["off"]
    assert rotation_angle_deg(refined.T_cam_radar[:3, :3], T_TRUE[:3, :3]) < 0.05
    for result in results.values():  # the check fires whether or not the refinement is on
        check = result.extra["intrinsics"]["check"]
        assert check["consistent"] is False and check["chi2"] > check["limit"]
        assert "the session alone says fx -2.9" in check["message"]
        assert check["corrections"]["fx"] == pytest.approx(-0.03 * 905, rel=0.1)


def test_the_focal_length_has_its_own_test_which_a_six_parameter_chi_square_dilutes():
    """Views that say only "the focal length is z sigma longer": the 6-dof chi-square (97.5 % limit 14.4)
    passes z = 2.6, the focal test (limit 2.24 sigma) fails it; z = 2.0 passes both."""
    prior = intrinsics_prior(CAMERA, CalibrationConfig())
    names = list(prior.names)
    f = [names.index("fx"), names.index("fy")]
    for z, consistent in ((2.6, False), (2.0, True), (-2.6, False)):
        # the same covariance as the prior: the combined focal fraction sigma is sqrt(2) x 0.5 %
        fraction = z * np.sqrt(2.0) * 0.005
        values = prior.given.copy()
        values[f] *= 1.0 + fraction
        check = consistency(prior, ViewEstimate(values, prior.covariance.copy(), 1.0), 24, 0.95)
        assert check["chi2"] < check["limit"], z
        assert check["focal"]["z"] == pytest.approx(z, rel=1e-6)
        assert check["consistent"] is consistent, z
        if not consistent:
            assert f"the session alone says fx {100 * fraction:+.2f} %" in check["message"] and "fy" in check["message"]


def test_exact_intrinsics_pass_the_check():
    target = TargetSpec()
    poses = synthetic_poses(target, 0.0, np.random.default_rng(4), count=20)
    solution = solve_ml(poses, CAMERA, target, config_known_noise())
    check = solution.extra["intrinsics"]["check"]
    assert check["consistent"] is True and check["chi2"] < 1e-3 and "message" not in check


def test_held_intrinsics_carry_their_uncertainty_into_the_covariance():
    """A focal length known to 1 % moves the camera along its axis by about 1 % of the boards' depth
    (a depth scale the depth spread cannot tell from a shift); the covariance must say so."""
    target = TargetSpec()
    poses = synthetic_poses(target, 0.0, np.random.default_rng(5), count=20)
    covariance = {}
    for focal in (1e-7, 0.01):
        config = config_known_noise()
        config.intrinsics = replace(config.intrinsics, refine="off", focal_sigma_fraction=focal, principal_point_sigma_px=1e-7, distortion_sigma=1e-9)
        covariance[focal] = solve_ml(poses, CAMERA, target, config).covariance
    added = np.sqrt(covariance[0.01][5, 5] - covariance[1e-7][5, 5])
    mean_depth = np.mean([p.T_cam_board[2, 3] for p in poses])
    assert 0.5 * 0.01 * mean_depth < added < 1.5 * 0.01 * mean_depth


def test_auto_refines_only_a_camera_yaml_the_views_fault():
    target = LARGE_BOARD
    true_poses = synthetic_poses(target, 0.0, np.random.default_rng(6), count=20, depth_m=(1.5, 3.0))
    tight = {name: 1e-4 for name in ("fx", "fy", "cx", "cy")} | {"k1": 1e-7, "k2": 1e-7}
    cases = {"default prior, right": (CAMERA, False), "default prior, 3 % off": (_with_focal(CAMERA, 1.03), True),
             "tight prior, right": (CAMERA.with_parameters(CAMERA.parameters, tight), False),
             "tight prior, 3 % off": (_with_focal(CAMERA, 1.03, tight), True)}
    for name, (camera, expected) in cases.items():
        solution = solve_ml(_poses_seen_by(camera, true_poses, target), camera, target, config_known_noise())
        report = solution.extra["intrinsics"]
        assert report["refined"] is expected, (name, report["why"])
        assert (solution.camera is not camera) is expected
    assert "disagree" in report["why"] and report["prior_inflation"] > 100  # the tight sigma was evidently wrong


def test_a_camera_yaml_that_holds_every_parameter_is_used_as_given():
    target = TargetSpec()
    poses = synthetic_poses(target, 0.0, np.random.default_rng(7), count=12)
    held = CAMERA.with_parameters(CAMERA.parameters, {name: 0.0 for name in ("fx", "fy", "cx", "cy", "k1", "k2")})
    solution = solve_ml(poses, held, target, config_known_noise())
    assert solution.camera is held and "intrinsics" not in solution.extra
    assert rotation_angle_deg(solution.T_cam_radar[:3, :3], T_TRUE[:3, :3]) < 1e-4


def test_refine_off_in_a_yaml_config_and_bad_sigmas(tmp_path):
    config_file = tmp_path / "calib.yaml"
    config_file.write_text("intrinsics:\n  refine: off\n")  # YAML 1.1 reads a bare off as false
    assert load_calibration_config(config_file).intrinsics.refine == "off"
    data = yaml.safe_load(camera_info_text(CAMERA))
    for bad in ([1, 2], {"fx": True}, {"fx": 10**400}, {"fx": 1e300}):
        data["intrinsics_sigma"] = bad
        (tmp_path / "camera.yaml").write_text(yaml.safe_dump(data))
        with pytest.raises(CaalError, match="intrinsics_sigma"):
            read_camera_info(tmp_path / "camera.yaml")


def test_config_refuses_an_unknown_refine_mode():
    with pytest.raises(CaalError, match="intrinsics.refine must be one of auto, on, off"):
        load_calibration_config(None, ["intrinsics.refine=maybe"])


@pytest.fixture(scope="module")
def wrong_camera_session(small_session, tmp_path_factory):
    """The small session's images and radar with a camera.yaml whose focal length is 10 % too long (another lens's)."""
    folder = tmp_path_factory.mktemp("wrong") / "session"
    folder.mkdir()
    for name in os.listdir(small_session):
        if name != "camera.yaml":
            os.symlink(small_session / name, folder / name)
    write_camera_info(folder / "camera.yaml", _with_focal(read_camera_info(small_session / "camera.yaml"), 1.10))
    return folder


def test_calibrate_warns_when_camera_yaml_disagrees_and_writes_the_refined_model(wrong_camera_session, small_session, tmp_path, capsys):
    truth = read_camera_info(small_session / "camera.yaml")
    assert main(["calibrate", str(wrong_camera_session), "--out", str(tmp_path / "held"), "--quiet", "--set", "intrinsics.refine=off"]) == 0
    held_err = capsys.readouterr().err
    assert "camera.yaml disagrees with the 11 poses of this session" in held_err
    said = re.search(r"the session alone says f[xy] ([+-][\d.]+) % \(\+-([\d.]+) %\)", held_err)
    assert said and abs(float(said.group(1)) - 100 * (1 / 1.10 - 1)) < 3 * float(said.group(2))
    assert "intrinsics.refine=on" in held_err
    held = yaml.safe_load((tmp_path / "held" / "extrinsics.yaml").read_text())
    assert held["intrinsics"]["refined"] is False and held["intrinsics"]["check"]["consistent"] is False
    assert main(["calibrate", str(wrong_camera_session), "--out", str(tmp_path / "refined"), "--quiet", "--set", "intrinsics.refine=on"]) == 0
    written = read_camera_info(tmp_path / "refined" / "camera.yaml")
    given_error = 0.10
    refined_error = abs(written.camera_matrix[0, 0] / truth.camera_matrix[0, 0] - 1)
    assert refined_error < 0.5 * given_error
    assert set(written.intrinsics_sigma) >= {"fx", "fy", "cx", "cy", "k1", "k2"}
    T_true = np.array(yaml.safe_load((small_session / "truth.yaml").read_text())["T_cam_radar"])
    translation = {m: np.linalg.norm(np.array(yaml.safe_load((tmp_path / m / "extrinsics.yaml").read_text())["translation_m"]) - T_true[:3, 3])
                   for m in ("held", "refined")}
    assert translation["refined"] < translation["held"]


@pytest.fixture(scope="module")
def near_board_images(tmp_path_factory):
    """A session with the board near and tilted (what a camera calibration wants): its images and truth."""
    path = tmp_path_factory.mktemp("near") / "session"
    spec = SessionSpec(num_poses=12, images_per_pose=1, radar_frames_per_pose=1, range_m=(0.6, 1.1), max_tilt_deg=45.0)
    simulate_calibration_session(path, seed=21, spec=spec, progress=False)
    return path


def test_caal_intrinsics_recovers_the_simulated_camera(near_board_images, tmp_path, capsys):
    out = tmp_path / "cam" / "camera.yaml"
    assert main(["intrinsics", str(near_board_images), "--target", str(near_board_images / "target.yaml"), "--out", str(out), "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "coverage of the image" in printed and (tmp_path / "cam" / "camera_coverage.png").stat().st_size > 1000
    fitted, truth = read_camera_info(out), read_camera_info(near_board_images / "camera.yaml")
    for name, value, true_value in zip(fitted.parameter_names, fitted.parameters, truth.parameters):
        if name in ("fx", "fy", "cx", "cy", "k1"):
            assert abs(value - true_value) < 4 * fitted.intrinsics_sigma[name], name
    assert abs(fitted.camera_matrix[0, 0] / truth.camera_matrix[0, 0] - 1) < 0.005


def test_caal_intrinsics_fisheye_model_and_its_sigma(near_board_images, tmp_path, capsys):
    """The equidistant fit of a mildly distorted lens: its focal length and centre are the pinhole's, within its sigma."""
    out = tmp_path / "camera.yaml"
    assert main(["intrinsics", str(near_board_images), "--target", str(near_board_images / "target.yaml"), "--out", str(out), "--quiet", "--model", "equidistant"]) == 0
    fitted, truth = read_camera_info(out), read_camera_info(near_board_images / "camera.yaml")
    assert fitted.distortion_model == "equidistant" and len(fitted.dist_coeffs) == 4
    for k, name in enumerate(("fx", "fy", "cx", "cy")):
        assert 0 < fitted.intrinsics_sigma[name] < 5  # px: about 1.5 on these 12 views
        assert abs(fitted.parameters[k] - truth.parameters[k]) < 4 * fitted.intrinsics_sigma[name], name


def test_caal_intrinsics_refuses_to_write_into_its_input_and_needs_views(near_board_images, tmp_path, capsys):
    assert main(["intrinsics", str(near_board_images), "--out", str(near_board_images / "camera_new.yaml")]) == 2
    assert "never writes into an input" in capsys.readouterr().err
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["intrinsics", str(empty), "--out", str(tmp_path / "c.yaml")]) == 2
    assert "no .png or .jpg images" in capsys.readouterr().err
    few = tmp_path / "few"
    few.mkdir()
    for image in sorted((near_board_images / "images").iterdir())[:3]:
        os.symlink(image, few / image.name)
    assert main(["intrinsics", str(few), "--target", str(near_board_images / "target.yaml"), "--out", str(tmp_path / "c.yaml"), "--quiet"]) == 2
    assert "at least 4 views are needed" in capsys.readouterr().err
    assert not (tmp_path / "c.yaml").exists()


def _pose_problem(rng, shared_sigma: float, poses: int = 24, rows: int = 10, n: int = 2):
    """A linear problem laid out as the ML one (extrinsic 6, scale 1, intrinsics n): Jacobian, residuals, pose rows."""
    J = rng.normal(size=(poses * rows, 7 + n))
    r = rng.normal(size=poses * rows) + np.repeat(rng.normal(scale=shared_sigma, size=poses), rows)
    return J, r, np.arange(0, poses * rows + 1, rows)


def test_the_noise_covariance_grows_by_what_a_poses_rows_share():
    from caal.calibration.intrinsics_refinement import _consider_covariance

    rng = np.random.default_rng(3)
    for shared_sigma, low, high in ((0.0, 1.0, 1.6), (1.5, 2.0, 40.0)):
        J, r, starts = _pose_problem(rng, shared_sigma)
        held = np.r_[0:7]
        model = np.linalg.inv(J[:, held].T @ J[:, held])[:6, :6]
        covariance, noise, sensitivity = _consider_covariance(J, r, starts, 2, np.eye(2) * 0.5, None)
        ratio = np.diag(noise) / np.diag(model)
        assert np.all(ratio >= 1 - 1e-9) and low <= ratio.mean() <= high, (shared_sigma, ratio)
        # camera.yaml's part is the sensitivity through the prior, whatever the noise part
        np.testing.assert_allclose(covariance - noise, sensitivity @ (np.eye(2) * 0.5) @ sensitivity.T, atol=1e-12)
        np.testing.assert_allclose(sensitivity, (np.linalg.inv(J[:, held].T @ J[:, held]) @ J[:, held].T @ J[:, 7:])[:6])
