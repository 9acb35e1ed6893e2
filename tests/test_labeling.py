import numpy as np
import pytest

from caal.config import PRESETS, LabelingConfig, OutlierFilterConfig, PointCompletionConfig, load_labeling_config
from caal.labeling.association import coarse_association, project_to_image
from caal.labeling.refinement import complete_points, filter_outliers
from caal.metrics import LabelingScores, match_instances
from caal.model import CameraModel


def test_highest_score_wins_overlaps():
    membership = np.array([[True, True, False], [False, True, True], [False, False, False], [True, False, False]])
    scores = np.array([0.5, 0.9, 0.7])
    valid = np.array([True, True, True, False])
    np.testing.assert_array_equal(coarse_association(membership, scores, valid), [1, 1, -1, -1])


def test_projection_validity():
    K = np.array([[100.0, 0, 50], [0, 100.0, 40], [0, 0, 1]])
    points_cam = np.array([[0.0, 0.0, 5.0], [0.0, 0.0, -5.0], [10.0, 0.0, 5.0], [0.24, 0.0, 1.0]])
    pixels, depth, valid = project_to_image(points_cam, np.eye(4), CameraModel(K, np.zeros(5), 100, 80), (100, 80))
    np.testing.assert_array_equal(valid, [True, False, False, True])
    np.testing.assert_array_equal(pixels[0], [50, 40])
    np.testing.assert_array_equal(pixels[3], [74, 40])  # u = 50 + 100 * 0.24 = 74
    np.testing.assert_allclose(depth, [5, -5, 5, 1])


@pytest.mark.parametrize("model,count", [("plumb_bob", 5), ("rational_polynomial", 8), ("plumb_bob", 4)])
def test_projection_gives_opencvs_pixels_and_the_validity_rules_over_random_cameras(model, count):
    # the compiled projection against OpenCV's projectPoints (rounded to the nearest pixel) and the rules spelled
    # out: in front (z > 1 mm), within ~72 deg of the axis (tan < 3), inside the image; pixel (0, 0) elsewhere
    import cv2

    rng = np.random.default_rng(count)
    for _ in range(20):
        K = np.array([[rng.uniform(500, 2000), 0, rng.uniform(300, 1000)], [0, rng.uniform(500, 2000), rng.uniform(200, 600)], [0, 0, 1]])
        dist = rng.normal(0, 0.05, count)
        points = rng.normal(0, 1, (3000, 3)) * [8, 5, 10] + [0, 0, 5]
        points[:4] = [[0, 0, 0], [0, 0, 5e-4], [2.99, 0, 1], [3.01, 0, 1]]
        width, height = 1920, 1080
        pixels, depth, valid = project_to_image(points, np.eye(4), CameraModel(K, dist, width, height, "c", model), (width, height))
        with np.errstate(invalid="ignore"):  # the points at z ~ 0 project to infinity (they are not shown)
            projected = np.floor(cv2.projectPoints(points, np.zeros(3), np.zeros(3), K, dist)[0].reshape(-1, 2) + 0.5).astype(np.int64)
        shown = (points[:, 2] > 1e-3) & (np.hypot(points[:, 0], points[:, 1]) / np.where(points[:, 2] > 1e-3, points[:, 2], 1) < 3)
        inside = shown & (projected[:, 0] >= 0) & (projected[:, 0] < width) & (projected[:, 1] >= 0) & (projected[:, 1] < height)
        np.testing.assert_array_equal(valid, inside)
        np.testing.assert_array_equal(pixels[shown], projected[shown])
        assert not pixels[~shown].any() and list(valid[:4]) == [False, False, valid[2], False]
        np.testing.assert_array_equal(depth, points[:, 2])


