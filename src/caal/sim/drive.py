"""A drive with time: the ego vehicle moving, objects on tracks, radar scans with Doppler, masks with per-frame ids.

Frames are consecutive radar scans of one drive (``DriveSpec.radar_rate_hz``). The **world** frame is the ego's
pose at the first scan: x forward, y left, z up, the road at z = 0. The ego follows a smooth path (speed and
yaw rate vary slowly; braking and accelerating pitch the body), the radar sits on its front bumper
(``T_EGO_RADAR``), so a turning ego moves the radar sideways too (the lever arm). Objects keep their identity
(``track_id``) from frame to frame: cars and trucks in lanes (with the ego, oncoming, overtaking, parked),
pedestrians and cyclists crossing; each moves at constant speed and turn rate. The static world (ground
clutter, walls along the road, poles) is fixed in the world, so its returns' raw Doppler is the radar's own
motion — what an ego-motion estimate reads.

Each scan is measured as :func:`caal.sim.labeling_scene.measure_scan` measures a single scene (faces the
radar sees, occlusion, ghosts, noise, field of view). Masks are the objects' silhouettes through the true
extrinsic at the scan's time, with the failures of a per-frame segmenter: ids that change from frame to frame
(no relation between frames), runs of frames where an object is missed (occlusion, night), a mask split in
two (a pole in front), a class confused (car / truck, person / bicycle), edges moved, false instances.

Truth per frame: each point's track id and class, the radar's pose in the world, its velocity and yaw rate,
and every object's box (radar frame) and velocity.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from caal.geometry import make_transform, rvec_to_matrix
from caal.io.boxes import Box3D
from caal.io.masks import encode_masks_json
from caal.model import CameraModel
from caal.segmentation.box_masks import paint_box_hulls
from caal.sim.labeling_scene import CLASS_NAMES, CLASSES, LabelingSceneSpec, SceneObject, boundary_error, draw_rig, false_instance, measure_scan

#: the radar on the ego's front bumper: ego (rear axle on the road, x forward, z up) -> radar, 4x4
T_EGO_RADAR = make_transform(np.eye(3), [3.6, 0.0, 0.8])
#: body pitch per longitudinal acceleration (nose down when braking), rad per m/s^2
PITCH_PER_ACCEL = np.radians(0.35)
#: classes a segmenter confuses with each other
CONFUSED = {"car": "truck", "truck": "car", "person": "bicycle", "bicycle": "person"}
_DT_S = 0.002  # integration step of the ego's path


@dataclass
class DriveSpec:
    """What a simulated drive looks like; the sensor noise and image are ``scene``'s."""

    duration_s: float = 6.0
    radar_rate_hz: float = 13.0
    #: ego speed range, m/s; the speed varies slowly (accelerations up to max_accel_mps2)
    ego_speed_mps: tuple[float, float] = (4.0, 15.0)
    max_accel_mps2: float = 1.5
    #: largest yaw rate of the ego's path, deg/s
    max_yaw_rate_dps: float = 8.0
    #: objects on the road at the start (some leave the view, some come into it)
    num_objects: tuple[int, int] = (6, 13)
    #: per object and frame: the probability that a run of missed frames starts, and its mean length (frames)
    miss_start_probability: float = 0.04
    miss_run_frames: float = 3.0
    #: per mask: split in two by a vertical gap; its class confused
    fragment_probability: float = 0.05
    class_confusion_probability: float = 0.03
    scene: LabelingSceneSpec = field(default_factory=LabelingSceneSpec)
    #: render the masks (False: radar and truth only, for ego-motion and tracking studies; masks are then empty,
    #: and the scans differ from the same seed's drive with masks: the masks draw from the same generator)
    masks: bool = True


