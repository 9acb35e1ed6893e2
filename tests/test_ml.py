"""The maximum-likelihood calibration (method "ml"): exact recovery, apex offset, outliers, uncertainty."""

import shutil
from dataclasses import replace

import numpy as np
import pytest
import yaml

from caal.calibration.ml import FusedPose, estimate_noise, kabsch, leave_one_out_px, observability, reassociate_frames, solve_ml
from caal.calibration.pipeline import calibrate_session
from caal.config import CalibrationConfig
from caal.errors import CaalError
from caal.geometry import cartesian_to_spherical, make_transform, project_points, rotation_angle_deg, rvec_to_matrix, transform_points
from caal.model import CameraModel
from caal.io.target import TargetSpec
from caal.sim.calibration_session import read_truth
from caal.sim.rig import R_CAM_RADAR_NOMINAL

CAMERA = CameraModel(np.array([[905.0, 0, 958], [0, 905.0, 541], [0, 0, 1]]), np.array([-0.12, 0.03, 3e-4, -2e-4, 0.0]), 1920, 1080)
T_TRUE = make_transform(rvec_to_matrix(np.radians([1.0, -2.0, 0.5])) @ R_CAM_RADAR_NOMINAL, [0.1, 0.15, -0.05])


def synthetic_poses(target: TargetSpec, apex_offset_m: float, rng, count=16, frames=3, depth_m=(3.2, 5.5)):
    """Noise-free fused poses: boards tilted up to 30 deg ``depth_m`` away, the apex ``apex_offset_m`` behind the print."""
    grid = target.corner_grid_board_m()
    poses = []
    for _ in range(count):
        centre = np.array([rng.uniform(-1.2, 1.2), rng.uniform(-0.5, 0.4), rng.uniform(*depth_m)])
        R = rvec_to_matrix(np.radians(rng.uniform(-30, 30, 3)))
        T_cam_board = make_transform(R, centre)
        corners = project_points(grid, CAMERA.camera_matrix, CAMERA.dist_coeffs, T_cam_board)
        apex_cam = transform_points(T_cam_board, np.array([[0, 0, apex_offset_m]]))[0]
        spherical = cartesian_to_spherical(transform_points(np.linalg.inv(T_TRUE), apex_cam[None]))[0]
        poses.append(FusedPose(corners, 2, spherical, np.repeat(spherical[None], frames, axis=0), T_cam_board))
    return poses


def config_known_noise():
    config = CalibrationConfig()
    config.noise.estimate_from_data = False
    config.noise.corner_sigma_px = 0.1
    return config


def test_kabsch_exact():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(10, 3))
    b = transform_points(T_TRUE, a)
    np.testing.assert_allclose(kabsch(a, b), T_TRUE, atol=1e-12)


def test_kabsch_fits_each_of_many_stacked_point_sets_exactly():
    rng = np.random.default_rng(3)
    truths = np.stack([make_transform(rvec_to_matrix(rng.normal(size=3)), rng.normal(size=3)) for _ in range(200)])
    points = rng.normal(size=(200, 3, 3))  # 3 points each, as a RANSAC sample
    moved = np.einsum("sij,snj->sni", truths[:, :3, :3], points) + truths[:, None, :3, 3]
    np.testing.assert_allclose(kabsch(points, moved), truths, atol=1e-9)
    # a mirrored set has no rotation that fits it: the fit stays a rotation (det +1), never a reflection
    mirrored = moved * np.array([1.0, 1.0, -1.0])
    assert np.allclose(np.linalg.det(kabsch(points, mirrored)[:, :3, :3]), 1.0)


