"""Compiled kernels of the robust labeling method (:mod:`caal.labeling.robust`): soft membership of each point
in each mask (as pairs, never an (N, M) table), the candidate pairs, the clusters of each instance's candidates
and the one each instance keeps, neighbours in 3D, and each point's final choice. Each gives exactly what the
numpy or SciPy formulation it replaced gave (same sums in the same order, same distance tests), checked in
``tests/test_robust.py``.

The kernels are plain loops writing into arrays numpy allocated (sorting, too, is numpy's): every numpy
function used inside a kernel adds to its compile time on a machine's first run.
"""

from __future__ import annotations

import numpy as np

from caal.io.rle_kernels import _count_ends_up_to
from caal.jit import kernel
from caal.labeling.groups import _group_medians


@kernel
def _soft_membership(pixels, index, sigma_px, width, height, sample_offsets, sample_weights, boxes, flat, run_offsets, table, start, samples_u, samples_v,
                     point, mask, prob) -> int:
    """Write the (point i, mask j, mass) of every pair with mass > 0 (:func:`soft_membership_kernel`) into ``point``,
    ``mask``, ``prob`` while they have room; returns how many there are. ``samples_u``, ``samples_v`` (S,) int64 are
    scratch space."""
    masks = boxes.shape[0]
    samples = sample_weights.size
    area = height * width
    count = 0
    for i in index:
        u_px, v_px = pixels[i, 0], pixels[i, 1]
        reach_u, reach_v = 2.0 * sigma_px[i, 0] + 1.0, 2.0 * sigma_px[i, 1] + 1.0
        seen = -1.0  # computed with the samples, at the first mask in reach
        for j in range(masks):
            if boxes[j, 0] < 0 or u_px < boxes[j, 0] - reach_u or u_px > boxes[j, 2] + reach_u or v_px < boxes[j, 1] - reach_v or v_px > boxes[j, 3] + reach_v:
                continue
            if seen < 0.0:
                seen = 0.0
                for s in range(samples):
                    if s == 0:
                        u, v = u_px, v_px
                    else:  # the same rounding as project_to_image: pixel (0, 0) is the centre of the top-left pixel
                        u = np.int64(np.floor(u_px + sample_offsets[s, 0] * sigma_px[i, 0] + 0.5))
                        v = np.int64(np.floor(v_px + sample_offsets[s, 1] * sigma_px[i, 1] + 0.5))
                    if u >= 0 and u < width and v >= 0 and v < height:
                        seen += sample_weights[s]
                    else:
                        u = -1  # outside the image: in no mask
                    samples_u[s], samples_v[s] = u, v
            mass = 0.0
            for s in range(samples):
                u, v = samples_u[s], samples_v[s]
                if u >= boxes[j, 0] and u <= boxes[j, 2] and v >= boxes[j, 1] and v <= boxes[j, 3]:
                    column = start[j] + u - boxes[j, 0]
                    position = _count_ends_up_to(flat, table[column], table[column + 1], j * area + u * height + v)
                    if (position - run_offsets[j]) & 1 == 1:
                        mass += sample_weights[s]
            if mass > 0.0:
                if count < point.size:
                    point[count], mask[count], prob[count] = i, j, mass / seen
                count += 1
    return count


