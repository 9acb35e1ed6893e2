"""Written boxes (``LABELS/boxes/<frame_id>.txt``) against a data set's own boxes: average precision per class
(:mod:`caal.boxes.ap`, as the View-of-Delft devkit computes it), in the entire area and the driving corridor."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from caal.boxes.ap import CORRIDOR, SIMILAR, Filter, FrameBoxes, average_precision
from caal.boxes.fit import FittedBox
from caal.errors import CaalError
from caal.io.box_files import kitti_box_line
from caal.io.kitti import read_kitti_rows
from caal.labeling.classes import canonical_class

#: type names the evaluation sets beside a scored class (ignored there, not missed): kept as a data set names them
NEIGHBOURS = frozenset(name for names in SIMILAR.values() for name in names)
#: the classes the View-of-Delft evaluation scores and their IoU thresholds (3D and bird's-eye view)
EVALUATED = (("Car", 0.5), ("Pedestrian", 0.25), ("Cyclist", 0.25))


def level_box(box, instance_id: int = 0) -> FittedBox:
    """A data set's :class:`caal.io.boxes.Box3D` (radar frame) as a level box: its length along its first
    horizontal axis (the one nearest the radar's ground plane after the vertical one is set apart)."""
    vertical = int(np.argmax(np.abs(box.rotation[2, :])))
    length, width = [k for k in range(3) if k != vertical]
    yaw = float(np.arctan2(box.rotation[1, length], box.rotation[0, length]))
    size = np.array([box.size_m[length], box.size_m[width], box.size_m[vertical]], dtype=float)
    # a label the evaluation neither counts nor misses beside a class (a data set's own Van, Person_sitting) is kept
    own = str(box.label).lower()
    name = own if own in NEIGHBOURS else canonical_class(box.label)
    return FittedBox(np.asarray(box.center_m, dtype=float), size, yaw, name, instance_id, 1.0)


def truth_lines(frame, image_size: tuple[int, int]) -> list[str]:
    """KITTI lines of a frame's true boxes (their 2D boxes projected from the 3D ones, occlusion 0, score 1)."""
    camera = frame.rig.camera
    return [kitti_box_line(level_box(b, k + 1), frame.rig.T_cam_radar, camera.camera_matrix, camera.dist_coeffs, image_size)
            for k, b in enumerate(frame.boxes)]


def _rows(lines: list[str]) -> list[dict]:
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "frame.txt"
        path.write_text("".join(line + "\n" for line in lines))
        return read_kitti_rows(path)


def evaluate_boxes(boxes_dir: str | Path, source, frame_ids: list[str], masks_dir: str | Path | None = None) -> dict:
    """``{(area, class, "bev"|"3d"): (AP %, counted true boxes)}`` of the boxes in ``boxes_dir`` against the
    frames' own boxes (``area`` "entire" or "corridor"); frames without a box file count as without boxes. The
    true boxes' 2D boxes need the image's size: the frame's, the camera's, else its masks' (``masks_dir``).
    CaalError when no frame has true boxes."""
    from caal.io.masks import read_frame_masks

    boxes_dir = Path(boxes_dir)
    truth, predicted = [], []
    for frame_id, frame in source.read_frames(frame_ids):
        if isinstance(frame, CaalError) or not frame.boxes:
            continue
        size = frame.image_size or (frame.rig.camera.size if frame.rig.camera.width_px else None)
        if size is None and masks_dir is not None:
            height, width = read_frame_masks(masks_dir, frame.image_id).size
            size = (int(width), int(height))
        if size is None:
            raise CaalError(f"frame {frame_id}: the image's size is known from nothing (no image, camera size or masks)", source.path)
        truth.append(FrameBoxes.from_rows(_rows(truth_lines(frame, size))))
        path = boxes_dir / f"{frame_id}.txt"
        predicted.append(FrameBoxes.from_rows(read_kitti_rows(path) if path.exists() else []))
    if not truth:
        raise CaalError("no frame has true 3D boxes to score the boxes against", source.path)
    out = {}
    for area, flt in (("entire", Filter()), ("corridor", Filter(corridor=CORRIDOR))):
        for name, threshold in EVALUATED:
            for kind in ("bev", "3d"):
                out[(area, name, kind)] = average_precision(truth, predicted, name, threshold, kind, flt)
    return out
