"""Report images and the printable target."""

from __future__ import annotations

import io
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402

from caal.geometry import project_points, spherical_to_cartesian, transform_points  # noqa: E402
from caal.io.atomic import write_bytes_atomic  # noqa: E402
from caal.io.target import TargetSpec  # noqa: E402


def _figure_bytes(fig, fmt: str = "png", dpi: int = 110) -> bytes:
    buffer = io.BytesIO()
    fig.savefig(buffer, format=fmt, dpi=dpi)
    plt.close(fig)
    return buffer.getvalue()


def calibration_report_png(result) -> bytes:
    """PNG bytes: residual per pose (bar chart, skipped poses marked) and radar points over one image.

    ``result`` is a :class:`caal.calibration.result.CalibrationResult`.
    """
    observations = result.observations
    used = result.used
    camera = result.session.camera
    fig, (ax_bar, ax_img) = plt.subplots(1, 2, figsize=(15, 5.2), gridspec_kw={"width_ratios": [1, 1.5]})
    ids = [o.pose.pose_id for o in observations]
    heights = [float(np.linalg.norm(o.residual_px)) if o.residual_px is not None else 0.0 for o in observations]
    colours = ["tab:blue" if o.usable else "lightgrey" for o in observations]
    ax_bar.bar(range(len(ids)), heights, color=colours)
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
    ax_bar.set_title(title, fontsize=10)
    ax_bar.legend(loc="upper right")

    # the used pose with the median residual: typical, not best-case
    shown = sorted(used, key=lambda o: float(np.linalg.norm(o.residual_px)))[len(used) // 2]
    image = shown.image.gray()
    ax_img.imshow(image, cmap="gray", vmin=0, vmax=255)
    frame = shown.radar_frame
    points_radar = spherical_to_cartesian(frame[:, 0], frame[:, 1], frame[:, 2])
    points_cam = transform_points(result.T_cam_radar, points_radar)
    front = points_cam[:, 2] > 0.1
    pixels = project_points(points_cam[front], camera.camera_matrix, camera.dist_coeffs)
    inside = (pixels[:, 0] >= 0) & (pixels[:, 0] < camera.width_px) & (pixels[:, 1] >= 0) & (pixels[:, 1] < camera.height_px)
    scatter = ax_img.scatter(
        pixels[inside, 0], pixels[inside, 1], c=frame[front][inside, 4], s=10, cmap="plasma", vmin=-15, vmax=25
    )
    fig.colorbar(scatter, ax=ax_img, label="RCS [dBsm]", fraction=0.03)
    detected = shown.chessboard.center_px
    projected = project_points(shown.radar_point_m, camera.camera_matrix, camera.dist_coeffs, result.T_cam_radar)[0]
    ax_img.plot(*shown.chessboard.corners_px.T, ".", color="lime", ms=2)
    ax_img.plot(*detected, "+", color="lime", ms=14, mew=2, label="checkerboard centre")
    ax_img.plot(*projected, "x", color="red", ms=12, mew=2, label="reflector, projected")
    ax_img.set_title(f"pose {shown.pose.pose_id}: radar points projected with the estimate")
    ax_img.legend(loc="lower right", fontsize=8)
    ax_img.set_axis_off()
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


def target_pdf_bytes(target: TargetSpec) -> bytes:
    """A printable board at exact scale on an A4 page (landscape), with a 10 cm scale bar.

    Print at 100 % ("actual size"); measure the scale bar and write the measured square size into
    target.yaml if the printer scaled it.
    """
    page_w_m, page_h_m = 0.297, 0.210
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
    for j in range(rows + 1):
        for i in range(cols + 1):
            if (i + j) % 2 == 0:
                ax.add_patch(Rectangle((x0 + i * sq, y0 + j * sq), sq, sq, color="black", lw=0))
    bar_y = page_h_m - 0.006
    ax.add_patch(Rectangle((0.01, bar_y - 0.002), 0.10, 0.002, color="black", lw=0))
    for k in range(11):
        ax.plot([0.01 + k * 0.01] * 2, [bar_y - 0.002, bar_y - (0.0045 if k % 5 == 0 else 0.0035)], color="black", lw=0.6)
    ax.text(0.115, bar_y - 0.001, "10 cm", fontsize=7, va="center")
    ax.text(
        page_w_m - 0.01,
        bar_y - 0.001,
        f"caal target: {cols}x{rows} inner corners, {sq * 1000:.1f} mm squares; reflector apex behind the centre (+)",
        fontsize=6,
        ha="right",
        va="center",
    )
    ax.plot(page_w_m / 2, page_h_m / 2, "+", color="red", ms=6, mew=0.5)
    return _figure_bytes(fig, "pdf")


def write_target_pdf(path: str | Path, target: TargetSpec) -> None:
    if (target.inner_corners[0] + 1) * target.square_size_m > 0.287 or (target.inner_corners[1] + 1) * target.square_size_m > 0.190:
        from caal.errors import CaalError

        raise CaalError("the checkerboard does not fit on an A4 page with a 5 mm margin", path)
    write_bytes_atomic(path, target_pdf_bytes(target))

