"""Multi-scan accumulation: each scan with the ``count - 1`` scans before it, moved into its radar frame and
labeled (as View-of-Delft's ``radar_5_scans``, a denser cloud for a detector to train on).

An earlier scan's points move by the ego's motion between the two scans (the poses the tracks live in); the
points of a tracked object move also by the object's own motion, its track's velocity (world x, y) times the
time between the scans, so that a moving car's earlier points land on the car where it is now (View-of-Delft
leaves them where they were, a smear behind a moving object).

Columns (float32): x, y, z (m, the scan's radar frame), strength, v_r (raw), v_r ego-compensated, time (0 this
scan, -1 the one before, ...). Labels: the point's class as labeled; its instance: this scan's instance of
its track where the track is seen in this scan, a new id above this scan's ids per track that is not, and the
point's own instance (untracked) only for this scan's points.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class AccumulationScan:
    """What one scan gives to the accumulated clouds.

    Attributes
    ----------
    stamp_ns : the scan's time
    columns : (N, 6) float32 x, y, z (radar frame), strength, v_r raw, v_r compensated
    class_id, instance_id, track_id : (N,) its (refined) labels and track ids
    T_world_radar : (4, 4)
    track_velocity_mps : {track id: (2,) world x, y velocity at this scan}
    """

    stamp_ns: int
    columns: np.ndarray
    class_id: np.ndarray
    instance_id: np.ndarray
    track_id: np.ndarray
    T_world_radar: np.ndarray
    track_velocity_mps: dict


def accumulate(scans: list[AccumulationScan], index: int, count: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Scan ``index`` of ``scans`` (time order) with up to ``count - 1`` scans before it (module docstring):
    columns (M, 7) float32, class id (M,) and instance id (M,), this scan's points first."""
    current = scans[index]
    T_radar_world = np.linalg.inv(current.T_world_radar)
    columns, classes, instances = [], [], []
    instance_of_track = {int(t): int(np.bincount(current.instance_id[current.track_id == t]).argmax()) for t in np.unique(current.track_id) if t}
    next_instance = int(current.instance_id.max(initial=0)) + 1
    for age in range(min(count, index + 1)):
        scan = scans[index - age]
        xyz = scan.columns[:, :3].astype(float)
        if age:
            world = xyz @ scan.T_world_radar[:3, :3].T + scan.T_world_radar[:3, 3]
            dt_s = (current.stamp_ns - scan.stamp_ns) / 1e9
            for track in np.unique(scan.track_id):
                velocity = scan.track_velocity_mps.get(int(track)) if track else None
                if velocity is not None:
                    world[scan.track_id == track, :2] += np.asarray(velocity) * dt_s
            xyz = world @ T_radar_world[:3, :3].T + T_radar_world[:3, 3]
            instance = np.zeros(len(xyz), dtype=np.int64)
            for track in np.unique(scan.track_id[scan.track_id > 0]):
                if int(track) not in instance_of_track:
                    instance_of_track[int(track)] = next_instance
                    next_instance += 1
                instance[scan.track_id == track] = instance_of_track[int(track)]
            class_id = np.where(instance > 0, scan.class_id, 0)
        else:
            instance, class_id = scan.instance_id.astype(np.int64), scan.class_id
        block = np.empty((len(xyz), 7), dtype=np.float32)
        block[:, :3], block[:, 3:6], block[:, 6] = xyz, scan.columns[:, 3:6], -age
        columns.append(block)
        classes.append(np.asarray(class_id, dtype=np.int64))
        instances.append(instance)
    return np.concatenate(columns), np.concatenate(classes), np.concatenate(instances)