def soft_membership_kernel(pixels, index, sigma_px, width, height, sample_offsets, sample_weights, boxes, flat, run_offsets, table, start
                           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every (point i, mask j) pair whose mass of point i's pixel Gaussian inside mask j is > 0 (see
    ``robust.soft_membership``), in row-major order (i, then j ascending): (K,) int64 points, (K,) int64 masks and
    (K,) float64 masses.

    pixels : (N, 2) int64 the points' pixels (column, row); only the points ``index`` (V,) are computed
    sigma_px : (N, 2) float64 each point's pixel sigma along columns and rows
    sample_offsets : (S, 2) float64 the samples' offsets in sigma (the first is the pixel itself)
    sample_weights : (S,) float64 the Gaussian mass each sample stands for
    boxes : (M, 4) int64 the masks' bounding boxes; flat, run_offsets, table, start: the masks' run ends and
    column table (:class:`caal.io.masks.InstanceMasks`)

    A (point, mask) pair is looked at when the point lies within 2 sigma + 1 px of the mask's box; samples
    outside the image count in neither the mass nor the total it is divided by.
    """
    scratch = np.empty((2, len(sample_weights)), dtype=np.int64)
    room = 4 * len(index) + 16
    while True:
        point, mask, prob = np.empty(room, dtype=np.int64), np.empty(room, dtype=np.int64), np.empty(room)
        count = _soft_membership(pixels, index, sigma_px, width, height, sample_offsets, sample_weights, boxes, flat, run_offsets, table, start,
                                 scratch[0], scratch[1], point, mask, prob)
        if count <= room:
            return point[:count], mask[:count], prob[:count]
        room = count


#: cells per axis at most (plus padding), so that a cell's key (group, x, y, z) fits in an int64 for 65,535 groups
_MAX_CELLS = 1 << 15


@kernel
def _cell_keys(xyz, group, low, cell, sizes, reach, keys, inside) -> None:
    """Each point's cell key in the grid of corner ``low`` (3,), cell width ``cell`` and ``sizes`` (3,) cells per
    axis: ``((group * sizes[0] + x) * sizes[1] + y) * sizes[2] + z`` with x, y, z = floor((p - low) / cell) +
    reach; ``inside`` says whether every axis's cell lies in 0 .. size - 1 (within reach of the grid's points)."""
    for k in range(xyz.shape[0]):
        key = group[k]
        within = True
        for axis in range(3):
            at = np.floor((xyz[k, axis] - low[axis]) / cell) + reach
            within = within and at >= 0.0 and at <= sizes[axis] - 1
            key = key * sizes[axis] + np.int64(at) if within else 0
        keys[k], inside[k] = key, within


@kernel
def _bounds(xyz, low, high) -> None:
    """The smallest and largest coordinate of points (K >= 1, 3) per axis, into ``low`` and ``high`` (3,)."""
    for axis in range(3):
        low[axis] = high[axis] = xyz[0, axis]
    for k in range(1, xyz.shape[0]):
        for axis in range(3):
            low[axis] = min(low[axis], xyz[k, axis])
            high[axis] = max(high[axis], xyz[k, axis])


#: bits per pass of :func:`_radix_order`, and the points from which it sorts a grid's cells
_RADIX_BITS = 16
_RADIX_SORT_POINTS = 4096


@kernel
def _radix_order(keys, order, scratch, counts) -> None:
    """Sort ``order`` (K,) in place by ``keys[order]`` (non-negative int64), stable: LSD radix sort, 16 bits a
    pass, as many passes as the largest key needs. ``scratch`` (K,) and ``counts`` (2^16,) are work space."""
    size = order.size
    top = 0
    for i in range(size):
        top = max(top, keys[order[i]])
    source, target = order, scratch
    shift, passes = 0, 0
    while passes == 0 or (shift < 63 and (top >> shift) > 0):  # (a shift by 64 bits is undefined)
        for b in range(counts.size):
            counts[b] = 0
        for i in range(size):
            counts[(keys[source[i]] >> shift) & (counts.size - 1)] += 1
        total = 0
        for b in range(counts.size):
            count = counts[b]
            counts[b] = total
            total += count
        for i in range(size):
            digit = (keys[source[i]] >> shift) & (counts.size - 1)
            target[counts[digit]] = source[i]
            counts[digit] += 1
        source, target = target, source
        shift += _RADIX_BITS
        passes += 1
    if passes % 2:  # the sorted order is in scratch
        for i in range(size):
            order[i] = scratch[i]


def warm_radix_order() -> None:
    """Load (or compile) :func:`_radix_order`, which the tiny warm-up frame is too small to reach."""
    order = np.arange(2, dtype=np.int64)
    _radix_order(np.array([1, 0], dtype=np.int64), order, np.empty_like(order), np.empty(1 << _RADIX_BITS, np.int64))


class _Grid:
    """A uniform grid over points (K, 3, K >= 1), one per ``group`` (K,), of cells ``cell_m`` wide (wider where
    the points span more than :data:`_MAX_CELLS` of them): ``order`` the points sorted by cell, ``keys`` their
    cells' keys in that order, and ``shift`` the key offsets of the columns of cells (dx, dy in -reach..reach)
    around a cell, whose dz -reach..reach neighbours are consecutive keys.

    The points lie in cells reach .. size - reach - 1 of each axis: a neighbouring cell past an axis's end
    lands in the empty padding, never in another row or group."""

    def __init__(self, xyz: np.ndarray, group: np.ndarray, cell_m: float, reach: int = 1):
        self.low, high = np.empty(3), np.empty(3)
        _bounds(xyz, self.low, high)
        span = high - self.low
        self.reach = reach
        self.cell = max(cell_m, float(span.max()) / (_MAX_CELLS - 1 - 2 * reach))
        self.sizes = (span / self.cell).astype(np.int64) + 1 + 2 * reach
        keys, self.order = self.keys_of(xyz, group)
        self.keys = keys[self.order]
        steps = range(-reach, reach + 1)
        self.shift = np.array([dx * self.sizes[1] * self.sizes[2] + dy * self.sizes[2] for dx in steps for dy in steps], dtype=np.int64)

    def cells(self) -> int:
        """How many cells hold points."""
        return 1 + int(np.count_nonzero(np.diff(self.keys)))

    def keys_of(self, xyz: np.ndarray, group: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The cells' keys of points (Q, 3) (of group 0 when ``group`` is None) and the order that sorts those
        within ``reach`` cells of the grid (the others, which have no neighbours in it, left out)."""
        keys = np.empty(len(xyz), dtype=np.int64)
        inside = np.empty(len(xyz), dtype=bool)
        group = np.zeros(len(xyz), dtype=np.int64) if group is None else group
        _cell_keys(xyz, group, self.low, self.cell, self.sizes, self.reach, keys, inside)
        order = np.flatnonzero(inside)
        # the order within a cell does not change any result; from a few thousand points a radix sort is about
        # twice as quick as numpy's argsort of int64 (2.3 against 4.2 ms for 10^5 points of 40-bit keys)
        if len(order) < _RADIX_SORT_POINTS:
            return keys, order[np.argsort(keys[order])]
        _radix_order(keys, order, np.empty_like(order), np.empty(1 << _RADIX_BITS, np.int64))
        return keys, order


