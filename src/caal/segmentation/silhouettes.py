"""Segmenter-like instance masks for real frames: GrabCut silhouettes seeded by the projected 3D boxes,
and perturbations that make them err the way segmentation networks do.

A box hull (:mod:`caal.segmentation.box_masks`) is far looser than a network's silhouette: it includes
the box's empty corners, the road under a car and the sky over it. :func:`grabcut_silhouettes` cuts each
object out of the real image instead — outside the hull is background, the hull is probable foreground,
its core foreground; crops are cut at reduced size, at most 240 px a side, then scaled back — so that a
labeling method is developed against masks closer to the ones it will meet.
:func:`perturb_silhouettes` then moves edges in or out, shifts masks, merges touching neighbours, drops
instances, adds false ones and jitters scores, with all randomness from ``rng``.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from caal.geometry import transform_points
from caal.io.masks import encode_masks_json
from caal.model import LabelingFrame
from caal.segmentation.box_masks import MIN_CORNER_DEPTH_M

#: fraction of the hull (about its centroid) seeded as certain foreground
_CORE_SCALE = 0.3
#: GrabCut iterations
_ITERATIONS = 4
#: crops are cut at most this large (longer side, px)
_MAX_CUT_SIDE_PX = 240
#: crop margin around the hull, as a fraction of its size (GrabCut needs background to model)
_CROP_MARGIN = 0.35


def _hull(frame: LabelingFrame, box) -> np.ndarray | None:
    """(K, 2) float pixel hull of a box's projected corners, or None when a corner is behind the camera."""
    corners_cam = transform_points(frame.rig.T_cam_radar, box.corners())
    if np.any(corners_cam[:, 2] < MIN_CORNER_DEPTH_M):
        return None
    return cv2.convexHull(frame.rig.camera.project(corners_cam).astype(np.float32)).reshape(-1, 2)


