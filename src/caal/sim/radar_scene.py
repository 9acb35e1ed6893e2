"""Radar returns of a calibration scene: reflector, ghost, clutter, a parked car, moving objects.

Every point carries a truth tag (``SOURCE_*``) so tests can check which cluster a pipeline picked.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from caal.geometry import cartesian_to_spherical, transform_points
from caal.sim.rig import RadarSpec, Rig
from caal.sim.target_poses import TargetPlacement

SOURCE_CLUTTER, SOURCE_REFLECTOR, SOURCE_GHOST, SOURCE_CAR, SOURCE_MOVING, SOURCE_STAND = range(6)

#: peak RCS of a triangular trihedral with 15 cm edges at 77 GHz: 4*pi*a^4 / (3*lambda^2) ~ 21 dBsm
REFLECTOR_PEAK_RCS_DBSM = 21.0
#: incidence angle (off the reflector axis) at which the response has dropped by 12 dB
REFLECTOR_HALF_WIDTH_RAD = np.radians(40.0)


@dataclass
class StaticScene:
    """Everything static around the target, fixed for a whole session (radar frame, metres, dBsm)."""

    clutter_radar_m: np.ndarray  # (M, 3)
    clutter_rcs_dbsm: np.ndarray  # (M,)
    car_radar_m: np.ndarray  # (C, 3) diffuse returns of the parked car
    car_rcs_dbsm: np.ndarray  # (C,)
    car_glint_radar_m: np.ndarray  # (G, 3) a tight group of specular returns (bumper corner)
    car_glint_probability: float


@dataclass
class SceneOptions:
    """Knobs for the clutter and distractors (defaults: a car park, not a lab)."""

    num_ground_clutter: int = 260
    num_wall_points: int = 40
    parked_car: bool = True
    car_glint_probability: float = 0.15
    car_glint_rcs_dbsm: tuple[float, float] = (10.0, 2.0)  # mean, sigma
    ghosts: bool = True
    num_pedestrians: int = 2
    num_moving_cars: int = 1


def make_static_scene(rig: Rig, rng: np.random.Generator, options: SceneOptions) -> StaticScene:
    ground_z = -rig.radar.height_above_ground_m
    n = options.num_ground_clutter
    range_m = np.sqrt(rng.uniform(1.0**2, 60.0**2, n))  # uniform over area
    azimuth = rng.uniform(-np.radians(58), np.radians(58), n)
    height = np.abs(rng.normal(0.0, 0.05, n))
    tall = rng.uniform(size=n) < 0.15  # posts, kerbs, vegetation
    height[tall] = rng.uniform(0.1, 2.5, tall.sum())
    clutter = np.stack([range_m * np.cos(azimuth), range_m * np.sin(azimuth), ground_z + height], axis=1)
    clutter_rcs = rng.normal(-6.0, 6.0, n)
    # a building wall / fence behind the working area
    wall_x = rng.uniform(16.0, 25.0)
    wall = np.stack(
        [
            wall_x + rng.normal(0, 0.05, options.num_wall_points),
            rng.uniform(-12.0, 12.0, options.num_wall_points),
            ground_z + rng.uniform(0.0, 3.0, options.num_wall_points),
        ],
        axis=1,
    )
    clutter = np.vstack([clutter, wall])
    clutter_rcs = np.concatenate([clutter_rcs, rng.normal(2.0, 5.0, options.num_wall_points)])
    car = np.zeros((0, 3))
    car_rcs = np.zeros(0)
    glint = np.zeros((0, 3))
    if options.parked_car:
        side = rng.choice([-1.0, 1.0])
        center = np.array([rng.uniform(7.0, 12.0), side * rng.uniform(3.5, 6.0), ground_z + 0.75])
        # returns on the faces that look at the radar: the near long side and the front
        count = 24
        along = rng.uniform(-2.25, 2.25, count)
        up = rng.uniform(-0.55, 0.7, count)
        car = center + np.stack([along, np.full(count, -side * 0.9), up], axis=1)
        car_rcs = rng.normal(2.0, 5.0, count)
        corner = center + np.array([-2.25, -side * 0.9, -0.2])
        glint = corner + rng.normal(0.0, 0.08, size=(3, 3))
    return StaticScene(clutter, clutter_rcs, car, car_rcs, glint, options.car_glint_probability)


def _reflector_rcs(placement: TargetPlacement, rig: Rig, rng: np.random.Generator) -> float:
    """Peak RCS seen by the radar: the trihedral's response falls off away from its axis."""
    R_radar_cam = rig.T_cam_radar[:3, :3].T
    axis_radar = R_radar_cam @ (-placement.T_cam_board[:3, 2])  # the reflector opens towards the front
    to_radar = -placement.apex_radar_m / np.linalg.norm(placement.apex_radar_m)
    incidence = np.arccos(np.clip(axis_radar @ to_radar, -1.0, 1.0))
    return REFLECTOR_PEAK_RCS_DBSM - 12.0 * (incidence / REFLECTOR_HALF_WIDTH_RAD) ** 2 + rng.normal(0.0, 1.0)