@dataclass
class ObjectPath:
    """One object's motion: constant speed and turn rate from its start pose (world frame)."""

    track_id: int
    class_name: str
    size_m: np.ndarray  # (3,) length, width, height
    start_xy_m: np.ndarray  # (2,)
    heading_rad: float
    speed_mps: float
    yaw_rate_rad_s: float = 0.0

    def state(self, t_s: float) -> tuple[np.ndarray, float, np.ndarray]:
        """Centre (3,) m, heading rad and velocity (3,) m/s in the world at time ``t_s``."""
        heading = self.heading_rad + self.yaw_rate_rad_s * t_s
        if abs(self.yaw_rate_rad_s) < 1e-9:
            delta = self.speed_mps * t_s * np.array([np.cos(heading), np.sin(heading)])
        else:
            radius = self.speed_mps / self.yaw_rate_rad_s
            delta = radius * np.array([np.sin(heading) - np.sin(self.heading_rad), np.cos(self.heading_rad) - np.cos(heading)])
        centre = np.array([*(self.start_xy_m + delta), self.size_m[2] / 2])
        return centre, heading, self.speed_mps * np.array([np.cos(heading), np.sin(heading), 0.0])


@dataclass
class EgoPath:
    """The ego's path, integrated once at a fine step: pose, velocity and yaw rate at any time."""

    times_s: np.ndarray  # (T,)
    xy_m: np.ndarray  # (T, 2) rear axle on the road
    yaw_rad: np.ndarray  # (T,)
    speed_mps: np.ndarray  # (T,)
    yaw_rate_rad_s: np.ndarray  # (T,)
    accel_mps2: np.ndarray  # (T,)

    def _at(self, values: np.ndarray, t_s: float):
        return np.interp(t_s, self.times_s, values)

    def T_world_ego(self, t_s: float) -> np.ndarray:
        """(4, 4) ego -> world at ``t_s``: yaw about z, and the body's pitch from its acceleration."""
        yaw, pitch = self._at(self.yaw_rad, t_s), -PITCH_PER_ACCEL * self._at(self.accel_mps2, t_s)
        R = rvec_to_matrix([0.0, 0.0, yaw]) @ rvec_to_matrix([0.0, pitch, 0.0])
        return make_transform(R, [self._at(self.xy_m[:, 0], t_s), self._at(self.xy_m[:, 1], t_s), 0.0])

    def radar_velocity(self, t_s: float) -> tuple[np.ndarray, float]:
        """The radar's velocity (3,) m/s in radar axes (the ego's forward speed plus the yaw rate's lever arm)
        and the yaw rate (rad/s) at ``t_s``."""
        speed, yaw_rate = self._at(self.speed_mps, t_s), self._at(self.yaw_rate_rad_s, t_s)
        lever = T_EGO_RADAR[:3, 3]
        velocity_ego = np.array([speed, 0.0, 0.0]) + np.cross([0.0, 0.0, yaw_rate], lever)
        return T_EGO_RADAR[:3, :3].T @ velocity_ego, float(yaw_rate)


@dataclass
class DriveFrame:
    """One radar scan of a drive and its truth.

    Attributes
    ----------
    stamp_ns : scan time
    columns : (N, 7) float32 VoD radar columns (x, y, z, rcs, v_r, v_r_compensated, time), radar frame
    track_id : (N,) int, the object's track id (0 = background)
    class_index : (N,) int, into CLASS_NAMES + 1 (0 = background)
    masks : the frame's instance masks (masks JSON, ids of this frame only)
    mask_track_ids : {mask id: the track it shows, 0 for a false instance}
    T_world_radar : (4, 4) radar -> world
    velocity_radar_mps : (3,) the radar's velocity in radar axes
    yaw_rate_rad_s : the ego's yaw rate
    boxes : {track id: Box3D in the radar frame} of every object
    velocities_radar_mps : {track id: (3,) velocity in radar axes}
    """

    stamp_ns: int
    columns: np.ndarray
    track_id: np.ndarray
    class_index: np.ndarray
    masks: dict
    mask_track_ids: dict
    T_world_radar: np.ndarray
    velocity_radar_mps: np.ndarray
    yaw_rate_rad_s: float
    boxes: dict
    velocities_radar_mps: dict


