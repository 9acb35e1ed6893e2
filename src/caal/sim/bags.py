"""``caal simulate calibration|labeling --bag PATH``: simulated recordings as ROS bags (and the same frames as a folder).

- **calibration**: a continuous recording (:mod:`caal.sim.recording`) with the target carried between
  still poses; topics ``/camera/image_raw/compressed``, ``/camera/camera_info``, ``/radar/points``. The
  truth goes beside the bag (``PATH.truth.yaml``, ``PATH.truth_radar_sources.npz``); with ``--out`` the
  same frames are also written as a recording folder (no poses.csv: the windows are to be found; the true
  ones are in ``true_poses.csv``).
- **labeling**: a drive of simulated road scenes (:mod:`caal.sim.labeling_scene`) at 10 Hz, each radar scan
  with an image up to 15 ms away (every 25th 60 ms away: no pair within the default 50 ms). ``--out`` gets
  the masks (``masks/<image_stamp_ns>.json``), per-point truth (``truth/<radar_stamp_ns>.label``), the rig
  calibration (``calibration/``, with the simulated calibration error) and the same frames as a recording
  folder.

Radar scans are written in a driver layout; the folder's CSVs hold exactly the values a reader gets back
from the bag (:func:`caal.io.rosbag_writer.as_published`), so both paths read the same numbers.
"""

from __future__ import annotations

import contextlib
import json
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import yaml

from caal.cores import usable_cores
from caal.errors import CaalError
from caal.io.atomic import staging_folder
from caal.io.camera_info import camera_info_text
from caal.io.labels import pack_labels
from caal.io.masks import masks_from_entries
from caal.io.radar_csv import radar_csv_text
from caal.io.rosbag_writer import BagWriter, as_published
from caal.io.target import target_text
from caal.model import RadarScan
from caal.progress import progress as progress_bar
from caal.sim.calibration_session import START_NS
from caal.sim.recording import Recording, RecordingSpec, encode_jpeg

IMAGE_TOPIC = "/camera/image_raw/compressed"
CAMERA_INFO_TOPIC = "/camera/camera_info"
RADAR_TOPIC = "/radar/points"
#: a CameraInfo message every this many images (drivers publish one per image; one a second suffices)
_CAMERA_INFO_EVERY = 30
#: labeling drive: radar period and the image offsets around it, ns. An unpaired frame's image is 60 ms
#: late: beyond the default 50 ms, and still further from the next scan (40 ms) than that scan's own
#: image (15 ms at most), so no scan takes another frame's image
_DRIVE_PERIOD_NS = 100_000_000
_DRIVE_IMAGE_OFFSET_NS = 15_000_000
_DRIVE_UNPAIRED_EVERY = 25
_DRIVE_UNPAIRED_OFFSET_NS = 60_000_000


def truth_paths(bag: str | Path) -> tuple[Path, Path]:
    """Where a simulated calibration bag's truth goes: ``PATH.truth.yaml`` and ``PATH.truth_radar_sources.npz``."""
    bag = Path(bag)
    return bag.with_name(bag.name + ".truth.yaml"), bag.with_name(bag.name + ".truth_radar_sources.npz")


def _scan(stamp_ns: int, frame: np.ndarray) -> RadarScan:
    return RadarScan.from_spherical(str(stamp_ns), stamp_ns, frame[:, :3], velocity_mps=frame[:, 3], strength=frame[:, 4], strength_kind="rcs_dbsm")


