"""``caal check``: score an existing extrinsic on ordinary drive data, without a target.

On a correct extrinsic, the radar points of objects fall inside the objects' instance masks. Points of
moving objects (ego-motion-compensated Doppler) are objects by definition. A radar that publishes raw
Doppler only is compensated here, with the radar velocity its static points give (:mod:`caal.ego_motion`).
A radar without Doppler is refused: strong returns, the only other evidence, are walls and poles behind
the objects as often as the objects (on simulated drives they flag 90 % of correct extrinsics, with
corrections 0.6 deg off). A rotation error of the extrinsic
moves them all the same way out of the masks. ``check_extrinsic`` finds the small rotation ``omega``
(about the camera axes, applied as ``R' = exp(omega) R``, DESIGN.md's convention) that brings them back,
by maximum likelihood: a point lands where the radar's angular noise puts it around a place inside a mask,
or anywhere (clutter, ghosts, missed instances), so its cost is

    c_i(omega) = -log(floor + (1 - floor) * (G * M_f)(project(R' p_i + t)))

with ``M_f`` frame f's union of masks, ``G`` a Gaussian of the radar's azimuth and elevation noise in
pixels (image x and y) and ``floor`` the likelihood of a point anywhere. The floor makes far points
count the same wherever they are: clutter and ghosts beside the masks do not pull the estimate (the
distance-to-mask cost of earlier versions let them, biasing pitch and roll by 0.1-0.3 deg and raising
false alarms). A coarse grid over pitch and yaw starts a simplex search. Frames are independent
observations, so the covariance is the sandwich (frame-clustered) estimate ``H^-1 (sum_f g_f g_f^T) H^-1``.
A drift is flagged when the one-sided 95 % lower bound of the correction's size exceeds ``min_drift_deg``.
Translation is not estimated: at the ranges of traffic, centimetres move a point by a pixel or less, and
the masks' own errors bias a translation fit by more than the 5 cm one would want to detect.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.optimize import minimize

from caal.ego_motion import compensate, estimate_ego_velocity
from caal.geometry import make_transform, matrix_to_rvec, rvec_to_matrix
from caal.model import CameraModel

#: the one-sided 95 % quantile of a normal
_ONE_SIDED_95 = 1.645
#: the step of the cost's finite-difference curvature, deg (a few pixels at the image's focal length)
_CURVATURE_STEP_DEG = 0.1


@dataclass
class CheckConfig:
    """Settings of ``caal check``."""

    #: moving points: |ego-compensated radial velocity| at least this, m/s
    moving_mps: float = 1.0
    #: likelihood maps are computed at this many pixels across (the image scaled down)
    map_width_px: int = 480
    #: the radar's angular noise (1-sigma, deg), blurring where a point lands about the mask it belongs to:
    #: azimuth along image x, elevation along image y (a radar mounted about level); imaging radars
    #: measure elevation worse than azimuth
    azimuth_sigma_deg: float = 0.5
    elevation_sigma_deg: float = 1.0
    #: the likelihood of a point that belongs to no mask (clutter, ghosts, missed instances), relative to
    #: one well inside a mask: the cost of a point far from every mask, whatever the distance
    outlier_floor: float = 0.4
    #: coarse search over pitch and yaw: +-range, step, deg
    grid_range_deg: float = 3.0
    grid_step_deg: float = 0.5
    #: a drift is flagged when the correction's one-sided 95 % lower bound is at least this, deg
    min_drift_deg: float = 0.2
    #: frames used at most (spread over the drive)
    max_frames: int = 300
    #: a frame needs this many candidate points in view
    min_points_per_frame: int = 3


@dataclass
class CheckFrame:
    """One frame's evidence: candidate radar points and the cost of landing at each place of its image.

    Attributes
    ----------
    frame_id : str
    points_radar_m : (K, 3) candidate points (moving), radar frame
    cost_map : (h, w) float32, a point's cost (negative log-likelihood) at each map pixel, at ``scale``
    inside_map : (h, w) uint8, 1 inside a mask
    scale : map pixels per image pixel
    """

    frame_id: str
    points_radar_m: np.ndarray
    cost_map: np.ndarray
    inside_map: np.ndarray
    scale: float


@dataclass
class CheckResult:
    """The verdict on an extrinsic.

    Attributes
    ----------
    correction_rvec : (3,) rad, the rotation about the camera axes that best fits: ``R_better = exp(c) R``
    covariance : (3, 3) rad^2 of ``correction_rvec``
    drift_deg : |correction|, deg
    lower_deg : its one-sided 95 % lower bound, deg
    sigma_deg : (3,) 1-sigma about the camera x, y, z axes, deg
    flagged : the extrinsic has drifted (see the module docstring)
    inside_before, inside_after : share of the candidate points inside a mask with the given and the corrected extrinsic
    T_cam_radar_corrected : (4, 4)
    frames, points : evidence used
    """

    correction_rvec: np.ndarray
    covariance: np.ndarray
    drift_deg: float
    lower_deg: float
    sigma_deg: np.ndarray
    flagged: bool
    inside_before: float
    inside_after: float
    T_cam_radar_corrected: np.ndarray
    frames: int
    points: int
    #: warnings: what limits the verdict
    notes: list[str] = field(default_factory=list)
    #: what was done to the data on the way (e.g. Doppler compensated)
    info: list[str] = field(default_factory=list)

    def summary(self) -> str:
        sigma = ", ".join(f"{s:.3f}" for s in self.sigma_deg)
        axes = ", ".join(f"{np.degrees(c):+.3f}" for c in self.correction_rvec)
        verdict = "DRIFT: the extrinsic no longer fits" if self.flagged else "no drift detected"
        return (f"{verdict}: correction {self.drift_deg:.3f} deg (95 % lower bound {max(self.lower_deg, 0.0):.3f} deg; about camera x, y, z: {axes} deg; 1-sigma {sigma} deg) "
                f"from {self.points} radar points in {self.frames} frames; points inside a mask {100 * self.inside_before:.1f} % "
                f"-> {100 * self.inside_after:.1f} % corrected")


def compensated_velocity(xyz_radar_m: np.ndarray, velocity_mps: np.ndarray | None, velocity_compensated_mps: np.ndarray | None,
                         rng: np.random.Generator | None = None) -> tuple[np.ndarray | None, float | None]:
    """(N,) the scan's ego-motion-compensated radial velocity and, when caal had to compensate it, the radar's
    speed (m/s; else None). A scan with only raw Doppler (most ROS drivers) is compensated with the radar
    velocity its static points give (:mod:`caal.ego_motion`): without it every static point seen from a
    moving car looks moving. None when the scan has no Doppler or no static majority."""
    if velocity_compensated_mps is not None or velocity_mps is None:
        return velocity_compensated_mps, None
    ego = estimate_ego_velocity(xyz_radar_m, velocity_mps, rng)
    if ego is None:
        return None, None
    return compensate(xyz_radar_m, velocity_mps, ego.velocity_radar_mps), float(np.linalg.norm(ego.velocity_radar_mps))


def candidate_points(velocity_compensated_mps: np.ndarray | None, config: CheckConfig) -> np.ndarray | None:
    """Boolean (N,) of the points that should lie in a mask: the moving ones (ego-compensated radial velocity
    at least ``moving_mps``); None without a compensated velocity."""
    if velocity_compensated_mps is None:
        return None
    return np.abs(velocity_compensated_mps) >= config.moving_mps


def cost_map(union_mask: np.ndarray, focal_px: float, config: CheckConfig) -> tuple[np.ndarray, np.ndarray, float]:
    """A point's cost at each place, the masks, and the maps' scale (map px per image px), on maps
    ``config.map_width_px`` wide.

    union_mask : (H, W) bool, the frame's masks together; focal_px : the camera's focal length, px.
    The cost is ``-log(floor + (1 - floor) * blurred)``, ``blurred`` the mask convolved with the radar's
    angular noise in pixels (see the module docstring): 0 deep inside a mask, ``-log(floor)`` far from all.
    """
    height, width = union_mask.shape
    scale = min(1.0, config.map_width_px / width)
    size = (max(1, round(width * scale)), max(1, round(height * scale)))
    small = (cv2.resize(union_mask.astype(np.uint8) * 255, size, interpolation=cv2.INTER_AREA) > 127).astype(np.uint8)
    sigma_x = max(0.3, focal_px * np.radians(config.azimuth_sigma_deg) * scale)
    sigma_y = max(0.3, focal_px * np.radians(config.elevation_sigma_deg) * scale)
    blurred = cv2.GaussianBlur(small.astype(np.float32), (0, 0), sigmaX=sigma_x, sigmaY=sigma_y, borderType=cv2.BORDER_CONSTANT)
    floor = config.outlier_floor
    return (-np.log(floor + (1.0 - floor) * np.clip(blurred, 0.0, 1.0))).astype(np.float32), small, scale


def prepare_frame(frame_id: str, xyz_radar_m, velocity_compensated_mps, masks, focal_px: float, config: CheckConfig) -> CheckFrame | None:
    """A frame's candidate points and the cost map of its masks (an :class:`InstanceMasks`; ``focal_px`` the
    camera's), or None without a compensated velocity, with fewer than ``min_points_per_frame`` candidates or
    without a mask."""
    chosen = candidate_points(velocity_compensated_mps, config)
    if chosen is None or chosen.sum() < config.min_points_per_frame or len(masks) == 0:
        return None
    union = np.zeros(masks.size, dtype=bool)
    for j in range(len(masks)):
        union |= masks.decode(j) > 0
    cost, inside, scale = cost_map(union, focal_px, config)
    return CheckFrame(frame_id, np.asarray(xyz_radar_m, dtype=float)[chosen], cost, inside, scale)


class _Evidence:
    """All frames' candidate points, projected with a corrected rotation and looked up in their frames' maps."""

    def __init__(self, frames: list[CheckFrame], T_cam_radar: np.ndarray, camera: CameraModel, config: CheckConfig):
        self.frames, self.camera, self.config = frames, camera, config
        self.R, self.t = T_cam_radar[:3, :3], T_cam_radar[:3, 3]
        self.far_cost = float(-np.log(config.outlier_floor))

    def _lookup(self, omega: np.ndarray, maps: str, outside: float, interpolation: int) -> list[np.ndarray]:
        """Per frame, (K,) the value of each point's place on the frame's ``maps`` (``outside`` off the image or behind the camera)."""
        R = rvec_to_matrix(omega) @ self.R
        out = []
        for frame in self.frames:
            cam = frame.points_radar_m @ R.T + self.t
            value = np.full(len(cam), outside, np.float32)
            front = cam[:, 2] > 0.5
            if front.any():
                pixels = self.camera.project(cam[front])
                map_xy = ((pixels + 0.5) * frame.scale - 0.5).astype(np.float32).reshape(1, -1, 2)
                value[front] = cv2.remap(getattr(frame, maps).astype(np.float32, copy=False), map_xy[..., 0], map_xy[..., 1], interpolation,
                                         borderMode=cv2.BORDER_CONSTANT, borderValue=outside).ravel()
            out.append(value)
        return out

    def frame_costs(self, omega: np.ndarray) -> np.ndarray:
        """(F,) each frame's cost (its points' negative log-likelihoods summed)."""
        return np.array([c.sum(dtype=float) for c in self._lookup(omega, "cost_map", self.far_cost, cv2.INTER_LINEAR)])

    def cost(self, omega: np.ndarray) -> float:
        return float(self.frame_costs(omega).sum())

    def inside_share(self, omega: np.ndarray) -> tuple[float, int]:
        """The share of the points that land inside a mask, and their number."""
        inside = np.concatenate(self._lookup(omega, "inside_map", 0.0, cv2.INTER_NEAREST))
        return float(np.mean(inside > 0.5)), len(inside)


def check_extrinsic(frames: list[CheckFrame], T_cam_radar: np.ndarray, camera: CameraModel, config: CheckConfig | None = None) -> CheckResult:
    """Judge ``T_cam_radar`` (4, 4) by its frames' evidence (see the module docstring).

    Raises
    ------
    ValueError
        With fewer than 10 usable frames (too little evidence to judge).
    """
    config = config or CheckConfig()
    if len(frames) < 10:
        raise ValueError(f"only {len(frames)} frames have moving radar points and masks; at least 10 are needed")
    evidence = _Evidence(frames, T_cam_radar, camera, config)
    # coarse: pitch (camera x) and yaw (camera y) shift the points most; roll starts at 0
    steps = np.radians(np.arange(-config.grid_range_deg, config.grid_range_deg + 1e-9, config.grid_step_deg))
    start = min(((evidence.cost(np.array([a, b, 0.0])), a, b) for a in steps for b in steps))[1:]
    # the cost is piecewise smooth (bilinear maps): a simplex search, not derivatives
    simplex = np.array([start[0], start[1], 0.0]) + np.vstack([np.zeros(3), np.eye(3)]) * np.radians(config.grid_step_deg / 2)
    fit = minimize(evidence.cost, simplex[0], method="Nelder-Mead", options={"initial_simplex": simplex, "xatol": np.radians(0.002), "fatol": 1e-3, "maxiter": 400})
    omega = fit.x
    # sandwich covariance with frames as clusters, from the cost's own curvature: H by finite differences
    # of the total cost, g_f each frame's gradient
    step = np.radians(_CURVATURE_STEP_DEG)
    eye = np.eye(3) * step
    H = np.zeros((3, 3))
    c0 = evidence.cost(omega)
    for i in range(3):
        for j in range(i, 3):
            if i == j:
                H[i, i] = (evidence.cost(omega + eye[i]) - 2 * c0 + evidence.cost(omega - eye[i])) / step**2
            else:
                H[i, j] = H[j, i] = (evidence.cost(omega + eye[i] + eye[j]) - evidence.cost(omega + eye[i] - eye[j])
                                     - evidence.cost(omega - eye[i] + eye[j]) + evidence.cost(omega - eye[i] - eye[j])) / (4 * step**2)
    scores = np.column_stack([(evidence.frame_costs(omega + e) - evidence.frame_costs(omega - e)) / (2 * step) for e in eye])
    notes = []
    eigenvalues = np.linalg.eigvalsh(H)
    if eigenvalues.min() <= 0:
        notes.append("the evidence does not constrain every rotation axis (the cost is flat along one)")
        H = H + np.eye(3) * max(1e-9, abs(eigenvalues.min()) + 1e-6 * abs(eigenvalues.max()))
    H_inv = np.linalg.inv(H)
    F = len(frames)
    covariance = H_inv @ (scores.T @ scores) @ H_inv * F / max(F - 1, 1)
    drift_deg = float(np.degrees(np.linalg.norm(omega)))
    # flagged when even the one-sided 95 % lower bound of the drift's size exceeds min_drift_deg
    direction = omega / max(np.linalg.norm(omega), 1e-12)
    sigma_along_deg = float(np.degrees(np.sqrt(max(direction @ covariance @ direction, 0.0))))
    lower_deg = drift_deg - _ONE_SIDED_95 * sigma_along_deg
    flagged = lower_deg >= config.min_drift_deg
    inside_before, points = evidence.inside_share(np.zeros(3))
    inside_after, _ = evidence.inside_share(omega)
    T_corrected = make_transform(rvec_to_matrix(omega) @ T_cam_radar[:3, :3], T_cam_radar[:3, 3])
    return CheckResult(omega, covariance, drift_deg, lower_deg, np.degrees(np.sqrt(np.abs(np.diag(covariance)))), bool(flagged), inside_before, inside_after,
                       T_corrected, len(frames), points, notes)


def check_source(source, masks_dir, config: CheckConfig | None = None, progress: bool = True):
    """Read a labeling source's frames (its calibration is the one judged) and their masks, and check.

    Returns (:class:`CheckResult`, the :class:`~caal.model.RigCalibration` checked, ``{frame_id: why}`` of
    the frames skipped).
    """
    from caal.errors import CaalError
    from caal.io.masks import read_frame_masks
    from caal.labeling.batch import existing_folder
    from caal.progress import progress as progress_bar

    config = config or CheckConfig()
    masks_dir = existing_folder(masks_dir, "masks folder")
    frame_ids = list(source.frame_ids())
    if len(frame_ids) > config.max_frames:
        frame_ids = [frame_ids[k] for k in np.unique(np.linspace(0, len(frame_ids) - 1, config.max_frames).round().astype(int))]
    frames, skipped, rig = [], {}, None
    compensated_here, speeds, without_doppler = 0, [], 0
    rng = np.random.default_rng(0)
    for frame_id, frame in progress_bar(source.read_frames(frame_ids), total=len(frame_ids), desc="check", unit="frame", enabled=progress):
        try:
            if isinstance(frame, CaalError):
                raise frame
            masks = read_frame_masks(masks_dir, frame.image_id, frame.image_size)
        except CaalError as exc:
            skipped[frame_id] = str(exc)
            continue
        rig = rig or frame.rig
        scan = frame.scan
        without_doppler += scan.velocity_mps is None and scan.velocity_compensated_mps is None
        velocity, speed = compensated_velocity(scan.xyz_radar_m, scan.velocity_mps, scan.velocity_compensated_mps, rng)
        if speed is not None:
            compensated_here += 1
            speeds.append(speed)
        prepared = prepare_frame(frame_id, scan.xyz_radar_m, velocity, masks, float(frame.rig.camera.camera_matrix[0, 0]), config)
        if prepared is not None:
            frames.append(prepared)
    if rig is None:
        raise CaalError("no frame could be read", getattr(source, "path", None))
    if without_doppler and len(frames) < 10:
        raise CaalError(f"{without_doppler} of the scans read have no Doppler velocity: caal check judges an extrinsic by the points of "
                        "moving objects and cannot tell them without it (strong returns alone are walls and poles as often as objects)",
                        getattr(source, "path", None))
    try:
        result = check_extrinsic(frames, rig.T_cam_radar, rig.camera, config)
    except ValueError as exc:
        raise CaalError(str(exc), getattr(source, "path", None)) from exc
    if compensated_here:
        result.info.append(f"the radar gives raw Doppler: {compensated_here} scans compensated for the radar's own motion, estimated from their "
                           f"static points (median speed {np.median(speeds):.1f} m/s)")
    return result, rig, skipped


def correction_yaml(result: CheckResult) -> dict:
    """check.yaml's content."""
    return {
        "drift_flagged": result.flagged,
        "drift_deg": result.drift_deg,
        "drift_lower_bound_deg": result.lower_deg,
        "correction_rvec": np.asarray(result.correction_rvec, float).tolist(),
        "correction_covariance": np.asarray(result.covariance, float).tolist(),
        "sigma_correction_deg": np.asarray(result.sigma_deg, float).tolist(),
        "inside_masks_before": result.inside_before,
        "inside_masks_after": result.inside_after,
        "frames": result.frames,
        "points": result.points,
        "T_cam_radar_corrected": np.asarray(result.T_cam_radar_corrected, float).tolist(),
        "rotation_rvec_corrected": matrix_to_rvec(result.T_cam_radar_corrected[:3, :3]).tolist(),
    }

