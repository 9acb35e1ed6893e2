"""Overlap of 3D boxes in KITTI's camera-frame form (h w l, bottom centre x y z, rotation_y) and average
precision over frames, computed the way the View-of-Delft devkit's evaluation (KITTI's, with its own filters:
``vod/evaluation/kitti_official_evaluate.py``) computes it: the same matching, score thresholds and 11-point
average, checked against it on the same files (``benchmarks/boxes.py``).

Boxes are (K, 7) arrays ``x, y, z, h, w, l, rotation_y`` (camera frame, y down, ``x y z`` the bottom centre).
The bird's-eye view is the x-z plane; the 3D overlap adds the height interval ``[y - h, y]``.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


def _bev_rects(boxes: np.ndarray) -> list:
    """OpenCV rotated rectangles ((x, z), (l, w), degrees) of (K, 7) boxes."""
    return [((float(b[0]), float(b[2])), (float(b[5]), float(b[4])), float(-np.degrees(b[6]))) for b in boxes]


def bev_intersection(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(A, B) areas (m^2) where the boxes' footprints overlap."""
    out = np.zeros((len(a), len(b)))
    rects_a, rects_b = _bev_rects(a), _bev_rects(b)
    # only pairs whose circumscribed circles meet can overlap
    radius_a, radius_b = np.hypot(a[:, 4], a[:, 5]) / 2, np.hypot(b[:, 4], b[:, 5]) / 2
    near = np.hypot(a[:, None, 0] - b[None, :, 0], a[:, None, 2] - b[None, :, 2]) < radius_a[:, None] + radius_b[None, :]
    for i, j in zip(*np.nonzero(near)):
        kind, polygon = cv2.rotatedRectangleIntersection(rects_a[i], rects_b[j])
        if kind != cv2.INTERSECT_NONE and polygon is not None and len(polygon) >= 3:
            out[i, j] = cv2.contourArea(cv2.convexHull(polygon.astype(np.float32)))
    return out


def box_iou(a: np.ndarray, b: np.ndarray, kind: str = "bev") -> np.ndarray:
    """(A, B) IoU of (A, 7) and (B, 7) boxes in the bird's-eye view (``kind`` "bev") or in 3D ("3d")."""
    a, b = np.asarray(a, dtype=float).reshape(-1, 7), np.asarray(b, dtype=float).reshape(-1, 7)
    if not len(a) or not len(b):
        return np.zeros((len(a), len(b)))
    inter = bev_intersection(a, b)
    area_a, area_b = a[:, 4] * a[:, 5], b[:, 4] * b[:, 5]
    if kind == "bev":
        union = area_a[:, None] + area_b[None, :] - inter
        return np.clip(np.where(union > 0, inter / np.maximum(union, 1e-12), 0.0), 0.0, 1.0)
    top = np.maximum(a[:, None, 1] - a[:, None, 3], b[None, :, 1] - b[None, :, 3])
    bottom = np.minimum(a[:, None, 1], b[None, :, 1])
    inter = inter * np.maximum(bottom - top, 0.0)
    volume_a, volume_b = area_a * a[:, 3], area_b * b[:, 3]
    union = volume_a[:, None] + volume_b[None, :] - inter
    return np.clip(np.where(union > 0, inter / np.maximum(union, 1e-12), 0.0), 0.0, 1.0)


@dataclass
class FrameBoxes:
    """One frame's boxes for average precision: ``boxes`` (K, 7) camera-frame KITTI arrays (module docstring),
    ``types`` (K,) type names, ``bbox`` (K, 4) 2D boxes px, ``truncated`` (K,), ``occluded`` (K,), ``score`` (K,)."""

    boxes: np.ndarray
    types: list
    bbox: np.ndarray
    truncated: np.ndarray
    occluded: np.ndarray
    score: np.ndarray

    @classmethod
    def from_rows(cls, rows: list[dict]) -> "FrameBoxes":
        """From :func:`caal.io.kitti.read_kitti_rows` rows."""
        return cls(np.array([[*r["location"], *r["dimensions"], r["rotation_y"]] for r in rows], dtype=float).reshape(-1, 7),
                   [r["type"] for r in rows], np.array([r["bbox"] for r in rows], dtype=float).reshape(-1, 4),
                   np.array([r["truncated"] for r in rows], dtype=float), np.array([r["occluded"] for r in rows], dtype=float),
                   np.array([r["score"] for r in rows], dtype=float))


@dataclass(frozen=True)
class Filter:
    """Which boxes count, as the View-of-Delft evaluation decides: a true box is ignored (neither missed nor
    matched) when its 2D box is at most ``min_height_px`` tall or it is more occluded than ``max_occlusion``;
    a detection lower than ``min_height_px`` is ignored. With ``corridor`` (camera frame: x from, x to, z up to,
    m) a box whose bottom centre lies outside is ignored too: the driving corridor (-4, 4, 25)."""

    min_height_px: float = 40.0
    max_occlusion: float = 4.0
    corridor: tuple | None = None


#: the driving corridor of the View-of-Delft evaluation: |x| <= 4 m, z <= 25 m in the camera frame
CORRIDOR = (-4.0, 4.0, 25.0)
#: per evaluated class, the type names neither counted nor missed beside it
SIMILAR = {"car": ("van",), "pedestrian": ("person_sitting",), "cyclist": ()}


