"""3D boxes from labeled instances: the fit against known boxes, KITTI lines, overlaps, ``caal label --fit-boxes``."""

import json

import numpy as np
import pytest

from caal.boxes.ap import box_iou
from caal.boxes.fit import FittedBox, baseline_box, box_corners, fit_boxes
from caal.boxes.priors import DEFAULT_SIZE_PRIORS, SizePrior, read_size_priors
from caal.errors import CaalError
from caal.geometry import make_transform, project_points, transform_points
from caal.io.box_files import box_files, kitti_box_line
from caal.io.kitti import read_kitti_rows
from caal.io.kitti import read_kitti_boxes

#: a level camera 1.2 m above and 0.5 m behind the radar, looking along the radar's x axis
R_CAM_RADAR = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
T_CAM_RADAR = make_transform(R_CAM_RADAR, R_CAM_RADAR @ np.array([0.5, 0.0, -1.2]))
K = np.array([[1200.0, 0.0, 960.0], [0.0, 1200.0, 540.0], [0.0, 0.0, 1.0]])
DIST = np.zeros(5)
IMAGE = (1920, 1080)


def _seen(centre, size, yaw, rng, count=12):
    """Radar points on the faces of a box the radar sees (range noise 0.1 m) and the box's mask bounding box."""
    corners = box_corners(np.asarray(centre), np.asarray(size), yaw)
    c, s = np.cos(yaw), np.sin(yaw)
    points = []
    for axis, normal in ((0, np.array([c, s, 0.0])), (1, np.array([-s, c, 0.0]))):
        sign = -1.0 if normal @ np.asarray(centre) > 0 else 1.0  # the face towards the radar
        face_centre = np.asarray(centre) + sign * normal * size[axis] / 2
        along = np.array([-s, c, 0.0]) if axis == 0 else np.array([c, s, 0.0])
        other = size[1] if axis == 0 else size[0]
        for _ in range(count // 2):
            points.append(face_centre + along * rng.uniform(-0.45, 0.45) * other + np.array([0, 0, rng.uniform(-0.4, 0.4) * size[2]]))
    points = np.array(points)
    ranges = np.linalg.norm(points, axis=1)
    points *= ((ranges + rng.normal(0, 0.1, len(points))) / ranges)[:, None]
    pixels = project_points(corners, K, DIST, T_CAM_RADAR)
    return points, np.array([*np.floor(pixels.min(axis=0)), *np.ceil(pixels.max(axis=0))])


def _camera_box(box):
    """(1, 7) the box as KITTI's camera-frame array (x y z bottom centre, h w l, rotation_y)."""
    bottom = transform_points(T_CAM_RADAR, (np.asarray(box.centre_m) - [0, 0, box.size_m[2] / 2])[None])[0]
    heading = R_CAM_RADAR @ np.array([np.cos(box.yaw_rad), np.sin(box.yaw_rad), 0.0])
    return np.array([[*bottom, box.size_m[2], box.size_m[1], box.size_m[0], np.arctan2(-heading[2], heading[0])]])


def test_box_iou_of_hand_computed_overlaps():
    a = np.array([[0.0, 1.0, 10.0, 1.5, 1.8, 4.0, 0.3]])
    shifted = a.copy()
    shifted[0, 0] += 2 * np.cos(0.3)  # half a length along the heading (cos ry, -sin ry) in x, z
    shifted[0, 2] -= 2 * np.sin(0.3)
    assert box_iou(a, a)[0, 0] == pytest.approx(1.0, abs=1e-5)
    assert box_iou(a, shifted)[0, 0] == pytest.approx(1 / 3, abs=1e-4)
    lifted = a.copy()
    lifted[0, 1] -= 0.75  # half the height up: BEV the same, 3D a third
    assert box_iou(a, lifted)[0, 0] == pytest.approx(1.0, abs=1e-5) and box_iou(a, lifted, "3d")[0, 0] == pytest.approx(1 / 3, abs=1e-4)
    turned = a.copy()
    turned[0, 6] += np.pi / 2  # a 4 x 1.8 box across itself: 1.8 x 1.8 in common
    assert box_iou(a, turned)[0, 0] == pytest.approx(1.8**2 / (2 * 4 * 1.8 - 1.8**2), abs=1e-4)
    assert box_iou(a, a + [[50, 0, 0, 0, 0, 0, 0]])[0, 0] == 0.0


@pytest.mark.parametrize("yaw", [0.05, np.pi / 2 - 0.1, 0.6])
def test_a_fitted_box_lies_on_the_true_one(yaw):
    # a car 20 m ahead at three headings: from a dozen noisy points on its near faces and its mask, the box's
    # centre is within 0.4 m, its BEV IoU with the truth over 0.6, and better than the prior box at the centroid
    rng = np.random.default_rng(7)
    centre, size = np.array([20.0, -2.0, 0.0]), np.array([4.2, 1.8, 1.5])
    points, bbox = _seen(centre, size, yaw, rng)
    prior = DEFAULT_SIZE_PRIORS["car"]
    box = fit_boxes([{"points": points, "bbox_px": bbox, "prior": prior, "class_name": "car", "instance_id": 3, "score": 0.9}], IMAGE, K, DIST, T_CAM_RADAR)[0]
    truth = FittedBox(centre, size, yaw, "car", 3, 1.0)
    iou = box_iou(_camera_box(truth), _camera_box(box))[0, 0]
    base = box_iou(_camera_box(truth), _camera_box(baseline_box(points, prior, "car", 3)))[0, 0]
    assert np.linalg.norm(box.centre_m[:2] - centre[:2]) < 0.4 and iou > 0.6 and iou > base + 0.2
    assert box.instance_id == 3 and box.class_name == "car" and 0 < box.score < 0.9 and not box.truncated
    assert all(np.all(np.isfinite(v)) and np.all(np.asarray(v) > 0) for v in box.sigma.values())


def test_a_van_in_the_car_class_gets_a_van_sized_box_and_a_car_keeps_a_car_sized_one():
    # a 6 x 2.1 x 2.8 van 40 m ahead, seen from behind with two points: the car class's van size fits its tall
    # mask, so the box is van-sized; with the car size alone it is too short and too low. A 4.2 m car at the
    # same place keeps the car size (the van's weight asks for a clearly better fit)
    from dataclasses import replace

    rng = np.random.default_rng(4)
    car = DEFAULT_SIZE_PRIORS["car"]
    assert [m.size_m for m in car.modes()] == [car.size_m, (5.07, 1.9, 2.21)]
    centre, yaw = np.array([40.0, 1.0, 0.2]), 0.02
    for size, long in ((np.array([6.0, 2.1, 2.8]), True), (np.array([4.2, 1.8, 1.5]), False)):
        points, bbox = _seen(centre, size, yaw, rng, count=4)
        points = points[:2]
        truth = FittedBox(centre, size, yaw, "car", 1, 1.0)
        box, car_only = (fit_boxes([{"points": points, "bbox_px": bbox, "prior": p}], IMAGE, K, DIST, T_CAM_RADAR)[0] for p in (car, replace(car, alternatives=())))
        ious = [box_iou(_camera_box(truth), _camera_box(b))[0, 0] for b in (box, car_only)]
        if long:
            assert box.size_m[0] > 4.8 and box.size_m[2] > 2.3 and car_only.size_m[2] < 2.0 and ious[0] > 0.6 and ious[0] > ious[1] + 0.15
        else:
            assert abs(box.size_m[0] - 4.2) < 0.4 and box.size_m[2] < 1.8 and ious[0] > 0.6 and np.allclose(box.size_m, car_only.size_m)
    # a 1.85 m tall vehicle, between the two sizes: the default weights (vans are rare) keep it a car; even ones
    # make it a van
    points, bbox = _seen(np.array([30.0, 1.0, 0.2]), np.array([4.9, 1.9, 1.85]), yaw, rng, count=4)
    even = replace(car, weight=0.5, alternatives=(replace(car.alternatives[0], weight=0.5),))
    lengths = [fit_boxes([{"points": points[:2], "bbox_px": bbox, "prior": p}], IMAGE, K, DIST, T_CAM_RADAR)[0].size_m[0] for p in (car, even)]
    assert lengths == pytest.approx([4.2, 5.07], abs=0.05)


def test_a_track_heading_decides_an_ambiguous_yaw():
    # a pedestrian-sized square box: the frustum cannot tell its heading, the track's can
    rng = np.random.default_rng(2)
    centre, size = np.array([12.0, 1.0, 0.0]), np.array([0.8, 0.6, 1.7])
    points, bbox = _seen(centre, size, 1.2, rng)
    box = fit_boxes([{"points": points, "bbox_px": bbox, "prior": DEFAULT_SIZE_PRIORS["pedestrian"], "heading_rad": 1.2}], IMAGE, K, DIST, T_CAM_RADAR)[0]
    assert abs(box.yaw_rad - 1.2) < np.radians(5) and box.heading_from == "track"


def test_kitti_lines_read_back_as_the_boxes_they_describe():
    box = FittedBox(np.array([15.0, 3.0, 0.2]), np.array([4.0, 1.7, 1.5]), 0.4, "car", 1, 0.8, truncated=True)
    text, json_text = box_files([box], T_CAM_RADAR, K, DIST, IMAGE)
    path_rows = text.split()
    assert path_rows[0] == "Car" and float(path_rows[1]) == 1.0 and float(path_rows[-1]) == pytest.approx(0.8)
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "000001.txt"
        path.write_text(text)
        read = read_kitti_boxes(path)[0]  # caal's own KITTI reader: the box in the camera frame
        row = read_kitti_rows(path)[0]
    T_radar_cam = np.linalg.inv(T_CAM_RADAR)
    assert np.allclose(transform_points(T_radar_cam, read.center_m[None])[0], box.centre_m, atol=1e-3)
    assert np.allclose(read.size_m, [4.0, 1.5, 1.7], atol=1e-3)  # length, height, width along the camera-frame axes
    heading = T_radar_cam[:3, :3] @ read.rotation[:, 0]
    assert np.arctan2(heading[1], heading[0]) == pytest.approx(0.4, abs=1e-3)
    left, top, right, bottom = row["bbox"]
    pixels = project_points(box.corners_m(), K, DIST, T_CAM_RADAR)
    assert left == pytest.approx(pixels[:, 0].min(), abs=0.01) and bottom == pytest.approx(pixels[:, 1].max(), abs=0.01)
    entry = json.loads(json_text)["boxes"][0]
    assert entry["centre_m"] == [15.0, 3.0, 0.2] and entry["class"] == "car" and entry["truncated"] is True


def test_size_priors_from_a_file(tmp_path):
    path = tmp_path / "sizes.yaml"
    path.write_text("car: {size: [4.5, 1.8, 1.5], sigma: [0.3, 0.1, 0.1]}\nvan: [5.0, 2.0, 2.0]\n")
    priors = read_size_priors(path)
    assert priors["car"] == SizePrior((4.5, 1.8, 1.5), (0.3, 0.1, 0.1)) and priors["pedestrian"] == DEFAULT_SIZE_PRIORS["pedestrian"]
    assert priors["van"].size_m == (5.0, 2.0, 2.0) and priors["van"].sigma_m == pytest.approx((1.0, 0.4, 0.4))
    assert priors["car"].alternatives == () and DEFAULT_SIZE_PRIORS["car"].alternatives  # a file's class has the sizes it gives
    path.write_text("car: {size: [4.5, 1.8, 1.5], weight: 0.7, alternatives: [{size: [5.5, 2.0, 2.4], weight: 0.3}, [7, 2.4, 3]]}\n")
    car = read_size_priors(path)["car"]
    assert [(m.size_m, m.weight) for m in car.modes()] == [((4.5, 1.8, 1.5), 0.7), ((5.5, 2.0, 2.4), 0.3), ((7.0, 2.4, 3.0), 1.0)]
    assert car.sigma_m == DEFAULT_SIZE_PRIORS["car"].sigma_m and car.alternatives[0].sigma_m == pytest.approx((1.1, 0.4, 0.48))
    path.write_text("car: {size: [4.5, 1.8, 1.5], weight: 1.5}\n")
    with pytest.raises(CaalError, match="weight must be"):
        read_size_priors(path)
    path.write_text("car: [4.5, -1, 1.5]\n")
    with pytest.raises(CaalError, match="three positive numbers"):
        read_size_priors(path)


@pytest.fixture(scope="module")
def box_dataset(tmp_path_factory):
    from caal.sim.labeling_scene import LabelingSceneSpec, simulate_labeling_dataset

    root = tmp_path_factory.mktemp("boxes")
    simulate_labeling_dataset(root / "sim", seed=11, spec=LabelingSceneSpec(num_frames=8), progress=False)
    return root / "sim"


def test_label_fit_boxes_writes_kitti_and_radar_boxes_near_the_truth(box_dataset, tmp_path, capsys):
    from caal.cli import main

    out = tmp_path / "labels"
    args = ["label", str(box_dataset), "--format", "vod", "--masks", str(box_dataset / "masks"), "--out", str(out), "--quiet", "--workers", "1"]
    assert main(args + ["--fit-boxes"]) == 0
    ious = []
    for truth_path in sorted((box_dataset / "label_2").glob("*.txt")):
        truth = read_kitti_rows(truth_path)
        boxes = read_kitti_rows(out / "boxes" / truth_path.name)
        radar = json.loads((out / "boxes" / f"{truth_path.stem}.json").read_text())["boxes"]
        assert len(radar) == len(boxes)
        if not truth or not boxes:
            continue
        array = lambda rows: np.array([[*r["location"], *r["dimensions"], r["rotation_y"]] for r in rows])  # noqa: E731
        ious += list(box_iou(array(truth), array(boxes)).max(axis=1))
    ious = np.array(ious)
    assert len(ious) > 20 and np.mean(ious >= 0.5) > 0.3  # the truth boxes a fitted box overlaps by half or more
    capsys.readouterr()
    assert main(args + ["--fit-boxes"]) == 0 and "resumed: 8 of 8" in capsys.readouterr().out
    bad = tmp_path / "sizes.yaml"
    bad.write_text("car: [1, 2]\n")
    assert main(args[:-5] + ["--out", str(tmp_path / "other"), "--fit-boxes", "--box-sizes", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "sizes.yaml" in err[0] and "three positive numbers" in err[0]


def _frame(rows):
    """FrameBoxes of (type, x, z, score, bbox height px) rows: 1.5 m tall, 1.8 x 4 m boxes along camera x, y = 1.6."""
    from caal.boxes.ap import FrameBoxes

    return FrameBoxes(np.array([[x, 1.6, z, 1.5, 1.8, 4.0, 0.0] for _, x, z, _, _ in rows]).reshape(-1, 7), [r[0] for r in rows],
                      np.array([[100, 300, 200, 300 + h] for *_, h in rows], dtype=float).reshape(-1, 4), np.zeros(len(rows)), np.zeros(len(rows)),
                      np.array([r[3] for r in rows], dtype=float))


def test_average_precision_of_hand_counted_cases():
    from caal.boxes.ap import CORRIDOR, Filter, average_precision

    # 80 cars, each found (scores 0.99 ... 0.595): 41 score thresholds (the first found, then every second: one per
    # 1/40 of recall), every sampled precision 1
    truth = [_frame([("Car", 10.0 * k, 20.0, 1.0, 80) for k in range(80)])]
    hits = [("Car", 10.0 * k + 0.05, 20.0, 0.99 - 0.005 * k, 80) for k in range(80)]
    assert average_precision(truth, [_frame(hits)], "car", 0.5)[0] == pytest.approx(100.0)
    # a false car scored above them all: at the k-th threshold 2k found (1 at the first) and 1 false, precision
    # 2k / (2k + 1), the best from there on 80 / 81 at all 11 sampled recalls
    assert average_precision(truth, [_frame([*hits, ("Car", 5.0, 60.0, 1.0, 80)])], "car", 0.5)[0] == pytest.approx(100 * 80 / 81)
    # scored below them all it is never counted
    assert average_precision(truth, [_frame([*hits, ("Car", 5.0, 60.0, 0.1, 80)])], "car", 0.5)[0] == pytest.approx(100.0)
    # 40 cars found: 40 thresholds, the 41st sampled precision is 0: 10 / 11 (the devkit's own arithmetic)
    assert average_precision([_frame([("Car", 10.0 * k, 20.0, 1.0, 80) for k in range(40)])], [_frame(hits[:40])], "car", 0.5)[0] == pytest.approx(100 * 10 / 11)
    # two cars, one found: a single score threshold, precision 1 sampled at recall 0 only: 1 / 11
    two = [_frame([("Car", 0.0, 20.0, 1.0, 80), ("Car", 10.0, 20.0, 1.0, 80), ("Van", 20.0, 20.0, 1.0, 80), ("Car", 30.0, 20.0, 1.0, 30)])]
    one = [_frame([("Car", 0.05, 20.0, 0.9, 80), ("Car", 20.0, 20.0, 0.95, 80), ("Car", 30.0, 20.0, 0.97, 30)])]
    ap, counted = average_precision(two, one, "car", 0.5)
    assert counted == 2 and ap == pytest.approx(100 / 11)
    # the corridor: a car 30 m ahead or 5 m aside does not count
    assert average_precision([_frame([("Car", 5.0, 10.0, 1.0, 80), ("Car", 0.0, 30.0, 1.0, 80)])], [_frame([])], "car", 0.5, "bev", Filter(corridor=CORRIDOR))[1] == 0
    # shifted by half a length: IoU 1/3, below 0.5
    assert average_precision(truth, [_frame([("Car", 10.0 * k + 2.0, 20.0, 1.0, 80) for k in range(80)])], "car", 0.5)[0] == 0.0


def test_a_data_sets_van_is_written_as_a_van_and_neither_counted_nor_missed_as_a_car():
    # aiMotive labels VAN apart from CAR: its truth line says Van, so a car detection on it is neither a hit nor a
    # false car, and a missed van costs the cars nothing
    from caal.boxes.ap import FrameBoxes, average_precision
    from caal.boxes.evaluate import level_box
    from caal.io.boxes import Box3D

    rotation = np.eye(3)
    truth_boxes = [Box3D(np.array([15.0, 0.0, 0.5]), np.array([6.0, 2.1, 2.6]), rotation, "VAN"),
                   Box3D(np.array([15.0, 5.0, 0.5]), np.array([4.2, 1.8, 1.5]), rotation, "CAR")]
    levelled = [level_box(b, k + 1) for k, b in enumerate(truth_boxes)]
    assert [b.class_name for b in levelled] == ["van", "car"]
    lines = [kitti_box_line(b, T_CAM_RADAR, K, DIST, IMAGE) for b in levelled]
    assert [line.split()[0] for line in lines] == ["Van", "Car"]
    import tempfile
    from pathlib import Path

    def frame_of(text_lines):
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "f.txt"
            path.write_text("".join(line + "\n" for line in text_lines))
            return FrameBoxes.from_rows(read_kitti_rows(path))

    found_car = FittedBox(np.array([15.05, 5.0, 0.5]), np.array([4.2, 1.8, 1.5]), 0.0, "car", 1, 0.9)
    on_van = FittedBox(np.array([15.05, 0.0, 0.5]), np.array([6.0, 2.1, 2.6]), 0.0, "car", 2, 0.95)
    truth = [frame_of(lines)]
    for detections in ([found_car], [found_car, on_van]):
        ap, counted = average_precision(truth, [frame_of([kitti_box_line(b, T_CAM_RADAR, K, DIST, IMAGE) for b in detections])], "car", 0.5)
        assert counted == 1 and ap == pytest.approx(100 / 11)  # one car, found: the devkit's 1 / 11 (a single threshold)


def test_evaluate_prints_the_boxes_ap(box_dataset, tmp_path, capsys):
    from caal.cli import main

    out = tmp_path / "labels"
    assert main(["label", str(box_dataset), "--format", "vod", "--masks", str(box_dataset / "masks"), "--out", str(out), "--quiet", "--fit-boxes"]) == 0
    capsys.readouterr()
    assert main(["evaluate", str(box_dataset), "--format", "vod", "--pred", str(out), "--masks", str(box_dataset / "masks")]) == 0
    text = capsys.readouterr().out
    row = next(line for line in text.splitlines() if line.startswith("| entire | Car |"))
    counted, bev, d3 = (float(v) for v in row.split("|")[3:6])
    assert counted > 10 and bev > 20 and d3 > 20


def test_boxes_along_a_track_share_one_size_and_take_its_heading():
    # a car driving along the radar's x axis at 6 m/s past a parked radar, 8 frames: per frame a dozen noisy
    # points and its mask; along its track every box has the track's one size and heads along the track
    from caal.io.masks import encode_masks_json, masks_from_entries
    from caal.model import CameraModel, RigCalibration
    from caal.temporal.boxes import track_boxes
    from caal.temporal.refine import FrameLabels

    rng = np.random.default_rng(4)
    size, yaw = np.array([4.4, 1.8, 1.5]), 0.0
    rig = RigCalibration(CameraModel(K, DIST, *IMAGE), T_CAM_RADAR)
    frames, masks, truth = [], [], []
    for k in range(8):
        centre = np.array([14.0 + 0.6 * k, -3.0, 0.0])
        points, bbox = _seen(centre, size, yaw, rng)
        mask = np.zeros(IMAGE[::-1], np.uint8)
        u0, v0, u1, v1 = np.clip(bbox.astype(int), 0, [IMAGE[0] - 1, IMAGE[1] - 1, IMAGE[0] - 1, IMAGE[1] - 1])
        mask[v0 : v1 + 1, u0 : u1 + 1] = 1
        masks.append(masks_from_entries(encode_masks_json([mask], [1], ["car"], [0.9]), IMAGE))
        n = len(points)
        frames.append(FrameLabels(points, None, np.ones(n, np.int64), np.ones(n, np.int64), None, np.full(n, 7), np.eye(4)))
        truth.append(centre)
    velocities = [{7: np.array([6.0, 0.0])} for _ in range(8)]
    boxes = track_boxes(frames, masks, [rig] * 8, [IMAGE] * 8, np.arange(8) * 0.1, velocities, {1: "car"})
    assert all(len(b) == 1 and b[0].track_id == 7 and b[0].heading_from == "track" for b in boxes)
    sizes = np.array([b[0].size_m for b in boxes])
    assert np.ptp(sizes, axis=0).max() < 0.1  # one size (held within its sigma)
    assert all(abs(b[0].yaw_rad) < np.radians(3) for b in boxes)
    assert np.median([np.linalg.norm(b[0].centre_m[:2] - c[:2]) for b, c in zip(boxes, truth)]) < 0.4


def test_the_review_recording_holds_the_boxes_as_written(box_dataset, tmp_path):
    pytest.importorskip("rerun", reason="the view extra (rerun-sdk) is not installed")
    from rerun.chunk import RrdReader

    from caal.cli import main

    labels, out = tmp_path / "labels", tmp_path / "review.rrd"
    assert main(["label", str(box_dataset), "--format", "vod", "--masks", str(box_dataset / "masks"), "--out", str(labels), "--quiet", "--fit-boxes"]) == 0
    assert main(["view", str(box_dataset), "--format", "vod", "--labels", str(labels), "--masks", str(box_dataset / "masks"), "--out", str(out)]) == 0
    centres = {}
    for chunk in RrdReader(str(out)).store().stream():
        if str(chunk.entity_path) == "/world/radar/boxes":
            batch = chunk.to_record_batch()
            column = next((n for n in batch.schema.names if n.endswith("Boxes3D:centers")), None)
            if column is not None:
                for frame, value in zip(batch.column("frame").to_pylist(), batch.column(column).to_pylist()):
                    centres[frame] = value
    frame_ids = sorted(p.stem for p in (labels / "boxes").glob("*.json"))
    written = [[b["centre_m"] for b in json.loads((labels / "boxes" / f"{f}.json").read_text())["boxes"]] for f in frame_ids]
    assert centres and all(np.allclose(centres[k], written[k], atol=1e-4) for k in centres)
    assert len(centres) == sum(bool(w) for w in written)


def test_a_pedestrians_returns_from_all_through_its_body_centre_its_box():
    # a pedestrian 15 m ahead: its returns spread through the body (not on a face); with the class's depth 0.5
    # the box is centred on them, with depth 0 (a car's skin) it would sit a quarter of its depth too far
    from dataclasses import replace

    rng = np.random.default_rng(5)
    centre, size = np.array([15.0, 1.0, -0.3]), np.array([0.6, 0.5, 1.7])
    points = centre + rng.uniform(-0.5, 0.5, (10, 3)) * size
    _, bbox = _seen(centre, size, 0.0, rng)
    prior = DEFAULT_SIZE_PRIORS["pedestrian"]
    fit = lambda p: fit_boxes([{"points": points, "bbox_px": bbox, "prior": p}], IMAGE, K, DIST, T_CAM_RADAR)[0]  # noqa: E731
    body, skin = fit(prior), fit(replace(prior, depth=0.0))
    assert prior.depth == 0.5 and DEFAULT_SIZE_PRIORS["car"].depth == 0.0
    assert np.linalg.norm(body.centre_m[:2] - centre[:2]) < 0.12 < np.linalg.norm(skin.centre_m[:2] - centre[:2])


def test_a_point_at_the_radar_itself_does_not_spoil_the_fit():
    # a driver's padding point (0, 0, 0) in a car's instance: left out, the box as without it; an instance of
    # such points only gets no box from frame_boxes
    from caal.boxes.fit import frame_boxes
    from caal.io.masks import encode_masks_json, masks_from_entries

    rng = np.random.default_rng(9)
    centre, size = np.array([20.0, -2.0, 0.0]), np.array([4.2, 1.8, 1.5])
    points, bbox = _seen(centre, size, 0.1, rng)
    prior = DEFAULT_SIZE_PRIORS["car"]
    clean = fit_boxes([{"points": points, "bbox_px": bbox, "prior": prior}], IMAGE, K, DIST, T_CAM_RADAR)[0]
    padded = fit_boxes([{"points": np.vstack([points, np.zeros((1, 3))]), "bbox_px": bbox, "prior": prior}], IMAGE, K, DIST, T_CAM_RADAR)[0]
    assert np.allclose(clean.centre_m, padded.centre_m) and np.all(np.isfinite(padded.sigma["centre_m"]))
    mask = np.zeros(IMAGE[::-1], np.uint8)
    mask[500:540, 900:940] = 1
    masks = masks_from_entries(encode_masks_json([mask, mask], [1, 2], ["car", "car"], [0.9, 0.9]), IMAGE)
    xyz = np.vstack([points, np.zeros((2, 3))])
    instance = np.concatenate([np.ones(len(points), np.int64), [2, 2]])
    boxes = frame_boxes(xyz, instance, {1: "car", 2: "car"}, masks, IMAGE, K, DIST, T_CAM_RADAR)
    assert [b.instance_id for b in boxes] == [1]


def test_an_instance_takes_the_class_most_of_its_points_carry():
    # hand-counted: instance 5 has two truck points to one car; instance 7 one car and one pedestrian (a tie:
    # the lower class id); unlabeled points and an unknown class id
    from caal.labeling.classes import instance_class_names

    classes, instances = np.array([1, 2, 2, 1, 3, 3, 0, 9]), np.array([5, 5, 5, 7, 7, 0, 0, 8])
    assert instance_class_names(classes, instances, {1: "car", 2: "truck", 3: "pedestrian"}) == {5: "truck", 7: "car", 8: "other"}
    assert instance_class_names(classes, np.zeros(8, int), {1: "car"}) == {}