@dataclass
class Drive:
    """A simulated drive: its frames, the rig (true and written extrinsic, camera) and the tracks."""

    frames: list[DriveFrame]
    T_cam_radar_true: np.ndarray
    T_cam_radar_written: np.ndarray
    camera: CameraModel
    tracks: list[ObjectPath]
    ego: EgoPath


def ego_path(rng: np.random.Generator, spec: DriveSpec) -> EgoPath:
    """A smooth path: speed and yaw rate as slow sinusoids within the spec's bounds, integrated at 2 ms."""
    times = np.arange(0.0, spec.duration_s + 1.0 + _DT_S, _DT_S)
    low, high = spec.ego_speed_mps
    mean = rng.uniform(low, high)
    # a speed change of amplitude A at angular frequency w accelerates by up to A w
    w_speed = rng.uniform(0.3, 1.0)
    amplitude = min(spec.max_accel_mps2 / w_speed, (high - low) / 2, mean - low + 0.5, high - mean + 0.5)
    phase = rng.uniform(0, 2 * np.pi)
    speed = mean + amplitude * np.sin(w_speed * times + phase)
    accel = amplitude * w_speed * np.cos(w_speed * times + phase)
    w_yaw = rng.uniform(0.2, 0.8)
    yaw_rate = np.radians(spec.max_yaw_rate_dps) * rng.uniform(0.2, 1.0) * np.sin(w_yaw * times + rng.uniform(0, 2 * np.pi))
    yaw = np.concatenate([[0.0], np.cumsum((yaw_rate[1:] + yaw_rate[:-1]) / 2 * _DT_S)])
    step = np.column_stack([np.cos(yaw), np.sin(yaw)]) * speed[:, None]
    xy = np.vstack([[0.0, 0.0], np.cumsum((step[1:] + step[:-1]) / 2 * _DT_S, axis=0)])
    return EgoPath(times, xy, yaw, speed, yaw_rate, accel)


def road_points(path: EgoPath, ahead_m, lateral_m) -> tuple[np.ndarray, np.ndarray]:
    """World points (K, 2) ``ahead_m`` (K,) along the ego's path (by distance travelled from the start) and
    ``lateral_m`` (K,) to its left, and the path's heading there (K,) (straight on beyond the path's ends)."""
    ahead_m, lateral_m = np.broadcast_arrays(np.atleast_1d(np.asarray(ahead_m, float)), np.atleast_1d(np.asarray(lateral_m, float)))
    travelled = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(path.xy_m, axis=0).T))])
    k = np.clip(np.searchsorted(travelled, ahead_m), 0, len(travelled) - 1)
    heading = path.yaw_rad[k]
    along = np.column_stack([np.cos(heading), np.sin(heading)])
    base = path.xy_m[k] + (ahead_m - travelled[k])[:, None] * along * ((ahead_m < 0) | (ahead_m > travelled[-1]))[:, None]
    return base + lateral_m[:, None] * np.column_stack([-along[:, 1], along[:, 0]]), heading


