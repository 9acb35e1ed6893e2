"""Report images and the printable target."""

from __future__ import annotations

import io
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402

from caal.geometry import project_points  # noqa: E402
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


#: the report's pose cells, px (width, height), and cells per row
_CELL_PX = (240, 170)
_CELLS_PER_ROW = 6


def _pose_cell(obs, result, loo: dict) -> np.ndarray:
    """One pose of the report: the image around its board (enlarged), the corners, the detected centre and
    the reflector projected with the estimate; or why the pose was skipped. (H, W, 3) uint8 RGB."""
    import cv2

    width, height = _CELL_PX
    cell = np.full((height, width, 3), 40, np.uint8)
    title = f"{obs.pose.pose_id}"
    if obs.usable and obs.residual_px is not None:
        title += f"  {np.linalg.norm(obs.residual_px):.1f} px"
        if obs.pose.pose_id in loo:
            title += f" (held out {loo[obs.pose.pose_id]:.1f})"
    if obs.board_crop is not None:
        u0, v0, crop = obs.board_crop
        zoom = min((width - 8) / crop.shape[1], (height - 26) / crop.shape[0])
        shown = cv2.resize(crop, None, fx=zoom, fy=zoom, interpolation=cv2.INTER_CUBIC if zoom > 1 else cv2.INTER_AREA)
        top, left = 22 + (height - 26 - shown.shape[0]) // 2, (width - shown.shape[1]) // 2
        cell[top : top + shown.shape[0], left : left + shown.shape[1]] = cv2.cvtColor(shown, cv2.COLOR_GRAY2RGB)

        def at(pixels):
            return ((np.atleast_2d(pixels) - [u0, v0] + 0.5) * zoom - 0.5 + [left, top]).round().astype(int)

        for u, v in at(obs.chessboard.corners_px):
            cv2.circle(cell, (int(u), int(v)), 2, (60, 220, 60), -1, cv2.LINE_AA)
        (u, v), = at(obs.chessboard.center_px)
        cv2.drawMarker(cell, (int(u), int(v)), (60, 220, 60), cv2.MARKER_CROSS, 16, 2, cv2.LINE_AA)
        if obs.radar_point_m is not None and np.all(np.isfinite(obs.radar_point_m)):
            camera = result.camera
            projected = project_points(obs.radar_point_m, camera.camera_matrix, camera.dist_coeffs, result.T_cam_radar)[0]
            (u, v), = at(projected)
            if 0 <= u < width and 0 <= v < height:
                cv2.drawMarker(cell, (int(u), int(v)), (255, 60, 60), cv2.MARKER_TILTED_CROSS, 14, 2, cv2.LINE_AA)
    if not obs.usable:
        title += "  skipped"
        reason = (obs.reason or "").split(";")[0]
        for k, start in enumerate(range(0, min(len(reason), 3 * 38), 38)):
            cv2.putText(cell, reason[start : start + 38], (4, height - 40 + 13 * k), cv2.FONT_HERSHEY_SIMPLEX, 0.36, (255, 140, 140), 1, cv2.LINE_AA)
    cv2.putText(cell, title, (4, 15), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255) if obs.usable else (255, 140, 140), 1, cv2.LINE_AA)
    return cell