def simulate_calibration_bag(bag: str | Path, out_dir: str | Path | None, seed: int, spec: RecordingSpec | None = None,
                             preset: str = "ars548", progress: bool = True, jpeg_quality: int = 92, recording: Recording | None = None,
                             events=None) -> list[Path]:
    """Write a continuous calibration recording as a bag (and as a recording folder with ``out_dir``); returns what was written.

    ``recording`` and ``events`` (its :meth:`~caal.sim.recording.Recording.events`, e.g. kept from an
    earlier call) let callers write one recording into several bags without rendering it again.
    """
    spec = spec or RecordingSpec()
    bag = Path(bag)
    truth_yaml, truth_npz = truth_paths(bag)
    for path in (truth_yaml, truth_npz):
        if path.exists():
            raise CaalError("exists already; choose another bag path", path)
    recording = recording or Recording(seed, spec)
    events = recording.events(workers=usable_cores(), jpeg_quality=jpeg_quality) if events is None else events
    camera = recording.rig.camera
    sources: dict[str, np.ndarray] = {}
    images = 0
    with (staging_folder(out_dir) if out_dir else contextlib.nullcontext()) as staging, BagWriter(bag) as writer:
        if staging is not None:
            (staging / "images").mkdir()
            (staging / "radar").mkdir()
            (staging / "camera.yaml").write_text(camera_info_text(camera))
            (staging / "target.yaml").write_text(target_text(recording.target))
        total = len(recording.stamps())
        for event in progress_bar(events, total=total, desc="simulate", unit="msg", enabled=progress):
            if event.kind == "image":
                jpeg = event.jpeg if event.jpeg is not None else encode_jpeg(event.image_bgr, jpeg_quality)
                writer.image(IMAGE_TOPIC, event.stamp_ns, jpeg=jpeg)
                if images % _CAMERA_INFO_EVERY == 0:
                    writer.camera_info(CAMERA_INFO_TOPIC, event.stamp_ns, camera)
                images += 1
                if staging is not None:
                    (staging / "images" / f"{event.stamp_ns}.jpg").write_bytes(jpeg)
            else:
                scan = _scan(event.stamp_ns, event.radar_frame)
                writer.scan(RADAR_TOPIC, scan, preset)
                sources[str(event.stamp_ns)] = event.radar_sources.astype(np.uint8)
                if staging is not None:
                    (staging / "radar" / f"{event.stamp_ns}.csv").write_text(radar_csv_text(as_published(scan, preset), cartesian=True))
        truth = recording.truth() | {"radar_preset": preset, "topics": {"image": IMAGE_TOPIC, "camera_info": CAMERA_INFO_TOPIC, "radar": RADAR_TOPIC}}
        text = yaml.safe_dump(truth, sort_keys=False, default_flow_style=None)
        if staging is not None:
            (staging / "truth.yaml").write_text(text)
            np.savez_compressed(staging / "truth_radar_sources.npz", **sources)
            rows = [f"{p['pose_id']},{p['start_ns']},{p['end_ns']}" for p in truth["poses"]]
            (staging / "true_poses.csv").write_text("pose_id,start_ns,end_ns\n" + "\n".join(rows) + "\n")
    truth_yaml.write_text(text)
    np.savez_compressed(truth_npz, **sources)
    return [bag, truth_yaml] + ([Path(out_dir)] if out_dir else [])


