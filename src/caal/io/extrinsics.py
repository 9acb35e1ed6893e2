"""extrinsics.yaml (DESIGN.md): the writer's record, its text, and the reader of ``T_cam_radar``."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from caal.errors import CaalError
from caal.geometry import matrix_to_rvec, quaternion_xyzw
from caal.io.yamlio import read_yaml_mapping, require_matrix


@dataclass
class PoseRecord:
    """One pose's line in extrinsics.yaml ``poses``."""

    pose_id: str
    used: bool
    reason: str | None = None
    residual_px: float | None = None
    #: reprojection error of this pose when the extrinsic is refitted without it (method "ml")
    leave_one_out_px: float | None = None
    #: the pose's window and how many images and radar scans of it were used
    start_ns: int | None = None
    end_ns: int | None = None
    images: int | None = None
    radar_scans: int | None = None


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
                **{k: int(getattr(p, k)) for k in ("start_ns", "end_ns", "images", "radar_scans") if getattr(p, k) is not None},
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
    return yaml.dump(data, Dumper=_QuotingDumper, sort_keys=False, default_flow_style=None)


class _QuotingDumper(yaml.SafeDumper):
    """PyYAML's safe dumper, quoting strings that a YAML 1.2 reader would take for numbers (pose ids such as
    ``008``: PyYAML, a YAML 1.1 writer, quotes ``007`` but not ``008``)."""


def _represent_str(dumper: yaml.SafeDumper, value: str):
    numeric = value[:1].isdigit() or value[:1] in "+-." and value[1:2].isdigit()
    return dumper.represent_scalar("tag:yaml.org,2002:str", value, style="'" if numeric else None)


_QuotingDumper.add_representer(str, _represent_str)


def read_extrinsics_yaml(path: str | Path) -> np.ndarray:
    """Read ``T_cam_radar`` (4, 4) from an extrinsics.yaml."""
    return require_matrix(read_yaml_mapping(path), "T_cam_radar", (4, 4), path)


def read_pose_results(path: str | Path) -> tuple[str | None, dict[str, dict]]:
    """The method and the per-pose results (``{pose_id: {used, reason, residual_px}}``) an extrinsics.yaml states
    (``path``: the file or its folder); empty for a hand-written one without them."""
    path = Path(path)
    data = read_yaml_mapping(path / "extrinsics.yaml" if path.is_dir() else path)
    poses = data.get("poses") if isinstance(data.get("poses"), list) else []
    results = {str(p["pose_id"]): p for p in poses if isinstance(p, dict) and "pose_id" in p}
    return (str(data["method"]) if data.get("method") else None), results


def _check_redundant_keys(data: dict, T_cam_radar: np.ndarray, path: Path) -> None:
    """``translation_m`` and ``rotation_rvec`` restate ``T_cam_radar``: a file where they disagree was edited in one place."""
    from caal.geometry import matrix_to_rvec, rigid_transform_problem

    if rigid_transform_problem(T_cam_radar) is not None:
        return  # RigCalibration names that problem
    for key, value, limit in (("translation_m", T_cam_radar[:3, 3], 1e-6), ("rotation_rvec", matrix_to_rvec(T_cam_radar[:3, :3]), 1e-6)):
        stated = data.get(key)
        if stated is None:
            continue
        try:
            stated = np.asarray(stated, dtype=float).reshape(3)
        except (TypeError, ValueError):
            raise CaalError(f"{key} must be 3 numbers", path) from None
        if np.abs(stated - value).max() > limit:
            raise CaalError(f"{key} {np.array2string(stated, precision=5)} disagrees with T_cam_radar's {np.array2string(value, precision=5)}: "
                            f"the file was edited in one place; caal uses T_cam_radar - make {key} agree or delete it", path)


def read_rig_calibration(path: str | Path):
    """A rig calibration folder (what ``caal calibrate`` writes) -> :class:`caal.model.RigCalibration`.

    ``path`` is the folder (or its ``extrinsics.yaml``). ``extrinsics.yaml`` needs only ``T_cam_radar``
    (a hand-written one); ``covariance`` is read when present. ``camera.yaml`` beside it gives the
    camera model; without it the rig's camera is None (the data source's own is used).
    """
    from caal.io.camera_info import read_camera_info
    from caal.model import RigCalibration

    path = Path(path)
    extrinsics = path / "extrinsics.yaml" if path.is_dir() else path
    if not path.exists():
        raise CaalError("calibration folder not found", path)
    data = read_yaml_mapping(extrinsics)
    T_cam_radar = require_matrix(data, "T_cam_radar", (4, 4), extrinsics)
    _check_redundant_keys(data, T_cam_radar, extrinsics)
    covariance = require_matrix(data, "covariance", (6, 6), extrinsics) if data.get("covariance") is not None else None
    camera_path = extrinsics.parent / "camera.yaml"
    camera = read_camera_info(camera_path) if camera_path.exists() else None
    offset = data.get("time_offset_s")
    if offset is not None and not (isinstance(offset, (int, float)) and not isinstance(offset, bool) and np.isfinite(offset) and abs(offset) < 10):
        raise CaalError(f"time_offset_s must be a number of seconds (|offset| < 10 s), got {offset!r}", extrinsics)
    return RigCalibration(camera, T_cam_radar, covariance, extrinsics.parent, float(offset or 0.0))
