"""The report every ``caal label`` run writes beside its labels: ``report.md`` and ``report.png``.

``report.md``: the run (frames labeled, resumed, skipped and why), points per class and stage, points per
instance. ``report.png``: a grid of overlays, a few frames spread over the run, each showing the masks and
the radar points coloured by instance (points the method doubts, confidence < 0.5, ringed).

The statistics are built from the per-frame sidecars (:func:`caal.io.labels.sidecar`), so frames a resumed
run did not redo count as well (their sidecars are read back).
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass, field

import cv2
import numpy as np

from caal.errors import CaalError
from caal.labeling.classes import ClassMap

#: points per instance: histogram bin edges (the last bin is open)
INSTANCE_SIZE_EDGES = (0, 1, 2, 5, 10, 20, 50)
#: frames drawn in report.png, and the width of each panel (px)
OVERLAY_FRAMES, PANEL_WIDTH_PX = 12, 640


@dataclass
class LabelingStatistics:
    """Counts over the frames of a labeling run (mergeable: each worker keeps its own)."""

    frames: int = 0
    points: int = 0
    in_view: int = 0
    labeled: int = 0
    removed: int = 0
    #: points in the image with confidence >= 0.9 and < 0.5 (methods with a confidence)
    confident: int = 0
    doubtful: int = 0
    with_confidence: int = 0
    #: class -> [points kept from the masks (coarse), points added (completion), instances]
    per_class: dict[str, list[int]] = field(default_factory=dict)
    #: instances per bin of INSTANCE_SIZE_EDGES
    instance_sizes: list[int] = field(default_factory=lambda: [0] * len(INSTANCE_SIZE_EDGES))

    def add(self, sidecar: dict, class_names: dict[str, str]) -> None:
        """Count one frame from its sidecar; ``class_names`` maps a mask label to its class (filled as met)."""
        self.frames += 1
        self.points += int(sidecar["num_points"])
        self.in_view += int(sidecar["points_in_image"])
        self.labeled += int(sidecar["points_labeled"])
        self.removed += int(sidecar["points_removed_by_filter"])
        if "points_confident" in sidecar:
            self.with_confidence += int(sidecar["points_in_image"])
            self.confident += int(sidecar["points_confident"])
            self.doubtful += int(sidecar["points_doubtful"])
        for instance in sidecar["instances"]:
            name = class_names[instance["label"]]
            row = self.per_class.setdefault(name, [0, 0, 0])
            row[0] += int(instance["points_coarse"])
            row[1] += int(instance["points_completed"])
            row[2] += 1
            self.instance_sizes[bisect.bisect_right(INSTANCE_SIZE_EDGES, int(instance["points"])) - 1] += 1

    def merge(self, other: LabelingStatistics) -> None:
        for name in ("frames", "points", "in_view", "labeled", "removed", "confident", "doubtful", "with_confidence"):
            setattr(self, name, getattr(self, name) + getattr(other, name))
        for name, row in other.per_class.items():
            mine = self.per_class.setdefault(name, [0, 0, 0])
            for k in range(3):
                mine[k] += row[k]
        self.instance_sizes = [a + b for a, b in zip(self.instance_sizes, other.instance_sizes)]


@dataclass
class WrittenLabels:
    """A frame's labels as read back from its files, for drawing: ``instance_index`` (N,) into the masks
    (-1 unlabeled), ``confidence`` (N,) or None."""

    instance_index: np.ndarray
    confidence: np.ndarray | None = None

    @classmethod
    def of(cls, instance_id: np.ndarray, masks, confidence: np.ndarray | None = None) -> WrittenLabels:
        """From the instance ids of a .label file (0 = none) and the frame's masks (without masks: the ids ranked)."""
        index = np.full(len(instance_id), -1, dtype=np.int64)
        if not len(masks):  # no masks to point into: number the written instances among themselves
            present = instance_id > 0
            index[present] = np.unique(instance_id[present], return_inverse=True)[1]
        else:
            order = np.argsort(masks.ids)
            position = np.minimum(np.searchsorted(masks.ids[order], instance_id), len(order) - 1)
            found = (instance_id > 0) & (masks.ids[order][position] == instance_id)
            index[found] = order[position[found]]
        return cls(index, confidence)


class ClassNames(dict):
    """Mask label -> class name under a class map, looked up once per label."""

    def __init__(self, class_map: ClassMap):
        super().__init__()
        self._names = class_map.names_by_id()
        self._map = class_map

    def __missing__(self, label: str) -> str:
        name = self._names.get(int(self._map.class_ids([label])[0]), "unlabeled")
        self[label] = name
        return name


def _percent(part: int, whole: int) -> str:
    return f"{100 * part / whole:.1f} %" if whole else "-"


