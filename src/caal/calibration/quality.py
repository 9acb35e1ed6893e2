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
