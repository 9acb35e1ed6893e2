"""Radar driver layouts: which point fields hold position, Doppler and strength, in which units and axes.

A preset (``--radar-preset NAME``) is one driver's output as its source code defines it; a preset may have
several variants (driver versions, message types), each detected from the field names a message carries.
Field names match regardless of case (``Doppler`` and ``doppler`` alike). Each variant below cites the
driver file that defines its fields (docs/sources.md gives topics, stamps and axes).

A generic mapping names the fields directly: ``--radar-fields x=X,y=Y,z=Z,velocity=V,rcs=R`` (or
``range=..,azimuth=..:deg,elevation=..:rad``: each angle its own unit; ``velocity_compensated=``; one of
``rcs=`` (dBsm), ``power=`` (dB) or ``intensity=``; ``axes=`` any axis convention, three letters saying
where the message's x, y and z point: f(orward) b(ack) l(eft) r(ight) u(p) d(own), e.g. ``flu`` (caal's
radar frame, the default), ``rdf`` (camera-like), ``rfu`` (TI's sensor frame); a left-handed one such as
``fru`` is mapped as written, with a warning).

Detection never drops a velocity-like field (``doppler``, ``velocity``, ``v``, ``radial_speed``, ``vr``...):
a cloud with one that no preset explains is read with it, and one with several is refused until
``--radar-fields`` says which is the radial velocity.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from caal.errors import CaalError
from caal.model import RadarScan

#: where each axis letter points in caal's radar frame (x forward, y left, z up)
_AXIS_LETTERS = {"f": (1, 0, 0), "b": (-1, 0, 0), "l": (0, 1, 0), "r": (0, -1, 0), "u": (0, 0, 1), "d": (0, 0, -1)}
#: per-point field names that hold a radial (Doppler) velocity, lower case
VELOCITY_LIKE = ("doppler", "velocity", "v", "vr", "v_r", "radial_speed", "radial_velocity", "range_rate", "rangerate", "f_rangerate",
                 "doppler_velocity", "vel", "radial_vel", "speed_radial")
#: strength-like names for a cloud no preset fits, and what they are
_STRENGTH_LIKE = {"rcs": "rcs_dbsm", "power": "power_db", "snr": "power_db", "intensity": "intensity", "amplitude": "intensity"}


def axes_matrix(axes: str) -> np.ndarray:
    """(3, 3) matrix taking a point in ``axes`` (e.g. "rdf": x right, y down, z forward) into caal's radar frame.

    A left-handed convention (e.g. "fru") gives a reflection: the points are mapped as the letters say
    (:func:`axes_note` warns about it).

    Raises
    ------
    CaalError
        Not three of f b l r u d, or an axis named twice.
    """
    text = str(axes).lower()
    if len(text) != 3 or any(c not in _AXIS_LETTERS for c in text):
        raise CaalError(f"axes {axes!r}: give three letters of f b l r u d (where the message's x, y, z point), e.g. flu or rdf")
    matrix = np.array([_AXIS_LETTERS[c] for c in text], dtype=float).T
    if abs(np.linalg.det(matrix)) < 0.5:
        raise CaalError(f"axes {axes!r}: two letters name the same axis (each of forward/back, left/right, up/down once)")
    return matrix


def axes_note(axes: str) -> str:
    """A warning for a left-handed axis convention (few drivers publish one: often a typo), else ""."""
    if np.linalg.det(axes_matrix(axes)) > 0:
        return ""
    return (f"axes {axes} is a left-handed convention: the points are mirrored into caal's frame as the letters say; "
            f"if the driver is right-handed (as ROS requires) the letters are wrong (e.g. {axes[1] + axes[0] + axes[2]})")


@dataclass(frozen=True)
class RadarLayout:
    """Where a driver puts each quantity.

    Attributes
    ----------
    name : preset name ("custom" for ``--radar-fields``, "generic" for a cloud no preset fits)
    required : field names a message must have for the variant to be detected (any case)
    x, y, z : Cartesian fields (used when all three are set), else range/azimuth/elevation
    azimuth_unit, elevation_unit : "rad" or "deg" (spherical fields)
    axes : where the message's x, y, z point (:func:`axes_matrix`), "flu" for caal's own frame
    velocity, velocity_compensated : radial velocity fields (m/s, positive away), or None
    strength, strength_kind : strength field and what it is ("rcs_dbsm", "power_db", "intensity")
    count : message member giving how many of a fixed-size array's entries are filled (ARS548 DetectionList)
    absent : fields whose presence rules the variant out (another driver version)
    driver : the driver repository and file that define the fields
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
    azimuth_unit: str = "rad"
    elevation_unit: str = "rad"
    axes: str = "flu"
    velocity: str | None = None
    velocity_compensated: str | None = None
    strength: str | None = None
    strength_kind: str | None = None
    count: str | None = None
    absent: tuple[str, ...] = ()
    driver: str = ""
    note: str = ""

    @property
    def cartesian(self) -> bool:
        return None not in (self.x, self.y, self.z)

    def fields_used(self) -> list[str]:
        names = [self.x, self.y, self.z] if self.cartesian else [self.range, self.azimuth, self.elevation]
        return [n for n in names + [self.velocity, self.velocity_compensated, self.strength] if n is not None]

    def fits(self, names) -> bool:
        lower = {str(n).lower() for n in names}
        return all(n.lower() in lower for n in self.required) and not any(n.lower() in lower for n in self.absent)

    def bound(self, names) -> "RadarLayout":
        """This layout with its field names spelt as the message spells them (matching is case-insensitive)."""
        spelling = {str(n).lower(): str(n) for n in names}
        keys = ("x", "y", "z", "range", "azimuth", "elevation", "velocity", "velocity_compensated", "strength")
        return replace(self, **{k: spelling.get(getattr(self, k).lower(), getattr(self, k)) for k in keys if getattr(self, k) is not None})

    def describe(self) -> str:
        """One line: which field is which (for the log)."""
        where = f"x y z = {self.x} {self.y} {self.z} (axes {self.axes})" if self.cartesian else \
            f"range {self.range}, azimuth {self.azimuth} ({self.azimuth_unit}), elevation {self.elevation} ({self.elevation_unit})"
        velocity = f"velocity {self.velocity}" if self.velocity else "no velocity"
        strength = f"strength {self.strength} ({self.strength_kind})" if self.strength else "no strength"
        return f"{where}, {velocity}, {strength}"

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
            if self.axes != "flu":
                xyz = xyz @ axes_matrix(self.axes).T
            return RadarScan.from_cartesian(frame_id, stamp_ns, xyz, **extra)
        spherical = np.column_stack([columns[self.range], columns[self.azimuth], columns[self.elevation]])
        for column, unit in ((1, self.azimuth_unit), (2, self.elevation_unit)):
            if unit == "deg":
                spherical[:, column] = np.radians(spherical[:, column])
        return RadarScan.from_spherical(frame_id, stamp_ns, spherical, **extra)


