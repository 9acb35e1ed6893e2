"""target.yaml <-> :class:`TargetSpec`: the checkerboard + corner-reflector board."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from caal.errors import CaalError
from caal.io.atomic import write_text_atomic
from caal.io.yamlio import read_yaml_mapping, require


@dataclass
class TargetSpec:
    """The calibration board.

    Attributes
    ----------
    inner_corners : (cols, rows) inner chessboard corners, as OpenCV's ``patternSize``; a ChArUco board has
        (cols + 1) x (rows + 1) squares
    square_size_m : edge of one square
    board_size_m : (width, height) of the board
    reflector_offset_m : apex distance behind the printed plane along the board normal
    pattern : "checkerboard" or "charuco" (ArUco markers in the white squares: found when part of the
        board is hidden or outside the image)
    marker_size_m : ChArUco: edge of a marker
    dictionary : ChArUco: the OpenCV ArUco dictionary's name (e.g. DICT_4X4_50)
    """

    inner_corners: tuple[int, int] = (7, 4)
    square_size_m: float = 0.03
    board_size_m: tuple[float, float] = (0.297, 0.210)
    reflector_offset_m: float = 0.0
    pattern: str = "checkerboard"
    marker_size_m: float | None = None
    dictionary: str = "DICT_4X4_50"

    @property
    def is_charuco(self) -> bool:
        return self.pattern == "charuco"

    def charuco_board(self):
        """The OpenCV ``cv2.aruco.CharucoBoard`` of a ChArUco target (its chessboard corners are this
        target's inner corners, in the same row-major order)."""
        import cv2

        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        cols, rows = self.inner_corners
        return cv2.aruco.CharucoBoard((cols + 1, rows + 1), self.square_size_m, self.marker_size_m, dictionary)

    def corner_grid_board_m(self) -> np.ndarray:
        """Inner corners in the board frame (N, 3), N = cols * rows, row-major as OpenCV returns them.

        Board frame: origin at the pattern centre, x along a row, y down the columns, z into the board
        (away from the camera-facing print), so the reflector apex is at ``(0, 0, reflector_offset_m)``.
        """
        cols, rows = self.inner_corners
        xs = (np.arange(cols) - (cols - 1) / 2.0) * self.square_size_m
        ys = (np.arange(rows) - (rows - 1) / 2.0) * self.square_size_m
        grid_x, grid_y = np.meshgrid(xs, ys)
        return np.stack([grid_x.ravel(), grid_y.ravel(), np.zeros(cols * rows)], axis=1)


#: the largest board side target.yaml may state, m (an A0 sheet is 1.19 m)
MAX_BOARD_M = 3.0
#: paper sizes for ``caal target --paper`` (landscape width, height), m
PAPER_SIZES_M = {"A4": (0.297, 0.210), "A3": (0.420, 0.297), "A2": (0.594, 0.420), "A1": (0.841, 0.594)}


def check_charuco(inner_corners, square_size_m: float, marker_size_m: float, dictionary: str, where=None) -> None:
    """CaalError (naming ``where``) unless the ChArUco board can be drawn and read: a known dictionary with
    enough markers, markers smaller than the squares."""
    import cv2

    if not str(dictionary).startswith("DICT_") or not hasattr(cv2.aruco, str(dictionary)):
        raise CaalError(f"dictionary {dictionary!r} is not an OpenCV ArUco dictionary (e.g. DICT_4X4_50)", where)
    if not 0 < marker_size_m < square_size_m:
        raise CaalError(f"marker_size_m must be positive and smaller than square_size_m ({square_size_m} m), got {marker_size_m}", where)
    markers = ((inner_corners[0] + 1) * (inner_corners[1] + 1)) // 2
    available = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary)).bytesList.shape[0]
    if markers > available:
        raise CaalError(f"the board needs {markers} markers; {dictionary} has {available} (choose a larger dictionary, e.g. DICT_4X4_250)", where)


def read_target(path: str | Path) -> TargetSpec:
    data = read_yaml_mapping(path)
    pattern = data.get("pattern", "checkerboard")
    if pattern not in ("checkerboard", "chessboard", "charuco"):
        raise CaalError(f"pattern {pattern!r} is not supported (checkerboard or charuco)", path)
    extra = {}
    if pattern == "charuco":
        dictionary = str(data.get("dictionary", "DICT_4X4_50"))
        try:
            marker = float(require(data, "marker_size_m", path))
        except (TypeError, ValueError) as exc:
            raise CaalError(f"marker_size_m is not a number: {exc}", path) from exc
        extra = {"pattern": "charuco", "marker_size_m": marker, "dictionary": dictionary}
    try:
        corners = tuple(int(v) for v in require(data, "inner_corners", path))
        square = float(require(data, "square_size_m", path))
        board = tuple(float(v) for v in data.get("board_size_m", (0.297, 0.210)))
        offset = float(data.get("reflector_offset_m", 0.0))
    except (TypeError, ValueError, OverflowError) as exc:
        raise CaalError(f"target values are not numbers: {exc}", path) from exc
    if len(corners) != 2 or min(corners) < 2:
        raise CaalError(f"inner_corners must be [cols, rows] with both >= 2, got {list(corners)}", path)
    if len(board) != 2:
        raise CaalError("board_size_m must be [width, height]", path)
    values = np.array([square, *board, offset])
    if not np.all(np.isfinite(values)) or square <= 0 or min(board) <= 0:
        raise CaalError("square_size_m and board_size_m must be finite and positive", path)
    if max(board) > MAX_BOARD_M or square > MAX_BOARD_M / 3:
        raise CaalError(f"board_size_m {list(board)} / square_size_m {square} are not metres of a board one can carry (largest {MAX_BOARD_M} m): "
                        "millimetres? e.g. an A4 board is [0.297, 0.210]", path)
    if not 0 <= offset <= 0.5:
        raise CaalError(f"reflector_offset_m must be the apex's distance behind the print, 0 to 0.5 m, got {offset}", path)
    if (corners[0] + 1) * square > board[0] + 1e-9 or (corners[1] + 1) * square > board[1] + 1e-9:
        need = ((corners[0] + 1) * square, (corners[1] + 1) * square)
        given = "" if "board_size_m" in data else " (board_size_m not given: caal's A4 board assumed; state your board's size)"
        raise CaalError(f"the checkerboard ({need[0]:.3f} x {need[1]:.3f} m: (inner_corners + 1) * square_size_m) does not fit on the board "
                        f"{board[0]:.3f} x {board[1]:.3f} m{given}", path)
    if extra:
        check_charuco(corners, square, extra["marker_size_m"], extra["dictionary"], path)
    return TargetSpec(corners, square, board, offset, **extra)


def target_text(target: TargetSpec) -> str:
    data = {
        "pattern": target.pattern,
        "inner_corners": [int(v) for v in target.inner_corners],
        "square_size_m": float(target.square_size_m),
        "board_size_m": [float(v) for v in target.board_size_m],
        "reflector_offset_m": float(target.reflector_offset_m),
    }
    if target.is_charuco:
        data |= {"marker_size_m": float(target.marker_size_m), "dictionary": target.dictionary}
    return yaml.safe_dump(data, sort_keys=False)


def write_target(path: str | Path, target: TargetSpec, header: str = "", replace: bool = True) -> None:
    """Write ``target`` as target.yaml at ``path``, ``header`` (comment lines) first; ``replace=False``: only if
    no file of that name exists by then."""
    write_text_atomic(path, header + target_text(target), replace)
