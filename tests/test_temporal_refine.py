"""Temporal refinement (caal.temporal.refine, caal label --temporal): a hand-made drive whose every change is
known, a simulated drive scored against its truth, and the command's outputs."""

import json

import numpy as np
import pytest

from caal.temporal.refine import FrameLabels, RefineConfig, refine_drive
from caal.temporal.tracker import track_instances

CLASS_IDS = {"unlabeled": 0, "car": 1, "pedestrian": 2, "truck": 4}
NAMES = {v: k for k, v in CLASS_IDS.items()}
CAR_OFFSETS = np.array([[-1.0, -0.8, 0.5], [-1.0, 0.8, 0.5], [1.0, -0.8, 0.7], [1.0, 0.8, 0.7]])


def _hand_made_drive():
    """Nine scans at 10 Hz, the radar still (identity poses): a car driving away along x at 5 m/s (four points
    about its centre, 20 m ahead), a clutter point 6 m beside it, a point near the car moving against it.

    Per-frame labels: the car is instance 1 ("car"), except frame 2 (labeled "truck"), frame 4 (missed by the
    segmenter: unlabeled), frame 6 (split into instances 1 and 2); a one-frame false "pedestrian" instance 3
    in frame 4 at 30 m to the left."""
    frames = []
    for k in range(9):
        centre = np.array([20.0 + 0.5 * k, 0.0, 0.0])
        xyz = np.vstack([centre + CAR_OFFSETS, centre + [0.0, 6.0, 0.6], centre + [0.3, 1.0, 0.6], [5.0, 30.0, 0.5]])
        ray = xyz / np.linalg.norm(xyz, axis=1)[:, None]
        radial = ray @ [5.0, 0.0, 0.0]  # the car's own radial speed (ego still: compensated = raw)
        radial[4], radial[6] = 0.0, 0.0  # clutter is static
        radial[5] = ray[5] @ [-6.0, 0.0, 0.0]  # near the car, moving the other way
        instance = np.array([1, 1, 1, 1, 0, 0, 0])
        class_id = np.array([1, 1, 1, 1, 0, 0, 0])
        if k == 2:
            class_id[:4] = CLASS_IDS["truck"]
        if k == 4:
            instance[:4], class_id[:4] = 0, 0
            instance[6], class_id[6] = 3, CLASS_IDS["pedestrian"]
        if k == 6:
            instance[2:4] = 2
        frames.append((int(k * 1e8), xyz, instance, class_id, radial))
    return frames


def test_refinement_fills_joins_votes_and_drops_as_the_tracks_say():
    raw = _hand_made_drive()
    tracker_frames = [(stamp, xyz, instance, {int(i): NAMES[int(class_id[instance == i][0])] for i in np.unique(instance) if i}, np.eye(4))
                      for stamp, xyz, instance, class_id, _ in raw]
    tracked, tracker = track_instances(tracker_frames)
    frames = [FrameLabels(xyz, radial, class_id, instance, np.full(len(xyz), 0.95), t, np.eye(4))
              for (_, xyz, instance, class_id, radial), t in zip(raw, tracked)]
    config = RefineConfig()
    refined, fills, gone = refine_drive(frames, tracker.ended + tracker.tracks, CLASS_IDS, config)
    car_track = int(tracked[0][0])
    # the missed frame: the car's four points filled as one new instance of its track, class car, lower confidence;
    # the clutter beside it (6 m) and the point moving against it (its Doppler disagrees) stay background
    frame = refined[4]
    filled = frame.instance_id[:4]
    assert len(set(filled.tolist())) == 1 and filled[0] not in (0, 3)
    assert np.all(frame.class_id[:4] == CLASS_IDS["car"]) and np.all(frame.track_id[:4] == car_track)
    assert np.allclose(frame.confidence[:4], config.filled_confidence)
    assert frame.instance_id[4] == 0 and frame.instance_id[5] == 0
    assert [f.frame_index for f in fills if f.track_id == car_track] == [4]
    assert np.allclose(fills[0].centre_m, [22.0, 0.0], atol=0.3)  # between frames 3 and 5
    # the split frame: both halves one instance of the car's track
    assert np.all(refined[6].instance_id[:4] == 1) and np.all(refined[6].track_id[:4] == car_track)
    # class by the track's vote (seven frames car, one truck)
    assert np.all(refined[2].class_id[:4] == CLASS_IDS["car"])
    # the one-frame pedestrian: back to the background, and its track is gone from the list
    assert refined[4].instance_id[6] == 0 and refined[4].class_id[6] == 0
    assert np.isclose(refined[4].confidence[6], config.dropped_confidence)
    assert int(tracked[4][6]) in gone and car_track not in gone
    kinds = {e["kind"] for r in refined for e in r.events}
    assert kinds == {"filled", "merged", "class", "dropped"}
    # untouched elsewhere, and the inputs are not changed
    assert np.array_equal(refined[0].instance_id, raw[0][2]) and raw[4][2][0] == 0
    # with spurious instances kept, the pedestrian stays
    kept, _, _ = refine_drive(frames, tracker.ended + tracker.tracks, CLASS_IDS, RefineConfig(spurious="keep"))
    assert kept[4].instance_id[6] == 3


