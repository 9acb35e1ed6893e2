"""``caal simulate labeling``: road scenes with per-point truth, instance masks and a VoD-layout dataset.

Each frame: cars, trucks, pedestrians and cyclists with class-typical size, RCS and Doppler
(micro-Doppler spread for people and cyclists); radar returns on the box faces the radar sees (radar
occlusion by nearer objects); ground clutter, building walls and poles behind the objects (which project
into their masks); range-extended multipath ghosts and ground-bounce ghosts. Masks are the objects'
projected silhouettes rendered with occlusion through the *true* extrinsic, then degraded: boundary
dilation/erosion, missed and false instances, score noise. The calibration written for labeling is
perturbed by a small error, as a real calibration would be.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from caal.geometry import make_transform, rvec_to_matrix
from caal.io.atomic import staging_folder
from caal.io.boxes import Box3D
from caal.io.kitti import kitti_calib_text
from caal.io.labels import pack_labels
from caal.io.masks import encode_masks_json
from caal.model import CameraModel
from caal.progress import progress as progress_bar
from caal.segmentation.box_masks import paint_box_hulls
from caal.sim.rig import R_CAM_RADAR_NOMINAL

#: objects with a corner nearer the camera than this get no mask (they straddle the image plane), m
_MIN_CORNER_DEPTH_M = 0.5

# class name (as a COCO-trained Mask2Former says it), size l w h [m], per-point RCS mean/sigma [dBsm],
# expected returns at 10 m, probability of moving, speed range [m/s], Doppler spread sigma [m/s]
CLASSES = {
    "car": ((4.4, 1.8, 1.5), (6.0, 6.0), 20.0, 0.5, (3.0, 14.0), 0.15),
    "truck": ((8.0, 2.5, 3.2), (9.0, 6.0), 36.0, 0.4, (3.0, 11.0), 0.15),
    "person": ((0.6, 0.6, 1.75), (-4.0, 4.0), 6.0, 0.7, (0.8, 2.0), 0.6),
    "bicycle": ((1.8, 0.6, 1.7), (-1.0, 5.0), 7.0, 0.9, (2.0, 7.0), 0.4),
}
CLASS_NAMES = list(CLASSES)
CLASS_WEIGHTS = np.array([0.5, 0.12, 0.22, 0.16])


@dataclass
class LabelingSceneSpec:
    num_frames: int = 200
    image_size: tuple[int, int] = (1936, 1216)
    focal_px: float = 1495.0
    range_sigma_m: float = 0.10
    azimuth_sigma_rad: float = np.radians(0.3)
    elevation_sigma_rad: float = np.radians(0.8)
    calibration_error_deg: float = 0.3
    calibration_error_m: float = 0.03
    missed_instance_probability: float = 0.06
    false_instances_per_frame: float = 0.3
    ghost_probability: float = 0.08
    #: (4, 4) error applied to the written extrinsic, T_written = error @ T_true; None draws one from
    #: calibration_error_deg / calibration_error_m (the demo passes the error its calibration made)
    calibration_error: np.ndarray | None = None


@dataclass
class SceneObject:
    box: Box3D  # radar frame
    velocity_radar_mps: np.ndarray  # (3,)
    class_name: str
    instance_id: int


def _place_objects(rng: np.random.Generator, count: int) -> list[SceneObject]:
    objects: list[SceneObject] = []
    ground_z = -0.8
    for _ in range(200):
        if len(objects) == count:
            break
        name = CLASS_NAMES[rng.choice(len(CLASS_NAMES), p=CLASS_WEIGHTS)]
        size, _, _, p_move, speeds, _ = CLASSES[name]
        size = np.array(size) * rng.uniform(0.9, 1.1, 3)
        x, y = rng.uniform(5.0, 45.0), rng.uniform(-10.0, 10.0)
        if abs(np.arctan2(y, x)) > np.radians(40):
            continue
        heading = rng.choice([0.0, np.pi]) + rng.normal(0, 0.15) if rng.uniform() < 0.8 else rng.uniform(-np.pi, np.pi)
        center = np.array([x, y, ground_z + size[2] / 2])
        # no two objects overlap on the ground
        if any(np.hypot(*(center[:2] - o.box.center_m[:2])) < (max(size[:2]) + max(o.box.size_m[:2])) / 2 + 0.3 for o in objects):
            continue
        rotation = rvec_to_matrix([0.0, 0.0, heading])
        moving = rng.uniform() < p_move
        speed = rng.uniform(*speeds) if moving else 0.0
        velocity = rotation @ np.array([speed, 0.0, 0.0])
        objects.append(SceneObject(Box3D(center, size, rotation, name), velocity, name, len(objects) + 1))
    return objects


def _ray_hits_box(origin_to_points: np.ndarray, box: Box3D) -> np.ndarray:
    """For rays from the radar origin to points (P, 3): distance to the box entry, inf when missed (slab test)."""
    local_dir = origin_to_points @ box.rotation  # box axes
    local_origin = -box.center_m @ box.rotation
    half = box.size_m / 2
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (-half - local_origin) / local_dir
        t2 = (half - local_origin) / local_dir
    t_near = np.nanmax(np.minimum(t1, t2), axis=1)
    t_far = np.nanmin(np.maximum(t1, t2), axis=1)
    hit = (t_near <= t_far) & (t_far > 0)
    return np.where(hit, np.maximum(t_near, 0.0), np.inf)


def _surface_returns(obj: SceneObject, rng: np.random.Generator) -> np.ndarray:
    """Points (P, 3) on the box faces that look at the radar, count ~ 1/range."""
    box = obj.box
    _, _, at_10m, _, _, _ = CLASSES[obj.class_name]
    distance = np.linalg.norm(box.center_m)
    count = rng.poisson(at_10m * min(10.0 / distance, 2.5))
    if count == 0:
        return np.zeros((0, 3))
    faces = []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            normal = sign * box.rotation[:, axis]
            face_center = box.center_m + normal * box.size_m[axis] / 2
            facing = -(face_center @ normal) / np.linalg.norm(face_center)
            if facing > 0.05 and axis != 2 or (axis == 2 and sign > 0 and facing > 0.05):
                others = [a for a in range(3) if a != axis]
                area = box.size_m[others[0]] * box.size_m[others[1]]
                faces.append((axis, sign, others, area * facing))
    if not faces:
        return np.zeros((0, 3))
    weights = np.array([f[3] for f in faces])
    choice = rng.choice(len(faces), size=count, p=weights / weights.sum())
    local = np.zeros((count, 3))
    for k, (axis, sign, others, _) in enumerate(faces):
        rows = choice == k
        local[rows, axis] = sign * box.size_m[axis] / 2 * rng.uniform(0.85, 1.0, rows.sum())
        for other in others:
            local[rows, other] = rng.uniform(-0.48, 0.48, rows.sum()) * box.size_m[other]
    return box.center_m + local @ box.rotation.T


def simulate_frame(rng: np.random.Generator, spec: LabelingSceneSpec, T_cam_radar: np.ndarray, camera_matrix: np.ndarray):
    """One frame: points (N, 7) VoD columns, truth instance (N,), truth class index (N,), objects, masks."""
    ego_speed = rng.uniform(0.0, 12.0)
    ego_velocity = np.array([ego_speed, 0.0, 0.0])
    objects = _place_objects(rng, int(rng.integers(3, 11)))
    columns, instance, class_index = measure_scan(objects, _street_background, ego_velocity, rng, spec)
    masks = _render_masks(objects, T_cam_radar, camera_matrix, spec, rng)
    return columns, instance, class_index, objects, masks


def _street_background(rng: np.random.Generator) -> list[tuple[np.ndarray, np.ndarray]]:
    """Static background in the radar frame, [(points (P, 3), rcs (P,))]: ground clutter, building walls, a
    facade across the far end, poles."""
    ground_z = -0.8
    parts = []
    n = int(rng.integers(80, 200))
    r = np.sqrt(rng.uniform(3.0**2, 70.0**2, n))
    az = rng.uniform(-np.radians(55), np.radians(55), n)
    parts.append((np.column_stack([r * np.cos(az), r * np.sin(az), ground_z + np.abs(rng.normal(0, 0.08, n))]), rng.normal(-8.0, 6.0, n)))
    for side in (-1.0, 1.0):
        m = int(rng.integers(30, 80))
        parts.append((np.column_stack([rng.uniform(5, 70, m), side * rng.uniform(11, 14) + rng.normal(0, 0.2, m), ground_z + rng.uniform(0, 6, m)]), rng.normal(2.0, 6.0, m)))
    m = int(rng.integers(20, 60))
    parts.append((np.column_stack([rng.uniform(50, 65) + rng.normal(0, 0.3, m), rng.uniform(-15, 15, m), ground_z + rng.uniform(0, 8, m)]), rng.normal(3.0, 6.0, m)))
    poles = rng.uniform([5, -12], [60, 12], size=(int(rng.integers(3, 9)), 2))
    for x, y in poles:
        k = int(rng.integers(1, 4))
        parts.append((np.column_stack([np.full(k, x), np.full(k, y), ground_z + rng.uniform(0.3, 4, k)]), rng.normal(8.0, 4.0, k)))
    return parts


def measure_scan(objects: list[SceneObject], background, ego_velocity: np.ndarray, rng: np.random.Generator, spec: LabelingSceneSpec):
    """One radar scan of ``objects`` (radar frame) and the static ``background(rng)`` ([(points (P, 3), rcs (P,))]),
    seen by a radar moving at ``ego_velocity`` (3,) m/s (radar axes): returns on the faces the radar sees (not
    through nearer objects), multipath ghosts, background behind objects mostly hidden, raw and ego-compensated
    Doppler, spherical noise and the field of view.

    Returns points (N, 7) VoD columns (x, y, z, rcs, v_r, v_r_compensated, time), truth instance (N,) (the
    objects' ``instance_id``, 0 = background) and truth class index (N,) (into CLASS_NAMES, + 1; 0 = background).
    """
    parts, truth_inst = [], []

    def add(points, velocity_world, rcs, instance):
        points = np.asarray(points, dtype=float).reshape(-1, 3)
        parts.append((points, np.broadcast_to(velocity_world, points.shape).astype(float), np.asarray(rcs, dtype=float)))
        truth_inst.append(np.full(len(points), instance))

    for obj in objects:
        surface = _surface_returns(obj, rng)
        if len(surface) == 0:
            continue
        # the radar cannot see through nearer objects
        rays = surface
        own = np.linalg.norm(rays, axis=1)
        blocked = np.zeros(len(rays), dtype=bool)
        for other in objects:
            if other is not obj:
                blocked |= _ray_hits_box(rays / own[:, None], other.box) < own - 0.3
        surface = surface[~blocked]
        _, (rcs_mean, rcs_sigma), _, _, _, spread = CLASSES[obj.class_name]
        velocity = obj.velocity_radar_mps + rng.normal(0.0, spread, (len(surface), 3)) * (np.linalg.norm(obj.velocity_radar_mps) > 0)
        add(surface, velocity, rng.normal(rcs_mean, rcs_sigma, len(surface)), obj.instance_id)
        # multipath: returns reported further along the same ray (and a ground-bounce image)
        ghosts = surface[rng.uniform(size=len(surface)) < spec.ghost_probability]
        if len(ghosts):
            extension = rng.uniform(1.5, 6.0, len(ghosts))
            ghosts = ghosts * (1 + extension / np.linalg.norm(ghosts, axis=1))[:, None]
            add(ghosts, obj.velocity_radar_mps, rng.normal(rcs_mean - 8.0, rcs_sigma, len(ghosts)), 0)
    for points, rcs in background(rng):
        add(points, 0.0, rcs, 0)

    points = np.vstack([p[0] for p in parts])
    velocity_world = np.vstack([p[1] for p in parts])
    rcs = np.concatenate([p[2] for p in parts])
    instance = np.concatenate(truth_inst)
    # background behind objects is mostly hidden; ~15 % still comes back (under the vehicle body,
    # around edges, via multipath) and projects into the object's mask
    rng_m = np.linalg.norm(points, axis=1)
    hidden = np.zeros(len(points), dtype=bool)
    for obj in objects:
        hidden |= (instance != obj.instance_id) & (_ray_hits_box(points / rng_m[:, None], obj.box) < rng_m - 0.3)
    keep = ~hidden | (rng.uniform(size=len(points)) < 0.15)
    points, velocity_world, rcs, instance, rng_m = points[keep], velocity_world[keep], rcs[keep], instance[keep], rng_m[keep]
    line_of_sight = points / rng_m[:, None]
    radial = np.sum((velocity_world - ego_velocity) * line_of_sight, axis=1) + rng.normal(0, 0.05, len(points))
    compensated = np.sum(velocity_world * line_of_sight, axis=1) + rng.normal(0, 0.08, len(points))
    # spherical measurement noise and the field of view (110 x 45 deg, 0.5-200 m)
    az = np.arctan2(points[:, 1], points[:, 0]) + rng.normal(0, spec.azimuth_sigma_rad, len(points))
    el = np.arcsin(points[:, 2] / rng_m) + rng.normal(0, spec.elevation_sigma_rad, len(points))
    rr = rng_m + rng.normal(0, spec.range_sigma_m, len(points))
    fov = (np.abs(az) < np.radians(55)) & (np.abs(el) < np.radians(22.5)) & (rr > 0.5) & (rr < 200)
    measured = np.column_stack([rr * np.cos(el) * np.cos(az), rr * np.cos(el) * np.sin(az), rr * np.sin(el)])[fov]
    columns = np.column_stack([measured, rcs[fov], radial[fov], compensated[fov], np.zeros(fov.sum())]).astype(np.float32)
    instance = instance[fov]
    order = rng.permutation(len(columns))
    columns, instance = columns[order], instance[order]
    class_index = np.zeros(len(instance), dtype=np.int64)
    for obj in objects:
        class_index[instance == obj.instance_id] = CLASS_NAMES.index(obj.class_name) + 1
    return columns, instance, class_index


def _render_masks(objects, T_cam_radar, camera_matrix, spec: LabelingSceneSpec, rng):
    """Instance masks: silhouettes with occlusion (painter's order), then realistic segmentation errors."""
    width, height = spec.image_size
    camera = CameraModel(camera_matrix, np.zeros(5), width, height)
    id_map = paint_box_hulls([o.box for o in objects], [o.instance_id for o in objects], T_cam_radar, camera.project, spec.image_size, _MIN_CORNER_DEPTH_M)
    masks, ids, labels, scores = [], [], [], []
    next_id = 1
    for obj in objects:
        mask = (id_map == obj.instance_id).view(np.uint8)
        area = int(np.count_nonzero(mask))
        if area < 80 or rng.uniform() < spec.missed_instance_probability * (1 + 200.0 / max(area, 1) ** 0.5):
            continue
        mask = boundary_error(mask, area, rng)
        if np.count_nonzero(mask) < 20:
            continue
        masks.append(mask)
        ids.append(next_id)
        labels.append(obj.class_name)
        scores.append(float(np.clip(rng.normal(0.85, 0.08), 0.3, 0.999)))
        next_id += 1
    for _ in range(rng.poisson(spec.false_instances_per_frame)):
        mask, label, score = false_instance(spec.image_size, rng)
        masks.append(mask)
        ids.append(next_id)
        labels.append(label)
        scores.append(score)
        next_id += 1
    return encode_masks_json(masks, ids, labels, scores)


def false_instance(image_size: tuple[int, int], rng: np.random.Generator) -> tuple[np.ndarray, str, float]:
    """A segmenter's false instance in an image of ``image_size`` (width, height): an ellipse (H, W) uint8 in the
    road's band of rows, a random class and a low score."""
    width, height = image_size
    mask = np.zeros((height, width), np.uint8)
    center = (int(rng.uniform(100, width - 100)), int(rng.uniform(height * 0.35, height * 0.7)))
    axes = (int(rng.uniform(15, 120)), int(rng.uniform(20, 120)))
    cv2.ellipse(mask, center, axes, float(rng.uniform(0, 180)), 0, 360, 1, -1)
    return mask, CLASS_NAMES[rng.integers(len(CLASS_NAMES))], float(rng.uniform(0.3, 0.7))


def boundary_error(mask: np.ndarray, area: int, rng: np.random.Generator) -> np.ndarray:
    """``mask`` (H, W) uint8 (C order) dilated or eroded by about 2 % of the object's size (its ``area`` px), as a
    segmenter's edges are. A changed mask is a new array in Fortran order (as COCO RLE encodes)."""
    radius = int(round(rng.normal(0.0, 0.02) * np.sqrt(area)))
    if not radius:
        return mask
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * abs(radius) + 1, 2 * abs(radius) + 1))
    # only the mask's box and a margin wider than the kernel can change: the kernel never reaches past the
    # crop from a set pixel, so the crop's result is the whole image's
    mask = np.ascontiguousarray(mask)
    x, y, w, h = cv2.boundingRect(mask)
    out = np.zeros(mask.shape, np.uint8, order="F")
    if w and h:
        margin = abs(radius) + 1
        y0, y1, x0, x1 = max(y - margin, 0), min(y + h + margin, mask.shape[0]), max(x - margin, 0), min(x + w + margin, mask.shape[1])
        crop = np.ascontiguousarray(mask[y0:y1, x0:x1])
        out[y0:y1, x0:x1] = cv2.dilate(crop, kernel) if radius > 0 else cv2.erode(crop, kernel)
    return out


