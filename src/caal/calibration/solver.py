"""Extrinsic solver (paper Eqs. 8-12): automatic initial guess, then Levenberg-Marquardt."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.optimize import least_squares

from caal.config import SolverConfig
from caal.errors import CaalError
from caal.geometry import make_transform, transform_points


@dataclass
class ExtrinsicSolution:
    """Result of :func:`solve_extrinsic`.

    Attributes
    ----------
    T_cam_radar : (4, 4)
    residuals_px : (K, 2) observed minus projected pixels
    """

    T_cam_radar: np.ndarray
    residuals_px: np.ndarray


def _project(x: np.ndarray, points_radar_m, camera_matrix, dist_coeffs, jacobian: bool = False):
    pixels, jac = cv2.projectPoints(points_radar_m, x[:3].copy(), x[3:].copy(), camera_matrix, dist_coeffs)
    return (pixels.reshape(-1, 2), jac[:, :6]) if jacobian else pixels.reshape(-1, 2)


def check_geometry(points_radar_m: np.ndarray, config: SolverConfig, source: str | None = None) -> None:
    """Refuse correspondence sets that cannot fix six degrees of freedom.

    Raises CaalError when there are fewer than ``config.min_poses`` points or they lie nearly on one
    line (second singular value of the centred points below ``min_spread_ratio`` of the first).
    """
    count = len(points_radar_m)
    if count < config.min_poses:
        raise CaalError(f"only {count} usable poses; at least {config.min_poses} are needed", source)
    singular = np.linalg.svd(points_radar_m - points_radar_m.mean(axis=0), compute_uv=False)
    if singular[0] <= 0 or singular[1] / singular[0] < config.min_spread_ratio:
        raise CaalError(
            f"degenerate geometry: the {count} reflector positions lie nearly on one line "
            f"(spread ratio {singular[1] / max(singular[0], 1e-12):.3f} < {config.min_spread_ratio}); "
            "move the target sideways and up/down between poses",
            source,
        )


def initial_guess(points_radar_m: np.ndarray, pixels: np.ndarray, camera_matrix, dist_coeffs) -> np.ndarray:
    """PnP initial guess (6,) = rvec, t: SQPnP, EPnP as a second opinion; the lower reprojection wins."""
    candidates = []
    for flag in (cv2.SOLVEPNP_SQPNP, cv2.SOLVEPNP_EPNP):
        if flag == cv2.SOLVEPNP_EPNP and len(points_radar_m) < 4:
            continue
        try:
            ok, rvec, tvec = cv2.solvePnP(points_radar_m, pixels, camera_matrix, dist_coeffs, flags=flag)
        except cv2.error:
            continue
        if ok:
            x = np.concatenate([rvec.ravel(), tvec.ravel()])
            if np.all(np.isfinite(x)):
                error = np.linalg.norm(_project(x, points_radar_m, camera_matrix, dist_coeffs) - pixels, axis=1)
                candidates.append((float(np.mean(error)), x))
    if not candidates:
        raise CaalError("no initial guess: PnP failed on the correspondences")
    return min(candidates, key=lambda c: c[0])[1]


def solve_extrinsic(
    points_radar_m: np.ndarray,
    pixels: np.ndarray,
    camera_matrix: np.ndarray,
    dist_coeffs: np.ndarray,
    config: SolverConfig | None = None,
    source: str | None = None,
) -> ExtrinsicSolution:
    """Minimise the summed squared reprojection error (Eq. 12) over axis-angle + translation.

    Parameters
    ----------
    points_radar_m : (K, 3) reflector positions ``d_center``, radar frame
    pixels : (K, 2) image centres ``c_center`` (distorted pixel coordinates)
    camera_matrix : (3, 3), dist_coeffs : (5,)
    """
    config = config or SolverConfig()
    points_radar_m = np.ascontiguousarray(points_radar_m, dtype=np.float64).reshape(-1, 3)
    pixels = np.ascontiguousarray(pixels, dtype=np.float64).reshape(-1, 2)
    check_geometry(points_radar_m, config, source)
    x0 = initial_guess(points_radar_m, pixels, camera_matrix, dist_coeffs)

    def residual(x):
        return (_project(x, points_radar_m, camera_matrix, dist_coeffs) - pixels).ravel()

    def jacobian(x):
        return _project(x, points_radar_m, camera_matrix, dist_coeffs, jacobian=True)[1]

    fit = least_squares(residual, x0, jac=jacobian, method="lm", max_nfev=config.max_iterations * 10)
    T_cam_radar = make_transform(fit.x[:3], fit.x[3:])
    if np.any(transform_points(T_cam_radar, points_radar_m)[:, 2] <= 0):
        raise CaalError("the solution puts reflector positions behind the camera; check the correspondences", source)
    residuals = pixels - _project(fit.x, points_radar_m, camera_matrix, dist_coeffs)
    return ExtrinsicSolution(T_cam_radar, residuals)
