"""Tracks over the labeled instances of a drive: a constant-velocity Kalman filter per object on the ground
plane (world frame), frame-to-frame association by the Hungarian method on the innovation's likelihood.

Each frame gives detections: one per labeled instance, its centre (the median of its points, world frame
x, y), its class, how many points it has and, when the scan has Doppler, its radial speed over the ground (the
median of its points' ego-compensated radial velocities): a measurement of the velocity along the ray (left
out when it is far from the track's), which also starts a new track moving (a car ahead on a highway moves at
tens of m/s in the world). A track predicts where its object is now; detections and tracks are paired by
:func:`scipy.optimize.linear_sum_assignment` over the innovation's negative log-likelihood (its squared
Mahalanobis distance plus log det of its covariance), pairs beyond the ``gate`` (chi-square, 2 dof, on the
distance) or of incompatible classes left out. An unpaired detection starts a track; a track unpaired for more
than ``max_missed`` frames ends. The position noise of a
detection grows with its range (the radar's angle noise, shrinking with its point count) and with its class's
size (which faces the radar sees moves the points' median).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.special import chdtri  # chi-square quantiles, without importing scipy.stats (slow to import)

from caal.labeling.classes import canonical_class
from caal.labeling.robust import CLASS_EXTENT_M

#: classes (caal's canonical names) a segmenter confuses: a track of one may take a detection of the other
_COMPATIBLE = {frozenset(("car", "truck")), frozenset(("pedestrian", "cyclist"))}


@dataclass
class TrackerConfig:
    """The tracker's noise model and track management."""

    #: acceleration noise (white, per axis), m/s^2
    accel_sigma_mps2: float = 2.0
    #: a detection's position noise: this floor plus the radar's angle noise at its range, over sqrt(points)
    position_sigma_m: float = 0.3
    angle_sigma_deg: float = 0.6
    #: the points' median moves by this fraction of the class's extent (CLASS_EXTENT_M) from frame to frame, 1 sigma
    extent_fraction: float = 0.3
    #: pairs beyond this chi-square probability (2 dof) are not associated
    gate_probability: float = 0.999
    #: a track unpaired for more frames than this ends
    max_missed: int = 5
    #: a new track's velocity is unknown within this, m/s (along the ray its Doppler fixes it, when known)
    initial_velocity_sigma_mps: float = 8.0
    #: a detection's radial speed over the ground (its points' median ego-compensated Doppler), 1 sigma, m/s
    doppler_sigma_mps: float = 0.5


@dataclass
class Detection:
    """One labeled instance of a frame: ``centre_m`` (2,) world x, y; its class; its point count; which instance
    of the frame it is (``key``, e.g. the frame's instance id); its range; its Doppler when known."""

    centre_m: np.ndarray
    class_name: str
    points: int
    key: int
    range_m: float = 10.0
    #: the object's radial speed over the ground, m/s (None: no Doppler), and the ray's horizontal part (2,) in the
    #: world (the unit ray from the radar to the centre, its z left out): radial = ray_xy . (vx, vy)
    radial_mps: float | None = None
    ray_xy: np.ndarray | None = None


@dataclass
class Track:
    """A track's state: x = (x, y, vx, vy) in the world, its covariance P (4, 4), and its history."""

    track_id: int
    x: np.ndarray
    P: np.ndarray
    class_votes: dict = field(default_factory=dict)
    missed: int = 0
    #: (frame index, detection key, state x (4,) after the update) of every frame it was paired in
    history: list = field(default_factory=list)

    @property
    def class_name(self) -> str:
        return max(self.class_votes, key=self.class_votes.get)


@lru_cache(maxsize=4096)
def _compatible(a: str, b: str) -> bool:
    a, b = canonical_class(a), canonical_class(b)
    return a == b or frozenset((a, b)) in _COMPATIBLE


#: a detection's radial speed is used when its innovation lies within this chi-square (1 dof, 99 %)
_DOPPLER_GATE = float(chdtri(1, 0.01))


@lru_cache(maxsize=1024)
def _class_extent_m(class_name: str) -> float:
    return CLASS_EXTENT_M.get(canonical_class(class_name), CLASS_EXTENT_M["other"])[0]


