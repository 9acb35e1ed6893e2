"""Tracks for a labeled drive: read the scans and their per-frame labels in time order, estimate the ego's
motion from the radar, track the labeled instances, and write the over-time outputs next to the labels.

Outputs (in the labels folder, each file written atomically):

- ``<frame_id>.track``: one little-endian uint32 per point, the track id (0 = none);
- ``tracks.jsonl``: one line per track: ``id``, ``class`` (by vote over its frames, weighted by points),
  ``first_frame``, ``last_frame``, ``frames`` (per frame it was seen in: ``frame_id``, ``centre_m`` (x, y) and
  ``velocity_mps`` (x, y, over the ground) in that scan's radar frame, from the track's filter);
- ``ego_motion.jsonl``: per scan ``frame_id``, ``stamp_ns``, ``velocity_mps`` (3, radar axes) and its
  ``velocity_sigma_mps``, ``yaw_rate_rad_s`` and its ``yaw_rate_sigma_rad_s`` (null where not known),
  ``static_share`` and ``source`` ("radar": the scan's Doppler and registration).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from caal.errors import CaalError
from caal.io.atomic import write_bytes_atomic, write_text_atomic
from caal.io.labels import read_label_file
from caal.progress import progress as progress_bar
from caal.temporal.ego_motion import EgoMotion
from caal.temporal.tracker import Tracker, TrackerConfig, frame_detections, point_tracks


@dataclass
class TrackingReport:
    frames: int
    tracks: int
    #: frames without a label file (failed or not labeled): the tracks coast through them
    unlabeled: list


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


def track_labels(source, labels_dir: str | Path, config: TrackerConfig | None = None, progress: bool = True) -> TrackingReport:
    """Track the labeled instances of ``source`` (a recording or bag, scans with stamps and Doppler) whose
    per-frame labels ``caal label`` wrote into ``labels_dir``; write the module's outputs there."""
    labels_dir = Path(labels_dir)
    names = _class_names(labels_dir)
    frame_ids = source.frame_ids()
    ego, tracker = EgoMotion(), Tracker(config)
    poses, stamps, ego_rows, unlabeled, order = [], [], [], [], []
    for index, (frame_id, frame) in enumerate(progress_bar(source.read_frames(frame_ids), total=len(frame_ids), desc="tracks", unit="scan",
                                                           enabled=progress)):
        scan = frame.scan
        if scan.stamp_ns is None:
            raise CaalError("tracking needs each scan's time stamp (a recording or a bag; this data set has none)", source.path)
        if scan.velocity_mps is None:
            raise CaalError("tracking needs the radar's Doppler (its ego-motion comes from it)", source.path)
        if stamps and scan.stamp_ns <= stamps[-1]:
            raise CaalError(f"scan {frame_id} is not later than the one before it: tracking needs the scans in time order", source.path)
        motion, pose = ego.step(scan.stamp_ns, scan.xyz_radar_m, scan.velocity_mps)
        poses.append(pose)
        stamps.append(scan.stamp_ns)
        order.append(frame_id)
        velocity = motion.velocity
        ego_rows.append({"frame_id": frame_id, "stamp_ns": int(scan.stamp_ns),
                         "velocity_mps": None if velocity is None else _rounded(velocity.velocity_radar_mps),
                         "velocity_sigma_mps": None if velocity is None else _rounded(np.sqrt(np.diag(velocity.covariance_mps2))),
                         "yaw_rate_rad_s": None if motion.yaw_rate_rad_s is None else round(motion.yaw_rate_rad_s, 5),
                         "yaw_rate_sigma_rad_s": None if motion.yaw_rate_sigma_rad_s is None else round(motion.yaw_rate_sigma_rad_s, 5),
                         "static_share": None if velocity is None else round(velocity.static_share, 3), "source": "radar"})
        label_path = labels_dir / f"{frame_id}.label"
        if not label_path.exists():
            unlabeled.append(frame_id)
            tracker.step(scan.stamp_ns / 1e9, [])
            continue
        class_id, instance = read_label_file(label_path, scan.num_points)
        class_of = {}
        for key in np.unique(instance[instance > 0]):
            classes, counts = np.unique(class_id[instance == key], return_counts=True)
            class_of[int(key)] = names.get(int(classes[np.argmax(counts)]), "other")
        detections, ids, inverse = frame_detections(scan.xyz_radar_m, instance, class_of, pose)
        tracks = point_tracks(ids, inverse, tracker.step(scan.stamp_ns / 1e9, detections))
        write_bytes_atomic(labels_dir / f"{frame_id}.track", tracks.astype("<u4").tobytes())
    lines = []
    for track in sorted(tracker.ended + tracker.tracks, key=lambda t: t.track_id):
        frames = []
        for frame_index, _, x in track.history:
            R_radar_world, origin = poses[frame_index][:2, :2].T, poses[frame_index][:2, 3]
            frames.append({"frame_id": order[frame_index], "centre_m": _rounded(R_radar_world @ (x[:2] - origin)),
                           "velocity_mps": _rounded(R_radar_world @ x[2:])})
        lines.append(json.dumps({"id": track.track_id, "class": track.class_name, "first_frame": frames[0]["frame_id"],
                                 "last_frame": frames[-1]["frame_id"], "frames": frames}))
    write_text_atomic(labels_dir / "tracks.jsonl", "".join(line + "\n" for line in lines))
    write_text_atomic(labels_dir / "ego_motion.jsonl", "".join(json.dumps(row) + "\n" for row in ego_rows))
    return TrackingReport(len(order), len(lines), unlabeled)
