"""Does the calibration put the radar points into the image at all? A look at a few frames before a batch.

An extrinsic that is the inverse of the right one, or one of another rig, projects almost no radar point into
the image: the batch would run to the end and label nothing. :func:`points_in_image` measures, on frames whose
image has instance masks, the share of radar points that land in the image under ``T_cam_radar`` and under its
inverse; :func:`fit_warning` turns a share that is almost nothing into one line, naming the inverse when *it*
puts the points in the image.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from caal.errors import CaalError
from caal.geometry import invert_transform
from caal.labeling.association import project_to_image

#: frames looked at, spread over the batch
FRAMES_CHECKED = 12
#: below this share of a frame's radar points in the image (frames with masks), the calibration is suspect
MIN_SHARE_IN_IMAGE = 0.02


@dataclass
class FitCheck:
    """What the check saw: frames with masks and points, radar points on them, shares in the image (0-1)."""

    frames: int
    points: int
    share_in_image: float
    share_in_image_inverse: float


def points_in_image(source, masks_dir, frame_ids: list[str], max_frames: int = FRAMES_CHECKED) -> FitCheck:
    """Share of radar points that project into the image on up to ``max_frames`` frames (spread over
    ``frame_ids``) whose image has at least one instance mask, under ``T_cam_radar`` and under its inverse.
    Frames that cannot be read or have no masks are passed over (the batch reports them)."""
    from caal.io.masks import read_frame_masks

    picked = [frame_ids[i] for i in np.unique(np.linspace(0, len(frame_ids) - 1, min(len(frame_ids), 3 * max_frames)).astype(int))] if frame_ids else []
    frames = points = inside = inside_inverse = 0
    for _, frame in source.read_frames(picked):
        if isinstance(frame, CaalError) or frame.num_points == 0 or frame.rig.camera is None:
            continue
        try:
            masks = read_frame_masks(masks_dir, frame.image_id, frame.image_size)
        except CaalError:
            continue
        if len(masks) == 0:
            continue
        height, width = masks.size
        xyz = frame.scan.xyz_radar_m
        inside += int(project_to_image(xyz, frame.rig.T_cam_radar, frame.rig.camera, (width, height))[2].sum())
        inside_inverse += int(project_to_image(xyz, invert_transform(frame.rig.T_cam_radar), frame.rig.camera, (width, height))[2].sum())
        frames += 1
        points += frame.num_points
        if frames >= max_frames:
            break
    if points == 0:
        return FitCheck(frames, 0, float("nan"), float("nan"))
    return FitCheck(frames, points, inside / points, inside_inverse / points)


def fit_warning(check: FitCheck, calibration: str) -> str | None:
    """One warning line when almost no radar point lands in the image on frames that have masks; None otherwise."""
    if check.points == 0 or check.share_in_image >= MIN_SHARE_IN_IMAGE:
        return None
    text = (f"only {100 * check.share_in_image:.1f} % of the radar points of {check.frames} frames with instance masks land in the image "
            f"under {calibration}'s T_cam_radar: almost nothing will be labeled")
    if check.share_in_image_inverse >= max(MIN_SHARE_IN_IMAGE, 5 * check.share_in_image):
        return text + (f"; its inverse puts {100 * check.share_in_image_inverse:.1f} % in the image - T_cam_radar maps radar points into the "
                       "camera frame (p_cam = R p_radar + t): is the file's transform the other direction (T_radar_cam)?")
    return text + "; check that the calibration belongs to this rig and that T_cam_radar maps radar points into the camera frame"
