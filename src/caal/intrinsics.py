"""Camera calibration from board images (``caal intrinsics``): caal's board detector, then OpenCV.

The images come from a folder (its ``images/`` sub-folder when it has one) or a bag's image topic; up to
``max_images`` of them, spread evenly, are searched for the board with the detector ``caal calibrate``
uses. The fit is OpenCV's ``calibrateCameraExtended`` (``plumb_bob``, or ``rational_polynomial`` with
``CALIB_RATIONAL_MODEL``) or ``cv2.fisheye.calibrate`` (``equidistant``). Views whose RMS reprojection
error is far above the others' (a mis-detected board, motion blur) are dropped once and the camera
refitted. Every parameter gets a 1-sigma: OpenCV's for the pinhole models, the same Gauss-Newton
estimate from the fisheye projection's Jacobian otherwise. Coverage is counted on a grid of cells over
the image: distortion is fixed only where corners were seen.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from caal.calibration import FeatureNotFound
from caal.calibration.camera_features import charuco_detector, detect_chessboard, detect_charuco
from caal.cores import usable_cores
from caal.errors import CaalError
from caal.model import IMAGE_SUFFIXES, CameraImage, CameraModel

#: lens models of ``caal intrinsics --model`` (ROS camera_info names)
MODELS = ("plumb_bob", "rational_polynomial", "equidistant")
#: a view whose RMS exceeds this many times the median view's (and 1 px) is dropped before the refit
_VIEW_OUTLIER_FACTOR = 3.0
#: fewest views with the board found that a fit needs
MIN_VIEWS = 4
#: coverage grid over the image (columns, rows)
COVERAGE_CELLS = (8, 6)


@dataclass
class BoardView:
    """One image's board: its corners (N, 2) px and their board-frame points (N, 3) m."""

    where: str
    corners_px: np.ndarray
    grid_board_m: np.ndarray


@dataclass
class IntrinsicsResult:
    """What :func:`calibrate_camera` found.

    Attributes
    ----------
    camera : the fitted model, with ``intrinsics_sigma`` (1-sigma of every parameter)
    rms_px : RMS reprojection error over the corners of the views used
    views : the views used; view_rms_px : (V,) each one's RMS
    dropped : ``(where, rms_px)`` of views dropped as outliers
    coverage : (rows, cols) bool over :data:`COVERAGE_CELLS`: the cells where a corner was seen
    """

    camera: CameraModel
    rms_px: float
    views: list[BoardView]
    view_rms_px: np.ndarray
    dropped: list[tuple[str, float]] = field(default_factory=list)
    coverage: np.ndarray | None = None


def image_files(folder: Path) -> list[Path]:
    """The images of ``folder`` (or of its ``images/`` sub-folder), sorted by name."""
    if (folder / "images").is_dir():
        folder = folder / "images"
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)


def detect_views(images: list[CameraImage], target, progress=None) -> tuple[list[BoardView], list[str], tuple[int, int]]:
    """The board in each image (threads over the usable cores): (views, "where: why" of each image without
    one, (width, height)). An image that cannot be read is reported there, not fatal.

    ``progress`` is called once per image searched.
    """
    grid = target.corner_grid_board_m()
    detector = charuco_detector(target) if target.is_charuco else None

    def one(image: CameraImage):
        try:
            try:
                gray = image.gray()
            except CaalError as exc:
                return None, None, f"{image.where}: {exc.reason}"
            except OSError as exc:  # exists but cannot be read (permissions, a folder named .png)
                return None, None, f"{image.where}: cannot be read ({exc.strerror or type(exc).__name__})"
            try:
                if target.is_charuco:
                    found = detect_charuco(gray, target, detector)
                    points = grid[found.corner_ids]
                else:
                    found = detect_chessboard(gray, target.inner_corners)
                    points = grid
                return BoardView(image.where, found.corners_px, points), gray.shape[::-1], None
            except FeatureNotFound:
                return None, gray.shape[::-1], f"{image.where}: no board"
        finally:
            if progress:
                progress()

    with ThreadPoolExecutor(max_workers=max(1, usable_cores())) as pool:
        results = list(pool.map(one, images))
    sizes = {size for _, size, _ in results if size is not None}
    if len(sizes) > 1:
        raise CaalError(f"the images differ in size ({', '.join(f'{w}x{h}' for w, h in sorted(sizes))}): one camera, one size")
    views = [view for view, _, _ in results if view is not None]
    missing = [why for _, _, why in results if why is not None]
    return views, missing, next(iter(sizes)) if sizes else (0, 0)


