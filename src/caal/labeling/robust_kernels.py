"""Compiled kernels of the robust labeling method (:mod:`caal.labeling.robust`): soft membership of each point
in each mask, the clusters of each instance's candidates, and neighbours in 3D. Each gives exactly what the
numpy or SciPy formulation it replaced gave (same sums in the same order, same distance tests), checked in
``tests/test_robust.py``.

The kernels are plain loops writing into arrays numpy allocated (sorting, too, is numpy's): every numpy
function used inside a kernel adds to its compile time on a machine's first run.
"""

from __future__ import annotations

import numpy as np

from caal.io.rle_kernels import _count_ends_up_to
from caal.jit import kernel


@kernel
def _soft_membership(prob, pixels, index, sigma_px, width, height, sample_offsets, sample_weights, boxes, flat, run_offsets, table, start, samples_u, samples_v):
    """Fill ``prob`` (N, M) with the mass of point i's pixel Gaussian inside mask j (:func:`soft_membership_kernel`);
    ``samples_u``, ``samples_v`` (S,) int64 are scratch space."""
    masks = boxes.shape[0]
    samples = sample_weights.size
    area = height * width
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
            prob[i, j] = mass / seen


def soft_membership_kernel(pixels, index, sigma_px, width, height, sample_offsets, sample_weights, boxes, flat, run_offsets, table, start) -> np.ndarray:
    """(N, M) float64: the mass of point i's pixel Gaussian inside mask j (see ``robust.soft_membership``).

    pixels : (N, 2) int64 the points' pixels (column, row); only the points ``index`` (V,) are computed
    sigma_px : (N, 2) float64 each point's pixel sigma along columns and rows
    sample_offsets : (S, 2) float64 the samples' offsets in sigma (the first is the pixel itself)
    sample_weights : (S,) float64 the Gaussian mass each sample stands for
    boxes : (M, 4) int64 the masks' bounding boxes; flat, run_offsets, table, start: the masks' run ends and
    column table (:class:`caal.io.masks.InstanceMasks`)

    A (point, mask) pair is looked at when the point lies within 2 sigma + 1 px of the mask's box; samples
    outside the image count in neither the mass nor the total it is divided by.
    """
    prob = np.zeros((len(pixels), len(boxes)))
    scratch = np.empty((2, len(sample_weights)), dtype=np.int64)
    _soft_membership(prob, pixels, index, sigma_px, width, height, sample_offsets, sample_weights, boxes, flat, run_offsets, table, start, scratch[0], scratch[1])
    return prob


#: cells per axis at most (plus padding), so that a cell's key (group, x, y, z) fits in an int64 for 65,535 groups
_MAX_CELLS = 1 << 15


@kernel
def _cell_keys(xyz, group, low, cell, sizes, keys, inside) -> None:
    """Each point's cell key in the grid of corner ``low`` (3,), cell width ``cell`` and ``sizes`` (3,) cells per
    axis: ``((group * sizes[0] + x) * sizes[1] + y) * sizes[2] + z`` with x, y, z = floor((p - low) / cell) + 1;
    ``inside`` says whether every axis's cell lies in 0 .. size - 1 (within one cell of the grid's points)."""
    for k in range(xyz.shape[0]):
        key = group[k]
        within = True
        for axis in range(3):
            at = np.floor((xyz[k, axis] - low[axis]) / cell) + 1.0
            within = within and at >= 0.0 and at <= sizes[axis] - 1
            key = key * sizes[axis] + np.int64(at) if within else 0
        keys[k], inside[k] = key, within


