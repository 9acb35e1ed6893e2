"""ROS camera_info YAML (camera.yaml) <-> :class:`CameraModel`."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from caal.errors import CaalError
from caal.io.atomic import write_text_atomic
from caal.io.yamlio import read_yaml_mapping, require


@dataclass
class CameraModel:
    """Pinhole + plumb_bob camera.

    Attributes
    ----------
    camera_matrix : (3, 3) float array, K in px
    dist_coeffs : (5,) float array, k1 k2 p1 p2 k3
    width_px, height_px : image size
    name : camera_name
    """

    camera_matrix: np.ndarray
    dist_coeffs: np.ndarray
    width_px: int
    height_px: int
    name: str = "camera"


def _matrix(data: dict, key: str, shape: tuple[int, int], path) -> np.ndarray:
    block = require(data, key, path)
    values = block.get("data") if isinstance(block, dict) else block
    try:
        array = np.asarray(values, dtype=float)
    except (TypeError, ValueError) as exc:
        raise CaalError(f"{key}: values are not numbers", path) from exc
    if array.size != shape[0] * shape[1]:
        raise CaalError(f"{key}: expected {shape[0] * shape[1]} values, got {array.size}", path)
    if not np.all(np.isfinite(array)):
        raise CaalError(f"{key}: contains NaN or inf", path)
    return array.reshape(shape)


def read_camera_info(path: str | Path) -> CameraModel:
    """Read a ROS camera_info YAML; only plumb_bob (or no) distortion is accepted."""
    data = read_yaml_mapping(path)
    camera_matrix = _matrix(data, "camera_matrix", (3, 3), path)
    model = data.get("distortion_model", "plumb_bob")
    if model not in ("plumb_bob", "rational_polynomial", None):
        raise CaalError(f"distortion_model {model!r} is not supported (use plumb_bob)", path)
    dist = np.zeros(5)
    if "distortion_coefficients" in data:
        values = data["distortion_coefficients"]
        values = values.get("data") if isinstance(values, dict) else values
        try:
            values = np.asarray(values, dtype=float).ravel()
        except (TypeError, ValueError) as exc:
            raise CaalError("distortion_coefficients: values are not numbers", path) from exc
        if not np.all(np.isfinite(values)):
            raise CaalError("distortion_coefficients: contains NaN or inf", path)
        if values.size not in (4, 5, 8):
            raise CaalError(f"distortion_coefficients: expected 5 values, got {values.size}", path)
        dist = values
    try:
        width, height = int(require(data, "image_width", path)), int(require(data, "image_height", path))
    except (TypeError, ValueError) as exc:
        raise CaalError("image_width/image_height must be integers", path) from exc
    if width <= 0 or height <= 0:
        raise CaalError(f"image size {width}x{height} is not positive", path)
    if camera_matrix[0, 0] <= 0 or camera_matrix[1, 1] <= 0 or camera_matrix[2, 2] != 1:
        raise CaalError("camera_matrix is not a valid intrinsic matrix (fx, fy > 0, K[2,2] = 1)", path)
    return CameraModel(camera_matrix, dist, width, height, str(data.get("camera_name", "camera")))


def camera_info_text(camera: CameraModel) -> str:
    """ROS camera_info YAML text for ``camera`` (monocular: R = I, P = [K | 0])."""
    projection = np.hstack([camera.camera_matrix, np.zeros((3, 1))])
    data = {
        "image_width": int(camera.width_px),
        "image_height": int(camera.height_px),
        "camera_name": camera.name,
        "camera_matrix": {"rows": 3, "cols": 3, "data": [float(v) for v in camera.camera_matrix.ravel()]},
        "distortion_model": "plumb_bob",
        "distortion_coefficients": {"rows": 1, "cols": 5, "data": [float(v) for v in camera.dist_coeffs.ravel()]},
        "rectification_matrix": {"rows": 3, "cols": 3, "data": [float(v) for v in np.eye(3).ravel()]},
        "projection_matrix": {"rows": 3, "cols": 4, "data": [float(v) for v in projection.ravel()]},
    }
    return yaml.safe_dump(data, sort_keys=False)


def write_camera_info(path: str | Path, camera: CameraModel) -> None:
    write_text_atomic(path, camera_info_text(camera))
