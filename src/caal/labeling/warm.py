"""A tiny frame labeled once before a batch forks its workers, so that every worker inherits the compiled
kernels (:mod:`caal.jit`) instead of loading them itself (numba's first call in a process costs ~0.5 s).

``python -m caal.labeling.warm`` labels it with every labeling method: a machine's first run compiles the kernels
into numba's cache (~10 s), which ``caal demo`` has done in another process while it simulates and calibrates."""

from __future__ import annotations

import numpy as np

from caal.errors import CaalError
from caal.io.masks import InstanceMasks, encode_masks_json, masks_from_entries
from caal.model import CameraModel, LabelingFrame, RadarScan, RigCalibration

#: (width, height) of the tiny image; its camera looks along the radar's z axis (T_cam_radar = identity)
_SIZE = (32, 24)


def tiny_frame() -> tuple[LabelingFrame, InstanceMasks]:
    """A 32 x 24 image with an 8 x 8 car mask (and a small person mask far from it) and seven points: on the car's
    mask near each other, one just off its edge (a 3D neighbour), one far behind it (background), one outside the
    image."""
    width, height = _SIZE
    camera = CameraModel(np.array([[40.0, 0.0, 16.0], [0.0, 40.0, 12.0], [0.0, 0.0, 1.0]]), np.zeros(5), width, height, "warm")
    xyz = np.array([[0.0, 0.0, 5.0], [0.1, 0.0, 5.0], [0.0, 0.1, 5.1], [0.55, 0.0, 5.0], [0.1, 0.1, 5.2], [0.0, 0.0, 40.0], [3.0, 0.0, 5.0]])
    scan = RadarScan.from_cartesian("warm", None, xyz, velocity_mps=np.zeros(len(xyz)), strength=np.ones(len(xyz)), strength_kind="rcs_dbsm")
    car, person = np.zeros((height, width), dtype=np.uint8), np.zeros((height, width), dtype=np.uint8)
    car[8:16, 12:20] = 1
    person[2:6, 2:6] = 1
    masks = masks_from_entries(encode_masks_json([car, person], [1, 2], ["car", "pedestrian"], [0.9, 0.8]), _SIZE)
    frame = LabelingFrame("warm", scan, RigCalibration(camera, np.eye(4)), "warm", _SIZE)
    return frame, masks


def warm_up(method, config, class_map) -> None:
    """Label :func:`tiny_frame` with ``method`` (a :class:`caal.labeling.methods.LabelingMethod`), and load the
    grids' radix sort, which only scans of thousands of points reach. A setting that the tiny frame does not suit
    only leaves the kernels to the workers: the batch's own frames decide."""
    from caal.labeling.robust_kernels import warm_radix_order

    frame, masks = tiny_frame()
    try:
        method.label(frame, masks, config, class_map)
    except CaalError:
        pass
    warm_radix_order()  # the grids' sort of large scans


def warm_every_method() -> None:
    """:func:`warm_up` with every registered labeling method at its default settings."""
    from caal.labeling.classes import ClassMap
    from caal.labeling.methods import LABELING_METHODS

    for name in LABELING_METHODS.names():
        method = LABELING_METHODS.get(name)()
        warm_up(method, method.config(), ClassMap())


if __name__ == "__main__":
    warm_every_method()