def report_markdown(stats: LabelingStatistics, run: dict, failed: dict[str, str], max_failures: int = 50) -> str:
    """``report.md``: ``run`` holds method, preset, source, masks, seconds, done, resumed, total."""
    lines = [f"# Labeling report: {run['method']}{', preset ' + run['preset'] if run.get('preset') else ''}", ""]
    lines += [f"- source: `{run['source']}`", f"- masks: `{run['masks']}`",
              f"- frames: {run['total']} in the source; {run['done']} labeled in this run ({run['seconds']:.1f} s), "
              f"{run['resumed']} kept from an earlier run, {len(failed)} skipped",
              f"- points: {stats.points} in {stats.frames} frames; {stats.in_view} in the image ({_percent(stats.in_view, stats.points)}); "
              f"{stats.labeled} labeled ({_percent(stats.labeled, stats.in_view)} of those in the image)"]
    if stats.removed:
        lines.append(f"- removed by the outlier filter: {stats.removed} points")
    if stats.with_confidence:
        lines.append(f"- confidence (points in the image): {_percent(stats.confident, stats.with_confidence)} at 0.9 or more, "
                     f"{_percent(stats.doubtful, stats.with_confidence)} below 0.5 (ringed in report.png)")
    lines += ["", "## Points per class and stage", "", "| class | instances | points from the masks | points added (completion; robust: growth) | points per instance |",
              "|---|---|---|---|---|"]
    for name, (coarse, completed, instances) in sorted(stats.per_class.items(), key=lambda item: -item[1][0] - item[1][1]):
        lines.append(f"| {name} | {instances} | {coarse} | {completed} | {(coarse + completed) / max(instances, 1):.1f} |")
    edges = list(INSTANCE_SIZE_EDGES)
    titles = [f"{a}" if b - a == 1 else f"{a}-{b - 1}" for a, b in zip(edges[:-1], edges[1:])] + [f"{edges[-1]}+"]
    total = sum(stats.instance_sizes)
    lines += ["", "## Points per instance", "", "| points | instances | share |", "|---|---|---|"]
    lines += [f"| {title} | {n} | {_percent(n, total)} |" for title, n in zip(titles, stats.instance_sizes)]
    if failed:
        lines += ["", f"## Frames skipped ({len(failed)})", ""]
        lines += [f"- `{frame_id}`: {reason}" for frame_id, reason in sorted(failed.items())[:max_failures]]
        if len(failed) > max_failures:
            lines.append(f"- ... and {len(failed) - max_failures} more")
    return "\n".join(lines) + "\n"


def palette_bgr(count: int) -> np.ndarray:
    """(count, 3) uint8 BGR colours, distinct for neighbouring instance indices."""
    hues = (np.arange(count) * 47) % 180
    hsv = np.stack([hues, np.full(count, 200), np.full(count, 255)], axis=1).astype(np.uint8)[None]
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)[0]


#: a box's twelve edges, as pairs of corner indices (:func:`caal.boxes.fit.box_corners`' order)
_BOX_EDGES = ((0, 1), (2, 3), (4, 5), (6, 7), (0, 2), (1, 3), (4, 6), (5, 7), (0, 4), (1, 5), (2, 6), (3, 7))


