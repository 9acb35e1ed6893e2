"""Session pipeline: read a session, extract features pose by pose, solve, collect the result."""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from caal.calibration import FeatureNotFound
from caal.calibration.camera_features import ChessboardDetection, detect_chessboard
from caal.calibration.radar_features import ReflectorDetection, extract_reflector, filter_points
from caal.calibration.solver import solve_extrinsic
from caal.config import CalibrationConfig
from caal.errors import CaalError
from caal.calibration.ml import FusedPose, apex_in_camera, board_pose, fuse_corners, fuse_radar, leave_one_out_px, observability, solve_ml
from caal.geometry import invert_transform, project_points, spherical_to_cartesian, transform_points
from caal.io.extrinsics import ExtrinsicsRecord, PoseRecord
from caal.io.session import PoseFrames, Session, read_image_gray, read_radar_csv, read_session
from caal.metrics import mean_reprojection_error, rms_reprojection_error


@dataclass
class PoseObservation:
    """What one pose contributed (features found), or why it could not."""

    pose: PoseFrames
    image_path: Path | None = None
    radar_path: Path | None = None
    chessboard: ChessboardDetection | None = None
    reflector: ReflectorDetection | None = None
    radar_frame: np.ndarray | None = None
    reason: str | None = None
    residual_px: np.ndarray | None = None
    #: the correspondence the solver used: image point (2,) px and radar point (3,) m
    image_point_px: np.ndarray | None = None
    radar_point_m: np.ndarray | None = None
    #: all frames of the pose fused (method "ml")
    fused: FusedPose | None = None
    #: why no radar frame of the pose gave a reflector cluster (method "ml" still tries to re-associate)
    radar_problem: str | None = None

    @property
    def usable(self) -> bool:
        return self.reason is None and self.image_point_px is not None and self.radar_point_m is not None


@dataclass
class CalibrationResult:
    session: Session
    config: CalibrationConfig
    T_cam_radar: np.ndarray
    observations: list[PoseObservation]
    mre_px: float
    rmse_px: float
    #: wall seconds per stage: read, decode, corners, radar, solve
    timings_s: dict = field(default_factory=dict)
    covariance: np.ndarray | None = None
    extra: dict = field(default_factory=dict)

    @property
    def used(self) -> list[PoseObservation]:
        return [o for o in self.observations if o.usable]

    def to_record(self) -> ExtrinsicsRecord:
        loo = self.extra.get("leave_one_out_px", {})
        poses = [
            PoseRecord(
                o.pose.pose_id,
                o.usable,
                o.reason,
                None if o.residual_px is None or not o.usable else float(np.linalg.norm(o.residual_px)),
                loo.get(o.pose.pose_id),
            )
            for o in self.observations
        ]
        extra = {k: v for k, v in self.extra.items() if k != "leave_one_out_px"}
        return ExtrinsicsRecord(self.T_cam_radar, self.mre_px, self.rmse_px, poses, self.config.method, self.covariance, extra)


def _nearest_radar(pose: PoseFrames, stamp_ns: int) -> Path:
    offsets = np.abs(np.asarray(pose.radar_stamps_ns, dtype=np.int64) - stamp_ns)
    return pose.radar_paths[int(np.argmin(offsets))]


def extract_pose(pose: PoseFrames, session: Session, config: CalibrationConfig, timings: dict) -> PoseObservation:
    """Features of one pose with the paper's rule: its first image and the radar frame nearest to it.

    Unreadable files raise CaalError (the session is broken); a feature that is not found only marks the
    pose as skipped.
    """
    obs = PoseObservation(pose)
    if pose.problem:
        obs.reason = pose.problem
        return obs
    obs.image_path = pose.image_paths[0]
    obs.radar_path = _nearest_radar(pose, pose.image_stamps_ns[0])
    start = time.perf_counter()
    gray = read_image_gray(obs.image_path)
    timings["decode"] += time.perf_counter() - start
    expected = (session.camera.height_px, session.camera.width_px)
    if gray.shape != expected:
        raise CaalError(f"image is {gray.shape[1]}x{gray.shape[0]}, camera.yaml says {expected[1]}x{expected[0]}", obs.image_path)
    start = time.perf_counter()
    obs.radar_frame = read_radar_csv(obs.radar_path)
    timings["decode"] += time.perf_counter() - start
    try:
        start = time.perf_counter()
        obs.chessboard = detect_chessboard(gray, session.target.inner_corners, config.camera)
        timings["corners"] += time.perf_counter() - start
        start = time.perf_counter()
        obs.reflector = extract_reflector(obs.radar_frame, config.radar)
        timings["radar"] += time.perf_counter() - start
    except FeatureNotFound as exc:
        timings["corners" if obs.chessboard is None else "radar"] += time.perf_counter() - start
        obs.reason = exc.reason
        return obs
    obs.image_point_px = obs.chessboard.center_px
    obs.radar_point_m = obs.reflector.point_radar_m
    return obs


