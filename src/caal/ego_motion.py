"""The radar's own velocity from one scan's Doppler, and the Doppler compensated for it.

A static point at unit direction ``u`` (radar frame) has radial velocity ``v_r = -u . v_radar``: the
scan's static majority fixes ``v_radar`` (Kellner et al., "Instantaneous ego-motion estimation using
Doppler radar", ITSC 2013). A RANSAC over three-point solutions finds the static consensus, a least-squares
fit on its inliers refines it; the compensated radial velocity is then ``v_r + u . v_radar`` (zero for
static points, the object's own radial speed for moving ones), the quantity data sets such as
View-of-Delft ship as ``v_r_compensated``. Drivers that publish the raw Doppler only (most ROS drivers)
need this before moving points can be told from static ones.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: three-point hypotheses drawn per scan
_HYPOTHESES = 128
#: a point agrees with a hypothesis within this, m/s (Doppler noise is ~0.05-0.1 m/s)
_INLIER_MPS = 0.25
#: fewer points than this (or a static consensus under this share of them) give no estimate
_MIN_POINTS = 8
_MIN_INLIER_SHARE = 0.3


@dataclass
class EgoVelocity:
    """The radar's velocity in its own frame and the static points that fix it.

    Attributes
    ----------
    velocity_radar_mps : (3,) m/s, the radar's velocity over the ground, radar frame
    static : (N,) bool, the points consistent with a static world
    covariance_mps2 : (3, 3) (m/s)^2, the least-squares covariance: the static points' Doppler scatter about the
        fit times (A^T A)^-1 (a weakly fixed axis, v_z of a flat scan, gets a large variance, not a false precision)
    """

    velocity_radar_mps: np.ndarray
    static: np.ndarray
    covariance_mps2: np.ndarray

    @property
    def static_share(self) -> float:
        """The share of the scan's points consistent with a static world."""
        return float(self.static.mean()) if len(self.static) else 0.0


def _fit(u: np.ndarray, v: np.ndarray, index: np.ndarray, inliers: np.ndarray, count: int, static_agree: bool) -> EgoVelocity:
    """Least squares ``-u . v_radar = v`` on the inliers and its covariance; the static points (of all ``count``)
    are those that agree with the fit (``static_agree``) or the inliers themselves."""
    A = -u[inliers]
    velocity, *_ = np.linalg.lstsq(A, v[inliers], rcond=1e-3)
    residual = A @ velocity - v[inliers]
    variance = float(residual @ residual) / max(len(residual) - 3, 1)
    static = np.zeros(count, dtype=bool)
    static[index[np.abs(-(u @ velocity) - v) < _INLIER_MPS if static_agree else inliers]] = True
    return EgoVelocity(velocity, static, variance * np.linalg.pinv(A.T @ A, rcond=1e-6))


def estimate_ego_velocity(xyz_radar_m: np.ndarray, radial_mps: np.ndarray, rng: np.random.Generator | None = None,
                          sampling: str = "distinct") -> EgoVelocity | None:
    """The radar's velocity from one scan: points (N, 3) m and their raw radial velocities (N,) m/s; None when
    the scan has too few points or no static majority. ``rng`` draws the RANSAC samples (deterministic by default):
    ``sampling`` "distinct" three different points per sample (the smallest of N random keys each), "fast" three
    indices drawn at once (a sample repeating a point is degenerate and left out by the determinant test; 30 times
    cheaper for the same hypotheses' quality)."""
    if sampling not in ("distinct", "fast"):
        raise ValueError(f"sampling must be 'distinct' or 'fast', got {sampling!r}")
    xyz = np.asarray(xyz_radar_m, dtype=float)
    radial = np.asarray(radial_mps, dtype=float)
    distance = np.linalg.norm(xyz, axis=1)
    usable = np.isfinite(radial) & (distance > 0.5)
    if usable.sum() < _MIN_POINTS:
        return None
    rng = rng or np.random.default_rng(0)
    index = np.flatnonzero(usable)
    u = xyz[index] / distance[index, None]
    v = radial[index]
    if sampling == "fast":
        samples = rng.integers(0, len(index), (_HYPOTHESES, 3))
    else:
        samples = np.argpartition(rng.random((_HYPOTHESES, len(index))), 3, axis=1)[:, :3]  # 3 distinct points each
    A = -u[samples]  # (H, 3, 3): -u . v_radar = v_r
    ok = np.abs(np.linalg.det(A)) > 1e-6
    if not ok.any():
        return _planar(u, v, index, len(xyz))
    hypotheses = np.linalg.solve(A[ok], v[samples[ok]][..., None])[..., 0]  # (H', 3)
    agree = np.abs(-(u @ hypotheses.T) - v[:, None]) < _INLIER_MPS  # (n, H')
    best = int(np.argmax(agree.sum(axis=0)))
    inliers = agree[:, best]
    if inliers.sum() < max(_MIN_POINTS, _MIN_INLIER_SHARE * len(index)):
        return None
    # least squares on the consensus; a 4D radar's small elevation spread leaves v_z weakly fixed, which the
    # compensation inherits only in proportion to each point's own elevation
    return _fit(u, v, index, inliers, len(xyz), static_agree=True)


def _planar(u: np.ndarray, v: np.ndarray, index: np.ndarray, count: int) -> EgoVelocity | None:
    """All points in one plane (a 3D radar): the in-plane velocity by least squares over the median-consistent points."""
    velocity, *_ = np.linalg.lstsq(-u, v, rcond=1e-3)
    residual = np.abs(-(u @ velocity) - v)
    inliers = residual < max(_INLIER_MPS, 2.0 * float(np.median(residual)))
    if inliers.sum() < _MIN_POINTS:
        return None
    return _fit(u, v, index, inliers, count, static_agree=False)


def compensate(xyz_radar_m: np.ndarray, radial_mps: np.ndarray, velocity_radar_mps: np.ndarray) -> np.ndarray:
    """(N,) the radial velocities with the radar's own motion removed: ``v_r + u . v_radar`` (0 for static points)."""
    xyz = np.asarray(xyz_radar_m, dtype=float)
    distance = np.maximum(np.linalg.norm(xyz, axis=1), 1e-9)
    return np.asarray(radial_mps, dtype=float) + (xyz / distance[:, None]) @ np.asarray(velocity_radar_mps, dtype=float)
