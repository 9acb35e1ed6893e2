"""Dataset readers (``--format vod | tj4d | astyx``), all yielding :class:`RadarFrame`.

Labeling needs an image's size, not its pixels: readers take it from the image header (Pillow reads
only the header) and never decode images.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from caal.errors import CaalError
from caal.geometry import invert_transform
from caal.io.atomic import read_json
from caal.io.boxes import Box3D
from caal.io.kitti import read_kitti_calib, require_matrix

FORMATS = ("vod", "tj4d", "astyx")


@dataclass
class RadarFrame:
    """One radar scan with what labeling needs.

    Attributes
    ----------
    xyz_radar_m : (N, 3) points, radar frame
    rcs_dbsm : (N,) RCS (Astyx: its ``Mag`` column, TJ4DRadSet: ``power``; neither is calibrated dBsm)
    velocity_mps : (N,) radial (Doppler) velocity
    velocity_compensated_mps : (N,) ego-motion-compensated radial velocity, or None
    camera_matrix : (3, 3); dist_coeffs : (5,); T_cam_radar : (4, 4)
    image_size : (width, height) or None when the frame has no image
    boxes : ground-truth boxes in the radar frame (empty when the data set has none)
    """

    frame_id: str
    xyz_radar_m: np.ndarray
    rcs_dbsm: np.ndarray
    velocity_mps: np.ndarray
    velocity_compensated_mps: np.ndarray | None
    camera_matrix: np.ndarray
    dist_coeffs: np.ndarray
    T_cam_radar: np.ndarray
    image_size: tuple[int, int] | None = None
    stamp_ns: int | None = None
    boxes: list[Box3D] = field(default_factory=list)
    source: Path | None = None

    @property
    def num_points(self) -> int:
        return len(self.xyz_radar_m)


def _image_size(folder: Path, frame_id: str) -> tuple[int, int] | None:
    from PIL import Image, UnidentifiedImageError

    for suffix in (".jpg", ".png", ".jpeg"):
        path = folder / f"{frame_id}{suffix}"
        if path.exists():
            try:
                with Image.open(path) as image:  # reads the header only
                    return image.size
            except (OSError, UnidentifiedImageError) as exc:
                raise CaalError("image header cannot be read", path) from exc
    return None


def _read_points_bin(path: Path, columns: int) -> np.ndarray:
    try:
        raw = path.read_bytes()
    except FileNotFoundError as exc:
        raise CaalError("point file not found", path) from exc
    except OSError as exc:
        raise CaalError(f"cannot read: {exc.strerror}", path) from exc
    if len(raw) % (4 * columns):
        raise CaalError(f"file size {len(raw)} bytes is not a whole number of {columns}-float points", path)
    data = np.frombuffer(raw, dtype="<f4")
    points = data.reshape(-1, columns).astype(np.float64)
    if not np.all(np.isfinite(points)):
        row = int(np.argwhere(~np.isfinite(points))[0, 0])
        raise CaalError(f"NaN or inf in point {row}", path)
    return points


def _kitti_boxes_cam(path: Path) -> list[Box3D]:
    """KITTI label rows (camera frame: h w l, x y z of the bottom centre, rotation_y)."""
    boxes = []
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except OSError as exc:
        raise CaalError(f"cannot read labels: {exc}", path) from exc
    for number, line in enumerate(lines, start=1):
        parts = line.split()
        if not parts or parts[0] == "DontCare":
            continue
        if len(parts) < 15:
            raise CaalError(f"line {number}: expected at least 15 KITTI fields", path)
        try:
            h, w, l, x, y, z, ry = (float(v) for v in parts[8:15])
        except ValueError as exc:
            raise CaalError(f"line {number}: fields are not numbers", path) from exc
        c, s = np.cos(ry), np.sin(ry)
        rotation = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])  # box axes: length, height, width
        boxes.append(Box3D(np.array([x, y - h / 2, z]), np.array([l, h, w]), rotation, parts[0]))
    return boxes


class VodReader:
    """View-of-Delft radar layout (``radar/training``); ``columns=8`` reads TJ4DRadSet's N x 8 variant."""

    def __init__(self, root: str | Path, columns: int = 7, labels_dir: str | Path | None = None):
        self.root = Path(root)
        self.columns = columns
        if not (self.root / "velodyne").is_dir():
            raise CaalError("not a View-of-Delft style folder (no velodyne/)", self.root)
        candidates = [Path(labels_dir)] if labels_dir else [self.root / "label_2", self.root.parent.parent / "lidar" / self.root.name / "label_2"]
        self.labels_dir = next((c for c in candidates if c.is_dir() and any(c.glob("*.txt"))), None)

    def frame_ids(self) -> list[str]:
        return sorted(p.stem for p in (self.root / "velodyne").glob("*.bin"))

    def read(self, frame_id: str) -> RadarFrame:
        path = self.root / "velodyne" / f"{frame_id}.bin"
        points = _read_points_bin(path, self.columns)
        calib_path = self.root / "calib" / f"{frame_id}.txt"
        rows = read_kitti_calib(calib_path)
        projection = require_matrix(rows, "P2", (3, 4), calib_path)
        T_cam_radar = np.eye(4)
        T_cam_radar[:3] = require_matrix(rows, "Tr_velo_to_cam", (3, 4), calib_path)
        if self.columns == 7:  # x y z RCS v_r v_r_compensated time
            rcs, velocity, compensated = points[:, 3], points[:, 4], points[:, 5]
        else:  # TJ4DRadSet: x y z v_r range power alpha beta
            rcs, velocity, compensated = points[:, 5], points[:, 3], None
        boxes = []
        if self.labels_dir is not None and (self.labels_dir / f"{frame_id}.txt").exists():
            T_radar_cam = invert_transform(T_cam_radar)
            boxes = [b.transformed(T_radar_cam) for b in _kitti_boxes_cam(self.labels_dir / f"{frame_id}.txt")]
        return RadarFrame(
            frame_id,
            points[:, :3].copy(),
            rcs.copy(),
            velocity.copy(),
            None if compensated is None else compensated.copy(),
            projection[:, :3].copy(),
            np.zeros(5),
            T_cam_radar,
            _image_size(self.root / "image_2", frame_id),
            boxes=boxes,
            source=path,
        )


