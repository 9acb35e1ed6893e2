"""Instance masks from 3D boxes (for real data sets that ship no masks, and for the simulators).

Each box's 8 corners are projected and filled as a convex hull, far boxes first so that nearer boxes
paint over (occlusion). The hull of a box is larger than the object's true silhouette (it includes the
box's empty corners), so these masks are optimistic about recall and let more background into each
mask than a good segmentation network would.
"""

from __future__ import annotations

from typing import Callable

import cv2
import numpy as np

from caal.geometry import transform_points
from caal.io.masks import encode_masks_json
from caal.model import LabelingFrame

#: boxes with a corner nearer the camera plane than this have no meaningful silhouette, m
MIN_CORNER_DEPTH_M = 0.3


def paint_box_hulls(
    boxes: list,
    values: list[int],
    T_cam_radar: np.ndarray,
    project: Callable[[np.ndarray], np.ndarray],
    image_size: tuple[int, int],
    min_depth_m: float = MIN_CORNER_DEPTH_M,
) -> np.ndarray:
    """(H, W) int32 map: each box's projected hull filled with its value, far to near; 0 elsewhere.

    ``boxes`` are :class:`~caal.io.boxes.Box3D` in the radar frame, ``project`` maps camera-frame points
    (N, 3) to pixels (N, 2), ``image_size`` is (width, height).
    """
    width, height = image_size
    id_map = np.zeros((height, width), np.int32)
    for k in sorted(range(len(boxes)), key=lambda k: -np.linalg.norm(boxes[k].center_m)):
        corners_cam = transform_points(T_cam_radar, boxes[k].corners())
        if np.any(corners_cam[:, 2] < min_depth_m):
            continue
        hull = cv2.convexHull(np.round(project(corners_cam) * 4).astype(np.int32))
        cv2.fillConvexPoly(id_map, hull, int(values[k]), lineType=cv2.LINE_8, shift=2)
    return id_map


def box_masks(frame: LabelingFrame, image_size: tuple[int, int] | None = None, min_area_px: int = 30) -> list[dict]:
    """Masks JSON entries (DESIGN.md) for the frame's boxes; instance ``id`` = box index + 1, score 1."""
    size = image_size or frame.image_size
    id_map = paint_box_hulls(frame.boxes, list(range(1, len(frame.boxes) + 1)), frame.rig.T_cam_radar, frame.rig.camera.project, size)
    masks, ids, labels = [], [], []
    for k, box in enumerate(frame.boxes):
        mask = (id_map == k + 1).astype(np.uint8)
        if mask.sum() >= min_area_px:
            masks.append(mask)
            ids.append(k + 1)
            labels.append(box.label)
    return encode_masks_json(masks, ids, labels, [1.0] * len(ids))
