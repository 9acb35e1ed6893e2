"""ROS bags (``--format bag``): ROS 1 ``.bag``, ROS 2 folders and bare ``.db3`` / ``.mcap`` files.

Read with the ``rosbags`` library, no ROS installation. Topics are named on the command line
(``--image-topic``, ``--radar-topic``, ``--camera-info-topic``; each may be left out when the bag has
exactly one topic of that kind, a radar PointCloud2 winning over other radar messages). Images are
``sensor_msgs/Image`` or ``CompressedImage``; radar scans ``sensor_msgs/PointCloud2`` or ``PointCloud``,
``radar_msgs/RadarScan``, ARS548's ``DetectionList`` (fields mapped by a driver layout,
:mod:`caal.io.radar_layouts`; TI's clouds take their Doppler from TI's per-point RadarScan topic);
intrinsics come from a ``CameraInfo`` topic or ``--camera camera.yaml``.

A frame id is the message's header stamp in integer nanoseconds, or the bag's log time where the
header stamps cannot serve (``--stamps``, :mod:`caal.sources.stamps`; said in :attr:`BagSource.notes`).
The bag is streamed: one pass indexes the stamps of the topics in use (header stamps, log times, image
sizes), later passes read only the log-time ranges they need, so memory stays flat whatever the bag's
size. A message that cannot be decoded is skipped and listed in :attr:`BagSource.skipped`.
"""

from __future__ import annotations

import contextlib
import os
import threading
import weakref
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Iterable, Iterator

import numpy as np

from caal.errors import CaalError
from caal.io.radar_layouts import RadarLayout, resolve_layout
from caal.io.ros_messages import (
    CAMERA_INFO_TYPE,
    CLOUD_TYPE,
    IMAGE_TYPES,
    RADAR_MSGS_DEFINITIONS,
    RADAR_TYPES,
    camera_from_message,
    header_stamp_ns,
    image_from_message,
    is_ti_point_type,
    radar_field_names,
    scan_from_message,
    ti_velocities,
)
from caal.model import CameraImage, CameraModel, RadarScan
from caal.sources import SOURCES
from caal.sources.base import StreamSource
from caal.sources.stamps import KINDS, choose_stamps, offsets_disagree, parse_stamps

BAG_SUFFIXES = (".bag", ".db3", ".mcap")
#: log-time gap that splits a read of selected messages into separate range queries, ns
_RANGE_SPLIT_NS = 2_000_000_000
#: a companion message (TI's per-point RadarScan) logged this soon after its cloud still belongs to it, ns
#: (frames are 30 ms or more apart; the recorder does not order topics among themselves)
_COMPANION_LATE_NS = 10_000_000


#: what rosbags says of a file cut short or damaged, and what repairs one of that kind
_DAMAGE = (
    (("end magic", "footer", "summary"), "ROS 2 mcap: mcap recover (the mcap CLI) writes a readable copy"),
    (("index looks damaged", "header could not be read", "not indexed", "unindexed"), "ROS 1: rosbag reindex repairs it"),
    (("malformed", "not a database", "disk image"), "ROS 2 db3: sqlite3's .recover writes a readable copy"),
)


def damaged_bag_reason(exc: Exception) -> str:
    """The one-line reason a bag cannot be opened: a truncated or damaged bag said as such (with its repair),
    anything else in rosbags' own words."""
    text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    for needles, repair in _DAMAGE:
        if any(needle in text.lower() for needle in needles):
            return (f"the bag is truncated or damaged (a recording that was not closed properly, or a copy cut short): "
                    f"rosbags says '{text.rstrip('.')}'; {repair}")
    return f"cannot open as a ROS bag: {text}"


def _full_name(msgtype: str) -> str:
    """``pkg/msg/Name`` of a type spelt ``pkg/Name`` (other tools' mcap schemas), else the type as it is."""
    package, _, name = msgtype.partition("/")
    return msgtype if "/" in name or not name else f"{package}/msg/{name}"


@dataclass
class TopicIndex:
    """What one pass over a topic learnt: per message (log order) its frame id, log time, image size."""

    topic: str
    msgtype: str
    stamps_ns: np.ndarray
    log_times_ns: np.ndarray
    sizes: np.ndarray | None = None  # (M, 2) width, height for image topics
    #: "header" or "log": which clock ``stamps_ns`` (the frame ids) come from
    stamps_from: str = "header"
    #: median header stamp - log time, ns (None: header stamps all 0)
    header_offset_ns: int | None = None