@kernel
def _advance(key, keys, shift, reach, low, high) -> None:
    """Move each column's range [low[d], high[d]) of sorted ``keys`` to the cells ``key + shift[d] - reach ..
    + reach``. Over keys given in increasing order the ranges only move forward (two pointers each, no search)."""
    count = keys.size
    for d in range(shift.size):
        base = key + shift[d]
        while low[d] < count and keys[low[d]] < base - reach:
            low[d] += 1
        while high[d] < count and keys[high[d]] <= base + reach:
            high[d] += 1


@kernel
def _find(parent, x):
    while parent[x] != x:
        parent[x] = parent[parent[x]]
        x = parent[x]
    return x


@kernel
def _union(parent, a, b) -> None:
    """Join the components of nodes a and b (the larger root under the smaller)."""
    a, b = _find(parent, a), _find(parent, b)
    if a < b:
        parent[b] = a
    elif b < a:
        parent[a] = b


@kernel
def _link(xyz, order, keys, shift, reach, eps_m, whole_cells, parent, low, high) -> None:
    """Union-find over the points ``xyz`` within ``eps_m`` of each other (squared distance <= eps^2), cell by cell
    in key order, each cell pair once; then every node's parent is its root, its component's smallest node.

    With ``whole_cells`` every cell is narrower than eps / sqrt(3), so its points are linked with each other
    without a test, and a neighbouring cell already joined to it is skipped: dense clouds cost per cell pair."""
    limit = eps_m * eps_m
    a0 = 0
    while a0 < order.size:
        a1 = a0 + 1
        while a1 < order.size and keys[a1] == keys[a0]:
            a1 += 1
        if whole_cells:
            for p in range(a0 + 1, a1):
                _union(parent, order[a0], order[p])
        else:
            for p in range(a0, a1):
                for q in range(p + 1, a1):
                    i, k = order[p], order[q]
                    ex, ey, ez = xyz[i, 0] - xyz[k, 0], xyz[i, 1] - xyz[k, 1], xyz[i, 2] - xyz[k, 2]
                    if ex * ex + ey * ey + ez * ez <= limit:
                        _union(parent, i, k)
        _advance(keys[a0], keys, shift, reach, low, high)
        for d in range(shift.size):
            b0 = max(low[d], a1)  # the cells after this one: each cell pair once
            while b0 < high[d]:
                b1 = b0 + 1
                while b1 < high[d] and keys[b1] == keys[b0]:
                    b1 += 1
                if whole_cells and _find(parent, order[a0]) == _find(parent, order[b0]):
                    b0 = b1
                    continue
                joined = False
                for p in range(a0, a1):
                    i = order[p]
                    for q in range(b0, b1):
                        k = order[q]
                        ex, ey, ez = xyz[i, 0] - xyz[k, 0], xyz[i, 1] - xyz[k, 1], xyz[i, 2] - xyz[k, 2]
                        if ex * ex + ey * ey + ez * ez <= limit:
                            _union(parent, i, k)
                            joined = whole_cells  # both cells are one component now: no more tests needed
                            if joined:
                                break
                    if joined:
                        break
                b0 = b1
        a0 = a1
    for node in range(parent.size):  # parents are smaller nodes: in order, a node's parent is final before it
        parent[node] = parent[parent[node]]


