"""Deserialized ROS messages -> caal's types: header stamps, images, camera models, radar scans.

Messages come from the ``rosbags`` library for ROS 1 and ROS 2 alike; field names differ where the two
differ (``CameraInfo``: ROS 1 ``D K R P``, ROS 2 ``d k r p``).
"""

from __future__ import annotations

import numpy as np

from caal.errors import CaalError
from caal.io.camera_info import camera_model
from caal.io.pointcloud2 import CloudError, PointField, decode_fields
from caal.io.radar_layouts import RadarLayout
from caal.model import CameraImage, CameraModel, RawPixels

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
CLOUD_TYPE = "sensor_msgs/msg/PointCloud2"
#: ROS 1's older cloud: geometry_msgs/Point32[] points and ChannelFloat32[] channels (one value per point each)
POINTS_TYPE = "sensor_msgs/msg/PointCloud"
RADAR_SCAN_TYPE = "radar_msgs/msg/RadarScan"
ARS548_DETECTIONS_TYPE = "ars548_messages/msg/DetectionList"
RADAR_TYPES = (CLOUD_TYPE, POINTS_TYPE, RADAR_SCAN_TYPE, ARS548_DETECTIONS_TYPE)
CAMERA_INFO_TYPE = "sensor_msgs/msg/CameraInfo"

_TI_POINT = "uint16 point_id\nfloat32 x\nfloat32 y\nfloat32 z\nfloat32 range\nfloat32 velocity\nuint16 doppler_bin\nfloat32 bearing\nfloat32 intensity\n"
#: drivers' message types, registered so bags without embedded definitions can be read:
#: ros-perception/radar_msgs (msg/RadarReturn.msg, RadarScan.msg); robotics-upo/ars548_ros
#: (ars548_messages/msg/Detection.msg, DetectionList.msg); TI's ROS 2 driver (ti_mmwave_rospkg_msgs/msg/RadarScan.msg)
RADAR_MSGS_DEFINITIONS = {
    "radar_msgs/msg/RadarReturn": "float32 range\nfloat32 azimuth\nfloat32 elevation\nfloat32 doppler_velocity\nfloat32 amplitude\n",
    "radar_msgs/msg/RadarScan": "std_msgs/Header header\nradar_msgs/RadarReturn[] returns\n",
    "ars548_messages/msg/Detection": (
        "float32 f_azimuthangle\nfloat32 f_azimuthanglestd\nuint8 u_invalidflags\nfloat32 f_elevationangle\nfloat32 f_elevationanglestd\n"
        "float32 f_range\nfloat32 f_rangestd\nfloat32 f_rangerate\nfloat32 f_rangeratestd\nint8 s_rcs\nuint16 u_measurementid\n"
        "uint8 u_positivepredictivevalue\nuint8 u_classification\nuint8 u_multitargetprobabilitym\nuint16 u_objectid\n"
        "uint8 u_ambiguityflag\nuint16 u_sortindex\n"),
    "ars548_messages/msg/DetectionList": (
        "std_msgs/Header header\nuint64 crc\nuint32 length\nuint32 sqc\nuint32 dataid\nuint32 timestamp_nanoseconds\n"
        "uint32 timestamp_seconds\nuint8 timestamp_syncstatus\nuint32 eventdataqualifier\nuint8 extendedqualifier\n"
        "uint16 origin_invalidflags\nfloat32 origin_xpos\nfloat32 origin_xstd\nfloat32 origin_ypos\nfloat32 origin_ystd\n"
        "float32 origin_zpos\nfloat32 origin_zstd\nfloat32 origin_roll\nfloat32 origin_rollstd\nfloat32 origin_pitch\n"
        "float32 origin_pitchstd\nfloat32 origin_yaw\nfloat32 origin_yawstd\nuint8 list_invalidflags\n"
        "ars548_messages/Detection[800] list_detections\nfloat32 list_radveldomain_min\nfloat32 list_radveldomain_max\n"
        "uint32 list_numofdetections\nfloat32 aln_azimuthcorrection\nfloat32 aln_elevationcorrection\nuint8 aln_status\n"),
    "ti_mmwave_rospkg_msgs/msg/RadarScan": "std_msgs/Header header\n" + _TI_POINT,
}


def is_ti_point_type(msgtype: str) -> bool:
    """Whether ``msgtype`` is one of the TI drivers' per-point ``RadarScan`` messages (ti_mmwave_rospkg and its ports)."""
    package, _, name = msgtype.partition("/msg/")
    return name == "RadarScan" and package.startswith("ti_mmwave")


def _field(msg, *names):
    for name in names:
        if hasattr(msg, name):
            return getattr(msg, name)
    raise AttributeError(f"message has none of the fields {', '.join(names)}")


def header_stamp_ns(msg) -> int:
    """The message header's stamp in integer nanoseconds."""
    stamp = msg.header.stamp
    return int(_field(stamp, "sec", "secs")) * 1_000_000_000 + int(_field(stamp, "nanosec", "nsecs"))


