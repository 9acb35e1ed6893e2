"""The drive simulator with time: its truth checked against physics (poses vs velocities, static Doppler vs the
radar's own motion, boxes vs the tracks' motion), and its masks failing as a per-frame segmenter does."""

from dataclasses import replace

import numpy as np
import pytest

from caal.io.masks import masks_from_entries
from caal.sim.drive import DriveSpec, simulate_drive
from caal.sim.labeling_scene import CLASS_NAMES, LabelingSceneSpec

#: a half-size image keeps the drives fast; 2 s at 13 Hz
SMALL = DriveSpec(duration_s=2.0, scene=LabelingSceneSpec(image_size=(968, 608), focal_px=748.0))


@pytest.fixture(scope="module")
def drive():
    return simulate_drive(4, SMALL)


def _yaw(T):
    return np.arctan2(T[1, 0], T[0, 0])


def test_the_radars_poses_follow_its_velocity_and_yaw_rate(drive):
    frames = drive.frames
    assert len(frames) == 26
    for a, b in zip(frames, frames[1:]):
        dt = (b.stamp_ns - a.stamp_ns) / 1e9
        assert dt == pytest.approx(1 / 13, abs=1e-6)
        # the mean of the two frames' velocities (world axes) carries the radar from one pose to the next
        v_world = (a.T_world_radar[:3, :3] @ a.velocity_radar_mps + b.T_world_radar[:3, :3] @ b.velocity_radar_mps) / 2
        moved = b.T_world_radar[:3, 3] - a.T_world_radar[:3, 3]
        assert np.linalg.norm(moved[:2] - v_world[:2] * dt) < 0.01 * np.linalg.norm(moved) + 0.005
        turn = np.angle(np.exp(1j * (_yaw(b.T_world_radar) - _yaw(a.T_world_radar))))
        assert turn == pytest.approx((a.yaw_rate_rad_s + b.yaw_rate_rad_s) / 2 * dt, abs=2e-4)
    # a turning ego moves its front-bumper radar sideways: the lever arm is in the radar's velocity
    k = int(np.argmax([abs(f.yaw_rate_rad_s) for f in frames]))
    assert frames[k].velocity_radar_mps[1] == pytest.approx(3.6 * frames[k].yaw_rate_rad_s, rel=1e-6)


def test_static_returns_doppler_is_the_radars_own_motion(drive):
    # least squares over the static points (ego-compensated Doppler ~ 0): v_r = -los . v_radar
    for frame in drive.frames[::5]:
        xyz, raw, compensated = frame.columns[:, :3].astype(float), frame.columns[:, 4], frame.columns[:, 5]
        static = (frame.track_id == 0) & (np.abs(compensated) < 0.3)
        assert static.sum() > 50
        los = xyz[static] / np.linalg.norm(xyz[static], axis=1)[:, None]
        fitted, *_ = np.linalg.lstsq(-los, raw[static], rcond=None)
        assert np.linalg.norm(fitted[:2] - frame.velocity_radar_mps[:2]) < 0.1


def test_tracks_keep_their_ids_and_move_as_their_velocities_say(drive):
    seen = {}
    for a, b in zip(drive.frames, drive.frames[1:]):
        dt = (b.stamp_ns - a.stamp_ns) / 1e9
        for track_id, box in a.boxes.items():
            world_a = a.T_world_radar[:3, :3] @ box.center_m + a.T_world_radar[:3, 3]
            world_b = b.T_world_radar[:3, :3] @ b.boxes[track_id].center_m + b.T_world_radar[:3, 3]
            v_a = a.T_world_radar[:3, :3] @ a.velocities_radar_mps[track_id]
            v_b = b.T_world_radar[:3, :3] @ b.velocities_radar_mps[track_id]
            assert np.linalg.norm(world_b - world_a - (v_a + v_b) / 2 * dt) < 0.002
    inside = []
    for frame in drive.frames:
        for track_id in np.unique(frame.track_id[frame.track_id > 0]):
            points = frame.columns[frame.track_id == track_id, :3]
            inside.extend(frame.boxes[int(track_id)].contains(points, 0.6))
            seen[int(track_id)] = seen.get(int(track_id), 0) + 1
    # measured points scatter by the radar's noise (0.8 deg in elevation, 0.8 m at 60 m): most stay near their box
    assert np.mean(inside) >= 0.8
    assert max(seen.values()) >= 20  # one object seen over most of the drive, under one id