def _cut(image_bgr: np.ndarray, hull: np.ndarray, rng_seed: int) -> tuple[np.ndarray, tuple[int, int, int, int]] | None:
    """GrabCut one object: (h, w) bool foreground of the crop and the crop (x0, y0, x1, y1); None if off-image."""
    height, width = image_bgr.shape[:2]
    low, high = hull.min(axis=0), hull.max(axis=0)
    pad = _CROP_MARGIN * (high - low) + 8
    x0, y0 = np.maximum(np.floor(low - pad), 0).astype(int)
    x1, y1 = np.minimum(np.ceil(high + pad), [width, height]).astype(int)
    if x1 - x0 < 4 or y1 - y0 < 4:
        return None
    crop = np.ascontiguousarray(image_bgr[y0:y1, x0:x1])
    local = np.round((hull - [x0, y0]) * 4).astype(np.int32)
    inside = np.zeros(crop.shape[:2], np.uint8)
    cv2.fillConvexPoly(inside, local, 1, lineType=cv2.LINE_8, shift=2)
    if inside.sum() < 16:
        return None
    centre = local.mean(axis=0)
    core = np.zeros_like(inside)
    cv2.fillConvexPoly(core, np.round(centre + _CORE_SCALE * (local - centre)).astype(np.int32), 1, lineType=cv2.LINE_8, shift=2)
    seeds = np.where(inside > 0, cv2.GC_PR_FGD, cv2.GC_BGD).astype(np.uint8)
    seeds[core > 0] = cv2.GC_FGD
    cv2.setRNGSeed(rng_seed)
    background, foreground = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    # GrabCut's cost grows with the pixels: cut large crops at reduced size, then scale the labels back up
    scale = min(1.0, _MAX_CUT_SIDE_PX / max(crop.shape[:2]))
    small_crop = crop if scale == 1.0 else cv2.resize(crop, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    small_seeds = seeds if scale == 1.0 else cv2.resize(seeds, (small_crop.shape[1], small_crop.shape[0]), interpolation=cv2.INTER_NEAREST)
    try:
        cv2.grabCut(small_crop, small_seeds, None, background, foreground, _ITERATIONS, cv2.GC_INIT_WITH_MASK)
    except cv2.error:
        return None
    foreground_px = ((small_seeds == cv2.GC_FGD) | (small_seeds == cv2.GC_PR_FGD)).astype(np.uint8)
    if scale != 1.0:
        foreground_px = cv2.resize(foreground_px, (crop.shape[1], crop.shape[0]), interpolation=cv2.INTER_NEAREST)
    cut = (foreground_px > 0) & (inside > 0)
    # keep the component that holds the core (GrabCut leaves specks of look-alike background)
    count, components = cv2.connectedComponents(cut.astype(np.uint8), connectivity=8)
    if count > 2:
        held = np.bincount(components[(core > 0) & cut], minlength=count)
        held[0] = 0
        if held.max() > 0:
            cut = components == int(np.argmax(held))
    return cut, (x0, y0, x1, y1)


def silhouette_id_map(frame: LabelingFrame, image_bgr: np.ndarray | None = None, seed: int = 0) -> np.ndarray:
    """(H, W) int32 map of GrabCut silhouettes, value = box index + 1, far boxes first (near ones occlude)."""
    image_bgr = frame.image.bgr() if image_bgr is None else image_bgr
    height, width = image_bgr.shape[:2]
    id_map = np.zeros((height, width), np.int32)
    for k in sorted(range(len(frame.boxes)), key=lambda k: -np.linalg.norm(frame.boxes[k].center_m)):
        hull = _hull(frame, frame.boxes[k])
        if hull is None:
            continue
        result = _cut(image_bgr, hull, seed + k)
        if result is None:
            continue
        cut, (x0, y0, x1, y1) = result
        id_map[y0:y1, x0:x1][cut] = k + 1
    return id_map


def id_map_entries(id_map: np.ndarray, labels: dict[int, str], scores: dict[int, float] | None = None, min_area_px: int = 30) -> list[dict]:
    """Masks JSON entries of an id map (``labels``/``scores`` by id); instances under ``min_area_px`` dropped."""
    masks, ids, names, values = [], [], [], []
    for instance_id in sorted(labels):
        mask = (id_map == instance_id).astype(np.uint8)
        if mask.sum() >= min_area_px:
            masks.append(mask)
            ids.append(int(instance_id))
            names.append(labels[instance_id])
            values.append(1.0 if scores is None else float(scores[instance_id]))
    return encode_masks_json(masks, ids, names, values)


def grabcut_silhouettes(frame: LabelingFrame, image_bgr: np.ndarray | None = None, seed: int = 0, min_area_px: int = 30) -> list[dict]:
    """Masks JSON entries (DESIGN.md) of the frame's GrabCut silhouettes; ``id`` = box index + 1, score 1."""
    id_map = silhouette_id_map(frame, image_bgr, seed)
    return id_map_entries(id_map, {k + 1: box.label for k, box in enumerate(frame.boxes)}, None, min_area_px)


@dataclass(frozen=True)
class SegmenterErrors:
    """How strongly :func:`perturb_silhouettes` errs (the defaults are a guess at a decent COCO instance
    segmenter's errors on road scenes, not measured against one).

    Attributes
    ----------
    edge_px_sigma : edge moved in (negative) or out by about this many pixels, per instance, scaled by its size
    shift_fraction_sigma : whole mask shifted by this fraction of its width/height
    merge_probability : touching same-class neighbours merged into one instance
    miss_probability : an instance dropped (small ones more often)
    false_per_frame : expected false instances per frame (blobs on background)
    score_range : scores drawn uniformly in this range; false instances score in its lower half
    """

    edge_px_sigma: float = 3.0
    shift_fraction_sigma: float = 0.04
    merge_probability: float = 0.3
    miss_probability: float = 0.08
    false_per_frame: float = 0.4
    score_range: tuple[float, float] = (0.5, 1.0)


def perturb_silhouettes(id_map: np.ndarray, labels: dict[int, str], rng: np.random.Generator, errors: SegmenterErrors = SegmenterErrors(),
                        min_area_px: int = 30) -> list[dict]:
    """Masks JSON entries of ``id_map`` (values = instance ids, ``labels`` by id) after segmenter-like errors.

    Each instance's edge moves by ``N(0, edge_px_sigma)`` px (times its size over 100 px, at least 1), the mask
    shifts by ``N(0, shift_fraction_sigma)`` of its extent, touching same-class pairs merge with
    ``merge_probability`` (the lower id survives), instances vanish with ``miss_probability`` (doubled under
    1000 px), ``Poisson(false_per_frame)`` elliptical false instances appear, and every score is random.
    """
    height, width = id_map.shape
    present = [i for i in sorted(labels) if np.any(id_map == i)]
    out = np.zeros_like(id_map)
    areas = {i: int(np.sum(id_map == i)) for i in present}
    # large (usually near) instances first; the others only take the pixels still free (occlusion)
    for instance_id in sorted(present, key=lambda i: -areas[i]):
        mask = (id_map == instance_id).astype(np.uint8)
        miss = errors.miss_probability * (2.0 if areas[instance_id] < 1000 else 1.0)
        if rng.random() < miss:
            continue
        ys, xs = np.nonzero(mask)
        extent = np.array([xs.max() - xs.min() + 1, ys.max() - ys.min() + 1], float)
        edge = rng.normal(0.0, errors.edge_px_sigma) * max(1.0, extent.min() / 100.0)
        radius = int(round(abs(edge)))
        if radius:
            kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
            mask = cv2.dilate(mask, kernel) if edge > 0 else cv2.erode(mask, kernel)
        shift = rng.normal(0.0, errors.shift_fraction_sigma, 2) * extent
        mask = cv2.warpAffine(mask, np.float32([[1, 0, shift[0]], [0, 1, shift[1]]]), (width, height), flags=cv2.INTER_NEAREST)
        out[(mask > 0) & (out == 0)] = instance_id
    kept = [i for i in present if np.any(out == i)]
    # merges: two same-class instances whose (dilated) masks touch become one
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (7, 7))
    for a_index, a in enumerate(kept):
        for b in kept[a_index + 1:]:
            if labels[a] != labels[b] or not np.any(out == a) or not np.any(out == b):
                continue
            touching = np.any(cv2.dilate((out == a).astype(np.uint8), kernel) & (out == b))
            if touching and rng.random() < errors.merge_probability:
                out[out == b] = a
    result_labels = {i: labels[i] for i in kept if np.any(out == i)}
    low, high = errors.score_range
    scores = {i: float(rng.uniform(low, high)) for i in result_labels}
    next_id = max(labels, default=0) + 1
    names = sorted(set(labels.values())) or ["car"]
    for _ in range(rng.poisson(errors.false_per_frame)):
        axes = (int(rng.integers(10, max(11, width // 20))), int(rng.integers(10, max(11, height // 10))))
        centre = (int(rng.integers(0, width)), int(rng.integers(height // 3, height)))
        blob = np.zeros_like(out, np.uint8)
        cv2.ellipse(blob, centre, axes, 0.0, 0.0, 360.0, 1, -1)
        free = (blob > 0) & (out == 0)
        if free.sum() >= min_area_px:
            out[free] = next_id
            result_labels[next_id] = str(rng.choice(names))
            scores[next_id] = float(rng.uniform(low, (low + high) / 2))
            next_id += 1
    return id_map_entries(out, result_labels, scores, min_area_px)
