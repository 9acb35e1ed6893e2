"""DBSCAN (Ester et al. 1996) on SciPy's k-d tree and connected components, with scikit-learn's labels.

scikit-learn's ``DBSCAN`` costs ~1 s to import (it pulls in pandas); the calibration clusters a few dozen radar
points per scan. Same definition: a point is a core point when at least ``min_samples`` points (itself included)
lie within ``eps`` (inclusive); clusters are the connected groups of core points; a border point (not core,
within ``eps`` of a core point) joins the first of its neighbours' clusters in scikit-learn's order, which
numbers clusters by their lowest-index core point; everything else is noise, -1.
"""

from __future__ import annotations

import numpy as np


def dbscan_labels(points: np.ndarray, eps: float, min_samples: int) -> np.ndarray:
    """(N,) int cluster labels of ``points`` (N, D): 0, 1, ... numbered by each cluster's lowest-index core point; -1 noise."""
    # imported here: a command imports SciPy while its first images decode (caal.preload)
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    points = np.asarray(points, dtype=float)
    count = len(points)
    labels = np.full(count, -1, dtype=np.int64)
    if count == 0:
        return labels
    pairs = cKDTree(points).query_pairs(eps, output_type="ndarray")
    neighbours = 1 + np.bincount(pairs.ravel(), minlength=count)  # each point counts itself
    core = neighbours >= min_samples
    if not core.any():
        return labels
    both = core[pairs[:, 0]] & core[pairs[:, 1]]
    graph = coo_matrix((np.ones(int(both.sum())), (pairs[both, 0], pairs[both, 1])), shape=(count, count))
    _, component = connected_components(graph, directed=False)
    # clusters numbered by their lowest-index core point (connected_components' own numbers count the non-core nodes too)
    components, first = np.unique(component[core], return_index=True)  # first: the lowest core point of each, in core order
    renumber = np.empty(component.max() + 1, dtype=np.int64)
    renumber[components[np.argsort(first)]] = np.arange(len(components))
    labels[core] = renumber[component[core]]
    # border points: the smallest label among their core neighbours
    edges = np.vstack([pairs, pairs[:, ::-1]])
    to_border = core[edges[:, 0]] & ~core[edges[:, 1]]
    if to_border.any():
        border, label = edges[to_border, 1], labels[edges[to_border, 0]]
        best = np.full(count, count, dtype=np.int64)  # no label reaches count
        np.minimum.at(best, border, label)
        reached = ~core & (best < count)
        labels[reached] = best[reached]
    return labels
