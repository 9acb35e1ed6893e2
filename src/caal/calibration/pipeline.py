"""Session pipeline: read a session, extract features pose by pose, solve, collect the result."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from caal.calibration import FeatureNotFound
from caal.calibration.camera_features import ChessboardDetection, detect_chessboard
from caal.calibration.radar_features import ReflectorDetection, extract_reflector
from caal.calibration.solver import solve_extrinsic
from caal.config import CalibrationConfig
from caal.errors import CaalError
from caal.geometry import project_points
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

    @property
    def usable(self) -> bool:
        return self.reason is None and self.chessboard is not None and self.reflector is not None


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

    @property
    def used(self) -> list[PoseObservation]:
        return [o for o in self.observations if o.usable]

    def to_record(self) -> ExtrinsicsRecord:
        poses = [
            PoseRecord(
                o.pose.pose_id,
                o.usable,
                o.reason,
                None if o.residual_px is None else float(np.linalg.norm(o.residual_px)),
            )
            for o in self.observations
        ]
        return ExtrinsicsRecord(self.T_cam_radar, self.mre_px, self.rmse_px, poses, self.config.method)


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


def calibrate_session(
    session_dir: str | Path, config: CalibrationConfig | None = None, progress: bool = True
) -> CalibrationResult:
    """Calibrate ``T_cam_radar`` from a session folder (DESIGN.md layout) with the paper's method.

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
    # leave=False + the context manager: an error clears the bar instead of sharing its line
    with tqdm(session.poses, desc="poses", unit="pose", disable=None if progress else True, leave=False) as bar:
        for pose in bar:
            observations.append(extract_pose(pose, session, config, timings))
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


def solve_observations(observations: list[PoseObservation], camera, config: CalibrationConfig, source: str | None = None):
    """Solve ``T_cam_radar`` from usable observations; returns an :class:`ExtrinsicSolution`."""
    usable = [o for o in observations if o.usable]
    points = np.array([o.reflector.point_radar_m for o in usable]).reshape(-1, 3)
    pixels = np.array([o.chessboard.center_px for o in usable]).reshape(-1, 2)
    return solve_extrinsic(points, pixels, camera.camera_matrix, camera.dist_coeffs, config.solver, source)


def reprojection_residuals(observations: list[PoseObservation], T_cam_radar: np.ndarray, camera) -> np.ndarray:
    """Residuals (K, 2) of usable observations under ``T_cam_radar`` (e.g. for held-out poses)."""
    usable = [o for o in observations if o.usable]
    if not usable:
        return np.zeros((0, 2))
    points = np.array([o.reflector.point_radar_m for o in usable])
    pixels = np.array([o.chessboard.center_px for o in usable])
    return pixels - project_points(points, camera.camera_matrix, camera.dist_coeffs, T_cam_radar)