def _msg_file_types(typestore, paths: list[Path]) -> dict:
    """Message types caal adds: radar_msgs, and those of ``.msg`` files (``<pkg>/msg/<Name>.msg``) or folders of them."""
    from rosbags.typesys import get_types_from_msg

    types = {}
    for name, text in RADAR_MSGS_DEFINITIONS.items():
        if name not in typestore.types:
            types.update(get_types_from_msg(text, name))
    for path in paths:
        path = Path(path)
        if not path.exists():
            raise CaalError("message definition not found", path)
        files = sorted(path.rglob("*.msg")) if path.is_dir() else [path]
        if not files:
            raise CaalError("no .msg files", path)
        for file in files:
            if file.suffix != ".msg" or file.parent.name != "msg":
                raise CaalError("a message definition must be <package>/msg/<Name>.msg", file)
            try:
                types.update(get_types_from_msg(file.read_text(encoding="utf-8"), f"{file.parent.parent.name}/msg/{file.stem}"))
            except OSError as exc:
                raise CaalError(f"cannot read: {exc.strerror}", file) from exc
            except Exception as exc:  # rosbags' parser errors have no common base class
                raise CaalError(f"not a valid message definition: {exc}", file) from exc
    return types


#: open readers a bag source keeps between reads
_IDLE_READERS = 4


def _close_readers(readers: list) -> None:
    while readers:
        readers.pop().close()


@dataclass
class _Lease:
    """A reader lent by :meth:`BagSource._reader`; ``reusable`` False: close it when done."""

    reader: object
    reusable: bool = True