def extract_pose_all_frames(pose: PoseFrames, session: Session, config: CalibrationConfig, timings: dict) -> PoseObservation:
    """Features of every image and radar frame of a pose, fused (method "ml")."""
    obs = PoseObservation(pose)
    if pose.problem:
        obs.reason = pose.problem
        return obs
    expected = (session.camera.height_px, session.camera.width_px)
    detections, reasons = [], []
    for path in pose.image_paths:
        start = time.perf_counter()
        gray = read_image_gray(path)
        timings["decode"] += time.perf_counter() - start
        if gray.shape != expected:
            raise CaalError(f"image is {gray.shape[1]}x{gray.shape[0]}, camera.yaml says {expected[1]}x{expected[0]}", path)
        start = time.perf_counter()
        try:
            detection = detect_chessboard(gray, session.target.inner_corners, config.camera)
            detections.append(detection)
            if obs.chessboard is None:
                obs.chessboard, obs.image_path = detection, path
        except FeatureNotFound as exc:
            reasons.append(exc.reason)
        timings["corners"] += time.perf_counter() - start
    points, detections_per_frame = [], []
    for path in pose.radar_paths:
        start = time.perf_counter()
        frame = read_radar_csv(path)
        timings["decode"] += time.perf_counter() - start
        start = time.perf_counter()
        if obs.radar_frame is None:
            obs.radar_path, obs.radar_frame = path, frame
        # static detections in range, any RCS: the ML method re-picks the reflector among them once the
        # camera predicts where it is
        static = filter_points(frame, replace(config.radar, rcs_min_dbsm=-np.inf))
        detections_per_frame.append(frame[static][:, [0, 1, 2, 4]])
        try:
            reflector = extract_reflector(frame, config.radar)
            points.append(reflector.point_radar_m)
            if obs.reflector is None:
                obs.reflector, obs.radar_path, obs.radar_frame = reflector, path, frame
        except FeatureNotFound as exc:
            reasons.append(exc.reason)
        timings["radar"] += time.perf_counter() - start
    if not detections:
        obs.reason = reasons[0] if reasons else "no features"
        return obs
    if not points and not any(len(d) for d in detections_per_frame):
        obs.reason = reasons[0] if reasons else "no radar frame"
        return obs
    camera = session.camera
    corners = fuse_corners([d.corners_px for d in detections])
    if points:
        radar_spherical, frames = fuse_radar(np.array(points), config.robust.frame_consensus_m)
    else:
        # no frame had a reflector cluster (weak reflector): the camera-guided re-association may find it
        radar_spherical, frames = np.full(3, np.nan), np.zeros((0, 3))
        obs.radar_problem = reasons[0] if reasons else "no reflector cluster"
    T_cam_board = board_pose(corners, session.target.corner_grid_board_m(), camera.camera_matrix, camera.dist_coeffs)
    obs.fused = FusedPose(corners, len(detections), radar_spherical, frames, T_cam_board, detections_per_frame)
    return obs


def calibrate_session(
    session_dir: str | Path, config: CalibrationConfig | None = None, progress: bool = True
) -> CalibrationResult:
    """Calibrate ``T_cam_radar`` from a session folder (DESIGN.md layout).

    ``config.method`` "ml" (default) uses every frame, the board pose and the reflector apex, weights
    by the measurement noise, rejects outlier poses and reports a covariance (:mod:`caal.calibration.ml`);
    "paper" is the paper's method (first image, nearest radar frame, Eq. 12).

    ``progress`` shows a bar on an interactive terminal (never when stderr is not a TTY).

    Raises
    ------
    CaalError
        On unreadable or malformed files, too few usable poses, or degenerate geometry.
    """
    config = config or CalibrationConfig()
    timings = {"read": 0.0, "decode": 0.0, "corners": 0.0, "radar": 0.0, "solve": 0.0}
    start = time.perf_counter()
    session = read_session(session_dir, config.pairing.max_time_offset_s)
    timings["read"] = time.perf_counter() - start
    observations = []
    extract = extract_pose_all_frames if config.method == "ml" else extract_pose
    # leave=False + the context manager: an error clears the bar instead of sharing its line
    with tqdm(session.poses, desc="poses", unit="pose", disable=None if progress else True, leave=False) as bar:
        for pose in bar:
            observations.append(extract(pose, session, config, timings))
    if config.method == "ml":
        return _solve_ml_session(session, config, observations, timings)
    used = [o for o in observations if o.usable]
    if len(used) < config.solver.min_poses:
        reasons = sorted({o.reason for o in observations if o.reason})
        detail = f"; skipped poses: {'; '.join(reasons)}" if reasons else ""
        raise CaalError(
            f"only {len(used)} of {len(observations)} poses have both features; "
            f"at least {config.solver.min_poses} are needed{detail}",
            session.root,
        )
    start = time.perf_counter()
    solution = solve_observations(used, session.camera, config, str(session.root))
    timings["solve"] = time.perf_counter() - start
    for obs, residual in zip(used, solution.residuals_px):
        obs.residual_px = residual
    return CalibrationResult(
        session,
        config,
        solution.T_cam_radar,
        observations,
        mean_reprojection_error(solution.residuals_px),
        rms_reprojection_error(solution.residuals_px),
        timings,
    )


