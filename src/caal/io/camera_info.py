"""ROS camera_info YAML (camera.yaml) <-> :class:`caal.model.CameraModel`.

Beyond ROS's keys, an optional ``intrinsics_sigma`` mapping gives the 1-sigma of some parameters
(``fx``, ``fy``, ``cx``, ``cy`` in px, the distortion coefficients by name: ``k1``, ``k2``, ...);
``caal intrinsics`` and ``caal calibrate`` write it, ``caal calibrate`` reads it as the intrinsics' prior.

Distortion models: ``plumb_bob`` (k1 k2 p1 p2 k3; 4 values are taken as k3 = 0), ``rational_polynomial``
(k1 k2 p1 p2 k3 k4 k5 k6) and ``equidistant`` (fisheye k1 k2 k3 k4).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from caal.errors import CaalError
from caal.io.atomic import write_text_atomic
from caal.io.yamlio import read_yaml_mapping, require
from caal.model import DISTORTION_MODELS, CameraModel


def _matrix(data: dict, key: str, shape: tuple[int, int], path) -> np.ndarray:
    block = require(data, key, path)
    values = block.get("data") if isinstance(block, dict) else block
    try:
        array = np.asarray(values, dtype=float)
    except (TypeError, ValueError, OverflowError) as exc:
        raise CaalError(f"{key}: values are not numbers", path) from exc
    if array.size != shape[0] * shape[1]:
        raise CaalError(f"{key}: expected {shape[0] * shape[1]} values, got {array.size}", path)
    if not np.all(np.isfinite(array)):
        raise CaalError(f"{key}: contains NaN or inf", path)
    return array.reshape(shape)


#: a larger stated sigma is no knowledge at all (and would overflow the prior's information)
_MAX_SIGMA = 1e6


def _intrinsics_sigma(value, camera: CameraModel, path) -> dict | None:
    """camera.yaml's optional ``intrinsics_sigma`` mapping (parameter name -> positive 1-sigma), checked."""
    if value is None:
        return None
    if not isinstance(value, dict):
        raise CaalError("intrinsics_sigma must be a mapping such as {fx: 1.5, fy: 1.5, cx: 2.0, cy: 2.0, k1: 0.002}", path)
    known = camera.parameter_names
    sigma = {}
    for key, number in value.items():
        if key not in known:
            raise CaalError(f"intrinsics_sigma: {key!r} is not a parameter of this {camera.distortion_model} camera (known: {', '.join(known)})", path)
        try:
            value = float(number) if not isinstance(number, bool) and isinstance(number, (int, float)) else None
        except OverflowError:
            value = None
        if value is None or not 0 <= value < _MAX_SIGMA:
            raise CaalError(f"intrinsics_sigma: {key} must be a number >= 0 (and < {_MAX_SIGMA:g}), got {number!r}", path)
        sigma[str(key)] = value
    return sigma


def camera_model(camera_matrix, distortion_model: str | None, dist_coeffs, width: int, height: int, name: str, source) -> CameraModel:
    """A validated :class:`CameraModel` (CaalError naming ``source`` when a value is unusable).

    Used by every reader of intrinsics (camera.yaml, CameraInfo messages, data-set calibrations).
    """
    model = distortion_model or "plumb_bob"
    if model not in DISTORTION_MODELS:
        raise CaalError(f"distortion_model {model!r} is not supported (known: {', '.join(DISTORTION_MODELS)})", source)
    camera_matrix = np.asarray(camera_matrix, dtype=float).reshape(3, 3)
    dist = np.asarray(dist_coeffs, dtype=float).ravel()
    if not np.all(np.isfinite(dist)):
        raise CaalError("distortion coefficients contain NaN or inf", source)
    if model == "plumb_bob" and dist.size == 0:
        dist = np.zeros(5)
    if dist.size not in DISTORTION_MODELS[model]:
        counts = " or ".join(map(str, DISTORTION_MODELS[model]))
        raise CaalError(f"{model} distortion needs {counts} coefficients, got {dist.size}", source)
    if model == "plumb_bob" and dist.size == 4:
        dist = np.append(dist, 0.0)
    if width <= 0 or height <= 0:
        raise CaalError(f"image size {width}x{height} is not positive", source)
    if not np.all(np.isfinite(camera_matrix)) or camera_matrix[0, 0] <= 0 or camera_matrix[1, 1] <= 0 or camera_matrix[2, 2] != 1:
        raise CaalError("camera matrix is not a valid intrinsic matrix (fx, fy > 0, K[2,2] = 1; an all-zero K is an uncalibrated camera)", source)
    return CameraModel(camera_matrix, dist, int(width), int(height), str(name), model)


