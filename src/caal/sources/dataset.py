"""What the data-set sources (View-of-Delft, TJ4DRadSet, Astyx, aiMotive) share: frames by file stem."""

from __future__ import annotations

from pathlib import Path
from typing import Iterator

from caal.errors import CaalError
from caal.model import IMAGE_SUFFIXES, CameraImage, LabelingFrame, RigCalibration
from caal.sources.base import Source


def find_image(folder: Path, stem: str) -> CameraImage | None:
    """The image ``folder/<stem>.jpg|png|jpeg`` (not decoded), or None."""
    for suffix in IMAGE_SUFFIXES:
        path = folder / f"{stem}{suffix}"
        if path.exists():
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