def test_refinement_is_better_than_per_frame_labels_on_a_simulated_drive():
    # against the drive's truth: objects the segmenter missed are recovered in many frames, the labels' instance
    # precision does not fall (poses and Doppler compensation from the radar, not from the truth)
    from caal.ego_motion import compensate
    from caal.io.masks import masks_from_entries
    from caal.labeling.classes import ClassMap
    from caal.labeling.methods import LABELING_METHODS
    from caal.metrics import match_instances
    from caal.model import LabelingFrame, RadarScan, RigCalibration
    from caal.sim.drive import DriveSpec, simulate_drive
    from caal.sim.labeling_scene import LabelingSceneSpec
    from caal.temporal.ego_motion import integrate_poses, scan_motions

    drive = simulate_drive(21, DriveSpec(duration_s=5.0, scene=LabelingSceneSpec(image_size=(968, 608), focal_px=748.0)))
    method, class_map = LABELING_METHODS.get("robust")(), ClassMap()
    config, names = method.config(None), class_map.names_by_id()
    rig, size = RigCalibration(drive.camera, drive.T_cam_radar_written), (drive.camera.width_px, drive.camera.height_px)
    motions = scan_motions([(f.stamp_ns, f.columns[:, :3].astype(float), f.columns[:, 4].astype(float)) for f in drive.frames])
    poses = integrate_poses([f.stamp_ns for f in drive.frames], motions)
    per_frame, tracker_frames = [], []
    for frame, pose in zip(drive.frames, poses):
        c = frame.columns.astype(float)
        scan = RadarScan.from_cartesian("f", frame.stamp_ns, c[:, :3], velocity_mps=c[:, 4], strength=c[:, 3], strength_kind="rcs_dbsm")
        labels = method.label(LabelingFrame("f", scan, rig, "f", size), masks_from_entries(frame.masks, size), config, class_map)
        instance = labels.instance_id.astype(np.int64)
        per_frame.append(labels)
        tracker_frames.append((frame.stamp_ns, c[:, :3], instance, {int(i): names[int(np.bincount(labels.class_id[instance == i]).argmax())] for i in np.unique(instance) if i}, pose))
    tracked, tracker = track_instances(tracker_frames)
    frames = [FrameLabels(f[1], compensate(f[1], fr.columns[:, 4], m.velocity.velocity_radar_mps), labels.class_id.astype(np.int64), f[2], labels.confidence, t, f[4])
              for f, fr, m, labels, t in zip(tracker_frames, drive.frames, motions, per_frame, tracked)]
    refined, _, _ = refine_drive(frames, tracker.ended + tracker.tracks, {v: k for k, v in names.items()})
    recovered = {"before": [], "after": []}
    matched = {"before": [0, 0], "after": [0, 0]}  # predicted instances matched (IoU > 0.5), predicted instances
    for frame, labels, r in zip(drive.frames, per_frame, refined):
        v = labels.valid
        truth = frame.track_id[v].astype(np.int64)
        shown = {t for t in frame.mask_track_ids.values() if t}
        missed = [int(t) for t in np.unique(truth) if t and t not in shown]
        for name, instance in (("before", labels.instance_id), ("after", r.instance_id)):
            pred = np.asarray(instance, np.int64)[v]
            matches = match_instances(pred, truth)
            ious = {t: iou for t, iou in matches.values()}
            recovered[name] += [ious.get(t, 0.0) > 0.5 for t in missed]
            matched[name][0] += sum(iou > 0.5 for _, iou in matches.values())
            matched[name][1] += len(np.unique(pred[pred > 0]))
    assert len(recovered["before"]) >= 20
    assert np.mean(recovered["after"]) >= np.mean(recovered["before"]) + 0.10
    precision = {name: m[0] / m[1] for name, m in matched.items()}
    assert precision["after"] >= precision["before"]


