"""Configuration: one dataclass per stage, the paper's Table II values as defaults.

The paper's symbols map to names here, once:

=================  ==========================  ========
paper (Table II)   name                        default
=================  ==========================  ========
R_min              ``range_min_m``             3.0 m
R_max              ``range_max_m``             15.0 m
v_th               ``velocity_max_mps``        0.5 m/s
rho_min            ``rcs_min_dbsm``            10.0 dBsm
epsilon            ``dbscan_eps_m``            0.3 m
N_min              ``dbscan_min_points``       3
=================  ==========================  ========

Overrides come from a YAML file shaped like :meth:`CalibrationConfig.to_dict` and/or from
``section.key=value`` strings (``caal calibrate --set radar.rcs_min_dbsm=12``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from caal.errors import CaalError


@dataclass
class CameraFeatureConfig:
    """Chessboard detection (Alg. 1)."""

    #: whole-image scale tried first (finds a board that fills the view in ~25 ms); 0 disables it
    coarse_scale: float = 0.25
    #: whole-image scales tried after the saddle-point crops; corners are refined at full resolution
    search_scales: tuple[float, ...] = (0.5, 1.0)
    #: largest half-window of the full-resolution cornerSubPix refinement, px
    subpix_half_window_px: int = 11


@dataclass
class RadarFeatureConfig:
    """Corner-reflector extraction (Alg. 2, Eqs. 4-7, Table II)."""

    range_min_m: float = 3.0
    range_max_m: float = 15.0
    velocity_max_mps: float = 0.5
    rcs_min_dbsm: float = 10.0
    dbscan_eps_m: float = 0.3
    dbscan_min_points: int = 3


@dataclass
class PairingConfig:
    """Time pairing of images and radar frames when a session has no poses.csv."""

    max_time_offset_s: float = 0.05


@dataclass
class SolverConfig:
    """Extrinsic estimation (Eqs. 8-12)."""

    #: fewest usable poses; 3 fix the 6 DoF, one more gives a residual to check
    min_poses: int = 4
    #: poses whose radar points spread less than this across their 2nd principal axis, relative to the
    #: 1st, are degenerate (nearly on one line)
    min_spread_ratio: float = 0.05
    max_iterations: int = 200


@dataclass
class CalibrationConfig:
    """Everything ``caal calibrate`` needs besides the session itself."""

    method: str = "paper"
    camera: CameraFeatureConfig = field(default_factory=CameraFeatureConfig)
    radar: RadarFeatureConfig = field(default_factory=RadarFeatureConfig)
    pairing: PairingConfig = field(default_factory=PairingConfig)
    solver: SolverConfig = field(default_factory=SolverConfig)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def _coerce(value, like, key: str, source: str):
    """Convert ``value`` to the type of the default ``like``; CaalError when it cannot."""
    try:
        if isinstance(like, bool):
            if isinstance(value, str):
                if value.lower() in ("1", "true", "yes", "on"):
                    return True
                if value.lower() in ("0", "false", "no", "off"):
                    return False
                raise ValueError(value)
            return bool(value)
        if isinstance(like, tuple):
            if isinstance(value, str):
                value = yaml.safe_load(value if value.startswith("[") else f"[{value}]")
            return tuple(float(v) for v in value)
        if isinstance(like, int):
            if isinstance(value, float) and not value.is_integer():
                raise ValueError(value)
            return int(value)
        if isinstance(like, float):
            out = float(value)
            if out != out or out in (float("inf"), float("-inf")):
                raise ValueError(value)
            return out
        return type(like)(value)
    except (TypeError, ValueError) as exc:
        raise CaalError(f"config key {key!r}: cannot use {value!r} as {type(like).__name__}", source) from exc


def apply_overrides(config, overrides: dict, source: str = "config"):
    """Return a copy of the dataclass ``config`` with nested ``overrides`` applied.

    Unknown keys raise :class:`CaalError` so a typo never silently keeps a default.
    """
    if not isinstance(overrides, dict):
        raise CaalError("expected a mapping of config sections", source)
    changes = {}
    names = {f.name for f in dataclasses.fields(config)}
    for key, value in overrides.items():
        if key not in names:
            raise CaalError(f"unknown config key {key!r} (known: {', '.join(sorted(names))})", source)
        current = getattr(config, key)
        if dataclasses.is_dataclass(current):
            changes[key] = apply_overrides(current, value, source)
        else:
            changes[key] = _coerce(value, current, key, source)
    return dataclasses.replace(config, **changes)


def parse_set_options(items: list[str]) -> dict:
    """``["radar.rcs_min_dbsm=12", ...]`` -> nested dict ``{"radar": {"rcs_min_dbsm": "12"}}``."""
    nested: dict = {}
    for item in items or []:
        if "=" not in item:
            raise CaalError(f"--set expects section.key=value, got {item!r}")
        dotted, value = item.split("=", 1)
        parts = dotted.strip().split(".")
        node = nested
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = value.strip()
    return nested


def load_calibration_config(path: str | Path | None = None, set_options: list[str] | None = None) -> CalibrationConfig:
    """Defaults, then the YAML file at ``path``, then ``--set`` strings."""
    config = CalibrationConfig()
    if path is not None:
        try:
            with open(path, encoding="utf-8") as handle:
                data = yaml.safe_load(handle) or {}
        except OSError as exc:
            raise CaalError(f"cannot read config: {exc.strerror}", path) from exc
        except yaml.YAMLError as exc:
            raise CaalError(f"malformed YAML: {str(exc).splitlines()[0]}", path) from exc
        config = apply_overrides(config, data, str(path))
    if set_options:
        config = apply_overrides(config, parse_set_options(set_options), "--set")
    if config.method not in ("paper",):
        raise CaalError(f"unknown calibration method {config.method!r} (known: paper)")
    return config