_SMARTMICRO = "smartmicro/smartmicro_ros2_radars umrr_ros2_driver/src/smartmicro_radar_node.cpp"
_ARS548 = "robotics-upo/ars548_ros ars548_driver/include/ars548_driver/ars548_data/detection_list.h"
_TI = "radar-lab/ti_mmwave_rospkg src/DataHandlerClass.cpp (and TI's mmwave_ti_ros ROS 1 / ROS 2 drivers)"
_TI_NO_DOPPLER = ("no Doppler velocity: TI's cloud has none and the bag has no ti_mmwave RadarScan topic to join it from; "
                  "the calibration's static filter (Eq. 4) and the labeling's Doppler checks cannot run")

#: every variant, most specific first within a preset; the first of each preset is what simulators write
VARIANTS: tuple[RadarLayout, ...] = (
    # ars548_driver.cpp: setPointCloud2Fields(8, x y z v r FLOAT32, RCS INT8, azimuth elevation FLOAT32), packed (point_step 29)
    RadarLayout("ars548", ("x", "y", "z", "v", "r", "RCS", "azimuth", "elevation"), velocity="v", strength="RCS", strength_kind="rcs_dbsm",
                driver=_ARS548),
    # ars548_messages/msg/DetectionList.msg: Detection[800] list_detections, uint32 list_numofdetections; angles rad, range m
    RadarLayout("ars548", ("f_range", "f_azimuthangle", "f_elevationangle", "f_rangerate", "s_rcs"), None, None, None,
                "f_range", "f_azimuthangle", "f_elevationangle", velocity="f_rangerate", strength="s_rcs", strength_kind="rcs_dbsm",
                count="list_numofdetections", driver="robotics-upo/ars548_ros ars548_messages/msg/DetectionList.msg, Detection.msg"),
    # NCUT-RadarLab/Multi-ARS548_ROS: x y z FLOAT32, intensity INT8 (the RCS), doppler FLOAT32, classification UINT8
    RadarLayout("ars548", ("x", "y", "z", "intensity", "doppler", "classification"), velocity="doppler", strength="intensity",
                strength_kind="rcs_dbsm", driver="NCUT-RadarLab/Multi-ARS548_ROS (ROS 1 front/side node)"),
    # since 587467f (2023-09): x y z radial_speed power rcs noise snr [azimuth_angle elevation_angle range], FLOAT32
    # dc85dab..e375d8d (2022-11..2023-08): x y z radial_speed RCS Noise power snr, names matching values
    RadarLayout("smartmicro", ("x", "y", "z", "radial_speed", "power", "rcs", "noise", "snr"), velocity="radial_speed", strength="rcs",
                strength_kind="rcs_dbsm", driver=_SMARTMICRO),
    # df1c9cc..a08720b (2021-11..2022-10): x y z radial_speed RCS Noise power, no snr; the node passed the values in another
    # order than the names: the field "power" holds the RCS, "RCS" the noise, "Noise" the power
    RadarLayout("smartmicro", ("x", "y", "z", "radial_speed", "rcs", "noise", "power"), velocity="radial_speed", strength="power",
                strength_kind="rcs_dbsm", absent=("snr",), driver=_SMARTMICRO + " before dc85dab (2022-11)"),
    # Oculii EAGLE as its ROS driver publishes it (Snail-Radar /radar_enhanced_pcl2, NTU4DRadLM /radar_enhanced_pcl): x forward,
    # y left, z up; Doppler m/s, Power dB (SNR), Alpha/Beta degrees in the sensor's native frame (not used: x y z are)
    RadarLayout("oculii", ("x", "y", "z", "doppler", "power"), velocity="doppler", strength="power", strength_kind="power_db",
                driver="Oculii EAGLE driver as recorded in snail-radar/dataset_tools python/bag_to_folder.py and read by "
                       "zhuge2333/4DRadarSLAM apps/preprocessing_nodelet.cpp (PointCloud channels 0 Doppler, 2 Power)"),
    # sensor_msgs/PointCloud without channel names: 4DRadarSLAM reads channels[0] as Doppler and channels[2] as Power
    RadarLayout("oculii", ("x", "y", "z", "channel0", "channel2"), velocity="channel0", strength="channel2", strength_kind="power_db",
                driver="zhuge2333/4DRadarSLAM apps/preprocessing_nodelet.cpp (channels by index)"),
    # PointXYZI (x y z, padding, intensity at 16; point_step 32), intensity 10 log10(peakVal + 1) or SNR in dB; TI's own drivers
    # add a velocity field (mmWaveCloudType) and Plaba/ti_mmwave_ros2 a range field
    RadarLayout("ti-mmwave", ("x", "y", "z", "intensity", "velocity"), velocity="velocity", strength="intensity", strength_kind="power_db",
                driver=_TI),
    RadarLayout("ti-mmwave", ("x", "y", "z", "intensity"), strength="intensity", strength_kind="power_db", driver=_TI, note=_TI_NO_DOPPLER),
    # ros-perception/radar_msgs RadarReturn.msg: range m, azimuth rad, elevation rad, doppler_velocity m/s, amplitude dB
    RadarLayout("radar-msgs", ("range", "azimuth", "elevation", "doppler_velocity", "amplitude"), None, None, None, "range", "azimuth", "elevation",
                velocity="doppler_velocity", strength="amplitude", strength_kind="power_db", driver="ros-perception/radar_msgs msg/RadarReturn.msg"),
)
#: the presets by name: the variant each simulator writes (TI: the PointXYZI cloud of ti_mmwave_rospkg)
PRESETS = {name: next(v for v in VARIANTS if v.name == name and (name != "ti-mmwave" or v.velocity is None)) for name in dict.fromkeys(v.name for v in VARIANTS)}
#: field sets TI's clouds have: TI is detected only for these (an "x y z intensity" cloud with more is another driver)
_TI_FIELDS = {"x", "y", "z", "intensity", "velocity", "range"}