class Tracker:
    """Frame-by-frame tracking (module docstring): call :meth:`step` once per frame, in time order."""

    def __init__(self, config: TrackerConfig | None = None):
        self.config = config or TrackerConfig()
        self.tracks: list[Track] = []
        self.ended: list[Track] = []
        self._next_id = 1
        self._frame = -1
        self._last_time_s: float | None = None
        self._gate = float(chdtri(2, 1.0 - self.config.gate_probability))

    def _measurement_variance(self, detection: Detection) -> float:
        """m^2: the floor, the radar's angle noise at the detection's range over its points, and the object's own
        extent (which faces the radar sees moves the points' median by a fraction of the object's length)."""
        config = self.config
        angle = detection.range_m * np.radians(config.angle_sigma_deg)
        extent = _class_extent_m(detection.class_name)
        return float(config.position_sigma_m**2 + angle**2 / max(detection.points, 1) + (config.extent_fraction * extent) ** 2)

    def _predict(self, dt_s: float) -> None:
        F = np.eye(4)
        F[0, 2] = F[1, 3] = dt_s
        q = self.config.accel_sigma_mps2**2
        G = np.array([[dt_s**2 / 2, 0], [0, dt_s**2 / 2], [dt_s, 0], [0, dt_s]])
        Q = q * G @ G.T
        for track in self.tracks:
            track.x = F @ track.x
            track.P = F @ track.P @ F.T + Q

    def step(self, time_s: float, detections: list[Detection]) -> dict[int, int]:
        """Advance to ``time_s`` and take the frame's detections; returns {detection key: track id}."""
        self._frame += 1
        if self._last_time_s is not None:
            self._predict(time_s - self._last_time_s)
        self._last_time_s = time_s
        assigned: dict[int, int] = {}
        used_tracks, used_detections = set(), set()
        if self.tracks and detections:
            # every (track, detection) pair at once: innovations (T, D, 2) and their covariances (T, D, 2, 2)
            predicted = np.array([t.x[:2] for t in self.tracks])
            S_tracks = np.array([t.P[:2, :2] for t in self.tracks])
            R = np.array([self._measurement_variance(d) for d in detections])
            innovation = np.array([d.centre_m for d in detections])[None, :, :] - predicted[:, None, :]
            S = S_tracks[:, None] + R[None, :, None, None] * np.eye(2)
            distance2 = np.einsum("tdi,tdi->td", innovation, np.linalg.solve(S, innovation[..., None])[..., 0])
            classes = [d.class_name for d in detections]
            allowed = np.array([[_compatible(t.class_name, c) for c in classes] for t in self.tracks])
            inside = allowed & (distance2 <= self._gate)
            # pairs by their likelihood (the squared distance plus log det S): by the distance alone a young track, its
            # covariance wide, would take an established track's detection
            cost = np.where(inside, distance2 + np.log(np.linalg.det(S)), 1e9)
            rows, cols = linear_sum_assignment(cost)
            for t, d in zip(rows, cols):
                if inside[t, d]:
                    self._update(self.tracks[t], detections[d])
                    used_tracks.add(t)
                    used_detections.add(d)
                    assigned[detections[d].key] = self.tracks[t].track_id
        for t, track in enumerate(self.tracks):
            if t not in used_tracks:
                track.missed += 1
        for d, detection in enumerate(detections):
            if d not in used_detections:
                track = self._start(detection)
                assigned[detection.key] = track.track_id
        self.ended += [t for t in self.tracks if t.missed > self.config.max_missed]
        self.tracks = [t for t in self.tracks if t.missed <= self.config.max_missed]
        return assigned

    def _update(self, track: Track, detection: Detection) -> None:
        """The Kalman update with the detection's centre and, when known, its radial speed (a row on the velocity)."""
        H, z = np.eye(2, 4), np.asarray(detection.centre_m, dtype=float)
        R = np.diag([self._measurement_variance(detection)] * 2)
        row = None if detection.radial_mps is None else np.array([0.0, 0.0, *detection.ray_xy])
        # a radial speed far from the track's (the instance's points mostly another object's or the ground's) is left out
        if row is not None and (detection.radial_mps - row @ track.x) ** 2 <= _DOPPLER_GATE * (row @ track.P @ row + self.config.doppler_sigma_mps**2):
            H = np.vstack([H, row])
            z = np.append(z, detection.radial_mps)
            R = np.diag([*np.diag(R), self.config.doppler_sigma_mps**2])
        S = H @ track.P @ H.T + R
        K = track.P @ H.T @ np.linalg.inv(S)
        track.x = track.x + K @ (z - H @ track.x)
        track.P = (np.eye(4) - K @ H) @ track.P
        track.missed = 0
        track.class_votes[detection.class_name] = track.class_votes.get(detection.class_name, 0) + detection.points
        track.history.append((self._frame, detection.key, track.x.copy()))

    def _start(self, detection: Detection) -> Track:
        """A track at the detection; its velocity along the ray from the Doppler (across it unknown), else zero."""
        P = np.diag([self._measurement_variance(detection)] * 2 + [self.config.initial_velocity_sigma_mps**2] * 2)
        velocity = np.zeros(2)
        length = 0.0 if detection.ray_xy is None else float(np.linalg.norm(detection.ray_xy))
        if detection.radial_mps is not None and length > 0.1:  # a ray not near vertical
            along = np.asarray(detection.ray_xy, dtype=float) / length
            velocity = detection.radial_mps / length * along
            sigma_along = self.config.doppler_sigma_mps / length
            P[2:, 2:] = sigma_along**2 * np.outer(along, along) + self.config.initial_velocity_sigma_mps**2 * (np.eye(2) - np.outer(along, along))
        track = Track(self._next_id, np.array([*detection.centre_m, *velocity]), P, {detection.class_name: detection.points})
        track.history.append((self._frame, detection.key, track.x.copy()))
        self._next_id += 1
        self.tracks.append(track)
        return track