class _Grid:
    """A uniform grid of cells at least ``reach_m`` wide over points (K, 3, K >= 1), one per ``group`` (K,):
    ``order`` the points sorted by cell, ``keys`` their cells' keys in that order, ``shift`` (9,) the key offsets
    of the 9 columns of cells (dx, dy in -1..1) around a cell (its dz -1..1 neighbours are consecutive keys).

    The points lie in cells 1 .. size - 2 of each axis: a neighbouring cell past an axis's end lands in the
    empty padding, never in another row or group."""

    def __init__(self, xyz: np.ndarray, group: np.ndarray, reach_m: float):
        self.low = xyz.min(axis=0)
        span = xyz.max(axis=0) - self.low
        self.cell = max(reach_m, float(span.max()) / (_MAX_CELLS - 3))
        self.sizes = (span / self.cell).astype(np.int64) + 3
        keys, self.order = self.keys_of(xyz, group)
        self.keys = keys[self.order]
        self.shift = np.array([dx * self.sizes[1] * self.sizes[2] + dy * self.sizes[2] for dx in (-1, 0, 1) for dy in (-1, 0, 1)], dtype=np.int64)

    def keys_of(self, xyz: np.ndarray, group: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The cells' keys of points (Q, 3) (of group 0 when ``group`` is None) and the order that sorts those
        within one cell of the grid (the others, which have no neighbours in it, left out)."""
        keys = np.empty(len(xyz), dtype=np.int64)
        inside = np.empty(len(xyz), dtype=bool)
        group = np.zeros(len(xyz), dtype=np.int64) if group is None else group
        _cell_keys(xyz, group, self.low, self.cell, self.sizes, keys, inside)
        order = np.flatnonzero(inside)
        return keys, order[np.argsort(keys[order], kind="stable")]


@kernel
def _advance(key, keys, shift, low, high) -> None:
    """Move each column's range [low[d], high[d]) of sorted ``keys`` to the cells ``key + shift[d] - 1 .. + 1``.
    Over keys given in increasing order the ranges only move forward (two pointers each, no search)."""
    count = keys.size
    for d in range(9):
        base = key + shift[d]
        while low[d] < count and keys[low[d]] < base - 1:
            low[d] += 1
        while high[d] < count and keys[high[d]] <= base + 1:
            high[d] += 1


@kernel
def _find(parent, x):
    while parent[x] != x:
        parent[x] = parent[parent[x]]
        x = parent[x]
    return x


@kernel
def _link(xyz, order, keys, shift, eps_m, parent, low, high) -> None:
    """Union-find over the points ``xyz`` within ``eps_m`` of each other (squared distance <= eps^2, the later
    root under the smaller), visiting the neighbouring cells of each point in cell order; then every node's
    parent is its root, its component's smallest node."""
    limit = eps_m * eps_m
    for p in range(order.size):
        i = order[p]
        _advance(keys[p], keys, shift, low, high)
        for d in range(9):
            for q in range(max(low[d], p + 1), high[d]):  # each pair once: from the earlier in cell order
                k = order[q]
                ex, ey, ez = xyz[i, 0] - xyz[k, 0], xyz[i, 1] - xyz[k, 1], xyz[i, 2] - xyz[k, 2]
                if ex * ex + ey * ey + ez * ez <= limit:
                    a, b = _find(parent, i), _find(parent, k)
                    if a < b:
                        parent[b] = a
                    elif b < a:
                        parent[a] = b
    for node in range(parent.size):  # parents are smaller nodes: in order, a node's parent is final before it
        parent[node] = parent[parent[node]]


def linked_components(xyz: np.ndarray, group: np.ndarray, eps_m: float) -> np.ndarray:
    """(K,) per point of ``xyz`` (K, 3) the smallest index of its cluster: points of the same ``group`` (K,)
    within ``eps_m`` of each other (squared distance <= eps^2) linked, single linkage."""
    parent = np.arange(len(xyz))
    if len(xyz):
        grid = _Grid(xyz, group, eps_m)
        _link(xyz, grid.order, grid.keys, grid.shift, float(eps_m), parent, np.zeros(9, np.int64), np.zeros(9, np.int64))
    return parent


@kernel
def _pairs(query_xyz, query_order, query_keys, xyz, order, keys, shift, radius_m, found_q, found_k, low, high) -> int:
    """Write the pairs (q, k) less than ``radius_m`` apart into ``found_q``, ``found_k`` while they have room;
    returns how many there are (more than their size: call again with more room)."""
    count = 0
    for q in query_order:
        _advance(query_keys[q], keys, shift, low, high)
        for d in range(9):
            for p in range(low[d], high[d]):
                k = order[p]
                ex, ey, ez = query_xyz[q, 0] - xyz[k, 0], query_xyz[q, 1] - xyz[k, 1], query_xyz[q, 2] - xyz[k, 2]
                if np.sqrt(ex * ex + ey * ey + ez * ez) < radius_m:
                    if count < found_q.size:
                        found_q[count], found_k[count] = q, k
                    count += 1
    return count


def pairs_within(query_xyz: np.ndarray, xyz: np.ndarray, radius_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Every pair (q, k) of a query point (Q, 3) and a point (K, 3) less than ``radius_m`` apart (Euclidean
    distance < radius): two (P,) int64 arrays, in no particular order."""
    if len(xyz) == 0 or len(query_xyz) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    grid = _Grid(xyz, np.zeros(len(xyz), dtype=np.int64), radius_m)
    query_keys, query_order = grid.keys_of(query_xyz)
    room = 4 * (len(query_xyz) + len(xyz))
    while True:
        found = np.empty((2, room), dtype=np.int64)
        count = _pairs(query_xyz, query_order, query_keys, xyz, grid.order, grid.keys, grid.shift, float(radius_m), found[0], found[1],
                       np.zeros(9, np.int64), np.zeros(9, np.int64))
        if count <= room:
            return found[0, :count], found[1, :count]
        room = count


@kernel
def _nearest(query_xyz, query_order, query_keys, xyz, order, keys, shift, gap, low, high) -> None:
    """``gap[q]`` = min(gap[q], the distance from query q to its nearest point in the neighbouring cells)."""
    for q in query_order:
        _advance(query_keys[q], keys, shift, low, high)
        best = np.inf
        for d in range(9):
            for p in range(low[d], high[d]):
                k = order[p]
                ex, ey, ez = query_xyz[q, 0] - xyz[k, 0], query_xyz[q, 1] - xyz[k, 1], query_xyz[q, 2] - xyz[k, 2]
                best = min(best, ex * ex + ey * ey + ez * ez)
        gap[q] = min(np.sqrt(best), gap[q])


def nearest_distance(query_xyz: np.ndarray, xyz: np.ndarray, cap_m: float) -> np.ndarray:
    """(Q,) each query point's distance to its nearest point of ``xyz`` (K, 3), at most ``cap_m``."""
    gap = np.full(len(query_xyz), float(cap_m))
    if len(xyz) and len(query_xyz):
        grid = _Grid(xyz, np.zeros(len(xyz), dtype=np.int64), cap_m)
        query_keys, query_order = grid.keys_of(query_xyz)
        _nearest(query_xyz, query_order, query_keys, xyz, grid.order, grid.keys, grid.shift, gap, np.zeros(9, np.int64), np.zeros(9, np.int64))
    return gap