class AstyxReader:
    """Astyx HiRes2019 native layout: radar_6455/*.txt, calibration/*.json, camera_front/, groundtruth_obj3d/."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        if not (self.root / "radar_6455").is_dir():
            raise CaalError("not an Astyx folder (no radar_6455/)", self.root)

    def frame_ids(self) -> list[str]:
        return sorted(p.stem for p in (self.root / "radar_6455").glob("*.txt"))

    def read(self, frame_id: str) -> RadarFrame:
        path = self.root / "radar_6455" / f"{frame_id}.txt"
        try:
            lines = [line for line in path.read_text(encoding="utf-8").splitlines() if line.strip()]  # files start blank
            header = lines[0].split() if lines else []
            points = np.loadtxt(lines[1:], dtype=float, ndmin=2) if len(lines) > 1 else np.zeros((0, 5))
        except FileNotFoundError as exc:
            raise CaalError("point file not found", path) from exc
        except (OSError, ValueError, UnicodeDecodeError) as exc:
            raise CaalError(f"malformed point file: {exc}", path) from exc
        if header[:5] != ["X", "Y", "Z", "V_r", "Mag"]:
            raise CaalError(f"unexpected header {' '.join(header)!r} (expected X Y Z V_r Mag)", path)
        if points.shape[1] != 5:
            raise CaalError(f"expected 5 columns, got {points.shape[1]}", path)
        if not np.all(np.isfinite(points)):
            raise CaalError(f"NaN or inf in point {int(np.argwhere(~np.isfinite(points))[0, 0])}", path)
        calib_path = self.root / "calibration" / f"{frame_id}.json"
        calib = read_json(calib_path, "calibration")
        try:
            sensors = {s["sensor_uid"]: s["calib_data"] for s in calib["sensors"]}
            camera = sensors["camera_front"]
            T_radar_cam = np.asarray(camera["T_to_ref_COS"], dtype=float)  # sensor -> reference (radar)
            camera_matrix = np.asarray(camera["K"], dtype=float)
        except (KeyError, TypeError, ValueError) as exc:
            raise CaalError(f"calibration lacks camera_front K / T_to_ref_COS ({exc})", calib_path) from exc
        if T_radar_cam.shape != (4, 4) or camera_matrix.shape != (3, 3) or not np.all(np.isfinite(T_radar_cam)):
            raise CaalError("camera_front K must be 3x3 and T_to_ref_COS 4x4, finite", calib_path)
        boxes = []
        truth_path = self.root / "groundtruth_obj3d" / f"{frame_id}.json"
        if truth_path.exists():
            for obj in read_json(truth_path, "ground truth").get("objects", []):
                w, x, y, z = obj["orientation_quat"]
                boxes.append(
                    Box3D(
                        np.asarray(obj["center3d"], dtype=float),
                        np.asarray(obj["dimension3d"], dtype=float),  # l w h along the box x y z
                        Rotation.from_quat([x, y, z, w]).as_matrix(),
                        str(obj["classname"]),
                    )
                )
        return RadarFrame(
            frame_id,
            points[:, :3].copy(),
            points[:, 4].copy(),
            points[:, 3].copy(),
            None,
            camera_matrix,
            np.zeros(5),
            invert_transform(T_radar_cam),
            _image_size(self.root / "camera_front", frame_id),
            boxes=boxes,
            source=path,
        )


def open_dataset(root: str | Path, fmt: str, labels_dir: str | Path | None = None):
    """A reader with ``frame_ids()`` and ``read(frame_id)`` for ``fmt`` in :data:`FORMATS`."""
    if fmt == "vod":
        return VodReader(root, 7, labels_dir)
    if fmt == "tj4d":
        return VodReader(root, 8, labels_dir)
    if fmt == "astyx":
        return AstyxReader(root)
    raise CaalError(f"unknown dataset format {fmt!r} (known: {', '.join(FORMATS)})")