def camera_matrix_problem(camera_matrix: np.ndarray) -> str | None:
    """Why a (3, 3) K cannot be a camera's (row-major [fx 0 cx; 0 fy cy; 0 0 1], fx and fy positive), or None."""
    K = np.asarray(camera_matrix, dtype=float)
    if not np.isfinite(K).all():
        return "holds NaN or infinite values"
    if np.abs(K[2] - [0, 0, 1]).max() > 1e-9:
        transposed = " - written column by column? ROS lists it row by row: fx 0 cx 0 fy cy 0 0 1" if np.abs(K[:, 2] - [0, 0, 1]).max() < 1e-9 else ""
        return f"has the last row {np.array2string(K[2], precision=4)}, not [0 0 1]{transposed}"
    if not (K[0, 0] > 0 and K[1, 1] > 0) or K[1, 0] != 0:
        return f"is not a camera matrix (fx {K[0, 0]:g} and fy {K[1, 1]:g} must be positive, below the diagonal zero)"
    return None


def read_camera_info(path: str | Path) -> CameraModel:
    """Read a ROS camera_info YAML (``camera_matrix``, ``distortion_model``, ``distortion_coefficients``, size)."""
    data = read_yaml_mapping(path)
    camera_matrix = _matrix(data, "camera_matrix", (3, 3), path)
    problem = camera_matrix_problem(camera_matrix)
    if problem:
        raise CaalError(f"camera_matrix {problem}", path)
    if "distortion_coefficients" not in data:
        raise CaalError("no distortion_coefficients: state them (all zeros for an undistorted camera); "
                        "a lens model left out would be taken as none and bias the extrinsic silently", path)
    values = data["distortion_coefficients"]
    values = values.get("data") if isinstance(values, dict) else values
    try:
        dist = np.asarray(values, dtype=float).ravel()
    except (TypeError, ValueError, OverflowError) as exc:
        raise CaalError("distortion_coefficients: values are not numbers", path) from exc
    try:
        width, height = int(require(data, "image_width", path)), int(require(data, "image_height", path))
    except (TypeError, ValueError, OverflowError) as exc:
        raise CaalError("image_width/image_height must be integers", path) from exc
    camera = camera_model(camera_matrix, data.get("distortion_model"), dist, width, height, data.get("camera_name", "camera"), path)
    camera.intrinsics_sigma = _intrinsics_sigma(data.get("intrinsics_sigma"), camera, path)
    return camera


def camera_info_text(camera: CameraModel) -> str:
    """ROS camera_info YAML text for ``camera`` (monocular: R = I, P = [K | 0])."""
    projection = np.hstack([camera.camera_matrix, np.zeros((3, 1))])
    dist = [float(v) for v in camera.dist_coeffs.ravel()]
    data = {
        "image_width": int(camera.width_px),
        "image_height": int(camera.height_px),
        "camera_name": camera.name,
        "camera_matrix": {"rows": 3, "cols": 3, "data": [float(v) for v in camera.camera_matrix.ravel()]},
        "distortion_model": camera.distortion_model,
        "distortion_coefficients": {"rows": 1, "cols": len(dist), "data": dist},
        "rectification_matrix": {"rows": 3, "cols": 3, "data": [float(v) for v in np.eye(3).ravel()]},
        "projection_matrix": {"rows": 3, "cols": 4, "data": [float(v) for v in projection.ravel()]},
    }
    if camera.intrinsics_sigma:
        data["intrinsics_sigma"] = {k: float(v) for k, v in camera.intrinsics_sigma.items()}
    return yaml.safe_dump(data, sort_keys=False)


def write_camera_info(path: str | Path, camera: CameraModel) -> None:
    write_text_atomic(path, camera_info_text(camera))
