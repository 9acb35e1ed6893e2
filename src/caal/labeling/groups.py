"""Statistics per group of points (per instance, per cluster) in a few numpy calls (medians in a compiled pass),
not a Python loop over groups.

``groups`` is an (N,) int array of group numbers 0..count-1; every function returns (count,) values, 0 for an
empty group.
"""

from __future__ import annotations

import numpy as np

from caal.jit import kernel


def unique_indices(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``np.unique(values, return_inverse=True)`` of small non-negative integers (indices into a frame's masks),
    by counting instead of sorting: the sorted distinct values (U,) and each value's place among them (K,)."""
    values = np.asarray(values, dtype=np.int64).reshape(-1)
    if len(values) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    present = np.bincount(values) > 0
    return np.flatnonzero(present), (np.cumsum(present) - 1)[values]


def group_sizes(groups: np.ndarray, count: int) -> np.ndarray:
    return np.bincount(groups, minlength=count)


def group_mean(values: np.ndarray, groups: np.ndarray, count: int) -> np.ndarray:
    sizes = group_sizes(groups, count)
    return np.bincount(groups, weights=values, minlength=count) / np.maximum(sizes, 1)


def group_std(values: np.ndarray, groups: np.ndarray, count: int, mean: np.ndarray | None = None) -> np.ndarray:
    """Population standard deviation (``np.std``'s default) per group."""
    mean = group_mean(values, groups, count) if mean is None else mean
    sizes = group_sizes(groups, count)
    return np.sqrt(np.bincount(groups, weights=(values - mean[groups]) ** 2, minlength=count) / np.maximum(sizes, 1))


def group_median(values: np.ndarray, groups: np.ndarray, count: int, lower: bool = False) -> np.ndarray:
    """Median per group as ``np.median`` gives it (the mean of the two middle values for an even size), or
    with ``lower`` the lower middle value."""
    return group_medians(np.asarray(values, dtype=np.float64).reshape(-1, 1), groups, count, lower)[:, 0]


def group_medians(values: np.ndarray, groups: np.ndarray, count: int, lower: bool = False) -> np.ndarray:
    """(count, D) :func:`group_median` of each column of ``values`` (K, D), in one compiled pass."""
    values = np.ascontiguousarray(values, dtype=np.float64)
    median = np.zeros((count, values.shape[1]))
    if len(values):
        _group_medians(values, np.ascontiguousarray(groups, dtype=np.int64), bool(lower), median)
    return median


@kernel
def _kth_smallest(part, size, k):
    """The k-th smallest (0-based) of ``part[:size]``, which it reorders: Wirth's selection, plain loops (a numpy
    function in a kernel costs seconds of compile time on a machine's first run)."""
    low, high = 0, size - 1
    while low < high:
        pivot = part[k]
        i, j = low, high
        while i <= j:
            while part[i] < pivot:
                i += 1
            while pivot < part[j]:
                j -= 1
            if i <= j:
                part[i], part[j] = part[j], part[i]
                i += 1
                j -= 1
        if j < k:
            low = i
        if k < i:
            high = j
    return part[k]


@kernel
def _group_medians(values, groups, lower, median) -> None:
    """``median[g, d]``: the middle of the sorted values[k, d] of the k in group g (the two middle ones'
    mean, or with ``lower`` the lower one, for an even count), found by selection; rows of empty groups left
    as they are."""
    count = median.shape[0]
    starts = np.zeros(count + 1, dtype=np.int64)  # group g's members are order[starts[g]:starts[g + 1]]
    for k in range(groups.size):
        starts[groups[k] + 1] += 1
    for g in range(count):
        starts[g + 1] += starts[g]
    fill = np.empty(count, dtype=np.int64)
    for g in range(count):
        fill[g] = starts[g]
    order = np.empty(groups.size, dtype=np.int64)
    for k in range(groups.size):
        order[fill[groups[k]]] = k
        fill[groups[k]] += 1
    part = np.empty(groups.size)
    for d in range(values.shape[1]):
        for g in range(count):
            size = starts[g + 1] - starts[g]
            if size == 0:
                continue
            for i in range(size):
                part[i] = values[order[starts[g] + i], d]
            low = _kth_smallest(part, size, (size - 1) // 2)
            median[g, d] = low if lower or size % 2 == 1 else (low + _kth_smallest(part, size, size // 2)) / 2
