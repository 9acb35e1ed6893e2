"""Radar driver layouts: which point fields hold position, Doppler and strength, in which units and axes.

Presets (``--radar-preset NAME``; detected from a cloud's field names when exactly one fits):

=============  ===================================================================  ==========================
preset         fields                                                               notes
=============  ===================================================================  ==========================
``ars548``     x y z v r (float32), RCS (int8, dBsm), azimuth elevation (rad)       Continental ARS548
``smartmicro`` x y z radial_speed power rcs noise snr azimuth_angle elevation_angle  smartmicro UMRR / DRVEGRD
               range
``oculii``     x y z doppler power [alpha beta (deg)]; camera-like axes             Oculii EAGLE; x right, y
                                                                                    down, z forward
``ti-mmwave``  x y z intensity [velocity]                                           TI mmWave: no Doppler in
                                                                                    the RScan cloud
``radar-msgs`` range azimuth elevation doppler_velocity amplitude                   ``radar_msgs/RadarScan``
=============  ===================================================================  ==========================

A generic mapping names the fields directly: ``--radar-fields x=X,y=Y,z=Z,velocity=V,rcs=R`` (or
``range=..,azimuth=..:deg,elevation=..:deg``; ``velocity_compensated=``; one of ``rcs=`` (dBsm),
``power=`` (dB) or ``intensity=``; ``axes=flu`` (x forward, y left, z up: caal's radar frame, the
default) or ``axes=rdf`` (x right, y down, z forward)).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from caal.errors import CaalError
from caal.model import RadarScan

AXES = ("flu", "rdf")


@dataclass(frozen=True)
class RadarLayout:
    """Where a driver puts each quantity.

    Attributes
    ----------
    name : preset name ("custom" for ``--radar-fields``)
    required : field names a cloud must have for the preset to be detected
    x, y, z : Cartesian fields (used when all three are set), else range/azimuth/elevation
    angle_unit : "rad" or "deg" (spherical fields)
    axes : "flu" (x forward, y left, z up) or "rdf" (x right, y down, z forward)
    velocity, velocity_compensated : radial velocity fields (m/s), or None
    strength, strength_kind : strength field and what it is ("rcs_dbsm", "power_db", "intensity")
    note : what the layout cannot do
    """

    name: str
    required: tuple[str, ...]
    x: str | None = "x"
    y: str | None = "y"
    z: str | None = "z"
    range: str | None = None
    azimuth: str | None = None
    elevation: str | None = None
    angle_unit: str = "rad"
    axes: str = "flu"
    velocity: str | None = None
    velocity_compensated: str | None = None
    strength: str | None = None
    strength_kind: str | None = None
    note: str = ""

    @property
    def cartesian(self) -> bool:
        return None not in (self.x, self.y, self.z)

    def fields_used(self) -> list[str]:
        names = [self.x, self.y, self.z] if self.cartesian else [self.range, self.azimuth, self.elevation]
        return [n for n in names + [self.velocity, self.velocity_compensated, self.strength] if n is not None]

    def scan(self, columns: dict[str, np.ndarray], frame_id: str, stamp_ns: int | None, source: str | None = None) -> RadarScan:
        """The scan of one message's columns (``{field: (N,) float64}``)."""
        missing = [n for n in self.fields_used() if n not in columns]
        if missing:
            raise CaalError(f"the radar message has no field {missing[0]!r} that layout {self.name} needs (fields: {', '.join(columns)})", source)
        extra = {
            "velocity_mps": columns[self.velocity] if self.velocity else None,
            "velocity_compensated_mps": columns[self.velocity_compensated] if self.velocity_compensated else None,
            "strength": columns[self.strength] if self.strength else None,
            "strength_kind": self.strength_kind if self.strength else None,
            "source": source,
        }
        if self.cartesian:
            xyz = np.column_stack([columns[self.x], columns[self.y], columns[self.z]])
            if self.axes == "rdf":  # x right, y down, z forward -> x forward, y left, z up
                xyz = np.column_stack([xyz[:, 2], -xyz[:, 0], -xyz[:, 1]])
            return RadarScan.from_cartesian(frame_id, stamp_ns, xyz, **extra)
        spherical = np.column_stack([columns[self.range], columns[self.azimuth], columns[self.elevation]])
        if self.angle_unit == "deg":
            spherical[:, 1:] = np.radians(spherical[:, 1:])
        return RadarScan.from_spherical(frame_id, stamp_ns, spherical, **extra)


