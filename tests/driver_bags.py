"""Bags as real radar drivers publish them, written with writers independent of caal's own (tests, benchmarks).

Each :class:`Driver` reproduces one driver's output field by field from its source code (the repository
and file are named in ``source``): the message type, the PointCloud2 field names, datatypes and byte
offsets (packed or padded as the driver's library lays them out), the values' units and quirks, the
axes, the header stamps and the frame_id. ROS 2 drivers are written with the official ``mcap`` /
``mcap-ros2-support`` writer (CDR serialised by it, not by rosbags), ROS 1 drivers as a ROS 1 ``.bag``
with the rosbags writer; every PointCloud2 payload is packed here with numpy, not by caal.

:func:`write_driver_recording` turns a recording folder (``camera.yaml``, ``images/``, ``radar/``) into a
driver's bag plus a matching folder holding the values exactly as the driver quantises them (float32,
int8 RCS) under the true stamps, so calibrating or labeling the two must give the same result.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from caal.io.camera_info import camera_info_text, read_camera_info
from caal.io.radar_csv import radar_csv_text, read_radar_csv

IMAGE_TOPIC = "/camera/image_raw/compressed"
CAMERA_INFO_TOPIC = "/camera/camera_info"
CAMERA_FRAME = "camera_color_optical_frame"
#: smartmicro stamps with the sensor's own clock: here 3 s behind the recording computer's
SENSOR_CLOCK_OFFSET_NS = -3_000_000_000

F4, I1, U1 = 7, 1, 2
_NP = {F4: "<f4", I1: "i1", U1: "u1"}

TI_RADARSCAN_ROS1 = "Header header\nuint16 point_id\nfloat32 x\nfloat32 y\nfloat32 z\nfloat32 range\nfloat32 velocity\nuint16 doppler_bin\nfloat32 bearing\nfloat32 intensity\n"


@dataclass(frozen=True)
class Driver:
    """One driver's output. ``fields``: (name, datatype, offset) in the order the driver declares them."""

    name: str
    preset: str
    msgtype: str
    topic: str
    frame_id: str
    ros: int
    source: str
    fields: tuple = ()
    point_step: int = 0
    stamps: str = "now"  # "now" (ROS time at reception), "zero" (never set), "sensor" (the sensor's clock)
    spherical: bool = False  # the folder holds range/azimuth/elevation (the driver publishes those)
    strength_kind: str = "rcs_dbsm"
    extra: dict = field(default_factory=dict)

    @property
    def suffix(self) -> str:
        return ".bag" if self.ros == 1 else ".mcap"