@pytest.fixture(scope="module")
def drive_bag(tmp_path_factory):
    from caal.cli import main

    folder = tmp_path_factory.mktemp("drive")
    assert main(["simulate", "drive", "--bag", str(folder / "d.mcap"), "--out", str(folder / "d"), "--seconds", "3", "--seed", "5", "--quiet"]) == 0
    return folder


def test_label_temporal_writes_refined_labels_beside_the_per_frame_ones(drive_bag, tmp_path, capsys):
    from caal.cli import main
    from caal.io.labels import read_label_file

    out = tmp_path / "labels"
    args = ["label", str(drive_bag / "d.mcap"), "--masks", str(drive_bag / "d" / "masks"), "--calibration", str(drive_bag / "d" / "calibration"),
            "--out", str(out), "--temporal", "--quiet", "--workers", "1"]
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert "refined with the tracks" in printed
    labels = sorted(out.glob("*.label"))
    assert len(labels) == 39 and len(list((out / "per_frame").glob("*.label"))) == 39
    events, changed = {}, 0
    for label in labels:
        sidecar = json.loads(label.with_suffix(".json").read_text())
        for event in sidecar["temporal"]["events"]:
            events[event["kind"]] = events.get(event["kind"], 0) + 1
        classes, instance = read_label_file(label)
        before_classes, before = read_label_file(out / "per_frame" / label.name)
        tracks = np.fromfile(label.with_suffix(".track"), dtype="<u4")
        assert len(tracks) == len(instance) and np.array_equal(tracks > 0, instance > 0)
        confidence = np.fromfile(label.with_suffix(".conf"), dtype="<f4")
        assert len(confidence) == len(instance)
        changed += int(np.count_nonzero((instance != before) | (classes != before_classes)))
        # what the sidecar lists is what differs from the per-frame labels
        listed = sum(e["points"] for e in sidecar["temporal"]["events"] if e["kind"] in ("filled", "dropped"))
        assert np.count_nonzero((instance > 0) != (before > 0)) == listed
    assert events.get("filled", 0) > 0 and changed > 0
    rows = [json.loads(line) for line in (out / "tracks.jsonl").read_text().splitlines()]
    assert any(f.get("filled") for r in rows for f in r["frames"])
    # every track id of the .track files is listed, in exactly the frames where it labels points
    where = {}
    for label in labels:
        for track_id in np.unique(np.fromfile(label.with_suffix(".track"), dtype="<u4")):
            if track_id:
                where.setdefault(int(track_id), set()).add(label.stem)
    assert {r["id"]: {f["frame_id"] for f in r["frames"]} for r in rows} == where
    assert (out / "report.md").exists() and "temporal refinement" in (out / "report.md").read_text()
    before = {p.name: p.read_bytes() for p in out.glob("*.label")}
    # a rerun resumes the per-frame labels and refines again to the same labels
    assert main(args) == 0
    assert "resumed: 39 of 39" in capsys.readouterr().out
    assert {p.name: p.read_bytes() for p in out.glob("*.label")} == before



