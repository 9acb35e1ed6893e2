"""Per-frame auto-labeling (paper Algorithm 3): project, associate, filter, complete."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from caal.config import LabelingConfig
from caal.errors import CaalError
from caal.io.datasets import RadarFrame
from caal.io.masks import InstanceMasks
from caal.labeling.association import coarse_association, project_to_image
from caal.labeling.refinement import complete_points, filter_outliers

STAGE_NONE, STAGE_COARSE, STAGE_COMPLETED = 0, 1, 2


@dataclass
class FrameLabels:
    """Labels of one frame, per point in input order.

    Attributes
    ----------
    instance_index : (N,) index into the frame's masks, -1 = unlabeled
    instance_id : (N,) uint16 mask ``id`` (0 = unlabeled)
    class_id : (N,) uint16 class id (0 = unlabeled)
    stage : (N,) uint8 STAGE_COARSE (kept from coarse association) or STAGE_COMPLETED (added by ITPC)
    removed : (N,) bool, associated by projection but removed by OTPF
    valid : (N,) bool, projects into the image
    """

    instance_index: np.ndarray
    instance_id: np.ndarray
    class_id: np.ndarray
    stage: np.ndarray
    removed: np.ndarray
    valid: np.ndarray

    def packed(self) -> np.ndarray:
        """SemanticKITTI uint32 per point: class id in the lower 16 bits, instance id in the upper."""
        return (self.instance_id.astype(np.uint32) << 16) | self.class_id.astype(np.uint32)


def label_frame(frame: RadarFrame, masks: InstanceMasks, config: LabelingConfig, class_ids: dict[str, int]) -> FrameLabels:
    """Label one frame's radar points from its instance masks.

    The image size comes from the masks (checked against the frame's image when it has one).
    """
    height, width = masks.size
    if frame.image_size is not None and len(masks) and tuple(frame.image_size) != (width, height):
        raise CaalError(f"masks are {width}x{height} but the image is {frame.image_size[0]}x{frame.image_size[1]}", masks.source)
    if len(masks) == 0 and frame.image_size is not None:
        width, height = frame.image_size
    count = frame.num_points
    velocity = frame.velocity_compensated_mps if (config.use_compensated_velocity and frame.velocity_compensated_mps is not None) else frame.velocity_mps
    pixels, depth, valid = project_to_image(frame.xyz_radar_m, frame.T_cam_radar, frame.camera_matrix, frame.dist_coeffs, (width, height))
    membership = np.zeros((count, len(masks)), dtype=bool)
    if len(masks) and valid.any():
        membership[valid] = masks.lookup(pixels[valid, 0], pixels[valid, 1])
    coarse = coarse_association(membership, masks.scores, valid)
    keep = filter_outliers(coarse, depth, frame.rcs_dbsm, velocity, config.filter)
    refined = np.where(keep, coarse, -1)
    removed = (coarse >= 0) & ~keep
    final = refined
    if config.completion.enabled:
        final = complete_points(refined, (coarse < 0), frame.xyz_radar_m, frame.rcs_dbsm, velocity, config.completion)
    stage = np.where(final >= 0, np.where(refined >= 0, STAGE_COARSE, STAGE_COMPLETED), STAGE_NONE).astype(np.uint8)
    labelled = final >= 0
    instance_id = np.zeros(count, dtype=np.uint16)
    class_id = np.zeros(count, dtype=np.uint16)
    if len(masks):
        mask_class = np.array([class_ids[label] for label in masks.labels], dtype=np.uint16)
        instance_id[labelled] = masks.ids[final[labelled]]
        class_id[labelled] = mask_class[final[labelled]]
    return FrameLabels(final, instance_id, class_id, stage, removed, valid)