#: cells of single linkage are this much narrower than eps / sqrt(3): any two points of one cell are within eps
#: despite rounding
_CELL_MARGIN = 1.0 - 1e-9
#: points per eps-wide cell from which single linkage links whole cells (measured on the candidates of 20 masks in
#: ``benchmarks/labeling_speed.synthetic_frame``: 1.4 per cell at 10^3 radar points, 5.7 at 10^4 (either way the
#: same time), 37 at 10^5 (5 times faster))
_DENSE_POINTS_PER_CELL = 8


def linked_components(xyz: np.ndarray, group: np.ndarray, eps_m: float) -> np.ndarray:
    """(K,) per point of ``xyz`` (K, 3) the smallest index of its cluster: points of the same ``group`` (K,)
    within ``eps_m`` of each other (squared distance <= eps^2) linked, single linkage."""
    parent = np.arange(len(xyz))
    if len(xyz):
        grid, whole = _Grid(xyz, group, eps_m, reach=1), False
        if len(xyz) >= _DENSE_POINTS_PER_CELL * grid.cells():  # dense: cells of whole components pay
            cell = eps_m / np.sqrt(3.0) * _CELL_MARGIN
            fine = _Grid(xyz, group, cell, reach=2)
            if fine.cell == cell:  # not widened for a huge span
                grid, whole = fine, True
        zeros = np.zeros(len(grid.shift), np.int64)
        _link(xyz, grid.order, grid.keys, grid.shift, grid.reach, float(eps_m), whole, parent, zeros, zeros.copy())
    return parent