def velocity_like(names) -> list[str]:
    """The names among ``names`` that hold a radial velocity by their name."""
    return [str(n) for n in names if str(n).lower() in VELOCITY_LIKE]


def parse_radar_fields(text: str) -> RadarLayout:
    """A layout from ``--radar-fields`` text (see the module docstring)."""
    keys = {"x", "y", "z", "range", "azimuth", "elevation", "velocity", "velocity_compensated", "rcs", "power", "intensity", "axes"}
    mapping, units = {}, {}
    for item in filter(None, (part.strip() for part in text.split(","))):
        key, sep, value = item.partition("=")
        key, value = key.strip(), value.strip()
        if not sep or not value or key not in keys:
            raise CaalError(f"--radar-fields: cannot read {item!r} (keys: {', '.join(sorted(keys))}, e.g. x=x,y=y,z=z,velocity=doppler,rcs=rcs)")
        name, _, suffix = value.partition(":")
        if suffix:
            if key not in ("azimuth", "elevation") or suffix not in ("deg", "rad"):
                raise CaalError(f"--radar-fields: {item!r}: only azimuth/elevation take a unit, :deg or :rad")
            units[key] = suffix
        mapping[key] = name
    axes = mapping.pop("axes", "flu").lower()
    try:
        note = axes_note(axes)
    except CaalError as exc:
        raise CaalError(f"--radar-fields: {exc.reason}") from exc
    if axes != "flu" and not all(k in mapping for k in ("x", "y", "z")):
        raise CaalError("--radar-fields: axes= applies to x=,y=,z=; range/azimuth/elevation are caal's convention (azimuth to the left, elevation up)")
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
        azimuth_unit=units.get("azimuth", "rad"), elevation_unit=units.get("elevation", "rad"), axes=axes,
        velocity=mapping.get("velocity"), velocity_compensated=mapping.get("velocity_compensated"),
        strength=mapping[strengths[0]] if strengths else None, strength_kind=kind[strengths[0]] if strengths else None, note=note,
    )


