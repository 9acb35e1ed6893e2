"""Is a calibration plausible? Judged against the noise the method assumes, not against the corners alone.

A fit is **poor** when any of these holds:

- fewer than half of the poses (or fewer than :data:`MIN_USED_POSES`) were used: the skipped ones say why;
- method ``paper``: the reprojection RMSE is more than :data:`RESIDUAL_FACTOR` times what the radar's
  angular noise alone gives at the camera's focal length (``noise.azimuth_sigma_deg``,
  ``noise.elevation_sigma_deg``): the correspondences do not agree with one extrinsic;
- method ``ml``: the whitened residuals' χ²/dof exceeds :data:`CHI2_LIMIT`: the measurements disagree with
  the noise the fit estimated for them.

``caal calibrate`` still writes the result, marked ``quality: poor`` with the reasons, and exits with code
3 unless ``--accept-poor`` is given.
"""

from __future__ import annotations

import numpy as np

#: fewest used poses for a trustworthy extrinsic (6 DoF from 3D-2D points, with redundancy)
MIN_USED_POSES = 6
#: paper method: RMSE above this multiple of the angular-noise residual is implausible
RESIDUAL_FACTOR = 3.0
#: ml method: chi-square per degree of freedom above this is implausible (a consistent fit gives ~1)
CHI2_LIMIT = 4.0
#: the board's scale (camera) against the reflector's (radar) off by more than this share is flagged
SCALE_TOLERANCE = 0.05


def board_scale(observations, target, camera) -> tuple[float, float, int] | None:
    """How far apart the camera sees the poses' reflector apexes relative to the radar: the median over pose pairs
    of (distance between the apexes from the board's PnP pose) / (distance between the radar's reflector points),
    its standard error, and the poses used; None with fewer than 4 poses that have both features.

    Distances between poses do not depend on the extrinsic, so the ratio is 1 for any right calibration; a wrong
    ``square_size_m`` (or focal length) scales every camera distance by the same factor.
    """
    import cv2

    grid = target.corner_grid_board_m()
    camera_m, radar_m = [], []
    for obs in observations:
        board, reflector = obs.chessboard, obs.reflector
        if board is None or reflector is None:
            continue
        points = grid if board.corner_ids is None else grid[board.corner_ids]
        if len(points) < 4:
            continue
        ok, rvec, tvec = cv2.solvePnP(points, np.asarray(board.corners_px, np.float64).reshape(-1, 1, 2), camera.camera_matrix, camera.dist_coeffs,
                                      flags=cv2.SOLVEPNP_IPPE)
        if not ok:
            continue
        camera_m.append(cv2.Rodrigues(rvec)[0] @ [0.0, 0.0, target.reflector_offset_m] + tvec.ravel())
        radar_m.append(reflector.point_radar_m)
    count = len(camera_m)
    if count < 4:
        return None
    camera_m, radar_m = np.array(camera_m), np.array(radar_m)
    i, j = np.triu_indices(count, 1)
    radar_distance = np.linalg.norm(radar_m[i] - radar_m[j], axis=1)
    keep = radar_distance > 0.5  # near pairs: the radar's noise would dominate the ratio
    if keep.sum() < 6:
        return None
    ratios = np.linalg.norm(camera_m[i] - camera_m[j], axis=1)[keep] / radar_distance[keep]
    ratio = float(np.median(ratios))
    spread = 1.4826 * float(np.median(np.abs(ratios - ratio))) / np.sqrt(count)
    return ratio, spread, count


def scale_reason(observations, target, camera) -> str | None:
    """Why the board's size (target.yaml) disagrees with the radar's view of the poses, or None."""
    measured = board_scale(observations, target, camera)
    if measured is None:
        return None
    ratio, spread, count = measured
    if abs(ratio - 1) <= max(SCALE_TOLERANCE, 4 * spread):
        return None
    square_mm = 1000 * target.square_size_m
    return (f"the camera sees the {count} poses {ratio:.3f}x as far apart as the radar does: target.yaml's square_size_m "
            f"({square_mm:.1f} mm) is probably wrong - the printed squares would be {square_mm / ratio:.1f} mm; measure one and fix "
            f"square_size_m (or camera.yaml's focal length is {100 * (ratio - 1):+.0f} % off)")


def expected_residual_px(result) -> float:
    """RMS residual (px) the radar's angular noise alone produces at the camera's focal length."""
    noise = result.config.noise
    focal = float(np.mean(np.diag(result.camera.camera_matrix)[:2]))
    return focal * np.radians(np.hypot(noise.azimuth_sigma_deg, noise.elevation_sigma_deg))


def assess(result) -> list[str]:
    """The reasons a calibration result is implausible (empty when it looks right)."""
    reasons = []
    used, total = len(result.used), len(result.observations)
    if used < MIN_USED_POSES or 2 * used < total:
        skipped = sorted({o.reason.split(":")[0] for o in result.observations if o.reason})
        reasons.append(f"only {used} of {total} poses were used (skipped: {'; '.join(skipped)})")
    if result.config.method == "paper":
        expected = expected_residual_px(result)
        if result.rmse_px > RESIDUAL_FACTOR * expected:
            reasons.append(
                f"the reprojection RMSE is {result.rmse_px:.1f} px, {result.rmse_px / expected:.1f}x what the radar's angle noise gives "
                f"({expected:.1f} px): the radar points do not agree with one extrinsic (another object won the cluster in some poses, "
                "or the reflector is not at the board centre: try --method ml, or set reflector_offset_m in target.yaml)"
            )
    chi2 = result.extra.get("chi2_per_dof")
    if chi2 is not None and chi2 > CHI2_LIMIT:
        reasons.append(f"chi2/dof is {chi2:.1f} (a consistent fit gives about 1): check camera.yaml and target.yaml (square size, reflector offset)")
    return reasons
