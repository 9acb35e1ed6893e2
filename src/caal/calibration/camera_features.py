"""Camera feature extraction (paper Alg. 1, Eqs. 1-2): chessboard corners and their centroid."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from caal.calibration import FeatureNotFound
from caal.config import CameraFeatureConfig

_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 40, 1e-3)


@dataclass
class ChessboardDetection:
    """Detected inner corners.

    Attributes
    ----------
    corners_px : (N, 2) float, full-resolution pixel coordinates, OpenCV order (row-major)
    center_px : (2,) float, ``c_center`` of Eq. 2 (mean of the corners)
    scale : image scale the board was found at
    detector : ``"sb"`` (findChessboardCornersSB) or ``"classic"`` (findChessboardCorners + cornerSubPix)
    """

    corners_px: np.ndarray
    center_px: np.ndarray
    scale: float
    detector: str


def _find_at_scale(gray: np.ndarray, pattern: tuple[int, int], allow_classic: bool = True) -> tuple[np.ndarray | None, str]:
    """findChessboardCornersSB, then the classic detector (on small images only: it can take seconds)."""
    ok, corners = cv2.findChessboardCornersSB(gray, pattern, flags=cv2.CALIB_CB_NORMALIZE_IMAGE)
    if ok:
        return corners.reshape(-1, 2).astype(np.float64), "sb"
    if not allow_classic:
        return None, ""
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_FAST_CHECK
    ok, corners = cv2.findChessboardCorners(gray, pattern, flags=flags)
    if ok:
        return corners.reshape(-1, 2).astype(np.float64), "classic"
    return None, ""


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
    L-corners of windows or text; its local maxima are counted in a 41x41 window and the densest
    places become regions of interest, sized from the spread of the saddles around them.

    Returns
    -------
    list of (x0, y0, x1, y1, spacing_px) : crop boxes (full-resolution pixels) and the median distance
    between neighbouring saddles, best first.
    """
    smooth = cv2.GaussianBlur(gray, (0, 0), 1.0).astype(np.float32)
    ixx = cv2.Sobel(smooth, cv2.CV_32F, 2, 0, ksize=3)
    iyy = cv2.Sobel(smooth, cv2.CV_32F, 0, 2, ksize=3)
    ixy = cv2.Sobel(smooth, cv2.CV_32F, 1, 1, ksize=3)
    saddle = np.maximum(ixy * ixy - ixx * iyy, 0.0)
    threshold = max(float(np.percentile(saddle, 99.5)), 50.0**2)
    peaks = (saddle > threshold) & (saddle >= cv2.dilate(saddle, np.ones((3, 3), np.uint8)))
    density = cv2.boxFilter(peaks.astype(np.float32), -1, (41, 41), normalize=False)
    peak_yx = np.argwhere(peaks)
    height, width = gray.shape
    boxes = []
    for _ in range(max_candidates):
        _, best, _, (x, y) = cv2.minMaxLoc(density)
        if best < 6:
            break
        cv2.circle(density, (x, y), 80, 0, -1)
        near = peak_yx[np.hypot(peak_yx[:, 1] - x, peak_yx[:, 0] - y) < 120]
        if len(near) < 6:
            continue
        # nearest-neighbour spacing ~ one square
        d = np.hypot(near[:, None, 1] - near[None, :, 1], near[:, None, 0] - near[None, :, 0])
        np.fill_diagonal(d, np.inf)
        spacing = float(np.median(d.min(axis=1)))
        margin = int(3 * spacing + 10)
        x0, y0 = max(int(near[:, 1].min()) - margin, 0), max(int(near[:, 0].min()) - margin, 0)
        x1, y1 = min(int(near[:, 1].max()) + margin + 1, width), min(int(near[:, 0].max()) + margin + 1, height)
        boxes.append((x0, y0, x1, y1, spacing))
    return boxes


def _find_in_crop(gray: np.ndarray, box, pattern) -> tuple[np.ndarray | None, str]:
    """Search a crop, upsampled so one square spans >= ~12 px; corners in full-resolution pixels."""
    x0, y0, x1, y1, spacing = box
    up = float(np.clip(np.ceil(12.0 / max(spacing, 1.0)), 1, 4))
    crop = gray[y0:y1, x0:x1]
    if up > 1:
        crop = cv2.resize(crop, None, fx=up, fy=up, interpolation=cv2.INTER_CUBIC)
    corners, detector = _find_at_scale(crop, pattern)
    if corners is None:
        return None, ""
    return (corners + 0.5) / up - 0.5 + np.array([x0, y0]), detector


def _refine(gray: np.ndarray, corners: np.ndarray, pattern, config: CameraFeatureConfig) -> np.ndarray:
    half = int(np.clip(0.4 * _corner_spacing_px(corners, pattern), 2, config.subpix_half_window_px))
    refined = cv2.cornerSubPix(gray, corners.astype(np.float32).reshape(-1, 1, 2), (half, half), (-1, -1), _SUBPIX_CRITERIA)
    return refined.reshape(-1, 2).astype(np.float64)


def detect_chessboard(
    gray: np.ndarray, inner_corners: tuple[int, int], config: CameraFeatureConfig | None = None
) -> ChessboardDetection:
    """Find the chessboard's inner corners with sub-pixel accuracy.

    Search order, cheapest first, stopping at the first success:

    1. the whole image at each of ``config.search_scales`` below 1 (a board that spans enough pixels
       is found at half resolution in a few tens of milliseconds);
    2. crops around the densest clusters of X-junctions (:func:`saddle_candidates`), upsampled so a
       square spans ~12 px: a small A4 board several metres away costs tens of milliseconds instead of
       the seconds a full-resolution search can take;
    3. the whole image at full resolution (scale 1 in ``search_scales``).

    Corners found on a resized image or by the classic detector are refined with ``cornerSubPix`` at
    full resolution with a window that fits inside one square.

    Parameters
    ----------
    gray : (H, W) uint8 image
    inner_corners : (cols, rows) inner corners, OpenCV ``patternSize``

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
    for scale in [s for s in config.search_scales if s < 1]:
        small = cv2.resize(gray, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        corners, detector = _find_at_scale(small, pattern, allow_classic=False)
        if corners is not None:
            corners = (corners + 0.5) / scale - 0.5  # pixel centres: x_full + 0.5 = (x_small + 0.5) / scale
            corners = _refine(gray, corners, pattern, config)
            return ChessboardDetection(corners, corners.mean(axis=0), float(scale), detector)
    for box in saddle_candidates(gray):
        corners, detector = _find_in_crop(gray, box, pattern)
        if corners is not None:
            if detector == "classic" or box[4] >= 8:
                corners = _refine(gray, corners, pattern, config)
            return ChessboardDetection(corners, corners.mean(axis=0), 1.0, f"{detector}-roi")
    if 1.0 in config.search_scales:
        corners, detector = _find_at_scale(gray, pattern, allow_classic=False)
        if corners is not None:
            return ChessboardDetection(corners, corners.mean(axis=0), 1.0, detector)
    raise FeatureNotFound(f"chessboard with {pattern[0]}x{pattern[1]} inner corners not found")
