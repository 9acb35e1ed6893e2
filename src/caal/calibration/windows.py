"""Pose windows of a continuous recording, and the frames chosen in them.

A user records continuously and holds the target still at each pose; :mod:`caal.calibration.still_regions`
finds those still windows (:class:`FoundWindow`). Within each window a well-spread subset of its images is
used (``windows.images_per_window``; a 30 Hz camera gives hundreds) and every radar scan inside it; the
calibration then checks that the board's corners agree across the chosen images and that the reflector
agrees across the scans (frames that disagree drop out).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from caal.config import WindowConfig
from caal.model import PoseWindow


@dataclass
class FoundWindow:
    """A pose window found from the data, with the images it was found in."""

    window: PoseWindow
    image_stamps_ns: list[int]
    snapshot: bool


def trim_edges(stamps_ns: list[int], edge: int) -> list[int]:
    """The stamps without ``edge`` at each end (the board may still be settling), when enough remain."""
    stamps = list(stamps_ns)
    return stamps[edge:-edge] if edge > 0 and len(stamps) > 2 * edge + 1 else stamps


def spread(stamps_ns: list, count: int) -> list:
    """Up to ``count`` of the stamps (or any items), spread evenly over them (all of them for ``count`` <= 0)."""
    stamps = list(stamps_ns)
    if count <= 0 or len(stamps) <= count:
        return stamps
    picks = np.unique(np.round(np.linspace(0, len(stamps) - 1, count)).astype(int))
    return [stamps[k] for k in picks]


def settling_edges(stamps_ns: list[int], config: WindowConfig) -> int:
    """How many images to drop at each end of a found window: ``edge_images`` when its images come faster
    than one per ``settle_s`` (the first and last may show the board settling), else none (a throttled
    camera's image a frame period away from the motion is as still as the others, and holds have few)."""
    if len(stamps_ns) < 2:
        return 0
    interval_s = float(np.median(np.diff(stamps_ns))) / 1e9
    return int(config.edge_images) if interval_s < config.settle_s else 0


def choose_images(stamps_ns: list[int], config: WindowConfig, trim: bool) -> list[int]:
    """Up to ``images_per_window`` stamps spread evenly over a window (``trim``: without its settling edges,
    :func:`settling_edges`)."""
    stamps = trim_edges(stamps_ns, settling_edges(stamps_ns, config)) if trim else list(stamps_ns)
    return spread(stamps, max(int(config.images_per_window), 1))
