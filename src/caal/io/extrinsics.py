"""Writers and readers for extrinsics.yaml and KITTI calib (DESIGN.md)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from caal.errors import CaalError
from caal.geometry import matrix_to_rvec, quaternion_xyzw
from caal.io.atomic import write_text_atomic
from caal.io.yamlio import read_yaml_mapping, require


@dataclass
class PoseRecord:
    """One pose's line in extrinsics.yaml ``poses``."""

    pose_id: str
    used: bool
    reason: str | None = None
    residual_px: float | None = None
    #: reprojection error of this pose when the extrinsic is refitted without it (method "ml")
    leave_one_out_px: float | None = None


@dataclass
class ExtrinsicsRecord:
    T_cam_radar: np.ndarray
    mre_px: float
    rmse_px: float
    poses: list[PoseRecord]
    method: str = "paper"
    covariance: np.ndarray | None = None
    extra: dict = field(default_factory=dict)


def _floats(array) -> list:
    return np.asarray(array, dtype=float).round(12).tolist()


def extrinsics_yaml_text(record: ExtrinsicsRecord) -> str:
    rotation = record.T_cam_radar[:3, :3]
    data = {
        "T_cam_radar": _floats(record.T_cam_radar),
        "rotation_rvec": _floats(matrix_to_rvec(rotation)),
        "translation_m": _floats(record.T_cam_radar[:3, 3]),
        "quaternion_xyzw": _floats(quaternion_xyzw(rotation)),
        "mre_px": float(record.mre_px),
        "rmse_px": float(record.rmse_px),
        "num_poses": int(sum(p.used for p in record.poses)),
        "poses": [
            {
                "pose_id": p.pose_id,
                "used": bool(p.used),
                "reason": p.reason,
                "residual_px": None if p.residual_px is None else float(p.residual_px),
                **({} if p.leave_one_out_px is None else {"leave_one_out_px": float(p.leave_one_out_px)}),
            }
            for p in record.poses
        ],
        "method": record.method,
    }
    if record.covariance is not None:
        covariance = np.asarray(record.covariance, dtype=float)
        data["covariance"] = _floats(covariance)
        data["sigma_rotation_deg"] = _floats(np.degrees(np.sqrt(np.diag(covariance)[:3])))
        data["sigma_translation_m"] = _floats(np.sqrt(np.diag(covariance)[3:]))
    data.update(record.extra)
    return yaml.safe_dump(data, sort_keys=False, default_flow_style=None)


def write_extrinsics_yaml(path: str | Path, record: ExtrinsicsRecord) -> None:
    write_text_atomic(path, extrinsics_yaml_text(record))


def read_extrinsics_yaml(path: str | Path) -> np.ndarray:
    """Read ``T_cam_radar`` (4, 4) from an extrinsics.yaml."""
    data = read_yaml_mapping(path)
    try:
        T_cam_radar = np.asarray(require(data, "T_cam_radar", path), dtype=float)
    except (TypeError, ValueError) as exc:
        raise CaalError("T_cam_radar is not a 4x4 matrix of numbers", path) from exc
    if T_cam_radar.shape != (4, 4) or not np.all(np.isfinite(T_cam_radar)):
        raise CaalError("T_cam_radar is not a finite 4x4 matrix", path)
    return T_cam_radar


def kitti_calib_text(camera_matrix: np.ndarray, T_cam_radar: np.ndarray) -> str:
    """KITTI calib text as View-of-Delft's devkit reads it: P0-P3 = K [I | 0], Tr_velo_to_cam = T_cam_radar.

    KITTI assumes rectified images: P2 holds K only, so a user must undistort images with the camera's
    distortion (camera.yaml) before using these matrices on raw frames.
    """
    projection = np.hstack([camera_matrix, np.zeros((3, 1))])
    rows = {f"P{i}": projection for i in range(4)}
    rows["R0_rect"] = np.eye(3)
    rows["Tr_velo_to_cam"] = T_cam_radar[:3, :]
    rows["Tr_imu_to_velo"] = np.hstack([np.eye(3), np.zeros((3, 1))])
    return "".join(f"{key}: {' '.join(f'{v:.12e}' for v in np.ravel(value))}\n" for key, value in rows.items())


def write_kitti_calib(path: str | Path, camera_matrix: np.ndarray, T_cam_radar: np.ndarray) -> None:
    write_text_atomic(path, kitti_calib_text(camera_matrix, T_cam_radar))
