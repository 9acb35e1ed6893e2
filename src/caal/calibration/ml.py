"""Beyond the paper: a maximum-likelihood extrinsic from every frame, the board pose and the reflector apex.

Per static pose, every image's chessboard corners are fused (median) and every radar frame's
reflector point is fused (frames that disagree with the pose's median are dropped). Once a first fit
predicts where each apex is, every frame's reflector is re-picked there (the strongest static detection
near the prediction, counted only when it lies within ``frame_gate_sigmas``): this recovers frames where
another cluster won or the reflector was too weak to cluster, and drops sidelobe peaks one or two cells
off, the radar's heavy tail. The noise is estimated robustly from the scatter across frames. The
estimate minimises, over ``T_cam_radar`` and all board poses jointly,

    sum_k || (corners_k - project(board_k)) / sigma_corner ||^2
        + || (spherical(T_radar_cam @ apex_k) - radar_k) / sigma_spherical_k ||^2

where ``apex_k`` lies ``reflector_offset_m`` behind the board centre along its normal: the camera side
contributes the full board pose (planar PnP), the radar side its own spherical noise. Poses are first
screened by RANSAC over 3-pose Kabsch fits, the refinement uses a Huber loss, and outlier poses are
reported with their reason. The 6x6 covariance comes from the Jacobian at the optimum (rotation as a
small rotation vector about the camera axes, then translation) and holds camera.yaml's uncertainty:
:mod:`caal.calibration.intrinsics_refinement` checks, refines or accounts for the intrinsics last.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import cv2
import numpy as np
from threadpoolctl import threadpool_limits

from caal.config import CalibrationConfig
from caal.errors import CaalError
from caal.geometry import cartesian_to_spherical, make_transform, matrix_to_rvec, spherical_to_cartesian, transform_points, wrap_angle

#: median absolute deviation -> standard deviation of a normal distribution
MAD_TO_SIGMA = 1.4826
#: estimated sigmas never fall below this fraction of the configured ones (frames can repeat a detection exactly)
_SIGMA_FLOOR_FRACTION = 0.1
#: corner noise floor, px: a perfect render would otherwise give a near-zero sigma and an overconfident fit
_CORNER_SIGMA_FLOOR_PX = 0.02
#: depth uncertainty of a camera apex (planar PnP of an A4 board at 3-6 m), folded into the RANSAC range sigma
_CAMERA_APEX_DEPTH_SIGMA_M = 0.03
#: a 3-pose RANSAC sample whose radar points spread less than this across their 2nd axis is a line
_MIN_SAMPLE_SPREAD_M = 0.05
#: re-association search window around the predicted apex, per-frame sigmas on every axis
_REASSOCIATION_WINDOW_SIGMAS = 8.0
#: re-associate, re-estimate the noise, re-screen and refit this many times
_REASSOCIATION_PASSES = 2
#: residual evaluations per joint fit
_MAX_FUNCTION_EVALUATIONS = 100
#: central-difference step of the numerical radar Jacobian (rad, m, log scale)
_JACOBIAN_STEP = 1e-6
#: RANSAC seed when the caller passes no generator: reruns give identical results
DEFAULT_SEED = 0


def spherical_difference(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a - b`` for spherical rows (..., 3) range, azimuth, elevation, the azimuth wrapped into [-pi, pi)."""
    difference = np.asarray(a, dtype=float) - b
    difference[..., 1] = wrap_angle(difference[..., 1])
    return difference


def _rodrigues(rvec: np.ndarray) -> np.ndarray:
    """Axis-angle -> matrix via OpenCV (several times cheaper than SciPy in the Jacobian loops)."""
    return cv2.Rodrigues(np.asarray(rvec, dtype=np.float64).reshape(3, 1))[0]


@dataclass
class FusedPose:
    """One pose's fused measurements.

    Attributes
    ----------
    corners_px : (N, 2) median of the per-image corners; images : how many were fused
    radar_spherical : (3,) mean range_m, azimuth_rad, elevation_rad of the consensus frames (NaN when no
        frame had a reflector cluster)
    radar_frames_spherical : (F, 3) the consensus frames' reflector points
    T_cam_board : (4, 4) planar-PnP board pose
    grid_board_m : (N, 3) the corners' board-frame points when only some are seen (ChArUco), None for all
    radar_detections : per radar frame, (M_f, 4) its static detections (range_m, azimuth_rad,
        elevation_rad, rcs_dbsm), for re-associating the reflector once the camera predicts it; empty when
        only the reflector points are known
    """

    corners_px: np.ndarray
    images: int
    radar_spherical: np.ndarray
    radar_frames_spherical: np.ndarray
    T_cam_board: np.ndarray
    radar_detections: list[np.ndarray] = field(default_factory=list)
    grid_board_m: np.ndarray | None = None

    @property
    def has_radar(self) -> bool:
        return bool(np.isfinite(self.radar_spherical).all())