def test_depth_rcs_velocity_filters_hand_built():
    instance = np.array([0] * 6 + [1] * 5 + [-1])
    depth = np.array([10.0, 10.2, 9.9, 10.1, 10.0, 14.0] + [20.0] * 5 + [3.0])
    rcs = np.array([5.0, 6.0, 4.0, 5.0, 5.5, 5.0] + [3.0, 3.0, 3.0, 3.0, 40.0] + [0.0])
    velocity = np.array([0.1] * 6 + [5.0, 5.1, 4.9, 5.0, 0.0] + [0.0])
    only = lambda **kw: OutlierFilterConfig(**{"use_depth": False, "use_rcs": False, "use_velocity": False, **kw})
    keep = filter_outliers(instance, depth, rcs, velocity, only(use_depth=True))
    np.testing.assert_array_equal(keep, [True] * 5 + [False] + [True] * 6)  # 14 m vs median 10 m > 1.5 m
    # RCS: 40 dBsm is 2.0 sigma from a mean inflated by itself; with 5 points, kappa 2.5 keeps it, 1.5 rejects it
    assert filter_outliers(instance, depth, rcs, velocity, only(use_rcs=True))[10]
    assert not filter_outliers(instance, depth, rcs, velocity, only(use_rcs=True, kappa_rcs=1.5))[10]
    # velocity: cluster 1 moves (mean 4.0 m/s > v_static, std 2.0); its 0 m/s point is 2.0 std off: kappa_v 1.5 rejects it
    keep = filter_outliers(instance, depth, rcs, velocity, only(use_velocity=True, kappa_velocity=1.5))
    assert not keep[10] and keep[6:10].all()
    assert keep[:6].all()  # cluster 0 is static: every point passes
    # unassociated points are never "removed"
    assert filter_outliers(instance, depth, rcs, velocity, OutlierFilterConfig())[11]


def test_affinity_completion_hand_computed():
    xyz = np.array([[10.0, 0, 0], [10.2, 0, 0], [9.8, 0, 0], [10.0, 0.5, 0], [10.0, 1.8, 0], [10.0, 0.3, 0], [30, 0, 0]])
    velocity = np.array([3.0, 3.2, 2.8, 3.0, 3.0, -5.0, 3.0])
    rcs = np.array([5.0, 6.0, 4.0, 5.0, 5.0, 5.0, 5.0])
    instance = np.array([0, 0, 0, -1, -1, -1, -1])
    config = PointCompletionConfig()
    out = complete_points(instance, instance < 0, xyz, rcs, velocity, config)
    # point 3: d_pos 0.5 -> exp(-0.25/1.28) = 0.823; d_v 0, d_rcs 0 -> A = 0.823 >= 0.6: added
    # point 4: d_pos 1.8 -> exp(-3.24/1.28) = 0.080: not added; point 5: opposite Doppler; point 6: beyond r_search
    np.testing.assert_array_equal(out, [0, 0, 0, 0, -1, -1, -1])
    strict = complete_points(instance, instance < 0, xyz, rcs, velocity, PointCompletionConfig(tau_affinity=0.85))
    assert strict[3] == -1


def test_presets_are_table_iv_rows():
    assert list(PRESETS) == ["A0", "A1", "A2", "A3", "A4", "A5", "full"]
    a0, a1, a5, full = (load_labeling_config(p) for p in ("A0", "A1", "A5", "full"))
    assert not (a0.filter.use_depth or a0.filter.use_rcs or a0.filter.use_velocity or a0.completion.enabled)
    assert a1.filter.use_depth and not a1.filter.use_rcs and not a1.completion.enabled
    assert a5.completion.enabled and not a5.filter.use_depth
    assert full == LabelingConfig()
    assert (full.filter.tau_depth_m, full.filter.kappa_rcs, full.filter.kappa_velocity) == (1.5, 2.5, 2.0)
    assert (full.filter.velocity_static_mps, full.filter.sigma_velocity_min_mps) == (0.3, 0.2)
    assert (full.completion.search_radius_m, full.completion.sigma_position_m, full.completion.tau_affinity) == (2.0, 0.8, 0.6)


