"""Calibration session reader (DESIGN.md "Calibration session").

A session is a folder with camera.yaml, target.yaml, images/<stamp_ns>.png|.jpg,
radar/<stamp_ns>.csv and optionally poses.csv. :func:`read_session` reads the small files and groups
frame paths into poses; images and radar frames are decoded later, one pose at a time.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from caal.errors import CaalError
from caal.geometry import cartesian_to_spherical
from caal.io.camera_info import CameraModel, read_camera_info
from caal.io.target import TargetSpec, read_target

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
SPHERICAL_COLUMNS = ("range_m", "azimuth_rad", "elevation_rad", "velocity_mps", "rcs_dbsm")
CARTESIAN_COLUMNS = ("x_m", "y_m", "z_m", "velocity_mps", "rcs_dbsm")


@dataclass
class PoseFrames:
    """The frames of one static target pose, in time order."""

    pose_id: str
    image_paths: list[Path] = field(default_factory=list)
    radar_paths: list[Path] = field(default_factory=list)
    image_stamps_ns: list[int] = field(default_factory=list)
    radar_stamps_ns: list[int] = field(default_factory=list)
    #: why the pose cannot be used (set while pairing), None when it can
    problem: str | None = None


@dataclass
class Session:
    root: Path
    camera: CameraModel
    target: TargetSpec
    poses: list[PoseFrames]


def _stamped_files(folder: Path, suffixes: tuple[str, ...]) -> list[tuple[int, Path]]:
    if not folder.is_dir():
        raise CaalError("folder not found", folder)
    stamped = []
    for path in folder.iterdir():
        if path.suffix.lower() not in suffixes:
            continue
        try:
            stamped.append((int(path.stem), path))
        except ValueError as exc:
            raise CaalError("file name is not an integer nanosecond stamp", path) from exc
    if not stamped:
        raise CaalError(f"no {'/'.join(suffixes)} files", folder)
    return sorted(stamped)


def _read_pose_windows(path: Path) -> list[tuple[str, int, int]]:
    try:
        with open(path, encoding="utf-8", newline="") as handle:
            rows = list(csv.DictReader(handle))
    except OSError as exc:
        raise CaalError(f"cannot read: {exc.strerror}", path) from exc
    windows = []
    for line, row in enumerate(rows, start=2):
        try:
            windows.append((str(row["pose_id"]).strip(), int(row["start_ns"]), int(row["end_ns"])))
        except (KeyError, TypeError, ValueError) as exc:
            raise CaalError(f"line {line}: expected pose_id,start_ns,end_ns integers", path) from exc
        if windows[-1][2] < windows[-1][1]:
            raise CaalError(f"line {line}: end_ns is before start_ns", path)
    if not windows:
        raise CaalError("no poses listed", path)
    return windows


def read_session(root: str | Path, max_time_offset_s: float = 0.05) -> Session:
    """Read a session folder and group its frames into poses.

    With poses.csv, every image and radar frame stamped inside a window belongs to that pose. Without
    it, every image is a pose, paired with the radar frame nearest in time; a pose whose nearest radar
    frame is further than ``max_time_offset_s`` keeps a ``problem`` and no radar frame.
    """
    root = Path(root)
    if not root.is_dir():
        raise CaalError("session folder not found", root)
    camera = read_camera_info(root / "camera.yaml")
    target = read_target(root / "target.yaml")
    images = _stamped_files(root / "images", IMAGE_SUFFIXES)
    radar = _stamped_files(root / "radar", (".csv",))
    radar_stamps = np.array([s for s, _ in radar], dtype=np.int64)
    poses: list[PoseFrames] = []
    poses_csv = root / "poses.csv"
    if poses_csv.exists():
        for pose_id, start, end in _read_pose_windows(poses_csv):
            pose = PoseFrames(pose_id)
            for stamp, path in images:
                if start <= stamp <= end:
                    pose.image_paths.append(path)
                    pose.image_stamps_ns.append(stamp)
            for stamp, path in radar:
                if start <= stamp <= end:
                    pose.radar_paths.append(path)
                    pose.radar_stamps_ns.append(stamp)
            if not pose.image_paths:
                pose.problem = "no image inside the pose window"
            elif not pose.radar_paths:
                pose.problem = "no radar frame inside the pose window"
            poses.append(pose)
    else:
        tolerance_ns = int(max_time_offset_s * 1e9)
        for stamp, path in images:
            nearest = int(np.argmin(np.abs(radar_stamps - stamp)))
            pose = PoseFrames(str(stamp), [path], [], [stamp], [])
            if abs(int(radar_stamps[nearest]) - stamp) <= tolerance_ns:
                pose.radar_paths.append(radar[nearest][1])
                pose.radar_stamps_ns.append(int(radar_stamps[nearest]))
            else:
                offset_ms = abs(int(radar_stamps[nearest]) - stamp) / 1e6
                pose.problem = f"no radar frame within {max_time_offset_s * 1e3:.0f} ms (nearest {offset_ms:.0f} ms)"
            poses.append(pose)
    return Session(root, camera, target, poses)


def read_radar_csv(path: str | Path) -> np.ndarray:
    """Read one radar frame as (N, 5) columns range_m, azimuth_rad, elevation_rad, velocity_mps, rcs_dbsm.

    Cartesian files (x_m, y_m, z_m, ...) are converted to spherical. NaN/inf values are an error.
    """
    path = Path(path)
    try:
        with open(path, encoding="utf-8") as handle:
            header = [h.strip() for h in handle.readline().strip().split(",")]
            body = handle.read()
    except OSError as exc:
        raise CaalError(f"cannot read: {exc.strerror}", path) from exc
    except UnicodeDecodeError as exc:
        raise CaalError("not a text CSV file", path) from exc
    if tuple(header) == SPHERICAL_COLUMNS:
        cartesian = False
    elif tuple(header) == CARTESIAN_COLUMNS:
        cartesian = True
    else:
        raise CaalError(f"unexpected header {','.join(header)!r} (expected {','.join(SPHERICAL_COLUMNS)})", path)
    if not body.strip():
        return np.zeros((0, 5))
    try:
        values = np.loadtxt(body.splitlines(), delimiter=",", dtype=float, ndmin=2)
    except ValueError as exc:
        raise CaalError(f"malformed CSV: {exc}", path) from exc
    if values.shape[1] != 5:
        raise CaalError(f"expected 5 columns, got {values.shape[1]}", path)
    if not np.all(np.isfinite(values)):
        bad = int(np.argwhere(~np.isfinite(values))[0, 0]) + 2
        raise CaalError(f"NaN or inf on line {bad}", path)
    if cartesian:
        values = np.hstack([cartesian_to_spherical(values[:, :3]), values[:, 3:]])
    elif np.any(values[:, 0] < 0):
        raise CaalError("negative range_m", path)
    return values


def read_image_gray(path: str | Path) -> np.ndarray:
    """Decode an image as 8-bit grayscale (H, W); CaalError when it cannot be decoded."""
    data = np.fromfile(str(path), dtype=np.uint8) if Path(path).is_file() else None
    if data is None:
        raise CaalError("image not found", path)
    image = cv2.imdecode(data, cv2.IMREAD_GRAYSCALE) if data.size else None
    if image is None:
        raise CaalError("image cannot be decoded", path)
    return image