def test_masks_have_per_frame_ids_and_a_segmenters_failures():
    spec = replace(SMALL, miss_start_probability=0.25, fragment_probability=0.3, class_confusion_probability=0.0)
    drive = simulate_drive(9, spec)
    ids_of_track, missed, fragments = {}, 0, 0
    for frame in drive.frames:
        masks = masks_from_entries(frame.masks, spec.scene.image_size)
        assert sorted(masks.ids) == list(range(1, len(masks) + 1))
        owners = [frame.mask_track_ids[int(i)] for i in masks.ids]
        for mask_id, owner, label in zip(masks.ids, owners, masks.labels):
            if owner:
                ids_of_track.setdefault(owner, set()).add(int(mask_id))
                assert label == next(t.class_name for t in drive.tracks if t.track_id == owner)  # no confusion asked
        fragments += len(owners) - len(set(owners) - {0}) - owners.count(0)
        visible = {int(t) for t in np.unique(frame.track_id) if t and (frame.track_id == t).sum() >= 5}
        missed += len(visible - set(owners))
    assert max(len(v) for v in ids_of_track.values()) >= 3  # one object, several ids over the drive
    assert missed >= 5 and fragments >= 5


def test_class_confusion_and_reproducibility():
    spec = replace(SMALL, duration_s=1.0, class_confusion_probability=1.0)
    one, two = simulate_drive(2, spec), simulate_drive(2, spec)
    assert all(np.array_equal(a.columns, b.columns) and a.masks == b.masks for a, b in zip(one.frames, two.frames))
    classes = {t.track_id: t.class_name for t in one.tracks}
    frame = one.frames[0]
    masks = masks_from_entries(frame.masks, spec.scene.image_size)
    labelled = [(label, classes[frame.mask_track_ids[int(i)]]) for i, label in zip(masks.ids, masks.labels) if frame.mask_track_ids[int(i)]]
    assert labelled and all(label != truth and label in CLASS_NAMES for label, truth in labelled)


def test_ego_velocity_from_doppler_and_its_covariance_on_a_drive(drive):
    # caal.ego_motion on every scan: the radar's velocity against the drive's truth, inside its own covariance
    from scipy.stats import chi2

    from caal.ego_motion import estimate_ego_velocity

    errors, inside = [], []
    for frame in drive.frames:
        ego = estimate_ego_velocity(frame.columns[:, :3], frame.columns[:, 4])
        error = ego.velocity_radar_mps[:2] - frame.velocity_radar_mps[:2]
        errors.append(np.linalg.norm(error))
        inside.append(error @ np.linalg.solve(ego.covariance_mps2[:2, :2], error) <= chi2.ppf(0.99, 2))
        assert 0.5 < ego.static_share <= 1.0
    assert np.median(errors) < 0.03 and max(errors) < 0.1
    assert np.mean(inside) >= 0.9


def test_yaw_rate_from_registering_consecutive_scans(drive):
    from caal.temporal.ego_motion import scan_motions

    motions = scan_motions([(f.stamp_ns, f.columns[:, :3].astype(float), f.columns[:, 4].astype(float)) for f in drive.frames])
    assert motions[0].yaw_rate_rad_s is None and all(m.velocity is not None for m in motions)
    estimated = np.degrees([m.yaw_rate_rad_s for m in motions[1:]])
    true = np.degrees([(a.yaw_rate_rad_s + b.yaw_rate_rad_s) / 2 for a, b in zip(drive.frames, drive.frames[1:])])
    assert np.ptp(true) > 2.0  # the drive turns both ways or changes its turn: the estimate must follow
    assert np.median(np.abs(estimated - true)) < 1.0
    assert np.corrcoef(estimated, true)[0, 1] > 0.8