def _fitting(names, candidates, detecting: bool = True) -> list[RadarLayout]:
    """The variants that fit ``names``, less any whose required fields another fitting one's include (it explains less).
    When ``detecting``, TI fits only clouds with TI's own fields."""
    lower = {str(n).lower() for n in names}
    fitting = [v for v in candidates if v.fits(names)]
    fitting = [v for v in fitting if not detecting or v.name != "ti-mmwave" or lower <= _TI_FIELDS]
    required = [{n.lower() for n in v.required} for v in fitting]
    return [v for v, need in zip(fitting, required) if not any(need < other for other in required)]


def _generic(names) -> RadarLayout | None:
    """A cloud no preset fits that has x, y, z and one velocity-like field: read with it (and a strength-like field)."""
    lower = {str(n).lower(): str(n) for n in names}
    velocities = velocity_like(names)
    if not all(k in lower for k in ("x", "y", "z")) or len(velocities) != 1:
        return None
    strengths = [(lower[k], kind) for k, kind in _STRENGTH_LIKE.items() if k in lower]
    strength, kind = strengths[0] if len(strengths) == 1 else (None, None)
    layout = RadarLayout("generic", (), lower["x"], lower["y"], lower["z"], velocity=velocities[0], strength=strength, strength_kind=kind)
    return replace(layout, note=f"no driver preset fits the fields ({', '.join(map(str, names))}); read as {layout.describe()}: "
                                f"if that is wrong, say which field is which with --radar-fields")