@dataclass
class MLSolution:
    T_cam_radar: np.ndarray
    covariance: np.ndarray  # (6, 6) rotation about camera axes [rad], translation [m]
    T_cam_board: list[np.ndarray]
    inliers: np.ndarray  # (K,) bool
    whitened_radar_residuals: np.ndarray  # (K, 3)
    sigma_spherical: np.ndarray  # (3,) per frame: range m, az rad, el rad
    sigma_corner_px: float
    chi2_per_dof: float
    noise_source: str
    poses: list[FusedPose]  # the input poses after dropping radar frames that disagree with the fit
    extra: dict = field(default_factory=dict)
    camera: object = None  # the camera model of the estimate: camera.yaml's, or its refinement


def fuse_corners(detections: list[np.ndarray]) -> np.ndarray:
    """Median of per-image corner arrays (N, 2), each aligned to the first (OpenCV may reverse the order)."""
    reference = detections[0]
    aligned = [d if np.linalg.norm(d[0] - reference[0]) <= np.linalg.norm(d[-1] - reference[0]) else d[::-1] for d in detections]
    return np.median(np.stack(aligned), axis=0)


def fuse_radar(points_radar_m: np.ndarray, consensus_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Frames (F, 3) -> (mean spherical (3,), consensus frames' spherical (F', 3)).

    Frames further than ``consensus_m`` from the median point (another cluster won Eq. 6 there) drop out.
    """
    median = np.median(points_radar_m, axis=0)
    keep = np.linalg.norm(points_radar_m - median, axis=1) <= consensus_m
    if not keep.any():
        keep[:] = True
    spherical = cartesian_to_spherical(points_radar_m[keep])
    return spherical.mean(axis=0), spherical


def board_pose(corners_px: np.ndarray, grid_board_m: np.ndarray, camera_matrix, dist_coeffs) -> np.ndarray:
    """Planar PnP (IPPE, then iterative refinement) -> T_cam_board (4, 4)."""
    ok, rvec, tvec = cv2.solvePnP(grid_board_m, corners_px, camera_matrix, dist_coeffs, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        raise CaalError("planar PnP failed on the chessboard corners")
    rvec, tvec = cv2.solvePnPRefineLM(grid_board_m, corners_px, camera_matrix, dist_coeffs, rvec, tvec)
    if not (np.all(np.isfinite(rvec)) and np.all(np.isfinite(tvec))):
        raise CaalError("planar PnP gave no finite board pose (the corners lie on a line?)")
    # OpenCV's own Rodrigues for OpenCV's rvec: SciPy's rotations (geometry.rvec_to_matrix) would make a pose thread wait for SciPy's import
    return make_transform(cv2.Rodrigues(rvec)[0], tvec.ravel())


def apex_in_camera(T_cam_board: np.ndarray, offset_m: float) -> np.ndarray:
    return transform_points(T_cam_board, np.array([[0.0, 0.0, offset_m]]))[0]


def kabsch(points_a: np.ndarray, points_b: np.ndarray) -> np.ndarray:
    """T_b_a (..., 4, 4) minimising sum ||T_b_a a - b||^2 (Kabsch/Umeyama without scale) for point sets
    (..., N, 3): one fit per leading index."""
    mean_a, mean_b = points_a.mean(axis=-2, keepdims=True), points_b.mean(axis=-2, keepdims=True)
    u, _, vt = np.linalg.svd(np.swapaxes(points_a - mean_a, -1, -2) @ (points_b - mean_b))
    v, u_t = np.swapaxes(vt, -1, -2), np.swapaxes(u, -1, -2)
    flip = np.ones(u.shape[:-2] + (3,))
    flip[..., 2] = np.sign(np.linalg.det(v @ u_t))
    rotation = (v * flip[..., None, :]) @ u_t  # v diag(1, 1, d) u^T: no reflection
    transform = np.zeros(u.shape[:-2] + (4, 4))
    transform[..., :3, :3] = rotation
    transform[..., :3, 3] = mean_b[..., 0, :] - (rotation @ mean_a[..., 0, :, None])[..., 0]
    transform[..., 3, 3] = 1.0
    return transform


#: frame pairs within this many (pair) sigmas of zero give the noise estimate
_CLEAN_PAIR_SIGMAS = 2.5
#: variance of a unit normal truncated at +-_CLEAN_PAIR_SIGMAS
# (the standard normal's pdf and cdf from math: scipy.stats costs a quarter second to import)
_TRUNCATED_VARIANCE = 1.0 - 2.0 * _CLEAN_PAIR_SIGMAS * math.exp(-0.5 * _CLEAN_PAIR_SIGMAS**2) / math.sqrt(2 * math.pi) / math.erf(_CLEAN_PAIR_SIGMAS / math.sqrt(2))


def _configured_sigma(config: CalibrationConfig) -> np.ndarray:
    noise = config.noise
    return np.array([noise.range_sigma_m, np.radians(noise.azimuth_sigma_deg), np.radians(noise.elevation_sigma_deg)])


def estimate_noise(poses: list[FusedPose], config: CalibrationConfig) -> tuple[np.ndarray, str]:
    """Per-frame spherical sigmas (3,), robustly from the scatter across frames of each pose, or the configured ones.

    Real radars have heavy-tailed angle errors (a sidelobe wins the peak) and a pose can mix frames of
    two clusters, so the scale is the median absolute difference between frames of the same pose
    (pairs of one pose differ by N(0, 2 sigma^2) when both are clean), then the RMS of the pairs within
    2.5 of those sigmas, corrected for the truncation.
    """
    configured = _configured_sigma(config)
    if not config.noise.estimate_from_data:
        return configured, "configured"
    differences, frames_used = [], 0
    for pose in poses:
        frames = pose.radar_frames_spherical
        if len(frames) >= 2:
            i, j = np.triu_indices(len(frames), 1)
            differences.append(spherical_difference(frames[i], frames[j]))
            frames_used += len(frames)
    if frames_used - len(differences) < config.noise.min_frames_for_estimate:
        return configured, "configured"
    differences = np.concatenate(differences)  # (P, 3)
    robust = MAD_TO_SIGMA * np.median(np.abs(differences), axis=0) / np.sqrt(2.0)
    robust = np.maximum(robust, configured * _SIGMA_FLOOR_FRACTION)
    clean = np.all(np.abs(differences) < _CLEAN_PAIR_SIGMAS * np.sqrt(2.0) * robust, axis=1)
    if clean.sum() >= config.noise.min_frames_for_estimate:
        robust = np.sqrt(np.mean(differences[clean] ** 2, axis=0) / (2.0 * _TRUNCATED_VARIANCE))
    return np.maximum(robust, configured * _SIGMA_FLOOR_FRACTION), f"estimated from {frames_used} radar frames"


def reassociate_frames(
    poses: list[FusedPose],
    predicted_spherical: np.ndarray,
    sigma_spherical: np.ndarray,
    gate_sigmas: float,
    window_sigmas: float = _REASSOCIATION_WINDOW_SIGMAS,
) -> list[FusedPose]:
    """Re-pick each radar frame's reflector point where the fit predicts the apex.

    Per frame, the strongest detection within ``window_sigmas`` (every axis, per-frame sigmas) of the
    prediction is the reflector's peak; the frame counts only when that peak lies within ``gate_sigmas``.
    This recovers frames where another cluster won Eq. 6 or the reflector was too weak to form a cluster,
    and drops frames whose peak is a sidelobe one or two cells off (the strongest nearby detection, but
    not at the apex). Poses without stored detections use their reflector points as the only detections.

    Parameters
    ----------
    predicted_spherical : (K, 3) where the current extrinsic and board poses put each pose's apex
    sigma_spherical : (3,) per-frame sigmas

    Returns the poses with their radar mean over the frames that count; a pose where no frame counts is
    returned unchanged (the pose-level screen judges it).
    """
    refined = []
    for pose, predicted in zip(poses, predicted_spherical):
        detections = pose.radar_detections or [np.append(f, 0.0)[None] for f in pose.radar_frames_spherical]
        frames = []
        for frame in detections:
            whitened = np.abs(spherical_difference(frame[:, :3], predicted)) / sigma_spherical
            near = np.flatnonzero(np.all(whitened <= window_sigmas, axis=1))
            if len(near) == 0:
                continue
            peak = near[np.argmax(frame[near, 3])]
            if np.all(whitened[peak] <= gate_sigmas):
                frames.append(frame[peak, :3])
        if not frames:
            refined.append(pose)
            continue
        frames = np.array(frames)
        refined.append(replace(pose, radar_spherical=frames.mean(axis=0), radar_frames_spherical=frames))
    return refined


class _Problem:
    """Residuals of the joint problem.

    Parameters x: [omega (3), t (3), log board scale (1), free intrinsics (n, only with ``prior``), per pose
    rvec (3), tvec (3)]. ``omega`` is a rotation about the camera axes applied to ``R0``; the board scale
    absorbs a printed board that is not exactly ``square_size_m`` (printers scale by a few tenths of a
    percent) and the detector's own grid-scale bias on small squares, which would otherwise bias the
    camera's depth; the radar's range makes it observable. With ``prior``
    (:class:`~caal.calibration.intrinsics_refinement.IntrinsicsPrior`) the intrinsics it names are
    parameters; ``prior_rows`` then appends their prior residuals ``W (value - given)`` (``W`` the prior's
    square-root information), and
    ``scale_sigma`` a prior row ``log scale / scale_sigma`` (a free scale trades against the focal length).
    """

    def __init__(self, poses, grid, offset_m, camera, R0, sigma_spherical, sigma_corner, prior=None,
                 scale_sigma: float | None = None, prior_rows: bool = True):
        self.poses, self.offset = poses, offset_m
        self.grids = [pose_grid(p, grid) for p in poses]
        self.camera, self.R0 = camera, R0
        self.sigma_radar = np.array([sigma_spherical / np.sqrt(max(len(p.radar_frames_spherical), 1)) for p in poses]).reshape(-1, 3)
        self.radar_spherical = np.array([p.radar_spherical for p in poses]).reshape(-1, 3)
        self.sigma_corner = sigma_corner
        self.prior, self.scale_sigma, self.prior_rows = prior, scale_sigma, prior_rows
        self.num_intrinsics = 0 if prior is None else len(prior.index)
        self.prior_weight = None if prior is None else prior.sqrt_information
        self.num_global = 7 + self.num_intrinsics
        #: where each pose's rows start: its 2 N_k corner rows, then its 3 radar rows; the prior rows follow
        self.row_starts = np.concatenate([[0], np.cumsum([2 * len(g) + 3 for g in self.grids])]).astype(int)
        self.num_prior_rows = (self.num_intrinsics if prior_rows else 0) + (1 if scale_sigma else 0)

    def camera_arrays(self, x) -> tuple[np.ndarray, np.ndarray]:
        """(K, distortion) at ``x``: the given camera's, with the free intrinsics from ``x``."""
        if self.prior is None:
            return self.camera.camera_matrix, self.camera.dist_coeffs
        return self.prior.arrays(x[7 : self.num_global])

    def unpack(self, x):
        R_cam_radar = _rodrigues(x[:3]) @ self.R0
        return make_transform(R_cam_radar, x[3:6]), x[self.num_global :].reshape(-1, 6)

    def predicted_spherical(self, T6: np.ndarray, boards6: np.ndarray) -> np.ndarray:
        """(K, 3) range, azimuth, elevation at which the radar should see the apex of each board (K, 6)."""
        R_cam_radar = _rodrigues(T6[:3]) @ self.R0
        from scipy.spatial.transform import Rotation

        apex_cam = Rotation.from_rotvec(boards6[:, :3]).apply([0.0, 0.0, self.offset]) + boards6[:, 3:]
        return cartesian_to_spherical((apex_cam - T6[3:6]) @ R_cam_radar)  # rows: R^T (apex - t)

    def _radar_residuals(self, T6: np.ndarray, boards6: np.ndarray) -> np.ndarray:
        """(K, 3) whitened radar residuals of every pose."""
        return spherical_difference(self.predicted_spherical(T6, boards6), self.radar_spherical) / self.sigma_radar

    def _prior_residuals(self, x) -> list[np.ndarray]:
        parts = []
        if self.prior is not None and self.prior_rows:
            parts.append(self.prior_weight @ (x[7 : self.num_global] - self.prior.given))
        if self.scale_sigma:
            parts.append(np.array([x[6] / self.scale_sigma]))
        return parts

    def residuals(self, x):
        boards = x[self.num_global :].reshape(-1, 6)
        radar = self._radar_residuals(x[:6], boards)
        K, dist = self.camera_arrays(x)
        parts = []
        for k, (pose, grid, board) in enumerate(zip(self.poses, self.grids, boards)):
            projected, _ = cv2.projectPoints(grid * np.exp(x[6]), board[:3].copy(), board[3:].copy(), K, dist)
            parts += [((projected.reshape(-1, 2) - pose.corners_px) / self.sigma_corner).ravel(), radar[k]]
        return np.concatenate(parts + self._prior_residuals(x))

    def jacobian(self, x) -> np.ndarray:
        """Dense Jacobian: OpenCV's analytic one for the corners, central differences for the 3 radar rows."""
        g = self.num_global
        boards = x[g:].reshape(-1, 6)
        count = len(self.poses)
        K, dist = self.camera_arrays(x)
        J = np.zeros((int(self.row_starts[-1]) + self.num_prior_rows, len(x)))
        for k, (grid, board) in enumerate(zip(self.grids, boards)):
            r0, c0 = self.row_starts[k], g + 6 * k
            J_board, J_scale, J_camera = corner_jacobian(grid * np.exp(x[6]), board, (K, dist), self.sigma_corner)
            rows = slice(r0, r0 + len(J_board))
            J[rows, c0 : c0 + 6] = J_board
            J[rows, 6] = J_scale
            if self.num_intrinsics:
                J[rows, 7:g] = J_camera[:, self.prior.index]
        # radar rows, all poses at once: a global parameter moves every pose's residual, a board
        # parameter only its own pose's, so perturbing parameter j of every board together is exact
        radar_rows = (self.row_starts[1:] - 3)[:, None] + np.arange(3)  # (K, 3)
        step = _JACOBIAN_STEP
        for j in range(6):
            up, down = x[:6].copy(), x[:6].copy()
            up[j] += step
            down[j] -= step
            J[radar_rows, j] = (self._radar_residuals(up, boards) - self._radar_residuals(down, boards)) / (2 * step)
            up, down = boards.copy(), boards.copy()
            up[:, j] += step
            down[:, j] -= step
            derivative = (self._radar_residuals(x[:6], up) - self._radar_residuals(x[:6], down)) / (2 * step)
            J[radar_rows, (g + 6 * np.arange(count) + j)[:, None]] = derivative
        row = int(self.row_starts[-1])
        if self.prior is not None and self.prior_rows:
            J[row : row + self.num_intrinsics, 7 : self.num_global] = self.prior_weight
            row += self.num_intrinsics
        if self.scale_sigma:
            J[row, 6] = 1.0 / self.scale_sigma
        return J


