"""``caal simulate calibration``: a complete session folder (DESIGN.md layout) plus truth.yaml."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import yaml

from scipy.spatial.transform import Rotation

from caal.geometry import invert_transform, make_transform, matrix_to_rvec, transform_points
from caal.io.atomic import staging_folder
from caal.io.camera_info import write_camera_info
from caal.io.extrinsics import read_extrinsics_yaml
from caal.io.radar_csv import radar_csv_text
from caal.io.target import TargetSpec, write_target
from caal.model import RadarScan
from caal.progress import progress as progress_bar
from caal.sim.camera_render import SceneRenderer
from caal.sim.radar_scene import SceneOptions, make_static_scene, simulate_radar_frame
from caal.sim.rig import CameraSpec, RadarSpec, make_rig
from caal.sim.target_poses import TargetPlacement, place_targets

START_NS = 1_700_000_000_000_000_000
POSE_SPACING_NS = 8_000_000_000
POSE_WINDOW_NS = 600_000_000


@dataclass
class SessionSpec:
    """What to simulate. Defaults follow the paper: 24 poses, Table I sensors."""

    num_poses: int = 24
    images_per_pose: int = 2
    radar_frames_per_pose: int = 3
    target: TargetSpec = field(default_factory=TargetSpec)
    radar: RadarSpec = field(default_factory=RadarSpec)
    camera: CameraSpec = field(default_factory=CameraSpec)
    scene: SceneOptions = field(default_factory=SceneOptions)
    range_m: tuple[float, float] = (3.2, 5.5)
    max_tilt_deg: float = 25.0
    jpeg_quality: int = 92
    #: a photograph (path) to render the static scene from instead of the procedural street, e.g. a
    #: real street image: its facades, foliage and signs are what makes a board search hard
    backdrop_image: str | None = None
    #: more radars beside the front one (``radar/``): corner radars written to ``radar_2/``, ``radar_3/``, ...
    #: (left, right, left, ...), each yawed ~30 deg outwards, seeing the poses inside its own field of view
    extra_radars: int = 0
    #: draw the rig (extrinsic, camera) from this seed instead of the session's: sessions of one rig
    rig_seed: int | None = None


#: corner radar mounts relative to the front radar: (x, y, z) m and yaw deg, alternating left and right
_CORNER_MOUNTS = [((-0.35, 0.75, -0.05), 30.0), ((-0.35, -0.75, -0.05), -30.0)]


def corner_radar_transforms(T_cam_radar: np.ndarray, count: int, rng: np.random.Generator) -> list[np.ndarray]:
    """``T_cam_radar_i`` (4, 4) of ``count`` corner radars: the front radar's extrinsic composed with a
    corner mount (:data:`_CORNER_MOUNTS`), a few centimetres and degrees off nominal."""
    transforms = []
    for k in range(count):
        (x, y, z), yaw = _CORNER_MOUNTS[k % 2]
        angles = np.radians([rng.uniform(-2, 2), rng.uniform(-2, 2), yaw + rng.uniform(-3, 3)])  # roll, pitch, yaw about radar x, y, z
        T_radar_corner = make_transform(Rotation.from_euler("xyz", angles).as_matrix(), np.array([x, y, z]) + rng.uniform(-0.05, 0.05, 3) + [0, 0, 0.1 * (k // 2)])
        transforms.append(T_cam_radar @ T_radar_corner)
    return transforms


def _floats(array) -> list:
    return np.asarray(array, dtype=float).round(12).tolist()


def _write_radar_csv(path: Path, frame: np.ndarray) -> None:
    """A simulated frame (N, 5) range, azimuth, elevation, velocity, RCS as the session's CSV (micro-unit precision)."""
    scan = RadarScan.from_spherical(path.stem, int(path.stem), frame[:, :3], velocity_mps=frame[:, 3], strength=frame[:, 4], strength_kind="rcs_dbsm")
    path.write_text(radar_csv_text(scan, fmt="%.6f"))


