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


def radar_field_names(msg, msgtype: str) -> list[str]:
    """The per-point fields a radar message holds (PointCloud2 fields, or the members of its returns)."""
    if msgtype == CLOUD_TYPE:
        return [str(f.name) for f in msg.fields]
    returns = _returns(msg)
    if returns is None:
        raise CaalError(f"{msgtype} holds no list of radar returns")
    if not returns:
        return []
    return [m for m in returns[0].__dataclass_fields__ if m != "__msgtype__" and np.isscalar(getattr(returns[0], m))]


def radar_columns(msg, msgtype: str, names: list[str]) -> dict[str, np.ndarray]:
    """``{field: (N,) float64}`` of the named per-point fields of a radar message.

    PointCloud2 is decoded from its fields without per-point Python; other message types (custom ones
    registered from ``.msg`` text) are read from their first list of returns, point by point (slower).
    """
    if msgtype == CLOUD_TYPE:
        fields = [PointField(str(f.name), int(f.offset), int(f.datatype), int(f.count)) for f in msg.fields]
        return decode_fields(fields, msg.data, int(msg.width), int(msg.height), int(msg.point_step), int(msg.row_step), bool(msg.is_bigendian), names)
    returns = _returns(msg) or []
    return {m: np.fromiter((getattr(item, m) for item in returns), dtype=np.float64, count=len(returns)) for m in names}


def scan_from_message(msg, msgtype: str, layout: RadarLayout, where: str):
    """A :class:`RadarScan` from a radar message with ``layout``; its frame id is the header stamp.

    Raises
    ------
    CaalError
        When the message's layout or payload is inconsistent (the bag reader skips and reports it).
    """
    stamp = header_stamp_ns(msg)
    try:
        columns = radar_columns(msg, msgtype, layout.fields_used())
    except CloudError as exc:
        raise CaalError(f"cannot be decoded ({exc})", where) from exc
    return layout.scan(columns, str(stamp), stamp, where)