def _flags(frame: FrameBoxes, name: str, kind: str, flt: Filter) -> np.ndarray:
    """Per box of ``kind`` "truth" or "detection": 0 counts, 1 ignored (a similar class, filtered out), -1 another class."""
    names = [t.lower() for t in frame.types]
    height = frame.bbox[:, 3] - frame.bbox[:, 1]
    outside = np.zeros(len(names), dtype=bool)
    if flt.corridor is not None:
        x, z = frame.boxes[:, 0], frame.boxes[:, 2]
        outside = (x < flt.corridor[0]) | (x > flt.corridor[1]) | (z > flt.corridor[2])
    flags = np.full(len(names), -1, dtype=np.int64)
    for k, n in enumerate(names):
        if kind == "truth":
            ignore = frame.occluded[k] > flt.max_occlusion or height[k] <= flt.min_height_px or outside[k]
            if n == name and not ignore:
                flags[k] = 0
            elif n in SIMILAR.get(name, ()) or n == name:
                flags[k] = 1
        elif abs(height[k]) < flt.min_height_px or outside[k]:
            flags[k] = 1  # whatever its class (so the evaluation does)
        elif n == name:
            flags[k] = 0
    return flags


_NO_DETECTION = -1e7


def _match(overlaps: np.ndarray, gt_flags: np.ndarray, dt_flags: np.ndarray, scores: np.ndarray, iou_threshold: float,
           min_score: float | None) -> tuple[int, int, int, list]:
    """One frame's true positives, false positives, misses and the true positives' scores, KITTI's way: each
    counted or ignored true box takes the detection above ``iou_threshold`` with the highest score (``min_score``
    None: the pass that finds the score thresholds) or, scoring at ``min_score``, the counted one it overlaps
    most (an ignored one only if no counted one does); a match on an ignored box or by an ignored detection
    is neither. ``overlaps`` (D, G)."""
    assigned = np.zeros(len(dt_flags), dtype=bool)
    below = np.zeros(len(dt_flags), dtype=bool) if min_score is None else scores < min_score
    tp = fn = 0
    tp_scores = []
    for i in range(len(gt_flags)):
        if gt_flags[i] == -1:
            continue
        chosen, valid, most, on_ignored = -1, _NO_DETECTION, 0.0, False
        for j in range(len(dt_flags)):
            if dt_flags[j] == -1 or assigned[j] or below[j]:
                continue
            overlap = overlaps[j, i]
            if overlap <= iou_threshold:
                continue
            if min_score is None:
                if scores[j] > valid:
                    chosen, valid = j, scores[j]
            elif (overlap > most or on_ignored) and dt_flags[j] == 0:
                chosen, valid, most, on_ignored = j, 1.0, overlap, False
            elif valid == _NO_DETECTION and dt_flags[j] == 1:
                chosen, valid, on_ignored = j, 1.0, True
        if valid == _NO_DETECTION:
            fn += int(gt_flags[i] == 0)
        elif gt_flags[i] == 1 or dt_flags[chosen] == 1:
            assigned[chosen] = True
        else:
            tp += 1
            tp_scores.append(scores[chosen])
            assigned[chosen] = True
    fp = int(np.sum(~assigned & (dt_flags == 0) & ~below))
    return tp, fp, fn, tp_scores


def _score_thresholds(scores: list, counted: int, samples: int = 41) -> list:
    """The detection scores at which precision is sampled: one per 1/(samples - 1) of recall (KITTI's)."""
    scores = sorted(scores, reverse=True)
    thresholds, recall = [], 0.0
    for i, score in enumerate(scores):
        left = (i + 1) / counted
        right = (i + 2) / counted if i < len(scores) - 1 else left
        if right - recall < recall - left and i < len(scores) - 1:
            continue
        thresholds.append(score)
        recall += 1.0 / (samples - 1)
    return thresholds


def average_precision(truth: list[FrameBoxes], detections: list[FrameBoxes], name: str, iou_threshold: float, kind: str = "bev",
                      flt: Filter = Filter(), recall_points: int = 11) -> tuple[float, int]:
    """AP (%) of class ``name`` (case-insensitive) over frames (``truth[k]`` and ``detections[k]`` are frame k's),
    with overlaps in the bird's-eye view (``kind`` "bev") or 3D, above ``iou_threshold``; precision sampled at 41
    score thresholds, averaged over 11 recall points (every fourth, recall 0 among them: what the View-of-Delft
    evaluation returns) or 40 (``recall_points`` 40: all but recall 0). Returns the AP and the number of counted
    true boxes."""
    name = name.lower()
    frames = []
    counted = 0
    for gt, dt in zip(truth, detections):
        gt_flags, dt_flags = _flags(gt, name, "truth", flt), _flags(dt, name, "detection", flt)
        counted += int(np.sum(gt_flags == 0))
        frames.append((box_iou(dt.boxes, gt.boxes, kind), gt_flags, dt_flags, dt.score))
    scores = [s for f in frames for s in _match(*f, iou_threshold, None)[3]]
    thresholds = _score_thresholds(scores, counted) if counted else []
    precision = np.zeros(41)
    for k, threshold in enumerate(thresholds):
        tp = fp = 0
        for f in frames:
            a, b, _, _ = _match(*f, iou_threshold, threshold)
            tp, fp = tp + a, fp + b
        precision[k] = tp / (tp + fp) if tp + fp else 0.0
    precision = np.maximum.accumulate(precision[::-1])[::-1]
    if recall_points == 11:
        return float(precision[::4].sum() / 11 * 100), counted
    return float(precision[1:].sum() / 40 * 100), counted