DRIVERS = {d.name: d for d in (
    Driver("ars548 PointCloud2", "ars548", "sensor_msgs/msg/PointCloud2", "/PointCloudDetection", "ARS_548", 2,
           "robotics-upo/ars548_ros ars548_driver/src/ars548_driver.cpp (setPointCloud2Fields: packed, point_step 29)",
           (("x", F4, 0), ("y", F4, 4), ("z", F4, 8), ("v", F4, 12), ("r", F4, 16), ("RCS", I1, 20), ("azimuth", F4, 21), ("elevation", F4, 25)), 29),
    Driver("ars548 DetectionList", "ars548", "ars548_messages/msg/DetectionList", "/DetectionList", "ARS_548", 2,
           "robotics-upo/ars548_ros ars548_messages/msg/DetectionList.msg (Detection[800], list_numofdetections)", spherical=True),
    Driver("Multi-ARS548 (ROS 1)", "ars548", "sensor_msgs/msg/PointCloud2", "/ars548_process/point_front_cloud2", "radar", 1,
           "NCUT-RadarLab/Multi-ARS548_ROS (x y z float32, intensity int8 = RCS, doppler float32, classification uint8; point_step 18)",
           (("x", F4, 0), ("y", F4, 4), ("z", F4, 8), ("intensity", I1, 12), ("doppler", F4, 13), ("classification", U1, 17)), 18),
    Driver("smartmicro (2023-12 on)", "smartmicro", "sensor_msgs/msg/PointCloud2", "/smart_radar/port_targets_0", "umrr", 2,
           "smartmicro/smartmicro_ros2_radars umrr_ros2_driver/src/smartmicro_radar_node.cpp @616e611",
           tuple((n, F4, 4 * i) for i, n in enumerate(("x", "y", "z", "radial_speed", "power", "rcs", "noise", "snr", "azimuth_angle",
                                                         "elevation_angle", "range"))), 44, stamps="sensor"),
    Driver("smartmicro (2021-11..2022-10)", "smartmicro", "sensor_msgs/msg/PointCloud2", "/umrr/targets_0", "umrr", 2,
           "smartmicro/smartmicro_ros2_radars smartmicro_radar_node.cpp @a08720b (RCS Noise, no snr; power holds the RCS)",
           (("x", F4, 0), ("y", F4, 4), ("z", F4, 8), ("radial_speed", F4, 12), ("RCS", F4, 20), ("Noise", F4, 24), ("power", F4, 16)), 28,
           stamps="sensor"),
    Driver("Oculii EAGLE PointCloud2 (ROS 1)", "oculii", "sensor_msgs/msg/PointCloud2", "/radar_enhanced_pcl2", "oculii", 1,
           "Oculii EAGLE driver as in snail-radar/dataset_tools python/bag_to_folder.py (x forward, y left, z up)",
           tuple((n, F4, 4 * i) for i, n in enumerate(("x", "y", "z", "Doppler", "Range", "Power", "Alpha", "Beta"))), 32, strength_kind="power_db"),
    Driver("Oculii EAGLE PointCloud2, lowercase names (ROS 2)", "oculii", "sensor_msgs/msg/PointCloud2", "/oculii_radar/point_cloud", "oculii", 2,
           "the EAGLE cloud with the lowercase names of iphone7743/oculii_radar_driver2 (x y z doppler range power alpha beta)",
           tuple((n, F4, 4 * i) for i, n in enumerate(("x", "y", "z", "doppler", "range", "power", "alpha", "beta"))), 32, strength_kind="power_db"),
    Driver("Oculii EAGLE PointCloud (ROS 1)", "oculii", "sensor_msgs/msg/PointCloud", "/radar_enhanced_pcl", "oculii", 1,
           "NTU4DRadLM as read by zhuge2333/4DRadarSLAM apps/preprocessing_nodelet.cpp (channels[0] Doppler, [2] Power)", strength_kind="power_db"),
    Driver("TI ti_mmwave_rospkg (ROS 1)", "ti-mmwave", "sensor_msgs/msg/PointCloud2", "/ti_mmwave/radar_scan_pcl", "ti_mmwave", 1,
           "radar-lab/ti_mmwave_rospkg src/DataHandlerClass.cpp (PointXYZI, point_step 32, stamp never set; RadarScan per point)",
           (("x", F4, 0), ("y", F4, 4), ("z", F4, 8), ("intensity", F4, 16)), 32, stamps="zero", strength_kind="power_db",
           extra={"points_topic": "/ti_mmwave/radar_scan", "points_type": "ti_mmwave_rospkg/msg/RadarScan"}),
    Driver("TI ti_mmwave_ros2_pkg (ROS 2)", "ti-mmwave", "sensor_msgs/msg/PointCloud2", "/ti_mmwave/radar_scan_pcl", "ti_mmwave_0", 2,
           "kimsooyoung/mmwave_ti_ros ti_mmwave_ros2_pkg/src/DataHandlerClass.cpp (PointXYZI, stamp left 0; RadarScan per point)",
           (("x", F4, 0), ("y", F4, 4), ("z", F4, 8), ("intensity", F4, 16)), 32, stamps="zero", strength_kind="power_db",
           extra={"points_topic": "/ti_mmwave/radar_scan", "points_type": "ti_mmwave_ros2_interfaces/msg/RadarScan"}),
    Driver("radar_msgs RadarScan", "radar-msgs", "radar_msgs/msg/RadarScan", "/radar/scan", "radar", 2,
           "ros-perception/radar_msgs msg/RadarReturn.msg (amplitude dB)", spherical=True, strength_kind="power_db"),
)}


