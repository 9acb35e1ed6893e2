"""Per-frame auto-labeling (paper Algorithm 3): project, associate, filter, complete."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from caal.config import LabelingConfig
from caal.errors import CaalError
from caal.io.labels import pack_labels
from caal.io.masks import InstanceMasks
from caal.labeling.classes import ClassMap
from caal.model import LabelingFrame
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
    confidence : (N,) float32 in [0, 1], probability that the point's label is right; None when the method has none
    """

    instance_index: np.ndarray
    instance_id: np.ndarray
    class_id: np.ndarray
    stage: np.ndarray
    removed: np.ndarray
    valid: np.ndarray
    confidence: np.ndarray | None = None

    def packed(self) -> np.ndarray:
        """SemanticKITTI uint32 per point: class id in the lower 16 bits, instance id in the upper."""
        return pack_labels(self.class_id, self.instance_id)


def check_mask_size(frame: LabelingFrame, masks: InstanceMasks) -> tuple[int, int]:
    """The (width, height) to project into: the masks' size, checked against the image, the camera model or
    (when neither is known) the principal point; CaalError when they disagree."""
    height, width = masks.size
    if frame.image_size is not None and len(masks) and tuple(frame.image_size) != (width, height):
        raise CaalError(f"masks are {width}x{height} but the image is {frame.image_size[0]}x{frame.image_size[1]}", masks.source)
    if len(masks) == 0 and frame.image_size is not None:
        width, height = frame.image_size
    camera = frame.rig.camera
    if camera.width_px and (camera.width_px, camera.height_px) != (width, height):
        raise CaalError(f"the camera model is {camera.width_px}x{camera.height_px} but the image is {width}x{height}: "
                        "a camera.yaml of another resolution would project every point wrongly", frame.rig.source)
    if not camera.width_px and frame.image_size is None and len(masks):
        # nothing to check the masks' size against: the principal point must at least lie near their middle
        cx, cy = camera.camera_matrix[0, 2], camera.camera_matrix[1, 2]
        if not (0.25 * width < cx < 0.75 * width and 0.25 * height < cy < 0.75 * height):
            raise CaalError(f"masks are {width}x{height} but the calibration's principal point ({cx:.0f}, {cy:.0f}) is not near their centre: "
                            "masks of another resolution?", masks.source)
    return width, height


def label_frame(frame: LabelingFrame, masks: InstanceMasks, config: LabelingConfig, class_map: ClassMap) -> FrameLabels:
    """Label one frame's radar points from its instance masks (the paper's method, Algorithm 3).

    The image size comes from the masks (checked against the frame's image when it has one).
    Projection uses the rig's full camera model, distortion included.
    """
    width, height = check_mask_size(frame, masks)
    scan = frame.scan
    count = scan.num_points
    velocity = scan.velocity_or_zero(compensated=config.use_compensated_velocity)
    strength = scan.strength_or_zero()
    pixels, depth, valid = project_to_image(scan.xyz_radar_m, frame.rig.T_cam_radar, frame.rig.camera, (width, height))
    membership = np.zeros((count, len(masks)), dtype=bool)
    if len(masks) and valid.any():
        membership[valid] = masks.lookup(pixels[valid, 0], pixels[valid, 1])
    coarse = coarse_association(membership, masks.scores, valid)
    keep = filter_outliers(coarse, depth, strength, velocity, config.filter)
    refined = np.where(keep, coarse, -1)
    removed = (coarse >= 0) & ~keep
    final = refined
    if config.completion.enabled:
        final = complete_points(refined, (coarse < 0), scan.xyz_radar_m, strength, velocity, config.completion)
    stage = np.where(final >= 0, np.where(refined >= 0, STAGE_COARSE, STAGE_COMPLETED), STAGE_NONE).astype(np.uint8)
    labelled = final >= 0
    instance_id = np.zeros(count, dtype=np.uint16)
    class_id = np.zeros(count, dtype=np.uint16)
    if len(masks):
        mask_class = class_map.class_ids(masks.labels)
        instance_id[labelled] = masks.ids[final[labelled]]
        class_id[labelled] = mask_class[final[labelled]]
    return FrameLabels(final, instance_id, class_id, stage, removed, valid)