def test_metrics_hand_computed():
    truth = np.array([0, 0, 1, 1, 1, 2, 2, 0])
    pred = np.array([0, 5, 7, 7, 0, 9, 9, 0])  # instance 7 -> truth 1 (IoU 2/3), 9 -> 2 (IoU 1), 5 false positive
    assert match_instances(pred, truth) == {7: (1, pytest.approx(2 / 3)), 9: (2, 1.0)}
    scores = LabelingScores()
    scores.add(pred, truth)
    summary = scores.summary()
    assert summary["PA"] == pytest.approx(6 / 8)  # wrong: the false positive and the missed truth point
    assert summary["mIoU"] == pytest.approx((2 / 3 + 1) / 2)
    assert summary["precision"] == pytest.approx(4 / 5)
    assert summary["recall"] == pytest.approx(4 / 5)


def test_labeling_projects_with_the_full_distortion_model():
    """Masks are drawn on the raw (distorted) image: dropping the distortion would miss the object."""
    from caal.config import load_labeling_config
    from caal.geometry import make_transform
    from caal.io.boxes import Box3D
    from caal.io.masks import masks_from_entries
    from caal.labeling.classes import ClassMap
    from caal.labeling.pipeline import label_frame
    from caal.model import LabelingFrame, RadarScan, RigCalibration
    from caal.segmentation.box_masks import box_masks
    from caal.sim.rig import R_CAM_RADAR_NOMINAL

    rng = np.random.default_rng(5)
    camera = CameraModel(np.array([[640.0, 0, 640], [0, 640.0, 360], [0, 0, 1]]), np.array([-0.38, 0.15, 0, 0, -0.03]), 1280, 720)
    T = make_transform(R_CAM_RADAR_NOMINAL, [0.0, 0.2, 0.0])
    box = Box3D(np.array([14.0, 9.0, 0.0]), np.array([0.6, 0.6, 1.7]), np.eye(3), "person")  # 33 deg left: distortion moves it ~40 px
    points = box.center_m + rng.uniform(-0.4, 0.4, (200, 3)) * box.size_m
    scan = RadarScan.from_cartesian("f", None, points, velocity_mps=np.zeros(200), strength=np.zeros(200), strength_kind="rcs_dbsm")
    frame = LabelingFrame("f", scan, RigCalibration(camera, T), "f", camera.size, boxes=[box])
    masks = masks_from_entries(box_masks(frame))
    config = load_labeling_config("A0")
    labeled = (label_frame(frame, masks, config, ClassMap()).instance_id > 0).mean()
    undistorted = CameraModel(camera.camera_matrix, np.zeros(5), 1280, 720)
    wrong = LabelingFrame("f", scan, RigCalibration(undistorted, T), "f", camera.size, boxes=[box])
    labeled_without = (label_frame(wrong, masks, config, ClassMap()).instance_id > 0).mean()
    assert labeled > 0.95 and labeled_without < 0.5, (labeled, labeled_without)


def test_class_map_is_fixed_and_unknown_labels_are_other(tmp_path):
    from caal.errors import CaalError
    from caal.labeling.classes import ClassMap, read_class_map

    classes = ClassMap()
    assert classes.names_by_id() == {0: "unlabeled", 1: "car", 2: "pedestrian", 3: "cyclist", 4: "truck", 5: "bus", 6: "motorcycle", 7: "other"}
    assert [classes.class_id(n) for n in ("car", "Person", "bicycle", "Motorcyclist", "moped_scooter", "Bus", "train", "traffic light")] == [1, 2, 3, 6, 6, 5, 7, 7]
    path = tmp_path / "classes.yaml"
    path.write_text("classes: [vehicle, vru]\naliases: {car: vehicle, truck: vehicle, person: vru, bicycle: vru}\n")
    custom = read_class_map(path)
    assert custom.names_by_id() == {0: "unlabeled", 1: "vehicle", 2: "vru", 3: "other"}
    assert [custom.class_id(n) for n in ("car", "truck", "person", "dog")] == [1, 1, 2, 3]
    path.write_text("classes: [vehicle]\naliases: {person: vru}\n")
    with pytest.raises(CaalError, match="not listed: vru"):
        read_class_map(path)
