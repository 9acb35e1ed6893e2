"""Geometric projection coarse association (paper Eqs. 18-21)."""

from __future__ import annotations

import math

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
    if not camera.is_fisheye:  # one compiled pass, the same pixels and flags as the steps below (tests/test_labeling.py)
        rounded = np.zeros((len(depth), 2), dtype=np.int64)
        valid = np.zeros(len(depth), dtype=bool)
        k = np.zeros(8)
        k[: len(camera.dist_coeffs)] = camera.dist_coeffs
        K = np.asarray(camera.camera_matrix, dtype=np.float64)
        _project_pinhole(np.ascontiguousarray(points_cam), k, K[0, 0], K[1, 1], K[0, 2], K[1, 2], int(width), int(height), rounded, valid)
        return rounded, depth, valid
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


@kernel
def _project_pinhole(points_cam, k, fx, fy, cx, cy, width, height, rounded, valid) -> None:
    """:func:`project_to_image` for a pinhole camera (``k``: k1 k2 p1 p2 k3 k4 k5 k6), into ``rounded`` (N, 2) and
    ``valid`` (N,): :func:`caal.geometry.project_camera_points`' arithmetic in its order, so the same bits."""
    for i in range(points_cam.shape[0]):
        px, py, pz = points_cam[i, 0], points_cam[i, 1], points_cam[i, 2]
        if not (pz > _MIN_DEPTH_M and math.hypot(px, py) / pz < _MAX_OFF_AXIS_TAN):
            continue  # not projected: pixel (0, 0), not valid
        inverse = 1.0 / pz
        x, y = px * inverse, py * inverse
        r2 = x * x + y * y
        r4 = r2 * r2
        r6 = r4 * r2
        a1, a2, a3 = 2 * x * y, r2 + 2 * x * x, r2 + 2 * y * y
        cdist = 1 + k[0] * r2 + k[1] * r4 + k[4] * r6
        icdist2 = 1.0 / (1 + k[5] * r2 + k[6] * r4 + k[7] * r6)
        xd = x * cdist * icdist2 + k[2] * a1 + k[3] * a2
        yd = y * cdist * icdist2 + k[2] * a3 + k[3] * a1
        u = np.int64(math.floor(xd * fx + cx + 0.5))
        v = np.int64(math.floor(yd * fy + cy + 0.5))
        rounded[i, 0], rounded[i, 1] = u, v
        valid[i] = 0 <= u < width and 0 <= v < height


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