def _mask_picture(entries: list[dict], size: tuple[int, int]) -> np.ndarray:
    """A simple camera picture for a simulated frame: sky and road, the objects' silhouettes darker."""
    width, height = size
    image = np.full((height, width, 3), 150, np.uint8)
    image[: height // 2] = (200, 180, 160)
    if entries:
        # each mask's pixels from its run ends (column-major; runs alternate 0, 1, ...: ones from ends[2k] to
        # ends[2k + 1]): the work grows with the masks' area, not the image's
        for j, ends in enumerate(masks_from_entries(entries, size).run_ends):
            ends = np.asarray(ends, dtype=np.int64)
            stops = ends[1::2]
            starts = ends[0::2][: len(stops)]
            lengths = stops - starts
            flat = np.repeat(starts - (np.cumsum(lengths) - lengths), lengths) + np.arange(int(lengths.sum()))
            image[flat % height, flat // height] = 60 + 15 * (j % 6)
    return image


def simulate_labeling_bag(bag: str | Path, out_dir: str | Path | None, seed: int, spec=None, preset: str = "ars548",
                          progress: bool = True, jpeg_quality: int = 90) -> list[Path]:
    """Write a simulated drive as a bag, and masks, truth, calibration and the same frames as a folder in ``out_dir``."""
    from caal.sim.labeling_scene import LabelingSceneSpec, draw_rig, simulate_frame

    if out_dir is None:
        raise CaalError("simulate labeling --bag needs --out FOLDER for the masks, the per-point truth and the calibration")
    spec = spec or LabelingSceneSpec()
    rng = np.random.default_rng(seed)
    T_true, T_calibrated, camera = draw_rig(rng, spec)  # the same draws as simulate_labeling_dataset: the same rig for a seed

    def scans():
        for index in range(spec.num_frames):
            columns, instance, class_index, _, masks = simulate_frame(rng, spec, T_true, camera.camera_matrix)
            yield START_NS + index * _DRIVE_PERIOD_NS, columns, instance, class_index, masks

    with staging_folder(out_dir) as staging, BagWriter(bag) as writer:
        _write_labeled_scans(writer, staging, scans(), spec.num_frames, camera, T_calibrated, spec.image_size, seed, preset, progress, jpeg_quality)
        (staging / "truth_calibration.json").write_text(
            json.dumps({"T_cam_radar_true": T_true.tolist(), "T_cam_radar_written": T_calibrated.tolist(), "seed": seed, "radar_preset": preset}, indent=1)
        )
    return [Path(bag), Path(out_dir)]


def _write_labeled_scans(writer, staging: Path, scans, count: int, camera, T_calibrated, image_size, seed: int, preset: str, progress: bool,
                         jpeg_quality: int, unpaired_every: int = _DRIVE_UNPAIRED_EVERY) -> dict:
    """Write ``scans`` ((radar stamp ns, VoD columns (N, 7), truth instance (N,), truth class (N,), masks JSON)) to
    the bag and as a recording folder with masks, truth and the calibration; each scan with an image up to 15 ms
    away (every ``unpaired_every``-th 60 ms away, none for 0: at 100 ms scans no scan pairs with it). Returns
    {radar stamp: image stamp}."""
    from caal.sim.labeling_scene import CLASS_NAMES

    picture_rng = np.random.default_rng(seed + 1)
    for sub in ("images", "radar", "masks", "truth", "calibration"):
        (staging / sub).mkdir()
    (staging / "camera.yaml").write_text(camera_info_text(camera))
    (staging / "calibration" / "camera.yaml").write_text(camera_info_text(camera))
    (staging / "calibration" / "extrinsics.yaml").write_text(yaml.safe_dump({"T_cam_radar": T_calibrated.tolist(), "method": "simulated"}, default_flow_style=None))
    writer.camera_info(CAMERA_INFO_TOPIC, START_NS, camera)
    paired = {}

    def write(index: int, frame, jpeg_job) -> None:
        radar_stamp, columns, instance, class_index, masks = frame
        unpaired = unpaired_every > 0 and index % unpaired_every == unpaired_every - 1
        offset = _DRIVE_UNPAIRED_OFFSET_NS if unpaired else int(picture_rng.integers(-_DRIVE_IMAGE_OFFSET_NS, _DRIVE_IMAGE_OFFSET_NS))
        image_stamp = radar_stamp + offset
        paired[radar_stamp] = image_stamp
        columns = columns.astype(np.float64)
        scan = RadarScan.from_cartesian(str(radar_stamp), radar_stamp, columns[:, :3], velocity_mps=columns[:, 4], strength=columns[:, 3], strength_kind="rcs_dbsm")
        jpeg = jpeg_job.result()
        # messages in the order they arrive
        for _, kind in sorted([(radar_stamp, "radar"), (image_stamp, "image")]):
            if kind == "radar":
                writer.scan(RADAR_TOPIC, scan, preset)
            else:
                writer.image(IMAGE_TOPIC, image_stamp, jpeg=jpeg)
        (staging / "radar" / f"{radar_stamp}.csv").write_text(radar_csv_text(as_published(scan, preset), cartesian=True))
        (staging / "images" / f"{image_stamp}.jpg").write_bytes(jpeg)
        (staging / "masks" / f"{image_stamp}.json").write_text(json.dumps(masks))
        pack_labels(class_index, instance).astype("<u4").tofile(staging / "truth" / f"{radar_stamp}.label")

    # a frame's picture is drawn and encoded in a thread while the next frame is simulated
    with ThreadPoolExecutor(max_workers=1) as pool:
        previous = None
        for index, frame in enumerate(progress_bar(scans, total=count, desc="simulate", unit="frame", enabled=progress)):
            job = pool.submit(lambda masks=frame[4]: encode_jpeg(_mask_picture(masks, image_size), jpeg_quality))
            if previous is not None:
                write(*previous)
            previous = (index, frame, job)
        if previous is not None:
            write(*previous)
    classes = {"0": "unlabeled"} | {str(i + 1): name for i, name in enumerate(CLASS_NAMES)}
    (staging / "truth" / "classes.json").write_text(json.dumps(classes, indent=2) + "\n")
    return paired


#: the drive bag's odometry: topic, rate, frames (the ego's rear axle on the road is base_link)
ODOMETRY_TOPIC, ODOMETRY_RATE_HZ = "/odom", 50.0
#: the drive bag's IMU (``ego_topics`` "imu"): topic, rate, white noise per sample and bias of its yaw rate (rad/s); it is
#: mounted upside down on base_link (turned 180 deg about x: its z points down), as some are
IMU_TOPIC, IMU_RATE_HZ = "/imu", 100.0
IMU_NOISE_RAD_S, IMU_BIAS_RAD_S = np.radians(0.3), np.radians(0.05)
T_BASE_IMU = np.array([[1.0, 0.0, 0.0, 1.2], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.5], [0.0, 0.0, 0.0, 1.0]])


def simulate_drive_bag(bag: str | Path, out_dir: str | Path | None, seed: int, spec=None, preset: str = "ars548",
                       progress: bool = True, jpeg_quality: int = 90, odometry: bool = True, ego_topics: str = "odom") -> list[Path]:
    """Write a drive with time (:mod:`caal.sim.drive`) as a bag, and ``out_dir`` as for a labeling bag (masks,
    per-point truth with the **track** id as instance, calibration, the frames as a recording folder), plus the
    truth over time: ``truth/ego.csv`` (per scan: stamp, the radar's pose in the world (16 values, row-major),
    its velocity in radar axes, the yaw rate), ``truth/boxes/<radar_stamp_ns>.json`` (every object: track id,
    class, centre, size, rotation in the radar frame, velocity) and ``truth/mask_tracks/<image_stamp_ns>.json``
    ({mask id: track id, 0 = a false instance}). With ``odometry`` the bag also has the ego's motion, as
    ``ego_topics`` says: "odom" (``/odom``, nav_msgs/Odometry of ``base_link`` in ``odom`` at 50 Hz, exact), "tf"
    (the same poses on ``/tf``) or "imu" (``/imu``, sensor_msgs/Imu at 100 Hz: the yaw rate with white noise
    ``IMU_NOISE_RAD_S`` and bias ``IMU_BIAS_RAD_S``, mounted as ``T_BASE_IMU``), and ``/tf_static`` (the radar,
    and the IMU, on base_link)."""
    from caal.sim.drive import DriveSpec, simulate_drive

    if out_dir is None:
        raise CaalError("simulate drive --bag needs --out FOLDER for the masks, the truth and the calibration")
    spec = spec or DriveSpec()
    drive = simulate_drive(seed, spec)
    scans = ((START_NS + f.stamp_ns, f.columns, f.track_id, f.class_index, f.masks) for f in drive.frames)
    with staging_folder(out_dir) as staging, BagWriter(bag) as writer:
        paired = _write_labeled_scans(writer, staging, scans, len(drive.frames), drive.camera, drive.T_cam_radar_written, spec.scene.image_size, seed,
                                      preset, progress, jpeg_quality, unpaired_every=0)  # every scan has its image
        if odometry:
            from caal.sim.drive import T_EGO_RADAR

            if ego_topics not in ("odom", "tf", "imu"):
                raise ValueError(f"ego_topics must be odom, tf or imu, got {ego_topics!r}")
            writer.static_transform(START_NS, "base_link", "radar", T_EGO_RADAR)
            if ego_topics == "imu":
                writer.static_transform(START_NS, "base_link", "imu", T_BASE_IMU)
                rng = np.random.default_rng([seed, 7])
                for t_s in np.arange(0.0, spec.duration_s + 1e-9, 1.0 / IMU_RATE_HZ):
                    yaw_rate = np.interp(t_s, drive.ego.times_s, drive.ego.yaw_rate_rad_s) + IMU_BIAS_RAD_S + rng.normal(0.0, IMU_NOISE_RAD_S)
                    turn = T_BASE_IMU[:3, :3].T @ np.array([0.0, 0.0, yaw_rate])  # the angular velocity in the IMU's axes
                    writer.imu(IMU_TOPIC, START_NS + int(round(t_s * 1e9)), turn, T_BASE_IMU[:3, :3].T @ np.array([0.0, 0.0, 9.81]))
            for t_s in np.arange(0.0, spec.duration_s + 1e-9, 1.0 / ODOMETRY_RATE_HZ) if ego_topics != "imu" else []:
                stamp, pose = START_NS + int(round(t_s * 1e9)), drive.ego.T_world_ego(t_s)
                if ego_topics == "tf":
                    writer.static_transform(stamp, "odom", "base_link", pose, topic="/tf")
                    continue
                speed, yaw_rate = np.interp(t_s, drive.ego.times_s, drive.ego.speed_mps), np.interp(t_s, drive.ego.times_s, drive.ego.yaw_rate_rad_s)
                writer.odometry(ODOMETRY_TOPIC, stamp, pose, [speed, 0.0, 0.0], yaw_rate)
        for sub in ("boxes", "mask_tracks"):
            (staging / "truth" / sub).mkdir()
        rows = ["stamp_ns," + ",".join(f"T{r}{c}" for r in range(4) for c in range(4)) + ",vx_mps,vy_mps,vz_mps,yaw_rate_rad_s"]
        for frame in drive.frames:
            stamp = START_NS + frame.stamp_ns
            rows.append(",".join([str(stamp), *(f"{v:.9g}" for v in frame.T_world_radar.ravel()), *(f"{v:.9g}" for v in frame.velocity_radar_mps),
                                  f"{frame.yaw_rate_rad_s:.9g}"]))
            boxes = [{"track_id": k, "class": box.label, "center_m": box.center_m.tolist(), "size_m": box.size_m.tolist(),
                      "rotation": box.rotation.tolist(), "velocity_mps": frame.velocities_radar_mps[k].tolist()} for k, box in frame.boxes.items()]
            (staging / "truth" / "boxes" / f"{stamp}.json").write_text(json.dumps(boxes))
            (staging / "truth" / "mask_tracks" / f"{paired[stamp]}.json").write_text(json.dumps({str(k): v for k, v in frame.mask_track_ids.items()}))
        (staging / "truth" / "ego.csv").write_text("\n".join(rows) + "\n")
        (staging / "truth_calibration.json").write_text(json.dumps(
            {"T_cam_radar_true": drive.T_cam_radar_true.tolist(), "T_cam_radar_written": drive.T_cam_radar_written.tolist(), "seed": seed,
             "radar_preset": preset, "radar_rate_hz": spec.radar_rate_hz}, indent=1))
    return [Path(bag), Path(out_dir)]
