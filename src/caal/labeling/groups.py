"""Statistics per group of points (per instance, per cluster) in a few numpy calls, not a loop over groups.

``groups`` is an (N,) int array of group numbers 0..count-1; every function returns (count,) values, 0 for an
empty group.
"""

from __future__ import annotations

import numpy as np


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
    sizes = group_sizes(groups, count)
    ordered = values[np.lexsort((values, groups))]
    starts = np.cumsum(sizes) - sizes
    present = sizes > 0
    median = np.zeros(count)
    low = ordered[(starts + (sizes - 1) // 2)[present]]
    median[present] = low if lower else (low + ordered[(starts + sizes // 2)[present]]) / 2
    return median