def _with_velocity(layout: RadarLayout, names, source) -> RadarLayout:
    """A layout without velocity takes the message's one velocity-like field (never dropped); several are refused."""
    if layout.velocity is not None:
        return layout
    velocities = velocity_like(names)
    if len(velocities) == 1:
        return replace(layout, velocity=velocities[0], note="")
    if len(velocities) > 1:
        raise CaalError(f"the radar fields ({', '.join(map(str, names))}) hold several velocity-like fields ({', '.join(velocities)}) that layout "
                        f"{layout.name} does not name: say which is the radial velocity, e.g. --radar-fields x=x,y=y,z=z,velocity={velocities[0]}", source)
    return layout


def resolve_layout(field_names, preset: str | None = None, fields: str | None = None, source: str | None = None) -> RadarLayout:
    """The layout for a message with ``field_names``: ``--radar-fields``, else ``--radar-preset``, else the preset that fits.

    Raises
    ------
    CaalError
        Unknown preset, a preset whose fields the message lacks, or no / several presets fitting (the
        message lists the fields and what each preset needs).
    """
    names = [str(n) for n in field_names]
    if fields:
        layout = parse_radar_fields(fields).bound(names)
        missing = [n for n in layout.fields_used() if n not in names]
        if missing:
            raise CaalError(f"--radar-fields names {', '.join(repr(n) for n in missing)}, which the radar messages lack; they have {', '.join(names)}", source)
        return layout
    needs = "; ".join(f"{v.name}: {' '.join(v.required)}" for v in VARIANTS)
    if preset:
        if preset not in PRESETS:
            raise CaalError(f"unknown radar preset {preset!r} (known: {', '.join(PRESETS)})")
        fitting = _fitting(names, [v for v in VARIANTS if v.name == preset], detecting=False)
        if not fitting:
            wanted = " | ".join(" ".join(v.required) for v in VARIANTS if v.name == preset)
            raise CaalError(f"radar preset {preset} needs fields {wanted}; the messages have {', '.join(names)}", source)
        return _with_velocity(fitting[0].bound(names), names, source)
    fitting = _fitting(names, VARIANTS)
    presets = list(dict.fromkeys(v.name for v in fitting))
    if len(presets) == 1:
        return _with_velocity(fitting[0].bound(names), names, source)
    if len(presets) > 1:
        raise CaalError(f"the radar fields ({', '.join(names)}) fit several presets ({', '.join(presets)}); pass --radar-preset NAME", source)
    generic = _generic(names)
    if generic is not None:
        return generic
    velocities = velocity_like(names)
    if len(velocities) > 1:
        raise CaalError(f"the radar fields ({', '.join(names)}) match no preset and hold several velocity-like fields ({', '.join(velocities)}): "
                        f"pass --radar-fields x=..,y=..,z=..,velocity=..,rcs=..", source)
    raise CaalError(f"the radar fields ({', '.join(names)}) match no preset ({needs}); pass --radar-preset NAME or --radar-fields x=..,y=..,z=..,velocity=..,rcs=..", source)
