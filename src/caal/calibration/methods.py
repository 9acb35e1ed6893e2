"""Calibration methods, registered by name (``caal calibrate --method NAME``).

A method is one class: ``extract`` turns a pose's frames into a :class:`PoseObservation`, ``solve``
turns the observations into a :class:`CalibrationResult`. Randomness (RANSAC) comes in as ``rng``.
The heavy numerical modules are imported when a method runs, so listing the methods (the command
line's ``--help``) stays fast.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, ClassVar

import numpy as np

from caal.calibration.result import CalibrationResult
from caal.config import CalibrationConfig
from caal.errors import CaalError
from caal.geometry import invert_transform, project_points, spherical_to_cartesian, transform_points
from caal.metrics import mean_reprojection_error, rms_reprojection_error
from caal.registry import Registry

if TYPE_CHECKING:
    from caal.calibration.observations import CalibrationSession, PoseObservation

CALIBRATION_METHODS = Registry("calibration method")


class CalibrationMethod:
    """Base class: ``name``, ``summary``, ``extract`` and ``solve``."""

    name: ClassVar[str]
    summary: ClassVar[str]

    def extract(self, pose, session: CalibrationSession, config: CalibrationConfig, timings: dict, search=None) -> PoseObservation:
        """One pose's features; ``search`` (:class:`~caal.calibration.camera_features.BoardSearch`) carries
        what the previous poses' boards looked like, None starts afresh."""
        raise NotImplementedError

    def solve(self, session: CalibrationSession, config: CalibrationConfig, observations: list[PoseObservation], timings: dict, rng=None) -> CalibrationResult:
        raise NotImplementedError


def _too_few(observations: list[PoseObservation], count: int, config: CalibrationConfig, session: CalibrationSession) -> CaalError:
    reasons = sorted({o.reason for o in observations if o.reason})
    detail = f"; skipped poses: {'; '.join(reasons)}" if reasons else ""
    return CaalError(
        f"only {count} of {len(observations)} poses have both features; at least {config.solver.min_poses} are needed{detail}", session.root
    )


def solve_observations(observations: list[PoseObservation], camera, config: CalibrationConfig, source: str | None = None):
    """Solve ``T_cam_radar`` with the paper's objective (Eq. 12) from usable observations' correspondences."""
    from caal.calibration.solver import solve_extrinsic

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


@CALIBRATION_METHODS.register
class PaperMethod(CalibrationMethod):
    name = "paper"
    summary = "the paper's single-frame centre-to-strongest-point method (Algorithms 1-2, Eq. 12)"

    def extract(self, pose, session, config, timings, search=None):
        from caal.calibration.observations import extract_first_frames

        return extract_first_frames(pose, session, config, timings, search)

    def solve(self, session, config, observations, timings, rng=None):
        used = [o for o in observations if o.usable]
        if len(used) < config.solver.min_poses:
            raise _too_few(observations, len(used), config, session)
        start = time.perf_counter()
        solution = solve_observations(used, session.camera, config, str(session.root))
        timings["solve"] = time.perf_counter() - start
        for obs, residual in zip(used, solution.residuals_px):
            obs.residual_px = residual
        return CalibrationResult(
            session, config, solution.T_cam_radar, observations,
            mean_reprojection_error(solution.residuals_px), rms_reprojection_error(solution.residuals_px), timings,
        )


@CALIBRATION_METHODS.register
class MLMethod(CalibrationMethod):
    name = "ml"
    summary = "every frame, board pose + reflector apex, noise-weighted, robust, with covariance"

    def extract(self, pose, session, config, timings, search=None):
        from caal.calibration.observations import extract_all_frames

        return extract_all_frames(pose, session, config, timings, search)

    def solve(self, session, config, observations, timings, rng=None):
        from caal.calibration.ml import apex_in_camera, leave_one_out_px, observability, solve_ml

        candidates = [o for o in observations if o.reason is None and o.fused is not None]
        if len(candidates) < config.solver.min_poses:
            raise _too_few(observations, len(candidates), config, session)
        start = time.perf_counter()
        solution = solve_ml([o.fused for o in candidates], session.camera, session.target, config, str(session.root), rng)
        fused = solution.poses
        for obs, pose in zip(candidates, fused):
            obs.fused = pose
        camera = solution.camera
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
            **({"intrinsics": solution.extra["intrinsics"]} if "intrinsics" in solution.extra else {}),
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
            solution.covariance, extra, None if solution.camera is session.camera else solution.camera,
        )
