"""Frames, SE(3), axis-angle, spherical<->Cartesian and projection (DESIGN.md conventions).

Radar frame: x forward, y left, z up. Camera frame: OpenCV (x right, y down, z forward).
``T_cam_radar`` maps radar points into the camera: ``p_cam = R @ p_radar + t``.
"""

from __future__ import annotations

import cv2
import numpy as np


def _rotation():
    # SciPy's rotations load on first use: importing caal (and `caal --help`) stays fast
    from scipy.spatial.transform import Rotation

    return Rotation


def rvec_to_matrix(rvec: np.ndarray) -> np.ndarray:
    """Axis-angle (3,) in rad -> rotation matrix (3, 3)."""
    return _rotation().from_rotvec(np.asarray(rvec, dtype=float).reshape(3)).as_matrix()


def matrix_to_rvec(rotation: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) -> axis-angle (3,) in rad."""
    return _rotation().from_matrix(np.asarray(rotation, dtype=float)).as_rotvec()


def make_transform(rotation: np.ndarray, translation_m: np.ndarray) -> np.ndarray:
    """Build a 4x4 homogeneous transform from R (3, 3) or rvec (3,) and t (3,)."""
    rotation = np.asarray(rotation, dtype=float)
    if rotation.shape == (3,):
        rotation = rvec_to_matrix(rotation)
    transform = np.eye(4)
    transform[:3, :3] = rotation
    transform[:3, 3] = np.asarray(translation_m, dtype=float).reshape(3)
    return transform


#: largest |R^T R - I| entry of a rotation read from a file (a matrix written to 4 decimals passes; a scaled one does not)
ORTHONORMAL_TOLERANCE = 1e-3


#: (bytes, tolerance) of transforms found rigid: a batch's frames mostly share one extrinsic, checked once
_RIGID: set[tuple[bytes, float]] = set()
_RIGID_KEPT = 64


def rigid_transform_problem(T_b_a: np.ndarray, tolerance: float = ORTHONORMAL_TOLERANCE) -> str | None:
    """Why the (4, 4) ``T_b_a`` is not a rigid transform (not finite, rotation not orthonormal or a reflection,
    bottom row not [0, 0, 0, 1]), in words; None when it is one."""
    T_b_a = np.asarray(T_b_a, dtype=float)
    if T_b_a.shape != (4, 4):
        return f"it is {T_b_a.shape}, not 4 x 4"
    known = (T_b_a.tobytes(), tolerance)
    if known in _RIGID:
        return None
    if not np.isfinite(T_b_a).all():
        return "it holds NaN or infinite values"
    if np.abs(T_b_a[3] - [0, 0, 0, 1]).max() > 1e-9:
        return f"its last row is {np.array2string(T_b_a[3], precision=4)}, not [0 0 0 1]"
    rotation = T_b_a[:3, :3]
    error = float(np.abs(rotation.T @ rotation - np.eye(3)).max())
    if error > tolerance:
        scales = np.linalg.svd(rotation, compute_uv=False)
        return (f"its rotation block is not a rotation (R^T R differs from the identity by up to {error:.3g}; "
                f"its singular values {np.array2string(scales, precision=4)} should all be 1)")
    if np.linalg.det(rotation) < 0:
        return "its rotation block is a reflection (determinant -1): an axis is flipped"
    if len(_RIGID) >= _RIGID_KEPT:
        _RIGID.clear()
    _RIGID.add(known)
    return None


def invert_transform(T_b_a: np.ndarray) -> np.ndarray:
    """Invert a rigid transform (4, 4): returns ``T_a_b``."""
    rotation = T_b_a[:3, :3]
    T_a_b = np.eye(4)
    T_a_b[:3, :3] = rotation.T
    T_a_b[:3, 3] = -rotation.T @ T_b_a[:3, 3]
    return T_a_b


def transform_points(T_b_a: np.ndarray, points_a: np.ndarray) -> np.ndarray:
    """Map points (N, 3) from frame a to frame b with ``T_b_a`` (4, 4)."""
    points_a = np.asarray(points_a, dtype=float).reshape(-1, 3)
    return points_a @ T_b_a[:3, :3].T + T_b_a[:3, 3]


def quaternion_xyzw(rotation: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) -> unit quaternion (4,) as x, y, z, w with w >= 0."""
    quat = _rotation().from_matrix(rotation).as_quat()
    return quat if quat[3] >= 0 else -quat