def test_accumulated_points_land_on_their_objects_where_they_are_now():
    # a simulated drive with its true poses and velocities: an earlier scan's points of a moving object, moved by
    # the ego and by the object's own motion, lie in the object's box at the current scan; moved by the ego alone
    # (View-of-Delft's radar_5_scans) they trail behind it
    from caal.sim.drive import DriveSpec, simulate_drive
    from caal.temporal.accumulate import AccumulationScan, accumulate

    drive = simulate_drive(8, DriveSpec(duration_s=2.0, masks=False))
    scans, still = [], []
    for frame in drive.frames:
        velocity = {t: (frame.T_world_radar[:3, :3] @ v)[:2] for t, v in frame.velocities_radar_mps.items()}
        columns = frame.columns[:, :6].astype(np.float32)
        track = frame.track_id.astype(np.int64)
        scans.append(AccumulationScan(frame.stamp_ns, columns, (track > 0).astype(np.int64), track, track, frame.T_world_radar, velocity))
        still.append(AccumulationScan(frame.stamp_ns, columns, (track > 0).astype(np.int64), track, track, frame.T_world_radar, {}))
    index = len(scans) - 1
    current = drive.frames[index]
    inside = {"tracks": [], "ego only": []}
    for name, series in (("tracks", scans), ("ego only", still)):
        cloud, class_id, instance = accumulate(series, index, 5)
        assert cloud.shape[1] == 7 and len(class_id) == len(instance) == len(cloud)
        assert set(np.unique(cloud[:, 6])) == {0.0, -1.0, -2.0, -3.0, -4.0}
        n = current.columns.shape[0]
        assert np.allclose(cloud[:n, :6], current.columns[:, :6]) and np.array_equal(instance[:n], current.track_id)
        older = cloud[:, 6] < 0
        for t, box in current.boxes.items():
            moving = np.linalg.norm(current.velocities_radar_mps[t]) > 3.0
            mine = older & (instance == t)  # this scan's instance of the track (the track ids here)
            if moving and mine.sum() >= 5:
                inside[name].append(np.mean(box.contains(cloud[mine, :3], 0.3)))
    assert len(inside["tracks"]) >= 2
    assert np.mean(inside["tracks"]) > 0.9 and np.mean(inside["ego only"]) < np.mean(inside["tracks"]) - 0.2


def test_label_accumulate_writes_clouds_of_several_scans(drive_bag, tmp_path, capsys):
    from caal.cli import main
    from caal.io.labels import read_label_file

    out = tmp_path / "acc"
    args = ["label", str(drive_bag / "d.mcap"), "--masks", str(drive_bag / "d" / "masks"), "--calibration", str(drive_bag / "d" / "calibration"),
            "--out", str(out), "--quiet", "--workers", "1", "--accumulate", "3"]
    assert main(args) == 0
    assert "accumulated 3 scans" in capsys.readouterr().out
    stems = sorted(p.stem for p in out.glob("*.label"))
    assert sorted(p.stem for p in (out / "accumulated").glob("*.bin")) == stems
    sizes = [read_label_file(out / f"{s}.label")[0].size for s in stems]
    for k, stem in enumerate(stems):
        cloud = np.fromfile(out / "accumulated" / f"{stem}.bin", dtype="<f4").reshape(-1, 7)
        assert len(cloud) == sum(sizes[max(0, k - 2) : k + 1])  # this scan and the two before it
        assert len(read_label_file(out / "accumulated" / f"{stem}.label")[0]) == len(cloud)
    assert main(args[:-1] + ["1"]) == 2 and "--accumulate must be from 2 to 20" in capsys.readouterr().err


def test_ego_motion_over_runs_in_processes_is_the_one_pass_result(drive_bag, monkeypatch):
    # the drive cut into runs of 10 scans in two processes: every scan's velocity and yaw rate as in one pass
    import caal.temporal.pipeline as pipeline
    from caal.io.extrinsics import read_rig_calibration
    from caal.sources import open_source
    from caal.sources.base import SourceOptions

    source = open_source(drive_bag / "d.mcap", options=SourceOptions(calibration=read_rig_calibration(drive_bag / "d" / "calibration")))
    ids = source.frame_ids()
    one = pipeline.scan_motions_of(source, ids, workers=1)
    monkeypatch.setattr(pipeline, "_EGO_CHUNK", 10)
    runs = pipeline.scan_motions_of(source, ids, workers=2)
    assert list(runs) == ids and sum(m.yaw_rate_rad_s is not None for m in runs.values()) == len(ids) - 1
    for frame_id in ids:
        a, b = one[frame_id], runs[frame_id]
        assert np.array_equal(a.velocity.velocity_radar_mps, b.velocity.velocity_radar_mps)
        assert a.yaw_rate_rad_s == b.yaw_rate_rad_s and a.yaw_rate_sigma_rad_s == b.yaw_rate_sigma_rad_s