def _solve_ml_session(session: Session, config: CalibrationConfig, observations: list[PoseObservation], timings: dict) -> CalibrationResult:
    candidates = [o for o in observations if o.reason is None and o.fused is not None]
    if len(candidates) < config.solver.min_poses:
        reasons = sorted({o.reason for o in observations if o.reason})
        detail = f"; skipped poses: {'; '.join(reasons)}" if reasons else ""
        raise CaalError(
            f"only {len(candidates)} of {len(observations)} poses have both features; at least {config.solver.min_poses} are needed{detail}",
            session.root,
        )
    start = time.perf_counter()
    fused = [o.fused for o in candidates]
    solution = solve_ml(fused, session.camera, session.target, config, str(session.root))
    fused = solution.poses
    for obs, pose in zip(candidates, fused):
        obs.fused = pose
    camera = session.camera
    offset = session.target.reflector_offset_m
    for k, obs in enumerate(candidates):
        apex = apex_in_camera(solution.T_cam_board[k], offset)
        obs.image_point_px = project_points(apex, camera.camera_matrix, camera.dist_coeffs)[0]
        obs.radar_point_m = spherical_to_cartesian(*obs.fused.radar_spherical)
        if not solution.inliers[k] and not obs.fused.has_radar:
            obs.reason = f"{obs.radar_problem}; no radar detection where the camera puts the apex either"
        elif not solution.inliers[k]:
            worst = float(np.abs(solution.whitened_radar_residuals[k]).max())
            predicted = transform_points(invert_transform(solution.T_cam_radar), apex[None])[0]
            obs.reason = (
                f"outlier: the radar reflector is {np.linalg.norm(predicted - obs.radar_point_m):.2f} m from where the camera "
                f"puts the apex ({worst:.0f} sigma); another object probably won the radar cluster"
            )
    used = [o for o in candidates if o.usable]
    for obs in candidates:
        if obs.fused.has_radar:
            obs.residual_px = obs.image_point_px - project_points(obs.radar_point_m, camera.camera_matrix, camera.dist_coeffs, solution.T_cam_radar)[0]
    residuals = np.array([o.residual_px for o in used])
    apex_cam = np.array([apex_in_camera(solution.T_cam_board[k], offset) for k in np.flatnonzero(solution.inliers)])
    extra = {
        "chi2_per_dof": solution.chi2_per_dof,
        "board_scale": solution.extra["board_scale"],
        "noise": {
            "source": solution.noise_source,
            "range_sigma_m": float(solution.sigma_spherical[0]),
            "azimuth_sigma_deg": float(np.degrees(solution.sigma_spherical[1])),
            "elevation_sigma_deg": float(np.degrees(solution.sigma_spherical[2])),
            "corner_sigma_px": solution.sigma_corner_px,
            "radar_frames_used": solution.extra["radar_frames_used"],
            "radar_frames_available": solution.extra["radar_frames_available"],
        },
        "observability": observability(solution.covariance, apex_cam),
    }
    if config.robust.leave_one_out:
        loo = leave_one_out_px(fused, solution, camera, session.target)
        extra["leave_one_out_px"] = {o.pose.pose_id: float(v) for o, v in zip(candidates, loo) if np.isfinite(v)}
        values = np.array(list(extra["leave_one_out_px"].values()))
        extra["leave_one_out_mre_px"] = float(values.mean()) if len(values) else None
    timings["solve"] = time.perf_counter() - start
    return CalibrationResult(
        session, config, solution.T_cam_radar, observations, mean_reprojection_error(residuals), rms_reprojection_error(residuals), timings,
        solution.covariance, extra,
    )


def solve_observations(observations: list[PoseObservation], camera, config: CalibrationConfig, source: str | None = None):
    """Solve ``T_cam_radar`` with the paper's objective (Eq. 12) from usable observations' correspondences."""
    usable = [o for o in observations if o.usable]
    points = np.array([o.radar_point_m for o in usable]).reshape(-1, 3)
    pixels = np.array([o.image_point_px for o in usable]).reshape(-1, 2)
    return solve_extrinsic(points, pixels, camera.camera_matrix, camera.dist_coeffs, config.solver, source)


def reprojection_residuals(observations: list[PoseObservation], T_cam_radar: np.ndarray, camera) -> np.ndarray:
    """Residuals (K, 2) of usable observations under ``T_cam_radar`` (e.g. for held-out poses)."""
    usable = [o for o in observations if o.usable]
    if not usable:
        return np.zeros((0, 2))
    points = np.array([o.radar_point_m for o in usable])
    pixels = np.array([o.image_point_px for o in usable])
    return pixels - project_points(points, camera.camera_matrix, camera.dist_coeffs, T_cam_radar)