def _cell_offsets(radar: RadarSpec, rng: np.random.Generator, count: int) -> np.ndarray:
    """Spherical offsets (count, 3) of neighbouring resolution cells (never the centre cell)."""
    cells = np.array([(dr, da, de) for dr in (-1, 0, 1) for da in (-1, 0, 1) for de in (-1, 0, 1) if (dr, da, de) != (0, 0, 0)])
    chosen = cells[rng.choice(len(cells), size=count, replace=False)]
    return chosen * np.array([radar.range_resolution_m, radar.azimuth_resolution_rad, radar.elevation_resolution_rad])


def simulate_radar_frame(
    rig: Rig,
    placement: TargetPlacement,
    scene: StaticScene,
    options: SceneOptions,
    rng: np.random.Generator,
    target_velocity_radar_mps: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """One radar frame with the target at ``placement``, moving at ``target_velocity_radar_mps`` (3,) if given.

    Returns
    -------
    frame : (N, 5) range_m, azimuth_rad, elevation_rad, velocity_mps, rcs_dbsm (noisy, as measured)
    source : (N,) int truth tag per point (SOURCE_*)
    """
    radar = rig.radar
    ground_z = -radar.height_above_ground_m
    # the target's Doppler: its velocity along the line of sight (0 for a static pose)
    target_radial = 0.0
    if target_velocity_radar_mps is not None:
        target_radial = float(np.dot(target_velocity_radar_mps, placement.apex_radar_m) / np.linalg.norm(placement.apex_radar_m))
    spherical_parts, velocity_parts, rcs_parts, source_parts = [], [], [], []

    def add(points_radar_m, velocity, rcs, source):
        points_radar_m = np.asarray(points_radar_m, dtype=float).reshape(-1, 3)
        spherical_parts.append(cartesian_to_spherical(points_radar_m))
        velocity_parts.append(np.broadcast_to(velocity, len(points_radar_m)).astype(float))
        rcs_parts.append(np.broadcast_to(rcs, len(points_radar_m)).astype(float))
        source_parts.append(np.full(len(points_radar_m), source))

    # corner reflector: the strongest detection at the apex cell (sometimes a cell or two off), weaker
    # detections in neighbouring cells
    peak = _reflector_rcs(placement, rig, rng)
    apex_sph = cartesian_to_spherical(placement.apex_radar_m[None])[0]
    strongest = apex_sph.copy()
    if rng.uniform() < radar.cell_swap_probability:
        axis = 1 + int(rng.integers(2))
        cell = radar.azimuth_resolution_rad if axis == 1 else radar.elevation_resolution_rad
        strongest[axis] += rng.choice([-1.0, 1.0]) * cell * rng.uniform(0.7, 2.0)
    neighbours = apex_sph + _cell_offsets(radar, rng, int(rng.integers(3, 7)))
    reflector_sph = np.vstack([strongest, neighbours])
    reflector_rcs = np.concatenate([[peak], peak - rng.uniform(2.0, 8.0, len(neighbours))])
    spherical_parts.append(reflector_sph)
    velocity_parts.append(np.full(len(reflector_sph), target_radial))
    rcs_parts.append(reflector_rcs)
    source_parts.append(np.full(len(reflector_sph), SOURCE_REFLECTOR))

    # ground-bounce ghost: the image of the apex mirrored in the ground plane
    if options.ghosts and rng.uniform() < 0.8:
        ghost = placement.apex_radar_m.copy()
        ghost[2] = 2 * ground_z - ghost[2]
        ghost_points = ghost + rng.normal(0.0, 0.05, size=(int(rng.integers(1, 4)), 3))
        add(ghost_points, target_radial, peak - rng.uniform(5.0, 12.0, len(ghost_points)), SOURCE_GHOST)

    # the stand under the board
    stand_top = transform_points(
        np.linalg.inv(rig.T_cam_radar) @ placement.T_cam_board, np.array([[0.0, 0.105, 0.02]])
    )[0]
    stand = np.array([[stand_top[0], stand_top[1], z] for z in rng.uniform(ground_z + 0.1, stand_top[2], 2)])
    add(stand, target_radial, rng.uniform(-8.0, 3.0, len(stand)), SOURCE_STAND)

    # static clutter: each scatterer is detected most frames, its RCS fluctuating (Swerling-like)
    seen = rng.uniform(size=len(scene.clutter_radar_m)) < 0.7
    add(scene.clutter_radar_m[seen], 0.0, scene.clutter_rcs_dbsm[seen] + rng.normal(0, 2.0, seen.sum()), SOURCE_CLUTTER)
    if len(scene.car_radar_m):
        seen = rng.uniform(size=len(scene.car_radar_m)) < 0.8
        add(scene.car_radar_m[seen], 0.0, scene.car_rcs_dbsm[seen] + rng.normal(0, 2.0, seen.sum()), SOURCE_CAR)
        if rng.uniform() < scene.car_glint_probability:
            mean, sigma = options.car_glint_rcs_dbsm
            add(scene.car_glint_radar_m, 0.0, rng.normal(mean, sigma, len(scene.car_glint_radar_m)), SOURCE_CAR)

    # moving road users: their Doppler lets Eq. 4 reject them
    for _ in range(options.num_pedestrians):
        center = np.array([rng.uniform(3.0, 20.0), rng.uniform(-8.0, 8.0), ground_z + 0.9])
        count = int(rng.integers(2, 6))
        points = center + rng.normal(0, [0.15, 0.15, 0.4], size=(count, 3))
        speed = rng.choice([-1, 1]) * rng.uniform(0.8, 1.8) + rng.normal(0, 0.3, count)  # micro-Doppler
        add(points, speed, rng.normal(-3.0, 4.0, count), SOURCE_MOVING)
    for _ in range(options.num_moving_cars):
        center = np.array([rng.uniform(8.0, 40.0), rng.uniform(-10.0, 10.0), ground_z + 0.7])
        count = int(rng.integers(6, 15))
        points = center + rng.uniform([-2, -0.9, -0.5], [2, 0.9, 0.6], size=(count, 3))
        add(points, rng.choice([-1, 1]) * rng.uniform(3.0, 12.0), rng.normal(6.0, 5.0, count), SOURCE_MOVING)

    spherical = np.vstack(spherical_parts)
    velocity = np.concatenate(velocity_parts)
    rcs = np.concatenate(rcs_parts)
    source = np.concatenate(source_parts)
    # measurement noise, then the sensor's field of view and range limits
    spherical = spherical + rng.normal(0.0, 1.0, spherical.shape) * np.array(
        [radar.range_sigma_m, radar.azimuth_sigma_rad, radar.elevation_sigma_rad]
    )
    velocity = velocity + rng.normal(0.0, 0.03, len(velocity))
    keep = (
        (spherical[:, 0] >= radar.range_min_m)
        & (spherical[:, 0] <= radar.range_max_m)
        & (np.abs(spherical[:, 1]) <= radar.azimuth_fov_rad / 2)
        & (np.abs(spherical[:, 2]) <= radar.elevation_fov_rad / 2)
    )
    frame = np.column_stack([spherical, velocity, rcs])[keep]
    order = rng.permutation(len(frame))  # radars do not list the target first
    return frame[order], source[keep][order]
