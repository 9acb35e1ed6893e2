"""Geometric projection coarse association (paper Eqs. 18-21)."""

from __future__ import annotations

import numpy as np

from caal.geometry import transform_points


def project_to_image(
    xyz_radar_m: np.ndarray,
    T_cam_radar: np.ndarray,
    camera_matrix: np.ndarray,
    dist_coeffs: np.ndarray,
    image_size: tuple[int, int],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Project radar points (N, 3) into the image.

    Returns
    -------
    pixels_px : (N, 2) int, nearest pixel (column, row); meaningful where ``valid``
    depth_m : (N,) camera-frame depth z_c (Eq. 18)
    valid : (N,) bool, in front of the camera and inside the image (Eq. 19's check)
    """
    import cv2

    width, height = image_size
    points_cam = transform_points(T_cam_radar, xyz_radar_m)
    depth = points_cam[:, 2]
    valid = depth > 1e-3
    pixels = np.zeros((len(depth), 2))
    if valid.any():
        front = points_cam[valid]
        # beyond ~70 deg off-axis a polynomial lens model can fold back into the image: refuse those rays
        valid[np.flatnonzero(valid)] = np.hypot(front[:, 0], front[:, 1]) / front[:, 2] < 3.0
    if valid.any():
        projected, _ = cv2.projectPoints(points_cam[valid], np.zeros(3), np.zeros(3), camera_matrix, dist_coeffs)
        pixels[valid] = projected.reshape(-1, 2)
    rounded = np.floor(pixels + 0.5).astype(np.int64)  # pixel (0, 0) is the centre of the top-left pixel
    valid &= (rounded[:, 0] >= 0) & (rounded[:, 0] < width) & (rounded[:, 1] >= 0) & (rounded[:, 1] < height)
    return rounded, depth, valid


def coarse_association(membership: np.ndarray, scores: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Eqs. 20-21: each valid point takes the highest-score instance whose mask contains it.

    Parameters
    ----------
    membership : (N, M) bool, point i inside mask j (rows of invalid points are ignored)
    scores : (M,) instance confidence
    valid : (N,) bool

    Returns
    -------
    (N,) int index into the M instances, -1 when the candidate set is empty
    """
    if membership.shape[1] == 0:
        return np.full(len(valid), -1, dtype=np.int64)
    candidate_scores = np.where(membership & valid[:, None], scores[None, :], -np.inf)
    best = np.argmax(candidate_scores, axis=1)
    return np.where(np.isfinite(candidate_scores[np.arange(len(best)), best]), best, -1)