def _kitti_label_rows(objects: list[SceneObject], T_cam_radar: np.ndarray) -> str:
    rows = []
    for obj in objects:
        box_cam = obj.box.transformed(T_cam_radar)
        l, w, h = obj.box.size_m
        bottom = box_cam.center_m + np.array([0.0, h / 2, 0.0])
        heading_cam = box_cam.rotation[:, 0]
        rotation_y = float(np.arctan2(-heading_cam[2], heading_cam[0]))
        rows.append(f"{obj.class_name} 0 0 0 0 0 0 0 {h:.4f} {w:.4f} {l:.4f} {bottom[0]:.4f} {bottom[1]:.4f} {bottom[2]:.4f} {rotation_y:.6f}")
    return "\n".join(rows) + ("\n" if rows else "")


def draw_rig(rng: np.random.Generator, spec: LabelingSceneSpec) -> tuple[np.ndarray, np.ndarray, CameraModel]:
    """The drive's rig: true ``T_cam_radar`` (4, 4), the calibrated one written for labeling (4, 4), the camera."""
    T_true = make_transform(rvec_to_matrix(np.radians(rng.uniform(-2, 2, 3))) @ R_CAM_RADAR_NOMINAL, [0.05, 0.9, 1.4] + rng.uniform(-0.05, 0.05, 3))
    error = make_transform(rvec_to_matrix(rng.normal(0, 1, 3) / np.sqrt(3) * np.radians(spec.calibration_error_deg)), rng.normal(0, 1, 3) / np.sqrt(3) * spec.calibration_error_m)
    if spec.calibration_error is not None:
        error = np.asarray(spec.calibration_error, dtype=float)
    width, height = spec.image_size
    camera = CameraModel(np.array([[spec.focal_px, 0, width / 2], [0, spec.focal_px, height / 2 + 20], [0, 0, 1.0]]), np.zeros(5), width, height, "sim_camera")
    return T_true, error @ T_true, camera


