"""View-of-Delft radar layout (``--format vod``) and TJ4DRadSet's variant of it (``--format tj4d``).

``DATASET`` is the folder with ``velodyne/<id>.bin``, ``calib/<id>.txt`` and ``image_2/<id>.jpg|png``
(View-of-Delft: ``radar/training``). Points are little-endian float32: View-of-Delft N x 7
``[x, y, z, RCS, v_r, v_r_compensated, time]``, TJ4DRadSet N x 8 ``[x, y, z, v_r, range, power, alpha,
beta]``. A file's size cannot tell 7 from 8 columns, but TJ4DRadSet's 5th column is the range of
``x, y, z``: detection reads the first frames and checks that.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from caal.errors import CaalError
from caal.geometry import invert_transform
from caal.io.atomic import read_whole_file
from caal.io.kitti import read_kitti_boxes, read_kitti_calib, require_matrix
from caal.model import CameraModel, LabelingFrame, RadarScan, RigCalibration
from caal.sources import SOURCES
from caal.sources.dataset import DatasetSource, find_image

#: a TJ4DRadSet file's range column agrees with |xyz| to float32 precision; this is generous
_RANGE_TOLERANCE = 1e-3
#: frames read to tell the two layouts apart
_DETECTION_FRAMES = 3


def read_bytes(path: Path) -> bytes:
    try:
        return read_whole_file(path)
    except FileNotFoundError as exc:
        raise CaalError("point file not found", path) from exc
    except OSError as exc:
        raise CaalError(f"cannot read: {exc.strerror}", path) from exc


def points_from_bytes(raw: bytes, columns: int, path: Path) -> np.ndarray:
    """(N, columns) float64 from little-endian float32 bytes; CaalError on a ragged size or NaN."""
    if len(raw) % (4 * columns):
        raise CaalError(f"file size {len(raw)} bytes is not a whole number of {columns}-float points", path)
    points = np.frombuffer(raw, dtype="<f4").reshape(-1, columns).astype(np.float64)
    if not np.all(np.isfinite(points)):
        row = int(np.argwhere(~np.isfinite(points))[0, 0])
        raise CaalError(f"NaN or inf in point {row}", path)
    return points


#: points a frame's layout check reads (a View-of-Delft velocity equal to the range at all of them does not happen)
_LAYOUT_CHECK_POINTS = 64


def _range_column_matches(raw: bytes) -> bool | None:
    """Whether the bytes read as N x 8 floats have a 5th column equal to |xyz| at their first points (None: cannot tell)."""
    if len(raw) == 0 or len(raw) % 32:
        return False if len(raw) else None
    points = np.frombuffer(raw, dtype="<f4", count=8 * min(len(raw) // 32, _LAYOUT_CHECK_POINTS)).reshape(-1, 8).astype(np.float64)
    norm = np.linalg.norm(points[:, :3], axis=1)
    with np.errstate(invalid="ignore"):
        return bool(np.all(np.abs(points[:, 4] - norm) <= _RANGE_TOLERANCE * np.maximum(norm, 1.0)))


def looks_like_tj4d(root: Path) -> bool | None:
    """True for TJ4DRadSet points, False for View-of-Delft, None when the first frames cannot tell."""
    for path in sorted((root / "velodyne").glob("*.bin"))[:_DETECTION_FRAMES]:
        verdict = _range_column_matches(path.read_bytes())
        if verdict is not None:
            return verdict
    return None


@SOURCES.register
class VodSource(DatasetSource):
    name = "vod"
    summary = "View-of-Delft radar layout: velodyne/*.bin N x 7, calib/*.txt, image_2/"
    columns = 7

    def __init__(self, path, options=None):
        super().__init__(path, options)
        if not (self.path / "velodyne").is_dir():
            raise CaalError("not a View-of-Delft style folder (no velodyne/)", self.path)
        labels_dir = self.options.labels_dir
        candidates = [Path(labels_dir)] if labels_dir else [self.path / "label_2", self.path.parent.parent / "lidar" / self.path.name / "label_2"]
        self.labels_dir = next((c for c in candidates if c.is_dir() and any(c.glob("*.txt"))), None)

    @classmethod
    def detect(cls, path: Path) -> bool:
        return (path / "velodyne").is_dir() and looks_like_tj4d(path) is not (cls.columns == 7)

    def frame_ids(self) -> list[str]:
        return sorted(p.stem for p in (self.path / "velodyne").glob("*.bin"))

    def image_of(self, frame_id: str):
        return find_image(self.path / "image_2", frame_id)

    def frame_inputs(self, frame_id: str) -> list[Path]:
        image = self.image_of(frame_id)
        return [self.path / "velodyne" / f"{frame_id}.bin", self.path / "calib" / f"{frame_id}.txt"] + ([image.path] if image else [])

    def _scan(self, frame_id: str, points: np.ndarray, path: Path) -> RadarScan:
        return RadarScan.from_cartesian(
            frame_id, None, points[:, :3], velocity_mps=points[:, 4], velocity_compensated_mps=points[:, 5],
            strength=points[:, 3], strength_kind="rcs_dbsm", source=str(path),
        )

    def read_frame(self, frame_id: str) -> LabelingFrame:
        path = self.path / "velodyne" / f"{frame_id}.bin"
        raw = read_bytes(path)
        points = points_from_bytes(raw, self.columns, path)
        if len(points) and _range_column_matches(raw) is (self.columns == 7):
            other = "tj4d" if self.columns == 7 else "vod"
            raise CaalError(f"the points do not fit the {self.name} layout (column 5 {'is' if other == 'tj4d' else 'is not'} the range of x, y, z); is this --format {other}?", path)
        calib_path = self.path / "calib" / f"{frame_id}.txt"
        rows = read_kitti_calib(calib_path)
        projection = require_matrix(rows, "P2", (3, 4), calib_path)
        T_cam_radar = np.eye(4)
        T_cam_radar[:3] = require_matrix(rows, "Tr_velo_to_cam", (3, 4), calib_path)
        image, size = self.frame_image(frame_id)
        # images are rectified: K only, no distortion
        camera = CameraModel(projection[:, :3].copy(), np.zeros(5), *(size or (0, 0)), "image_2")
        boxes = []
        if self.labels_dir is not None and (self.labels_dir / f"{frame_id}.txt").exists():
            T_radar_cam = invert_transform(T_cam_radar)
            boxes = [b.transformed(T_radar_cam) for b in read_kitti_boxes(self.labels_dir / f"{frame_id}.txt")]
        rig = RigCalibration(camera, T_cam_radar, None, calib_path)
        return LabelingFrame(frame_id, self._scan(frame_id, points, path), rig, frame_id, size, image, boxes)


@SOURCES.register
class Tj4dSource(VodSource):
    name = "tj4d"
    summary = "TJ4DRadSet: the View-of-Delft layout with velodyne/*.bin N x 8 [x y z v_r range power alpha beta]"
    columns = 8

    def _scan(self, frame_id: str, points: np.ndarray, path: Path) -> RadarScan:
        return RadarScan.from_cartesian(
            frame_id, None, points[:, :3], velocity_mps=points[:, 3], strength=points[:, 5], strength_kind="power_db", source=str(path)
        )