def corner_jacobian(grid_m: np.ndarray, board6: np.ndarray, camera, sigma_corner: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Whitened corner residuals' derivatives (2N, 6) by the board's rvec, tvec (OpenCV's analytic ones),
    (2N,) by the log board scale (d pixels / d grid point . grid point, by a central difference) and
    (2N, 4 + D) by the camera's fx, fy, cx, cy and distortion coefficients (OpenCV's analytic ones).

    ``camera`` is a :class:`~caal.model.CameraModel` or a (K (3, 3), distortion (D,)) pair.
    """
    K, dist = (camera.camera_matrix, camera.dist_coeffs) if hasattr(camera, "camera_matrix") else camera
    step = _JACOBIAN_STEP
    _, jac = cv2.projectPoints(grid_m, board6[:3].copy(), board6[3:].copy(), K, dist)
    plus, _ = cv2.projectPoints(grid_m * (1 + step), board6[:3].copy(), board6[3:].copy(), K, dist)
    minus, _ = cv2.projectPoints(grid_m * (1 - step), board6[:3].copy(), board6[3:].copy(), K, dist)
    return jac[:, :6] / sigma_corner, ((plus - minus).ravel() / (2 * step)) / sigma_corner, jac[:, 6:] / sigma_corner


def pose_grid(pose: FusedPose, grid_m: np.ndarray) -> np.ndarray:
    """The board-frame points (N, 3) of the pose's corners: its own (a partly seen ChArUco board), else the full grid."""
    return grid_m if pose.grid_board_m is None else pose.grid_board_m


def _radar_point(pose: FusedPose) -> np.ndarray:
    return spherical_to_cartesian(*pose.radar_spherical)


def ransac_poses(poses: list[FusedPose], offset_m: float, sigma_spherical: np.ndarray, config: CalibrationConfig, rng) -> np.ndarray:
    """Inlier mask (K,) from 3-pose Kabsch hypotheses scored by whitened radar residuals.

    The best hypothesis has the most inliers, then the least truncated squared residual, then was drawn
    first. All hypotheses are scored at once (the samples are drawn one by one, as a loop would).
    """
    radar = np.array([_radar_point(p) for p in poses])
    camera = np.array([apex_in_camera(p.T_cam_board, offset_m) for p in poses])
    # a camera apex is ~2-3 cm uncertain in depth; fold that into the radar range sigma for screening
    sigma = np.array([np.hypot(sigma_spherical[0], _CAMERA_APEX_DEPTH_SIGMA_M), sigma_spherical[1], sigma_spherical[2]])
    count = len(poses)
    samples = np.array([rng.choice(count, 3, replace=False) for _ in range(config.robust.ransac_iterations)])  # (S, 3)
    picked = radar[samples]  # (S, 3, 3)
    spread = np.linalg.svd(picked - picked.mean(axis=1, keepdims=True), compute_uv=False)
    usable = spread[:, 1] >= _MIN_SAMPLE_SPREAD_M  # a sample on a line fixes no rotation about it
    if not usable.any():
        return np.ones(count, dtype=bool)
    T_cam_radar = kabsch(picked[usable], camera[samples[usable]])  # (H, 4, 4)
    T_radar_cam = np.linalg.inv(T_cam_radar)
    camera_in_radar = camera @ np.swapaxes(T_radar_cam[:, :3, :3], 1, 2) + T_radar_cam[:, None, :3, 3]  # (H, K, 3)
    predicted = cartesian_to_spherical(camera_in_radar).reshape(len(T_cam_radar), count, 3)
    worst = (np.abs(predicted - cartesian_to_spherical(radar)) / sigma).max(axis=2)  # (H, K)
    inliers = worst < config.robust.inlier_sigmas
    counts = inliers.sum(axis=1)
    costs = np.sum(np.minimum(worst, config.robust.inlier_sigmas) ** 2, axis=1)
    most = np.flatnonzero(counts == counts.max())
    return inliers[most[np.argmin(costs[most])]]  # argmin: the first drawn among equal costs


def corner_sigma_px(poses: list[FusedPose], grid: np.ndarray, camera, config: CalibrationConfig) -> float:
    """Corner noise, px: the configured one, else the board-pose fits' residual RMS per coordinate (dof-corrected)."""
    if config.noise.corner_sigma_px > 0:
        return float(config.noise.corner_sigma_px)
    squares, dof = 0.0, 0
    for p in poses:
        rvec = matrix_to_rvec(p.T_cam_board[:3, :3])
        points = pose_grid(p, grid)
        projected, _ = cv2.projectPoints(points, rvec, p.T_cam_board[:3, 3].copy(), camera.camera_matrix, camera.dist_coeffs)
        squares += float(np.sum((projected.reshape(-1, 2) - p.corners_px) ** 2))
        dof += 2 * len(points) - 6
    return max(float(np.sqrt(squares / max(dof, 1))), _CORNER_SIGMA_FLOOR_PX)


def solve_ml(
    poses: list[FusedPose], camera, target, config: CalibrationConfig, source: str | None = None, rng: np.random.Generator | None = None
) -> MLSolution:
    """Robust maximum-likelihood ``T_cam_radar`` with covariance (see the module docstring).

    ``rng`` draws the RANSAC samples; without one a generator seeded with :data:`DEFAULT_SEED`, so that
    reruns on the same data give the same result.
    """
    from caal.calibration.lm import robust_lm  # here: a command imports scipy while its images decode (caal.preload)

    count = len(poses)
    if count < config.solver.min_poses:
        raise CaalError(f"only {count} usable poses; at least {config.solver.min_poses} are needed", source)
    grid = target.corner_grid_board_m()
    offset = target.reflector_offset_m
    sigma_spherical, noise_source = estimate_noise(poses, config)
    rng = rng if rng is not None else np.random.default_rng(DEFAULT_SEED)
    # poses whose radar frames had no reflector cluster wait for the camera-guided re-association
    has_radar = np.array([p.has_radar for p in poses])
    if has_radar.sum() < config.solver.min_poses:
        raise CaalError(f"only {int(has_radar.sum())} of {count} poses have a radar reflector; at least {config.solver.min_poses} are needed", source)
    inliers = np.zeros(count, dtype=bool)
    inliers[has_radar] = ransac_poses([p for p in poses if p.has_radar], offset, sigma_spherical, config, rng)
    if inliers.sum() < config.solver.min_poses:
        raise CaalError(f"only {int(inliers.sum())} of {count} poses agree on one extrinsic; check the radar clusters", source)
    radar = np.array([_radar_point(p) for p in poses])
    from caal.calibration.solver import check_geometry

    check_geometry(radar[inliers], config.solver, source)
    camera_apex = np.array([apex_in_camera(p.T_cam_board, offset) for p in poses])
    T0 = kabsch(radar[inliers], camera_apex[inliers])
    sigma_corner = corner_sigma_px(poses, grid, camera, config)

    def run(selected, T_start, boards_start, loss):
        chosen = [p for p, s in zip(poses, selected) if s]
        problem = _Problem(chosen, grid, offset, camera, T_start[:3, :3], sigma_spherical, sigma_corner)
        x0 = np.concatenate([np.zeros(3), T_start[:3, 3], [log_scale]] + [np.concatenate([matrix_to_rvec(b[:3, :3]), b[:3, 3]]) for b, s in zip(boards_start, selected) if s])
        # one BLAS thread: the ~1400 x 150 normal equations run slower threaded
        with threadpool_limits(1):
            fit = robust_lm(problem.residuals, problem.jacobian, x0, loss=loss, f_scale=config.robust.huber_sigmas, max_nfev=_MAX_FUNCTION_EVALUATIONS)
            if not fit.converged:  # stalled or out of evaluations (every fit converged on the timing sessions): SciPy's trust-region solver
                from scipy.optimize import least_squares

                fit = least_squares(problem.residuals, x0, jac=problem.jacobian, method="trf", loss=loss,
                                    f_scale=config.robust.huber_sigmas, x_scale="jac", max_nfev=_MAX_FUNCTION_EVALUATIONS)
        return problem, fit

    def screen(T_cam_radar, selected, fitted_boards, boards_before, log_scale, sigma):
        """All poses' boards (fitted ones replaced), predicted apex (K, 3) and whitened radar residual (K, 3)."""
        boards_all = list(boards_before)
        for k, b in zip(np.flatnonzero(selected), fitted_boards):
            boards_all[k] = make_transform(b[:3], b[3:])
        check = _Problem(poses, grid, offset, camera, T_cam_radar[:3, :3], sigma, sigma_corner)
        x_all = np.concatenate([np.zeros(3), T_cam_radar[:3, 3], [log_scale]] + [np.concatenate([matrix_to_rvec(b[:3, :3]), b[:3, 3]]) for b in boards_all])
        T6, boards6 = x_all[:6], x_all[check.num_global :].reshape(-1, 6)
        return boards_all, check.predicted_spherical(T6, boards6), check._radar_residuals(T6, boards6)

    def pose_inliers(whitened):
        selected = np.abs(whitened).max(axis=1) < config.robust.inlier_sigmas
        if selected.sum() < config.solver.min_poses:
            raise CaalError(f"only {int(selected.sum())} of {count} poses agree on one extrinsic; check the radar clusters", source)
        return selected

    log_scale = 0.0
    boards_start = [p.T_cam_board for p in poses]
    problem, fit = run(inliers, T0, boards_start, "huber")
    frames_available = sum(max(len(p.radar_detections), len(p.radar_frames_spherical)) for p in poses)
    # twice: re-pick every radar frame's reflector where the fit predicts it (recovers frames another
    # cluster won, drops sidelobe peaks), re-estimate the noise from those frames, re-screen every pose
    # (RANSAC may have been strict or lenient) and refit
    for _ in range(_REASSOCIATION_PASSES):
        T_cam_radar, boards = problem.unpack(fit.x)
        log_scale = float(fit.x[6])
        boards_start, predicted, _ = screen(T_cam_radar, inliers, boards, boards_start, log_scale, sigma_spherical)
        poses = reassociate_frames(poses, predicted, sigma_spherical, config.robust.frame_gate_sigmas)
        sigma_spherical, noise_source = estimate_noise(poses, config)
        _, _, radar_white = screen(T_cam_radar, inliers, boards, boards_start, log_scale, sigma_spherical)
        inliers = pose_inliers(radar_white)
        problem, fit = run(inliers, T_cam_radar, boards_start, "huber")
    # covariance at the optimum, re-linearised with omega = 0 so its first block is about the camera axes;
    # then camera.yaml as a prior: checked against the board views, refined when they fix it well, and its
    # uncertainty carried into the covariance either way
    from caal.calibration.intrinsics_refinement import intrinsics_stage

    T_cam_radar, boards = problem.unpack(fit.x)
    stage = intrinsics_stage(problem.poses, grid, offset, camera, T_cam_radar, boards, float(fit.x[6]), sigma_spherical, sigma_corner, config, source)
    T_cam_radar, log_scale = stage.T_cam_radar, stage.log_scale
    r = stage.residuals
    dof = max(len(r) - stage.num_parameters, 1)
    boards_out, _, radar_white = screen(T_cam_radar, inliers, stage.boards, boards_start, log_scale, sigma_spherical)
    return MLSolution(T_cam_radar, stage.covariance, boards_out, inliers, radar_white, sigma_spherical, float(sigma_corner),
                      float(np.sum(r**2) / dof), noise_source, poses, {
        "board_scale": float(np.exp(log_scale)),
        "radar_frames_used": int(sum(len(p.radar_frames_spherical) for p, used in zip(poses, inliers) if used)),
        "radar_frames_available": int(frames_available),
        **({"intrinsics": stage.report} if stage.report else {}),
    }, stage.camera)


def observability(covariance: np.ndarray, apex_cam_m: np.ndarray) -> dict:
    """Per-DoF 1-sigma and advice on where to place more poses for the weakest rotation axis.

    Rotation about an axis is fixed by the spread of the reflector positions perpendicular to it, so
    the advice names the direction (camera frame) in which the poses spread least among those two.
    """
    sigma = np.sqrt(np.diag(covariance))
    rotation_deg, translation_m = np.degrees(sigma[:3]), sigma[3:]
    spread = apex_cam_m.std(axis=0)  # x right, y down, z forward
    words = {0: "further left and right", 1: "higher and lower", 2: "nearer and farther"}
    axes = ("x (pitch)", "y (yaw)", "z (roll)")
    weakest = int(np.argmax(rotation_deg))
    perpendicular = [a for a in range(3) if a != weakest]
    direction = min(perpendicular, key=lambda a: spread[a])
    weakest_t = int(np.argmax(translation_m))
    return {
        "weakest_rotation_axis": axes[weakest],
        "weakest_translation_axis": "xyz"[weakest_t],
        "pose_spread_m": [float(v) for v in spread],
        "add_poses": words[direction],
        "advice": (
            f"rotation about camera {axes[weakest]} is the least certain ({rotation_deg[weakest]:.3f} deg 1-sigma); "
            f"the poses spread only {spread[direction]:.2f} m {words[direction].split(' and ')[0]}/{words[direction].split(' and ')[1]}: "
            f"add poses {words[direction]}"
        ),
    }


def _spherical_jacobian(x: np.ndarray, R0: np.ndarray, apex_cam_m: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """(3K, 6) derivatives of the whitened spherical residuals of ``q_k = R^T (apex_k - t)``, ``R = Rod(x[:3]) R0``,
    ``t = x[3:]``, by x; rows per point range, azimuth, elevation, each over its ``sigma`` (K, 3)."""
    rotation, d_rotation = cv2.Rodrigues(np.asarray(x[:3], dtype=np.float64).reshape(3, 1))  # d_rotation[j]: dRod/dx_j, row-major
    R = rotation @ R0
    offset = apex_cam_m - x[3:]  # (K, 3)
    q = offset @ R  # (K, 3) the apexes in the radar frame
    dq = np.empty((len(q), 3, 6))
    for j in range(3):  # dq/dx_j = R0^T (dRod/dx_j)^T (apex - t)
        dq[:, :, j] = offset @ (d_rotation[j].reshape(3, 3) @ R0)
    dq[:, :, 3:] = -R.T
    x_, y_, z_ = q.T
    horizontal2 = x_**2 + y_**2
    range2 = horizontal2 + z_**2
    r, horizontal = np.sqrt(range2), np.sqrt(horizontal2)
    d_spherical = np.zeros((len(q), 3, 3))  # d(range, azimuth, elevation) / dq
    d_spherical[:, 0] = q / r[:, None]
    d_spherical[:, 1, 0], d_spherical[:, 1, 1] = -y_ / horizontal2, x_ / horizontal2
    d_spherical[:, 2, 0], d_spherical[:, 2, 1] = -x_ * z_ / (range2 * horizontal), -y_ * z_ / (range2 * horizontal)
    d_spherical[:, 2, 2] = horizontal / range2
    return ((d_spherical @ dq) / sigma[:, :, None]).reshape(-1, 6)


def leave_one_out_px(poses: list[FusedPose], solution: MLSolution, camera, target) -> np.ndarray:
    """Held-out reprojection error (K,) px of each inlier pose: T refitted without it (board poses fixed)."""
    from scipy.optimize import least_squares

    offset = target.reflector_offset_m
    index = np.flatnonzero(solution.inliers)
    apex = np.array([apex_in_camera(solution.T_cam_board[k], offset) for k in index])
    radar_sph = np.array([poses[k].radar_spherical for k in index])
    sigma = np.array([solution.sigma_spherical / np.sqrt(len(poses[k].radar_frames_spherical)) for k in index])
    R0, t0 = solution.T_cam_radar[:3, :3], solution.T_cam_radar[:3, 3]
    out = np.full(len(poses), np.nan)
    for held in range(len(index)):
        keep = np.arange(len(index)) != held

        def residual(x):
            R = _rodrigues(x[:3]) @ R0
            predicted = cartesian_to_spherical((apex[keep] - x[3:]) @ R)
            return (spherical_difference(predicted, radar_sph[keep]) / sigma[keep]).ravel()

        def jacobian(x):
            return _spherical_jacobian(x, R0, apex[keep], sigma[keep])

        fit = least_squares(residual, np.concatenate([np.zeros(3), t0]), jac=jacobian, method="lm")
        T = make_transform(_rodrigues(fit.x[:3]) @ R0, fit.x[3:])
        point = spherical_to_cartesian(*radar_sph[held])
        projected = cv2.projectPoints(transform_points(T, point[None]), np.zeros(3), np.zeros(3), camera.camera_matrix, camera.dist_coeffs)[0].reshape(2)
        observed = cv2.projectPoints(apex[held][None], np.zeros(3), np.zeros(3), camera.camera_matrix, camera.dist_coeffs)[0].reshape(2)
        out[index[held]] = float(np.linalg.norm(projected - observed))
    return out
