import numpy as np
import pytest

from caal.calibration.solver import solve_extrinsic
from caal.config import SolverConfig
from caal.errors import CaalError
from caal.geometry import make_transform, project_points, rotation_angle_deg
from caal.sim.rig import R_CAM_RADAR_NOMINAL

K = np.array([[905.0, 0, 958], [0, 905.0, 541], [0, 0, 1]])
DIST = np.array([-0.12, 0.03, 3e-4, -2e-4, 0.0])


def truth():
    from caal.geometry import rvec_to_matrix

    return make_transform(rvec_to_matrix(np.radians([1.5, -2.0, 0.7])) @ R_CAM_RADAR_NOMINAL, [0.12, 0.15, -0.04])


def radar_points(rng, count=24):
    # in front of the radar (x forward), spread left-right and up-down
    return np.column_stack([rng.uniform(3, 6, count), rng.uniform(-2.5, 2.5, count), rng.uniform(-0.3, 1.0, count)])


def test_exact_correspondences_recover_the_truth():
    rng = np.random.default_rng(1)
    T_true = truth()
    points = radar_points(rng)
    pixels = project_points(points, K, DIST, T_true)
    solution = solve_extrinsic(points, pixels, K, DIST)
    assert rotation_angle_deg(solution.T_cam_radar[:3, :3], T_true[:3, :3]) < 1e-6
    np.testing.assert_allclose(solution.T_cam_radar[:3, 3], T_true[:3, 3], atol=1e-7)
    assert np.abs(solution.residuals_px).max() < 1e-6


def test_noisy_correspondences_stay_close():
    rng = np.random.default_rng(2)
    T_true = truth()
    points = radar_points(rng)
    pixels = project_points(points, K, DIST, T_true) + rng.normal(0, 2.0, (24, 2))
    solution = solve_extrinsic(points, pixels, K, DIST)
    assert rotation_angle_deg(solution.T_cam_radar[:3, :3], T_true[:3, :3]) < 0.5
    assert np.linalg.norm(solution.T_cam_radar[:3, 3] - T_true[:3, 3]) < 0.05
    # the fit's residual RMS is the noise level less the 6 fitted DoF (2 px * sqrt(42/48) ~ 1.87)
    assert 1.4 < np.sqrt(np.mean(solution.residuals_px**2)) < 2.4


def test_too_few_poses():
    rng = np.random.default_rng(3)
    points = radar_points(rng, 3)
    with pytest.raises(CaalError, match="only 3 usable poses"):
        solve_extrinsic(points, project_points(points, K, DIST, truth()), K, DIST, SolverConfig(min_poses=4))


def test_collinear_targets_are_degenerate():
    s = np.linspace(0, 1, 10)[:, None]
    points = np.array([3.0, -1.0, 0.0]) + s * np.array([3.0, 2.0, 0.5]) + 1e-4 * np.random.default_rng(4).normal(size=(10, 3))
    with pytest.raises(CaalError, match="degenerate geometry"):
        solve_extrinsic(points, project_points(points, K, DIST, truth()), K, DIST)
