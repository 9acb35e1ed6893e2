"""Astyx HiRes2019 native layout (``--format astyx``).

``radar_6455/<id>.txt`` (header ``X Y Z V_r Mag``), ``calibration/<id>.json`` (per sensor
``T_to_ref_COS``: sensor -> reference = radar frame, camera ``K``), ``camera_front/<id>.jpg`` and
``groundtruth_obj3d/<id>.json`` (``center3d``, ``dimension3d`` [l w h], ``orientation_quat`` [w x y z],
radar frame). ``Mag`` is a magnitude of unknown scale, not RCS; there is no compensated velocity.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from caal.errors import CaalError
from caal.geometry import invert_transform
from caal.io.atomic import read_json
from caal.io.boxes import Box3D
from caal.model import CameraModel, LabelingFrame, RadarScan, RigCalibration
from caal.sources import SOURCES
from caal.sources.dataset import DatasetSource, find_image

HEADER = ["X", "Y", "Z", "V_r", "Mag"]


def read_astyx_points(path: Path) -> np.ndarray:
    """(N, 5) X Y Z V_r Mag of one radar file."""
    try:
        lines = [line for line in path.read_text(encoding="utf-8").splitlines() if line.strip()]  # files start blank
        header = lines[0].split() if lines else []
        points = np.loadtxt(lines[1:], dtype=float, ndmin=2) if len(lines) > 1 else np.zeros((0, 5))
    except FileNotFoundError as exc:
        raise CaalError("point file not found", path) from exc
    except (OSError, ValueError, UnicodeDecodeError) as exc:
        raise CaalError(f"malformed point file: {exc}", path) from exc
    if header[:5] != HEADER:
        raise CaalError(f"unexpected header {' '.join(header)!r} (expected {' '.join(HEADER)})", path)
    if points.shape[1] != 5:
        raise CaalError(f"expected 5 columns, got {points.shape[1]}", path)
    return points


def read_astyx_calibration(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(K (3, 3), T_cam_radar (4, 4)) of the front camera."""
    calib = read_json(path, "calibration")
    try:
        sensors = {s["sensor_uid"]: s["calib_data"] for s in calib["sensors"]}
        camera = sensors["camera_front"]
        T_radar_cam = np.asarray(camera["T_to_ref_COS"], dtype=float)  # sensor -> reference (radar)
        camera_matrix = np.asarray(camera["K"], dtype=float)
    except (KeyError, TypeError, ValueError, OverflowError) as exc:
        raise CaalError(f"calibration lacks camera_front K / T_to_ref_COS ({exc})", path) from exc
    if T_radar_cam.shape != (4, 4) or camera_matrix.shape != (3, 3) or not np.all(np.isfinite(T_radar_cam)):
        raise CaalError("camera_front K must be 3x3 and T_to_ref_COS 4x4, finite", path)
    return camera_matrix, invert_transform(T_radar_cam)


def read_astyx_boxes(path: Path) -> list[Box3D]:
    """Ground-truth boxes in the radar frame; CaalError naming the object that lacks a field."""
    from scipy.spatial.transform import Rotation

    boxes = []
    data = read_json(path, "ground truth")
    objects = data.get("objects", []) if isinstance(data, dict) else None
    if not isinstance(objects, list):
        raise CaalError("expected an object with an 'objects' list", path)
    for k, obj in enumerate(objects):
        try:
            w, x, y, z = (float(v) for v in obj["orientation_quat"])
            boxes.append(
                Box3D(
                    np.asarray(obj["center3d"], dtype=float).reshape(3),
                    np.asarray(obj["dimension3d"], dtype=float).reshape(3),  # l w h along the box x y z
                    Rotation.from_quat([x, y, z, w]).as_matrix(),
                    str(obj["classname"]),
                )
            )
        except (KeyError, TypeError, ValueError, OverflowError) as exc:
            raise CaalError(f"object {k}: needs center3d, dimension3d, orientation_quat [w x y z] and classname ({exc})", path) from exc
    return boxes


@SOURCES.register
class AstyxSource(DatasetSource):
    name = "astyx"
    summary = "Astyx HiRes2019: radar_6455/*.txt, calibration/*.json, camera_front/, groundtruth_obj3d/"

    def __init__(self, path, options=None):
        super().__init__(path, options)
        if not (self.path / "radar_6455").is_dir():
            raise CaalError("not an Astyx folder (no radar_6455/)", self.path)

    @classmethod
    def detect(cls, path: Path) -> bool:
        return (path / "radar_6455").is_dir()

    def frame_ids(self) -> list[str]:
        return sorted(p.stem for p in (self.path / "radar_6455").glob("*.txt"))

    def image_of(self, frame_id: str):
        return find_image(self.path / "camera_front", frame_id)

    def frame_inputs(self, frame_id: str) -> list[Path]:
        image = self.image_of(frame_id)
        return [self.path / "radar_6455" / f"{frame_id}.txt", self.path / "calibration" / f"{frame_id}.json"] + ([image.path] if image else [])

    def read_frame(self, frame_id: str) -> LabelingFrame:
        path = self.path / "radar_6455" / f"{frame_id}.txt"
        points = read_astyx_points(path)
        scan = RadarScan.from_cartesian(frame_id, None, points[:, :3], velocity_mps=points[:, 3], strength=points[:, 4], strength_kind="intensity", source=str(path))
        calib_path = self.path / "calibration" / f"{frame_id}.json"
        camera_matrix, T_cam_radar = read_astyx_calibration(calib_path)
        image, size = self.frame_image(frame_id)
        camera = CameraModel(camera_matrix, np.zeros(5), *(size or (0, 0)), "camera_front")
        truth_path = self.path / "groundtruth_obj3d" / f"{frame_id}.json"
        boxes = read_astyx_boxes(truth_path) if truth_path.exists() else []
        return LabelingFrame(frame_id, scan, RigCalibration(camera, T_cam_radar, None, calib_path), frame_id, size, image, boxes)
