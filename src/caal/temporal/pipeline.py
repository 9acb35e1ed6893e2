"""Tracks for a labeled drive: read the scans and their per-frame labels in time order, take the ego's poses
from the bag's odometry (:mod:`caal.temporal.odometry`) or estimate its motion from the radar, track the
labeled instances, optionally refine the labels with the tracks (:mod:`caal.temporal.refine`), and write the
over-time outputs next to the labels.

Outputs (in the labels folder, each file written atomically):

- ``<frame_id>.track``: one little-endian uint32 per point, the track id (0 = none);
- ``tracks.jsonl``: one line per track: ``id``, ``class`` (by vote over its frames, weighted by points),
  ``first_frame``, ``last_frame``, ``frames`` (per frame it was seen in: ``frame_id``, ``centre_m`` (x, y) and
  ``velocity_mps`` (x, y, over the ground) in that scan's radar frame, from the track's filter);
- ``ego_motion.jsonl``: per scan ``frame_id``, ``stamp_ns``, ``velocity_mps`` (3, radar axes) and its
  ``velocity_sigma_mps``, ``yaw_rate_rad_s`` and its ``yaw_rate_sigma_rad_s`` (null where not known),
  ``static_share`` and ``source`` ("radar": the scan's Doppler and registration; "odometry": the poses and the
  yaw rate (without sigma) from the odometry, then also ``T_odom_radar``; the velocity is the Doppler's either way).

With refinement the per-frame labels are read from their own folder (``caal label --temporal``: ``per_frame/``)
and the refined ``<frame_id>.label``, ``.conf`` and ``.json`` (the per-frame sidecar plus ``temporal``: what
refinement changed and why) are written into the labels folder; ``tracks.jsonl`` then leaves out the tracks
refinement merged or dropped, and lists the frames a track was filled in with ``"filled": true``. With
accumulation, ``accumulated/<frame_id>.bin`` and ``.label``: the scan with the ones before it
(:mod:`caal.temporal.accumulate`).
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from caal.errors import CaalError
from caal.ego_motion import compensate
from caal.io.atomic import write_bytes_atomic, write_text_atomic
from caal.io.labels import pack_labels, read_confidence_file, read_label_file, write_confidence_file, write_label_file
from caal.labeling.classes import instance_class_names
from caal.progress import progress as progress_bar
from caal.temporal.accumulate import AccumulationScan, accumulate as accumulate_scans
from caal.temporal.ego_motion import FULL_SEARCH_EVERY, DeadReckoning, EgoMotion, ScanMotion
from caal.temporal.refine import FrameLabels, RefineConfig, refine_drive
from caal.temporal.tracker import Tracker, TrackerConfig, frame_detections, point_tracks


@dataclass
class TrackingReport:
    frames: int
    tracks: int
    #: frames without a label file (failed or not labeled): the tracks coast through them
    unlabeled: list
    #: with refinement: how many instances it filled, merged and dropped, and points whose class it changed
    refined: dict | None = None
    #: where the poses came from (the odometry, or the radar and why)
    poses: str = "ego motion from the radar"
    #: tracks the tracker made (``tracks``: those listed, which label points after refinement)
    tracked: int = 0
    #: boxes written along the tracks (``boxes`` given), and how many of their tracks' boxes share one size
    boxes: int = 0
    #: the frame ids in order, and what the boxes are made from (internal)
    order: list = field(default_factory=list)
    kept: tuple | None = None


def _class_names(labels_dir: Path) -> dict[int, str]:
    path = labels_dir / "classes.json"
    if not path.exists():
        raise CaalError("classes.json is missing: is this a caal label output?", labels_dir)
    try:
        return {int(k): str(v) for k, v in json.loads(path.read_text()).items()}
    except (ValueError, AttributeError) as exc:
        raise CaalError(f"cannot read class names: {exc}", path) from exc


def _rounded(values) -> list:
    return [None if not np.isfinite(v) else round(float(v), 4) for v in values]


def _ego_row(frame_id: str, stamp_ns: int, motion, odometry_pose: np.ndarray | None = None, odometry_yaw_rate: float | None = None,
            imu: bool = False) -> dict:
    velocity = motion.velocity
    row = {"frame_id": frame_id, "stamp_ns": int(stamp_ns),
           "velocity_mps": None if velocity is None else _rounded(velocity.velocity_radar_mps),
           "velocity_sigma_mps": None if velocity is None else _rounded(np.sqrt(np.diag(velocity.covariance_mps2))),
           "yaw_rate_rad_s": None if motion.yaw_rate_rad_s is None else round(motion.yaw_rate_rad_s, 5),
           "yaw_rate_sigma_rad_s": None if motion.yaw_rate_sigma_rad_s is None else round(motion.yaw_rate_sigma_rad_s, 5),
           "static_share": None if velocity is None else round(velocity.static_share, 3), "source": "radar+imu" if imu else "radar"}
    if odometry_pose is not None:  # the pose tracking used: the odometry's, the radar in its frame; its yaw rate (no sigma)
        row |= {"source": "odometry", "T_odom_radar": [_rounded(r) for r in odometry_pose],
                "yaw_rate_rad_s": None if odometry_yaw_rate is None else round(odometry_yaw_rate, 5), "yaw_rate_sigma_rad_s": None}
    return row


def _imu_rates(source, frame_ids: list[str]) -> tuple[np.ndarray | None, np.ndarray | None, str]:
    """Per scan the yaw rate since the scan before, and its sigma, from the source's IMU (a bag's), or None and why not."""
    if not hasattr(source, "imu") or not frame_ids:
        return None, None, "no IMU"
    from caal.temporal.odometry import imu_yaw_rates

    try:
        stamps = [int(f) for f in frame_ids]
    except ValueError:
        return None, None, "no IMU"
    imu = source.imu()
    edges = source.static_transforms() if imu is not None else []
    return imu_yaw_rates(imu, edges, source.sensor_frames().get("radar"), stamps)


def _odometry_poses(source, frame_ids: list[str]) -> tuple[np.ndarray | None, str]:
    """The radar's poses from the source's odometry and static transforms (a bag's), or None and why not."""
    if not hasattr(source, "odometry") or not frame_ids:
        return None, "ego motion from the radar"
    from caal.temporal.odometry import radar_poses

    try:
        stamps = [int(f) for f in frame_ids]  # a bag's frame ids are the scans' stamps
    except ValueError:
        return None, "ego motion from the radar"
    odometry = source.odometry()
    edges = source.static_transforms() if odometry is not None else []
    return radar_poses(odometry, edges, source.sensor_frames().get("radar"), stamps)


def _frame_entry(frame_id: str, pose: np.ndarray, centre_world, velocity_world, filled: bool = False) -> dict:
    """A track's frame in tracks.jsonl: centre and velocity turned into that scan's radar frame."""
    R_radar_world, origin = pose[:2, :2].T, pose[:2, 3]
    entry = {"frame_id": frame_id, "centre_m": _rounded(R_radar_world @ (np.asarray(centre_world) - origin)),
             "velocity_mps": _rounded(R_radar_world @ np.asarray(velocity_world))}
    return entry | ({"filled": True} if filled else {})


def _check_scan(source, frame_id: str, scan, stamp_before: int | None) -> None:
    if scan.stamp_ns is None:
        raise CaalError("tracking needs each scan's time stamp (a recording or a bag; this data set has none)", source.path)
    if scan.velocity_mps is None:
        raise CaalError("tracking needs the radar's Doppler (its ego-motion comes from it)", source.path)
    if stamp_before is not None and scan.stamp_ns <= stamp_before:
        raise CaalError(f"scan {frame_id} is not later than the one before it: tracking needs the scans in time order", source.path)


def _ego_chunk(context: dict, frame_ids: list[str]) -> tuple[list, list[str]]:
    """Each scan's ``(frame id, ScanMotion, RadarScan or None)`` over a run of consecutive scans (the scan itself
    with ``context["with_scans"]``: the caller need not read it again; the first only starts the registration
    when ``context["overlap"]``: it belongs to the run before), and the lines the source skipped."""
    source = context["source"]
    skipped_before = len(source.skipped)
    ego, out, stamp = EgoMotion(register=context.get("register", True), first_index=context["starts"].get(frame_ids[0], 0) if frame_ids else 0), [], None
    for frame_id, frame in source.read_frames(frame_ids):
        if isinstance(frame, CaalError):
            raise frame
        scan = frame.scan
        _check_scan(source, frame_id, scan, stamp)
        stamp = scan.stamp_ns
        out.append((frame_id, ego.step(scan.stamp_ns, scan.xyz_radar_m, scan.velocity_mps)[0], scan if context.get("with_scans") else None))
    return (out[1:] if context.get("overlap") and frame_ids[0] != context["first"] else out), source.skipped[skipped_before:]


#: scans per run of the parallel ego-motion pass (each run repeats the scan before it)
_EGO_CHUNK = 200


def iter_scan_motions(source, frame_ids: list[str], workers: int = 1, executor: str = "local", ray_address: str | None = None,
                      register: bool = True, with_scans: bool = False) -> Iterator[tuple[str, ScanMotion, object]]:
    """``(frame id, ScanMotion, RadarScan or None)`` of a drive's scans (the scan with ``with_scans``), as the runs
    finish (in order, except with Ray): velocity and registered yaw rate (``register``; else the velocity alone),
    computed over runs of consecutive scans in ``workers`` processes (or Ray tasks) while the caller goes through
    the ones already done; each run starts one scan early, so every scan but the first is registered on the one
    before it, as in one pass."""
    from caal.labeling.batch import _run

    if len(frame_ids) < 2 * _EGO_CHUNK:
        chunks, overlap, starts = [frame_ids], False, [0]
    else:
        # runs start at scans registered without a prediction (FULL_SEARCH_EVERY): as in one pass
        size = -(-max(_EGO_CHUNK, -(-len(frame_ids) // (4 * workers))) // FULL_SEARCH_EVERY) * FULL_SEARCH_EVERY
        starts = list(range(0, len(frame_ids), size))
        chunks, overlap = [frame_ids[max(0, a - 1) : a + size] for a in starts], True
    context = {"source": source, "overlap": overlap, "first": frame_ids[0] if frame_ids else None, "register": register, "with_scans": with_scans,
               "starts": {chunk[0]: max(0, a - 1) for chunk, a in zip(chunks, starts) if chunk}}
    for (results,) in _run(_ego_chunk, context, chunks, workers if overlap else 1, executor, ray_address):
        yield from results


def scan_motions_of(source, frame_ids: list[str], workers: int = 1, executor: str = "local", ray_address: str | None = None,
                    register: bool = True) -> dict[str, ScanMotion]:
    """{frame id: ScanMotion} of a drive's scans (:func:`iter_scan_motions`)."""
    return {frame_id: motion for frame_id, motion, _ in iter_scan_motions(source, frame_ids, workers, executor, ray_address, register)}


def _in_order(frame_ids: list[str], motions: Iterator) -> Iterator[tuple[str, ScanMotion, object]]:
    """``motions``' items (:func:`iter_scan_motions`) in the order of ``frame_ids``."""
    done = {}
    for frame_id in frame_ids:
        while frame_id not in done:
            key, *value = next(motions)
            done[key] = value
        yield frame_id, *done.pop(frame_id)


def track_labels(source, labels_dir: str | Path, config: TrackerConfig | None = None, progress: bool = True,
                 refine: RefineConfig | None = None, frames_dir: str | Path | None = None, accumulate: int = 1,
                 workers: int = 1, executor: str = "local", ray_address: str | None = None, boxes: dict | None = None,
                 masks_dir: str | Path | None = None) -> TrackingReport:
    """Track the labeled instances of ``source`` (a recording or bag, scans with stamps and Doppler) whose
    per-frame labels ``caal label`` wrote into ``frames_dir`` (default ``labels_dir``); write the module's outputs
    into ``labels_dir``. ``refine``: refine the labels with the tracks (then ``frames_dir`` must differ).
    ``accumulate`` > 1: also each scan with the ``accumulate - 1`` before it (:mod:`caal.temporal.accumulate`),
    ``accumulated/<frame_id>.bin`` and ``.label``. ``boxes`` (``{"priors": ...}``, with the masks in ``masks_dir``):
    also the 3D boxes along the tracks (:mod:`caal.temporal.boxes`), ``boxes/<frame_id>.txt`` and ``.json``. The
    ego motion is computed over runs of the drive in ``workers`` processes (:func:`iter_scan_motions`) while
    tracking goes through the drive in order; refinement follows."""
    labels_dir = Path(labels_dir)
    frames_dir = labels_dir if frames_dir is None else Path(frames_dir)
    if refine is not None and frames_dir == labels_dir:
        raise ValueError("refined labels go beside the per-frame ones, not over them: give frames_dir")
    names = _class_names(frames_dir)
    frame_ids = source.frame_ids()
    odometry_poses, pose_note = _odometry_poses(source, frame_ids)
    imu = (None, None)
    if odometry_poses is None:
        rates, sigmas, imu_note = _imu_rates(source, frame_ids)
        if rates is not None:  # the velocity from the radar's Doppler, the turn from the IMU: nothing to register
            imu, pose_note = (rates, sigmas), pose_note.replace("ego motion from the radar", f"velocity from the radar's Doppler, {imu_note}")
        elif not imu_note.startswith("no IMU"):
            pose_note = f"{pose_note} (the bag's IMU not used: {imu_note})"
    motions = iter_scan_motions(source, frame_ids, workers, executor, ray_address, register=odometry_poses is None and imu[0] is None,
                                with_scans=True)
    try:
        report = _track(frame_ids, motions, odometry_poses, pose_note, labels_dir, frames_dir, names, config, progress, refine, accumulate, boxes, imu)
    finally:
        motions.close()  # a failed pass stops the ego-motion workers
    if boxes is not None:
        stamps_s, frames, all_tracks, fills, skip = report.kept
        report.boxes = _write_track_boxes(source, labels_dir, Path(masks_dir), report.order, stamps_s, frames, all_tracks, fills, skip, names,
                                          boxes.get("priors"))
    report.kept = None
    return report


def _track(frame_ids, motions, odometry_poses, pose_note, labels_dir, frames_dir, names, config, progress, refine, accumulate, boxes=None,
           imu=(None, None)) -> TrackingReport:
    """:func:`track_labels`' pass through the drive (the ego motion comes from ``motions`` as it is computed)."""
    reckoning, tracker = DeadReckoning(), Tracker(config)
    poses, stamps, ego_rows, unlabeled, order, kept, columns = [], [], [], [], [], [], []
    previous = None
    # the scans come with their ego motion (read and checked where it was computed)
    for frame_id, motion, scan in progress_bar(_in_order(frame_ids, motions), total=len(frame_ids), desc="tracks", unit="scan", enabled=progress):
        yaw_rate = None
        if imu[0] is not None and stamps:  # the IMU's yaw rate since the scan before, with its sigma
            motion = ScanMotion(motion.velocity, float(imu[0][len(order)]), float(imu[1][len(order)]))
        if odometry_poses is not None:
            pose = odometry_poses[len(order)]
            if stamps:  # the odometry's own yaw rate between the scans
                turn = poses[-1][:3, :3].T @ pose[:3, :3]
                yaw_rate = float(np.arctan2(turn[1, 0], turn[0, 0])) / ((scan.stamp_ns - stamps[-1]) / 1e9)
        else:
            pose = reckoning.advance((scan.stamp_ns - stamps[-1]) / 1e9, previous, motion) if stamps else reckoning.pose
        previous = motion
        poses.append(pose)
        stamps.append(scan.stamp_ns)
        order.append(frame_id)
        ego_rows.append(_ego_row(frame_id, scan.stamp_ns, motion, pose if odometry_poses is not None else None, yaw_rate, imu[0] is not None))
        label_path = frames_dir / f"{frame_id}.label"
        if label_path.exists():
            class_id, instance = read_label_file(label_path, scan.num_points)
        else:
            unlabeled.append(frame_id)
            class_id = instance = np.zeros(scan.num_points, dtype=np.uint16)
        class_of = instance_class_names(class_id, instance, names)
        radial = None if motion.velocity is None else compensate(scan.xyz_radar_m, scan.velocity_mps, motion.velocity.velocity_radar_mps)
        detections, ids, inverse = frame_detections(scan.xyz_radar_m, instance, class_of, pose, radial_mps=radial)
        tracks = point_tracks(ids, inverse, tracker.step(scan.stamp_ns / 1e9, detections))
        if refine is None and label_path.exists():
            write_bytes_atomic(labels_dir / f"{frame_id}.track", tracks.astype("<u4").tobytes())
        if refine is None and accumulate <= 1 and boxes is None:
            continue
        conf_path = frames_dir / f"{frame_id}.conf"
        kept.append(FrameLabels(scan.xyz_radar_m.astype(np.float32), None if radial is None else radial.astype(np.float32), class_id.astype(np.int64),
                                instance.astype(np.int64), read_confidence_file(conf_path, scan.num_points) if refine and conf_path.exists() else None,
                                tracks, pose))
        if accumulate > 1:
            columns.append(_scan_columns(scan, radial))
    all_tracks = sorted(tracker.ended + tracker.tracks, key=lambda t: t.track_id)
    fills, counts = {}, None
    refined = kept
    if refine is not None:
        refined, fill_list, _ = refine_drive(kept, all_tracks, {name: k for k, name in names.items()}, refine)  # which tracks remain: ``present`` below
        skip = set(unlabeled)
        counts = {"filled": 0, "merged": 0, "dropped": 0, "class": 0}
        for frame_id, result in zip(order, refined):
            if frame_id in skip:
                continue
            _write_refined(frames_dir, labels_dir, frame_id, result)
            for event in result.events:
                counts[event["kind"]] += event["points"] if event["kind"] == "class" else 1
        for fill in fill_list:
            if order[fill.frame_index] not in skip:
                fills.setdefault(fill.track_id, []).append(fill)
        write_text_atomic(labels_dir / "classes.json", (frames_dir / "classes.json").read_text())
    if accumulate > 1:
        _write_accumulated(labels_dir / "accumulated", order, stamps, poses, columns, refined, all_tracks, fills, set(unlabeled), accumulate)
    # with refinement, a track is listed in the frames where it still labels points (merges and drops take some away)
    present = None
    if refine is not None:
        present = {}
        for index, result in enumerate(refined):
            if order[index] not in skip:
                for track_id in np.unique(result.track_id[result.track_id > 0]):
                    present.setdefault(int(track_id), set()).add(index)
    lines = []
    for track in all_tracks:
        frames = [(index, _frame_entry(order[index], poses[index], x[:2], x[2:])) for index, _, x in track.history]
        frames += [(f.frame_index, _frame_entry(order[f.frame_index], poses[f.frame_index], f.centre_m, f.velocity_mps, True)) for f in fills.get(track.track_id, [])]
        if present is not None:
            frames = [(index, entry) for index, entry in frames if index in present.get(track.track_id, ())]
        if not frames:
            continue
        frames = [entry for _, entry in sorted(frames, key=lambda item: item[0])]
        lines.append(json.dumps({"id": track.track_id, "class": track.class_name, "first_frame": frames[0]["frame_id"],
                                 "last_frame": frames[-1]["frame_id"], "frames": frames}))
    write_text_atomic(labels_dir / "tracks.jsonl", "".join(line + "\n" for line in lines))
    write_text_atomic(labels_dir / "ego_motion.jsonl", "".join(json.dumps(row) + "\n" for row in ego_rows))
    report = TrackingReport(len(order), len(lines), unlabeled, counts, pose_note, len(all_tracks))
    if boxes is not None:
        # the labels as written (refined or per frame), with the scans' points and poses
        frames = [FrameLabels(k.xyz_radar_m, None, r.class_id, r.instance_id, None, r.track_id, k.T_world_radar) for k, r in zip(kept, refined)] \
            if refine is not None else kept
        report.order, report.kept = order, (np.array(stamps) / 1e9, frames, all_tracks, fills, set(unlabeled))
    return report


def _track_velocities(count: int, tracks, fills: dict) -> list[dict]:
    """Per frame ``{track id: (2,) velocity over the ground, world}``: the tracks' filter states and fills."""
    velocities = [{} for _ in range(count)]
    for track in tracks:
        for index, _, x in track.history:
            velocities[index][track.track_id] = x[2:]
    for track_id, track_fills in fills.items():
        for fill in track_fills:
            velocities[fill.frame_index][track_id] = fill.velocity_mps
    return velocities


def _write_track_boxes(source, labels_dir: Path, masks_dir: Path, order, stamps_s, frames, tracks, fills, skip: set, names, priors) -> int:
    """``boxes/<frame_id>.txt`` and ``.json`` of every labeled scan, fitted along the tracks (:mod:`caal.temporal.boxes`);
    returns how many boxes."""
    from caal.io.atomic import write_files_atomic
    from caal.io.box_files import box_files
    from caal.io.masks import read_frame_masks
    from caal.temporal.boxes import track_boxes

    rig = source.rig()
    masks, sizes = [], []
    for frame_id in order:
        frame_masks = None
        if frame_id not in skip:
            try:
                frame_masks = read_frame_masks(masks_dir, source.image_id_of(frame_id))
            except CaalError:
                frame_masks = None  # labeled without masks (an empty frame): no boxes
        masks.append(frame_masks)
        sizes.append(None if frame_masks is None else (int(frame_masks.size[1]), int(frame_masks.size[0])))
    boxes = track_boxes(frames, masks, [rig] * len(order), sizes, stamps_s, _track_velocities(len(order), tracks, fills), names, priors)
    camera, written = rig.camera, 0
    for frame_id, frame_boxes, size in zip(order, boxes, sizes):
        if frame_id in skip or size is None:
            continue
        text, json_text = box_files(frame_boxes, rig.T_cam_radar, camera.camera_matrix, camera.dist_coeffs, size)
        write_files_atomic(labels_dir / "boxes", {f"{frame_id}.txt": text, f"{frame_id}.json": json_text})
        written += len(frame_boxes)
    return written


def _write_refined(frames_dir: Path, labels_dir: Path, frame_id: str, result) -> None:
    """A refined frame's .label, .conf, .track and sidecar (the per-frame one, its labeled count updated, plus
    ``temporal``: the events)."""
    write_label_file(labels_dir / f"{frame_id}.label", pack_labels(result.class_id, result.instance_id))
    if result.confidence is not None:
        write_confidence_file(labels_dir / f"{frame_id}.conf", result.confidence)
    write_bytes_atomic(labels_dir / f"{frame_id}.track", result.track_id.astype("<u4").tobytes())
    sidecar_path = frames_dir / f"{frame_id}.json"
    try:
        sidecar = json.loads(sidecar_path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        sidecar = {}
    sidecar["points_labeled"] = int(np.count_nonzero(result.instance_id))
    sidecar["temporal"] = {"events": result.events}
    write_text_atomic(labels_dir / f"{frame_id}.json", json.dumps(sidecar) + "\n")


def _scan_columns(scan, radial) -> np.ndarray:
    """(N, 6) float32 x, y, z, strength, v_r raw, v_r compensated (the scan's own, else from the ego's velocity; NaN: none)."""
    out = np.full((scan.num_points, 6), np.nan, dtype=np.float32)
    out[:, :3] = scan.xyz_radar_m
    if scan.strength is not None:
        out[:, 3] = scan.strength
    out[:, 4] = scan.velocity_mps
    compensated = scan.velocity_compensated_mps if scan.velocity_compensated_mps is not None else radial
    if compensated is not None:
        out[:, 5] = compensated
    return out


def _write_accumulated(folder: Path, order, stamps, poses, columns, labels, tracks, fills: dict, skip: set, count: int) -> None:
    """``folder/<frame_id>.bin`` (M x 7 float32, View-of-Delft's radar_5_scans columns) and ``.label`` per labeled scan."""
    velocities = _track_velocities(len(order), tracks, fills)
    scans = [AccumulationScan(stamp, c, lab.class_id, lab.instance_id, lab.track_id, pose, v)
             for stamp, c, lab, pose, v in zip(stamps, columns, labels, poses, velocities)]
    folder.mkdir(exist_ok=True)
    for index, frame_id in enumerate(order):
        if frame_id in skip:
            continue
        cloud, class_id, instance = accumulate_scans(scans, index, count)
        write_bytes_atomic(folder / f"{frame_id}.bin", cloud.astype("<f4").tobytes())
        write_label_file(folder / f"{frame_id}.label", pack_labels(class_id, instance))