def simulate_labeling_dataset(out_dir: str | Path, seed: int = 0, spec: LabelingSceneSpec | None = None, progress: bool = True) -> Path:
    """Write ``out_dir`` in the View-of-Delft layout plus ``masks/`` and per-point ``truth/``.

    ``velodyne/<id>.bin`` (N x 7 float32), ``calib/<id>.txt`` (with the perturbed extrinsic),
    ``label_2/<id>.txt`` (KITTI boxes, camera frame), ``masks/<id>.json``, ``truth/<id>.label`` and
    ``truth/classes.json`` (per-point truth, SemanticKITTI layout, instance = object id).
    """
    spec = spec or LabelingSceneSpec()
    out_dir = Path(out_dir)
    rng = np.random.default_rng(seed)
    T_true, T_calibrated, camera = draw_rig(rng, spec)
    camera_matrix = camera.camera_matrix
    with staging_folder(out_dir) as staging:
        for sub in ("velodyne", "calib", "label_2", "masks", "truth"):
            (staging / sub).mkdir()
        calib_text = kitti_calib_text(camera_matrix, T_calibrated)
        for index in progress_bar(range(spec.num_frames), desc="simulate", unit="frame", enabled=progress):
            frame_id = f"{index:05d}"
            columns, instance, class_index, objects, masks = simulate_frame(rng, spec, T_true, camera_matrix)
            columns.astype("<f4").tofile(staging / "velodyne" / f"{frame_id}.bin")
            (staging / "calib" / f"{frame_id}.txt").write_text(calib_text)
            (staging / "label_2" / f"{frame_id}.txt").write_text(_kitti_label_rows(objects, T_true))
            (staging / "masks" / f"{frame_id}.json").write_text(json.dumps(masks))
            pack_labels(class_index, instance).astype("<u4").tofile(staging / "truth" / f"{frame_id}.label")
        classes = {"0": "unlabeled"} | {str(i + 1): name for i, name in enumerate(CLASS_NAMES)}
        (staging / "truth" / "classes.json").write_text(json.dumps(classes, indent=2) + "\n")
        (staging / "truth_calibration.json").write_text(
            json.dumps({"T_cam_radar_true": T_true.tolist(), "T_cam_radar_written": T_calibrated.tolist(), "seed": seed}, indent=1)
        )
    return out_dir
