"""Session and recording folders: ``camera.yaml``, ``images/<stamp_ns>.*``, ``radar/<stamp_ns>.csv``.

A calibration **session** adds ``target.yaml`` (else caal's default board) and optionally ``poses.csv``
(``pose_id,start_ns,end_ns``; without it the still windows are found from the data). A **recording**
for labeling is the same layout without poses; its frames pair each radar scan with the nearest image.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterable, Iterator

import numpy as np

from caal.errors import CaalError
from caal.io.camera_info import read_camera_info
from caal.io.poses import read_pose_windows
from caal.io.radar_csv import read_radar_csv
from caal.io.target import read_target
from caal.model import IMAGE_SUFFIXES, CameraImage, CameraModel, PoseWindow, RadarScan
from caal.sources import SOURCES
from caal.sources.base import StreamSource


def stamped_files(folder: Path, suffixes: tuple[str, ...]) -> dict[int, Path]:
    """``{stamp_ns: path}`` of the files named ``<integer>.<suffix>`` in ``folder`` (sorted by stamp)."""
    if not folder.is_dir():
        raise CaalError("folder not found", folder)
    stamped: dict[int, Path] = {}
    for path in folder.iterdir():
        if path.suffix.lower() not in suffixes or path.name.startswith("."):  # hidden: macOS ._ files, temporaries
            continue
        try:
            stamp = int(path.stem)
        except ValueError as exc:
            raise CaalError("file name is not an integer nanosecond stamp", path) from exc
        if stamp in stamped:
            raise CaalError(f"two files share the stamp {stamp}: {stamped[stamp].name} and {path.name}", folder)
        stamped[stamp] = path
    if not stamped:
        raise CaalError(f"no {'/'.join(suffixes)} files", folder)
    return dict(sorted(stamped.items()))


def _select(files: dict[int, Path], stamps: Iterable[int] | None) -> list[tuple[int, Path]]:
    if stamps is None:
        return list(files.items())
    wanted = sorted(set(int(s) for s in stamps))
    missing = [s for s in wanted if s not in files]
    if missing:
        raise CaalError(f"no file with stamp {missing[0]}")
    return [(s, files[s]) for s in wanted]


@SOURCES.register
class FolderSource(StreamSource):
    name = "recording"
    aliases = ("session",)
    summary = "a session or recording folder: camera.yaml, images/<stamp_ns>.*, radar/<stamp_ns>.csv [, target.yaml, poses.csv]"

    def __init__(self, path, options=None):
        super().__init__(path, options)
        if not self.path.is_dir():
            raise CaalError("session folder not found", self.path)
        self._images: dict[int, Path] | None = None
        self._radar: dict[int, Path] | None = None

    @classmethod
    def detect(cls, path: Path) -> bool:
        # radar/, or one folder per radar of a rig (radar_front/, radar_left/, ... named with --radar-dir)
        radar = path.is_dir() and any(p.is_dir() for p in path.glob("radar*"))
        return radar and ((path / "images").is_dir() or (path / "camera.yaml").exists())

    camera_hint = "camera.yaml not found in the folder; pass --camera camera.yaml"

    def camera(self) -> CameraModel | None:
        if self.options.camera is not None:
            return self.options.camera
        path = self.path / "camera.yaml"
        return read_camera_info(path) if path.exists() else None

    def target(self):
        if self.options.target is not None:
            return self.options.target
        path = self.path / "target.yaml"
        return read_target(path) if path.exists() else None

    def pose_windows(self) -> list[PoseWindow] | None:
        if self.options.poses is not None:
            return super().pose_windows()
        path = self.path / "poses.csv"
        return read_pose_windows(path) if path.exists() else None

    def _image_files(self) -> dict[int, Path]:
        if self._images is None:
            self._images = stamped_files(self.path / "images", IMAGE_SUFFIXES)
        return self._images

    def _radar_files(self) -> dict[int, Path]:
        if self._radar is None:
            self._radar = stamped_files(self.path / self.options.radar_dir, (".csv",))
        return self._radar

    def image_stamps(self) -> np.ndarray:
        return np.fromiter(self._image_files(), dtype=np.int64)

    def scan_stamps(self) -> np.ndarray:
        return np.fromiter(self._radar_files(), dtype=np.int64)

    def images(self, stamps: Iterable[int] | None = None) -> Iterator[CameraImage]:
        for stamp, path in _select(self._image_files(), stamps):
            yield CameraImage(str(stamp), stamp, path=path)

    def scans(self, stamps: Iterable[int] | None = None) -> Iterator[RadarScan]:
        for _, path in _select(self._radar_files(), stamps):
            yield read_radar_csv(path)

    def frame_inputs(self, frame_id: str) -> list[Path]:
        image = self._image_files().get(int(self.image_id_of(frame_id)))
        return [self._radar_files()[int(frame_id)], self.path / "camera.yaml"] + ([image] if image is not None else [])

    def image_size(self, stamp_ns: int) -> tuple[int, int] | None:
        path = self._image_files().get(int(stamp_ns))
        return None if path is None else CameraImage(str(stamp_ns), stamp_ns, path=path).size()