def place_tracks(rng: np.random.Generator, path: EgoPath, spec: DriveSpec) -> list[ObjectPath]:
    """Objects around the ego's path at the start: lane traffic (same way, oncoming, parked) and crossers."""
    tracks: list[ObjectPath] = []
    ego_speed = float(path.speed_mps[0])
    count = int(rng.integers(spec.num_objects[0], spec.num_objects[1] + 1))
    for _ in range(400):
        if len(tracks) == count:
            break
        name = CLASS_NAMES[rng.choice(len(CLASS_NAMES), p=[0.5, 0.12, 0.22, 0.16])]
        size = np.array(CLASSES[name][0]) * rng.uniform(0.9, 1.1, 3)
        ahead = rng.uniform(6.0, 60.0)
        yaw_rate = 0.0
        if name in ("car", "truck"):
            kind = rng.choice(["with", "oncoming", "parked"], p=[0.45, 0.3, 0.25])
            lateral = {"with": rng.choice([-3.5, 3.5]), "oncoming": rng.choice([3.5, 7.0]), "parked": rng.choice([-8.0, 8.0])}[kind] + rng.normal(0, 0.3)
            xy, heading = (v[0] for v in road_points(path, ahead, lateral))
            speed = {"with": max(ego_speed + rng.normal(0.0, 3.0), 0.0), "oncoming": rng.uniform(5.0, 15.0), "parked": 0.0}[kind]
            heading += np.pi if kind == "oncoming" else rng.normal(0, 0.03)
            if kind != "parked" and rng.uniform() < 0.15:  # a car turning off
                yaw_rate = rng.choice([-1.0, 1.0]) * rng.uniform(0.1, 0.3)
        else:
            # people and cyclists cross the road or walk along its side
            crossing = rng.uniform() < 0.6
            lateral = rng.uniform(-9.0, 9.0) if crossing else rng.choice([-6.5, 6.5]) + rng.normal(0, 0.5)
            xy, heading = (v[0] for v in road_points(path, ahead, lateral))
            heading += rng.choice([-np.pi / 2, np.pi / 2]) if crossing else rng.choice([0.0, np.pi])
            speed = rng.uniform(*CLASSES[name][4]) if rng.uniform() < CLASSES[name][3] else 0.0
        if any(np.hypot(*(xy - t.start_xy_m)) < (max(size[:2]) + max(t.size_m[:2])) / 2 + 0.5 for t in tracks):
            continue
        tracks.append(ObjectPath(len(tracks) + 1, str(name), size, xy, float(heading), float(speed), float(yaw_rate)))
    return tracks


def static_world(rng: np.random.Generator, path: EgoPath) -> tuple[np.ndarray, np.ndarray]:
    """Static scatterers fixed in the world along the path, (P, 3) m and their RCS (P,): ground clutter, walls
    beside the road, poles."""
    reach = float(np.sum(np.hypot(*np.diff(path.xy_m, axis=0).T))) + 80.0
    points, rcs = [], []

    def along(ahead, lateral, z, strength):
        points.append(np.column_stack([road_points(path, ahead, lateral)[0], z]))
        rcs.append(strength)

    n = int(reach * 4)
    along(rng.uniform(-5.0, reach, n), rng.uniform(-16.0, 16.0, n), np.abs(rng.normal(0, 0.08, n)), rng.normal(-8.0, 6.0, n))
    for side in (-1.0, 1.0):
        m = int(reach * 1.2)
        along(rng.uniform(-5.0, reach, m), side * rng.uniform(11.0, 14.0) + rng.normal(0, 0.2, m), rng.uniform(0.0, 6.0, m), rng.normal(2.0, 6.0, m))
    poles = int(reach / 8)
    per_pole = rng.integers(1, 4, poles)
    at = np.repeat(rng.uniform([-5.0, -12.0], [reach, 12.0], size=(poles, 2)), per_pole, axis=0)
    along(at[:, 0], at[:, 1], rng.uniform(0.3, 4.0, len(at)), rng.normal(8.0, 4.0, len(at)))
    return np.vstack(points), np.concatenate(rcs)