def simulate_calibration_session(out_dir: str | Path, seed: int = 0, spec: SessionSpec | None = None, progress: bool = True) -> dict:
    """Write a simulated session to ``out_dir`` and return its truth (also written as truth.yaml).

    The folder is assembled under a temporary name and renamed at the end, so an interrupted run
    leaves nothing behind. ``out_dir`` must not exist or be empty.
    """
    spec = spec or SessionSpec()
    rng = np.random.default_rng(seed)
    rig = make_rig(rng if spec.rig_seed is None else np.random.default_rng([spec.rig_seed, 7]), spec.radar, spec.camera)
    placements = place_targets(rig, spec.target, spec.num_poses, rng, spec.range_m, spec.max_tilt_deg)
    scene = make_static_scene(rig, rng, spec.scene)
    renderer = SceneRenderer(rig, rng, read_backdrop(spec))
    # corner radars draw from their own generator: a session's front radar does not depend on them
    corner_rng = np.random.default_rng([seed, 2])
    corners = []
    for k, T_cam_corner in enumerate(corner_radar_transforms(rig.T_cam_radar, spec.extra_radars, corner_rng)):
        corner_rig = dataclasses.replace(rig, T_cam_radar=T_cam_corner)
        corners.append((f"radar_{k + 2}", corner_rig, make_static_scene(corner_rig, corner_rng, spec.scene)))

    with staging_folder(out_dir) as staging:
        (staging / "images").mkdir()
        (staging / "radar").mkdir()
        for name, _, _ in corners:
            (staging / name).mkdir()
        write_camera_info(staging / "camera.yaml", rig.camera)
        write_target(staging / "target.yaml", spec.target)
        pose_rows, pose_truth = [], []
        radar_sources: dict[str, np.ndarray] = {}
        image_step = int(1e9 / spec.camera.frame_rate_hz)
        radar_step = int(1e9 / spec.radar.frame_rate_hz)
        with progress_bar(placements, desc="simulate", unit="pose", enabled=progress) as bar:
            for index, placement in enumerate(bar):
                start = START_NS + index * POSE_SPACING_NS
                for k in range(spec.images_per_pose):
                    image = renderer.render(placement, spec.target, rng)
                    ok, data = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, spec.jpeg_quality])
                    (staging / "images" / f"{start + 10_000_000 + k * image_step}.jpg").write_bytes(data.tobytes())
                for k in range(spec.radar_frames_per_pose):
                    frame, source = simulate_radar_frame(rig, placement, scene, spec.scene, rng)
                    stamp = start + 25_000_000 + k * radar_step
                    _write_radar_csv(staging / "radar" / f"{stamp}.csv", frame)
                    radar_sources[str(stamp)] = source.astype(np.uint8)
                    for j, (name, corner_rig, corner_scene) in enumerate(corners):
                        apex_cam = transform_points(placement.T_cam_board, np.array([[0.0, 0.0, spec.target.reflector_offset_m]]))
                        apex = transform_points(invert_transform(corner_rig.T_cam_radar), apex_cam)[0]
                        corner_frame, _ = simulate_radar_frame(corner_rig, TargetPlacement(placement.T_cam_board, apex), corner_scene, spec.scene, corner_rng)
                        # each radar's own clock phase: a few ms after the front one
                        _write_radar_csv(staging / name / f"{stamp + 3_000_000 * (j + 1)}.csv", corner_frame)
                pose_id = f"{index:03d}"
                pose_rows.append(f"{pose_id},{start},{start + POSE_WINDOW_NS}")
                pose_truth.append(
                    {
                        "pose_id": pose_id,
                        "apex_radar_m": _floats(placement.apex_radar_m),
                        "T_cam_board": _floats(placement.T_cam_board),
                    }
                )
            (staging / "poses.csv").write_text("pose_id,start_ns,end_ns\n" + "\n".join(pose_rows) + "\n")
            truth = {
                "seed": int(seed),
                "T_cam_radar": _floats(rig.T_cam_radar),
                "rotation_rvec": _floats(matrix_to_rvec(rig.T_cam_radar[:3, :3])),
                "translation_m": _floats(rig.T_cam_radar[:3, 3]),
                "radar_noise": {
                    "range_sigma_m": float(spec.radar.range_sigma_m),
                    "azimuth_sigma_rad": float(spec.radar.azimuth_sigma_rad),
                    "elevation_sigma_rad": float(spec.radar.elevation_sigma_rad),
                    "cell_swap_probability": float(spec.radar.cell_swap_probability),
                },
                "scene": dataclasses.asdict(spec.scene),
                **({"radars": {"radar": _floats(rig.T_cam_radar)} | {name: _floats(r.T_cam_radar) for name, r, _ in corners}} if corners else {}),
                "poses": pose_truth,
            }
            # per radar point: which scatterer made it (caal.sim.radar_scene.SOURCE_*), keyed by stamp
            np.savez_compressed(staging / "truth_radar_sources.npz", **radar_sources)
            (staging / "truth.yaml").write_text(yaml.safe_dump(truth, sort_keys=False, default_flow_style=None))
    truth["T_cam_radar"] = rig.T_cam_radar
    return truth


def read_backdrop(spec: SessionSpec) -> np.ndarray | None:
    """The session's backdrop photograph (H, W, 3) BGR uint8, or None for the procedural street."""
    if spec.backdrop_image is None:
        return None
    backdrop = cv2.imread(str(spec.backdrop_image), cv2.IMREAD_COLOR)
    if backdrop is None:
        raise ValueError(f"{spec.backdrop_image}: not a readable image")
    return backdrop


def read_truth(path: str | Path) -> np.ndarray:
    """``T_cam_radar`` (4, 4) from a simulated session's truth.yaml."""
    return read_extrinsics_yaml(path)
