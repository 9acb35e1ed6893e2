"""Instance masks from a frame's 3D ground-truth boxes (for real data sets that ship no masks).

Each box's 8 corners are projected with the frame's calibration and filled as a convex hull, far boxes
first so that nearer boxes paint over (occlusion). The hull of a box is larger than the object's true
silhouette (it includes the box's empty corners), so these masks are optimistic about recall and let
more background into each mask than a good segmentation network would.
"""

from __future__ import annotations

import cv2
import numpy as np

from caal.geometry import project_points, transform_points
from caal.io.datasets import RadarFrame
from caal.io.masks import encode_masks_json


def box_masks(frame: RadarFrame, image_size: tuple[int, int] | None = None, min_area_px: int = 30) -> list[dict]:
    """Masks JSON entries (DESIGN.md) for the frame's boxes; instance ``id`` = box index + 1, score 1."""
    width, height = image_size or frame.image_size
    id_map = np.zeros((height, width), np.int32)
    order = sorted(range(len(frame.boxes)), key=lambda k: -np.linalg.norm(frame.boxes[k].center_m))
    for k in order:
        corners_cam = transform_points(frame.T_cam_radar, frame.boxes[k].corners())
        if np.any(corners_cam[:, 2] < 0.3):
            continue  # behind or straddling the camera: no meaningful silhouette
        pixels = project_points(corners_cam, frame.camera_matrix, frame.dist_coeffs)
        hull = cv2.convexHull(np.round(pixels * 4).astype(np.int32))
        cv2.fillConvexPoly(id_map, hull, k + 1, lineType=cv2.LINE_8, shift=2)
    masks, ids, labels = [], [], []
    for k, box in enumerate(frame.boxes):
        mask = (id_map == k + 1).astype(np.uint8)
        if mask.sum() >= min_area_px:
            masks.append(mask)
            ids.append(k + 1)
            labels.append(box.label)
    return encode_masks_json(masks, ids, labels, [1.0] * len(ids))
