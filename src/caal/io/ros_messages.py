"""Deserialized ROS messages -> caal's types: header stamps, images, camera models, radar scans.

Messages come from the ``rosbags`` library for ROS 1 and ROS 2 alike; field names differ where the two
differ (``CameraInfo``: ROS 1 ``D K R P``, ROS 2 ``d k r p``).
"""

from __future__ import annotations

import numpy as np

from caal.errors import CaalError
from caal.io.camera_info import camera_model
from caal.io.pointcloud2 import PointField, decode_fields
from caal.io.radar_layouts import RadarLayout
from caal.model import CameraImage, CameraModel, RawPixels

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
CLOUD_TYPE = "sensor_msgs/msg/PointCloud2"
RADAR_SCAN_TYPE = "radar_msgs/msg/RadarScan"
RADAR_TYPES = (CLOUD_TYPE, RADAR_SCAN_TYPE)
CAMERA_INFO_TYPE = "sensor_msgs/msg/CameraInfo"

#: radar_msgs (ros-perception), registered so bags without embedded definitions can be read
RADAR_MSGS_DEFINITIONS = {
    "radar_msgs/msg/RadarReturn": "float32 range\nfloat32 azimuth\nfloat32 elevation\nfloat32 doppler_velocity\nfloat32 amplitude\n",
    "radar_msgs/msg/RadarScan": "std_msgs/Header header\nradar_msgs/RadarReturn[] returns\n",
}


def _field(msg, *names):
    for name in names:
        if hasattr(msg, name):
            return getattr(msg, name)
    raise AttributeError(f"message has none of the fields {', '.join(names)}")


def header_stamp_ns(msg) -> int:
    """The message header's stamp in integer nanoseconds."""
    stamp = msg.header.stamp
    return int(_field(stamp, "sec", "secs")) * 1_000_000_000 + int(_field(stamp, "nanosec", "nsecs"))


def image_from_message(msg, msgtype: str, where: str) -> CameraImage:
    """A lazily decoded :class:`CameraImage` from an ``Image`` or ``CompressedImage`` message."""
    stamp = header_stamp_ns(msg)
    if msgtype.endswith("CompressedImage"):
        return CameraImage(str(stamp), stamp, encoded=np.asarray(msg.data, dtype=np.uint8).tobytes(), source=where)
    raw = RawPixels(str(msg.encoding), int(msg.height), int(msg.width), int(msg.step), np.asarray(msg.data, dtype=np.uint8), bool(msg.is_bigendian))
    return CameraImage(str(stamp), stamp, raw=raw, source=where)


def camera_from_message(msg, where: str) -> CameraModel:
    """A validated :class:`CameraModel` from a ``CameraInfo`` message (ROS 1 or ROS 2 field names)."""
    model = str(msg.distortion_model or "plumb_bob")
    model = {"fisheye": "equidistant"}.get(model, model)
    return camera_model(
        np.asarray(_field(msg, "k", "K"), dtype=float), model, np.asarray(_field(msg, "d", "D"), dtype=float),
        int(msg.width), int(msg.height), str(msg.header.frame_id or "camera"), where,
    )


def radar_columns(msg, msgtype: str) -> dict[str, np.ndarray]:
    """``{field: (N,) float64}`` of a radar message: a PointCloud2's fields, or the members of a list of returns.

    Other message types (custom ones registered from ``.msg`` text) are read from their first list of
    structures with numeric members; that path is per point in Python and slower than PointCloud2.
    """
    if msgtype == CLOUD_TYPE:
        fields = [PointField(str(f.name), int(f.offset), int(f.datatype), int(f.count)) for f in msg.fields]
        return decode_fields(fields, msg.data, int(msg.width), int(msg.height), int(msg.point_step), int(msg.row_step), bool(msg.is_bigendian))
    for name in getattr(msg, "__dataclass_fields__", {}):
        value = getattr(msg, name)
        if isinstance(value, list) and value and hasattr(value[0], "__dataclass_fields__"):
            members = [m for m in value[0].__dataclass_fields__ if m != "__msgtype__" and np.isscalar(getattr(value[0], m))]
            return {m: np.fromiter((getattr(item, m) for item in value), dtype=np.float64, count=len(value)) for m in members}
        if isinstance(value, list) and not value:
            return {}
    raise CaalError(f"{msgtype} holds no list of radar returns")


def scan_from_message(msg, msgtype: str, layout: RadarLayout, where: str):
    """A :class:`RadarScan` from a radar message with ``layout``; its frame id is the header stamp."""
    stamp = header_stamp_ns(msg)
    columns = radar_columns(msg, msgtype)
    if not columns:  # an empty list of returns
        columns = {name: np.zeros(0) for name in layout.fields_used()}
    return layout.scan(columns, str(stamp), stamp, where)