def image_from_message(msg, msgtype: str, where: str, stamp: int | None = None) -> CameraImage:
    """A lazily decoded :class:`CameraImage` from an ``Image`` or ``CompressedImage`` message; its frame id is
    ``stamp`` (default: the header stamp)."""
    stamp = header_stamp_ns(msg) if stamp is None else int(stamp)
    if msgtype.endswith("CompressedImage"):
        return CameraImage(str(stamp), stamp, encoded=np.asarray(msg.data, dtype=np.uint8).tobytes(), source=where)
    raw = RawPixels(str(msg.encoding), int(msg.height), int(msg.width), int(msg.step), np.asarray(msg.data, dtype=np.uint8), bool(msg.is_bigendian))
    return CameraImage(str(stamp), stamp, raw=raw, source=where)


def camera_from_message(msg, where: str) -> CameraModel:
    """A validated :class:`CameraModel` from a ``CameraInfo`` message (ROS 1 or ROS 2 field names).

    caal works on the raw images: it takes K and the distortion (D) and ignores R and P, which describe
    the rectified image. Binned or cropped (ROI) images are refused: their K is not the full image's.
    """
    binning = (int(getattr(msg, "binning_x", 0) or 0), int(getattr(msg, "binning_y", 0) or 0))
    roi = getattr(msg, "roi", None)
    if max(binning) > 1 or (roi is not None and int(roi.width) and int(roi.height) and (int(roi.width), int(roi.height)) != (int(msg.width), int(msg.height))):
        raise CaalError(f"the CameraInfo describes binned or cropped images (binning {binning[0]}x{binning[1]}, roi {getattr(roi, 'width', 0)}x{getattr(roi, 'height', 0)}); "
                        "give the full-resolution intrinsics with --camera camera.yaml", where)
    model = str(msg.distortion_model or "plumb_bob")
    model = {"fisheye": "equidistant"}.get(model, model)
    return camera_model(
        np.asarray(_field(msg, "k", "K"), dtype=float), model, np.asarray(_field(msg, "d", "D"), dtype=float),
        int(msg.width), int(msg.height), str(msg.header.frame_id or "camera"), where,
    )


def _returns(msg):
    """The message's first list of structures with numeric members (its radar returns), or None."""
    for name in getattr(msg, "__dataclass_fields__", {}):
        value = getattr(msg, name)
        if isinstance(value, list) and (not value or hasattr(value[0], "__dataclass_fields__")):
            return value
    return None


def _channel_names(msg) -> list[str]:
    """A PointCloud's channel names; an unnamed (or repeated) one is ``channel<i>``."""
    names = []
    for i, channel in enumerate(msg.channels):
        name = str(channel.name).strip()
        names.append(name if name and name not in names and name not in ("x", "y", "z") else f"channel{i}")
    return names


def radar_field_names(msg, msgtype: str) -> list[str]:
    """The per-point fields a radar message holds (PointCloud2 fields; PointCloud x y z and its channels by name,
    ``channel<i>`` for an unnamed one; or the members of its returns); [] for a message without points."""
    if msgtype == CLOUD_TYPE:
        return [str(f.name) for f in msg.fields]
    if msgtype == POINTS_TYPE:  # an unnamed channel is channel<i>; a named one is also readable so (--radar-fields)
        return ["x", "y", "z"] + _channel_names(msg) if len(msg.points) else []
    returns = _returns(msg)
    if returns is None:
        raise CaalError(f"{msgtype} holds no list of radar returns")
    if not returns:
        return []
    return [m for m in returns[0].__dataclass_fields__ if m != "__msgtype__" and np.isscalar(getattr(returns[0], m))]


def _point_columns(msg, names: list[str]) -> dict[str, np.ndarray]:
    """A PointCloud's columns: x, y, z of its points, the channels by name or ``channel<i>``."""
    points = msg.points
    xyz = np.array([(p.x, p.y, p.z) for p in points], dtype=np.float64).reshape(-1, 3)
    channels = {}
    for i, (name, channel) in enumerate(zip(_channel_names(msg), msg.channels)):
        values = np.asarray(channel.values, dtype=np.float64).reshape(-1)
        channels[name] = channels[f"channel{i}"] = values
    columns = {}
    for name in names:
        if name in ("x", "y", "z"):
            columns[name] = xyz[:, "xyz".index(name)]
            continue
        if name not in channels:
            raise CloudError(f"no channel {name!r} (channels: {', '.join(_channel_names(msg)) or 'none'})")
        if len(channels[name]) != len(points):
            raise CloudError(f"channel {name!r} holds {len(channels[name])} values for {len(points)} points")
        columns[name] = channels[name]
    return columns