def calibration_report_png(result) -> bytes:
    """PNG bytes: per pose its residual and held-out residual, where the poses were in the image and where
    to add some, and every pose's board enlarged with its corners (green), detected centre (green +) and
    the reflector projected with the estimate (red x), or why it was skipped.

    ``result`` is a :class:`caal.calibration.result.CalibrationResult`.
    """
    observations = result.observations
    used = result.used
    camera = result.camera
    loo = result.extra.get("leave_one_out_px", {})
    rows = max(1, int(np.ceil(len(observations) / _CELLS_PER_ROW)))
    mosaic = np.full((rows * _CELL_PX[1], _CELLS_PER_ROW * _CELL_PX[0], 3), 25, np.uint8)
    for k, obs in enumerate(observations):
        r, c = divmod(k, _CELLS_PER_ROW)
        mosaic[r * _CELL_PX[1] : (r + 1) * _CELL_PX[1], c * _CELL_PX[0] : (c + 1) * _CELL_PX[0]] = _pose_cell(obs, result, loo)
        mosaic[r * _CELL_PX[1] : (r + 1) * _CELL_PX[1], c * _CELL_PX[0]] = 0  # grid lines
        mosaic[r * _CELL_PX[1], c * _CELL_PX[0] : (c + 1) * _CELL_PX[0]] = 0
    mosaic_height = 16 * mosaic.shape[0] / mosaic.shape[1]
    fig = plt.figure(figsize=(16, 5.2 + mosaic_height))
    grid = fig.add_gridspec(2, 2, height_ratios=[5.2, mosaic_height], width_ratios=[1.5, 1])
    ax_bar, ax_map, ax_cells = fig.add_subplot(grid[0, 0]), fig.add_subplot(grid[0, 1]), fig.add_subplot(grid[1, :])

    ids = [o.pose.pose_id for o in observations]
    heights = [float(np.linalg.norm(o.residual_px)) if o.residual_px is not None and o.usable else 0.0 for o in observations]
    ax_bar.bar(range(len(ids)), heights, color=["tab:blue" if o.usable else "lightgrey" for o in observations], label="residual")
    held = [(i, loo[o.pose.pose_id]) for i, o in enumerate(observations) if o.pose.pose_id in loo]
    if held:
        ax_bar.plot(*zip(*held), "v", color="tab:purple", ms=6, label="held out (leave-one-out)")
    for i, o in enumerate(observations):
        if not o.usable:
            ax_bar.text(i, 0, "skipped", rotation=90, ha="center", va="bottom", fontsize=7, color="dimgray")
    ax_bar.axhline(result.mre_px, color="tab:orange", lw=1, label=f"MRE {result.mre_px:.2f} px")
    ax_bar.axhline(result.rmse_px, color="tab:red", lw=1, ls="--", label=f"RMSE {result.rmse_px:.2f} px")
    ax_bar.set_xticks(range(len(ids)), ids, rotation=90, fontsize=7)
    ax_bar.set_ylabel("reprojection residual [px]")
    title = f"{len(used)} of {len(observations)} poses used ({result.config.method})"
    if result.covariance is not None:
        sigma = np.sqrt(np.diag(result.covariance))
        rot = np.degrees(sigma[:3])
        title += f"\n1-sigma rot x/y/z {rot[0]:.3f}/{rot[1]:.3f}/{rot[2]:.3f} deg, t {100 * sigma[3]:.1f}/{100 * sigma[4]:.1f}/{100 * sigma[5]:.1f} cm"
    if "time_offset_s" in result.extra:
        title += f"; time offset {1000 * result.extra['time_offset_s']:+.1f} +- {1000 * result.extra['sigma_time_offset_s']:.1f} ms"
    intrinsics = result.extra.get("intrinsics")
    if intrinsics:
        given, estimated = intrinsics["given"], intrinsics["estimated"]
        focal = 100 * (estimated["fx"] / given["fx"] - 1) if "fx" in given else 0.0
        title += f"\nintrinsics {'refined (fx ' + format(focal, '+.2f') + ' %)' if intrinsics['refined'] else 'held as camera.yaml gives them'}"
        if intrinsics.get("check", {}).get("consistent") is False:
            title += "; camera.yaml disagrees with the session (see the log)"
    ax_bar.set_title(title, fontsize=10)
    ax_bar.legend(loc="upper right", fontsize=8)

    # where the boards were in the image, and where more poses would help most
    ax_map.add_patch(Rectangle((0, 0), camera.width_px, camera.height_px, fill=False, color="0.3"))
    centres = np.array([o.chessboard.center_px for o in observations if o.chessboard is not None]).reshape(-1, 2)
    good = [o.chessboard.center_px for o in observations if o.chessboard is not None and o.usable]
    bad = [o.chessboard.center_px for o in observations if o.chessboard is not None and not o.usable]
    if good:
        ax_map.plot(*np.array(good).T, "o", color="tab:blue", label="pose used")
    if bad:
        ax_map.plot(*np.array(bad).T, "x", color="tab:red", label="pose skipped")
    for o in observations:
        if o.chessboard is not None:
            ax_map.annotate(o.pose.pose_id, o.chessboard.center_px, fontsize=6, xytext=(3, 3), textcoords="offset points")
    advice = result.extra.get("observability", {})
    where = advice.get("add_poses", "")
    if len(centres) and where in ("further left and right", "higher and lower"):
        axis = 0 if where == "further left and right" else 1
        low, high = centres[:, axis].min(), centres[:, axis].max()
        middle = centres[:, 1 - axis].mean()
        limit = camera.width_px if axis == 0 else camera.height_px
        for edge, end in ((low, max(low - 0.15 * limit, 0)), (high, min(high + 0.15 * limit, limit))):
            start_xy, end_xy = [(edge, middle), (end, middle)] if axis == 0 else [(middle, edge), (middle, end)]
            ax_map.annotate("", xy=end_xy, xytext=start_xy, arrowprops={"arrowstyle": "->", "color": "tab:green", "lw": 2.5})
    ax_map.set_xlim(-20, camera.width_px + 20)
    ax_map.set_ylim(camera.height_px + 20, -20)
    ax_map.set_aspect("equal")
    ax_map.set_title("board centres in the image" + (f": add poses {where}" if where else ""), fontsize=10)
    if advice.get("advice"):
        ax_map.set_xlabel(advice["advice"], fontsize=7, wrap=True)
    ax_map.tick_params(labelsize=7)
    if good or bad:
        ax_map.legend(loc="lower right", fontsize=7)

    ax_cells.imshow(mosaic, interpolation="nearest")
    ax_cells.set_axis_off()
    ax_cells.set_title("every pose: corners and detected centre (green), the reflector projected with the estimate (red x); "
                       "residual, and held out when the pose is left out of the fit", fontsize=9)
    fig.tight_layout()
    return _figure_bytes(fig)