def test_registration_finds_the_yaw_from_a_wrong_prediction_and_along_the_chord():
    # hand-made: static scatterers seen from a radar that turns by 1.5 deg while moving 2 m along the chord of
    # the turn; started from the right yaw, from a wrong prediction (0: the turn began) and without one, the
    # yaw found is the true one
    from caal.temporal.ego_motion import _rotation_z, yaw_between

    rng = np.random.default_rng(3)
    previous_xy = np.column_stack([rng.uniform(5, 50, 200), rng.uniform(-25, 25, 200)])
    yaw, straight = np.radians(1.5), np.array([2.0, 0.0])
    chord = _rotation_z(yaw / 2) @ straight  # the current radar's position in the previous frame
    current_xy = (previous_xy - chord) @ _rotation_z(yaw)  # the same points in the current frame (R^T (p - t))
    current_xy += rng.normal(0, 0.03, current_xy.shape)
    for predicted in (yaw, 0.0, None):
        found, sigma = yaw_between(previous_xy, current_xy, straight, predicted_rad=predicted)
        assert abs(np.degrees(found - yaw)) < 0.01 and 0 < np.degrees(sigma) < 0.01
    # the chord matters: a registration that took the straight translation as it is would be off
    off, _ = yaw_between(previous_xy, (previous_xy - straight) @ _rotation_z(yaw), straight, predicted_rad=yaw)
    assert abs(np.degrees(off - yaw)) > 0.01


def test_simulate_drive_writes_a_bag_that_caal_labels(tmp_path, capsys):
    import json

    from caal.cli import main
    from caal.io.labels import read_label_file

    assert main(["simulate", "drive", "--bag", str(tmp_path / "d.bag"), "--seconds", "1", "--quiet"]) == 2  # needs --out too
    assert "--out" in capsys.readouterr().err and not (tmp_path / "d.bag").exists()
    assert main(["simulate", "drive", "--bag", str(tmp_path / "d.bag"), "--out", str(tmp_path / "d"), "--seconds", "1", "--seed", "3", "--quiet"]) == 0
    truth = tmp_path / "d" / "truth"
    ego = np.loadtxt(truth / "ego.csv", delimiter=",", skiprows=1)
    assert ego.shape == (13, 21)
    # the written ego motion is the drive's own: positions advance by the velocity (world axes) times the period
    velocity_world = np.einsum("kij,kj->ki", ego[:, 1:17].reshape(-1, 4, 4)[:, :3, :3], ego[:, 17:20])
    steps = np.diff(ego[:, [4, 8]], axis=0)
    assert np.allclose(steps, (velocity_world[1:, :2] + velocity_world[:-1, :2]) / 2 / 13.0, atol=0.01)
    stamps = [line.split(",")[0] for line in (truth / "ego.csv").read_text().splitlines()[1:]]  # ns: exact as text, not as floats
    for stamp in stamps:
        boxes = json.loads((truth / "boxes" / f"{stamp}.json").read_text())
        assert boxes and all(b["class"] and len(b["center_m"]) == 3 for b in boxes)
    assert len(list((truth / "mask_tracks").glob("*.json"))) == 13
    assert main(["label", str(tmp_path / "d.bag"), "--masks", str(tmp_path / "d" / "masks"), "--calibration", str(tmp_path / "d" / "calibration"),
                 "--out", str(tmp_path / "labels"), "--tracks", "--quiet"]) == 0
    assert "tracked" in capsys.readouterr().out
    labels = sorted((tmp_path / "labels").glob("*.label"))
    assert len(labels) == 13
    _, instance = read_label_file(labels[5])
    _, true_track = read_label_file(truth / labels[5].name)
    assert (instance > 0).sum() > 0 and len(instance) == len(true_track)
    # over time: a track id per point, stable where the truth's is (the mask ids change every frame)
    pairs, per_frame, written = set(), set(), set()
    for label in labels:
        tracks = np.fromfile(label.with_suffix(".track"), dtype="<u4")
        written |= set(tracks[tracks > 0].tolist())
        _, instance = read_label_file(label)
        _, true_track = read_label_file(truth / label.name)
        assert len(tracks) == len(instance) and np.array_equal(tracks > 0, instance > 0)
        pairs |= {(int(t), int(k)) for t, k in zip(true_track, tracks) if t and k}
        per_frame |= {(int(t), int(i), label.stem) for t, i in zip(true_track, instance) if t and i}
    objects = {t for t, _ in pairs}
    assert len(pairs) < len({(t, i) for t, i, _ in per_frame}) and len(pairs) <= 2 * len(objects)
    rows = [json.loads(line) for line in (tmp_path / "labels" / "tracks.jsonl").read_text().splitlines()]
    assert {r["id"] for r in rows} == written and all(r["frames"][0]["frame_id"] == r["first_frame"] for r in rows)
    ego_rows = [json.loads(line) for line in (tmp_path / "labels" / "ego_motion.jsonl").read_text().splitlines()]
    assert [r["stamp_ns"] for r in ego_rows] == [int(s) for s in stamps]
    assert all(abs(r["velocity_mps"][0] - v) < 0.1 for r, v in zip(ego_rows, ego[:, 17]))