@SOURCES.register
class BagSource(StreamSource):
    name = "bag"
    summary = "ROS 1 .bag, ROS 2 bag folder, or bare .db3 / .mcap file (topics: --image-topic, --radar-topic, --camera-info-topic)"
    camera_hint = "the bag has no CameraInfo topic in use; pass --camera-info-topic TOPIC or --camera camera.yaml"
    #: a bad message is skipped and reported, not fatal
    skips_bad_messages = True

    def __init__(self, path, options=None):
        super().__init__(path, options)
        if not self.path.exists():
            raise CaalError("bag not found", self.path)
        self._indexes: dict[str, TopicIndex] = {}
        self._layout: RadarLayout | None = None
        self._camera: CameraModel | None = None
        self._topics: dict[str, str] | None = None
        self._stamp_modes = parse_stamps(self.options.stamps)
        #: TI clouds joined with their RadarScan points: frame id -> points without a RadarScan message
        self._ti_join: dict[int, int] = {}
        #: the header frame_id of each kind's first readable message
        self._frames: dict[str, str | None] = {}
        self._choices: dict[str, tuple[str, object]] = {}

    @classmethod
    def detect(cls, path: Path) -> bool:
        return (path.is_file() and path.suffix in BAG_SUFFIXES) or (path.is_dir() and (path / "metadata.yaml").exists())

    def __getstate__(self):
        state = dict(self.__dict__)
        state.pop("_typestore_cache", None)
        state.pop("_extra_types", None)
        state.pop("_reader_types", None)
        state.pop("_idle", None)
        state.pop("_idle_lock", None)
        return state

    # --- opening ------------------------------------------------------------------------------------
    def _typestore(self):
        if getattr(self, "_typestore_cache", None) is None:
            from rosbags.typesys import Stores, get_typestore

            typestore = get_typestore(Stores.LATEST)
            self._extra_types = _msg_file_types(typestore, self.options.msg_paths)
            typestore.register(self._extra_types)
            self._typestore_cache = typestore
        return self._typestore_cache

    def _open(self):
        try:
            from rosbags.highlevel import AnyReader
        except ImportError as exc:  # pragma: no cover - rosbags is a core dependency
            raise CaalError("reading bags needs the rosbags library: pip install rosbags") from exc
        typestore = self._typestore()  # its own errors (a bad --msg file) name their file
        try:
            reader = AnyReader([self.path], default_typestore=typestore)
            reader.open()
        except Exception as exc:  # rosbags raises many unrelated types for a file that is not a bag
            raise CaalError(damaged_bag_reason(exc), self.path) from exc
        if getattr(self, "_reader_types", None) is not None:
            # the types this bag's first opening made: each opening would make them anew, and a fresh typestore
            # compiles its decoders again on first use (tens of ms per opening; a batch opens once per chunk)
            reader.typestore = self._reader_types
            return reader
        # a bag that defines some of its types uses only its own definitions: add caal's and --msg's it lacks
        missing = {name: fields for name, fields in self._extra_types.items() if name not in reader.typestore.types}
        if missing:
            reader.typestore.register(missing)
        # an mcap written by other tools may name its schemas pkg/Name instead of ROS 2's pkg/msg/Name: the same type
        aliases = {c.msgtype: reader.typestore.fielddefs[_full_name(c.msgtype)] for c in reader.connections
                   if c.msgtype not in reader.typestore.types and _full_name(c.msgtype) in reader.typestore.types}
        if aliases:
            reader.typestore.register(aliases)
        self._reader_types = reader.typestore
        return reader

    @contextlib.contextmanager
    def _reader(self):
        """A :class:`_Lease` of an open reader of the bag, kept for the next use: opening one parses the bag's
        message definitions and indexes anew (30-50 ms; a calibration reads a bag a hundred times). A reader in use
        is never shared (a nested or concurrent read gets another); one whose reading failed, or that a forked
        process inherited (its file offsets are the parent's), is not used again."""
        if getattr(self, "_idle_lock", None) is None:
            self._idle_lock = threading.Lock()
        with self._idle_lock:
            pid, idle = getattr(self, "_idle", (None, None))
            if pid != os.getpid():
                idle = []
                weakref.finalize(self, _close_readers, idle)  # the source gone (or the process ending): closed, not left to the GC
            self._idle = (os.getpid(), idle)
            reader = idle.pop() if idle else None
        lease = _Lease(reader if reader is not None else self._open())
        try:
            yield lease
        except BaseException:
            lease.reader.close()
            raise
        with self._idle_lock:
            if lease.reusable and len(self._idle[1]) < _IDLE_READERS:
                self._idle[1].append(lease.reader)
                return
        lease.reader.close()

    def topics(self) -> dict[str, str]:
        """``{topic: message type}`` of the bag."""
        if self._topics is None:
            with self._reader() as lease:
                self._topics = {c.topic: _full_name(c.msgtype) for c in lease.reader.connections}
        return self._topics

    def _listing(self) -> str:
        return ", ".join(f"{t} ({m.split('/')[-1]})" for t, m in sorted(self.topics().items())) or "none"

    def _topic(self, kind: str) -> str | None:
        """The topic of ``kind`` ("image", "radar", "camera_info"): the one named, else the only one of its type."""
        named = {"image": self.options.image_topic, "radar": self.options.radar_topic, "camera_info": self.options.camera_info_topic}[kind]
        types = {"image": IMAGE_TYPES, "radar": RADAR_TYPES, "camera_info": (CAMERA_INFO_TYPE,)}[kind]
        topics = self.topics()
        if named is not None:
            if named not in topics:
                raise CaalError(f"no topic {named} in the bag (topics: {self._listing()})", self.path)
            # a radar topic may be a custom message type (registered from .msg text)
            accepted = topics[named] in types or (kind == "radar" and topics[named] not in IMAGE_TYPES + (CAMERA_INFO_TYPE,))
            if not accepted:
                raise CaalError(f"topic {named} is a {topics[named]}, not {' or '.join(types)}", self.path)
            return named
        candidates = [t for t, m in topics.items() if m in types]
        if kind == "radar" and len(candidates) > 1:  # drivers publish a cloud beside other radar messages: the cloud
            clouds = [t for t in candidates if topics[t] == CLOUD_TYPE]
            candidates = clouds if len(clouds) == 1 else candidates
        if len(candidates) == 1:
            return candidates[0]
        if kind == "camera_info":
            return None
        flag = {"image": "--image-topic", "radar": "--radar-topic"}[kind]
        what = f"{len(candidates)} {kind} topics" if candidates else f"no {kind} topic"
        raise CaalError(f"{flag} is needed: the bag has {what} (topics: {self._listing()})", self.path)

    # --- streaming ---------------------------------------------------------------------------------
    def _messages(self, topic: str, ranges: list[tuple[int, int]] | None = None, companion: str | None = None) -> Iterator[tuple]:
        """``(log_time, message or None, error or None, companions)`` of ``topic``, within log-time ``ranges`` [start, stop)
        (None: all). ``companions`` are the decoded messages of the ``companion`` topic logged since the previous
        message of ``topic`` or up to :data:`_COMPANION_LATE_NS` after this one (TI's per-point RadarScan of a cloud,
        published just before it; the recorder may log one a little late), or None without a companion."""
        with self._reader() as lease:
            reader = lease.reader
            connections = [c for c in reader.connections if c.topic == topic]
            msgtype = connections[0].msgtype
            if msgtype not in reader.typestore.types:
                raise CaalError(f"topic {topic}: the bag does not define message type {msgtype} and caal does not know it; "
                                f"give its definition with --msg <package>/msg/{msgtype.split('/')[-1]}.msg", self.path)
            extra = [c for c in reader.connections if c.topic == companion and c.msgtype in reader.typestore.types]
            for start, stop in [(None, None)] if ranges is None else ranges:
                if extra and start is not None:  # the companions of the range's first message follow the one before it
                    index = self._indexes.get(topic)
                    if index is not None:
                        position = int(np.searchsorted(index.log_times_ns, start))
                        start = int(index.log_times_ns[position - 1]) + 1 if position > 0 else None
                if extra and stop is not None:
                    stop += _COMPANION_LATE_NS
                iterator = reader.messages(connections=connections + extra, start=start, stop=stop)
                buffered = [] if extra else None
                pending = None  # with a companion: (log time, raw, companions) of a message waiting for late companions
                while True:
                    try:
                        connection, log_time, raw = next(iterator)
                    except StopIteration:
                        connection = None
                    except Exception as exc:  # a corrupt chunk: the rest of this range cannot be read
                        self.skipped.append(f"{topic}: the bag cannot be read past this point ({exc})")
                        connection, lease.reusable = None, False
                    if pending is not None and (connection is None or connection.topic == topic or log_time > pending[0] + _COMPANION_LATE_NS):
                        yield self._decoded(reader, msgtype, *pending)
                        pending = None
                    if connection is None:
                        break
                    if connection.topic != topic:
                        try:
                            (pending[2] if pending is not None else buffered).append(reader.deserialize(raw, connection.msgtype))
                        except Exception:  # a corrupt companion: its point goes without velocity (counted at the join)
                            pass
                        continue
                    if extra:
                        pending, buffered = (log_time, raw, buffered), []
                    else:
                        yield self._decoded(reader, msgtype, log_time, raw, None)

    @staticmethod
    def _decoded(reader, msgtype: str, log_time: int, raw, companions) -> tuple:
        try:
            return log_time, reader.deserialize(raw, msgtype), None, companions
        except Exception as exc:  # a corrupt message: skip it, go on
            return log_time, None, f"cannot be decoded ({type(exc).__name__}: {exc})", companions

    def _ti_points_topic(self) -> str | None:
        """The TI per-point RadarScan topic of the radar topic's cloud (its Doppler): the bag's only one, else the one in
        the cloud topic's namespace (``/radar_0/ti_mmwave/radar_scan`` for ``/radar_0/ti_mmwave/radar_scan_pcl``)."""
        found = [t for t, m in self.topics().items() if is_ti_point_type(m)]
        if len(found) <= 1:
            return found[0] if found else None
        try:
            namespace = self._topic("radar").rsplit("/", 1)[0]
        except CaalError:
            return None
        near = [t for t in found if t.rsplit("/", 1)[0] == namespace]
        return near[0] if len(near) == 1 else None

    def _where(self, topic: str, stamp: int | None = None, log_time: int | None = None) -> str:
        at = f" stamp {stamp}" if stamp is not None else f" log time {log_time}"
        return f"{self.path}:{topic}{at}"

    def _index(self, kind: str) -> TopicIndex:
        """One pass over the topic of ``kind``: stamps, log times (and image sizes); bad messages skipped.

        The frame ids are the header stamps or the log times, as ``--stamps`` and :mod:`caal.sources.stamps` decide.
        """
        topic = self._topic(kind)
        if topic in self._indexes:
            return self._indexes[topic]
        msgtype = self.topics()[topic]
        stamps, log_times, sizes = [], [], []
        companion = self._ti_points_topic() if kind == "radar" and msgtype == CLOUD_TYPE else None
        for log_time, msg, error, points in self._messages(topic, companion=companion):
            if error is None and kind == "radar" and self._layout is None:
                self._resolve_layout(msg, msgtype, topic)  # a layout that does not fit is the user's to fix: fatal
            if error is None:
                try:
                    stamp = header_stamp_ns(msg)
                    if kind == "image":
                        sizes.append(image_from_message(msg, msgtype, self._where(topic, stamp)).size())
                    elif kind == "radar":
                        self._decode_scan(msg, msgtype, topic, stamp, points, count=log_time)
                except CaalError as exc:
                    error = exc.reason
                except Exception as exc:  # a message that deserialised but holds nonsense
                    error = f"cannot be decoded ({type(exc).__name__}: {exc})"
            if error is not None:
                self.skipped.append(f"{self._where(topic, log_time=log_time)}: {error}")
                continue
            if not stamps:
                self._frames[kind] = str(getattr(msg.header, "frame_id", "") or "").lstrip("/") or None
            stamps.append(stamp)
            log_times.append(log_time)
        if not stamps:
            why = f" ({self.skipped[-1].split(': ', 1)[-1]})" if self.skipped else ""
            raise CaalError(f"topic {topic} has no readable messages{why}", self.path)
        choice = choose_stamps(np.array(stamps, np.int64), np.array(log_times, np.int64), self._stamp_modes[kind], topic, self.path)
        if choice.line(topic):
            self.notes.append(choice.line(topic))
        index = TopicIndex(topic, msgtype, choice.stamps_ns, np.array(log_times, np.int64), np.array(sizes, np.int64).reshape(-1, 2) if sizes else None,
                           choice.used, choice.offset_ns)
        self._indexes[topic] = index
        self._choices[kind] = (topic, choice)
        if kind == "radar" and self._ti_join:
            self.notes.append(f"topic {topic}: TI's cloud has no velocity field: the Doppler velocity of each point is joined from "
                              f"its RadarScan message on {self._ti_points_topic()} (same x, y, z)")
        if len(self._choices) == len(KINDS):
            warning = offsets_disagree(dict(self._choices.values()), self.options.max_dt_ns)
            if warning:
                self.notes.append(warning)
        return index

    def _stamp_of(self, index: TopicIndex, log_time: int, msg) -> int:
        """A message's frame id: its header stamp or its log time, as the topic's index chose."""
        return int(log_time) if index.stamps_from == "log" else header_stamp_ns(msg)

    def _ranges(self, index: TopicIndex, stamps: Iterable[int] | None) -> tuple[list[tuple[int, int]] | None, set[int] | None]:
        if stamps is None:
            return None, None
        wanted = set(int(s) for s in stamps)
        positions = np.searchsorted(index.stamps_ns, np.array(sorted(wanted), np.int64))
        positions = positions[positions < len(index.stamps_ns)]
        times = np.sort(index.log_times_ns[positions])
        if len(times) == 0:
            return [], wanted
        breaks = np.flatnonzero(np.diff(times) > _RANGE_SPLIT_NS)
        starts = np.concatenate([[times[0]], times[breaks + 1]])
        stops = np.concatenate([times[breaks], [times[-1]]]) + 1
        return [(int(a), int(b)) for a, b in zip(starts, stops)], wanted

    def _resolve_layout(self, msg, msgtype: str, topic: str) -> None:
        """The driver layout from the first message that tells it (a fatal CaalError when none fits)."""
        try:
            names = radar_field_names(msg, msgtype)
        except Exception as exc:  # a corrupt message: the index pass reports it, the next one decides
            self._layout_error = str(exc)
            return
        if names:  # an empty list of returns tells nothing about the layout
            self._layout = resolve_layout(names, self.options.radar_preset, self.options.radar_fields, f"{self.path}:{topic}")

    def _decode_scan(self, msg, msgtype: str, topic: str, stamp: int, points: list | None = None, count: int | None = None) -> RadarScan:
        """The scan of one message, its frame id ``stamp``; a TI cloud without velocity takes it from its ``points``
        (the per-point RadarScan messages logged with it), the points without one counted under ``count`` (the
        index pass's log time)."""
        where = self._where(topic, stamp)
        if self._layout is None:
            self._resolve_layout(msg, msgtype, topic)
        if self._layout is None:
            if radar_field_names(msg, msgtype) == []:  # no returns, layout still unknown: an empty scan
                return RadarScan.from_cartesian(str(stamp), stamp, np.zeros((0, 3)), velocity_mps=np.zeros(0), source=where)
            raise CaalError(f"cannot be decoded ({getattr(self, '_layout_error', 'no field layout')})")
        scan = scan_from_message(msg, msgtype, self._layout, where, stamp)
        if self._layout.name == "ti-mmwave" and self._layout.velocity is None and points is not None:
            velocity, unmatched = ti_velocities(scan.xyz_radar_m, points)
            if count is not None:
                self._ti_join[count] = unmatched
            scan = replace(scan, velocity_mps=velocity)
        return scan

    def radar_layout(self) -> RadarLayout:
        """The driver layout in use (resolved from the first radar message); a TI layout whose Doppler was joined
        from the RadarScan topic says so in its note (and how many points had no RadarScan message)."""
        self._index("radar")
        if not self._ti_join:
            return self._layout
        unmatched, points = sum(self._ti_join.values()), self._ti_points_topic()
        if not unmatched:
            return replace(self._layout, note="")
        return replace(self._layout, note=f"{unmatched} points of the clouds had no RadarScan message on {points} (dropped by the driver's queue?): "
                                          f"their Doppler velocity is taken as 0")

    # --- the ego's motion ---------------------------------------------------------------------------
    def odometry(self):
        """The bag's first ``nav_msgs/Odometry`` topic as :class:`caal.temporal.odometry.Odometry` (messages that
        cannot be decoded left out); without one, the moving frame on ``/tf`` (:meth:`_tf_odometry`); None
        without either."""
        from scipy.spatial.transform import Rotation

        from caal.temporal.odometry import Odometry

        topics = sorted(t for t, m in self.topics().items() if m == "nav_msgs/msg/Odometry")
        if not topics:
            return self._tf_odometry()
        stamps, values, frames = [], [], None
        for _, msg, error, _ in self._messages(topics[0]):
            if error is not None:
                continue
            stamp = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
            if stamps and stamp <= stamps[-1]:
                continue
            p, q = msg.pose.pose.position, msg.pose.pose.orientation
            stamps.append(stamp)
            values.append((p.x, p.y, p.z, q.x, q.y, q.z, q.w))
            frames = frames or (str(msg.header.frame_id).lstrip("/"), str(msg.child_frame_id).lstrip("/"))
        if len(stamps) < 2:
            return None
        values = np.array(values, dtype=float)
        poses = np.tile(np.eye(4), (len(values), 1, 1))
        poses[:, :3, :3], poses[:, :3, 3] = Rotation.from_quat(values[:, 3:]).as_matrix(), values[:, :3]
        return Odometry(np.array(stamps, dtype=np.int64), poses, *frames)

    def _tf_odometry(self):
        """The transform on ``/tf`` (tf2_msgs/TFMessage) that comes most often (a moving frame in its parent, e.g.
        ``base_link`` in ``odom``) as :class:`caal.temporal.odometry.Odometry`, or None (no ``/tf``, or none seen twice)."""
        from caal.temporal.odometry import Odometry, transform_from

        if self.topics().get("/tf") != "tf2_msgs/msg/TFMessage":
            return None
        series: dict[tuple[str, str], dict[int, np.ndarray]] = {}
        for _, msg, error, _ in self._messages("/tf"):
            if error is not None:
                continue
            for t in msg.transforms:
                stamp = int(t.header.stamp.sec) * 1_000_000_000 + int(t.header.stamp.nanosec)
                edge = (str(t.header.frame_id).lstrip("/"), str(t.child_frame_id).lstrip("/"))
                series.setdefault(edge, {})[stamp] = transform_from(t.transform.translation, t.transform.rotation)
        if not series:
            return None
        edge, poses = max(series.items(), key=lambda item: len(item[1]))
        if len(poses) < 2:
            return None
        stamps = sorted(poses)
        return Odometry(np.array(stamps, dtype=np.int64), np.array([poses[s] for s in stamps]), *edge)

    def imu(self):
        """The bag's first ``sensor_msgs/Imu`` topic: ``(stamps_ns (K,), angular velocity (K, 3) rad/s in its frame,
        frame_id)`` in time order, or None without one (or with fewer than two messages)."""
        topics = sorted(t for t, m in self.topics().items() if m == "sensor_msgs/msg/Imu")
        if not topics:
            return None
        stamps, rates, frame = [], [], None
        for _, msg, error, _ in self._messages(topics[0]):
            if error is not None:
                continue
            stamps.append(int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec))
            w = msg.angular_velocity
            rates.append((w.x, w.y, w.z))
            frame = frame or str(msg.header.frame_id).lstrip("/")
        if len(stamps) < 2:
            return None
        order = np.argsort(stamps, kind="stable")
        return np.array(stamps, dtype=np.int64)[order], np.array(rates, dtype=float)[order], frame

    def static_transforms(self) -> list[tuple[str, str, np.ndarray]]:
        """``(parent, child, T_parent_child)`` of every transform on ``/tf_static`` (tf2_msgs/TFMessage)."""
        from caal.temporal.odometry import transform_from

        if self.topics().get("/tf_static") != "tf2_msgs/msg/TFMessage":
            return []
        edges = []
        for _, msg, error, _ in self._messages("/tf_static"):
            if error is not None:
                continue
            for t in msg.transforms:
                edges.append((str(t.header.frame_id).lstrip("/"), str(t.child_frame_id).lstrip("/"),
                              transform_from(t.transform.translation, t.transform.rotation)))
        return edges

    # --- the Source interface ----------------------------------------------------------------------
    def sensor_frames(self) -> dict[str, str | None]:
        """``{"camera": frame_id, "radar": frame_id}`` of the image and radar topics' first messages (None: unset, or no such topic)."""
        for kind in KINDS:
            if kind not in self._frames:
                try:
                    self._index(kind)
                except CaalError:
                    self._frames[kind] = None
        return {"camera": self._frames.get("image"), "radar": self._frames.get("radar")}

    def camera(self) -> CameraModel | None:
        if self.options.camera is not None:
            return self.options.camera
        if self._camera is None:
            topic = self._topic("camera_info")
            if topic is None:
                several = [t for t, m in self.topics().items() if m == CAMERA_INFO_TYPE]
                if several:
                    raise CaalError(f"--camera-info-topic is needed: the bag has {len(several)} CameraInfo topics ({', '.join(sorted(several))})", self.path)
                return None
            for log_time, msg, error, _ in self._messages(topic):
                if error is not None:
                    self.skipped.append(f"{self._where(topic, log_time=log_time)}: {error}")
                    continue
                self._camera = camera_from_message(msg, f"{self.path}:{topic}")
                break
            else:
                raise CaalError(f"topic {topic} has no readable CameraInfo message", self.path)
        return self._camera

    def image_stamps(self) -> np.ndarray:
        return self._index("image").stamps_ns

    def scan_stamps(self) -> np.ndarray:
        return self._index("radar").stamps_ns

    def image_size(self, stamp_ns: int) -> tuple[int, int] | None:
        index = self._index("image")
        position = int(np.searchsorted(index.stamps_ns, stamp_ns))
        if position >= len(index.stamps_ns) or index.stamps_ns[position] != stamp_ns:
            return None
        return int(index.sizes[position, 0]), int(index.sizes[position, 1])

    def images(self, stamps: Iterable[int] | None = None) -> Iterator[CameraImage]:
        index = self._index("image")
        ranges, wanted = self._ranges(index, stamps)
        indexed = set(index.stamps_ns.tolist())  # messages the index pass skipped (and reported) stay out
        for log_time, msg, error, _ in self._messages(index.topic, ranges):
            if error is None:
                stamp = self._stamp_of(index, log_time, msg)
                if stamp in indexed and (wanted is None or stamp in wanted):
                    yield image_from_message(msg, index.msgtype, self._where(index.topic, stamp), stamp)

    def scans(self, stamps: Iterable[int] | None = None) -> Iterator[RadarScan]:
        for scan in self.scans_or_errors(None if stamps is None else list(stamps)):
            if not isinstance(scan, tuple):
                yield scan

    def scans_or_errors(self, stamps: list[int] | None) -> Iterator[RadarScan | tuple[str, CaalError]]:
        index = self._index("radar")
        ranges, wanted = self._ranges(index, stamps)
        indexed = set(index.stamps_ns.tolist())
        companion = self._ti_points_topic() if index.msgtype == CLOUD_TYPE else None
        for log_time, msg, error, points in self._messages(index.topic, ranges, companion):
            if error is not None:
                continue  # reported by the index pass
            stamp = self._stamp_of(index, log_time, msg)
            if stamp not in indexed or (wanted is not None and stamp not in wanted):
                continue
            try:
                yield self._decode_scan(msg, index.msgtype, index.topic, stamp, points)
            except CaalError as exc:
                yield str(stamp), exc
