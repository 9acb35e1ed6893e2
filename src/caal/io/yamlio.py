"""YAML reading with CaalError on every failure."""

from __future__ import annotations

from pathlib import Path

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


def require(data: dict, key: str, path) -> object:
    if key not in data:
        raise CaalError(f"missing key {key!r}", path)
    return data[key]
