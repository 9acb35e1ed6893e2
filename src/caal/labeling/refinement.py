"""Multi-feature fine optimisation: out-of-target filtering (OTPF, Eqs. 22-25) and in-target point
completion (ITPC, Eqs. 26-31)."""

from __future__ import annotations

import numpy as np

from caal.config import OutlierFilterConfig, PointCompletionConfig
from caal.jit import kernel
from caal.labeling.groups import group_mean, group_median, group_sizes, group_std, unique_indices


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
    members = np.flatnonzero(instance >= 0)
    if len(members) == 0:
        return keep
    clusters, group = unique_indices(instance[members])
    count = len(clusters)
    ok = np.ones(len(members), dtype=bool)
    if config.use_depth:  # Eq. 22: depth close to the cluster median
        depth = depth_m[members]
        ok &= np.abs(depth - group_median(depth, group, count)[group]) < config.tau_depth_m
    if config.use_rcs:  # Eq. 23: RCS within kappa_rho sigma of the mean
        rcs = rcs_dbsm[members]
        mean = group_mean(rcs, group, count)
        ok &= np.abs(rcs - mean[group]) <= config.kappa_rcs * group_std(rcs, group, count, mean)[group]
    if config.use_velocity:  # Eq. 24: static clusters pass; moving ones must agree in Doppler
        velocity = velocity_mps[members]
        mean = group_mean(velocity, group, count)
        spread = np.maximum(group_std(velocity, group, count, mean), config.sigma_velocity_min_mps)
        moving = np.abs(mean) > config.velocity_static_mps
        ok &= ~moving[group] | (np.abs(velocity - mean[group]) <= config.kappa_velocity * spread[group])
    small = group_sizes(group, count) < config.min_cluster_points  # too few points to judge: all kept
    keep[members] = ok | small[group]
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
    inside = np.flatnonzero(instance >= 0)
    clusters, group = unique_indices(instance[inside])
    pool = np.flatnonzero(candidates & (instance < 0))
    if len(clusters) == 0 or len(pool) == 0:
        return out
    count = len(clusters)
    centroids = np.column_stack([group_mean(xyz_radar_m[inside, k], group, count) for k in range(3)])  # mu_pos (M, 3)
    mean_v = group_mean(velocity_mps[inside], group, count)
    sigma_v = np.maximum(group_std(velocity_mps[inside], group, count, mean_v), config.sigma_velocity_min_mps)
    mean_rcs = group_mean(rcs_dbsm[inside], group, count)
    sigma_rcs = np.maximum(group_std(rcs_dbsm[inside], group, count, mean_rcs), config.sigma_rcs_min_dbsm)
    # Eq. 27: only neighbours within r_search; the affinity is computed for those pairs alone
    point, cluster, distance = centroids_within(np.ascontiguousarray(xyz_radar_m, dtype=np.float64), pool, centroids, float(config.search_radius_m))
    d_v = velocity_mps[pool[point]] - mean_v[cluster]
    d_rcs = rcs_dbsm[pool[point]] - mean_rcs[cluster]
    affinity = np.zeros((len(pool), count))
    affinity[point, cluster] = (  # Eq. 28
        np.exp(-(distance**2) / (2 * config.sigma_position_m**2))
        * np.exp(-(d_v**2) / (2 * sigma_v[cluster] ** 2))
        * np.exp(-(d_rcs**2) / (2 * sigma_rcs[cluster] ** 2))
    )
    best = np.argmax(affinity, axis=1)  # Eq. 31
    accepted = affinity[np.arange(len(pool)), best] >= config.tau_affinity  # Eq. 30
    out[pool[accepted]] = clusters[best[accepted]]
    return out


@kernel
def _centroids_within(xyz, pool, centroids, radius_m, point, cluster, distance) -> int:
    count = 0
    for p in range(pool.size):
        for c in range(centroids.shape[0]):
            ex, ey, ez = xyz[pool[p], 0] - centroids[c, 0], xyz[pool[p], 1] - centroids[c, 1], xyz[pool[p], 2] - centroids[c, 2]
            d = np.sqrt(ex * ex + ey * ey + ez * ez)  # summed in np.linalg.norm's order
            if d <= radius_m:
                if count < point.size:
                    point[count], cluster[count], distance[count] = p, c, d
                count += 1
    return count


def centroids_within(xyz_m: np.ndarray, pool: np.ndarray, centroids: np.ndarray, radius_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The pairs (k, c) of a pool point ``xyz_m[pool[k]]`` and a centroid (C, 3) at most ``radius_m`` apart, in
    the order ``np.nonzero`` gives them over the (len(pool), C) distance table, and their distances (what
    ``np.sqrt(((xyz - c) ** 2).sum(-1))`` gives, bit for bit), without the table."""
    room = 4 * len(pool) + 16
    while True:
        found = np.empty((2, room), dtype=np.int64)
        distance = np.empty(room)
        count = _centroids_within(xyz_m, pool, np.ascontiguousarray(centroids), radius_m, found[0], found[1], distance)
        if count <= room:
            return found[0, :count], found[1, :count], distance[:count]
        room = count