def test_leave_one_out_error_is_the_held_out_pose_seen_through_the_other_poses_fit():
    rng = np.random.default_rng(4)
    target = TargetSpec(reflector_offset_m=0.05)
    poses = synthetic_poses(target, 0.05, rng)
    # pose 3's radar reads 0.3 deg too far left in every frame: the fit without it is the truth
    shifted = poses[3].radar_spherical + [0.0, np.radians(0.3), 0.0]
    poses[3] = FusedPose(poses[3].corners_px, 2, shifted, np.repeat(shifted[None], 3, axis=0), poses[3].T_cam_board)
    solution = solve_ml(poses, CAMERA, target, config_known_noise())
    assert solution.inliers.all()
    # the board poses are held fixed in the refits: the true ones make the fit without pose 3 the truth
    solution = replace(solution, T_cam_board=[p.T_cam_board for p in poses])
    loo = leave_one_out_px(solution.poses, solution, CAMERA, target)
    # by hand: the shifted radar point through the true extrinsic against the board's apex, in pixels
    point_radar = np.array([shifted[0] * np.cos(shifted[2]) * np.cos(shifted[1]), shifted[0] * np.cos(shifted[2]) * np.sin(shifted[1]), shifted[0] * np.sin(shifted[2])])
    apex_cam = transform_points(poses[3].T_cam_board, np.array([[0, 0, 0.05]]))
    expected = np.linalg.norm(project_points(transform_points(T_TRUE, point_radar[None]), CAMERA.camera_matrix, CAMERA.dist_coeffs)
                              - project_points(apex_cam, CAMERA.camera_matrix, CAMERA.dist_coeffs))
    assert expected > 3.0
    assert abs(loo[3] - expected) < 1e-3
    # every other pose's refit keeps the shifted pose, so its error is that pose's pull, far below pose 3's own
    assert np.all(loo[np.arange(len(poses)) != 3] < expected / 3)


def test_leave_one_out_jacobian_matches_central_differences():
    from caal.calibration.ml import _spherical_jacobian, spherical_difference

    rng = np.random.default_rng(5)
    for _ in range(20):
        R0 = rvec_to_matrix(rng.normal(size=3))
        apex = rng.normal(size=(6, 3)) + [0.0, 0.0, 4.0]
        sigma = rng.uniform(0.01, 0.1, (6, 3))
        x = np.concatenate([rng.normal(size=3) * 0.2, rng.normal(size=3) * 0.3])

        def whitened(x):
            return (spherical_difference(cartesian_to_spherical((apex - x[3:]) @ (rvec_to_matrix(x[:3]) @ R0)), np.zeros((6, 3))) / sigma).ravel()

        step = 1e-6
        numeric = np.stack([(whitened(x + step * e) - whitened(x - step * e)) / (2 * step) for e in np.eye(6)], axis=1)
        np.testing.assert_allclose(_spherical_jacobian(x, R0, apex, sigma), numeric, rtol=1e-5, atol=1e-5 * np.abs(numeric).max())


def test_exact_recovery_with_apex_offset():
    rng = np.random.default_rng(1)
    target = TargetSpec(reflector_offset_m=0.05)
    solution = solve_ml(synthetic_poses(target, 0.05, rng), CAMERA, target, config_known_noise())
    assert rotation_angle_deg(solution.T_cam_radar[:3, :3], T_TRUE[:3, :3]) < 1e-5
    np.testing.assert_allclose(solution.T_cam_radar[:3, 3], T_TRUE[:3, 3], atol=1e-6)
    assert solution.inliers.all()
    assert abs(solution.extra["board_scale"] - 1.0) < 1e-6


def test_a_joint_fit_that_does_not_converge_falls_back_to_scipys_solver(monkeypatch):
    import caal.calibration.lm as lm

    calls = []

    def stalls(fun, jac, x0, **kwargs):  # as if every fit stalled at its start
        calls.append(len(x0))
        return lm.LMResult(np.array(x0, dtype=float), fun(x0), 0.0, 1, 0, False)

    rng = np.random.default_rng(1)
    target = TargetSpec(reflector_offset_m=0.05)
    poses = noisy_frames(synthetic_poses(target, 0.05, rng), rng)  # noisy radar: the Kabsch start is not the minimum
    expected = solve_ml(poses, CAMERA, target, config_known_noise())
    monkeypatch.setattr(lm, "robust_lm", stalls)
    solution = solve_ml(poses, CAMERA, target, config_known_noise())
    assert len(calls) == 3  # the first fit and the two after re-association
    assert rotation_angle_deg(solution.T_cam_radar[:3, :3], expected.T_cam_radar[:3, :3]) < 1e-5
    np.testing.assert_allclose(solution.T_cam_radar[:3, 3], expected.T_cam_radar[:3, 3], atol=1e-6)