@kernel
def _grown(query_xyz, query_order, query_keys, xyz, order, keys, shift, radius_m, query_point, member_instance, claim_start, claim_instance,
           row_px, reach_px, bottom_px, below, stamp, found_point, found_instance, low, high) -> int:
    """:func:`grown_pairs` into ``found_point``, ``found_instance`` while they have room; returns how many there are.

    ``stamp`` (M,) starts at -1: per query, the instances its point already has (claimed) or was found near are
    marked with the query's index, so each (point, instance) is tested and written once."""
    count = 0
    for q in query_order:
        point = query_point[q]
        for c in range(claim_start[point], claim_start[point + 1]):
            stamp[claim_instance[c]] = q
        _advance(query_keys[q], keys, shift, 1, low, high)
        for d in range(shift.size):
            for p in range(low[d], high[d]):
                k = order[p]
                j = member_instance[k]
                if stamp[j] == q:
                    continue
                ex, ey, ez = query_xyz[q, 0] - xyz[k, 0], query_xyz[q, 1] - xyz[k, 1], query_xyz[q, 2] - xyz[k, 2]
                if np.sqrt(ex * ex + ey * ey + ez * ez) < radius_m:
                    stamp[j] = q  # the same for every member of instance j: decided once
                    if not below or row_px[point] <= bottom_px[j] + reach_px[point]:
                        if count < found_point.size:
                            found_point[count], found_instance[count] = point, j
                        count += 1
    return count


