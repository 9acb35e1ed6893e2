"""What the data-set sources (View-of-Delft, TJ4DRadSet, Astyx, aiMotive) share: frames by file stem."""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path
from typing import Iterator

from caal.errors import CaalError
from caal.model import IMAGE_SUFFIXES, CameraImage, LabelingFrame, RigCalibration
from caal.sources.base import Source


#: folder -> (its modification time, when it was listed, the names in it): :func:`_names_in`
_LISTINGS: dict[str, tuple[int, int, frozenset[str]]] = {}
#: a listing is trusted only once the folder has not changed for this long before it (file times are coarse)
_QUIET_NS = 1_000_000_000


def _names_in(folder: str) -> frozenset[str]:
    """The names in ``folder`` (empty when it is missing): listed once, again whenever its modification time
    changes or the last listing was taken too soon after a change to be sure it saw it."""
    try:
        changed = os.stat(folder).st_mtime_ns
    except OSError:
        return frozenset()
    cached = _LISTINGS.get(folder)
    if cached is None or cached[0] != changed or cached[1] - changed < _QUIET_NS:
        listed = time.time_ns()
        try:
            names = frozenset(os.listdir(folder))
        except OSError:
            names = frozenset()
        cached = _LISTINGS[folder] = (changed, listed, names)
    return cached[2]


def find_image(folder: Path, stem: str) -> CameraImage | None:
    """The image ``folder/<stem>.jpg|png|jpeg`` (not decoded), or None. The folder is listed once (a frame
    asks twice, and most folders hold every frame's image: a stat per frame, not three)."""
    # file systems that ignore case (macOS, Windows) find "x.JPG" as "x.jpg": ask them, not the listing
    names = _names_in(os.path.abspath(folder)) if os.sep not in stem and sys.platform.startswith("linux") else None
    for suffix in IMAGE_SUFFIXES:
        name = f"{stem}{suffix}"
        if names is None or name in names:
            path = folder / name
            if path.exists():  # a dangling link is no image
                return CameraImage(stem, None, path=path)
    return None


class DatasetSource(Source):
    """A data set of frames named by file stem, each with its own calibration.

    Subclasses implement :meth:`frame_ids` and :meth:`read_frame`; ``--calibration`` replaces the data
    set's own calibration (its camera defaulting to the frame's).
    """

    def read_frame(self, frame_id: str) -> LabelingFrame:
        raise NotImplementedError

    def read_frames(self, frame_ids: list[str]) -> Iterator[tuple[str, LabelingFrame | CaalError]]:
        for frame_id in frame_ids:
            try:
                yield frame_id, self._with_override(self.read_frame(frame_id))
            except CaalError as exc:
                yield frame_id, exc

    def _with_override(self, frame: LabelingFrame) -> LabelingFrame:
        override = self.options.calibration
        if override is not None:
            frame.rig = RigCalibration(override.camera or frame.rig.camera, override.T_cam_radar, override.covariance, override.source, override.time_offset_s)
        return frame

    def image_of(self, frame_id: str) -> CameraImage | None:
        """The frame's image (not decoded), its ``frame_id`` the frame's, or None."""
        raise NotImplementedError

    def mask_images(self) -> Iterator[CameraImage]:
        for frame_id in self.frame_ids():
            image = self.image_of(frame_id)
            if image is not None:
                yield image

    def frame_image(self, frame_id: str) -> tuple[CameraImage | None, tuple[int, int] | None]:
        """The frame's image and its size read from the header (None, None without an image)."""
        image = self.image_of(frame_id)
        return image, (None if image is None else image.size())