def test_odometry_poses_interpolate_and_chain_static_transforms():
    # hand-computed: halfway between the identity and (2 m ahead, turned 90 deg) lies 1 m ahead, turned 45 deg;
    # the radar 3.6 m ahead of base_link through a chain written in both directions
    from scipy.spatial.transform import Rotation

    from caal.temporal.odometry import Odometry, radar_poses, static_chain

    T1 = np.eye(4)
    T1[:3, :3], T1[0, 3] = Rotation.from_euler("z", 90, degrees=True).as_matrix(), 2.0
    odometry = Odometry(np.array([0, 1_000_000_000]), np.array([np.eye(4), T1]), "odom", "base_link")
    mid = odometry.poses_at([500_000_000])[0]
    assert np.allclose(mid[:3, 3], [1.0, 0.0, 0.0]) and np.isclose(Rotation.from_matrix(mid[:3, :3]).as_euler("zyx", degrees=True)[0], 45.0)
    T_base_mount, T_radar_mount = np.eye(4), np.eye(4)
    T_base_mount[0, 3], T_radar_mount[2, 3] = 3.6, -0.8  # mount in base_link; the mount as the radar sees it
    edges = [("base_link", "mount", T_base_mount), ("radar", "mount", T_radar_mount)]
    assert np.allclose(static_chain(edges, "base_link", "radar")[:3, 3], [3.6, 0.0, 0.8])
    assert static_chain(edges, "base_link", "camera") is None
    poses, note = radar_poses(odometry, edges, "radar", [0, 1_000_000_000])
    assert np.allclose(poses[1][:3, 3], [2.0, 3.6, 0.8]) and "odometry" in note
    assert radar_poses(odometry, edges[:1], "radar", [0])[0] is None
    assert radar_poses(odometry, edges, "radar", [5_000_000_000])[0] is None  # outside its span


@pytest.mark.parametrize("ego", ["odom", "tf", "imu", "none"])
def test_tracks_take_the_bags_odometry_tf_or_imu_when_it_has_one(tmp_path, capsys, ego):
    # the ego's motion as the bag carries it: nav_msgs/Odometry or /tf (the poses), an upside-down IMU (the turn;
    # the velocity from the Doppler), or nothing (both from the radar)
    from caal.cli import main

    bag, sim = tmp_path / "d.bag", tmp_path / "d"
    flags = ["--no-odometry"] if ego == "none" else ["--ego-topics", ego]
    assert main(["simulate", "drive", "--bag", str(bag), "--out", str(sim), "--seconds", "3", "--seed", "9", "--quiet", *flags]) == 0
    assert main(["label", str(bag), "--masks", str(sim / "masks"), "--calibration", str(sim / "calibration"), "--out", str(tmp_path / "l"),
                 "--tracks", "--quiet", "--workers", "1"]) == 0
    printed = capsys.readouterr().out
    rows = [json.loads(line) for line in (tmp_path / "l" / "ego_motion.jsonl").read_text().splitlines()]
    truth = np.loadtxt(sim / "truth" / "ego.csv", delimiter=",", skiprows=1)
    true_rates = (truth[1:, 20] + truth[:-1, 20]) / 2
    rates = np.array([r["yaw_rate_rad_s"] for r in rows[1:]], dtype=float)
    assert rows[0]["yaw_rate_rad_s"] is None
    if ego in ("odom", "tf"):
        assert "poses from the odometry (odom -> base_link -> radar)" in printed and {r["source"] for r in rows} == {"odometry"}
        poses = np.array([r["T_odom_radar"] for r in rows])
        assert np.max(np.abs(poses[:, :3, 3] - truth[:, [4, 8, 12]])) < 0.01  # the truth's world is the odometry's frame
        assert np.max(np.abs(poses[:, :3, :3] - truth[:, 1:17].reshape(-1, 4, 4)[:, :3, :3])) < 1e-3
        assert np.max(np.abs(rates - true_rates)) < 0.01  # the odometry's, between scans
    elif ego == "imu":
        # the IMU's z points down: read in the radar's axes its rate is the truth's, off by its bias and noise
        assert "yaw rate from the IMU (imu)" in printed and {r["source"] for r in rows} == {"radar+imu"} and "T_odom_radar" not in rows[0]
        assert np.ptp(true_rates) > np.radians(2) and np.median(np.abs(rates - true_rates)) < np.radians(0.3)
        sigma = np.array([r["yaw_rate_sigma_rad_s"] for r in rows[1:]], dtype=float)
        assert np.all(sigma >= np.radians(0.1) - 1e-5)
    else:
        assert "no odometry in the bag" in printed and {r["source"] for r in rows} == {"radar"} and "T_odom_radar" not in rows[0]
        assert np.median(np.abs(rates - true_rates)) < np.radians(1.5)  # registration: coarser than a gyro