# --- what a driver publishes for one scan -------------------------------------------------------------------
def driver_columns(driver: Driver, xyz: np.ndarray, velocity: np.ndarray, rcs_dbsm: np.ndarray) -> dict[str, np.ndarray]:
    """The values a driver puts in each of its fields for points at ``xyz`` (N, 3; x forward, y left, z up)."""
    x, y, z = xyz.T
    r = np.linalg.norm(xyz, axis=1)
    azimuth, elevation = np.arctan2(y, x), np.arcsin(np.clip(z / np.maximum(r, 1e-9), -1, 1))
    power = rcs_dbsm - 40.0 * np.log10(np.maximum(r, 1e-3))  # received power (dB) of that RCS at that range
    name = driver.name
    if name.startswith("ars548") or name.startswith("Multi-ARS548"):
        rcs = np.clip(np.round(rcs_dbsm), -128, 127)
        return {"x": x, "y": y, "z": z, "v": velocity, "r": r, "RCS": rcs, "azimuth": azimuth, "elevation": elevation,
                "intensity": rcs, "doppler": velocity, "classification": np.zeros_like(r)}
    if name.startswith("smartmicro"):
        noise = np.full_like(r, 20.0)
        if "2021" in name:  # the node passed RCS, noise, power into the fields named power, RCS, Noise
            return {"x": x, "y": y, "z": z, "radial_speed": velocity, "power": rcs_dbsm, "RCS": noise, "Noise": power}
        return {"x": x, "y": y, "z": z, "radial_speed": velocity, "power": power, "rcs": rcs_dbsm, "noise": noise, "snr": power - noise,
                "azimuth_angle": azimuth, "elevation_angle": elevation, "range": r}
    if name.startswith("Oculii"):
        columns = {"x": x, "y": y, "z": z, "Doppler": velocity, "Range": r, "Power": power,
                   "Alpha": np.degrees(-np.arctan2(y, x)), "Beta": np.degrees(-np.arctan2(z, x))}
        return {k.lower(): v for k, v in columns.items()} if "lowercase" in name else columns
    if name.startswith("TI"):
        return {"x": x, "y": y, "z": z, "intensity": power, "velocity": velocity}
    return {"range": r, "azimuth": azimuth, "elevation": elevation, "doppler_velocity": velocity, "amplitude": power}


def packed_cloud(driver: Driver, columns: dict[str, np.ndarray]) -> bytes:
    """The PointCloud2 payload: each field at the driver's offset within ``point_step`` bytes (padding zero)."""
    dtype = np.dtype({"names": [f[0] for f in driver.fields], "formats": [_NP[f[1]] for f in driver.fields],
                      "offsets": [f[2] for f in driver.fields], "itemsize": driver.point_step})
    records = np.zeros(len(columns["x"]), dtype=dtype)
    for name, _, _ in driver.fields:
        records[name] = columns[name]
    return records.tobytes()


def as_driver_quantises(driver: Driver, xyz: np.ndarray, velocity: np.ndarray, rcs_dbsm: np.ndarray):
    """(columns as float32/int8 values, the folder's scan of them): what a reader of the driver's message must get."""
    from caal.model import RadarScan

    columns = driver_columns(driver, xyz, velocity, rcs_dbsm)
    types = {f[0]: _NP[f[1]] for f in driver.fields}
    columns = {k: v.astype(types.get(k, "<f4")).astype(np.float64) for k, v in columns.items()}
    if driver.name.startswith("ars548 PointCloud2"):
        kw = dict(velocity_mps=columns["v"], strength=columns["RCS"])
    elif driver.name.startswith("Multi-ARS548"):
        kw = dict(velocity_mps=columns["doppler"], strength=columns["intensity"])
    elif driver.name.startswith("smartmicro"):
        kw = dict(velocity_mps=columns["radial_speed"], strength=columns["power" if "2021" in driver.name else "rcs"])
    elif driver.name.startswith("Oculii"):
        lower = "lowercase" in driver.name
        kw = dict(velocity_mps=columns["doppler" if lower else "Doppler"], strength=columns["power" if lower else "Power"])
    elif driver.name.startswith("TI"):
        kw = dict(velocity_mps=columns["velocity"], strength=columns["intensity"])
    elif driver.name.startswith("ars548 DetectionList"):
        columns["RCS"] = np.clip(np.round(rcs_dbsm), -128, 127)
        kw = dict(velocity_mps=columns["v"], strength=columns["RCS"])
    else:
        kw = dict(velocity_mps=columns["doppler_velocity"], strength=columns["amplitude"])
    kw["strength_kind"] = driver.strength_kind
    if driver.spherical:
        spherical = np.column_stack([columns["r"], columns["azimuth"], columns["elevation"]]) if "r" in columns else \
            np.column_stack([columns["range"], columns["azimuth"], columns["elevation"]])
        return columns, RadarScan.from_spherical("0", 0, spherical, **kw)
    return columns, RadarScan.from_cartesian("0", 0, np.column_stack([columns["x"], columns["y"], columns["z"]]), **kw)


