"""Reliability diagrams drawn with matplotlib, and the printable target (PDF).

The calibration's report.png (:mod:`caal.calibration.report`) and the labeled frames (:mod:`caal.labeling.report`)
are drawn with OpenCV alone."""

from __future__ import annotations

import io
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402

from caal.io.atomic import write_bytes_atomic  # noqa: E402
from caal.io.target import TargetSpec  # noqa: E402


def _figure_bytes(fig, fmt: str = "png", dpi: int = 110, metadata: dict | None = None) -> bytes:
    if fmt != "png":
        buffer = io.BytesIO()
        fig.savefig(buffer, format=fmt, dpi=dpi, metadata=metadata)
        plt.close(fig)
        return buffer.getvalue()
    import cv2

    # PNG through OpenCV's encoder: a quarter of the time matplotlib's PIL path takes for a large report
    fig.set_dpi(dpi)
    fig.canvas.draw()
    rgba = np.asarray(fig.canvas.buffer_rgba())
    plt.close(fig)
    ok, data = cv2.imencode(".png", cv2.cvtColor(rgba, cv2.COLOR_RGBA2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 3])
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return data.tobytes()


def reliability_png(curves: dict) -> bytes:
    """A reliability diagram: per curve title, ``(rows, ece)`` of :func:`caal.metrics.reliability`."""
    fig, ax = plt.subplots(figsize=(5, 5))
    ax.plot([0, 1], [0, 1], color="0.6", lw=1, ls="--", label="perfectly calibrated")
    for title, (rows, ece) in curves.items():
        ax.plot([r[3] for r in rows], [r[4] for r in rows], marker="o", label=f"{title} (ECE {100 * ece:.1f} %)")
    ax.set_xlabel("confidence (mean in its bin)")
    ax.set_ylabel("fraction of labels right")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    return _figure_bytes(fig)


#: a printed target keeps this margin to the page's edge, m
_PAGE_MARGIN_M = 0.005


def target_pdf_bytes(target: TargetSpec) -> bytes:
    """A printable board at exact scale on a landscape page of ``target.board_size_m``, with a 10 cm scale
    bar and marks for the reflector: a cross at the pattern's centre and ticks on the four edges along its
    centre lines (carry them round to the back: the apex goes where the lines cross).

    Print at 100 % ("actual size"); measure the scale bar and write the measured square size into
    target.yaml if the printer scaled it.
    """
    page_w_m, page_h_m = target.board_size_m
    inch = 0.0254
    fig = plt.figure(figsize=(page_w_m / inch, page_h_m / inch))
    ax = fig.add_axes([0, 0, 1, 1])
    ax.set_xlim(0, page_w_m)
    ax.set_ylim(page_h_m, 0)
    ax.set_axis_off()
    cols, rows = target.inner_corners
    sq = target.square_size_m
    x0 = (page_w_m - (cols + 1) * sq) / 2
    y0 = (page_h_m - (rows + 1) * sq) / 2
    if target.is_charuco:
        # OpenCV draws the markers; at 10 px per mm the image is sharp in print. Interpolation "none": the PDF
        # holds these pixels as drawn ("nearest" resampled them to the figure's dpi, 4 px per mm, in 1.6 GB)
        size = (int(round((cols + 1) * sq * 10000)), int(round((rows + 1) * sq * 10000)))
        pattern = target.charuco_board().generateImage(size, marginSize=0, borderBits=1)
        ax.imshow(pattern, cmap="gray", vmin=0, vmax=255, extent=(x0, x0 + (cols + 1) * sq, y0 + (rows + 1) * sq, y0), interpolation="none")
        ax.set_xlim(0, page_w_m)
        ax.set_ylim(page_h_m, 0)
    else:
        for j in range(rows + 1):
            for i in range(cols + 1):
                if (i + j) % 2 == 0:
                    ax.add_patch(Rectangle((x0 + i * sq, y0 + j * sq), sq, sq, color="black", lw=0))
    scale = page_w_m / 0.297  # the reflector marks grow with the page; the scale bar stays in the bottom 9 mm
    bar_y = page_h_m - 0.006
    ax.add_patch(Rectangle((0.01, bar_y - 0.002), 0.10, 0.002, color="black", lw=0))
    for k in range(11):
        ax.plot([0.01 + k * 0.01] * 2, [bar_y - 0.002, bar_y - (0.0045 if k % 5 == 0 else 0.0035)], color="black", lw=0.6)
    ax.text(0.115, bar_y - 0.001, "10 cm", fontsize=7, va="center")
    kind = f"ChArUco {target.dictionary}, {target.marker_size_m * 1000:.1f} mm markers" if target.is_charuco else "checkerboard"
    ax.text(page_w_m - 0.01, bar_y - 0.001, f"caal target: {kind}, {cols}x{rows} inner corners, {sq * 1000:.1f} mm squares; "
            f"reflector apex behind the centre (+, edge ticks)", fontsize=6, ha="right", va="center")
    ax.plot(page_w_m / 2, page_h_m / 2, "+", color="red", ms=6 * scale, mew=0.5)
    tick = 0.004 * scale
    for x, y, dx, dy in ((page_w_m / 2, 0, 0, tick), (page_w_m / 2, page_h_m, 0, -tick), (0, page_h_m / 2, tick, 0), (page_w_m, page_h_m / 2, -tick, 0)):
        ax.plot([x, x + dx], [y, y + dy], color="red", lw=0.8)
    return _figure_bytes(fig, "pdf", metadata={"Creator": "caal target"})  # how caal knows its own board (caal.io.outputs)


def write_target_pdf(path: str | Path, target: TargetSpec, replace: bool = True) -> None:
    """Write the board's PDF at ``path`` (``replace=False``: only if no file of that name exists by then)."""
    cols, rows = target.inner_corners
    width, height = target.board_size_m
    if (cols + 1) * target.square_size_m > width - 2 * _PAGE_MARGIN_M or (rows + 1) * target.square_size_m > height - 2 * _PAGE_MARGIN_M - 0.008:
        from caal.errors import CaalError

        raise CaalError(f"the pattern does not fit on the {width * 1000:.0f} x {height * 1000:.0f} mm page with a 5 mm margin and the scale bar", path)
    write_bytes_atomic(path, target_pdf_bytes(target), replace)

