"""Temporal refinement: a drive's per-frame labels corrected with its tracks (:mod:`caal.temporal.tracker`).

A per-frame method labels each scan alone, so a frame where the segmenter missed an object leaves that
object's points unlabeled, a mask split in two gives two instances, a class flips between frames and a
one-frame false instance stays. With the tracks of the whole drive, per track seen in at least
``min_track_frames`` frames:

- **filled**: in a frame between two of its frames where no instance was paired with it (the segmenter missed
  it), the unlabeled points near where the track puts the object are given to it: its points of the nearest
  frame it was seen in, moved by the track (positions interpolated between the two frames), claim the points
  within ``margin_m`` on the ground plane and ``height_margin_m`` in height whose ego-compensated radial speed
  agrees with the track's velocity within ``doppler_tolerance_mps``; they get a new instance id, the track's
  class and ``filled_confidence``;
- **merged**: an instance of a frame the track was seen in, whose own track is short (a fragment: it starts and
  ends with the split), of a compatible class and lying mostly (``merge_fraction`` of its points) on the
  track's object, joins the track's instance in that frame;
- **class by vote**: every point of the track's instances takes the track's class (the vote over its frames,
  weighted by points).

A track seen in at most ``spurious_max_frames`` frames, away from the drive's first and last
``min_track_frames`` frames (where an object may just be coming or going) and not merged, is a one-frame
instance its neighbours contradict: ``spurious`` "drop" returns its points to the background (confidence
``dropped_confidence``), "keep" leaves it. Every change is listed per frame (:attr:`RefinedFrame.events`)
for the sidecar.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from caal.temporal.tracker import Track, _compatible


@dataclass
class RefineConfig:
    """Settings of :func:`refine_drive` (module docstring)."""

    # chosen on the tuning drives (benchmarks/tracking.py seeds 10-19), as the confidences
    min_track_frames: int = 3
    margin_m: float = 0.9
    height_margin_m: float = 0.5
    doppler_tolerance_mps: float = 2.0
    #: the confidence of a filled point: the share of filled points on the object their track follows (0.85)
    filled_confidence: float = 0.85
    merge_fraction: float = 0.6
    spurious_max_frames: int = 2
    spurious: str = "drop"
    #: the confidence of a point a dropped instance returns to the background: the share that is background (0.80)
    dropped_confidence: float = 0.80

    def __post_init__(self):
        if self.spurious not in ("drop", "keep"):
            raise ValueError(f"spurious must be 'drop' or 'keep', got {self.spurious!r}")


@dataclass
class FrameLabels:
    """One scan's per-frame labels and what refinement needs of the scan.

    Attributes
    ----------
    xyz_radar_m : (N, 3) points, radar frame
    radial_mps : (N,) ego-compensated radial velocity (the object's own), or None (no Doppler check)
    class_id, instance_id : (N,) the per-frame labels (0 = background)
    confidence : (N,) or None
    track_id : (N,) the tracker's track id per point (0 = none)
    T_world_radar : (4, 4) the radar's pose in the world the tracks live in
    """

    xyz_radar_m: np.ndarray
    radial_mps: np.ndarray | None
    class_id: np.ndarray
    instance_id: np.ndarray
    confidence: np.ndarray | None
    track_id: np.ndarray
    T_world_radar: np.ndarray


@dataclass
class RefinedFrame:
    """A frame's labels after refinement (arrays as :class:`FrameLabels`) and what changed (dicts: ``kind`` one of
    "filled", "merged", "dropped", "class"; ``track``; ``points``; for filled and merged the ``instance``)."""

    class_id: np.ndarray
    instance_id: np.ndarray
    confidence: np.ndarray | None
    track_id: np.ndarray
    events: list = field(default_factory=list)


@dataclass
class Fill:
    """A frame a track was filled in: its index and the track's interpolated centre and velocity (world x, y)."""

    track_id: int
    frame_index: int
    centre_m: np.ndarray
    velocity_mps: np.ndarray


def _world(frame: FrameLabels, select: np.ndarray) -> np.ndarray:
    return frame.xyz_radar_m[select] @ frame.T_world_radar[:3, :3].T + frame.T_world_radar[:3, 3]


class _Template:
    """A track's points in one frame (world), to be moved to where the track is in another frame."""

    def __init__(self, points_world: np.ndarray, centre_xy: np.ndarray):
        self.points, self.centre = points_world, centre_xy
        self.tree = cKDTree(points_world[:, :2])
        self.z = (points_world[:, 2].min(), points_world[:, 2].max())

    def near(self, points_world: np.ndarray, centre_xy: np.ndarray, config: RefineConfig) -> np.ndarray:
        """(M,) bool: points (M, 3) within the margins of this template moved to ``centre_xy``."""
        if not len(points_world):
            return np.zeros(0, dtype=bool)
        distance, _ = self.tree.query(points_world[:, :2] - (centre_xy - self.centre), distance_upper_bound=config.margin_m)
        z = points_world[:, 2]
        return np.isfinite(distance) & (z >= self.z[0] - config.height_margin_m) & (z <= self.z[1] + config.height_margin_m)


