"""Box files: ``boxes/<frame_id>.txt`` (KITTI ``label_2`` lines, camera frame, as View-of-Delft writes them) and
``boxes/<frame_id>.json`` (the same boxes in the radar frame, with their sigmas and track ids).

KITTI line: ``type truncated occluded alpha left top right bottom h w l x y z rotation_y score`` — the 2D box is
the projected 3D box clipped to the image (px), ``x y z`` the bottom centre in the camera frame (m; camera y
points down), ``rotation_y`` the heading about the camera's y axis (0: along camera x), ``alpha`` the
observation angle ``rotation_y - atan2(x, z)``; ``occluded`` is 0 (not estimated), ``truncated`` 1.0 where
the mask touches the image border, else 0.0.
"""

from __future__ import annotations

import json

import numpy as np

from caal.geometry import project_points, transform_points, wrap_angle

#: caal class -> the type name View-of-Delft's evaluation counts (Car, Pedestrian, Cyclist) or lists
KITTI_TYPES = {"car": "Car", "van": "Van", "person_sitting": "Person_sitting", "pedestrian": "Pedestrian", "cyclist": "Cyclist", "truck": "truck", "bus": "vehicle_other",
               "motorcycle": "motor", "other": "vehicle_other"}


def kitti_type(class_name: str) -> str:
    return KITTI_TYPES.get(class_name, class_name)


def kitti_box_line(box, T_cam_radar: np.ndarray, camera_matrix: np.ndarray, dist_coeffs: np.ndarray, image_size: tuple[int, int]) -> str:
    """One KITTI ``label_2`` line of a :class:`caal.boxes.fit.FittedBox` (module docstring)."""
    length, width, height = (float(v) for v in box.size_m)
    bottom = transform_points(T_cam_radar, (np.asarray(box.centre_m) - np.array([0.0, 0.0, height / 2]))[None])[0]
    heading_cam = T_cam_radar[:3, :3] @ np.array([np.cos(box.yaw_rad), np.sin(box.yaw_rad), 0.0])
    rotation_y = float(np.arctan2(-heading_cam[2], heading_cam[0]))
    alpha = float(wrap_angle(rotation_y - np.arctan2(bottom[0], bottom[2])))
    corners_cam = transform_points(T_cam_radar, box.corners_m())
    in_front = corners_cam[corners_cam[:, 2] > 0.1]
    width_px, height_px = image_size
    if len(in_front):
        pixels = project_points(in_front, camera_matrix, dist_coeffs)
        left, top = np.clip(pixels.min(axis=0), 0, [width_px - 1, height_px - 1])
        right, bottom_px = np.clip(pixels.max(axis=0), 0, [width_px - 1, height_px - 1])
    else:
        left = top = right = bottom_px = 0.0
    return (f"{kitti_type(box.class_name)} {1.0 if box.truncated else 0.0:.2f} 0 {alpha:.4f} {left:.2f} {top:.2f} {right:.2f} {bottom_px:.2f} "
            f"{height:.4f} {width:.4f} {length:.4f} {bottom[0]:.4f} {bottom[1]:.4f} {bottom[2]:.4f} {rotation_y:.4f} {box.score:.4f}")


def _rounded(values) -> list:
    return [None if not np.isfinite(v) else round(float(v), 4) for v in np.ravel(values)]


def boxes_json(boxes) -> dict:
    """The radar-frame JSON of a frame's boxes."""
    return {"frame": "radar", "boxes": [
        {"instance_id": b.instance_id, "track_id": b.track_id, "class": b.class_name, "centre_m": _rounded(b.centre_m), "size_m": _rounded(b.size_m),
         "yaw_rad": round(float(b.yaw_rad), 5), "sigma": {k: _rounded(v) if np.ndim(v) else _rounded([v])[0] for k, v in b.sigma.items()}, "score": round(float(b.score), 4),
         "points": b.points, "heading_from": b.heading_from, "truncated": b.truncated} for b in boxes]}


def box_files(boxes, T_cam_radar: np.ndarray, camera_matrix: np.ndarray, dist_coeffs: np.ndarray, image_size: tuple[int, int]) -> tuple[str, str]:
    """(KITTI text, JSON text) of one frame's boxes."""
    lines = "".join(kitti_box_line(b, T_cam_radar, camera_matrix, dist_coeffs, image_size) + "\n" for b in boxes)
    return lines, json.dumps(boxes_json(boxes)) + "\n"