def _fit(views: list[BoardView], size: tuple[int, int], model: str):
    """(rms, K, dist, rvecs, tvecs, sigma of [fx fy cx cy dist...], per-view rms) by OpenCV."""
    objects = [v.grid_board_m.astype(np.float32).reshape(-1, 1, 3) for v in views]
    points = [v.corners_px.astype(np.float32).reshape(-1, 1, 2) for v in views]
    if model == "equidistant":
        flags = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW
        criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-10)
        rms, K, dist, rvecs, tvecs = cv2.fisheye.calibrate(objects, points, size, None, None, flags=flags, criteria=criteria)
        sigma, view_rms = _fisheye_sigma(objects, points, K, dist, rvecs, tvecs)
        return rms, K, dist.ravel(), rvecs, tvecs, sigma, view_rms
    flags = cv2.CALIB_RATIONAL_MODEL if model == "rational_polynomial" else 0
    rms, K, dist, rvecs, tvecs, std_intrinsics, _, view_errors = cv2.calibrateCameraExtended(objects, points, size, None, None, flags=flags)
    count = 8 if model == "rational_polynomial" else 5
    return rms, K, dist.ravel()[:count], rvecs, tvecs, std_intrinsics.ravel()[: 4 + count], view_errors.ravel()


def _checked_fit(views: list[BoardView], size: tuple[int, int], model: str):
    """:func:`_fit`, OpenCV's refusals as one-line errors (e.g. the fisheye fit on views all facing the camera)."""
    try:
        fit = _fit(views, size, model)
    except cv2.error as exc:
        detail = (exc.err or str(exc)).strip().splitlines()[-1]
        raise CaalError(f"OpenCV could not fit the {model} model to these {len(views)} views ({detail}); tilt the board more, or try --model plumb_bob") from exc
    if not np.all(np.isfinite(fit[1])) or not np.all(np.isfinite(fit[2])):
        raise CaalError(f"the {model} fit to these {len(views)} views did not converge; tilt the board more and spread it over the image")
    return fit


def _fisheye_sigma(objects, points, K, dist, rvecs, tvecs) -> tuple[np.ndarray, np.ndarray]:
    """1-sigma of fx fy cx cy k1-k4 from the fisheye projection's Jacobian (every view's pose free), and per-view RMS."""
    blocks, residuals, view_rms = [], [], []
    for obj, pts, rvec, tvec in zip(objects, points, rvecs, tvecs):
        projected, jacobian = cv2.fisheye.projectPoints(obj, rvec, tvec, K, dist)
        error = (projected - pts).reshape(-1)
        residuals.append(error)
        view_rms.append(float(np.sqrt(np.mean(error.reshape(-1, 2) ** 2 * 2))))
        # columns: f (2), c (2), k (4), rvec (3), tvec (3), skew (1, held at 0)
        blocks.append((jacobian[:, :8], jacobian[:, 8:14]))
    rows = sum(len(b[0]) for b in blocks)
    J = np.zeros((rows, 8 + 6 * len(blocks)))
    row = 0
    for k, (intrinsic, pose) in enumerate(blocks):
        J[row : row + len(intrinsic), :8] = intrinsic
        J[row : row + len(intrinsic), 8 + 6 * k : 14 + 6 * k] = pose
        row += len(intrinsic)
    r = np.concatenate(residuals)
    variance = float(r @ r) / max(len(r) - J.shape[1], 1)
    covariance = np.linalg.pinv(J.T @ J) * variance
    return np.sqrt(np.diag(covariance)[:8]), np.array(view_rms)