# --- writers ---------------------------------------------------------------------------------------------------
def _time(stamp_ns: int) -> dict:
    return {"sec": int(stamp_ns // 1_000_000_000), "nanosec": int(stamp_ns % 1_000_000_000)}


def _header_stamp(driver: Driver, stamp_ns: int) -> int:
    return {"now": stamp_ns, "zero": 0, "sensor": stamp_ns + SENSOR_CLOCK_OFFSET_NS}[driver.stamps]


def _plain(value):
    """numpy arrays as mcap_ros2 takes them: uint8 as bytes, others as lists (recursively)."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tobytes() if value.dtype == np.uint8 else value.tolist()
    return value


class _Ros2Mcap:
    """ROS 2 messages into a bare .mcap with the official mcap_ros2 writer (CDR serialised by it)."""

    def __init__(self, path: Path, extra_definitions: dict[str, str]):
        from mcap_ros2.writer import Writer
        from rosbags.typesys import Stores, get_typestore, get_types_from_msg

        self._file = open(path, "wb")
        self._writer = Writer(self._file)
        self._types = get_typestore(Stores.ROS2_HUMBLE)
        for name, text in extra_definitions.items():
            self._types.register(get_types_from_msg(text, name))
        self._schemas = {}

    def write(self, topic: str, msgtype: str, message: dict, log_time_ns: int) -> None:
        if msgtype not in self._schemas:  # the definition text only; the bytes are mcap_ros2's
            text, _ = self._types.generate_msgdef(msgtype, ros_version=2)
            self._schemas[msgtype] = self._writer.register_msgdef(msgtype, text)  # pkg/msg/Name, as rosbag2 names schemas
        self._writer.write_message(topic, self._schemas[msgtype], _plain(message), log_time=int(log_time_ns), publish_time=int(log_time_ns))

    def close(self) -> None:
        self._writer.finish()
        self._file.close()


class _Ros1Bag:
    """ROS 1 messages into a .bag with the rosbags writer (dicts turned into its message classes)."""

    def __init__(self, path: Path, extra_definitions: dict[str, str]):
        from rosbags.rosbag1 import Writer
        from rosbags.typesys import Stores, get_typestore, get_types_from_msg

        self._types = get_typestore(Stores.ROS1_NOETIC)
        for name, text in extra_definitions.items():
            self._types.register(get_types_from_msg(text, name))
        self._writer = Writer(path)
        self._writer.open()
        self._connections = {}

    def _build(self, msgtype: str, value):
        cls = self._types.types[msgtype]
        fields = self._types.fielddefs[msgtype][1]
        kwargs = {}
        for name, desc in fields:
            item = value[name] if name in value else None
            kwargs[name] = self._convert(desc, item)
        return cls(**kwargs)

    def _convert(self, desc, item):
        kind = desc[0]
        if kind == 2:  # a message
            return self._build(desc[1], item or {})
        if kind in (3, 4):  # array / sequence
            inner = desc[1][0]
            if inner[0] == 1:  # of base types
                return np.asarray(item, dtype={"uint8": np.uint8, "float32": np.float32}.get(inner[1][0] if isinstance(inner[1], tuple) else inner[1], np.float64))
            return [self._convert(inner, v) for v in item]
        return item

    def write(self, topic: str, msgtype: str, message: dict, log_time_ns: int) -> None:
        if topic not in self._connections:
            self._connections[topic] = self._writer.add_connection(topic, msgtype, typestore=self._types)
        if msgtype == "std_msgs/msg/Header" or "header" in message:
            message = {**message, "header": {"seq": 0, **message["header"]}}
        self._writer.write(self._connections[topic], int(log_time_ns), self._types.serialize_ros1(self._build(msgtype, message), msgtype))

    def close(self) -> None:
        self._writer.close()


def _definitions(driver: Driver) -> dict[str, str]:
    from caal.io.ros_messages import RADAR_MSGS_DEFINITIONS

    wanted = {}
    if driver.msgtype.startswith(("radar_msgs", "ars548_messages")):
        package = driver.msgtype.split("/")[0]
        wanted = {k: v for k, v in RADAR_MSGS_DEFINITIONS.items() if k.startswith(package)}
    if "points_type" in driver.extra:
        wanted[driver.extra["points_type"]] = TI_RADARSCAN_ROS1 if driver.ros == 1 else TI_RADARSCAN_ROS1.replace("Header header", "std_msgs/Header header")
    return wanted


def _radar_message(driver: Driver, header: dict, columns: dict[str, np.ndarray]) -> dict:
    count = len(next(iter(columns.values())))
    if driver.msgtype == "sensor_msgs/msg/PointCloud2":
        return {"header": header, "height": 1, "width": count,
                "fields": [{"name": n, "offset": o, "datatype": t, "count": 1} for n, t, o in driver.fields],
                "is_bigendian": False, "point_step": driver.point_step, "row_step": driver.point_step * count,
                "data": np.frombuffer(packed_cloud(driver, columns), np.uint8), "is_dense": True}
    if driver.msgtype == "sensor_msgs/msg/PointCloud":
        names = ("Doppler", "Range", "Power", "Alpha", "Beta")
        return {"header": header, "points": [{"x": float(a), "y": float(b), "z": float(c)} for a, b, c in zip(columns["x"], columns["y"], columns["z"])],
                "channels": [{"name": n, "values": columns[n].astype(np.float32)} for n in names]}
    if driver.msgtype == "radar_msgs/msg/RadarScan":
        return {"header": header, "returns": [{k: float(columns[k][i]) for k in ("range", "azimuth", "elevation", "doppler_velocity", "amplitude")}
                                              for i in range(count)]}
    empty = {"f_azimuthangle": 0.0, "f_azimuthanglestd": 0.0, "u_invalidflags": 0, "f_elevationangle": 0.0, "f_elevationanglestd": 0.0,
             "f_range": 0.0, "f_rangestd": 0.0, "f_rangerate": 0.0, "f_rangeratestd": 0.0, "s_rcs": 0, "u_measurementid": 0,
             "u_positivepredictivevalue": 0, "u_classification": 0, "u_multitargetprobabilitym": 0, "u_objectid": 0, "u_ambiguityflag": 0, "u_sortindex": 0}
    detections = [dict(empty, f_range=float(columns["r"][i]), f_azimuthangle=float(columns["azimuth"][i]), f_elevationangle=float(columns["elevation"][i]),
                       f_rangerate=float(columns["v"][i]), s_rcs=int(columns["RCS"][i]), u_measurementid=i) for i in range(count)]
    detections += [dict(empty) for _ in range(800 - count)]  # the fixed array: the unused slots are zeros
    message = {k: 0 for k in ("crc", "length", "sqc", "dataid", "timestamp_nanoseconds", "timestamp_seconds", "timestamp_syncstatus",
                              "eventdataqualifier", "extendedqualifier", "origin_invalidflags", "list_invalidflags", "aln_status")}
    message |= {k: 0.0 for k in ("origin_xpos", "origin_xstd", "origin_ypos", "origin_ystd", "origin_zpos", "origin_zstd", "origin_roll",
                                 "origin_rollstd", "origin_pitch", "origin_pitchstd", "origin_yaw", "origin_yawstd", "list_radveldomain_min",
                                 "list_radveldomain_max", "aln_azimuthcorrection", "aln_elevationcorrection")}
    return message | {"header": header, "list_detections": detections, "list_numofdetections": count}


def _ti_point(driver: Driver, stamp: int, columns: dict[str, np.ndarray], i: int) -> dict:
    """TI's RadarScan message of point ``i``: stamped now(), the cloud's float32 x, y, z and the point's velocity."""
    return {"header": {"stamp": _time(stamp), "frame_id": driver.frame_id}, "point_id": i, "x": float(columns["x"][i]),
            "y": float(columns["y"][i]), "z": float(columns["z"][i]), "range": 0.0, "velocity": float(columns["velocity"][i]),
            "doppler_bin": 0, "bearing": 0.0, "intensity": 0.0}


def write_driver_recording(folder: Path, driver: Driver, bag: Path, out_folder: Path, decoy_points_topic: str | None = None,
                           also: Driver | None = None, late_points: int = 0) -> None:
    """``folder`` (a recording: camera.yaml, images/, radar/) as ``driver`` publishes it into ``bag``, and as a folder
    of the values the driver quantises into ``out_folder`` (same images, same stamps).

    ``decoy_points_topic``: a second TI radar's RadarScan topic (other points, other velocities) beside the driver's;
    ``also``: the same scans published a second way too (the ARS548 driver's DetectionList beside its cloud);
    ``late_points``: TI's last RadarScans of each frame logged 2 ms after their cloud (the recorder's order across topics)."""
    camera = read_camera_info(folder / "camera.yaml")
    shutil.copytree(folder, out_folder, ignore=shutil.ignore_patterns("radar"))
    (out_folder / "radar").mkdir()
    writer = (_Ros1Bag if driver.ros == 1 else _Ros2Mcap)(bag, _definitions(driver) | (_definitions(also) if also else {}))
    events = [(int(p.stem), "image", p) for p in (folder / "images").iterdir()] + [(int(p.stem), "radar", p) for p in (folder / "radar").iterdir()]
    K = camera.camera_matrix.reshape(-1).tolist()
    info = {"height": camera.height_px, "width": camera.width_px, "distortion_model": camera.distortion_model,
            ("D" if driver.ros == 1 else "d"): camera.dist_coeffs.tolist(), ("K" if driver.ros == 1 else "k"): K,
            ("R" if driver.ros == 1 else "r"): np.eye(3).reshape(-1).tolist(),
            ("P" if driver.ros == 1 else "p"): np.hstack([camera.camera_matrix, np.zeros((3, 1))]).reshape(-1).tolist(),
            "binning_x": 0, "binning_y": 0, "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False}}
    try:
        for k, (stamp, kind, path) in enumerate(sorted(events)):
            if kind == "image":
                header = {"stamp": _time(stamp), "frame_id": CAMERA_FRAME}
                if k == 0:
                    writer.write(CAMERA_INFO_TOPIC, "sensor_msgs/msg/CameraInfo", info | {"header": header}, stamp)
                writer.write(IMAGE_TOPIC, "sensor_msgs/msg/CompressedImage", {"header": header, "format": "jpeg",
                                                                              "data": np.frombuffer(path.read_bytes(), np.uint8)}, stamp)
                continue
            scan = read_radar_csv(path)
            columns, published = as_driver_quantises(driver, scan.xyz_radar_m, scan.velocity_or_zero(), scan.rcs_like_dbsm())
            (out_folder / "radar" / path.name).write_text(radar_csv_text(published, cartesian=not driver.spherical))
            header = {"stamp": _time(_header_stamp(driver, stamp)), "frame_id": driver.frame_id}
            if "points_topic" in driver.extra:  # TI: one RadarScan per point, stamped now(), just before the cloud
                for i in range(len(columns["x"])):
                    point = _ti_point(driver, stamp, columns, i)
                    if i < len(columns["x"]) - late_points:
                        writer.write(driver.extra["points_topic"], driver.extra["points_type"], point, stamp - 1)
                    if decoy_points_topic:
                        decoy = dict(point, x=point["x"] + 0.5, velocity=-7.0)
                        writer.write(decoy_points_topic, driver.extra["points_type"], decoy, stamp - 1)
            writer.write(driver.topic, driver.msgtype, _radar_message(driver, header, columns), stamp)
            for i in range(max(0, len(columns["x"]) - late_points), len(columns["x"])) if late_points else ():
                writer.write(driver.extra["points_topic"], driver.extra["points_type"], _ti_point(driver, stamp, columns, i), stamp + 2_000_000)
            if also is not None:
                also_columns, _ = as_driver_quantises(also, scan.xyz_radar_m, scan.velocity_or_zero(), scan.rcs_like_dbsm())
                writer.write(also.topic, also.msgtype, _radar_message(also, header, also_columns), stamp)
    finally:
        writer.close()
    (out_folder / "camera.yaml").write_text(camera_info_text(camera))
