"""Still poses of a continuous recording, found where the board is rather than anywhere in the view.

A person walking or a car driving through the view moves pixels while the board is held still, and a
camera that refocuses or changes its gain between images changes every edge a little; a whole-image
stillness test breaks on both. Here the view is tiled into overlapping regions (``windows.region_px``
thumbnail pixels a side, half overlapping) and each region keeps its own still runs, each against the
run's first image; the thumbnails are smoothed first (``windows.smooth_sigma_px``) so that focus and
noise changes do not count as motion.

Where something arrived and stayed (a region's run bounded by motion, with content that region has not
shown in its earlier runs: the board put down, not the street seen again after the board left) the board
is searched for, once per hold, in the run's middle image. The board's still window is then every image
around that one in which the board's own footprint is unchanged: people or cars elsewhere do not shorten
it, and the window's first and last images are checked at full resolution (a thumbnail misses the pixel or
so a board moves at the slow ends of a carry). Where the regions around a board never came to rest (people
or cars all about it), stretches that no window covers are swept for the board every ``_SWEEP_S`` too. A
board found still for less than ``min_still_s`` is listed as a miss. Stretches of the stream in which nothing moved at all are windows without a search, as before:
an isolated snapshot, or a stream with one still pose.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Iterable

import cv2
import numpy as np

from caal.calibration.ml import MAD_TO_SIGMA
from caal.calibration.windows import FoundWindow
from caal.config import WindowConfig
from caal.errors import CaalError
from caal.model import CameraImage, PoseWindow

#: earlier runs' first images kept per region to tell new content from the background seen again
_HISTORY = 6
#: images read at a time while following a found board's stillness forwards and backwards
_CHUNK = 16
#: a window's first and last images (this many at each end) count as still only when their corners lie
#: within this of the found image's (median, full-resolution px)
_END_CHECKS = 2
_END_STILL_PX = 0.3
#: where no board window was found, the board is searched for this often anyway, s
_SWEEP_S = 1.0


@dataclass
class RegionRun:
    """A region's images without motion in it between two changes (or a gap, or the stream's ends)."""

    region: int
    stamps_ns: list[int]
    started_by_motion: bool
    #: whether its first image differs from every earlier run's of the region (something arrived)
    novel: bool = True
    ended_by_motion: bool = False

    @property
    def duration_s(self) -> float:
        return (self.stamps_ns[-1] - self.stamps_ns[0]) / 1e9


@dataclass
class StillBoard:
    """Where the board was found still (full-resolution pixels) and over which images."""

    stamps_ns: list[int]
    center_px: np.ndarray
    spacing_px: float

    @property
    def duration_s(self) -> float:
        return (self.stamps_ns[-1] - self.stamps_ns[0]) / 1e9


@dataclass
class StillSearch:
    """What :func:`find_still_boards` found in a stream."""

    #: boards still for ``min_still_s`` or longer, in time order
    boards: list[StillBoard]
    #: stretches in which nothing moved at all: (stamps, isolated snapshot?) in time order
    still_stretches: list[tuple[list[int], bool]]
    #: one line per board found still too briefly
    misses: list[str]
    images: int
    #: images the board was searched in
    searched_images: int = 0
    #: how long each missed board was still, s
    miss_durations: list[float] = field(default_factory=list)

    @property
    def longest_board_s(self) -> float:
        """The longest any board was found still, s (0 without one)."""
        return max([b.duration_s for b in self.boards] + self.miss_durations, default=0.0)


def region_boxes(shape: tuple[int, int], size: int) -> np.ndarray:
    """(R, 4) int boxes x0, y0, x1, y1 of ``size`` (or the image's side) tiling an (H, W) image at half overlap."""
    height, width = shape
    sw, sh = min(size, width), min(size, height)
    xs = sorted(set(range(0, max(width - sw, 0) + 1, max(sw // 2, 1))) | {width - sw})
    ys = sorted(set(range(0, max(height - sh, 0) + 1, max(sh // 2, 1))) | {height - sh})
    return np.array([(x, y, x + sw, y + sh) for y in ys for x in xs], dtype=int)


def moved(crops: np.ndarray, anchors: np.ndarray, noise: float, config: WindowConfig, where: np.ndarray | None = None,
          gain: np.ndarray | float | None = None) -> np.ndarray:
    """(...) bool over the leading axes: whether some ``motion_box_px`` square of a crop (..., h, w) float32
    has over ``motion_fraction`` of its pixels changed against its anchor (same shape), after a gain for
    exposure; a pixel has changed above ``motion_min_gray`` and ``motion_noise_sigmas`` x ``noise``.
    ``where`` (h, w) bool: only these pixels count. ``gain`` (the leading shape, or a number): the whole
    view's brightness ratio (exposure is global; a crop's own ratio would cancel a bright board leaving a
    dark crop); None takes each crop's own."""
    if gain is None:
        gain = (crops.mean(axis=(-2, -1), keepdims=True) + 1.0) / (anchors.mean(axis=(-2, -1), keepdims=True) + 1.0)
    else:
        gain = np.asarray(gain, dtype=np.float32).reshape(np.shape(gain) + (1, 1))
    changed = (np.abs(crops - anchors * gain) > max(config.motion_min_gray, config.motion_noise_sigmas * noise)).astype(np.float32)
    if where is not None:
        changed *= where
    lead, (h, w) = changed.shape[:-2], changed.shape[-2:]
    b = min(max(int(config.motion_box_px), 1), h, w)
    # the fraction of changed pixels in every b x b square: one box filter over the crops stacked with b - 1
    # empty rows between them (no square mixes two crops; squares cut by an edge count less than a whole one)
    stacked = np.zeros((int(np.prod(lead)), h + b - 1, w), np.float32)
    stacked[:, :h] = changed.reshape(-1, h, w)
    fraction = cv2.boxFilter(stacked.reshape(-1, w), -1, (b, b), normalize=True, borderType=cv2.BORDER_CONSTANT)
    return fraction.reshape(len(stacked), -1).max(axis=1).reshape(lead) > config.motion_fraction


def smooth(thumbnail: np.ndarray, config: WindowConfig) -> np.ndarray:
    """The thumbnail (H, W) as float32, smoothed by ``smooth_sigma_px``: focus and noise changes are not motion."""
    image = thumbnail.astype(np.float32)
    return cv2.GaussianBlur(image, (0, 0), config.smooth_sigma_px) if config.smooth_sigma_px > 0 else image


class RegionMotion:
    """Per-region still runs of a stream of thumbnails (see the module docstring); :meth:`add` each, then :meth:`finish`."""

    def __init__(self, config: WindowConfig):
        self.config = config
        self.boxes: np.ndarray | None = None
        self.anchors: np.ndarray | None = None  # (R, h, w) float32: each open run's first image
        self.history: np.ndarray | None = None  # (R, _HISTORY, h, w) earlier runs' first images (2 images or more)
        self.history_count: np.ndarray | None = None
        self.open: list[RegionRun] = []
        self.runs: list[list[RegionRun]] = []  # per region, in time order
        self.segments: list[tuple[list[int], bool]] = []  # stretches between gaps: (stamps, anything moved?)
        self.previous: np.ndarray | None = None  # the last image, smoothed, and as decoded
        self.previous_raw: np.ndarray | None = None
        self.previous_stamp: int | None = None
        self.noise = 0.0
        self.noise_levels: list[float] = []  # every image's, for the board's own stillness test

    def _crops(self, image: np.ndarray) -> np.ndarray:
        h, w = self.boxes[0, 3] - self.boxes[0, 1], self.boxes[0, 2] - self.boxes[0, 0]
        return np.stack([image[y : y + h, x : x + w] for x, y, _, _ in self.boxes])

    def _start(self, region: int, stamp: int, crop: np.ndarray, by_motion: bool) -> None:
        self.open[region] = RegionRun(region, [stamp], started_by_motion=by_motion)
        self.anchors[region] = crop

    def _close(self, region: int, by_motion: bool) -> None:
        """End the region's open run; one of 2 images or more is checked for new content and remembered (a run
        of one image is something passing through). The history is the one at the run's start: only this
        region's own runs change it."""
        run = self.open[region]
        run.ended_by_motion = by_motion
        self.runs[region].append(run)
        if len(run.stamps_ns) < 2:
            return
        count = int(self.history_count[region])
        if count:
            history = self.history[region, :count]
            run.novel = bool(np.all(moved(np.broadcast_to(self.anchors[region], history.shape), history, self.noise, self.config)))
        if count == _HISTORY:  # the oldest goes
            self.history[region, :-1] = self.history[region, 1:]
            count -= 1
        self.history[region, count] = self.anchors[region]
        self.history_count[region] = count + 1

    def add(self, stamp: int, thumbnail: np.ndarray) -> None:
        raw = thumbnail.astype(np.float32)
        image = smooth(thumbnail, self.config)
        gap = np.inf if self.previous_stamp is None else stamp - self.previous_stamp
        whole_view_changed = False
        if self.previous is not None and image.shape == self.previous.shape:
            # the noise of a difference image, from the whole view against the previous image (people and
            # cars are a small part of it); the typical pixel changing (before smoothing) is the whole view
            # changing, which ends every run
            gain = (image.mean() + 1.0) / (self.previous.mean() + 1.0)
            self.noise = MAD_TO_SIGMA * float(np.median(np.abs(image[::2, ::2] - self.previous[::2, ::2] * gain)))
            self.noise_levels.append(self.noise)
            whole_view_changed = MAD_TO_SIGMA * float(np.median(np.abs(raw[::2, ::2] - self.previous_raw[::2, ::2] * gain))) > self.config.motion_min_gray
        if self.previous is None or gap > self.config.max_gap_s * 1e9 or image.shape != self.previous.shape:
            self._new_segment(stamp, image)
        else:
            crops = self._crops(image)
            changed = np.ones(len(self.boxes), dtype=bool) if whole_view_changed else moved(crops, self.anchors, self.noise, self.config)
            for r in np.flatnonzero(changed):
                self._close(r, by_motion=True)
                self._start(r, stamp, crops[r], by_motion=True)
            for r in np.flatnonzero(~changed):
                self.open[r].stamps_ns.append(stamp)
            stamps, any_moved = self.segments[-1]
            stamps.append(stamp)
            self.segments[-1] = (stamps, any_moved or bool(changed.any()))
        self.previous, self.previous_raw, self.previous_stamp = image, raw, stamp

    def _new_segment(self, stamp: int, image: np.ndarray) -> None:
        """A gap in the stream (or its first image, or a new image size): every region starts a run."""
        self.finish()
        if self.previous is None or image.shape != self.previous.shape:
            self.boxes = region_boxes(image.shape, int(self.config.region_px))
            crops = self._crops(image)
            self.anchors = np.empty_like(crops)
            self.history = np.zeros((len(self.boxes), _HISTORY, *crops.shape[1:]), np.float32)
            self.history_count = np.zeros(len(self.boxes), int)
            self.runs = [[] for _ in self.boxes]  # runs of another image size are not comparable: dropped
            self.open = [None] * len(self.boxes)
        crops = self._crops(image)
        for r in range(len(self.boxes)):
            self._start(r, stamp, crops[r], by_motion=False)
        self.segments.append(([stamp], False))

    def finish(self) -> None:
        for r, run in enumerate(self.open):
            if run is not None:
                self._close(r, by_motion=False)
        self.open = [None] * len(self.open)

    def candidates(self, min_s: float) -> list[RegionRun]:
        """Runs where something arrived and stayed: bounded by motion on a side, new content, 2 images or more,
        ``min_s`` or longer; in order of their middle image."""
        runs = [run for region in self.runs for run in region
                if (run.started_by_motion or run.ended_by_motion) and run.novel and len(run.stamps_ns) >= 2 and run.duration_s >= min_s]
        return sorted(runs, key=lambda r: r.stamps_ns[len(r.stamps_ns) // 2])


#: ``find_board(gray, box)``: the board's corners (N, 2) full-resolution px in the image ``gray``, or None;
#: ``box`` (x0, y0, x1, y1) is where something arrived (a place to look first)
BoardFinder = Callable[[np.ndarray, tuple[int, int, int, int]], "np.ndarray | None"]


def find_still_boards(images: Iterable[CameraImage], read: Callable[[list[int]], Iterable[CameraImage]], find_board: BoardFinder,
                      config: WindowConfig, on_image=None, on_error=None) -> StillSearch:
    """The still boards of an image stream in stamp order (see the module docstring).

    ``read(stamps)`` yields the images of those stamps again, in stamp order (full resolution, for the board
    search). ``on_image(image)`` is called after each image of the first pass (progress); an image that
    cannot be decoded raises CaalError, or, with ``on_error(image, error)``, is reported there and left out.
    Images are decoded at ``1 / thumbnail_reduction`` of their size and dropped right away: memory stays flat.
    """
    motion = RegionMotion(config)
    reduction = int(config.thumbnail_reduction)
    seen: list[int] = []
    for image in images:
        try:
            thumbnail = image.gray(reduction)
        except CaalError as exc:
            if on_error is None:
                raise
            on_error(image, exc)
            continue
        motion.add(int(image.stamp_ns), thumbnail)
        seen.append(int(image.stamp_ns))
        if on_image is not None:
            on_image(image)
    motion.finish()
    if motion.boxes is None:
        return StillSearch([], [], [], 0)
    boxes = motion.boxes * reduction
    noise = float(np.median(motion.noise_levels)) if motion.noise_levels else 0.0
    position = {stamp: k for k, stamp in enumerate(seen)}
    candidates = motion.candidates(0.5 * config.min_still_s)
    by_middle: dict[int, list[RegionRun]] = {}
    for run in candidates:
        by_middle.setdefault(run.stamps_ns[len(run.stamps_ns) // 2], []).append(run)
    found: list[StillBoard] = []
    searched = 0

    def search(images, box_of) -> None:
        nonlocal searched
        for image in images:  # each decoded once at most, in stamp order
            stamp = int(image.stamp_ns)
            if any(b.stamps_ns[0] <= stamp <= b.stamps_ns[-1] for b in found):
                continue  # this hold's board is found already
            try:
                gray = image.gray(1)
            except CaalError:
                continue  # reported by the first pass
            searched += 1
            corners = find_board(gray, box_of(stamp, gray.shape))
            if corners is None or len(corners) < 2:
                continue
            board = _board_window(read, seen, position[stamp], image, corners, noise, config, find_board)
            if len(board.stamps_ns) < 2:
                continue  # the board was moving: found while carried past a still region
            same = next((b for b in found if b.stamps_ns[0] <= board.stamps_ns[-1] and board.stamps_ns[0] <= b.stamps_ns[-1]
                         and np.linalg.norm(b.center_px - board.center_px) <= max(b.spacing_px, board.spacing_px)), None)
            if same is None:
                found.append(board)
            else:
                same.stamps_ns = sorted(set(same.stamps_ns) | set(board.stamps_ns))

    def arrived_box(stamp: int, shape) -> tuple[int, int, int, int]:
        arrived = np.array([boxes[r.region] for r in by_middle[stamp]])
        return int(arrived[:, 0].min()), int(arrived[:, 1].min()), int(arrived[:, 2].max()), int(arrived[:, 3].max())

    search(read(sorted(by_middle)), arrived_box)
    # where no window was found for a while (the regions around a board never came to rest: people or
    # cars all about it), the board is looked for every ``_SWEEP_S`` anyway
    still = [stamps for stamps, moved_there in motion.segments if not moved_there]  # windows already, searched or not
    search(read(_uncovered(seen, found, still)), lambda stamp, shape: (0, 0, shape[1], shape[0]))
    boards, misses, durations = [], [], []
    for board in sorted(found, key=lambda b: b.stamps_ns[0]):
        if board.duration_s >= config.min_still_s:
            boards.append(board)
        else:
            durations.append(board.duration_s)
            misses.append(f"a still board at {_seconds(board.stamps_ns, seen[0])} (at pixel {board.center_px[0]:.0f}, {board.center_px[1]:.0f}) "
                          f"was not used: still for only {board.duration_s:.2f} s in {len(board.stamps_ns)} images (windows.min_still_s {config.min_still_s:g})")
    # a stretch without any motion is a window as before (a snapshot when shorter than min_still_s)
    stretches = [(stamps, (stamps[-1] - stamps[0]) / 1e9 < config.min_still_s) for stamps, moved in motion.segments if not moved]
    return StillSearch(boards, stretches, misses, len(seen), searched, durations)


def find_still_windows(images: Iterable[CameraImage], read: Callable[[list[int]], Iterable[CameraImage]], find_board: BoardFinder,
                       config: WindowConfig, on_image=None, on_error=None) -> tuple[list[FoundWindow], StillSearch]:
    """The pose windows of an image stream (pose ids 000, 001, ... in time order) and the search behind them
    (:func:`find_still_boards`, with the same arguments).

    Raises
    ------
    CaalError
        When no window is found (the message says what was seen).
    """
    search = find_still_boards(images, read, find_board, config, on_image, on_error)
    spans = sorted([(b.stamps_ns, False) for b in search.boards] + search.still_stretches, key=lambda span: span[0][0])
    windows = [FoundWindow(PoseWindow(f"{k:03d}", stamps[0], stamps[-1]), list(stamps), snapshot) for k, (stamps, snapshot) in enumerate(spans)]
    if not windows:
        seen = (f"the board was still for {search.longest_board_s:.2f} s at most" if search.miss_durations
                else f"no board where the view came to rest, {search.searched_images} images searched")
        raise CaalError(f"no still window found in {search.images} images ({seen}; need {config.min_still_s:g} s): "
                        "hold the target still at each pose, or give poses.csv")
    return windows, search


def _board_window(read, seen: list[int], position: int, image: CameraImage, corners: np.ndarray, noise: float, config: WindowConfig,
                  find_board: BoardFinder) -> StillBoard:
    """The board's still images around ``seen[position]`` (the image it was found in): the board's own
    footprint (its corners' hull grown by 1.5 spacings) compared, in thumbnails and under the whole view's
    exposure gain, with that image's, image after image in both directions until it changes or the stream
    has a gap. People or cars elsewhere in the view
    do not matter; one in front of the board ends the window as motion would. A thumbnail misses a board
    that moves by a pixel or so (the slow ends of a carry), so the window's first and last images are then
    checked at full resolution (:func:`_trim_moving_ends`)."""
    reduction = int(config.thumbnail_reduction)
    low, high = corners.min(axis=0), corners.max(axis=0)
    spacing = float(np.sqrt(np.prod(np.maximum(high - low, 1.0)) / len(corners)))
    low, high = (low - 2 * spacing) / reduction, (high + 2 * spacing) / reduction
    first = smooth(image.gray(reduction), config)
    x0, y0 = np.maximum(np.floor(low).astype(int), 0)
    x1, y1 = np.minimum(np.ceil(high).astype(int) + 1, first.shape[::-1])
    anchor = first[y0:y1, x0:x1][None]
    # the board itself (its corners' hull grown by 1.5 spacings: the outer squares and some white margin,
    # which a thumbnail tells from the street where the squares blur to grey), not the box around it: a
    # tilted board's box holds street, where people pass behind the board
    centre = corners.mean(axis=0)
    grown = (corners - centre) * (1.0 + 1.5 * spacing / max(float(np.linalg.norm(corners - centre, axis=1).max()), 1e-6)) + centre
    hull = cv2.convexHull((grown / reduction - (x0, y0)).astype(np.float32))
    board = np.zeros(anchor.shape[1:], np.uint8)
    cv2.fillConvexPoly(board, np.round(hull).astype(np.int32), 1)
    board = board.astype(bool)
    max_gap_ns = config.max_gap_s * 1e9
    stamps = [seen[position]]
    for step in (1, -1):
        k, last, done = position, seen[position], False
        while not done:
            block = seen[k + 1 : k + 1 + _CHUNK] if step > 0 else seen[max(k - _CHUNK, 0) : k]
            if not block:
                break
            images = sorted(read(block), key=lambda im: int(im.stamp_ns), reverse=step < 0)
            for other in images:
                stamp = int(other.stamp_ns)
                if abs(stamp - last) > max_gap_ns:
                    done = True
                    break
                try:
                    thumbnail = smooth(other.gray(reduction), config)
                except CaalError:
                    continue  # reported by the first pass
                if thumbnail.shape != first.shape or moved(thumbnail[y0:y1, x0:x1][None], anchor, noise, config, board,
                                                           (thumbnail.mean() + 1.0) / (first.mean() + 1.0))[0]:
                    done = True
                    break
                stamps.append(stamp)
                last = stamp
            k += step * len(block)
    stamps = _trim_moving_ends(read, sorted(stamps), corners, spacing, find_board)
    return StillBoard(stamps, corners.mean(axis=0), spacing)


def _trim_moving_ends(read, stamps: list[int], corners: np.ndarray, spacing: float, find_board: BoardFinder) -> list[int]:
    """``stamps`` without the images at either end whose board corners (full resolution) lie more than
    ``_END_STILL_PX`` from ``corners`` (median over the corners), at most ``_END_CHECKS`` at each end."""
    low, high = corners.min(axis=0) - 2 * spacing, corners.max(axis=0) + 2 * spacing
    box = (int(low[0]), int(low[1]), int(high[0]) + 1, int(high[1]) + 1)
    ends = sorted(set(stamps[:_END_CHECKS] + stamps[-_END_CHECKS:]))
    moving = set()
    for other in read(ends):
        try:
            found = find_board(other.gray(1), box)
        except CaalError:
            continue
        if found is None or len(found) != len(corners):
            continue  # not comparable (a partial ChArUco view): the thumbnail test stands
        if np.linalg.norm(found[0] - corners[0]) > np.linalg.norm(found[-1] - corners[0]):
            found = found[::-1]
        if float(np.median(np.linalg.norm(found - corners, axis=1))) > _END_STILL_PX:
            moving.add(int(other.stamp_ns))
    first, last = 0, len(stamps)
    while first < last and stamps[first] in moving and first < _END_CHECKS:
        first += 1
    while last > first and stamps[last - 1] in moving and len(stamps) - last < _END_CHECKS:
        last -= 1
    return stamps[first:last]


def _uncovered(seen: list[int], found: list[StillBoard], still: list[list[int]]) -> list[int]:
    """Stamps ``_SWEEP_S`` apart through the stream where neither a found board nor a stretch without any
    motion (``still``) covers it."""
    covered = np.zeros(len(seen), dtype=bool)
    stamps = np.asarray(seen, dtype=np.int64)
    for span in [b.stamps_ns for b in found] + still:
        covered |= (stamps >= span[0]) & (stamps <= span[-1])
    picks, last = [], None
    for stamp, inside in zip(seen, covered):
        if inside:
            last = stamp  # the sweep restarts a sweep step after each window
        elif last is None or stamp - last >= _SWEEP_S * 1e9:
            picks.append(stamp)
            last = stamp
    return picks


def _seconds(stamps_ns: list[int], start_ns: int) -> str:
    """The span of ``stamps_ns`` in seconds since the stream's first image."""
    return f"{(stamps_ns[0] - start_ns) / 1e9:.1f}-{(stamps_ns[-1] - start_ns) / 1e9:.1f} s"


def board_finder(target, camera_config=None) -> BoardFinder:
    """The pipeline's :data:`BoardFinder` for ``target`` (a :class:`~caal.io.target.TargetSpec`): the board
    in the crop where something arrived (grown by a quarter of its size) when it lies wholly inside, else
    the whole-image search."""
    from caal.calibration import FeatureNotFound
    from caal.calibration.camera_features import BoardSearch

    whole = BoardSearch(target.inner_corners, camera_config, target)

    def find(gray: np.ndarray, box: tuple[int, int, int, int]) -> np.ndarray | None:
        x0, y0, x1, y1 = box
        pad_x, pad_y = (x1 - x0) // 4, (y1 - y0) // 4
        x0, y0 = max(x0 - pad_x, 0), max(y0 - pad_y, 0)
        x1, y1 = min(x1 + pad_x, gray.shape[1]), min(y1 + pad_y, gray.shape[0])
        try:
            corners = BoardSearch(target.inner_corners, camera_config, target).detect(gray[y0:y1, x0:x1]).corners_px
            low, high = corners.min(axis=0), corners.max(axis=0)
            border = 0.1 * min(x1 - x0, y1 - y0)  # a board cut by the crop's edge may be a partial view
            if np.all(low >= border) and np.all(high <= (x1 - x0 - border, y1 - y0 - border)):
                return corners + (x0, y0)
        except FeatureNotFound:
            pass
        whole.new_pose()
        try:
            return whole.detect(gray).corners_px
        except FeatureNotFound:
            return None

    return find