def coverage_grid(views: list[BoardView], size: tuple[int, int], cells: tuple[int, int] = COVERAGE_CELLS) -> np.ndarray:
    """(rows, cols) bool: which cells of a grid over the image hold at least one detected corner."""
    width, height = size
    covered = np.zeros((cells[1], cells[0]), dtype=bool)
    corners = np.concatenate([v.corners_px for v in views]) if views else np.zeros((0, 2))
    cols = np.clip((corners[:, 0] / width * cells[0]).astype(int), 0, cells[0] - 1)
    rows = np.clip((corners[:, 1] / height * cells[1]).astype(int), 0, cells[1] - 1)
    covered[rows, cols] = True
    return covered


def calibrate_camera(views: list[BoardView], size: tuple[int, int], model: str = "plumb_bob", name: str = "camera") -> IntrinsicsResult:
    """Fit the camera to the board views (module docstring); CaalError when there are too few views."""
    if model not in MODELS:
        raise CaalError(f"unknown lens model {model!r} (known: {', '.join(MODELS)})")
    if len(views) < MIN_VIEWS:
        raise CaalError(f"the board was found in {len(views)} images; at least {MIN_VIEWS} views are needed (more, tilted and spread over the image, are better)")
    fit = _checked_fit(views, size, model)
    view_rms = fit[6]
    limit = max(_VIEW_OUTLIER_FACTOR * float(np.median(view_rms)), 1.0)
    dropped = [(v.where, float(e)) for v, e in zip(views, view_rms) if e > limit]
    if dropped and len(views) - len(dropped) >= MIN_VIEWS:
        views = [v for v, e in zip(views, view_rms) if e <= limit]
        fit = _checked_fit(views, size, model)
    else:
        dropped = []
    rms, K, dist, _, _, sigma, view_rms = fit
    camera = CameraModel(K, dist, size[0], size[1], name, model)
    camera.intrinsics_sigma = {n: float(s) for n, s in zip(camera.parameter_names, sigma)}
    return IntrinsicsResult(camera, float(rms), views, np.asarray(view_rms, dtype=float), dropped, coverage=coverage_grid(views, size))


def coverage_text(coverage: np.ndarray) -> list[str]:
    """The coverage grid as text rows ('#' a cell with corners, '.' one without) and a summary line."""
    rows = ["  " + " ".join("#" if c else "." for c in row) for row in coverage]
    corners = {"top-left": coverage[0, 0], "top-right": coverage[0, -1], "bottom-left": coverage[-1, 0], "bottom-right": coverage[-1, -1]}
    summary = f"corners seen in {coverage.sum()} of {coverage.size} cells ({100 * coverage.mean():.0f} %) of the image"
    missing = [name for name, seen in corners.items() if not seen]
    if missing:
        summary += (f"; none near the {', '.join(missing)} corner{'s' if len(missing) > 1 else ''} of the image: the distortion there is "
                    "extrapolated (add views with the board there)")
    return rows + [summary]


def coverage_png(result: IntrinsicsResult) -> bytes:
    """A picture of where the corners were seen: each view's corners in its own colour over the coverage grid."""
    width, height = result.camera.size
    scale = min(1.0, 1200.0 / width)
    canvas = np.full((int(round(height * scale)), int(round(width * scale)), 3), 255, np.uint8)
    rows, cols = result.coverage.shape
    for r in range(rows):
        for c in range(cols):
            x0, y0 = int(c * canvas.shape[1] / cols), int(r * canvas.shape[0] / rows)
            x1, y1 = int((c + 1) * canvas.shape[1] / cols), int((r + 1) * canvas.shape[0] / rows)
            colour = (225, 245, 225) if result.coverage[r, c] else (215, 215, 250)
            cv2.rectangle(canvas, (x0, y0), (x1 - 1, y1 - 1), colour, -1)
            cv2.rectangle(canvas, (x0, y0), (x1 - 1, y1 - 1), (180, 180, 180), 1)
    rng = np.random.default_rng(0)
    for view in result.views:
        colour = tuple(int(v) for v in rng.integers(0, 200, 3))
        for x, y in view.corners_px * scale:
            cv2.circle(canvas, (int(round(x)), int(round(y))), 2, colour, -1)
    text = f"{len(result.views)} views, RMS {result.rms_px:.3f} px, {result.camera.distortion_model}; red cells: no corner seen"
    cv2.putText(canvas, text, (10, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 1, cv2.LINE_AA)
    ok, encoded = cv2.imencode(".png", canvas)
    return encoded.tobytes()
