"""Camera feature extraction (paper Alg. 1, Eqs. 1-2): chessboard corners and their centroid."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from caal.calibration import FeatureNotFound
from caal.config import CameraFeatureConfig

_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 40, 1e-3)

# saddle-point search (:func:`saddle_candidates`), pixel sizes at full resolution
#: pre-smoothing of the Hessian, px
_SADDLE_SMOOTH_SIGMA_PX = 1.0
#: the saddle threshold is this quantile of the saddle strength (sampled every 4th pixel) ...
_SADDLE_QUANTILE = 0.995
_SADDLE_SAMPLE_STRIDE = 4
#: ... and at least this (a Hessian determinant of 50 grey levels squared: weaker is texture)
_SADDLE_MIN_STRENGTH = 50.0**2
#: saddles are counted in this square window, px
_SADDLE_DENSITY_WINDOW_PX = 41
#: a region needs this many saddles in the window (a 7x4 board has 28)
_SADDLE_MIN_COUNT = 6
#: after picking a region, its surroundings within this radius are cleared, px
_SADDLE_SUPPRESS_RADIUS_PX = 80
#: the saddles within this radius of a region's peak describe it, px
_SADDLE_GATHER_RADIUS_PX = 120
#: crops reach this many saddle spacings (~squares) plus a fixed margin beyond the outermost saddles
_CROP_MARGIN_SQUARES = 3
_CROP_MARGIN_PX = 10
#: upsampling factors tried on a crop, the one that brings the squares nearest to
#: :data:`_CROP_TARGET_SPACING_PX` first (measured on 240 simulated 4.5-8 px squares over street scenes:
#: 2x finds all and puts the corners 0.10 px from the truth, 1.5x 0.12 px, 1x misses 3 %)
_CROP_UPSAMPLING = (2.0, 1.5, 1.0, 3.0)
_CROP_TARGET_SPACING_PX = 12.0
#: the coarse whole-image search is tried first only when the hint's squares are at least this large at
#: the coarse scale, px (a smaller board cannot be found there, and the try costs ~0.1 s on a street scene)
_COARSE_MIN_SPACING_PX = 5.0
# saddle-point refinement (:func:`refine_saddle`), as fractions of the corner spacing (tuned on simulated
# sessions 7000-7002; held-out 100-103, benchmarks/corner_bias.py: grid-scale bias +0.18 % -> -0.02 % at
# 4.6-5.6 m (5.4 px squares), corner RMS 0.059 -> 0.053 px)
#: the Gaussian pre-smoothing sigma ...
_SADDLE_FIT_SIGMA = 0.2
#: ... and the radius of the window the quadratic is fitted in
_SADDLE_FIT_RADIUS = 0.45
#: corners further apart than this keep the detector's places: the bias is a small-square effect, and on real
#: photos of large squares (checkerboard_pjlab, 50-80 px) the detector already agrees with OpenCV's recipe, px
_SADDLE_FIT_MAX_SPACING_PX = 12.0
_SADDLE_FIT_ITERATIONS = 3


@dataclass
class ChessboardDetection:
    """Detected inner corners.

    Attributes
    ----------
    corners_px : (N, 2) float, full-resolution pixel coordinates, OpenCV order (row-major)
    center_px : (2,) float, ``c_center`` of Eq. 2 (mean of the corners)
    scale : image scale the board was found at
    detector : ``"sb"`` (findChessboardCornersSB) or ``"classic"`` (findChessboardCorners + cornerSubPix),
        with ``-roi`` when found in a crop and ``-tracked`` when found where an earlier image put it; or
        ``"saddle-still"``: refitted where the same still pose's previous image had it (:func:`refit_still_board`)
    upsampling : the crop's upsampling factor when found in a crop, else None
    corner_ids : (N,) int, which of the board's inner corners (row-major) these are when only some were
        seen (ChArUco); None when all are, in order
    """

    corners_px: np.ndarray
    center_px: np.ndarray
    scale: float
    detector: str
    upsampling: float | None = None
    corner_ids: np.ndarray | None = None


def _find_at_scale(gray: np.ndarray, pattern: tuple[int, int], thorough: bool = False) -> tuple[np.ndarray | None, str]:
    """findChessboardCornersSB; ``thorough`` tries the classic detector and SB's exhaustive search instead.

    The thorough detectors can take seconds on a full noisy 1920x1080 frame, so they only run on crops
    (a few hundred pixels a side: milliseconds).
    """
    # No CALIB_CB_NORMALIZE_IMAGE for SB: its histogram equalisation wrecks small boards against a bright
    # sky or wall (measured on 240 crops of street scenes: 26-40 of 48 boards found with it, 48 of 48
    # without, and the corners 10-30 % closer to the rendered truth)
    if not thorough:
        # CALIB_CB_ACCURACY costs little on crops and halves the corner-grid scale bias on 5-8 px squares
        # (0.25 % -> 0.1 % measured against rendered truth)
        ok, corners = cv2.findChessboardCornersSB(gray, pattern, flags=cv2.CALIB_CB_ACCURACY)
        return (corners.reshape(-1, 2).astype(np.float64), "sb") if ok else (None, "")
    ok, corners = cv2.findChessboardCorners(gray, pattern, flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_FILTER_QUADS)
    if ok:
        return corners.reshape(-1, 2).astype(np.float64), "classic"
    ok, corners = cv2.findChessboardCornersSB(gray, pattern, flags=cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY)
    return (corners.reshape(-1, 2).astype(np.float64), "sb") if ok else (None, "")


def _corner_spacing_px(corners_px: np.ndarray, pattern: tuple[int, int]) -> float:
    """Smallest distance between neighbouring corners of the grid, px."""
    cols, rows = pattern
    grid = corners_px.reshape(rows, cols, 2)
    along_rows = np.linalg.norm(np.diff(grid, axis=1), axis=2)
    along_cols = np.linalg.norm(np.diff(grid, axis=0), axis=2)
    return float(min(along_rows.min(), along_cols.min()))


def saddle_candidates(gray: np.ndarray, max_candidates: int = 4) -> list[tuple[int, int, int, int, float]]:
    """Image regions dense in X-junctions (saddle points), where a small chessboard is likely.

    The Hessian determinant is strongly negative at a chessboard's inner corners and not at the
    L-corners of windows or text; its local maxima are counted in a square window and the densest
    places become regions of interest, sized from the spread of the saddles around them.

    Returns
    -------
    list of (x0, y0, x1, y1, spacing_px) : crop boxes (full-resolution pixels) and the median distance
    between neighbouring saddles, best first.
    """
    smooth = cv2.GaussianBlur(gray, (0, 0), _SADDLE_SMOOTH_SIGMA_PX)
    ixx = cv2.Sobel(smooth, cv2.CV_32F, 2, 0, ksize=3)
    iyy = cv2.Sobel(smooth, cv2.CV_32F, 0, 2, ksize=3)
    ixy = cv2.Sobel(smooth, cv2.CV_32F, 1, 1, ksize=3)
    # ixy^2 - ixx iyy, clipped at 0, in the Sobels' own buffers (a fresh 1080p float image costs its page faults)
    saddle = cv2.max(cv2.subtract(cv2.multiply(ixy, ixy, dst=ixy), cv2.multiply(ixx, iyy, dst=ixx), dst=ixy), 0.0, dst=ixy)
    sample = saddle[::_SADDLE_SAMPLE_STRIDE, ::_SADDLE_SAMPLE_STRIDE].ravel()  # a quantile of a subsample is as good and 16x cheaper
    rank = int(_SADDLE_QUANTILE * (sample.size - 1))
    threshold = max(float(np.partition(sample, rank)[rank]), _SADDLE_MIN_STRENGTH)
    local_max = cv2.compare(saddle, cv2.dilate(saddle, np.ones((3, 3), np.uint8), dst=iyy), cv2.CMP_GE)
    peaks = cv2.compare(saddle, threshold, cv2.CMP_GT) & local_max
    window = _SADDLE_DENSITY_WINDOW_PX
    density = cv2.boxFilter(peaks & 1, cv2.CV_32F, (window, window), normalize=False)  # saddles per window (exact in float32)
    found = cv2.findNonZero(peaks)  # (K, 1, 2) x, y in row-major order, as np.argwhere's rows; None without any
    peak_yx = np.zeros((0, 2), dtype=np.int64) if found is None else found.reshape(-1, 2)[:, ::-1].astype(np.int64)
    height, width = gray.shape
    boxes = []
    for _ in range(max_candidates):
        _, best, _, (x, y) = cv2.minMaxLoc(density)
        if best < _SADDLE_MIN_COUNT:
            break
        cv2.circle(density, (x, y), _SADDLE_SUPPRESS_RADIUS_PX, 0, -1)
        near = peak_yx[np.hypot(peak_yx[:, 1] - x, peak_yx[:, 0] - y) < _SADDLE_GATHER_RADIUS_PX]
        if len(near) < _SADDLE_MIN_COUNT:
            continue
        # nearest-neighbour spacing ~ one square
        d = np.hypot(near[:, None, 1] - near[None, :, 1], near[:, None, 0] - near[None, :, 0])
        np.fill_diagonal(d, np.inf)
        spacing = float(np.median(d.min(axis=1)))
        margin = int(_CROP_MARGIN_SQUARES * spacing + _CROP_MARGIN_PX)
        x0, y0 = max(int(near[:, 1].min()) - margin, 0), max(int(near[:, 0].min()) - margin, 0)
        x1, y1 = min(int(near[:, 1].max()) + margin + 1, width), min(int(near[:, 0].max()) + margin + 1, height)
        if not any(abs(x0 - b[0]) + abs(y0 - b[1]) + abs(x1 - b[2]) + abs(y1 - b[3]) < 4 * margin for b in boxes):
            boxes.append((x0, y0, x1, y1, spacing))
    return boxes


def _find_in_crop(
    gray: np.ndarray, box, pattern, config: CameraFeatureConfig, thorough: bool, upsampling: tuple[float, ...] = _CROP_UPSAMPLING
) -> tuple[np.ndarray | None, str, float]:
    """Search a crop at a few upsampling factors (in the order given); corners in full-resolution pixels.

    findChessboardCornersSB succeeds on different small boards at different scales
    (:data:`_CROP_UPSAMPLING`), and each try on a crop costs ~20 ms. Classic-detector corners are refined with cornerSubPix on the upsampled crop, where
    the window can span most of a square.
    """
    x0, y0, x1, y1, spacing = box
    crop = gray[y0:y1, x0:x1]
    for up in upsampling:
        image = cv2.resize(crop, None, fx=up, fy=up, interpolation=cv2.INTER_CUBIC) if up != 1 else crop
        corners, detector = _find_at_scale(image, pattern, thorough)
        if corners is not None:
            if detector == "classic":
                corners = _refine(image, corners, pattern, config)
            return (corners + 0.5) / up - 0.5 + np.array([x0, y0]), detector, up
        if thorough:
            break  # the thorough detectors are slow; one scale is enough
    return None, "", 0.0


def square_means(gray: np.ndarray, corners_px: np.ndarray, pattern: tuple[int, int]) -> np.ndarray:
    """(rows + 1, cols + 1) float32: ``gray`` (H, W) uint8 blurred at a sixth of the corner spacing and sampled
    (bilinear, edges replicated) at the centre of each square of the corner grid ``corners_px`` (N, 2) extended
    by one row and column on each side (linear extrapolation: lens distortion does not matter)."""
    cols, rows = pattern
    grid = corners_px.reshape(rows, cols, 2)
    grid = np.concatenate([2 * grid[:, :1] - grid[:, 1:2], grid, 2 * grid[:, -1:] - grid[:, -2:-1]], axis=1)
    grid = np.concatenate([2 * grid[:1] - grid[1:2], grid, 2 * grid[-1:] - grid[-2:-1]], axis=0)
    centres = (grid[:-1, :-1] + grid[1:, :-1] + grid[:-1, 1:] + grid[1:, 1:]) / 4  # (rows + 1, cols + 1, 2)
    sigma = max(_corner_spacing_px(corners_px, pattern) / 6.0, 0.5)
    map_xy = centres.reshape(1, -1, 2).astype(np.float32)
    # blurred around the samples only, as the whole image would be there: a margin past the kernel's reach
    # (round(3 sigma) for 8-bit images) and the bilinear neighbour around the pixels read (a sample off the image
    # reads its edge). float32 minus the crop's integer corner is exact (a multiple of the coordinate's last bit,
    # and smaller), so remap samples the same points
    margin = int(np.ceil(4.0 * sigma)) + 2
    height, width = gray.shape[:2]
    read = np.clip(map_xy.reshape(-1, 2), 0, (width - 1, height - 1))
    (x0, y0) = np.maximum(np.floor(read.min(axis=0)).astype(np.int64) - margin, 0)
    (x1, y1) = np.minimum(np.ceil(read.max(axis=0)).astype(np.int64) + margin + 1, (width, height))
    smooth = cv2.GaussianBlur(gray[y0:y1, x0:x1], (0, 0), sigma).astype(np.float32)
    map_xy = map_xy - np.array([x0, y0], np.float32)
    return cv2.remap(smooth, map_xy[..., 0], map_xy[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).reshape(rows + 1, cols + 1)


def looks_like_checkerboard(gray: np.ndarray, corners_px: np.ndarray, pattern: tuple[int, int], min_contrast: float = 4.0) -> bool:
    """Reject grids of corners that are not a printed checkerboard (window facades, paving).

    The image is sampled at the centre of each of the (cols+1) x (rows+1) squares of the corner grid extended
    by one row/column on each side (:func:`square_means`). A checkerboard alternates: the two colour classes
    must separate by ``min_contrast`` pooled standard deviations, and every square must sit on its own
    class's side of the midpoint.
    """
    cols, rows = pattern
    means = square_means(gray, corners_px, pattern)
    parity = (np.add.outer(np.arange(rows + 1), np.arange(cols + 1)) % 2).astype(bool)
    first, second = means[parity], means[~parity]
    spread = np.sqrt((first.var() * first.size + second.var() * second.size) / means.size) + 1.0
    if abs(first.mean() - second.mean()) < min_contrast * spread:
        return False
    midpoint = (first.mean() + second.mean()) / 2
    sign = np.sign(first.mean() - second.mean())
    return bool(np.all(sign * (first - midpoint) > 0) and np.all(sign * (second - midpoint) < 0))


def refine_saddle(gray: np.ndarray, corners_px: np.ndarray, spacing_px: float) -> np.ndarray:
    """Corners (N, 2) moved to the saddle point of the image smoothed at a fifth of the corner spacing.

    A checkerboard corner is an X-junction, point-symmetric about itself, and so is its Gaussian blur:
    the blurred image has a saddle exactly at the corner, whatever the view's skew. A weighted quadratic
    fitted in a window of ~0.45 spacings centred on each corner (bilinear samples) gives the saddle; three rounds
    converge. findChessboardCornersSB's grid instead comes out up to 0.3 % too large on 5-6 px squares
    (blurred squares merge at their corners), which a depth-dependent scale error in the board pose
    would carry into the extrinsic. A corner whose fit is no saddle or moves over half a spacing keeps
    its place, and so do all corners of a grid spaced wider than ``_SADDLE_FIT_MAX_SPACING_PX``.

    Parameters
    ----------
    gray : (H, W) uint8 image; corners_px : (N, 2) float pixel coordinates (pixel centres at integers)
    spacing_px : the grid's corner spacing, px
    """
    return _fit_saddles(gray, corners_px, spacing_px)[0]


def _fit_saddles(gray: np.ndarray, corners_px: np.ndarray, spacing_px: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`refine_saddle`'s corners (N, 2) and (N,) bool whether each one's last round found a saddle within
    half a spacing of where it started (all False for a grid spaced wider than ``_SADDLE_FIT_MAX_SPACING_PX``)."""
    spacing = float(spacing_px)
    if spacing > _SADDLE_FIT_MAX_SPACING_PX:
        return np.asarray(corners_px, dtype=np.float64), np.zeros(len(corners_px), dtype=bool)
    radius = max(_SADDLE_FIT_RADIUS * spacing, 1.5)
    half = int(np.ceil(radius))
    dv, du = (a.ravel() for a in np.mgrid[-half : half + 1, -half : half + 1])
    weight = np.exp(-(du**2 + dv**2) / (2.0 * (radius / 1.5) ** 2))
    design = np.column_stack([du * du, du * dv, dv * dv, du, dv, np.ones_like(du)]).astype(np.float64)
    fit = np.linalg.pinv(design * weight[:, None]) * weight[None, :]  # (6, K): coefficients from a patch
    height, width = gray.shape
    x0, y0 = np.floor(corners_px.min(axis=0)).astype(int) - 2 * half - 2
    x1, y1 = np.ceil(corners_px.max(axis=0)).astype(int) + 2 * half + 3
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, width), min(y1, height)
    smooth = cv2.GaussianBlur(gray[y0:y1, x0:x1].astype(np.float32), (0, 0), max(_SADDLE_FIT_SIGMA * spacing, 0.5))
    start = np.asarray(corners_px, dtype=np.float64) - (x0, y0)
    out = start.copy()
    for _ in range(_SADDLE_FIT_ITERATIONS):
        # the window is centred on the current estimate (bilinear samples), not on its pixel: a quadratic fitted
        # off-centre to the junction's higher-order terms is biased by up to ~0.07 px
        map_u = (out[:, 0:1] + du[None]).astype(np.float32)
        map_v = (out[:, 1:2] + dv[None]).astype(np.float32)
        patches = cv2.remap(smooth, map_u, map_v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        a, b, c, d, e, _ = fit @ patches.T.astype(np.float64)
        det = 4.0 * a * c - b * b  # the quadratic's Hessian determinant: negative at a saddle
        saddle = det < 0
        safe = np.where(saddle, det, 1.0)
        moved = out + np.column_stack([(b * e - 2.0 * c * d) / safe, (b * d - 2.0 * a * e) / safe])
        ok = saddle & (np.linalg.norm(moved - start, axis=1) <= 0.5 * spacing)
        out = np.where(ok[:, None], moved, out)
    return out + (x0, y0), ok


#: a board still since the last image moves its corners by at most this share of a square between images
_STILL_SHIFT_SPACINGS = 0.25


def refit_still_board(gray: np.ndarray, previous: ChessboardDetection, pattern: tuple[int, int]) -> ChessboardDetection | None:
    """The corners of a board that has not moved since ``previous`` (an earlier image of the same still pose),
    fitted to this image's saddles from where ``previous`` had them (:func:`refine_saddle`, ~1 ms instead of a
    findChessboardCornersSB search of the crop, ~20 ms): each corner measured on this image, as the search would
    refine it. None when that does not hold: a grid too widely spaced for the saddle fit, a corner without a
    saddle, one that moved more than a quarter of a square, or a grid :func:`looks_like_checkerboard` rejects."""
    spacing = _corner_spacing_px(previous.corners_px, pattern)
    corners, settled = _fit_saddles(gray, previous.corners_px, spacing)
    if not settled.all() or np.linalg.norm(corners - previous.corners_px, axis=1).max() > _STILL_SHIFT_SPACINGS * spacing:
        return None
    if not looks_like_checkerboard(gray, corners, pattern):
        return None
    return ChessboardDetection(corners, corners.mean(axis=0), 1.0, "saddle-still")


def _refine(gray: np.ndarray, corners: np.ndarray, pattern, config: CameraFeatureConfig) -> np.ndarray:
    half = int(np.clip(0.4 * _corner_spacing_px(corners, pattern), 2, config.subpix_half_window_px))
    refined = cv2.cornerSubPix(gray, corners.astype(np.float32).reshape(-1, 1, 2), (half, half), (-1, -1), _SUBPIX_CRITERIA)
    return refined.reshape(-1, 2).astype(np.float64)


@dataclass(frozen=True)
class BoardHint:
    """What an earlier image says about where to look for the board in the next one.

    Attributes
    ----------
    corners_px : (N, 2) float, the corners in the earlier image when the board has not moved since
        (same static pose), else None
    spacing_px : the earlier image's corner spacing, px (the board's size changes little between poses), or the
        spacing expected before any image was found (:meth:`BoardSearch.expect_spacing`)
    """

    corners_px: np.ndarray | None
    spacing_px: float

    @staticmethod
    def of(detection: ChessboardDetection, pattern: tuple[int, int], same_pose: bool) -> "BoardHint":
        corners = detection.corners_px if same_pose else None
        return BoardHint(corners, _corner_spacing_px(detection.corners_px, pattern))


def _upsampling_order(spacing_px: float) -> tuple[float, ...]:
    """The crop upsamplings to try, by how near they bring squares of ``spacing_px`` to the target size."""
    return tuple(sorted(_CROP_UPSAMPLING, key=lambda up: abs(np.log(up * max(spacing_px, 1.0) / _CROP_TARGET_SPACING_PX))))


def _tracked_box(corners_px: np.ndarray, spacing_px: float, shape: tuple[int, int]) -> tuple[int, int, int, int, float]:
    """The crop around where the corners were, as :func:`saddle_candidates` would have cut it, one square wider
    (a board held by hand or on a stand sways a little)."""
    margin = int((_CROP_MARGIN_SQUARES + 1) * spacing_px + _CROP_MARGIN_PX)
    height, width = shape
    (u0, v0), (u1, v1) = np.floor(corners_px.min(axis=0)).astype(int), np.ceil(corners_px.max(axis=0)).astype(int)
    return max(u0 - margin, 0), max(v0 - margin, 0), min(u1 + margin + 1, width), min(v1 + margin + 1, height), spacing_px


def detect_chessboard(
    gray: np.ndarray, inner_corners: tuple[int, int], config: CameraFeatureConfig | None = None, hint: BoardHint | None = None
) -> ChessboardDetection:
    """Find the chessboard's inner corners with sub-pixel accuracy.

    Search order, stopping at the first success (pixel centres map as x_full + 0.5 = (x_s + 0.5) / s):

    0. with a ``hint`` of the same pose: the crop around the earlier corners (the board has not moved):
       ~10-20 ms instead of the ~0.2 s of a search over a textured street scene;
    1. the whole image at ``config.coarse_scale`` (a quarter: ~25-150 ms finds a board that fills the
       view), skipped when the hint's board is too small to be found at that scale;
    2. crops around the densest clusters of X-junctions (:func:`saddle_candidates`), at a few
       upsampling factors (the one that makes squares ~12 px first): a small A4 board several metres away costs tens of
       milliseconds instead of the seconds a full-resolution search can take;
    3. the whole image at each of ``config.search_scales`` (default half, then full resolution), and
       at the coarse scale if step 1 was skipped: a board too large for the saddle window is found at
       half resolution in a few tens of ms;
    4. the crops again with the classic detector (+ cornerSubPix) and SB's exhaustive search.

    Every candidate must pass :func:`looks_like_checkerboard` (a facade of windows also yields a
    regular grid of corners, and a wrong centre is far worse than a skipped pose). A hint only
    reorders and shortens the search: whatever it says, the full search runs before giving up.

    Corners found on a resized image or by the classic detector are refined with ``cornerSubPix`` at
    full resolution with a window that fits inside one square; then (``config.saddle_refinement``) every
    corner moves to the saddle point of the smoothed full-resolution image (:func:`refine_saddle`).

    Parameters
    ----------
    gray : (H, W) uint8 image
    inner_corners : (cols, rows) inner corners, OpenCV ``patternSize``
    hint : what an earlier image of the session found (:class:`BoardSearch` keeps it), or None

    Raises
    ------
    FeatureNotFound
        When no stage finds the full pattern.
    """
    config = config or CameraFeatureConfig()
    pattern = (int(inner_corners[0]), int(inner_corners[1]))
    for scale in config.search_scales:
        if scale <= 0 or scale > 1:
            raise ValueError(f"search scale {scale} must be in (0, 1]")

    def in_crop(box, thorough: bool, suffix: str) -> ChessboardDetection | None:
        corners, detector, up = _find_in_crop(gray, box, pattern, config, thorough, _upsampling_order(box[4]))
        if corners is not None and config.saddle_refinement:
            corners = refine_saddle(gray, corners, _corner_spacing_px(corners, pattern))
        if corners is not None and looks_like_checkerboard(gray, corners, pattern):
            return ChessboardDetection(corners, corners.mean(axis=0), 1.0, f"{detector}-{suffix}", up)
        return None

    def whole(scale: float) -> ChessboardDetection | None:
        image = gray if scale == 1 else cv2.resize(gray, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        corners, detector = _find_at_scale(image, pattern)
        if corners is None:
            return None
        if scale != 1:
            corners = _refine(gray, (corners + 0.5) / scale - 0.5, pattern, config)
        if config.saddle_refinement:
            corners = refine_saddle(gray, corners, _corner_spacing_px(corners, pattern))
        if looks_like_checkerboard(gray, corners, pattern):
            return ChessboardDetection(corners, corners.mean(axis=0), float(scale), detector)
        return None

    if hint is not None and hint.corners_px is not None:
        box = _tracked_box(hint.corners_px, hint.spacing_px, gray.shape)
        if box[2] - box[0] > 2 * _CROP_MARGIN_PX and box[3] - box[1] > 2 * _CROP_MARGIN_PX:  # not (almost) off the image
            if (found := in_crop(box, False, "tracked")) is not None:
                return found
    coarse_first = bool(config.coarse_scale) and (hint is None or hint.spacing_px * config.coarse_scale >= _COARSE_MIN_SPACING_PX)
    if coarse_first and (found := whole(config.coarse_scale)) is not None:
        return found
    boxes = saddle_candidates(gray)
    for box in boxes:
        if (found := in_crop(box, False, "roi")) is not None:
            return found
    late_scales = tuple(config.search_scales) + ((config.coarse_scale,) if config.coarse_scale and not coarse_first else ())
    for scale in late_scales:
        if (found := whole(scale)) is not None:
            return found
    for box in boxes:
        if (found := in_crop(box, True, "roi")) is not None:
            return found
    raise FeatureNotFound(f"chessboard with {pattern[0]}x{pattern[1]} inner corners not found")


#: a ChArUco view needs this many corners, over at least two rows and two columns
_CHARUCO_MIN_CORNERS = 6
#: the second look at a partly read ChArUco board
_CHARUCO_UPSAMPLING = 2.0


def charuco_detector(target) -> "cv2.aruco.CharucoDetector":
    """OpenCV's ChArUco detector for ``target``, tuned for small markers: markers down to a few pixels a side,
    looser contour fits, and the blurred outer third of each bit cell ignored when reading the bits (on
    simulated boards 3-5.5 m away this finds 2-4x the corners the defaults do)."""
    params = cv2.aruco.DetectorParameters()
    params.minMarkerPerimeterRate = 0.005
    params.polygonalApproxAccuracyRate = 0.06
    params.perspectiveRemovePixelPerCell = 12
    params.perspectiveRemoveIgnoredMarginPerCell = 0.35
    params.adaptiveThreshWinSizeMax = 53
    params.adaptiveThreshWinSizeStep = 10
    return cv2.aruco.CharucoDetector(target.charuco_board(), cv2.aruco.CharucoParameters(), params)


def _charuco_corners(gray: np.ndarray, detector, scale: float) -> tuple[np.ndarray, np.ndarray]:
    image = gray if scale == 1 else cv2.resize(gray, None, fx=scale, fy=scale, interpolation=cv2.INTER_CUBIC)
    corners, ids, _, _ = detector.detectBoard(image)
    if ids is None or len(ids) == 0:
        return np.zeros((0, 2)), np.zeros(0, int)
    return (corners.reshape(-1, 2).astype(np.float64) + 0.5) / scale - 0.5, ids.ravel().astype(int)


def detect_charuco(gray: np.ndarray, target, detector=None) -> ChessboardDetection:
    """The ChArUco board's corners that are seen, with their ids: OpenCV's CharucoDetector (markers, then
    the chessboard corners between them, refined to sub-pixel) at full resolution, and on the image
    upsampled 2x when that saw only part of the board (small markers read better there); the view with
    more corners wins. ``center_px`` is where the board's centre maps under the homography of the corners
    seen (the board may be partly hidden).

    Raises
    ------
    FeatureNotFound
        When fewer than :data:`_CHARUCO_MIN_CORNERS` corners, or only one row or column of them, are seen.
    """
    detector = detector or charuco_detector(target)
    cols, rows = target.inner_corners
    corners, ids = _charuco_corners(gray, detector, 1.0)
    if len(ids) < cols * rows:
        upsampled = _charuco_corners(gray, detector, _CHARUCO_UPSAMPLING)
        if len(upsampled[1]) > len(ids):
            corners, ids = upsampled
    if len(ids) >= _CHARUCO_MIN_CORNERS and len(np.unique(ids % cols)) >= 2 and len(np.unique(ids // cols)) >= 2:
        order = np.argsort(ids)
        ids, corners = ids[order], corners[order]
        grid = target.corner_grid_board_m()[ids, :2]
        homography, _ = cv2.findHomography(grid, corners)
        centre = cv2.perspectiveTransform(np.zeros((1, 1, 2)), homography).reshape(2) if homography is not None else corners.mean(axis=0)
        return ChessboardDetection(corners, centre, 1.0, "charuco", None, ids)
    raise FeatureNotFound(f"ChArUco board: {len(ids)} corners seen, at least {_CHARUCO_MIN_CORNERS} over two rows and columns needed")


class BoardSearch:
    """Finds the board image after image, each search starting from what the previous one found.

    Within a static pose the board is where the previous image had it; in a new pose it is about as
    large as in the last one. Call :meth:`new_pose` when the pose changes. One instance per thread.
    """

    def __init__(self, inner_corners: tuple[int, int], config: CameraFeatureConfig | None = None, target=None):
        """``target``: a ChArUco :class:`~caal.io.target.TargetSpec` is searched for by its markers instead."""
        self.pattern = (int(inner_corners[0]), int(inner_corners[1]))
        self.config = config or CameraFeatureConfig()
        self.target = target if target is not None and target.is_charuco else None
        self._charuco = charuco_detector(self.target) if self.target is not None else None
        self._last: ChessboardDetection | None = None
        self._same_pose = False
        self._expected_spacing_px: float | None = None
        self._centres: list[tuple[int, np.ndarray]] = []  # (stamp ns, centre px) of the last two stamped detections

    def new_pose(self) -> None:
        self._same_pose = False
        self._centres = []

    @property
    def has_found(self) -> bool:
        """Whether this search has found the board yet (it then knows how large it looks)."""
        return self._last is not None

    def expect_spacing(self, spacing_px: float | None) -> None:
        """Until it first finds the board, search as for one of ``spacing_px`` corner spacing (e.g. what the radar's
        range to the reflector implies); None: no expectation."""
        self._expected_spacing_px = spacing_px

    def start_from(self, detection: ChessboardDetection) -> None:
        """Look for the board where ``detection`` (an earlier image's, the board still since) has it."""
        self._last, self._same_pose, self._centres = detection, True, []

    def detect(self, gray: np.ndarray, stamp_ns: int | None = None, still: bool = False) -> ChessboardDetection:
        """:func:`detect_chessboard` with the hint of the last detection (or :func:`detect_charuco`); raises
        FeatureNotFound like them.

        With ``stamp_ns`` (the image's time) for this and the last two detections, the board is looked for
        where its centre's velocity between those two puts it now (a board carried between poses moves
        more than the tracked crop's margin from one image to the next). ``still``: the caller knows the board
        has not moved since the last detection of this pose (the images of one static pose), so its corners
        are first refitted where they were (:func:`refit_still_board`; saddle refinement on).
        """
        if self._charuco is not None:
            return detect_charuco(gray, self.target, self._charuco)
        if still and self._same_pose and self._last is not None and self.config.saddle_refinement:
            if (refitted := refit_still_board(gray, self._last, self.pattern)) is not None:
                self._last = refitted
                return refitted
        if self._last is not None:
            hint = BoardHint.of(self._last, self.pattern, self._same_pose)
        else:
            hint = None if self._expected_spacing_px is None else BoardHint(None, self._expected_spacing_px)
        if hint is not None and hint.corners_px is not None and stamp_ns is not None and len(self._centres) == 2:
            (t0, c0), (t1, c1) = self._centres
            if t1 > t0 and stamp_ns > t1:
                hint = BoardHint(hint.corners_px + (c1 - c0) * ((stamp_ns - t1) / (t1 - t0)), hint.spacing_px)
        detection = detect_chessboard(gray, self.pattern, self.config, hint)
        self._last, self._same_pose = detection, True
        if stamp_ns is not None:
            self._centres = (self._centres + [(int(stamp_ns), detection.center_px)])[-2:]
        return detection