def test_ignoring_the_offset_biases_the_result():
    rng = np.random.default_rng(1)
    poses = synthetic_poses(TargetSpec(reflector_offset_m=0.05), 0.05, rng)
    wrong = solve_ml(poses, CAMERA, TargetSpec(reflector_offset_m=0.0), config_known_noise())
    assert np.linalg.norm(wrong.T_cam_radar[:3, 3] - T_TRUE[:3, 3]) > 0.01  # the 5 cm lever arm shows up


def test_outlier_pose_is_flagged_not_used():
    rng = np.random.default_rng(2)
    target = TargetSpec()
    poses = synthetic_poses(target, 0.0, rng)
    # the radar locked onto a parked car 4 m away in every frame of pose 5
    car = cartesian_to_spherical(np.array([[8.0, -4.0, -0.2]]))[0]
    poses[5] = FusedPose(poses[5].corners_px, 2, car, np.repeat(car[None], 3, axis=0), poses[5].T_cam_board)
    solution = solve_ml(poses, CAMERA, target, config_known_noise())
    assert not solution.inliers[5] and solution.inliers.sum() == len(poses) - 1
    assert rotation_angle_deg(solution.T_cam_radar[:3, :3], T_TRUE[:3, :3]) < 1e-4


SIGMA_TRUE = np.array([0.04, np.radians(0.15), np.radians(0.3)])


def noisy_frames(poses, rng, frames=3, swap_probability=0.1):
    """Poses whose radar frames carry Gaussian noise SIGMA_TRUE and, in ``swap_probability`` of frames, a
    sidelobe peak 3-7 sigma off in azimuth or elevation (the simulator's heavy tail)."""
    out = []
    for pose in poses:
        truth = pose.radar_spherical
        measured = truth + rng.normal(size=(frames, 3)) * SIGMA_TRUE
        for f in range(frames):
            if rng.uniform() < swap_probability:
                axis = 1 + int(rng.integers(2))
                measured[f, axis] += rng.choice([-1, 1]) * rng.uniform(3, 7) * SIGMA_TRUE[axis]
        out.append(FusedPose(pose.corners_px, pose.images, measured.mean(axis=0), measured, pose.T_cam_board))
    return out


def test_noise_estimate_resists_sidelobe_frames_and_mixed_clusters():
    rng = np.random.default_rng(7)
    poses = noisy_frames(synthetic_poses(TargetSpec(), 0.0, rng, count=200), rng)
    # one pose mixes a frame of a car 3 m away with two frames of the reflector
    frames = poses[0].radar_frames_spherical.copy()
    frames[0] = cartesian_to_spherical(np.array([[8.0, -3.0, 0.0]]))[0]
    poses[0] = FusedPose(poses[0].corners_px, 2, frames.mean(axis=0), frames, poses[0].T_cam_board)
    sigma, source = estimate_noise(poses, CalibrationConfig())
    assert "estimated" in source
    np.testing.assert_allclose(sigma, SIGMA_TRUE, rtol=0.15)  # ~600 frame pairs: a few % sampling noise
    # the plain scatter (what a non-robust estimate sees) is dominated by the one mixed pose
    plain = np.sqrt(np.mean(np.concatenate([((p.radar_frames_spherical - p.radar_frames_spherical.mean(0)) ** 2) * 1.5 for p in poses]), axis=0))
    assert np.all(plain[:2] > 3 * SIGMA_TRUE[:2])