def radar_columns(msg, msgtype: str, names: list[str], count: str | None = None) -> dict[str, np.ndarray]:
    """``{field: (N,) float64}`` of the named per-point fields of a radar message.

    PointCloud2 is decoded from its fields without per-point Python; a PointCloud from its points and
    channels; other message types (drivers' lists of detections, custom ones registered from ``.msg``
    text) from their first list of returns, point by point (slower), only the first ``msg.<count>``
    entries of it when ``count`` names the member that says how many are filled.
    """
    if msgtype == CLOUD_TYPE:
        fields = [PointField(str(f.name), int(f.offset), int(f.datatype), int(f.count)) for f in msg.fields]
        return decode_fields(fields, msg.data, int(msg.width), int(msg.height), int(msg.point_step), int(msg.row_step), bool(msg.is_bigendian), names)
    if msgtype == POINTS_TYPE:
        return _point_columns(msg, names)
    returns = _returns(msg) or []
    if count is None and msgtype == ARS548_DETECTIONS_TYPE:  # a --radar-fields mapping of it: the filled entries too
        count = "list_numofdetections"
    if count is not None:
        if not hasattr(msg, count):
            raise CloudError(f"the message has no member {count!r} saying how many entries are filled")
        filled = int(getattr(msg, count))
        if not 0 <= filled <= len(returns):
            raise CloudError(f"{count} is {filled}, but the message holds {len(returns)} entries")
        returns = returns[:filled]
    return {m: np.fromiter((getattr(item, m) for item in returns), dtype=np.float64, count=len(returns)) for m in names}


def scan_from_message(msg, msgtype: str, layout: RadarLayout, where: str, stamp: int | None = None):
    """A :class:`RadarScan` from a radar message with ``layout``; its frame id is ``stamp`` (default: the header stamp).

    Raises
    ------
    CaalError
        When the message's layout or payload is inconsistent (the bag reader skips and reports it).
    """
    stamp = header_stamp_ns(msg) if stamp is None else int(stamp)
    try:
        columns = radar_columns(msg, msgtype, layout.fields_used(), layout.count)
    except CloudError as exc:
        raise CaalError(f"cannot be decoded ({exc})", where) from exc
    return layout.scan(columns, str(stamp), stamp, where)


def _row_keys(xyz: np.ndarray) -> np.ndarray:
    """(N,) one opaque key per row of (N, 3) float32 coordinates (their bytes, -0 as 0), sortable."""
    rows = np.ascontiguousarray(np.asarray(xyz, dtype=np.float32).reshape(-1, 3) + np.float32(0.0))
    return rows.view(np.dtype((np.void, 12))).reshape(-1)


def _ranked(keys: np.ndarray) -> np.ndarray:
    """(N,) how many earlier rows have the same key (0 for the first of each), so repeats pair in order."""
    order = np.argsort(keys, kind="stable")
    sorted_keys = keys[order]
    starts = np.r_[0, np.flatnonzero(sorted_keys[1:] != sorted_keys[:-1]) + 1]
    run_start = np.repeat(starts, np.diff(np.r_[starts, len(keys)]))
    rank = np.empty(len(keys), np.int64)
    rank[order] = np.arange(len(keys)) - run_start
    return rank


def _current_frame(points: list) -> list:
    """The RadarScan messages of the last frame among ``points``: from the last point_id reset on (messages of a frame
    whose cloud is missing come before it), each point once (TI's ROS 2 driver publishes some twice in a row)."""
    ids = np.array([int(getattr(p, "point_id", 0)) for p in points], dtype=np.int64)
    resets = np.flatnonzero(ids[1:] < ids[:-1]) + 1
    start = int(resets[-1]) if len(resets) else 0
    kept = [points[start]]
    for previous, point in zip(points[start:], points[start + 1:]):
        if not (point.point_id == previous.point_id and (point.x, point.y, point.z, point.velocity) == (previous.x, previous.y, previous.z, previous.velocity)):
            kept.append(point)
    return kept


def ti_velocities(xyz_radar_m: np.ndarray, points: list) -> tuple[np.ndarray, int]:
    """The radial velocity (N,) of each point of a TI cloud (N, 3) from TI's per-point ``RadarScan`` messages.

    TI's drivers publish one RadarScan (point_id, x, y, z, velocity, ...) per detected point just before the
    cloud, with the same float32 coordinates and in the cloud's order. A cloud point takes the message with
    its exact x, y, z; points sharing a position (two Doppler bins in one cell) pair with those messages in
    order. Only the last frame's messages are used. A point without a message gets 0.

    Returns
    -------
    velocity : (N,) m/s
    unmatched : how many points had no message
    """
    velocity = np.zeros(len(xyz_radar_m))
    if not points or not len(xyz_radar_m):
        return velocity, len(xyz_radar_m)
    points = _current_frame(points)
    published = np.array([(p.x, p.y, p.z) for p in points], dtype=np.float32)
    speeds = np.array([p.velocity for p in points], dtype=np.float64)
    published_keys, wanted_keys = _row_keys(published), _row_keys(xyz_radar_m)
    # one composite key per (position, occurrence): the k-th cloud point at a position takes the k-th message there
    published_rank, wanted_rank = _ranked(published_keys), _ranked(wanted_keys)
    table = {(key.tobytes(), int(rank)): k for k, (key, rank) in enumerate(zip(published_keys, published_rank))}
    index = np.array([table.get((key.tobytes(), int(rank)), -1) for key, rank in zip(wanted_keys, wanted_rank)], dtype=np.int64)
    found = index >= 0
    velocity[found] = speeds[index[found]]
    return velocity, int((~found).sum())