def _doppler_agrees(frame: FrameLabels, select: np.ndarray, velocity_world_xy: np.ndarray, config: RefineConfig) -> np.ndarray:
    if frame.radial_mps is None:
        return np.ones(int(np.count_nonzero(select)), dtype=bool)
    xyz = frame.xyz_radar_m[select]
    ray = xyz / np.maximum(np.linalg.norm(xyz, axis=1), 1e-9)[:, None]
    velocity_radar = frame.T_world_radar[:3, :3].T @ np.array([*velocity_world_xy, 0.0])
    return np.abs(frame.radial_mps[select] - ray @ velocity_radar) <= config.doppler_tolerance_mps


def refine_drive(frames: list[FrameLabels], tracks: list[Track], class_ids: dict[str, int], config: RefineConfig | None = None) -> tuple[list[RefinedFrame], list[Fill], set]:
    """Refine a drive's per-frame labels with its tracks (module docstring).

    ``frames``: the drive's scans in time order; ``tracks``: the tracker's tracks over them (ended and live, their
    ``history`` indexing ``frames``); ``class_ids``: class name -> class id of the labels. Returns the refined
    frames, the fills (for the tracks' list) and the ids of tracks that no longer label anything (merged into
    another or dropped)."""
    config = config or RefineConfig()
    out = [RefinedFrame(f.class_id.copy(), f.instance_id.copy(), None if f.confidence is None else f.confidence.copy(), f.track_id.copy()) for f in frames]
    lengths = {t.track_id: len(t.history) for t in tracks}
    long_tracks = [t for t in tracks if len(t.history) >= config.min_track_frames]
    fills, gone = [], set()
    next_instance = [int(f.instance_id.max(initial=0)) + 1 for f in frames]
    names = {v: k for k, v in class_ids.items()}

    def template(track_frame: tuple) -> _Template:
        index, key, x = track_frame
        frame = frames[index]
        return _Template(_world(frame, frame.instance_id == key), x[:2])

    for track in long_tracks:
        class_id = class_ids.get(track.class_name, class_ids.get("other", 0))
        paired = sorted(track.history, key=lambda h: h[0])
        templates = {h[0]: template(h) for h in paired}
        # merge fragments of the frames it was seen in, then vote its class
        for position, (index, key, x) in enumerate(paired):
            frame, result = frames[index], out[index]
            mine = frame.instance_id == key
            others = np.unique(result.instance_id[(result.instance_id > 0) & ~mine & (result.track_id != track.track_id)])
            neighbour = paired[position - 1] if position > 0 else paired[position + 1]
            reference = templates[neighbour[0]]
            for other in others:
                select = result.instance_id == other
                owner = np.unique(result.track_id[select])
                if len(owner) != 1 or lengths.get(int(owner[0]), 0) >= config.min_track_frames:
                    continue
                other_class = names.get(int(np.bincount(result.class_id[select]).argmax()), "other")
                if not _compatible(other_class, track.class_name):
                    continue
                if np.mean(reference.near(_world(frame, select), x[:2], config)) < config.merge_fraction:
                    continue
                result.instance_id[select], result.track_id[select] = key, track.track_id
                gone.add(int(owner[0]))
                result.events.append({"kind": "merged", "track": track.track_id, "instance": int(key), "from_instance": int(other), "points": int(select.sum())})
            select = result.instance_id == key
            changed = int(np.count_nonzero(result.class_id[select] != class_id))
            if changed:
                result.class_id[select] = class_id
                result.events.append({"kind": "class", "track": track.track_id, "instance": int(key), "points": changed, "class": track.class_name})
        # fill the frames between two it was seen in
        for (a, _, xa), (b, _, xb) in zip(paired, paired[1:]):
            for index in range(a + 1, b):
                alpha = (index - a) / (b - a)
                centre, velocity = (1 - alpha) * xa[:2] + alpha * xb[:2], (1 - alpha) * xa[2:] + alpha * xb[2:]
                frame, result = frames[index], out[index]
                free = np.flatnonzero(result.instance_id == 0)
                near = templates[a if alpha <= 0.5 else b].near(_world(frame, free), centre, config)
                candidates = free[near]
                claim = candidates[_doppler_agrees(frame, candidates, velocity, config)]
                if not len(claim):
                    continue
                instance = next_instance[index]
                next_instance[index] += 1
                result.instance_id[claim], result.class_id[claim], result.track_id[claim] = instance, class_id, track.track_id
                if result.confidence is not None:
                    result.confidence[claim] = config.filled_confidence
                fills.append(Fill(track.track_id, index, centre, velocity))
                result.events.append({"kind": "filled", "track": track.track_id, "instance": int(instance), "points": int(len(claim)),
                                      "reason": f"no instance of this frame was paired with track {track.track_id}; its points from the "
                                                f"track between the frames before and after"})
    if config.spurious == "drop":
        edge = config.min_track_frames
        for track in tracks:
            if len(track.history) > config.spurious_max_frames or track.track_id in gone:
                continue
            if any(index < edge or index >= len(frames) - edge for index, _, _ in track.history):
                continue
            for index, key, _ in track.history:
                result = out[index]
                select = (result.instance_id == key) & (result.track_id == track.track_id)
                if not select.any():
                    continue
                result.instance_id[select], result.class_id[select], result.track_id[select] = 0, 0, 0
                if result.confidence is not None:
                    result.confidence[select] = config.dropped_confidence
                result.events.append({"kind": "dropped", "track": track.track_id, "instance": int(key), "points": int(select.sum()),
                                      "reason": f"seen in {len(track.history)} frame(s) only, none of its neighbours has it"})
            gone.add(track.track_id)
    return out, fills, gone
