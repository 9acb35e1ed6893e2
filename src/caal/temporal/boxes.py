"""3D boxes along tracks: one size per tracked object, its heading from its motion, its path smoothed.

Per frame, each labeled instance with a mask gets a box (:func:`caal.boxes.fit.fit_boxes`) whose heading is its
track's direction of motion when the track moves faster than ``MOVING_MPS`` (else the frustum's and the road
prior's). A rigid object has one size: the track's is the inverse-variance mean of its frames' fitted sizes, and
every box of the track is fitted again with that size held (σ ``_HELD_SIZE_SIGMA_M``). Then the boxes' centres
are smoothed along the track (in the world, a straight line through the centres within ``_SMOOTH_S`` either side,
weighted by their sigma). An instance outside any track keeps its single-frame box.
"""

from __future__ import annotations

import numpy as np

from caal.boxes.fit import FittedBox, fit_boxes
from caal.boxes.priors import SizePrior, size_prior
from caal.labeling.classes import instance_class_names

#: a track faster than this over the ground gives its boxes their heading, m/s
MOVING_MPS = 1.0
#: the track's size, held in the second fit: its sigma, m
_HELD_SIZE_SIGMA_M = 0.05
#: the centres within this many seconds either side of a box's make its smoothed centre
_SMOOTH_S = 0.25


def _instances(frame, masks, names: dict[int, str], priors) -> list[dict]:
    """A frame's labeled instances that have a mask, with their points, track (majority of their points) and class."""
    ids, bounding = np.asarray(masks.ids), masks.bounding_boxes()
    instance = np.asarray(frame.instance_id, dtype=np.int64)
    class_of = instance_class_names(frame.class_id, instance, names)
    out = []
    for key in np.unique(instance[instance > 0]):
        key = int(key)
        found = np.flatnonzero(ids == key)
        if not len(found) or bounding[found[0], 0] < 0:
            continue  # refinement's fills have no mask: no frustum to fit
        select = instance == key
        name = class_of[key]
        tracks = np.asarray(frame.track_id)[select]
        track = int(np.bincount(tracks[tracks > 0]).argmax()) if np.any(tracks > 0) else 0
        out.append({"points": frame.xyz_radar_m[select], "bbox_px": bounding[found[0]], "prior": size_prior(name, priors), "class_name": name,
                    "instance_id": key, "score": float(masks.scores[found[0]]), "track_id": track})
    return out


def track_boxes(frames: list, masks: list, rigs: list, image_sizes: list, stamps_s: np.ndarray, velocities: list[dict],
                names: dict[int, str], priors: dict[str, SizePrior] | None = None) -> list[list[FittedBox]]:
    """Per frame, its boxes (module docstring). ``frames``: per frame its labels (:class:`caal.temporal.refine.FrameLabels`
    or a refined frame with ``xyz_radar_m``, ``class_id``, ``instance_id``, ``track_id`` and ``T_world_radar``),
    ``masks`` its :class:`caal.io.masks.InstanceMasks` (None: no boxes for the frame), ``rigs`` its
    :class:`caal.model.RigCalibration`, ``image_sizes`` (width, height), ``stamps_s`` (K,), ``velocities`` per
    frame ``{track id: (2,) velocity over the ground, world}``, ``names`` class id -> name."""
    instances = [[] if m is None else _instances(f, m, names, priors) for f, m in zip(frames, masks)]
    for k, items in enumerate(instances):
        R_radar_world = frames[k].T_world_radar[:2, :2].T
        for item in items:
            velocity = velocities[k].get(item["track_id"])
            if item["track_id"] and velocity is not None and np.linalg.norm(velocity) > MOVING_MPS:
                v = R_radar_world @ np.asarray(velocity)
                item["heading_rad"] = float(np.arctan2(v[1], v[0]))

    def fit_all() -> list[list[FittedBox]]:
        out = []
        for k, items in enumerate(instances):
            rig = rigs[k]
            boxes = fit_boxes(items, image_sizes[k], rig.camera.camera_matrix, rig.camera.dist_coeffs, rig.T_cam_radar) if items else []
            for box, item in zip(boxes, items):
                box.track_id = item["track_id"]
            out.append(boxes)
        return out

    first = fit_all()
    # one size per track: the inverse-variance mean of its boxes' sizes
    sums: dict[int, list] = {}
    for boxes in first:
        for box in boxes:
            if box.track_id:
                weight = 1.0 / np.maximum(np.asarray(box.sigma["size_m"], dtype=float), 0.02) ** 2
                entry = sums.setdefault(box.track_id, [np.zeros(3), np.zeros(3), 0])
                entry[0] += weight * box.size_m
                entry[1] += weight
                entry[2] += 1
    sizes = {track: tuple(total / weight) for track, (total, weight, count) in sums.items() if count >= 2}
    for items in instances:
        for item in items:
            if item["track_id"] in sizes:
                item["prior"] = SizePrior(sizes[item["track_id"]], (_HELD_SIZE_SIGMA_M,) * 3, item["prior"].depth)
    boxes = fit_all()
    _smooth_centres(boxes, frames, stamps_s)
    return boxes


def _smooth_centres(boxes: list[list[FittedBox]], frames: list, stamps_s: np.ndarray) -> None:
    """Each tracked box's centre moved onto the straight line (world, least squares weighted by the centres'
    sigma) through its track's centres within ``_SMOOTH_S`` of it; tracks seen in fewer than three frames stay."""
    by_track: dict[int, list] = {}
    for k, frame_boxes in enumerate(boxes):
        for box in frame_boxes:
            if box.track_id:
                T = frames[k].T_world_radar
                by_track.setdefault(box.track_id, []).append((k, box, T[:3, :3] @ box.centre_m + T[:3, 3]))
    for entries in by_track.values():
        if len(entries) < 3:
            continue
        times = np.array([stamps_s[k] for k, _, _ in entries])
        centres = np.array([c for _, _, c in entries])
        weights = np.array([1.0 / max(float(np.mean(np.asarray(b.sigma["centre_m"][:2], dtype=float) ** 2)), 1e-4) for _, b, _ in entries])
        for (k, box, _), t in zip(entries, times):
            near = np.abs(times - t) <= _SMOOTH_S
            if near.sum() < 3:
                continue
            dt, w = times[near] - t, weights[near]
            A = np.column_stack([np.ones(near.sum()), dt]) * np.sqrt(w)[:, None]
            solution, *_ = np.linalg.lstsq(A, centres[near][:, :2] * np.sqrt(w)[:, None], rcond=None)
            smoothed = np.array([*solution[0], centres[near][:, 2].mean()])
            T = frames[k].T_world_radar
            box.centre_m = T[:3, :3].T @ (smoothed - T[:3, 3])