def rotation_angle_deg(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Geodesic angle between two rotations (3, 3), in degrees (precise near zero, unlike arccos)."""
    return float(np.degrees(np.linalg.norm(_rotation().from_matrix(R_a.T @ R_b).as_rotvec())))


def wrap_angle(angle_rad):
    """Angles (any shape) wrapped into [-pi, pi)."""
    return (np.asarray(angle_rad) + np.pi) % (2 * np.pi) - np.pi


def spherical_to_cartesian(range_m, azimuth_rad, elevation_rad) -> np.ndarray:
    """Radar spherical -> Cartesian (N, 3); az = atan2(y, x), el = asin(z / r)."""
    range_m = np.asarray(range_m, dtype=float)
    azimuth_rad = np.asarray(azimuth_rad, dtype=float)
    elevation_rad = np.asarray(elevation_rad, dtype=float)
    cos_el = np.cos(elevation_rad)
    return np.stack(
        [range_m * cos_el * np.cos(azimuth_rad), range_m * cos_el * np.sin(azimuth_rad), range_m * np.sin(elevation_rad)],
        axis=-1,
    )


def cartesian_to_spherical(points_m: np.ndarray) -> np.ndarray:
    """Cartesian (N, 3) -> (N, 3) columns range_m, azimuth_rad, elevation_rad."""
    points_m = np.asarray(points_m, dtype=float).reshape(-1, 3)
    range_m = np.linalg.norm(points_m, axis=1)
    azimuth = np.arctan2(points_m[:, 1], points_m[:, 0])
    elevation = np.arcsin(np.divide(points_m[:, 2], range_m, out=np.zeros_like(range_m), where=range_m > 0))
    return np.stack([range_m, azimuth, elevation], axis=1)


def project_points(
    points_m: np.ndarray,
    camera_matrix: np.ndarray,
    dist_coeffs: np.ndarray,
    T_cam_src: np.ndarray | None = None,
) -> np.ndarray:
    """Project points (N, 3) through OpenCV's pinhole + plumb_bob model to pixels (N, 2).

    ``T_cam_src`` (4, 4) maps the points' frame into the camera frame; identity when omitted.
    Points behind the camera give meaningless pixels: check depth with :func:`transform_points`.
    """
    points_m = np.asarray(points_m, dtype=float).reshape(-1, 3)
    if len(points_m) == 0:
        return np.zeros((0, 2))
    if T_cam_src is None:
        T_cam_src = np.eye(4)
    rvec = matrix_to_rvec(T_cam_src[:3, :3])
    pixels, _ = cv2.projectPoints(points_m, rvec, T_cam_src[:3, 3].copy(), camera_matrix, dist_coeffs)
    return pixels.reshape(-1, 2)


def project_camera_points(points_cam_m: np.ndarray, camera_matrix: np.ndarray, dist_coeffs: np.ndarray) -> np.ndarray:
    """Camera-frame points (N, 3) -> pixels (N, 2) through the pinhole + plumb_bob / rational_polynomial model
    (``dist_coeffs`` k1 k2 p1 p2 [k3 [k4 k5 k6]]): OpenCV's ``projectPoints`` formula term by term, so the pixels
    are the same bit for bit (checked in tests/test_geometry.py), without the Jacobians OpenCV always computes
    (10 times faster). Like OpenCV, a point at z = 0 is divided by 1 and the matrix's skew is not used."""
    points = np.asarray(points_cam_m, dtype=np.float64).reshape(-1, 3)
    k = np.zeros(8)
    k[: len(dist_coeffs)] = dist_coeffs
    depth = points[:, 2]
    with np.errstate(divide="ignore"):
        inverse = np.where(depth != 0, 1.0 / depth, 1.0)
    x, y = points[:, 0] * inverse, points[:, 1] * inverse
    r2 = x * x + y * y
    r4 = r2 * r2
    r6 = r4 * r2
    a1, a2, a3 = 2 * x * y, r2 + 2 * x * x, r2 + 2 * y * y
    cdist = 1 + k[0] * r2 + k[1] * r4 + k[4] * r6
    icdist2 = 1.0 / (1 + k[5] * r2 + k[6] * r4 + k[7] * r6)
    xd = x * cdist * icdist2 + k[2] * a1 + k[3] * a2  # grouped as OpenCV groups them: (x * cdist) * icdist2
    yd = y * cdist * icdist2 + k[2] * a3 + k[3] * a1
    return np.column_stack([xd * camera_matrix[0, 0] + camera_matrix[0, 2], yd * camera_matrix[1, 1] + camera_matrix[1, 2]])


def undistort_pixels(pixels: np.ndarray, camera_matrix: np.ndarray, dist_coeffs: np.ndarray) -> np.ndarray:
    """Distorted pixels (N, 2) -> normalised undistorted image coordinates (N, 2) (z = 1 plane)."""
    pixels = np.asarray(pixels, dtype=np.float64).reshape(-1, 1, 2)
    if len(pixels) == 0:
        return np.zeros((0, 2))
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-10)
    normalised = cv2.undistortPoints(pixels, camera_matrix, dist_coeffs, None, None, None, criteria)
    return normalised.reshape(-1, 2)
