"""KITTI-style text files: calib key/value rows (read and write) and object label rows (read)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from caal.errors import CaalError
from caal.io.atomic import read_whole_file
from caal.io.boxes import Box3D


#: calib file text -> its rows (a data set's frames mostly share one calibration: parsed once); a few kept
_PARSED: dict[str, dict[str, np.ndarray]] = {}
_PARSED_KEPT = 16


def read_kitti_calib(path: str | Path) -> dict[str, np.ndarray]:
    """Parse ``KEY: v1 v2 ...`` rows by key; empty values (View-of-Delft's ``Tr_imu_to_velo:``) are kept empty."""
    try:
        text = read_whole_file(path).decode("utf-8")
    except FileNotFoundError as exc:
        raise CaalError("calibration file not found", path) from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise CaalError(f"cannot read calibration: {exc}", path) from exc
    if text not in _PARSED:
        if len(_PARSED) >= _PARSED_KEPT:
            _PARSED.clear()
        _PARSED[text] = _parse_kitti_calib(text, path)
    return {key: values.copy() for key, values in _PARSED[text].items()}  # the caller's to change


def _parse_kitti_calib(text: str, path) -> dict[str, np.ndarray]:
    rows: dict[str, np.ndarray] = {}
    for number, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        if ":" not in line:
            raise CaalError(f"line {number}: expected 'KEY: values'", path)
        key, values = line.split(":", 1)
        try:
            rows[key.strip()] = np.array(values.split(), dtype=float)
        except ValueError as exc:
            raise CaalError(f"line {number} ({key.strip()}): values are not numbers", path) from exc
    return rows


def require_matrix(rows: dict, key: str, shape: tuple[int, int], path) -> np.ndarray:
    if key not in rows or rows[key].size == 0:
        raise CaalError(f"missing key {key}", path)
    values = rows[key]
    if values.size != shape[0] * shape[1]:
        raise CaalError(f"{key}: expected {shape[0] * shape[1]} values, got {values.size}", path)
    if not np.all(np.isfinite(values)):
        raise CaalError(f"{key}: contains NaN or inf", path)
    return values.reshape(shape)


def read_kitti_rows(path: str | Path) -> list[dict]:
    """A KITTI ``label_2`` file's rows: ``type``, ``truncated``, ``occluded``, ``alpha``, ``bbox`` (4,) px,
    ``dimensions`` (h, w, l) m, ``location`` (x, y, z of the bottom centre, camera frame) m, ``rotation_y``,
    ``score`` (1.0 without the 16th column). CaalError naming the file and line for a row that is not one."""
    rows = []
    try:
        lines = Path(path).read_text(encoding="utf-8").splitlines()
    except OSError as exc:
        raise CaalError(f"cannot read labels: {exc}", path) from exc
    for number, line in enumerate(lines, start=1):
        parts = line.split()
        if not parts:
            continue
        if len(parts) < 15:
            raise CaalError(f"line {number}: expected at least 15 KITTI fields", path)
        try:
            values = [float(v) for v in parts[1:16]]
        except ValueError as exc:
            raise CaalError(f"line {number}: fields are not numbers", path) from exc
        rows.append({"type": parts[0], "truncated": values[0], "occluded": int(values[1]), "alpha": values[2], "bbox": np.array(values[3:7]),
                     "dimensions": np.array(values[7:10]), "location": np.array(values[10:13]), "rotation_y": values[13],
                     "score": values[14] if len(values) > 14 else 1.0})
    return rows


def read_kitti_boxes(path: str | Path) -> list[Box3D]:
    """KITTI object label rows as boxes in the camera frame (h w l, x y z of the bottom centre, rotation_y).

    ``DontCare`` rows are skipped. The boxes' axes are length, height, width (camera y is down).
    """
    boxes = []
    for row in read_kitti_rows(path):
        if row["type"] == "DontCare":
            continue
        (h, w, l), (x, y, z), ry = row["dimensions"], row["location"], row["rotation_y"]
        c, s = np.cos(ry), np.sin(ry)
        rotation = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
        boxes.append(Box3D(np.array([x, y - h / 2, z]), np.array([l, h, w]), rotation, row["type"]))
    return boxes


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