def grown_pairs(query_xyz: np.ndarray, query_point: np.ndarray, xyz: np.ndarray, member_point: np.ndarray, member_instance: np.ndarray,
                masks: int, radius_m: float, row_px: np.ndarray, bottom_px: np.ndarray, reach_px: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """The (point, instance) pairs that growing adds (``caal.labeling.robust``, step 4), sorted by point then
    instance: a query point (Q, 3), point ``query_point`` (Q,) int64 of the scan, lies less than ``radius_m`` from
    a member (K, 3) of instance ``member_instance`` (K,) int64 (of ``masks`` instances), the pair is not a member
    pair already (members' ``member_point`` (K,) with their instances), and, with ``reach_px`` (N,), its row
    ``row_px`` (N,) is not more than that below the instance's last row ``bottom_px`` (M,).

    What every (query, member) pair within the radius gave after numpy's ``isin`` and ``unique``, without making
    those pairs: most of them are a member's own instance."""
    none = np.zeros(0, np.int64)
    if len(xyz) == 0 or len(query_xyz) == 0:
        return none, none
    points = int(max(query_point.max(), member_point.max())) + 1
    claim_order = np.argsort(member_point, kind="stable")
    claim_start = np.zeros(points + 1, np.int64)
    np.cumsum(np.bincount(member_point, minlength=points), out=claim_start[1:])
    claim_instance = np.ascontiguousarray(member_instance[claim_order], dtype=np.int64)
    grid = _Grid(xyz, np.zeros(len(xyz), dtype=np.int64), radius_m)
    query_keys, query_order = grid.keys_of(query_xyz)
    below = reach_px is not None
    reach = np.ascontiguousarray(reach_px if below else np.zeros(len(row_px)), dtype=np.float64)
    args = (query_xyz, query_order, query_keys, xyz, grid.order, grid.keys, grid.shift, float(radius_m), np.ascontiguousarray(query_point, dtype=np.int64),
            np.ascontiguousarray(member_instance, dtype=np.int64), claim_start, claim_instance, np.ascontiguousarray(row_px, dtype=np.float64), reach,
            np.ascontiguousarray(bottom_px, dtype=np.float64), below)
    room = len(query_xyz) + len(xyz)
    while True:
        found = np.empty((2, room), dtype=np.int64)
        count = _grown(*args, np.full(masks, -1, np.int64), found[0], found[1], np.zeros(len(grid.shift), np.int64), np.zeros(len(grid.shift), np.int64))
        if count <= room:
            break
        room = count
    grown_point, instance = found[0, :count], found[1, :count]
    order = np.argsort(grown_point * masks + instance)
    return grown_point[order], instance[order]


@kernel
def _nearest(query_xyz, query_order, query_keys, xyz, order, keys, shift, resolved_m, gap, done) -> None:
    """For each query, the distance to its nearest point in the cells around it: written to ``gap[q]`` (at most
    its value there) and ``done[q]`` set where that distance is at most ``resolved_m``, a cell's width, beyond
    which a nearer point may lie outside those cells."""
    low = np.zeros(shift.size, dtype=np.int64)
    high = np.zeros(shift.size, dtype=np.int64)
    for q in query_order:
        _advance(query_keys[q], keys, shift, 1, low, high)
        best = np.inf
        for d in range(shift.size):
            for p in range(low[d], high[d]):
                k = order[p]
                ex, ey, ez = query_xyz[q, 0] - xyz[k, 0], query_xyz[q, 1] - xyz[k, 1], query_xyz[q, 2] - xyz[k, 2]
                best = min(best, ex * ex + ey * ey + ez * ez)
        best = np.sqrt(best)
        if best <= resolved_m:
            gap[q] = min(best, gap[q])
            done[q] = True


#: from this many points, nearest neighbours are first looked for in cells of a quarter of the cap (dense clouds:
#: few points per cell), then the queries left in cells of the cap
_FINE_NEAREST_POINTS = 2000
#: from this many points, SciPy's k-d tree (its distances are the same, bit for bit): queries farther than the
#: cap from every point cost a scan of the 27 cells around them in a grid (measured at 39,000 points, 41,000
#: queries: 150-195 ms in the grid, 113-118 ms in the tree; 3.4 against 4.5 ms at 4,000)
_TREE_NEAREST_POINTS = 20_000


def nearest_distance(query_xyz: np.ndarray, xyz: np.ndarray, cap_m: float) -> np.ndarray:
    """(Q,) each query point's distance to its nearest point of ``xyz`` (K, 3), at most ``cap_m``."""
    if len(xyz) >= _TREE_NEAREST_POINTS:
        from scipy.spatial import cKDTree

        # median splits cost twice the build time of midpoint ones here; the distances are exact either way
        gap, _ = cKDTree(xyz, balanced_tree=False, compact_nodes=False).query(query_xyz, distance_upper_bound=cap_m)
        return np.minimum(gap, float(cap_m))
    gap = np.full(len(query_xyz), float(cap_m))
    done = np.zeros(len(query_xyz), dtype=bool)
    if len(xyz) and len(query_xyz):
        cells = (cap_m / 4, cap_m) if len(xyz) >= _FINE_NEAREST_POINTS else (cap_m,)
        for cell in cells:
            grid = _Grid(xyz, np.zeros(len(xyz), dtype=np.int64), cell)
            query_keys, query_order = grid.keys_of(query_xyz)
            query_order = query_order[~done[query_order]]
            _nearest(query_xyz, query_order, query_keys, xyz, grid.order, grid.keys, grid.shift, grid.cell if cell < cap_m else np.inf, gap, done)
    return gap


#: larger than any point's index (np.iinfo(np.int64).max: a numpy call in a kernel costs compile time)
_NO_POINT = 9_223_372_036_854_775_807


@kernel
def _choose_clusters(cluster, instance, point, p, p_weighted, depth, farthest, min_support, support_fraction, member) -> None:
    """:func:`choose_clusters` into ``member`` (K,) bool (``depth`` (K, 1))."""
    pairs = cluster.size
    rank = np.empty(pairs, dtype=np.int64)
    clusters = 0
    for k in range(pairs):  # a cluster is named by its first pair: numbered in that order, as np.unique would
        if cluster[k] == k:
            rank[k] = clusters
            clusters += 1
    group = np.empty(pairs, dtype=np.int64)
    owner = np.zeros(clusters, dtype=np.int64)
    first = np.empty(clusters, dtype=np.int64)
    for g in range(clusters):
        first[g] = _NO_POINT
    mass = np.zeros(clusters)
    weight = np.zeros(clusters)
    for k in range(pairs):  # sums in pair order, as np.bincount adds
        g = rank[cluster[k]]
        group[k] = g
        owner[g] = instance[k]
        first[g] = min(first[g], point[k])
        mass[g] += p[k]
        weight[g] += p_weighted[k]
    near = np.zeros((clusters, 1))
    _group_medians(depth, group, True, near)
    masks = farthest.size
    eligible = np.zeros(clusters, dtype=np.bool_)
    fits = np.zeros(masks, dtype=np.bool_)
    for g in range(clusters):
        eligible[g] = mass[g] >= min_support and near[g, 0] <= farthest[owner[g]]
        fits[owner[g]] |= eligible[g]
    heaviest = np.zeros(masks)
    for g in range(clusters):
        if not fits[owner[g]]:  # nothing of the instance fits the mask's size: its choice by support alone
            eligible[g] = mass[g] >= min_support
        if not eligible[g]:
            weight[g] = 0.0
        heaviest[owner[g]] = max(heaviest[owner[g]], weight[g])
    best = np.empty(masks, dtype=np.int64)
    for j in range(masks):
        best[j] = -1
    for g in range(clusters):  # per instance the nearest strong cluster, the first point breaking ties
        if eligible[g] and weight[g] >= support_fraction * heaviest[owner[g]]:
            b = best[owner[g]]
            if b < 0 or near[g, 0] < near[b, 0] or (near[g, 0] == near[b, 0] and first[g] < first[b]):
                best[owner[g]] = g
    chosen = np.zeros(clusters, dtype=np.bool_)
    for j in range(masks):
        if best[j] >= 0:
            chosen[best[j]] = True
    for k in range(pairs):
        member[k] = chosen[group[k]]


def choose_clusters(cluster, instance, point, p, p_weighted, depth, farthest, min_support: float, support_fraction: float) -> np.ndarray:
    """(K,) bool: the candidate pairs in the cluster each instance keeps (``caal.labeling.robust``, step 2).

    cluster : (K,) int64 each pair's cluster, named by its first pair's index (:func:`linked_components`)
    instance, point : (K,) int64 the pair's instance and point; p : (K,) its membership; p_weighted : (K,)
    membership ** support_power; depth : (K,) the point's camera depth; farthest : (M,) each instance's farthest
    plausible depth.

    A cluster qualifies with mass (sum of p) >= ``min_support`` and its lower-median depth within ``farthest``
    (by mass alone where none of the instance's clusters is that near); among those of an instance whose
    weight (sum of p_weighted) is at least ``support_fraction`` of the heaviest, the nearest wins (ties: the
    one with the first point)."""
    member = np.zeros(len(cluster), dtype=bool)
    if len(cluster):
        as_int = [np.ascontiguousarray(a, dtype=np.int64) for a in (cluster, instance, point)]
        as_float = [np.ascontiguousarray(a, dtype=np.float64) for a in (p, p_weighted, np.reshape(depth, (-1, 1)), farthest)]
        _choose_clusters(*as_int, *as_float, float(min_support), float(support_fraction), member)
    return member


@kernel
def _candidate_pairs(point, mask, prob, row_px, bottom_px, reach_px, min_membership, below, keep) -> None:
    for k in range(point.size):
        i, j = point[k], mask[k]
        keep[k] = prob[k] >= min_membership and (not below or row_px[i] <= bottom_px[j] + reach_px[i] or bottom_px[j] < 0)


def candidate_pairs(point: np.ndarray, mask: np.ndarray, prob: np.ndarray, row_px: np.ndarray, bottom_px: np.ndarray, reach_px: np.ndarray | None,
                    min_membership: float) -> np.ndarray:
    """(K,) bool: which of the (point, mask) pairs of membership ``prob`` (K,) are candidates: the membership is at
    least ``min_membership`` and, given ``reach_px`` (N,), the point's row ``row_px`` (N,) is not more than
    ``reach_px`` below the mask's bottom row ``bottom_px`` (M,) (a mask of no pixels, bottom row -1, bounds nothing)."""
    keep = np.zeros(len(point), dtype=bool)
    below = reach_px is not None
    reach = np.ascontiguousarray(reach_px if below else np.zeros(len(row_px)), dtype=np.float64)
    _candidate_pairs(np.ascontiguousarray(point, dtype=np.int64), np.ascontiguousarray(mask, dtype=np.int64), np.ascontiguousarray(prob, dtype=np.float64),
                     np.ascontiguousarray(row_px, dtype=np.int64), np.ascontiguousarray(bottom_px, dtype=np.int64), reach, float(min_membership), below, keep)
    return keep


@kernel
def _final_choice(claim_starts, claim_mask, claim, distance, joined, member_starts, member_mask, prob, scores, min_membership, final, features, grown) -> None:
    for i in range(final.size):
        best = -1
        for e in range(claim_starts[i], claim_starts[i + 1]):  # the largest claim, the first mask of equal ones (np.argmax)
            if claim[e] > 0.0 and (best < 0 or claim[e] > claim[best] or (claim[e] == claim[best] and claim_mask[e] < claim_mask[best])):
                best = e
        if best >= 0:
            j = claim_mask[best]
            final[i] = j
            features[i, 0] = 0.0
            for e in range(member_starts[i], member_starts[i + 1]):
                if member_mask[e] == j:
                    features[i, 0] = prob[e]
            features[i, 1] = scores[j]
            features[i, 3] = distance[best]
            second = 0.0  # the second largest of the row's claims, repeats counted (a mask of no claim: 0)
            for e in range(claim_starts[i], claim_starts[i + 1]):
                if e != best:
                    second = max(second, claim[e])
            features[i, 4] = second / claim[best]
            grown[i] = joined[best]
        else:
            final[i] = -1
            likeliest = -1
            rival = False
            for e in range(member_starts[i], member_starts[i + 1]):  # masks ascending: the first of equal largest
                if likeliest < 0 or prob[e] > prob[likeliest]:
                    likeliest = e
                rival = rival or prob[e] >= min_membership
            features[i, 0] = prob[likeliest] if likeliest >= 0 else 0.0
            features[i, 1] = scores[member_mask[likeliest]] if likeliest >= 0 else 0.0
            features[i, 3] = 1.0
            features[i, 4] = 1.0 if rival else 0.0


def final_choice(claim_point: np.ndarray, claim_mask: np.ndarray, claim: np.ndarray, distance: np.ndarray, joined: np.ndarray, membership,
                 scores: np.ndarray, min_membership: float, features: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each point's instance (N,) int64: the mask of its largest claim (the pairs ``claim_point``, ``claim_mask``
    (C,), each once, with ``claim`` (C,)) where that is > 0 (the first mask of equal largest), else -1; and whether
    that claim came from growth (``joined`` (C,)), (N,) bool. Fills ``features`` (N, >= 5) columns 0, 1, 3, 4
    (``caal.labeling.robust.FEATURES``): for a labeled point its membership (``membership``: a
    :class:`caal.labeling.robust.Membership`), its mask's score, the claim's ``distance`` and the second largest
    claim over its own; for an unlabeled one its likeliest mask's membership and score (0 where it is in no mask),
    1, and whether any membership reaches ``min_membership``."""
    count = membership.shape[0]
    order = np.argsort(claim_point, kind="stable")
    claim_starts = np.concatenate([[0], np.cumsum(np.bincount(claim_point, minlength=count))])
    final, grown = np.empty(count, dtype=np.int64), np.zeros(count, dtype=bool)
    as_float = [np.ascontiguousarray(a[order], dtype=np.float64) for a in (claim, distance)]
    _final_choice(claim_starts, np.ascontiguousarray(claim_mask[order], dtype=np.int64), *as_float, np.ascontiguousarray(joined[order], dtype=np.bool_),
                  membership.starts(), np.ascontiguousarray(membership.mask, dtype=np.int64), np.ascontiguousarray(membership.prob, dtype=np.float64),
                  np.ascontiguousarray(scores, dtype=np.float64), float(min_membership), final, features, grown)
    return final, grown