def test_imu_yaw_rates_average_the_samples_between_scans_in_the_radars_axes():
    # hand-computed: an IMU turned 90 deg about x (its y is the radar's z) sampling 1, 2, 3, 4 rad/s about its y
    from caal.temporal.odometry import imu_yaw_rates

    T_radar_imu = np.eye(4)
    T_radar_imu[:3, :3] = [[1, 0, 0], [0, 0, -1], [0, 1, 0]]  # imu y -> radar z
    stamps = np.array([10, 20, 30, 40]) * 1_000_000
    rates = np.column_stack([np.zeros(4), [1.0, 2.0, 3.0, 4.0], np.zeros(4)])
    yaw, sigma, note = imu_yaw_rates((stamps, rates, "imu"), [("radar", "imu", T_radar_imu)], "radar", [5_000_000, 25_000_000, 45_000_000])
    assert np.isnan(yaw[0]) and yaw[1] == pytest.approx(1.5) and yaw[2] == pytest.approx(3.5) and "imu" in note
    assert sigma[1] == pytest.approx(max(0.5 / np.sqrt(2), np.radians(0.1)))
    assert imu_yaw_rates((stamps, rates, "imu"), [], "radar", [5_000_000])[0] is None  # no transform joins them


def test_label_temporal_fit_boxes_gives_each_track_one_size(drive_bag, tmp_path, capsys):
    from caal.cli import main
    from caal.io.labels import read_label_file

    out = tmp_path / "labels"
    assert main(["label", str(drive_bag / "d.mcap"), "--masks", str(drive_bag / "d" / "masks"), "--calibration", str(drive_bag / "d" / "calibration"),
                 "--out", str(out), "--temporal", "--fit-boxes", "--quiet", "--workers", "1"]) == 0
    assert "3D boxes along the tracks" in capsys.readouterr().out
    sizes = {}
    for path in sorted((out / "boxes").glob("*.json")):
        _, instance = read_label_file(out / f"{path.stem}.label")
        tracks = np.fromfile(out / f"{path.stem}.track", dtype="<u4")
        for box in json.loads(path.read_text())["boxes"]:
            # the box's track is its instance's track in the refined labels
            assert box["track_id"] == int(np.bincount(tracks[instance == box["instance_id"]]).argmax())
            sizes.setdefault(box["track_id"], []).append(box["size_m"])
        assert (out / "boxes" / f"{path.stem}.txt").exists()
    several = [np.array(v) for v in sizes.values() if len(v) >= 3]
    assert several and all(np.ptp(v, axis=0).max() < 0.25 for v in several)
    assert any(json.loads(p.read_text())["boxes"] and any(b["heading_from"] == "track" for b in json.loads(p.read_text())["boxes"])
               for p in (out / "boxes").glob("*.json"))
