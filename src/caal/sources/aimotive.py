"""aiMotive multimodal data set layout (``--format aimotive``).

``ROOT/sensor/radar/<RADAR>/<RADAR>_<id>.json`` holds a smartmicro radar's spherical targets
``{azimuth, elevation, range, speed, rcs, power, noise}`` (rad, m, m/s, dBsm);
``ROOT/sensor/camera/<CAMERA>/<CAMERA>_<id>.jpg`` the images;
``ROOT/sensor/calibration/calibration.json`` per sensor ``RT_body_from_sensor`` / ``RT_sensor_from_body``
(body frame: x forward, y left, z up) and, for cameras, ``focal_length_px``, ``principal_point_px``,
``distortion_coeffs`` (OpenCV) and ``image_resolution_px``;
``ROOT/dynamic/box/3d_body/frame_<id>.json`` the boxes in the body frame.

The radar and camera default to the front long-range radar and the front mid/long-range camera; name
others with ``--radar-topic`` / ``--image-topic``.

Conventions measured on the sample in caal's shared data (not documented by the data set): azimuth is
positive to the left, as caal's; **elevation is positive downwards**. With that sign the returns of
moving vehicles fall inside their boxes (10-90 % of them within the box height); with the other they
fall one to four half-heights below the boxes and static returns a metre under the road.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from caal.errors import CaalError
from caal.io.atomic import read_json
from caal.io.boxes import Box3D
from caal.io.camera_info import camera_model
from caal.io.yamlio import require_matrix
from caal.model import LabelingFrame, RadarScan, RigCalibration
from caal.sources import SOURCES
from caal.sources.dataset import DatasetSource, find_image

DEFAULT_RADAR = "F_LRR_C"
DEFAULT_CAMERA = "F_MIDLONGRANGECAM_CL"
TARGET_KEYS = ("azimuth", "elevation", "range", "speed", "rcs")


def read_targets(path: Path) -> np.ndarray:
    """(N, 5) azimuth, elevation, range, speed, rcs of one radar file."""
    data = read_json(path, "radar file")
    targets = data.get("targets") if isinstance(data, dict) else None
    if not isinstance(targets, list):
        raise CaalError("expected an object with a 'targets' list", path)
    try:
        values = np.array([[float(t[k]) for k in TARGET_KEYS] for t in targets], dtype=float).reshape(-1, len(TARGET_KEYS))
    except (KeyError, TypeError, ValueError, OverflowError) as exc:
        raise CaalError(f"every target needs {', '.join(TARGET_KEYS)} ({exc})", path) from exc
    return values


def read_body_boxes(path: Path) -> list[Box3D]:
    """The boxes of one frame, body frame (centre, full extents, orientation quaternion)."""
    from scipy.spatial.transform import Rotation

    data = read_json(path, "boxes")
    objects = data.get("CapturedObjects") if isinstance(data, dict) else None
    if not isinstance(objects, list):
        raise CaalError("expected an object with a 'CapturedObjects' list", path)
    boxes = []
    for k, obj in enumerate(objects):
        try:
            center = [float(obj[f"BoundingBox3D Origin {a}"]) for a in "XYZ"]
            extent = [float(obj[f"BoundingBox3D Extent {a}"]) for a in "XYZ"]
            quat = [float(obj[f"BoundingBox3D Orientation Quat {a}"]) for a in "XYZW"]
            label = str(obj["ObjectType"]).lower()
        except (KeyError, TypeError, ValueError, OverflowError) as exc:
            raise CaalError(f"object {k}: needs BoundingBox3D Origin/Extent/Orientation Quat and ObjectType ({exc})", path) from exc
        boxes.append(Box3D(np.array(center), np.array(extent), Rotation.from_quat(quat).as_matrix(), label))
    return boxes


@SOURCES.register
class AimotiveSource(DatasetSource):
    name = "aimotive"
    summary = "aiMotive: sensor/radar/<RADAR>/*.json spherical targets, sensor/camera/, sensor/calibration/calibration.json"

    def __init__(self, path, options=None):
        super().__init__(path, options)
        self.radar_name = self.options.radar_topic or DEFAULT_RADAR
        self.camera_name = self.options.image_topic or DEFAULT_CAMERA
        self.radar_dir = self.path / "sensor" / "radar" / self.radar_name
        self.camera_dir = self.path / "sensor" / "camera" / self.camera_name
        if not self.radar_dir.is_dir():
            have = sorted(p.name for p in (self.path / "sensor" / "radar").glob("*")) if (self.path / "sensor" / "radar").is_dir() else []
            raise CaalError(f"no radar folder {self.radar_name} (radars here: {', '.join(have) or 'none'})", self.path)
        self.calibration_path = self.path / "sensor" / "calibration" / "calibration.json"
        self._rig: RigCalibration | None = None
        self._T_radar_body: np.ndarray | None = None

    @classmethod
    def detect(cls, path: Path) -> bool:
        return (path / "sensor" / "radar").is_dir() and (path / "sensor" / "calibration" / "calibration.json").exists()

    def _read_rig(self) -> RigCalibration:
        if self._rig is None:
            path = self.calibration_path
            data = read_json(path, "calibration")
            if not isinstance(data, dict) or self.radar_name not in data or self.camera_name not in data:
                raise CaalError(f"calibration needs sensors {self.radar_name} and {self.camera_name}", path)
            radar, camera = data[self.radar_name], data[self.camera_name]
            try:
                fx, fy = (float(v) for v in camera["focal_length_px"])
                cx, cy = (float(v) for v in camera["principal_point_px"])
                width, height = (int(v) for v in camera["image_resolution_px"])
                dist = np.asarray(camera.get("distortion_coeffs", np.zeros(5)), dtype=float)
            except (KeyError, TypeError, ValueError, OverflowError) as exc:
                raise CaalError(f"camera {self.camera_name} lacks focal_length_px, principal_point_px or image_resolution_px ({exc})", path) from exc
            model = camera_model([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], "plumb_bob", dist, width, height, self.camera_name, path)
            T_cam_radar = require_matrix(camera, "RT_sensor_from_body", (4, 4), path, self.camera_name) @ require_matrix(radar, "RT_body_from_sensor", (4, 4), path, self.radar_name)
            self._T_radar_body = require_matrix(radar, "RT_sensor_from_body", (4, 4), path, self.radar_name)
            self._rig = RigCalibration(model, T_cam_radar, None, path)
        return self._rig

    def frame_ids(self) -> list[str]:
        prefix = f"{self.radar_name}_"
        return sorted(p.stem[len(prefix):] for p in self.radar_dir.glob(f"{prefix}*.json"))

    def image_of(self, frame_id: str):
        image = find_image(self.camera_dir, f"{self.camera_name}_{frame_id}")
        if image is not None:
            image.frame_id = frame_id  # masks are named after the frame, not the camera's file name
        return image

    def frame_inputs(self, frame_id: str) -> list[Path]:
        image = self.image_of(frame_id)
        return [self.radar_dir / f"{self.radar_name}_{frame_id}.json", self.calibration_path] + ([image.path] if image else [])

    def read_frame(self, frame_id: str) -> LabelingFrame:
        path = self.radar_dir / f"{self.radar_name}_{frame_id}.json"
        targets = read_targets(path)
        # elevation is positive downwards in this data set (see the module docstring)
        spherical = np.column_stack([targets[:, 2], targets[:, 0], -targets[:, 1]])
        scan = RadarScan.from_spherical(frame_id, None, spherical, velocity_mps=targets[:, 3], strength=targets[:, 4], strength_kind="rcs_dbsm", source=str(path))
        rig = self._read_rig()
        image, size = self.frame_image(frame_id)
        boxes_path = self.path / "dynamic" / "box" / "3d_body" / f"frame_{frame_id}.json"
        boxes = [b.transformed(self._T_radar_body) for b in read_body_boxes(boxes_path)] if boxes_path.exists() else []
        return LabelingFrame(frame_id, scan, rig, frame_id, size, image, boxes)