def _truth_detections(frame, rng=None, drop=0.0):
    """One detection per true object of a drive frame (the truth's points: the tracker alone is tested), some dropped."""
    from caal.temporal.tracker import Detection

    detections = []
    for track_id in np.unique(frame.track_id[frame.track_id > 0]):
        points = frame.columns[frame.track_id == track_id, :3].astype(float)
        if len(points) < 2 or (rng is not None and rng.uniform() < drop):
            continue
        centre = np.median(points, axis=0)
        world = frame.T_world_radar[:3, :3] @ centre + frame.T_world_radar[:3, 3]
        name = CLASS_NAMES[frame.class_index[frame.track_id == track_id][0] - 1]
        detections.append(Detection(world[:2], name, len(points), int(track_id), float(np.linalg.norm(centre))))
    return detections


@pytest.mark.parametrize("drop", [0.0, 0.25])
def test_tracker_keeps_one_id_per_object_through_missed_frames(drop):
    # the true objects' points as detections (a quarter of them missing at random): each object keeps its track id
    from caal.temporal.tracker import Tracker

    drive = simulate_drive(7, DriveSpec(duration_s=6.0, masks=False))
    tracker, rng, ids_of = Tracker(), np.random.default_rng(1), {}
    for frame in drive.frames:
        for true_id, track_id in tracker.step(frame.stamp_ns / 1e9, _truth_detections(frame, rng, drop)).items():
            ids_of.setdefault(true_id, []).append(track_id)
    switches = sum(sum(a != b for a, b in zip(ids, ids[1:])) for ids in ids_of.values())
    detections = sum(len(ids) for ids in ids_of.values())
    assert detections > 150 and switches <= 2
    assert tracker._next_id - 1 <= len(ids_of) + 2  # about one track per object


def test_dead_reckoned_poses_follow_the_drive(drive):
    # velocity from Doppler and yaw from registration, integrated: over the 2 s drive (about 20 m) the radar's
    # estimated track stays within a metre and a degree of the truth
    from caal.temporal.ego_motion import integrate_poses, scan_motions

    stamps = [f.stamp_ns for f in drive.frames]
    poses = integrate_poses(stamps, scan_motions([(f.stamp_ns, f.columns[:, :3].astype(float), f.columns[:, 4].astype(float)) for f in drive.frames]))
    first = np.linalg.inv(drive.frames[0].T_world_radar)
    true = np.array([first @ f.T_world_radar for f in drive.frames])
    travelled = np.linalg.norm(true[-1, :2, 3])
    assert travelled > 8.0
    assert np.max(np.linalg.norm(poses[:, :2, 3] - true[:, :2, 3], axis=1)) < 0.05 * travelled
    yaw_error = np.degrees(np.arctan2(poses[:, 1, 0], poses[:, 0, 0]) - np.arctan2(true[:, 1, 0], true[:, 0, 0]))
    assert np.max(np.abs(yaw_error)) < 1.0


def test_track_instances_gives_each_point_its_objects_track(drive):
    # per-frame instance ids renumbered at random every frame (as a segmenter's are), poses from the truth:
    # every point of one object gets one track id over the drive, and different objects different ones
    from caal.temporal.tracker import track_instances

    rng = np.random.default_rng(0)
    frames = []
    for frame in drive.frames:
        renumber = np.concatenate([[0], rng.permutation(np.arange(1, 50))])
        instance = renumber[frame.track_id]
        classes = {int(renumber[t]): CLASS_NAMES[frame.class_index[frame.track_id == t][0] - 1] for t in np.unique(frame.track_id) if t}
        frames.append((frame.stamp_ns, frame.columns[:, :3], instance, classes, frame.T_world_radar))
    per_point, tracker = track_instances(frames, min_points=2)
    pairs = set()
    for frame, tracks in zip(drive.frames, per_point):
        assert len(tracks) == len(frame.track_id) and not tracks[frame.track_id == 0].any()
        pairs |= {(int(t), int(k)) for t, k in zip(frame.track_id, tracks) if t and k}
    truth_ids, track_ids = {t for t, _ in pairs}, {k for _, k in pairs}
    assert len(pairs) <= len(truth_ids) + 1 and len(track_ids) >= len(truth_ids) - 1  # one to one, one slip at most