def frame_detections(xyz_radar_m: np.ndarray, instance: np.ndarray, class_of: dict, T_world_radar: np.ndarray, min_points: int = 1,
                     radial_mps: np.ndarray | None = None) -> tuple[list[Detection], np.ndarray, np.ndarray]:
    """A frame's detections (one per instance id > 0 with at least ``min_points`` points: the median of its points
    in the world; with ``radial_mps`` (N,), the points' ego-compensated radial speeds, their median as the
    detection's Doppler), and the frame's instance ids and each point's index into them (``np.unique``'s)."""
    xyz = np.asarray(xyz_radar_m, dtype=float)
    ids, inverse, counts = np.unique(np.asarray(instance), return_inverse=True, return_counts=True)
    R = T_world_radar[:3, :3]
    detections = []
    for k, key in enumerate(ids):
        if key == 0 or counts[k] < min_points:
            continue
        mine = inverse == k
        centre = np.median(xyz[mine], axis=0)
        distance = float(np.linalg.norm(centre))
        world = R @ centre + T_world_radar[:3, 3]
        radial = ray = None
        if radial_mps is not None and distance > 0:
            speeds = np.asarray(radial_mps)[mine]
            speeds = speeds[np.isfinite(speeds)]
            if len(speeds):
                radial, ray = float(np.median(speeds)), (R @ (centre / distance))[:2]
        detections.append(Detection(world[:2], class_of.get(int(key), "other"), int(counts[k]), int(key), distance, radial, ray))
    return detections, ids, inverse


def point_tracks(ids: np.ndarray, inverse: np.ndarray, assigned: dict[int, int]) -> np.ndarray:
    """(N,) uint32 each point's track id from its instance (``frame_detections``' ids and inverse; 0 = none)."""
    lookup = np.array([assigned.get(int(key), 0) for key in ids], dtype=np.uint32)
    return lookup[inverse] if len(ids) else np.zeros(len(inverse), dtype=np.uint32)


def track_instances(frames, config: TrackerConfig | None = None, min_points: int = 1) -> tuple[list[np.ndarray], Tracker]:
    """Track the labeled instances of a drive.

    ``frames``: per scan in time order, ``(stamp_ns, xyz_radar_m (N, 3), instance_id (N,), {instance id: class},
    T_world_radar (4, 4)[, radial_mps (N,)])`` (0 = unlabeled; the pose from odometry, the truth or
    :func:`caal.temporal.ego_motion.integrate_poses`; the optional radial speeds ego-compensated, or None). An
    instance with fewer than ``min_points`` points is not tracked. Returns per scan the (N,) uint32 track id of each point (0 = none) and the tracker (its tracks,
    ended and live, with their histories)."""
    tracker = Tracker(config)
    per_point = []
    for stamp_ns, xyz, instance, class_of, T_world_radar, *radial in frames:
        detections, ids, inverse = frame_detections(xyz, instance, class_of, T_world_radar, min_points, radial[0] if radial else None)
        per_point.append(point_tracks(ids, inverse, tracker.step(stamp_ns / 1e9, detections)))
    return per_point, tracker