def overlay_bgr(frame, masks, labels, width_px: int = PANEL_WIDTH_PX, boxes_3d: list[dict] | None = None,
                truth_instance: np.ndarray | None = None) -> np.ndarray | None:
    """(h, width_px, 3) uint8: the frame's image (or a dark canvas), its masks tinted by instance, the radar
    points in the image coloured by instance (grey: unlabeled; a yellow ring: confidence < 0.5) and, given ``boxes_3d``
    (``boxes/<frame_id>.json``'s entries), the 3D boxes' edges in their instance's colour; given ``truth_instance``
    (N,) (0: background), a red ring round each point whose object/background status is wrong. None when the image's
    size is known from nothing (no masks, no image, a camera model without a size)."""
    from caal.labeling.association import project_to_image

    height, width = masks.size if len(masks) else (frame.image_size[1], frame.image_size[0]) if frame.image_size else (0, 0)
    if not width:
        height, width = frame.rig.camera.height_px, frame.rig.camera.width_px
    if not width or not height:
        return None
    scale = width_px / width
    size = (width_px, max(1, round(height * scale)))
    canvas = np.full((size[1], size[0], 3), 30, np.uint8)
    if frame.image is not None:
        try:
            canvas = cv2.resize(frame.image.bgr(), size, interpolation=cv2.INTER_AREA) // 2 + 20
        except Exception:  # a picture only: a frame whose image does not decode is drawn on the canvas
            pass
    index = labels.instance_index
    colours = palette_bgr(max(len(masks), int(index.max()) + 1 if len(index) else 0, 1))
    boxes = masks.bounding_boxes() if len(masks) else np.zeros((0, 4), int)
    for j in np.flatnonzero(boxes[:, 0] >= 0):
        # the panel's pixels inside the mask's box, looked up in the masks at full resolution (no full decode)
        u0, v0, u1, v1 = (np.array(boxes[j]) * scale).astype(int)
        rows, columns = np.mgrid[v0 : min(v1 + 1, size[1]), u0 : min(u1 + 1, size[0])]
        rows, columns = rows.ravel(), columns.ravel()
        full_u = np.minimum((columns / scale).astype(int), width - 1)
        full_v = np.minimum((rows / scale).astype(int), height - 1)
        hit = masks.lookup_pairs(np.full(len(rows), j), full_u, full_v)
        rows, columns = rows[hit], columns[hit]
        canvas[rows, columns] = (0.55 * canvas[rows, columns] + 0.45 * colours[j]).astype(np.uint8)
    pixels, _, valid = project_to_image(frame.scan.xyz_radar_m, frame.rig.T_cam_radar, frame.rig.camera, (width, height))
    at = np.round(pixels * scale).astype(int)
    for i in np.flatnonzero(valid):
        centre = (int(at[i, 0]), int(at[i, 1]))
        if index[i] >= 0:
            cv2.circle(canvas, centre, 3, tuple(int(c) for c in colours[index[i]]), -1, cv2.LINE_AA)
            cv2.circle(canvas, centre, 3, (255, 255, 255), 1, cv2.LINE_AA)
        else:
            cv2.circle(canvas, centre, 2, (170, 170, 170), -1)
        if labels.confidence is not None and labels.confidence[i] < 0.5:
            cv2.circle(canvas, centre, 6, (0, 230, 255), 1, cv2.LINE_AA)
        if truth_instance is not None and (index[i] >= 0) != (truth_instance[i] > 0):
            cv2.circle(canvas, centre, 8, (40, 40, 255), 2, cv2.LINE_AA)
    for box in boxes_3d or []:
        _draw_box(canvas, box, frame.rig, scale, colours, masks)
    labelled = int((valid & (index >= 0)).sum())
    wrong = "" if truth_instance is None else f", {int((valid & ((index >= 0) != (truth_instance > 0))).sum())} object/background wrong (red rings)"
    cv2.putText(canvas, f"{frame.frame_id}: {int(valid.sum())} in view, {labelled} labeled, {len(masks)} masks{wrong}", (6, 18),
                cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return canvas


def _draw_box(canvas: np.ndarray, box: dict, rig, scale: float, colours: np.ndarray, masks) -> None:
    """A 3D box's edges (those in front of the camera) on a panel ``scale`` times the image's size."""
    from caal.boxes.fit import box_corners
    from caal.geometry import transform_points

    corners = box_corners(np.asarray(box["centre_m"], dtype=float), np.asarray(box["size_m"], dtype=float), float(box["yaw_rad"]))
    corners_cam = transform_points(rig.T_cam_radar, corners)
    depth = corners_cam[:, 2]
    pixels = rig.camera.project(corners_cam) * scale
    found = np.flatnonzero(np.asarray(masks.ids) == box.get("instance_id")) if len(masks) else []
    colour = tuple(int(c) for c in colours[found[0]]) if len(found) else (255, 255, 255)
    for a, b in _BOX_EDGES:
        if depth[a] > 0.1 and depth[b] > 0.1:
            cv2.line(canvas, tuple(int(v) for v in np.round(pixels[a])), tuple(int(v) for v in np.round(pixels[b])), colour, 1, cv2.LINE_AA)


def overlay_grid_png(panels: list[np.ndarray], columns: int = 3) -> bytes:
    """PNG bytes of panels (same width) in a grid, ``columns`` wide."""
    height = max(p.shape[0] for p in panels)
    width = panels[0].shape[1]
    rows = -(-len(panels) // columns)
    grid = np.full((rows * height, min(columns, len(panels)) * width, 3), 255, np.uint8)
    for k, panel in enumerate(panels):
        r, c = divmod(k, columns)
        grid[r * height : r * height + panel.shape[0], c * width : (c + 1) * width] = panel
    ok, encoded = cv2.imencode(".png", grid)
    return encoded.tobytes()


def attach_images(source, frames: list) -> None:
    """Give frames of a stream source (a bag, a recording: their frames carry no image, labeling needs none) the
    image they were paired with, read in one pass; frames of data sets already have theirs."""
    missing = [frame for frame in frames if frame.image is None and frame.image_id.isdigit()]
    if not missing:
        return
    try:
        by_stamp = {int(image.stamp_ns if image.stamp_ns is not None else image.frame_id): image
                    for image in source.images([int(frame.image_id) for frame in missing])}
    except (CaalError, NotImplementedError, ValueError):
        return  # a picture only: without the image the overlay is drawn on a plain canvas
    for frame in missing:
        frame.image = by_stamp.get(int(frame.image_id))


def spread(items: list[str], count: int = OVERLAY_FRAMES) -> list[str]:
    """Up to ``count`` of ``items`` spread evenly over them (first and last included)."""
    if len(items) <= count:
        return list(items)
    return [items[int(round(k))] for k in np.linspace(0, len(items) - 1, count)]