PRESETS = {
    layout.name: layout
    for layout in (
        RadarLayout("ars548", ("x", "y", "z", "v", "r", "RCS", "azimuth", "elevation"), velocity="v", strength="RCS", strength_kind="rcs_dbsm"),
        RadarLayout(
            "smartmicro", ("x", "y", "z", "radial_speed", "power", "rcs", "noise", "snr"), velocity="radial_speed", strength="rcs", strength_kind="rcs_dbsm"
        ),
        RadarLayout("oculii", ("x", "y", "z", "doppler", "power"), axes="rdf", velocity="doppler", strength="power", strength_kind="power_db"),
        RadarLayout(
            "ti-mmwave", ("x", "y", "z", "intensity"), strength="intensity", strength_kind="intensity",
            note="no Doppler velocity: the calibration's static filter (Eq. 4) and the labeling's Doppler checks cannot run",
        ),
        RadarLayout(
            "radar-msgs", ("range", "azimuth", "elevation", "doppler_velocity", "amplitude"), None, None, None, "range", "azimuth", "elevation",
            velocity="doppler_velocity", strength="amplitude", strength_kind="intensity",
        ),
    )
}


def with_optional_fields(layout: RadarLayout, names) -> RadarLayout:
    """ti-mmwave clouds sometimes carry a ``velocity`` field (the XYZV topic): use it when present."""
    if layout.name == "ti-mmwave" and "velocity" in names:
        return replace(layout, velocity="velocity", note="")
    return layout


def parse_radar_fields(text: str) -> RadarLayout:
    """A layout from ``--radar-fields`` text (see the module docstring)."""
    keys = {"x", "y", "z", "range", "azimuth", "elevation", "velocity", "velocity_compensated", "rcs", "power", "intensity", "axes"}
    mapping, unit = {}, "rad"
    for item in filter(None, (part.strip() for part in text.split(","))):
        key, sep, value = item.partition("=")
        key, value = key.strip(), value.strip()
        if not sep or not value or key not in keys:
            raise CaalError(f"--radar-fields: cannot read {item!r} (keys: {', '.join(sorted(keys))}, e.g. x=x,y=y,z=z,velocity=doppler,rcs=rcs)")
        name, _, suffix = value.partition(":")
        if suffix:
            if key not in ("azimuth", "elevation") or suffix not in ("deg", "rad"):
                raise CaalError(f"--radar-fields: {item!r}: only azimuth/elevation take a unit, :deg or :rad")
            unit = suffix
        mapping[key] = name
    axes = mapping.pop("axes", "flu")
    if axes not in AXES:
        raise CaalError(f"--radar-fields: axes must be one of {', '.join(AXES)}, got {axes!r}")
    strengths = [k for k in ("rcs", "power", "intensity") if k in mapping]
    if len(strengths) > 1:
        raise CaalError("--radar-fields: give one of rcs=, power= or intensity=")
    cartesian = all(k in mapping for k in ("x", "y", "z"))
    spherical = all(k in mapping for k in ("range", "azimuth", "elevation"))
    if not (cartesian or spherical):
        raise CaalError("--radar-fields needs x=,y=,z= or range=,azimuth=,elevation=")
    kind = {"rcs": "rcs_dbsm", "power": "power_db", "intensity": "intensity"}
    return RadarLayout(
        "custom", tuple(mapping.values()),
        *(mapping.get(k) if cartesian else None for k in ("x", "y", "z")),
        *(mapping.get(k) if not cartesian else None for k in ("range", "azimuth", "elevation")),
        angle_unit=unit, axes=axes, velocity=mapping.get("velocity"), velocity_compensated=mapping.get("velocity_compensated"),
        strength=mapping[strengths[0]] if strengths else None, strength_kind=kind[strengths[0]] if strengths else None,
    )


def resolve_layout(field_names, preset: str | None = None, fields: str | None = None, source: str | None = None) -> RadarLayout:
    """The layout for a cloud with ``field_names``: ``--radar-fields``, else ``--radar-preset``, else the one preset that fits.

    Raises
    ------
    CaalError
        Unknown preset, a preset whose fields the cloud lacks, or no / several presets fitting (the
        message lists the cloud's fields and what each preset needs).
    """
    names = list(field_names)
    if fields:
        return parse_radar_fields(fields)
    if preset:
        if preset not in PRESETS:
            raise CaalError(f"unknown radar preset {preset!r} (known: {', '.join(PRESETS)})")
        layout = with_optional_fields(PRESETS[preset], names)
        missing = [n for n in layout.fields_used() if n not in names]
        if missing:
            raise CaalError(f"radar preset {preset} needs fields {', '.join(missing)}; the messages have {', '.join(names)}", source)
        return layout
    fitting = [p for p in PRESETS.values() if all(n in names for n in p.required)]
    if len(fitting) == 1:
        return with_optional_fields(fitting[0], names)
    needs = "; ".join(f"{p.name}: {' '.join(p.required)}" for p in PRESETS.values())
    if not fitting:
        raise CaalError(f"the radar fields ({', '.join(names)}) match no preset ({needs}); pass --radar-preset NAME or --radar-fields x=..,y=..,z=..,velocity=..,rcs=..", source)
    raise CaalError(f"the radar fields ({', '.join(names)}) fit several presets ({', '.join(p.name for p in fitting)}); pass --radar-preset NAME", source)
