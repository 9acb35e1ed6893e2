"""KITTI-style text files: calib key/value rows and object label rows."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from caal.errors import CaalError


def read_kitti_calib(path: str | Path) -> dict[str, np.ndarray]:
    """Parse ``KEY: v1 v2 ...`` rows by key; empty values (View-of-Delft's ``Tr_imu_to_velo:``) are kept empty."""
    rows: dict[str, np.ndarray] = {}
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError as exc:
        raise CaalError("calibration file not found", path) from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise CaalError(f"cannot read calibration: {exc}", path) from exc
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
