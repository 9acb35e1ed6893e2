"""The one small interface every data source implements, and time pairing shared by the stream sources.

A source turns a format (a session or recording folder, a data set, a ROS bag) into the in-memory types
of :mod:`caal.model`; the pipelines only ever see those. Two kinds of use:

- **calibration** reads time-stamped streams: :meth:`Source.image_stamps`, :meth:`Source.images`,
  :meth:`Source.scan_stamps`, :meth:`Source.scans`, plus the camera model, the target and the optional
  pose windows;
- **labeling** reads frames: :meth:`Source.frame_ids` and :meth:`Source.read_frames`, one
  :class:`~caal.model.LabelingFrame` per radar scan, a bad frame reported on its own.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar, Iterable, Iterator

import numpy as np

from caal.errors import CaalError
from caal.io.poses import read_pose_windows
from caal.io.target import TargetSpec
from caal.model import CameraImage, CameraModel, LabelingFrame, PoseWindow, RadarScan, RigCalibration

#: default time-pairing tolerance between a radar scan and its image, ns
DEFAULT_MAX_DT_NS = 50_000_000


@dataclass
class SourceOptions:
    """What the command line says about a source besides its path (all optional).

    Attributes
    ----------
    image_topic, radar_topic, camera_info_topic : ROS topics (bags)
    camera : intrinsics from ``--camera camera.yaml`` (overrides what the source holds)
    target : the board from ``--target target.yaml``
    calibration : the rig from ``--calibration CALIB`` (labeling)
    radar_preset : a driver layout name (:mod:`caal.io.radar_layouts`), or None to detect it
    radar_fields : a generic ``--radar-fields`` mapping, or None
    max_dt_ns : largest radar-image stamp difference for a pair
    labels_dir : folder of ground-truth boxes when it is not beside the data set (View-of-Delft)
    msg_paths : ``.msg`` files or folders with message definitions a bag does not carry
    poses : a poses.csv (``--poses``) that replaces the still-window search, for any source
    radar_dir : the radar's sub-folder of a session or recording folder (default ``radar``; a rig with
        several radars has one folder each)
    stamps : ``--stamps`` text (bags: header stamps or log time, :mod:`caal.sources.stamps`), None for auto
    """

    image_topic: str | None = None
    radar_topic: str | None = None
    camera_info_topic: str | None = None
    camera: CameraModel | None = None
    target: TargetSpec | None = None
    calibration: RigCalibration | None = None
    radar_preset: str | None = None
    radar_fields: str | None = None
    max_dt_ns: int = DEFAULT_MAX_DT_NS
    labels_dir: Path | None = None
    msg_paths: list[Path] = field(default_factory=list)
    poses: Path | None = None
    radar_dir: str = "radar"
    stamps: str | None = None


@dataclass
class PairingReport:
    """How the radar scans of a recording paired with images."""

    paired: int = 0
    #: scans with no image within the tolerance (not labeled)
    dropped: int = 0
    max_dt_ns: int = DEFAULT_MAX_DT_NS
    #: largest |radar - image| stamp difference among the pairs kept, ns
    worst_dt_ns: int = 0
    #: the calibration's time offset added to the radar stamps before pairing, ns
    offset_ns: int = 0

    def summary(self) -> str:
        text = f"{self.paired} radar scans paired with an image (largest gap {self.worst_dt_ns / 1e6:.1f} ms"
        text += f", radar stamps + the calibration's {self.offset_ns / 1e6:+.1f} ms time offset)" if self.offset_ns else ")"
        if self.dropped:
            text += f", {self.dropped} dropped: no image within {self.max_dt_ns / 1e6:g} ms (--max-dt-ms)"
        return text


def pair_nearest(radar_stamps_ns: np.ndarray, image_stamps_ns: np.ndarray, max_dt_ns: int) -> np.ndarray:
    """For each radar stamp (R,), the index of the nearest image stamp (I,, sorted), -1 beyond ``max_dt_ns``."""
    radar = np.asarray(radar_stamps_ns, dtype=np.int64)
    images = np.asarray(image_stamps_ns, dtype=np.int64)
    if len(images) == 0:
        return np.full(len(radar), -1, dtype=np.int64)
    right = np.clip(np.searchsorted(images, radar), 0, len(images) - 1)
    left = np.clip(right - 1, 0, len(images) - 1)
    nearest = np.where(np.abs(images[left] - radar) <= np.abs(images[right] - radar), left, right)
    return np.where(np.abs(images[nearest] - radar) <= max_dt_ns, nearest, -1)


class Source:
    """A data source. Subclasses set ``name`` and ``summary`` and implement what their format holds.

    Sources are picklable (path + options + small indexes), so batch workers can reopen them.
    """

    name: ClassVar[str]
    aliases: ClassVar[tuple[str, ...]] = ()
    summary: ClassVar[str] = ""
    #: a bad message is skipped and reported (bags) instead of stopping the run (files)
    skips_bad_messages: ClassVar[bool] = False

    def __init__(self, path: str | Path, options: SourceOptions | None = None):
        self.path = Path(path)
        self.options = options or SourceOptions()
        #: messages that were skipped while reading (corrupt bag messages), one line each
        self.skipped: list[str] = []
        #: what the user should know about how the source was read (which stamps a topic uses), one line each
        self.notes: list[str] = []

    @classmethod
    def detect(cls, path: Path) -> bool:
        """Whether ``path`` looks like this source."""
        return False

    #: what to tell a user whose source has no camera model
    camera_hint: ClassVar[str] = "pass --camera camera.yaml"

    # --- the rig --------------------------------------------------------------------------------
    def camera(self) -> CameraModel | None:
        """The camera model the source holds (``--camera`` wins), or None."""
        return self.options.camera

    def require_camera(self) -> CameraModel:
        """:meth:`camera`, or CaalError saying how to give one."""
        camera = self.camera()
        if camera is None:
            raise CaalError(f"no camera model: {self.camera_hint}", self.path)
        return camera

    def target(self) -> TargetSpec | None:
        """The board described by the source (``--target`` wins), or None for caal's default board."""
        return self.options.target

    def sensor_frames(self) -> dict[str, str | None]:
        """``{"camera": frame_id, "radar": frame_id}`` the data names its sensors' frames (bags), None where it does not."""
        return {"camera": None, "radar": None}

    def pose_windows(self) -> list[PoseWindow] | None:
        """Static pose windows given with the data (``--poses``), or None: they are found from the data."""
        return read_pose_windows(self.options.poses) if self.options.poses is not None else None

    # --- time-stamped streams (calibration) ------------------------------------------------------
    def image_stamps(self) -> np.ndarray:
        """(I,) int64 image stamps, sorted."""
        raise CaalError(f"a {self.name} source holds no time-stamped image stream", self.path)

    def scan_stamps(self) -> np.ndarray:
        """(S,) int64 radar scan stamps, sorted."""
        raise CaalError(f"a {self.name} source holds no time-stamped radar stream", self.path)

    def images(self, stamps: Iterable[int] | None = None) -> Iterator[CameraImage]:
        """Images in stamp order: all, or those with the given stamps."""
        raise CaalError(f"a {self.name} source holds no time-stamped image stream", self.path)

    def scans(self, stamps: Iterable[int] | None = None) -> Iterator[RadarScan]:
        """Radar scans in stamp order: all, or those with the given stamps."""
        raise CaalError(f"a {self.name} source holds no time-stamped radar stream", self.path)

    # --- frames (labeling) -------------------------------------------------------------------------
    def frame_ids(self) -> list[str]:
        """Ids of the frames to label, in order."""
        raise NotImplementedError

    def read_frames(self, frame_ids: list[str]) -> Iterator[tuple[str, LabelingFrame | CaalError]]:
        """``(frame_id, frame)`` for each id, or ``(frame_id, CaalError)`` for a frame that cannot be read."""
        raise NotImplementedError

    def pairing(self) -> PairingReport | None:
        """How scans paired with images (stream sources), or None where frames come paired."""
        return None

    def mask_images(self) -> Iterator[CameraImage]:
        """The images to segment, each with ``frame_id`` = the id its masks file must have."""
        raise NotImplementedError

    # --- what a frame depends on (resumable batches) ------------------------------------------------
    def image_id_of(self, frame_id: str) -> str:
        """The id of the frame's image, which names its masks file (data sets: the frame id)."""
        return frame_id

    def frame_inputs(self, frame_id: str) -> list[Path]:
        """The files a frame is read from; when any of them changes the frame is labeled again."""
        return [self.path]

    def common_inputs(self) -> list[Path]:
        """Files every frame depends on (the ``--calibration`` folder)."""
        calibration = self.options.calibration
        return [Path(calibration.source)] if calibration is not None and calibration.source is not None else []


