"""DBSCAN (Ester et al. 1996) on SciPy's k-d tree and connected components (numpy alone for clouds of up to
256 points), with scikit-learn's labels.

scikit-learn's ``DBSCAN`` costs ~1 s to import (it pulls in pandas); the calibration clusters a few dozen radar
points per scan. Same definition: a point is a core point when at least ``min_samples`` points (itself included)
lie within ``eps`` (inclusive); clusters are the connected groups of core points; a border point (not core,
within ``eps`` of a core point) joins the first of its neighbours' clusters in scikit-learn's order, which
numbers clusters by their lowest-index core point; everything else is noise, -1.
"""

from __future__ import annotations

import numpy as np


#: clouds up to this many points find their pairs and clusters with numpy alone (a distance table of at most
#: 256^2 entries, ~1.5 ms): a calibration's filtered scans are this small, and its poses then never wait for
#: SciPy's import (caal.preload), which only the solve needs
_DENSE_POINTS = 256


def _dense_pairs(points: np.ndarray, eps: float) -> np.ndarray:
    """(K, 2) int64 the pairs i < j of ``points`` (N, D) within ``eps`` (inclusive), row-major: the pairs
    ``cKDTree.query_pairs`` finds (it too compares squared distances with eps squared), in another order."""
    gap = points[:, None, :] - points[None, :, :]
    squared = gap[..., 0] ** 2
    for axis in range(1, points.shape[1]):  # summed axis by axis, in the k-d tree's order: the same sums at ties
        squared += gap[..., axis] ** 2
    return np.argwhere(np.triu(squared <= eps * eps, 1))


def _dense_components(pairs: np.ndarray, count: int) -> np.ndarray:
    """(N,) each point's component in the graph of ``pairs`` (K, 2), named by its lowest index: minimum
    labels spread along the edges, with pointer jumping, until no edge joins two labels."""
    label = np.arange(count)
    a, b = pairs[:, 0], pairs[:, 1]
    while True:
        spread = label.copy()
        lower = np.minimum(label[a], label[b])
        np.minimum.at(spread, a, lower)
        np.minimum.at(spread, b, lower)
        spread = spread[spread]  # a label is a point of the same component with a lower index: jump to its label
        if np.array_equal(spread, label):
            return label
        label = spread


def dbscan_labels(points: np.ndarray, eps: float, min_samples: int) -> np.ndarray:
    """(N,) int cluster labels of ``points`` (N, D): 0, 1, ... numbered by each cluster's lowest-index core point; -1 noise."""
    points = np.asarray(points, dtype=float)
    count = len(points)
    labels = np.full(count, -1, dtype=np.int64)
    if count == 0:
        return labels
    if count <= _DENSE_POINTS:
        pairs = _dense_pairs(points, float(eps))
    else:
        from scipy.spatial import cKDTree  # imported here: SciPy costs ~0.5 s to import

        pairs = cKDTree(points).query_pairs(eps, output_type="ndarray")
    neighbours = 1 + np.bincount(pairs.ravel(), minlength=count)  # each point counts itself
    core = neighbours >= min_samples
    if not core.any():
        return labels
    both = core[pairs[:, 0]] & core[pairs[:, 1]]
    if count <= _DENSE_POINTS:
        component = _dense_components(pairs[both], count)
    else:
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components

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
