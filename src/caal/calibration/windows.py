"""Static poses of a continuous recording: still windows found from the images, frames chosen in them.

A user records continuously and holds the target still at each pose. Each image is compared, at low
resolution, with the first image of the current still run (its anchor): after a gain correction for
exposure changes, pixels that changed by more than the noise are counted in small boxes; a compact region
of changed pixels (the board moving) ends the run. A run of at least ``min_still_s`` is a pose; so is an
isolated snapshot (an image with no neighbour within ``max_gap_s``: sessions captured one still at a
time). The moving images between runs are not poses.

Within each window a few images spread over it are used (a 30 Hz camera gives hundreds) and every radar
scan inside it; the calibration then checks that the board's corners agree across the chosen images and
that the reflector agrees across the scans (frames that disagree drop out).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable

import cv2
import numpy as np

from caal.calibration.ml import MAD_TO_SIGMA
from caal.config import WindowConfig
from caal.errors import CaalError
from caal.model import CameraImage, PoseWindow



@dataclass
class StillRun:
    """Consecutive images without motion between them and their run's first image."""

    stamps_ns: list[int] = field(default_factory=list)
    #: time since the previous image (before the run) and to the next one (after it), ns; inf at the ends
    gap_before_ns: float = np.inf
    gap_after_ns: float = np.inf

    @property
    def duration_s(self) -> float:
        return (self.stamps_ns[-1] - self.stamps_ns[0]) / 1e9


def motion_score(anchor: np.ndarray, thumbnail: np.ndarray, config: WindowConfig) -> float:
    """Largest fraction of changed pixels in any ``motion_box_px`` square between two thumbnails (H, W) uint8.

    The second image is compared with the first scaled by their brightness ratio (exposure changes), and
    a pixel counts as changed above ``motion_min_gray`` gray levels and ``motion_noise_sigmas`` robust
    noise sigmas of the difference image. When the typical pixel changed by more than ``motion_min_gray``,
    the whole view changed and the score is 1.
    """
    if anchor.shape != thumbnail.shape:
        return 1.0
    a = anchor.astype(np.float32)
    b = thumbnail.astype(np.float32)
    gain = (float(b.mean()) + 1.0) / (float(a.mean()) + 1.0)
    difference = cv2.absdiff(b, a * gain)
    noise = MAD_TO_SIGMA * float(np.median(difference))
    if noise > config.motion_min_gray:
        return 1.0  # most of the image changed: the camera or the whole scene moved
    changed = (difference > max(config.motion_min_gray, config.motion_noise_sigmas * noise)).astype(np.float32)
    box = max(int(config.motion_box_px), 1)
    return float(cv2.boxFilter(changed, -1, (box, box), normalize=True, borderType=cv2.BORDER_CONSTANT).max())


def still_runs(images: Iterable[CameraImage], config: WindowConfig, on_image=None, on_error=None) -> list[StillRun]:
    """Split an image stream (stamp order) into still runs.

    ``on_image(image)`` is called after each image (progress). Images are decoded at
    ``1 / thumbnail_reduction`` of their size and dropped right away: memory stays flat. An image that
    cannot be decoded raises CaalError, or, with ``on_error(image, error)``, is reported there and left out.
    """
    max_gap_ns = config.max_gap_s * 1e9
    runs: list[StillRun] = []
    anchor = None
    previous = None
    for image in images:
        try:
            thumbnail = image.gray(config.thumbnail_reduction)
        except CaalError as exc:
            if on_error is None:
                raise
            on_error(image, exc)
            continue
        stamp = int(image.stamp_ns)
        gap = np.inf if previous is None else stamp - previous
        if anchor is not None and gap <= max_gap_ns and motion_score(anchor, thumbnail, config) <= config.motion_fraction:
            runs[-1].stamps_ns.append(stamp)
        else:
            if runs:
                runs[-1].gap_after_ns = gap
            runs.append(StillRun([stamp], gap_before_ns=gap))
            anchor = thumbnail
        previous = stamp
        if on_image is not None:
            on_image(image)
    return runs


def is_pose(run: StillRun, config: WindowConfig) -> bool:
    """A run long enough, or a snapshot isolated in time on both sides."""
    max_gap_ns = config.max_gap_s * 1e9
    return run.duration_s >= config.min_still_s or (run.gap_before_ns > max_gap_ns and run.gap_after_ns > max_gap_ns)


@dataclass
class FoundWindow:
    """A pose window found from the data, with the images it was found in."""

    window: PoseWindow
    image_stamps_ns: list[int]
    snapshot: bool


def find_still_windows(images: Iterable[CameraImage], config: WindowConfig, on_image=None, on_error=None) -> list[FoundWindow]:
    """The still windows of an image stream, in time order (pose ids 000, 001, ...); see :func:`still_runs`.

    Raises
    ------
    CaalError
        When no window is found (the message says what was seen).
    """
    runs = still_runs(images, config, on_image, on_error)
    found = []
    for run in runs:
        if is_pose(run, config):
            window = PoseWindow(f"{len(found):03d}", run.stamps_ns[0], run.stamps_ns[-1])
            max_gap_ns = config.max_gap_s * 1e9
            found.append(FoundWindow(window, run.stamps_ns, run.gap_before_ns > max_gap_ns and run.gap_after_ns > max_gap_ns))
    if not found:
        longest = max((r.duration_s for r in runs), default=0.0)
        raise CaalError(
            f"no still window found in {sum(len(r.stamps_ns) for r in runs)} images (longest still stretch {longest:.2f} s, "
            f"need {config.min_still_s} s): hold the target still at each pose, or give poses.csv"
        )
    return found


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


def choose_images(stamps_ns: list[int], config: WindowConfig, trim: bool) -> list[int]:
    """Up to ``images_per_window`` stamps spread evenly over a window (``trim``: without its settling edges)."""
    stamps = trim_edges(stamps_ns, config.edge_images) if trim else list(stamps_ns)
    return spread(stamps, max(int(config.images_per_window), 1))
