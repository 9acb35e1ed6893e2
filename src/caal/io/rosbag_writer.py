"""Write caal's types as ROS messages into a new bag (simulators, tests, converting recordings).

Storage by the path: ``*.bag`` ROS 1, ``*.db3`` / ``*.mcap`` a bare ROS 2 file (sqlite3 / mcap), anything
else a ROS 2 bag folder (``storage`` "sqlite3" or "mcap"). The bag is written under a temporary name
beside ``path`` and renamed when :meth:`BagWriter.close` succeeds, so an interrupted run leaves no bag.
Radar scans are written as ``sensor_msgs/PointCloud2`` in a driver layout (``ars548``, ``smartmicro``,
``oculii``, ``ti-mmwave``), or as ``radar_msgs/RadarScan`` (``radar-msgs``).
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import numpy as np

from caal.errors import CaalError
from caal.io.pointcloud2 import DATATYPE_OF, decode_fields, encode_fields
from caal.io.radar_layouts import PRESETS
from caal.io.ros_messages import RADAR_MSGS_DEFINITIONS
from caal.model import CameraModel, RadarScan

F32, I8 = DATATYPE_OF["f4"], DATATYPE_OF["i1"]
#: the smartmicro simulation's constant noise floor, dB
_NOISE_FLOOR_DB = 20.0


def _power_db(scan: RadarScan) -> np.ndarray:
    """Received power as the radar equation gives it from RCS: RCS - 40 log10(r) (dB, up to a constant)."""
    return scan.rcs_like_dbsm() - 40.0 * np.log10(np.maximum(scan.spherical[:, 0], 1e-3))


def preset_columns(scan: RadarScan, preset: str) -> tuple[dict[str, np.ndarray], dict[str, int]]:
    """The point fields a driver of ``preset`` would publish for ``scan``: (columns, PointField datatypes)."""
    x, y, z = scan.xyz_radar_m.T
    r, az, el = scan.spherical.T
    v = scan.velocity_or_zero()
    rcs = scan.rcs_like_dbsm()
    if preset == "ars548":
        columns = {"x": x, "y": y, "z": z, "v": v, "r": r, "RCS": np.clip(np.round(rcs), -128, 127), "azimuth": az, "elevation": el}
        return columns, {name: (I8 if name == "RCS" else F32) for name in columns}
    if preset == "smartmicro":
        power = _power_db(scan)
        columns = {"x": x, "y": y, "z": z, "radial_speed": v, "power": power, "rcs": rcs, "noise": np.full_like(r, _NOISE_FLOOR_DB),
                   "snr": power - _NOISE_FLOOR_DB, "azimuth_angle": az, "elevation_angle": el, "range": r}
    elif preset == "oculii":  # as the EAGLE driver publishes it: x forward, y left, z up; Alpha/Beta degrees in the native frame
        columns = {"x": x, "y": y, "z": z, "Doppler": v, "Range": r, "Power": _power_db(scan),
                   "Alpha": np.degrees(-np.arctan2(y, x)), "Beta": np.degrees(-np.arctan2(z, x))}
    elif preset == "ti-mmwave":  # PointXYZI; intensity in dB (a received power)
        columns = {"x": x, "y": y, "z": z, "intensity": _power_db(scan)}
    else:
        raise CaalError(f"no PointCloud2 layout for radar preset {preset!r} (known: {', '.join(p for p in PRESETS if p != 'radar-msgs')})")
    return columns, {name: F32 for name in columns}


def as_published(scan: RadarScan, preset: str) -> RadarScan:
    """``scan`` as a reader gets it back from a ``preset`` message: values rounded to the fields' types.

    Simulators write the same scan into a folder and a bag with this, so both read back identically.
    """
    if preset == "radar-msgs":
        columns = {"range": scan.spherical[:, 0], "azimuth": scan.spherical[:, 1], "elevation": scan.spherical[:, 2],
                   "doppler_velocity": scan.velocity_or_zero(), "amplitude": _power_db(scan)}
        columns = {k: v.astype(np.float32).astype(np.float64) for k, v in columns.items()}
    else:
        columns, datatypes = preset_columns(scan, preset)
        fields, data, step = encode_fields(columns, datatypes)
        columns = decode_fields(fields, data, scan.num_points, 1, step, step * scan.num_points)
    return PRESETS[preset].bound(columns).scan(columns, scan.frame_id, scan.stamp_ns, scan.source)


class BagWriter:
    """A new bag at ``path``; write messages with :meth:`image`, :meth:`camera_info`, :meth:`scan`, then :meth:`close`."""

    def __init__(self, path: str | Path, storage: str = "sqlite3"):
        from rosbags.typesys import Stores, get_typestore, get_types_from_msg

        self.path = Path(path)
        if self.path.exists():
            raise CaalError("exists already; choose another bag path", self.path)
        suffix = self.path.suffix
        self.ros1 = suffix == ".bag"
        self.storage = {".db3": "sqlite3", ".mcap": "mcap"}.get(suffix, storage)
        self.bare = suffix in (".db3", ".mcap")
        self.typestore = get_typestore(Stores.ROS1_NOETIC if self.ros1 else Stores.ROS2_HUMBLE)
        types = {}
        for name, text in RADAR_MSGS_DEFINITIONS.items():
            types.update(get_types_from_msg(text, name))
        if "tf2_msgs/msg/TFMessage" not in self.typestore.types:  # ROS 1's store lacks it
            types.update(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
        self.typestore.register(types)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = Path(tempfile.mkdtemp(prefix=f".{self.path.name}.", dir=self.path.parent))
        self._connections: dict[str, object] = {}
        self._seq = 0
        if self.ros1:
            from rosbags.rosbag1 import Writer

            self._writer = Writer(self._tmp / "bag.bag")
        else:
            from rosbags.rosbag2 import StoragePlugin, Writer

            plugin = StoragePlugin.MCAP if self.storage == "mcap" else StoragePlugin.SQLITE3
            self._writer = Writer(self._tmp / "bag", version=9, storage_plugin=plugin)
        self._writer.open()

    def __enter__(self):
        return self

    def __exit__(self, kind, value, _traceback):
        self.close(success=kind is None)

    def _types(self):
        return self.typestore.types

    def _header(self, stamp_ns: int, frame_id: str):
        types = self._types()
        stamp = types["builtin_interfaces/msg/Time"](sec=int(stamp_ns // 1_000_000_000), nanosec=int(stamp_ns % 1_000_000_000))
        if self.ros1:
            self._seq += 1
            return types["std_msgs/msg/Header"](seq=self._seq, stamp=stamp, frame_id=frame_id)
        return types["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)

    def _write(self, topic: str, msgtype: str, message, log_time_ns: int) -> None:
        if topic not in self._connections:
            self._connections[topic] = self._writer.add_connection(topic, msgtype, typestore=self.typestore)
        data = self.typestore.serialize_ros1(message, msgtype) if self.ros1 else self.typestore.serialize_cdr(message, msgtype)
        self._writer.write(self._connections[topic], int(log_time_ns), data)

    def write_raw(self, topic: str, msgtype: str, data: bytes, log_time_ns: int) -> None:
        """A message's serialised bytes as they are (tests write corrupt messages with it)."""
        if topic not in self._connections:
            self._connections[topic] = self._writer.add_connection(topic, msgtype, typestore=self.typestore)
        self._writer.write(self._connections[topic], int(log_time_ns), data)

    def image(self, topic: str, stamp_ns: int, jpeg: bytes | None = None, bgr: np.ndarray | None = None, frame_id: str = "camera", log_time_ns: int | None = None) -> None:
        """A ``CompressedImage`` (``jpeg`` bytes) or an ``Image`` (``bgr`` (H, W, 3) uint8, encoding bgr8)."""
        types = self._types()
        header = self._header(stamp_ns, frame_id)
        if jpeg is not None:
            message, msgtype = types["sensor_msgs/msg/CompressedImage"](header=header, format="jpeg", data=np.frombuffer(jpeg, np.uint8)), "sensor_msgs/msg/CompressedImage"
        else:
            height, width = bgr.shape[:2]
            message = types["sensor_msgs/msg/Image"](header=header, height=height, width=width, encoding="bgr8", is_bigendian=0, step=3 * width,
                                                      data=np.ascontiguousarray(bgr).reshape(-1))
            msgtype = "sensor_msgs/msg/Image"
        self._write(topic, msgtype, message, stamp_ns if log_time_ns is None else log_time_ns)

    def camera_info(self, topic: str, stamp_ns: int, camera: CameraModel, frame_id: str = "camera", log_time_ns: int | None = None) -> None:
        """A ``CameraInfo`` (ROS 1 ``D K R P`` or ROS 2 ``d k r p``)."""
        types = self._types()
        K = camera.camera_matrix.reshape(-1).astype(np.float64)
        P = np.hstack([camera.camera_matrix, np.zeros((3, 1))]).reshape(-1)
        names = ("D", "K", "R", "P") if self.ros1 else ("d", "k", "r", "p")
        values = dict(zip(names, (camera.dist_coeffs.astype(np.float64), K, np.eye(3).reshape(-1), P)))
        roi = types["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        message = types["sensor_msgs/msg/CameraInfo"](header=self._header(stamp_ns, frame_id), height=camera.height_px, width=camera.width_px,
                                                       distortion_model=camera.distortion_model, binning_x=0, binning_y=0, roi=roi, **values)
        self._write(topic, "sensor_msgs/msg/CameraInfo", message, stamp_ns if log_time_ns is None else log_time_ns)

    def scan(self, topic: str, scan: RadarScan, preset: str, frame_id: str = "radar", log_time_ns: int | None = None) -> None:
        """A radar scan in the message a ``preset`` driver publishes (``scan.stamp_ns`` is the header stamp)."""
        types = self._types()
        header = self._header(scan.stamp_ns, frame_id)
        if preset == "radar-msgs":
            Return = types["radar_msgs/msg/RadarReturn"]
            returns = [Return(range=float(r), azimuth=float(a), elevation=float(e), doppler_velocity=float(v), amplitude=float(s))
                       for (r, a, e), v, s in zip(scan.spherical, scan.velocity_or_zero(), _power_db(scan))]
            message, msgtype = types["radar_msgs/msg/RadarScan"](header=header, returns=returns), "radar_msgs/msg/RadarScan"
        else:
            columns, datatypes = preset_columns(scan, preset)
            fields, data, step = encode_fields(columns, datatypes)
            Field = types["sensor_msgs/msg/PointField"]
            message = types["sensor_msgs/msg/PointCloud2"](
                header=header, height=1, width=scan.num_points,
                fields=[Field(name=f.name, offset=f.offset, datatype=f.datatype, count=f.count) for f in fields],
                is_bigendian=False, point_step=step, row_step=step * scan.num_points, data=np.frombuffer(data, np.uint8), is_dense=True,
            )
            msgtype = "sensor_msgs/msg/PointCloud2"
        self._write(topic, msgtype, message, scan.stamp_ns if log_time_ns is None else log_time_ns)

    def _pose_parts(self, T: np.ndarray):
        from scipy.spatial.transform import Rotation

        types = self._types()
        x, y, z, w = Rotation.from_matrix(T[:3, :3]).as_quat()
        return types["geometry_msgs/msg/Vector3"], types["geometry_msgs/msg/Quaternion"](x=float(x), y=float(y), z=float(z), w=float(w))

    def odometry(self, topic: str, stamp_ns: int, T_world_base: np.ndarray, velocity_base_mps, yaw_rate_rad_s: float,
                 frame_id: str = "odom", child_frame_id: str = "base_link") -> None:
        """A ``nav_msgs/Odometry``: the pose of ``child_frame_id`` in ``frame_id`` and its twist (in the child frame)."""
        types = self._types()
        Vector3, quaternion = self._pose_parts(T_world_base)
        position = types["geometry_msgs/msg/Point"](x=float(T_world_base[0, 3]), y=float(T_world_base[1, 3]), z=float(T_world_base[2, 3]))
        pose = types["geometry_msgs/msg/PoseWithCovariance"](pose=types["geometry_msgs/msg/Pose"](position=position, orientation=quaternion),
                                                             covariance=np.zeros(36))
        v = [float(c) for c in velocity_base_mps]
        twist = types["geometry_msgs/msg/TwistWithCovariance"](
            twist=types["geometry_msgs/msg/Twist"](linear=Vector3(x=v[0], y=v[1], z=v[2]), angular=Vector3(x=0.0, y=0.0, z=float(yaw_rate_rad_s))),
            covariance=np.zeros(36))
        message = types["nav_msgs/msg/Odometry"](header=self._header(stamp_ns, frame_id), child_frame_id=child_frame_id, pose=pose, twist=twist)
        self._write(topic, "nav_msgs/msg/Odometry", message, stamp_ns)

    def imu(self, topic: str, stamp_ns: int, angular_velocity_rad_s, linear_acceleration_mps2, frame_id: str = "imu") -> None:
        """A ``sensor_msgs/Imu``: angular velocity and linear acceleration in ``frame_id`` (no orientation: its
        covariance's first element -1, as the message's convention says)."""
        types = self._types()
        Vector3 = types["geometry_msgs/msg/Vector3"]
        w, a = ([float(c) for c in v] for v in (angular_velocity_rad_s, linear_acceleration_mps2))
        covariance = np.zeros(9)
        message = types["sensor_msgs/msg/Imu"](
            header=self._header(stamp_ns, frame_id), orientation=types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
            orientation_covariance=np.array([-1.0, *np.zeros(8)]), angular_velocity=Vector3(x=w[0], y=w[1], z=w[2]),
            angular_velocity_covariance=covariance, linear_acceleration=Vector3(x=a[0], y=a[1], z=a[2]), linear_acceleration_covariance=covariance)
        self._write(topic, "sensor_msgs/msg/Imu", message, stamp_ns)

    def static_transform(self, stamp_ns: int, parent: str, child: str, T_parent_child: np.ndarray, topic: str = "/tf_static") -> None:
        """A ``tf2_msgs/TFMessage`` with one transform (``child`` in ``parent``; on ``/tf`` too, one pose of a moving frame)."""
        types = self._types()
        Vector3, quaternion = self._pose_parts(T_parent_child)
        t = T_parent_child[:3, 3]
        transform = types["geometry_msgs/msg/Transform"](translation=Vector3(x=float(t[0]), y=float(t[1]), z=float(t[2])), rotation=quaternion)
        stamped = types["geometry_msgs/msg/TransformStamped"](header=self._header(stamp_ns, parent), child_frame_id=child, transform=transform)
        self._write(topic, "tf2_msgs/msg/TFMessage", types["tf2_msgs/msg/TFMessage"](transforms=[stamped]), stamp_ns)

    def close(self, success: bool = True) -> None:
        """Finish the bag and move it into place (or remove it when ``success`` is False)."""
        if self._writer is None:
            return
        try:
            self._writer.close()
            if success:
                if self.ros1:
                    (self._tmp / "bag.bag").rename(self.path)
                elif self.bare:
                    next((self._tmp / "bag").glob(f"*.{self.storage if self.storage == 'mcap' else 'db3'}")).rename(self.path)
                else:
                    (self._tmp / "bag").rename(self.path)
        finally:
            self._writer = None
            shutil.rmtree(self._tmp, ignore_errors=True)
