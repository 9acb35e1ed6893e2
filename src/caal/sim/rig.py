"""The simulated sensor rig: camera model, radar model and their true extrinsic (paper Table I)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from caal.geometry import make_transform, rvec_to_matrix
from caal.model import CameraModel

#: radar axes (x fwd, y left, z up) expressed in camera axes (x right, y down, z fwd)
R_CAM_RADAR_NOMINAL = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])


@dataclass
class RadarSpec:
    """A 4D imaging radar like the paper's Oculii EAGLE (Table I) and its measurement noise.

    Noise is per detection, in spherical coordinates; ``cell_swap_probability`` is the chance that the
    reflector's strongest detection is reported one or two resolution cells off (a sidelobe or multipath
    peak wins), which gives real radars their heavy-tailed angle errors.
    """

    azimuth_fov_rad: float = np.radians(110.0)
    elevation_fov_rad: float = np.radians(45.0)
    azimuth_resolution_rad: float = np.radians(0.5)
    elevation_resolution_rad: float = np.radians(1.0)
    range_resolution_m: float = 0.12
    range_min_m: float = 0.5
    range_max_m: float = 200.0
    frame_rate_hz: float = 15.0
    range_sigma_m: float = 0.04
    azimuth_sigma_rad: float = np.radians(0.15)
    elevation_sigma_rad: float = np.radians(0.3)
    cell_swap_probability: float = 0.1
    height_above_ground_m: float = 0.75


@dataclass
class CameraSpec:
    """A camera like the paper's SONY IMX317 (Table I): 1920x1080, ~100 deg horizontal FOV, 30 Hz."""

    width_px: int = 1920
    height_px: int = 1080
    horizontal_fov_rad: float = np.radians(100.0)
    frame_rate_hz: float = 30.0
    dist_coeffs: tuple = (-0.12, 0.03, 3e-4, -2e-4, 0.0)


@dataclass
class Rig:
    camera: CameraModel
    radar: RadarSpec
    T_cam_radar: np.ndarray
    camera_spec: CameraSpec = field(default_factory=CameraSpec)


def make_camera(spec: CameraSpec, rng: np.random.Generator) -> CameraModel:
    """Intrinsics with a small random spread; focal length chosen so the distorted image spans the FOV."""
    k1, k2 = spec.dist_coeffs[0], spec.dist_coeffs[1]
    edge = np.tan(spec.horizontal_fov_rad / 2)
    edge_distorted = edge * (1 + k1 * edge**2 + k2 * edge**4)
    focal = (spec.width_px / 2) / edge_distorted * rng.uniform(0.99, 1.01)
    camera_matrix = np.array(
        [
            [focal, 0.0, spec.width_px / 2 - 0.5 + rng.uniform(-8, 8)],
            [0.0, focal * rng.uniform(0.998, 1.002), spec.height_px / 2 - 0.5 + rng.uniform(-6, 6)],
            [0.0, 0.0, 1.0],
        ]
    )
    dist = np.array(spec.dist_coeffs, dtype=float) * rng.uniform(0.9, 1.1, size=5)
    return CameraModel(camera_matrix, dist, spec.width_px, spec.height_px, "sim_camera")


def make_rig(rng: np.random.Generator, radar: RadarSpec | None = None, camera: CameraSpec | None = None) -> Rig:
    """A rig with the radar a few centimetres from the camera and mounted a few degrees off nominal."""
    radar = radar or RadarSpec()
    camera_spec = camera or CameraSpec()
    rotation = rvec_to_matrix(np.radians(rng.uniform(-3.0, 3.0, size=3))) @ R_CAM_RADAR_NOMINAL
    translation_m = np.array([rng.uniform(-0.20, 0.20), rng.uniform(0.05, 0.25), rng.uniform(-0.10, 0.05)])
    return Rig(make_camera(camera_spec, rng), radar, make_transform(rotation, translation_m), camera_spec)