def test_reassociation_picks_the_reflector_peak_and_drops_sidelobes():
    predicted = np.array([[5.0, 0.1, 0.02], [4.0, -0.2, 0.0], [6.0, 0.3, 0.05]])
    az = SIGMA_TRUE[1]

    def detections(*rows):
        return np.array(rows, dtype=float)

    car = [9.0, -0.4, 0.0, 25.0]  # stronger, but metres away
    pose0 = [
        detections([*(predicted[0] + [0.02, 0, 0]), 18.0], car),  # the reflector: counts although the car is stronger
        detections([*(predicted[0] + [0, 5 * az, 0]), 18.0], [*(predicted[0] + [0.0, 0.5 * az, 0]), 9.0]),  # sidelobe peak: dropped
        detections([*(predicted[0] + [-0.02, 0, 0]), 15.0], [*(predicted[0] + [0.12, 0, 0]), 8.0]),  # weaker neighbour cell ignored
    ]
    pose1 = [detections(car), detections(car)]  # no detection near the prediction: unchanged
    poses = [
        FusedPose(np.zeros((28, 2)), 2, np.full(3, np.nan), np.zeros((0, 3)), np.eye(4), pose0),
        FusedPose(np.zeros((28, 2)), 2, np.array(car[:3]), np.array([car[:3]] * 2), np.eye(4), pose1),
        # no stored detections: the reflector points are the only detections
        FusedPose(np.zeros((28, 2)), 2, predicted[2], predicted[2] + np.array([[0, 0, 0], [0, 0, 6 * SIGMA_TRUE[2]]]), np.eye(4)),
    ]
    refined = reassociate_frames(poses, predicted, SIGMA_TRUE, 3.0)
    np.testing.assert_allclose(refined[0].radar_frames_spherical, predicted[0] + np.array([[0.02, 0, 0], [-0.02, 0, 0]]))
    np.testing.assert_allclose(refined[0].radar_spherical, predicted[0])
    assert refined[0].has_radar and refined[1] is poses[1]
    np.testing.assert_allclose(refined[2].radar_frames_spherical, predicted[2][None])


def test_one_frame_of_another_object_does_not_cost_the_pose():
    rng = np.random.default_rng(8)
    target = TargetSpec()
    poses = synthetic_poses(target, 0.0, rng, count=16, frames=2)
    # pose 3: one of its two frames locked onto a car; the fused mean lies metres from either
    frames = poses[3].radar_frames_spherical.copy()
    frames[1] = cartesian_to_spherical(np.array([[7.0, 3.0, -0.3]]))[0]
    poses[3] = FusedPose(poses[3].corners_px, 2, frames.mean(axis=0), frames, poses[3].T_cam_board)
    solution = solve_ml(poses, CAMERA, target, config_known_noise())
    assert solution.inliers.all()
    assert len(solution.poses[3].radar_frames_spherical) == 1
    assert solution.extra["radar_frames_used"] == 2 * 16 - 1 and solution.extra["radar_frames_available"] == 2 * 16
    assert rotation_angle_deg(solution.T_cam_radar[:3, :3], T_TRUE[:3, :3]) < 1e-4


def test_too_few_agreeing_poses():
    rng = np.random.default_rng(3)
    target = TargetSpec()
    poses = synthetic_poses(target, 0.0, rng, count=4)
    with pytest.raises(CaalError, match="at least 5"):
        config = config_known_noise()
        config.solver.min_poses = 5
        solve_ml(poses, CAMERA, target, config)


def test_observability_advice_names_the_missing_spread():
    covariance = np.diag(np.concatenate([np.radians([0.5, 0.1, 0.1]) ** 2, [1e-4] * 3]))
    # poses spread left-right and near-far but all at one height
    apex = np.column_stack([np.linspace(-1, 1, 10), np.full(10, 0.2), np.linspace(3, 5, 10)])
    advice = observability(covariance, apex)
    assert advice["weakest_rotation_axis"] == "x (pitch)"
    assert "higher and lower" in advice["advice"]


