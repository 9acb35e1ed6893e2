"""``report.png`` of a calibration, drawn with OpenCV alone (matplotlib's import and layout cost ~1 s a command).

Three parts: per pose its reprojection residual and held-out residual (a bar chart), where the boards were in
the image and where to add poses (a map), and every pose's board enlarged with its corners, detected centre
and the reflector projected with the estimate, or why it was skipped (a mosaic of cells).
"""

from __future__ import annotations

import cv2
import numpy as np

from caal.geometry import project_points

#: the report's pose cells, px (width, height), and cells per row
CELL_PX = (240, 170)
CELLS_PER_ROW = 6
#: the page's width, px, and the height of the chart and map row
PAGE_WIDTH_PX = 1760
_TOP_PX = 600
_FONT = cv2.FONT_HERSHEY_SIMPLEX
#: colours (BGR while drawing the page; the cells are RGB and flipped when placed)
_BLUE, _PURPLE, _ORANGE, _RED, _GREEN = (180, 119, 31), (189, 103, 148), (14, 127, 255), (40, 39, 214), (44, 160, 44)
_GREY, _DARK, _LIGHT = (128, 128, 128), (40, 40, 40), (211, 211, 211)


def _text(page: np.ndarray, text: str, xy, scale: float = 0.45, colour=_DARK, thickness: int = 1, align: str = "left") -> None:
    (width, _), _ = cv2.getTextSize(text, _FONT, scale, thickness)
    x = xy[0] - {"left": 0, "centre": width // 2, "right": width}[align]
    cv2.putText(page, text, (int(x), int(xy[1])), _FONT, scale, colour, thickness, cv2.LINE_AA)


def _vertical_text(page: np.ndarray, text: str, bottom_centre, scale: float = 0.38, colour=_DARK) -> None:
    """``text`` read bottom to top, its baseline's end at ``bottom_centre`` (x, y) (clipped to the page)."""
    (width, height), base = cv2.getTextSize(text, _FONT, scale, 1)
    strip = np.full((height + base + 2, width + 2, 3), 255, np.uint8)
    cv2.putText(strip, text, (1, height + 1), _FONT, scale, colour, 1, cv2.LINE_AA)
    strip = cv2.rotate(strip, cv2.ROTATE_90_COUNTERCLOCKWISE)
    x0, y1 = int(bottom_centre[0] - strip.shape[1] / 2), int(bottom_centre[1])
    y0 = max(y1 - strip.shape[0], 0)
    x0, x1 = max(x0, 0), min(x0 + strip.shape[1], page.shape[1])
    region = page[y0:y1, x0:x1]
    piece = strip[strip.shape[0] - region.shape[0]:, : region.shape[1]]
    np.minimum(region, piece, out=region)  # dark text over whatever is there


def _wrap(text: str, width_px: int, scale: float) -> list[str]:
    lines, line = [], ""
    for word in text.split():
        trial = f"{line} {word}".strip()
        if line and cv2.getTextSize(trial, _FONT, scale, 1)[0][0] > width_px:
            lines.append(line)
            line = word
        else:
            line = trial
    return lines + ([line] if line else [])


def pose_cell(obs, result, loo: dict) -> np.ndarray:
    """One pose of the report: the image around its board (enlarged), the corners, the detected centre and
    the reflector projected with the estimate; or why the pose was skipped. (H, W, 3) uint8 RGB."""
    width, height = CELL_PX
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
            cv2.putText(cell, reason[start : start + 38], (4, height - 40 + 13 * k), _FONT, 0.36, (255, 140, 140), 1, cv2.LINE_AA)
    cv2.putText(cell, title, (4, 15), _FONT, 0.45, (255, 255, 255) if obs.usable else (255, 140, 140), 1, cv2.LINE_AA)
    return cell


def _nice_step(top: float, ticks: int = 5) -> float:
    """A 1-2-5 tick step that splits [0, top] into about ``ticks`` parts."""
    raw = max(top, 1e-9) / ticks
    power = 10 ** np.floor(np.log10(raw))
    return float(power * next(m for m in (1, 2, 5, 10) if m * power >= raw))


def _title(result) -> list[str]:
    lines = [f"{len(result.used)} of {len(result.observations)} poses used ({result.config.method})"]
    if result.covariance is not None:
        sigma = np.sqrt(np.diag(result.covariance))
        rot = np.degrees(sigma[:3])
        lines.append(f"1-sigma rot x/y/z {rot[0]:.3f}/{rot[1]:.3f}/{rot[2]:.3f} deg, t {100 * sigma[3]:.1f}/{100 * sigma[4]:.1f}/{100 * sigma[5]:.1f} cm")
    if "time_offset_s" in result.extra:
        lines[-1] += f"; time offset {1000 * result.extra['time_offset_s']:+.1f} +- {1000 * result.extra['sigma_time_offset_s']:.1f} ms"
    intrinsics = result.extra.get("intrinsics")
    if intrinsics:
        given, estimated = intrinsics["given"], intrinsics["estimated"]
        focal = 100 * (estimated["fx"] / given["fx"] - 1) if "fx" in given else 0.0
        line = f"intrinsics {'refined (fx ' + format(focal, '+.2f') + ' %)' if intrinsics['refined'] else 'held as camera.yaml gives them'}"
        if intrinsics.get("check", {}).get("consistent") is False:
            line += "; camera.yaml disagrees with the session (see the log)"
        lines.append(line)
    return lines


def _residual_chart(page: np.ndarray, result, loo: dict, box: tuple[int, int, int, int]) -> None:
    """Per pose its residual (bars; skipped poses grey), held-out residual (triangles), MRE and RMSE lines."""
    x0, y0, x1, y1 = box
    observations = result.observations
    title = _title(result)
    for k, line in enumerate(title):
        _text(page, line, ((x0 + x1) // 2, y0 + 18 + 20 * k), 0.5, align="centre")
    left, top, right, bottom = x0 + 60, y0 + 20 * len(title) + 22, x1 - 10, y1 - 60
    heights = [float(np.linalg.norm(o.residual_px)) if o.residual_px is not None and o.usable else 0.0 for o in observations]
    held = {i: loo[o.pose.pose_id] for i, o in enumerate(observations) if o.pose.pose_id in loo}
    finite = [h for h in heights + list(held.values()) + [result.mre_px, result.rmse_px] if np.isfinite(h)]
    step = _nice_step(1.1 * max(finite + [1e-3]))
    y_max = step * np.ceil(1.1 * max(finite + [1e-3]) / step)

    def y_of(value: float) -> int:
        return int(round(bottom - (bottom - top) * min(value, y_max) / y_max))

    for tick in np.arange(0, y_max + step / 2, step):
        cv2.line(page, (left - 4, y_of(tick)), (right, y_of(tick)), (235, 235, 235) if tick else _DARK, 1)
        _text(page, f"{tick:g}", (left - 7, y_of(tick) + 4), 0.4, align="right")
    _vertical_text(page, "reprojection residual [px]", (x0 + 12, (top + bottom) // 2 + 90), 0.45)
    slot = (right - left) / max(len(observations), 1)
    for i, (obs, height) in enumerate(zip(observations, heights)):
        centre = left + slot * (i + 0.5)
        half = max(1, int(0.4 * slot))
        if obs.usable:
            cv2.rectangle(page, (int(centre) - half, y_of(height)), (int(centre) + half, bottom), _BLUE, -1)
        else:
            _vertical_text(page, "skipped", (centre, bottom - 3), 0.35, _GREY)
        if i in held:
            u, v = int(centre), y_of(held[i])
            cv2.fillConvexPoly(page, np.array([[u - 5, v - 4], [u + 5, v - 4], [u, v + 5]]), _PURPLE, cv2.LINE_AA)
        _vertical_text(page, str(obs.pose.pose_id), (centre, bottom + 6 + cv2.getTextSize(str(obs.pose.pose_id), _FONT, 0.35, 1)[0][0]), 0.35)
    cv2.line(page, (left, y_of(result.mre_px)), (right, y_of(result.mre_px)), _ORANGE, 1, cv2.LINE_AA)
    for start in range(left, right, 12):  # RMSE: dashed
        cv2.line(page, (start, y_of(result.rmse_px)), (min(start + 7, right), y_of(result.rmse_px)), _RED, 1, cv2.LINE_AA)
    cv2.rectangle(page, (left, top), (right, bottom), _DARK, 1)
    legend = [("residual", _BLUE), ("held out (leave-one-out)", _PURPLE), (f"MRE {result.mre_px:.2f} px", _ORANGE), (f"RMSE {result.rmse_px:.2f} px", _RED)]
    for k, (label, colour) in enumerate(legend):
        y = top + 16 + 18 * k
        cv2.rectangle(page, (right - 215, y - 8), (right - 200, y + 2), colour, -1)
        _text(page, label, (right - 192, y + 2), 0.42)


def _centre_map(page: np.ndarray, result, box: tuple[int, int, int, int]) -> None:
    """Where the boards were in the image (used: blue dots, skipped: red crosses) and arrows where to add poses."""
    x0, y0, x1, y1 = box
    observations, camera = result.observations, result.camera
    advice = result.extra.get("observability", {})
    where = advice.get("add_poses", "")
    _text(page, "board centres in the image" + (f": add poses {where}" if where else ""), ((x0 + x1) // 2, y0 + 18), 0.5, align="centre")
    notes = _wrap(advice.get("advice", ""), x1 - x0 - 20, 0.4)[:4]
    area_w, area_h = x1 - x0 - 40, y1 - y0 - 60 - 16 * len(notes)
    scale = min(area_w / max(camera.width_px, 1), area_h / max(camera.height_px, 1))
    left = x0 + 20 + (area_w - scale * camera.width_px) / 2
    top = y0 + 36

    def at(uv) -> tuple[int, int]:
        return int(round(left + scale * uv[0])), int(round(top + scale * uv[1]))

    cv2.rectangle(page, at((0, 0)), at((camera.width_px, camera.height_px)), (77, 77, 77), 1)
    centres = np.array([o.chessboard.center_px for o in observations if o.chessboard is not None]).reshape(-1, 2)
    for obs in observations:
        if obs.chessboard is None:
            continue
        u, v = at(obs.chessboard.center_px)
        if obs.usable:
            cv2.circle(page, (u, v), 5, _BLUE, -1, cv2.LINE_AA)
        else:
            cv2.drawMarker(page, (u, v), _RED, cv2.MARKER_TILTED_CROSS, 11, 2, cv2.LINE_AA)
        _text(page, str(obs.pose.pose_id), (u + 5, v - 5), 0.33)
    if len(centres) and where in ("further left and right", "higher and lower"):
        axis = 0 if where == "further left and right" else 1
        low, high = centres[:, axis].min(), centres[:, axis].max()
        middle = centres[:, 1 - axis].mean()
        limit = camera.width_px if axis == 0 else camera.height_px
        for edge, end in ((low, max(low - 0.15 * limit, 0)), (high, min(high + 0.15 * limit, limit))):
            start_uv, end_uv = ((edge, middle), (end, middle)) if axis == 0 else ((middle, edge), (middle, end))
            cv2.arrowedLine(page, at(start_uv), at(end_uv), _GREEN, 3, cv2.LINE_AA, tipLength=0.25)
    for k, line in enumerate(notes):
        _text(page, line, (x0 + 20, int(top + scale * camera.height_px) + 22 + 16 * k), 0.4)
    _text(page, "o pose used", (x1 - 150, y0 + 48), 0.42, _BLUE)
    _text(page, "x pose skipped", (x1 - 150, y0 + 66), 0.42, _RED)


def calibration_report_png(result) -> bytes:
    """PNG bytes: per pose its residual and held-out residual, where the poses were in the image and where
    to add some, and every pose's board enlarged with its corners (green), detected centre (green +) and
    the reflector projected with the estimate (red x), or why it was skipped.

    ``result`` is a :class:`caal.calibration.result.CalibrationResult`.
    """
    observations = result.observations
    loo = result.extra.get("leave_one_out_px", {})
    rows = max(1, int(np.ceil(len(observations) / CELLS_PER_ROW)))
    mosaic = np.full((rows * CELL_PX[1], CELLS_PER_ROW * CELL_PX[0], 3), 25, np.uint8)
    for k, obs in enumerate(observations):
        r, c = divmod(k, CELLS_PER_ROW)
        mosaic[r * CELL_PX[1] : (r + 1) * CELL_PX[1], c * CELL_PX[0] : (c + 1) * CELL_PX[0]] = pose_cell(obs, result, loo)
        mosaic[r * CELL_PX[1] : (r + 1) * CELL_PX[1], c * CELL_PX[0]] = 0  # grid lines
        mosaic[r * CELL_PX[1], c * CELL_PX[0] : (c + 1) * CELL_PX[0]] = 0
    page = np.full((_TOP_PX + 40 + mosaic.shape[0] + 10, PAGE_WIDTH_PX, 3), 255, np.uint8)
    split = int(PAGE_WIDTH_PX * 0.6)
    _residual_chart(page, result, loo, (0, 0, split, _TOP_PX))
    _centre_map(page, result, (split, 0, PAGE_WIDTH_PX, _TOP_PX))
    _text(page, "every pose: corners and detected centre (green), the reflector projected with the estimate (red x); "
          "residual, and held out when the pose is left out of the fit", (PAGE_WIDTH_PX // 2, _TOP_PX + 26), 0.48, align="centre")
    left = (PAGE_WIDTH_PX - mosaic.shape[1]) // 2
    page[_TOP_PX + 40 : _TOP_PX + 40 + mosaic.shape[0], left : left + mosaic.shape[1]] = mosaic[..., ::-1]
    ok, data = cv2.imencode(".png", page, [cv2.IMWRITE_PNG_COMPRESSION, 3])
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return data.tobytes()