def _drive_masks(objects: list[SceneObject], missing: set, T_cam_radar, camera: CameraModel, spec: DriveSpec, rng):
    """The frame's masks (masks JSON) and {mask id: track id}: silhouettes with occlusion, ids drawn anew each
    frame, missed objects left out, fragments, class confusions, moved edges, false instances."""
    scene = spec.scene
    id_map = paint_box_hulls([o.box for o in objects], [o.instance_id for o in objects], T_cam_radar, camera.project, scene.image_size)
    masks, labels, owners, scores = [], [], [], []
    for obj in objects:
        if obj.instance_id in missing:
            continue
        mask = (id_map == obj.instance_id).view(np.uint8)
        area = int(np.count_nonzero(mask))
        if area < 80:
            continue
        mask = boundary_error(mask, area, rng)
        label = CONFUSED[obj.class_name] if rng.uniform() < spec.class_confusion_probability else obj.class_name
        pieces = [mask]
        if rng.uniform() < spec.fragment_probability:
            cols = np.flatnonzero(mask.any(axis=0))
            cut = int(rng.uniform(0.3, 0.7) * (cols[-1] - cols[0])) + cols[0]
            gap = max(2, (cols[-1] - cols[0]) // 8)
            left, right = mask.copy(), mask.copy()
            left[:, cut:] = 0
            right[:, : cut + gap] = 0
            pieces = [p for p in (left, right) if np.count_nonzero(p) >= 20]
        for piece in pieces:
            if np.count_nonzero(piece) >= 20:
                masks.append(piece)
                labels.append(label)
                owners.append(obj.instance_id)
                scores.append(float(np.clip(rng.normal(0.85, 0.08), 0.3, 0.999)))
    for _ in range(rng.poisson(scene.false_instances_per_frame)):
        mask, label, score = false_instance(scene.image_size, rng)
        masks.append(mask)
        labels.append(label)
        owners.append(0)
        scores.append(score)
    # ids that say nothing about the previous frame's: a fresh random order each frame
    ids = (rng.permutation(len(masks)) + 1).tolist()
    return encode_masks_json(masks, ids, labels, scores), dict(zip(ids, owners))


def simulate_drive(seed: int = 0, spec: DriveSpec | None = None) -> Drive:
    """A drive of ``spec.duration_s`` at ``spec.radar_rate_hz`` (module docstring), reproducible from ``seed``."""
    spec = spec or DriveSpec()
    rng = np.random.default_rng(seed)
    T_true, T_written, camera = draw_rig(rng, spec.scene)
    path = ego_path(rng, spec)
    tracks = place_tracks(rng, path, spec)
    world_points, world_rcs = static_world(rng, path)
    missing_left = {t.track_id: 0 for t in tracks}
    frames = []
    for k in range(int(spec.duration_s * spec.radar_rate_hz)):
        t_s = k / spec.radar_rate_hz
        T_world_radar = path.T_world_ego(t_s) @ T_EGO_RADAR
        R_radar_world = T_world_radar[:3, :3].T
        velocity_radar, yaw_rate = path.radar_velocity(t_s)
        objects, boxes, velocities = [], {}, {}
        for track in tracks:
            centre, heading, velocity = track.state(t_s)
            centre_radar = R_radar_world @ (centre - T_world_radar[:3, 3])
            rotation_radar = R_radar_world @ rvec_to_matrix([0.0, 0.0, heading])
            box = Box3D(centre_radar, track.size_m, rotation_radar, track.class_name)
            boxes[track.track_id], velocities[track.track_id] = box, R_radar_world @ velocity
            if 0.5 < centre_radar[0] < 90.0 and abs(np.arctan2(centre_radar[1], centre_radar[0])) < np.radians(60):
                objects.append(SceneObject(box, R_radar_world @ velocity, track.class_name, track.track_id))
        world_radar = (world_points - T_world_radar[:3, 3]) @ R_radar_world.T
        seen = (world_radar[:, 0] > 0.5) & (np.linalg.norm(world_radar, axis=1) < 75.0)

        def background(rng, seen=seen, world_radar=world_radar):
            detected = seen & (rng.uniform(size=len(seen)) < 0.7)  # each scatterer is detected most scans
            return [(world_radar[detected], world_rcs[detected] + rng.normal(0.0, 2.0, int(detected.sum())))]

        columns, track_id, class_index = measure_scan(objects, background, velocity_radar, rng, spec.scene)
        for track in tracks:  # runs of frames where the segmenter misses an object
            if missing_left[track.track_id] > 0:
                missing_left[track.track_id] -= 1
            elif rng.uniform() < spec.miss_start_probability:
                missing_left[track.track_id] = int(rng.geometric(1.0 / spec.miss_run_frames))
        missing = {tid for tid, left in missing_left.items() if left > 0}
        masks, mask_tracks = _drive_masks(objects, missing, T_true, camera, spec, rng) if spec.masks else ([], {})
        frames.append(DriveFrame(int(round(t_s * 1e9)), columns, track_id, class_index, masks, mask_tracks, T_world_radar,
                                 velocity_radar, yaw_rate, boxes, velocities))
    return Drive(frames, T_true, T_written, camera, tracks, path)