class StreamSource(Source):
    """A source of two time-stamped streams (recording folders, bags): frames pair each scan with an image.

    Subclasses implement the streams and :meth:`image_size`; labeling frames come from here: a scan's
    frame id is its stamp, its image the nearest within ``options.max_dt_ns``.
    """

    def __init__(self, path: str | Path, options: SourceOptions | None = None):
        super().__init__(path, options)
        self._pairs: dict[str, int] | None = None
        self._pairing: PairingReport | None = None

    def image_size(self, stamp_ns: int) -> tuple[int, int] | None:
        """(width, height) of the image stamped ``stamp_ns`` without decoding it, or None."""
        return None

    def rig(self) -> RigCalibration:
        """The calibration to label with: ``--calibration``; without a camera.yaml there, the source's camera."""
        calibration = self.options.calibration
        if calibration is None:
            raise CaalError(f"labeling a {self.name} needs the rig's calibration: pass --calibration CALIB (the folder caal calibrate wrote)", self.path)
        if calibration.camera is None:
            camera = self.camera()
            if camera is None:
                raise CaalError("no camera model: the calibration folder has no camera.yaml and the source none either (--camera camera.yaml)", calibration.source)
            calibration = RigCalibration(camera, calibration.T_cam_radar, calibration.covariance, calibration.source, calibration.time_offset_s)
            self.options.calibration = calibration
        return calibration

    def _pair(self) -> dict[str, int]:
        if self._pairs is None:
            radar, images = self.scan_stamps(), self.image_stamps()
            # a scan stamped t was captured at camera time t + time_offset_s (the calibration's estimate)
            calibration = self.options.calibration
            offset_ns = int(round(calibration.time_offset_s * 1e9)) if calibration is not None else 0
            captured = np.asarray(radar, dtype=np.int64) + offset_ns
            index = pair_nearest(captured, images, self.options.max_dt_ns)
            kept = index >= 0
            self._pairs = {str(int(s)): int(images[i]) for s, i in zip(radar[kept], index[kept])}
            gaps = np.abs(captured[kept] - images[index[kept]]) if kept.any() else np.zeros(1, np.int64)
            self._pairing = PairingReport(int(kept.sum()), int((~kept).sum()), self.options.max_dt_ns, int(gaps.max()), offset_ns)
        return self._pairs

    def pairing(self) -> PairingReport:
        self._pair()
        return self._pairing

    def frame_ids(self) -> list[str]:
        self.rig()  # labeling needs the calibration: say so before any work
        return list(self._pair())

    def read_frames(self, frame_ids: list[str]) -> Iterator[tuple[str, LabelingFrame | CaalError]]:
        pairs = self._pair()
        rig = self.rig()
        wanted = [int(f) for f in frame_ids if f in pairs]
        for frame_id in frame_ids:
            if frame_id not in pairs:
                yield frame_id, CaalError(f"no image within {self.options.max_dt_ns / 1e6:g} ms of radar scan {frame_id}", self.path)
        produced = set()
        for scan in self.scans_or_errors(wanted):
            frame_id = scan[0] if isinstance(scan, tuple) else scan.frame_id
            produced.add(frame_id)
            if isinstance(scan, tuple):
                yield scan
                continue
            image_stamp = pairs[frame_id]
            try:
                size = self.image_size(image_stamp)
            except CaalError as exc:
                yield frame_id, exc
                continue
            yield frame_id, LabelingFrame(frame_id, scan, rig, str(image_stamp), size)
        for stamp in wanted:  # a scan the stream did not deliver (the bag is corrupt past some point)
            if str(stamp) not in produced:
                yield str(stamp), CaalError(f"radar scan {stamp} could not be read", self.path)

    def mask_images(self) -> Iterator[CameraImage]:
        return self.images()

    def image_id_of(self, frame_id: str) -> str:
        pairs = self._pair()
        return str(pairs[frame_id]) if frame_id in pairs else frame_id

    def scans_or_errors(self, stamps: list[int]) -> Iterator[RadarScan | tuple[str, CaalError]]:
        """Scans with the given stamps; a scan that cannot be read comes as ``(frame_id, CaalError)``."""
        for stamp in stamps:
            try:
                yield from self.scans([stamp])
            except CaalError as exc:
                yield str(stamp), exc
