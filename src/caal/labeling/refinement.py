"""Multi-feature fine optimisation: out-of-target filtering (OTPF, Eqs. 22-25) and in-target point
completion (ITPC, Eqs. 26-31)."""

from __future__ import annotations

import numpy as np

from caal.config import OutlierFilterConfig, PointCompletionConfig


def filter_outliers(
    instance: np.ndarray,
    depth_m: np.ndarray,
    rcs_dbsm: np.ndarray,
    velocity_mps: np.ndarray,
    config: OutlierFilterConfig,
) -> np.ndarray:
    """OTPF: which associated points to keep (Eq. 25 = Eq. 22 and 23 and 24, each switchable).

    Parameters
    ----------
    instance : (N,) cluster index per point, -1 for unassociated
    depth_m : (N,) camera depth z_c; rcs_dbsm : (N,); velocity_mps : (N,) radial velocity

    Returns
    -------
    keep : (N,) bool, False for associated points that fail an enabled check (True elsewhere)
    """
    keep = np.ones(len(instance), dtype=bool)
    for cluster in np.unique(instance[instance >= 0]):
        members = np.flatnonzero(instance == cluster)
        if len(members) < config.min_cluster_points:
            continue
        ok = np.ones(len(members), dtype=bool)
        if config.use_depth:  # Eq. 22: depth close to the cluster median
            ok &= np.abs(depth_m[members] - np.median(depth_m[members])) < config.tau_depth_m
        if config.use_rcs:  # Eq. 23: RCS within kappa_rho sigma of the mean
            rcs = rcs_dbsm[members]
            ok &= np.abs(rcs - rcs.mean()) <= config.kappa_rcs * rcs.std()
        if config.use_velocity:  # Eq. 24: static clusters pass; moving ones must agree in Doppler
            velocity = velocity_mps[members]
            mean = velocity.mean()
            if abs(mean) > config.velocity_static_mps:
                ok &= np.abs(velocity - mean) <= config.kappa_velocity * max(velocity.std(), config.sigma_velocity_min_mps)
        keep[members] = ok
    return keep


def complete_points(
    instance: np.ndarray,
    candidates: np.ndarray,
    xyz_radar_m: np.ndarray,
    rcs_dbsm: np.ndarray,
    velocity_mps: np.ndarray,
    config: PointCompletionConfig,
) -> np.ndarray:
    """ITPC: add candidate points to the refined cluster they have the highest affinity with.

    Parameters
    ----------
    instance : (N,) refined cluster index per point, -1 for none
    candidates : (N,) bool, the set U that may be added (unassociated, not removed by OTPF)

    Returns
    -------
    (N,) cluster index after completion (unchanged where nothing was added)
    """
    out = instance.copy()
    clusters = np.unique(instance[instance >= 0])
    pool = np.flatnonzero(candidates & (instance < 0))
    if len(clusters) == 0 or len(pool) == 0:
        return out
    centroids = np.array([xyz_radar_m[instance == c].mean(axis=0) for c in clusters])  # mu_pos (M, 3)
    mean_v = np.array([velocity_mps[instance == c].mean() for c in clusters])
    sigma_v = np.array([max(velocity_mps[instance == c].std(), config.sigma_velocity_min_mps) for c in clusters])
    mean_rcs = np.array([rcs_dbsm[instance == c].mean() for c in clusters])
    sigma_rcs = np.array([max(rcs_dbsm[instance == c].std(), config.sigma_rcs_min_dbsm) for c in clusters])
    d_pos = np.linalg.norm(xyz_radar_m[pool, None, :] - centroids[None, :, :], axis=2)  # (|U|, M)
    d_v = velocity_mps[pool, None] - mean_v[None, :]
    d_rcs = rcs_dbsm[pool, None] - mean_rcs[None, :]
    affinity = (  # Eq. 28
        np.exp(-(d_pos**2) / (2 * config.sigma_position_m**2))
        * np.exp(-(d_v**2) / (2 * sigma_v[None, :] ** 2))
        * np.exp(-(d_rcs**2) / (2 * sigma_rcs[None, :] ** 2))
    )
    affinity[d_pos > config.search_radius_m] = 0.0  # Eq. 27: only neighbours within r_search
    best = np.argmax(affinity, axis=1)  # Eq. 31
    accepted = affinity[np.arange(len(pool)), best] >= config.tau_affinity  # Eq. 30
    out[pool[accepted]] = clusters[best[accepted]]
    return out
