"""Target placements for a simulated calibration session."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from caal.geometry import invert_transform, make_transform, project_points, rvec_to_matrix, transform_points
from caal.io.target import TargetSpec
from caal.sim.rig import Rig


@dataclass
class TargetPlacement:
    """One static target pose.

    Attributes
    ----------
    T_cam_board : (4, 4) board frame (x along rows, y down, z into the board) -> camera
    apex_radar_m : (3,) true reflector apex in the radar frame
    """

    T_cam_board: np.ndarray
    apex_radar_m: np.ndarray


def _look_rotation(direction_cam: np.ndarray) -> np.ndarray:
    """Rotation whose z axis is ``direction_cam`` and whose x axis stays horizontal-ish (camera x)."""
    z_axis = direction_cam / np.linalg.norm(direction_cam)
    x_axis = np.cross(np.array([0.0, 1.0, 0.0]), z_axis)
    x_axis /= np.linalg.norm(x_axis)
    y_axis = np.cross(z_axis, x_axis)
    return np.stack([x_axis, y_axis, z_axis], axis=1)


def place_targets(
    rig: Rig,
    target: TargetSpec,
    num_poses: int,
    rng: np.random.Generator,
    range_m: tuple[float, float] = (3.2, 5.5),
    max_tilt_deg: float = 25.0,
    margin_px: float = 40.0,
) -> list[TargetPlacement]:
    """Spread ``num_poses`` target poses over range, azimuth and height, each fully in view.

    Poses are stratified over a range x azimuth grid so every session constrains all six DoF; each is
    redrawn until the whole board projects inside the image with ``margin_px`` to spare and the apex is
    inside the radar FOV.
    """
    camera = rig.camera
    T_radar_cam = invert_transform(rig.T_cam_radar)
    ground_z_radar = -rig.radar.height_above_ground_m
    half_w, half_h = target.board_size_m[0] / 2, target.board_size_m[1] / 2
    board_outline = np.array([[-half_w, -half_h, 0], [half_w, -half_h, 0], [half_w, half_h, 0], [-half_w, half_h, 0]])
    placements: list[TargetPlacement] = []
    strata = rng.permutation(num_poses)
    for index in range(num_poses):
        stratum = strata[index]
        for _ in range(1000):
            # stratified range x azimuth, random height and tilt
            range_frac = ((stratum % 4) + rng.uniform()) / 4
            az_frac = ((stratum // 4) % 6 + rng.uniform()) / 6
            distance = range_m[0] + range_frac * (range_m[1] - range_m[0])
            azimuth = np.radians(-38 + 76 * az_frac)
            height = rng.uniform(0.55, 1.9)
            z_radar = height + ground_z_radar
            horizontal = np.sqrt(max(distance**2 - z_radar**2, 0.1))
            center_radar = np.array([horizontal * np.cos(azimuth), horizontal * np.sin(azimuth), z_radar])
            center_cam = transform_points(rig.T_cam_radar, center_radar)[0]
            tilt = np.radians(rng.uniform(-max_tilt_deg, max_tilt_deg, size=2))
            roll = np.radians(rng.uniform(-15, 15))
            R_cam_board = _look_rotation(center_cam) @ rvec_to_matrix([tilt[1], tilt[0], 0]) @ rvec_to_matrix([0, 0, roll])
            T_cam_board = make_transform(R_cam_board, center_cam)
            outline_cam = transform_points(T_cam_board, board_outline)
            if np.any(outline_cam[:, 2] < 0.5):
                continue
            pixels = project_points(outline_cam, camera.camera_matrix, camera.dist_coeffs)
            inside = (
                (pixels[:, 0] > margin_px)
                & (pixels[:, 0] < camera.width_px - margin_px)
                & (pixels[:, 1] > margin_px)
                & (pixels[:, 1] < camera.height_px - margin_px)
            )
            if not inside.all():
                continue
            apex_cam = transform_points(T_cam_board, np.array([[0.0, 0.0, target.reflector_offset_m]]))[0]
            apex_radar = transform_points(T_radar_cam, apex_cam)[0]
            elevation = np.arcsin(apex_radar[2] / np.linalg.norm(apex_radar))
            if abs(np.arctan2(apex_radar[1], apex_radar[0])) > rig.radar.azimuth_fov_rad / 2 - 0.05:
                continue
            if abs(elevation) > rig.radar.elevation_fov_rad / 2 - 0.03:
                continue
            placements.append(TargetPlacement(T_cam_board, apex_radar))
            break
        else:
            raise RuntimeError("could not place a target inside both fields of view; widen range_m")
    return placements
