"""Geometric projection coarse association (paper Eqs. 18-21)."""

from __future__ import annotations

import numpy as np

from caal.geometry import transform_points
from caal.jit import kernel
from caal.model import CameraModel

#: points nearer the camera plane than this are not projected, m
_MIN_DEPTH_M = 1e-3
#: tan of the largest off-axis angle projected (~72 deg)
_MAX_OFF_AXIS_TAN = 3.0


def project_to_image(
    xyz_radar_m: np.ndarray,
    T_cam_radar: np.ndarray,
    camera: CameraModel,
    image_size: tuple[int, int],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Project radar points (N, 3) into the image with the camera's full distortion model.

    Returns
    -------
    pixels_px : (N, 2) int, nearest pixel (column, row); meaningful where ``valid``
    depth_m : (N,) camera-frame depth z_c (Eq. 18)
    valid : (N,) bool, in front of the camera and inside the ``image_size`` (width, height) image (Eq. 19)
    """
    width, height = image_size
    points_cam = transform_points(T_cam_radar, xyz_radar_m)
    depth = points_cam[:, 2]
    valid = depth > _MIN_DEPTH_M
    pixels = np.zeros((len(depth), 2))
    if valid.any():
        front = points_cam[valid]
        # beyond ~70 deg off-axis a polynomial lens model can fold back into the image: refuse those rays
        valid[np.flatnonzero(valid)] = np.hypot(front[:, 0], front[:, 1]) / front[:, 2] < _MAX_OFF_AXIS_TAN
    if valid.any():
        pixels[valid] = camera.project(points_cam[valid])
    rounded = np.floor(pixels + 0.5).astype(np.int64)  # pixel (0, 0) is the centre of the top-left pixel
    valid &= (rounded[:, 0] >= 0) & (rounded[:, 0] < width) & (rounded[:, 1] >= 0) & (rounded[:, 1] < height)
    return rounded, depth, valid


def coarse_association(membership: np.ndarray, scores: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Eqs. 20-21: each valid point takes the highest-score instance whose mask contains it (the first of equal scores).

    Parameters
    ----------
    membership : (N, M) bool, point i inside mask j (rows of invalid points are ignored)
    scores : (M,) instance confidence
    valid : (N,) bool

    Returns
    -------
    (N,) int index into the M instances, -1 when the candidate set is empty
    """
    best = np.full(len(valid), -1, dtype=np.int64)
    if membership.shape[1]:
        _highest_score(np.ascontiguousarray(membership), np.ascontiguousarray(scores, dtype=np.float64), np.ascontiguousarray(valid), best)
    return best


@kernel
def _highest_score(membership, scores, valid, best) -> None:
    """``best[i]`` = the first of the highest-score instances holding valid point i (left as is when none)."""
    for i in range(membership.shape[0]):
        if valid[i]:
            for j in range(membership.shape[1]):
                if membership[i, j] and (best[i] < 0 or scores[j] > scores[best[i]]):
                    best[i] = j