def test_simulated_session_ml_beats_paper_and_reports_sigma(small_session):
    T_true = read_truth(small_session / "truth.yaml")
    ml = calibrate_session(small_session, CalibrationConfig(method="ml"), progress=False)
    error_deg = rotation_angle_deg(T_true[:3, :3], ml.T_cam_radar[:3, :3])
    error_m = np.linalg.norm(T_true[:3, 3] - ml.T_cam_radar[:3, 3])
    assert error_deg < 1.0 and error_m < 0.06
    sigma = np.sqrt(np.diag(ml.covariance))
    assert np.all(sigma > 0) and np.all(np.linalg.eigvalsh(ml.covariance) > 0)
    # the true error is within 4 reported sigma on every axis
    from caal.geometry import matrix_to_rvec

    error = np.concatenate([matrix_to_rvec(ml.T_cam_radar[:3, :3] @ T_true[:3, :3].T), ml.T_cam_radar[:3, 3] - T_true[:3, 3]])
    assert np.all(np.abs(error) < 4 * sigma), (error, sigma)
    record = ml.to_record()
    assert record.method == "ml" and record.covariance is not None
    assert all(p.leave_one_out_px is not None for p in record.poses if p.used)


def test_parked_car_pose_in_a_session(small_session, tmp_path):
    """Every radar frame of one pose replaced by a strong static cluster elsewhere: ml flags it."""
    session = tmp_path / "s"
    shutil.copytree(small_session, session)
    truth = yaml.safe_load((session / "truth.yaml").read_text())
    start, end = (int(v) for v in (session / "poses.csv").read_text().splitlines()[3].split(",")[1:])
    header = "range_m,azimuth_rad,elevation_rad,velocity_mps,rcs_dbsm"
    for frame in (session / "radar").glob("*.csv"):
        if start <= int(frame.stem) <= end:
            rows = [f"{9.0 + dr},{-0.45 + da},{0.0},0.0,{25.0 - i}" for i, (dr, da) in enumerate([(0, 0), (0.05, 0.004), (0.1, -0.004)])]
            frame.write_text(header + "\n" + "\n".join(rows) + "\n")
    T_true = read_truth(session / "truth.yaml")
    ml = calibrate_session(session, CalibrationConfig(method="ml"), progress=False)
    flagged = [o for o in ml.observations if o.reason and o.reason.startswith("outlier")]
    assert [o.pose.pose_id for o in flagged] == [truth["poses"][2]["pose_id"]]
    assert rotation_angle_deg(T_true[:3, :3], ml.T_cam_radar[:3, :3]) < 1.0
    paper = calibrate_session(session, CalibrationConfig(method="paper"), progress=False)
    assert rotation_angle_deg(T_true[:3, :3], paper.T_cam_radar[:3, :3]) > 2 * rotation_angle_deg(T_true[:3, :3], ml.T_cam_radar[:3, :3])


def test_weak_reflector_pose_is_rescued_by_the_camera(small_session, tmp_path):
    """One pose's radar frames 20 dB weaker: no reflector cluster passes Eq. 4, but ml re-finds its peak."""
    session = tmp_path / "s"
    shutil.copytree(small_session, session)
    truth = yaml.safe_load((session / "truth.yaml").read_text())
    start, end = (int(v) for v in (session / "poses.csv").read_text().splitlines()[2].split(",")[1:])
    for path in (session / "radar").glob("*.csv"):
        if start <= int(path.stem) <= end:
            lines = path.read_text().splitlines()
            rows = [line.split(",") for line in lines[1:]]
            path.write_text("\n".join([lines[0]] + [",".join(r[:4] + [str(float(r[4]) - 20.0)]) for r in rows]) + "\n")
    pose_id = truth["poses"][1]["pose_id"]
    paper = calibrate_session(session, CalibrationConfig(method="paper"), progress=False)
    assert next(o for o in paper.observations if o.pose.pose_id == pose_id).reason.startswith("no reflector")
    ml = calibrate_session(session, CalibrationConfig(method="ml"), progress=False)
    rescued = next(o for o in ml.observations if o.pose.pose_id == pose_id)
    assert rescued.usable and rescued.radar_problem.startswith("no reflector")
    apex = np.array(truth["poses"][1]["apex_radar_m"])
    assert np.linalg.norm(rescued.radar_point_m - apex) < 0.1  # the reflector, not clutter
