"""GrabCut silhouettes against a drawn object, and the segmenter-like perturbations against their settings."""

import cv2
import numpy as np

from caal.io.boxes import Box3D
from caal.model import CameraModel, LabelingFrame, RadarScan, RigCalibration
from caal.segmentation.box_masks import paint_box_hulls
from caal.segmentation.silhouettes import SegmenterErrors, perturb_silhouettes, silhouette_id_map

R_CAM_RADAR = np.array([[0.0, -1, 0], [0, 0, -1], [1, 0, 0]])


def scene(seed=0):
    """A frame with one car box 10 m ahead and an image: noisy grey background, the car an ellipse inside the
    box's projected hull (its true silhouette, smaller than the hull as a real car's is)."""
    camera = CameraModel(np.array([[1000.0, 0, 1000], [0, 1000.0, 500], [0, 0, 1]]), np.zeros(5), 2000, 1000)
    T = np.eye(4)
    T[:3, :3] = R_CAM_RADAR
    box = Box3D(np.array([10.0, 0.0, 0.0]), np.array([1.0, 2.0, 1.5]), np.eye(3), "car")
    frame = LabelingFrame("f", RadarScan.from_cartesian("f", None, np.zeros((0, 3))), RigCalibration(camera, T), "f", (2000, 1000), boxes=[box])
    hull = paint_box_hulls([box], [1], T, camera.project, (2000, 1000)) == 1
    rng = np.random.default_rng(seed)
    image = np.clip(rng.normal(110, 25, (1000, 2000, 3)), 0, 255).astype(np.uint8)
    rows, columns = np.nonzero(hull)
    centre = (int(columns.mean()), int(rows.mean()))
    axes = (int(0.4 * (columns.max() - columns.min())), int(0.4 * (rows.max() - rows.min())))
    truth = np.zeros((1000, 2000), np.uint8)
    cv2.ellipse(truth, centre, axes, 0, 0, 360, 1, -1)
    image[truth > 0] = (30, 40, 200)
    return frame, image, hull, truth > 0


def iou(a, b):
    return (a & b).sum() / (a | b).sum()


def test_grabcut_cuts_the_object_out_of_its_hull():
    frame, image, hull, truth = scene()
    cut = silhouette_id_map(frame, image) == 1
    assert iou(cut, truth) > 0.85, iou(cut, truth)
    assert iou(hull, truth) < 0.75  # the hull alone is a much looser mask
    assert not (cut & ~hull).any()  # never outside the box's hull


def test_perturbations_follow_their_settings():
    frame, image, _, _ = scene()
    id_map = silhouette_id_map(frame, image)
    labels = {1: "car"}
    exact = SegmenterErrors(edge_px_sigma=0.0, shift_fraction_sigma=0.0, merge_probability=0.0, miss_probability=0.0, false_per_frame=0.0)
    (entry,) = perturb_silhouettes(id_map, labels, np.random.default_rng(0), exact)
    from caal.io.masks import masks_from_entries

    same = masks_from_entries([entry]).decode(0) > 0
    assert (same == (id_map == 1)).all() and 0.5 <= entry["score"] <= 1.0
    assert perturb_silhouettes(id_map, labels, np.random.default_rng(0), SegmenterErrors(miss_probability=1.0, false_per_frame=0.0)) == []
    grown = masks_from_entries(perturb_silhouettes(id_map, labels, np.random.default_rng(0), SegmenterErrors(
        edge_px_sigma=0.0, shift_fraction_sigma=0.0, miss_probability=0.0, false_per_frame=5.0))).ids
    assert len(grown) > 1 and grown[0] == 1  # false instances added with new ids
    # the same seed gives the same masks (benchmarks are reproducible); another seed differs
    first = perturb_silhouettes(id_map, labels, np.random.default_rng(7))
    assert first == perturb_silhouettes(id_map, labels, np.random.default_rng(7))
    assert first != perturb_silhouettes(id_map, labels, np.random.default_rng(8))
