"""Radar corner-reflector extraction (paper Alg. 2, Eqs. 3-7)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from caal.calibration import FeatureNotFound
from caal.clustering import dbscan_labels
from caal.config import RadarFeatureConfig
from caal.geometry import spherical_to_cartesian


@dataclass
class ReflectorDetection:
    """The corner reflector found in one radar frame.

    Attributes
    ----------
    point_radar_m : (3,) ``d_center`` of Eq. 7, the strongest point of the chosen cluster, radar frame
    cluster_points_radar_m : (M, 3) all points of the chosen cluster
    num_clusters : DBSCAN clusters among the points that passed the Eq. 4 filter
    """

    point_radar_m: np.ndarray
    cluster_points_radar_m: np.ndarray
    num_clusters: int


def filter_points(frame: np.ndarray, config: RadarFeatureConfig) -> np.ndarray:
    """Eq. 4: boolean mask (N,) of points in range, static and strong.

    ``frame`` is (N, 5): range_m, azimuth_rad, elevation_rad, velocity_mps, rcs_dbsm. With
    ``config.use_doppler`` off (a radar without Doppler) the static check is skipped.
    """
    range_m, velocity, rcs = frame[:, 0], frame[:, 3], frame[:, 4]
    keep = (range_m >= config.range_min_m) & (range_m <= config.range_max_m) & (rcs > config.rcs_min_dbsm)
    return keep & (np.abs(velocity) < config.velocity_max_mps) if config.use_doppler else keep


def extract_reflector(frame: np.ndarray, config: RadarFeatureConfig | None = None) -> ReflectorDetection:
    """Find the corner reflector in one radar frame (N, 5).

    Filter (Eq. 4), DBSCAN on Cartesian points (Eq. 5), the cluster with the highest mean RCS (Eq. 6),
    its strongest point (Eq. 7).

    Raises
    ------
    FeatureNotFound
        When no DBSCAN cluster survives the filter: the pose is then skipped, never guessed.
    """
    config = config or RadarFeatureConfig()
    keep = filter_points(frame, config)
    kept = frame[keep]
    if len(kept) < config.dbscan_min_points:
        raise FeatureNotFound(
            f"no reflector: {len(kept)} radar points pass the range/velocity/RCS filter "
            f"({config.range_min_m}-{config.range_max_m} m, |v| < {config.velocity_max_mps} m/s, RCS > {config.rcs_min_dbsm} dBsm)"
        )
    points_m = spherical_to_cartesian(kept[:, 0], kept[:, 1], kept[:, 2])
    labels = dbscan_labels(points_m, config.dbscan_eps_m, config.dbscan_min_points)
    cluster_ids = np.unique(labels[labels >= 0])
    if len(cluster_ids) == 0:
        raise FeatureNotFound(
            f"no reflector: none of the {len(kept)} filtered radar points form a cluster of "
            f">= {config.dbscan_min_points} within {config.dbscan_eps_m} m"
        )
    rcs = kept[:, 4]
    sums = np.bincount(labels[labels >= 0], weights=rcs[labels >= 0])
    counts = np.bincount(labels[labels >= 0])
    best = int(cluster_ids[np.argmax(sums[cluster_ids] / counts[cluster_ids])])
    members = np.flatnonzero(labels == best)
    strongest = members[np.argmax(rcs[members])]
    return ReflectorDetection(points_m[strongest], points_m[members], len(cluster_ids))
