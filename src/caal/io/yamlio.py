"""YAML reading with CaalError on every failure."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from caal.errors import CaalError


def read_yaml_mapping(path: str | Path, empty_ok: bool = False) -> dict:
    """Read a YAML file that must hold a mapping (an empty file is ``{}`` with ``empty_ok``)."""
    try:
        with open(path, encoding="utf-8") as handle:
            data = yaml.safe_load(handle)
    except FileNotFoundError as exc:
        raise CaalError("file not found", path) from exc
    except OSError as exc:
        raise CaalError(f"cannot read: {exc.strerror}", path) from exc
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise CaalError(f"malformed YAML: {str(exc).splitlines()[0]}", path) from exc
    if data is None and empty_ok:
        return {}
    if not isinstance(data, dict):
        raise CaalError("expected a YAML mapping at the top level", path)
    return data


def require_matrix(data: dict, key: str, shape: tuple[int, int], path, what: str | None = None) -> np.ndarray:
    """``data[key]`` as a finite float matrix of ``shape``; CaalError naming ``path`` (and ``what``) otherwise."""
    name = f"{what}: {key}" if what else key
    try:
        matrix = np.asarray(require(data, key, path), dtype=float)
    except (TypeError, ValueError, OverflowError) as exc:
        raise CaalError(f"{name} is not a {shape[0]}x{shape[1]} matrix of numbers", path) from exc
    if matrix.shape != shape or not np.all(np.isfinite(matrix)):
        raise CaalError(f"{name} is not a finite {shape[0]}x{shape[1]} matrix", path)
    return matrix


def require(data: dict, key: str, path) -> object:
    if key not in data:
        raise CaalError(f"missing key {key!r}", path)
    return data[key]