def labeling_report_png(frame, masks, labels, truth_instance=None) -> bytes:
    """PNG bytes: the frame's masks with its radar points projected, coloured by assigned instance.

    ``frame`` is a :class:`caal.model.LabelingFrame`, ``masks`` its :class:`InstanceMasks`,
    ``labels`` the :class:`caal.labeling.pipeline.FrameLabels` (the paper's stages are marked, or, for a method
    with confidence, the points below 0.5); with ``truth_instance`` (N,) points whose object/background status
    is wrong are ringed in red.
    """
    from caal.labeling.association import project_to_image

    height, width = masks.size
    canvas = np.full((height, width, 3), 0.12)
    palette = plt.get_cmap("tab10")
    for j in range(len(masks)):
        canvas[masks.decode(j) > 0] = np.array(palette(j % 10)[:3]) * 0.45 + 0.1
    pixels, _, valid = project_to_image(frame.scan.xyz_radar_m, frame.rig.T_cam_radar, frame.rig.camera, (width, height))
    fig, ax = plt.subplots(figsize=(12, 12 * height / width + 0.6))
    ax.imshow(canvas)
    index = labels.instance_index
    background = valid & (index < 0)
    ax.scatter(pixels[background, 0], pixels[background, 1], s=6, c="lightgrey", label="unlabeled")
    for j in range(len(masks)):
        mine = valid & (index == j)
        if mine.any():
            ax.scatter(pixels[mine, 0], pixels[mine, 1], s=16, color=palette(j % 10), edgecolors="white", linewidths=0.4)
        if len(masks):
            ys, xs = np.nonzero(masks.decode(j))
            if len(xs):
                ax.text(xs.min(), ys.min() - 4, f"{masks.labels[j]} #{masks.ids[j]} {masks.scores[j]:.2f}", color="white", fontsize=7)
    if labels.confidence is None:  # the paper's stages
        removed = valid & labels.removed
        ax.scatter(pixels[removed, 0], pixels[removed, 1], s=22, marker="x", c="orange", label="removed by OTPF")
        completed = valid & (labels.stage == 2)
        ax.scatter(pixels[completed, 0], pixels[completed, 1], s=40, marker="+", c="cyan", label="added by ITPC")
    else:
        unsure = valid & (labels.confidence < 0.5)
        ax.scatter(pixels[unsure, 0], pixels[unsure, 1], s=90, facecolors="none", edgecolors="yellow", linewidths=0.6, linestyle=":",
                   label="confidence < 0.5")
    if truth_instance is not None:
        wrong = valid & ((index >= 0) != (truth_instance > 0))
        ax.scatter(pixels[wrong, 0], pixels[wrong, 1], s=60, facecolors="none", edgecolors="red", linewidths=0.8, label="object/background wrong")
    ax.set_xlim(0, width)
    ax.set_ylim(height, 0)
    ax.set_axis_off()
    ax.legend(loc="lower right", fontsize=8)
    sure = "" if labels.confidence is None else f", {int((valid & (labels.confidence >= 0.9)).sum())} with confidence >= 0.9"
    ax.set_title(f"frame {frame.frame_id}: {int(valid.sum())} radar points in view, {int((index >= 0).sum())} labeled{sure}")
    fig.tight_layout()
    return _figure_bytes(fig)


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
        # OpenCV draws the markers; at 10 px per mm the image is sharp in print
        size = (int(round((cols + 1) * sq * 10000)), int(round((rows + 1) * sq * 10000)))
        pattern = target.charuco_board().generateImage(size, marginSize=0, borderBits=1)
        ax.imshow(pattern, cmap="gray", vmin=0, vmax=255, extent=(x0, x0 + (cols + 1) * sq, y0 + (rows + 1) * sq, y0), interpolation="nearest")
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