def test_yaw_rate_sigma_is_honest(drive):
    # the registration's sigma against the truth on a drive the scale was not measured on (tuning: seeds 4-6, 4 s
    # without masks, whose scans differ from this drive's: the masks draw from the same generator)
    from caal.temporal.ego_motion import scan_motions

    motions = scan_motions([(f.stamp_ns, f.columns[:, :3].astype(float), f.columns[:, 4].astype(float)) for f in drive.frames])
    z = [(m.yaw_rate_rad_s - (a.yaw_rate_rad_s + b.yaw_rate_rad_s) / 2) / m.yaw_rate_sigma_rad_s for m, a, b in zip(motions[1:], drive.frames, drive.frames[1:])]
    assert 0.6 < np.sqrt(np.mean(np.square(z))) < 1.6


@pytest.mark.parametrize("flag", ["--tracks", "--temporal"])
def test_tracks_need_time_stamps(tmp_path, capsys, flag):
    from caal.cli import main
    from caal.sim.labeling_scene import simulate_labeling_dataset

    data = simulate_labeling_dataset(tmp_path / "vod", 1, LabelingSceneSpec(num_frames=2), progress=False)
    code = main(["label", str(data), "--masks", str(data / "masks"), "--out", str(tmp_path / "labels"), flag, "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and f"{flag} needs a recording or a bag" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "labels").exists()


def test_boundary_error_equals_the_whole_images_dilation_and_erosion():
    """boundary_error works on the mask's box and a margin: the same pixels as cv2 on the whole image, for masks
    inside the image and touching its edges, grown and shrunk."""
    import cv2

    from caal.sim.labeling_scene import boundary_error

    draws = np.random.default_rng(11)
    cases = 0
    for _ in range(60):
        mask = np.zeros((90, 130), np.uint8)
        centre = (int(draws.integers(-10, 140)), int(draws.integers(-10, 100)))
        cv2.ellipse(mask, centre, (int(draws.integers(3, 40)), int(draws.integers(3, 40))), float(draws.uniform(0, 180)), 0, 360, 1, -1)
        area = int(draws.integers(400, 90000))  # the radius scales with sqrt(area): up to ~+-15 px here
        seed = int(draws.integers(1 << 30))
        radius = int(round(np.random.default_rng(seed).normal(0.0, 0.02) * np.sqrt(area)))
        got = boundary_error(mask, area, np.random.default_rng(seed))
        if radius:
            kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * abs(radius) + 1, 2 * abs(radius) + 1))
            expected = cv2.dilate(mask, kernel) if radius > 0 else cv2.erode(mask, kernel)
            cases += 1
        else:
            expected = mask
        assert got.dtype == np.uint8 and got.shape == mask.shape
        assert np.array_equal(got, expected), (centre, radius)
    assert cases > 40


def test_mask_picture_paints_each_masks_pixels_in_order():
    """The labeling bag's picture: every mask's pixels (decoded the plain way) take its shade, a later mask over
    an earlier one; the rest is sky and road."""
    import cv2

    from caal.io.masks import encode_masks_json, masks_from_entries
    from caal.sim.bags import _mask_picture

    size = (120, 80)
    masks = []
    for centre, axes in (((30, 40), (20, 15)), ((45, 45), (15, 25)), ((118, 79), (10, 10)), ((0, 0), (6, 9))):
        m = np.zeros((80, 120), np.uint8)
        cv2.ellipse(m, centre, axes, 0, 0, 360, 1, -1)
        masks.append(m)
    entries = encode_masks_json(masks, [1, 2, 3, 4], ["car"] * 4, [0.9] * 4)
    picture = _mask_picture(entries, size)
    expected = np.full((80, 120, 3), 150, np.uint8)
    expected[:40] = (200, 180, 160)
    decoded = masks_from_entries(entries, size)
    for j in range(len(masks)):
        expected[decoded.decode(j) > 0] = 60 + 15 * j
    assert np.array_equal(picture, expected)
    assert np.array_equal(_mask_picture([], size)[60, 10], [150, 150, 150])
