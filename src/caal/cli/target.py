"""``caal target``: the printable board (PDF) and its target.yaml."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from caal.errors import CaalError
from caal.io.outputs import check_output_file


def add_arguments(p) -> None:
    """The command's arguments."""
    p.add_argument("--out", required=True, help="PDF path")
    p.add_argument("--yaml", metavar="TARGET.yaml", help="also write the board's description here (for --target / the session)")
    p.add_argument("--target", help="target.yaml to draw (default: caal's 7x4 inner corners, 30 mm squares on A4)")
    p.add_argument("--paper", choices=["A4", "A3", "A2", "A1"], default="A4",
                   help="page (landscape), also the board's size; larger boards reach further (A4 ~6 m, A1 ~15 m in 1080p)")
    p.add_argument("--pattern", choices=["checkerboard", "charuco"], default="checkerboard",
                   help="charuco: ArUco markers in the white squares, found when part of the board is hidden or out of the image")
    p.add_argument("--inner-corners", type=int, nargs=2, default=[7, 4], metavar=("COLS", "ROWS"))
    p.add_argument("--square-size-m", type=float, help="default: 30 mm on A4, else the largest whole millimetre that fits the page")
    p.add_argument("--marker-size-m", type=float, help="charuco: marker edge (default 3/4 of the square)")
    p.add_argument("--dictionary", default="DICT_4X4_50", help="charuco: OpenCV ArUco dictionary (default DICT_4X4_50)")
    p.add_argument("--force", action="store_true", help="replace a PDF or target.yaml caal target wrote before; any other file is never replaced")


def run(args) -> int:
    from caal.io.outputs import header_line
    from caal.io.target import PAPER_SIZES_M, TargetSpec, check_charuco, read_target, write_target
    from caal.viz import write_target_pdf

    if args.yaml and Path(args.yaml).resolve() == Path(args.out).resolve():
        raise CaalError("--yaml and --out name the same file", args.yaml)
    check_output_file(args.out, [args.target], suffix=".pdf", kind="target pdf", force=args.force)
    if args.yaml:
        check_output_file(args.yaml, [args.target], flag="--yaml", suffix=".yaml", kind="target yaml", force=args.force)
    if args.target:
        target = read_target(args.target)
    else:
        if min(args.inner_corners) < 2:
            raise CaalError(f"--inner-corners must be at least 2 2, got {' '.join(map(str, args.inner_corners))}")
        cols, rows = args.inner_corners
        page = PAPER_SIZES_M[args.paper]
        square = args.square_size_m if args.square_size_m is not None or args.paper != "A4" else 0.03  # caal's default board
        if square is None:  # the largest whole millimetre that fits the page (5 mm margins, the scale bar below)
            square = np.floor(1000 * min((page[0] - 0.01) / (cols + 1), (page[1] - 0.018) / (rows + 1))) / 1000
        if not square > 0:
            raise CaalError(f"--square-size-m must be positive, got {square}")
        extra = {}
        if args.pattern == "charuco":
            marker = args.marker_size_m if args.marker_size_m is not None else round(0.75 * square, 4)
            if not 0 < marker < square:
                raise CaalError(f"--marker-size-m must be positive and smaller than the square ({square} m), got {marker}")
            check_charuco((cols, rows), square, marker, args.dictionary)
            extra = {"pattern": "charuco", "marker_size_m": marker, "dictionary": args.dictionary}
        target = TargetSpec((cols, rows), float(square), page, 0.0, **extra)
    write_target_pdf(args.out, target, replace=args.force)
    if args.yaml:
        write_target(args.yaml, target, header=header_line("target yaml", "caal target"), replace=args.force)
    kind = f"ChArUco ({target.dictionary}, {target.marker_size_m * 1000:.1f} mm markers)" if target.is_charuco else "checkerboard"
    print(f"wrote {args.out}: {target.board_size_m[0] * 1000:.0f} x {target.board_size_m[1] * 1000:.0f} mm landscape, {kind}, "
          f"{target.inner_corners[0]}x{target.inner_corners[1]} inner corners, {target.square_size_m * 1000:.1f} mm squares. "
          f"Print at 100 % and check the 10 cm scale bar; mount the reflector's apex behind the red cross (the edge ticks mark its lines)."
          + (f" Board description: {args.yaml} (pass it as --target or put it in the session as target.yaml)." if args.yaml else ""))
    return 0
