"""Class size priors for 3D boxes: length, width, height (m) and their 1-sigma, per caal class.

Pedestrian and cyclist are the anchor sizes radar and lidar detectors use on KITTI and View-of-Delft
(PointPillars' configurations: 0.8 x 0.6 x 1.73 and 1.76 x 0.6 x 1.73); the car is the mean and spread of the
cars in the tuning frames (Astyx ``astyx/``, 82 cars: 4.19 x 1.79 x 1.56, sigma 0.49 x 0.11 x 0.21; the KITTI
anchor 3.9 x 1.6 is tight around older cars, and aiMotive's highway cars are near 4.7 x 2.0); truck, bus and
motorcycle are near nuScenes' class means. The sigmas are the spread of a class's real sizes, not of the
estimate. ``depth`` is 0.5 for pedestrians, cyclists and motorcycles (a body and limbs, a bike's frame and
rider: returns from all through them; set after seeing the real frames' pedestrians sit 0.3 m too far with 0),
0 for the others (a vehicle's skin: its near faces).

A class can come in more than one size: the car class also holds vans (KITTI's Van class mean, 5.07 x 1.90 x 2.21;
a COCO segmenter's "car" and nuScenes' count them as cars). Each size has a ``weight``, how common it is in the class (car
0.908, van 0.092: KITTI's 28,742 cars and 2,914 vans); the fit tries every size and keeps the one whose cost plus
``-2 ln(weight)`` is lowest, so a van's box needs a mask and points that a car's box fits clearly worse.

A YAML or JSON file overrides or adds classes (``caal label --box-sizes FILE``); a class it names has only the
sizes it gives::

    car: {size: [4.5, 1.8, 1.5], sigma: [0.4, 0.15, 0.15], weight: 0.8,
          alternatives: [{size: [5.5, 2.0, 2.4], weight: 0.2}]}
    pedestrian: [0.8, 0.6, 1.75]          # a size alone keeps the class's sigma (or 20 % of the size)
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from caal.errors import CaalError
from caal.labeling.classes import OTHER, canonical_class


@dataclass(frozen=True)
class SizePrior:
    """A class's box size: ``size_m`` (3,) length, width, height and its 1-sigma ``sigma_m`` (3,); ``depth``: where
    along the box's depth a radar's returns lie, 0 at the face it sees (a car's metal skin) to 0.5 in the middle
    (a pedestrian's or a cyclist's body and limbs)."""

    size_m: tuple[float, float, float]
    sigma_m: tuple[float, float, float]
    depth: float = 0.0
    #: how common this size is in its class (the fit adds -2 ln(weight) to the cost of fitting it)
    weight: float = 1.0
    #: other sizes the class comes in (a car class that holds vans): the fit tries each and keeps the best
    alternatives: tuple["SizePrior", ...] = ()

    def modes(self) -> tuple["SizePrior", ...]:
        """This size and its alternatives (each without alternatives of its own)."""
        return (replace(self, alternatives=()), *self.alternatives)


#: a van in a "car" class: KITTI's Van class mean (5.07 x 1.90 x 2.21, as Frustum PointNets lists it,
#: ``models/model_util.py``), with a spread wide enough for a long one
VAN = SizePrior((5.07, 1.9, 2.21), (0.6, 0.15, 0.3), weight=0.092)

DEFAULT_SIZE_PRIORS: dict[str, SizePrior] = {
    "car": SizePrior((4.2, 1.8, 1.56), (0.5, 0.12, 0.2), weight=0.908, alternatives=(VAN,)),
    "pedestrian": SizePrior((0.8, 0.6, 1.73), (0.2, 0.15, 0.15), 0.5),
    "cyclist": SizePrior((1.76, 0.6, 1.73), (0.25, 0.15, 0.15), 0.5),
    "truck": SizePrior((7.0, 2.5, 3.0), (2.0, 0.3, 0.5)),
    "bus": SizePrior((11.0, 2.9, 3.4), (1.5, 0.2, 0.3)),
    "motorcycle": SizePrior((2.1, 0.8, 1.5), (0.3, 0.2, 0.2), 0.5),
    OTHER: SizePrior((1.0, 1.0, 1.0), (0.7, 0.7, 0.7)),
}


def size_prior(label: str, priors: dict[str, SizePrior] | None = None) -> SizePrior:
    """The prior of a segmenter label or class name (its default class's, ``other`` when unknown)."""
    priors = DEFAULT_SIZE_PRIORS if priors is None else priors
    name = canonical_class(label)
    return priors.get(label, priors.get(name, priors[OTHER] if OTHER in priors else DEFAULT_SIZE_PRIORS[OTHER]))


def _triple(value, what: str, path) -> tuple[float, float, float]:
    try:
        array = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        array = np.zeros(0)
    if array.shape != (3,) or not np.all(np.isfinite(array)) or np.any(array <= 0):
        raise CaalError(f"{what} must be three positive numbers (length, width, height in m), got {value!r}", path)
    return tuple(float(v) for v in array)


def read_size_priors(path: str | Path) -> dict[str, SizePrior]:
    """The default priors with a YAML or JSON file's classes over them (module docstring)."""
    from caal.io.yamlio import read_yaml_mapping

    path = Path(path)
    data = read_yaml_mapping(path)  # YAML reads JSON too
    priors = dict(DEFAULT_SIZE_PRIORS)
    for name, value in data.items():
        name = str(name).lower()
        known = priors.get(name)
        first = _size_entry(value, name, known.sigma_m if known else None, path)
        extra = value.get("alternatives", []) if isinstance(value, dict) else []
        if not isinstance(extra, list):
            raise CaalError(f"{name}: alternatives must be a list of sizes", path)
        depth = known.depth if known else 0.0
        alternatives = tuple(replace(_size_entry(v, f"{name} alternative {k + 1}", None, path), depth=depth) for k, v in enumerate(extra))
        priors[name] = replace(first, depth=depth, alternatives=alternatives)
    return priors


def _size_entry(value, name: str, default_sigma, path) -> SizePrior:
    """One size of a file's class: ``[l, w, h]`` or ``{size, sigma, weight}`` (sigma default: ``default_sigma``,
    else 20 % of the size; weight default 1)."""
    if isinstance(value, dict):
        if "size" not in value:
            raise CaalError(f"{name}: needs size: [length, width, height]", path)
        size = _triple(value["size"], f"{name} size", path)
        sigma = _triple(value["sigma"], f"{name} sigma", path) if "sigma" in value else None
        weight = value.get("weight", 1.0)
        if isinstance(weight, bool) or not isinstance(weight, (int, float)) or not 0 < weight <= 1:
            raise CaalError(f"{name}: weight must be a number in (0, 1], got {weight!r}", path)
    else:
        size, sigma, weight = _triple(value, f"{name} size", path), None, 1.0
    if sigma is None:
        sigma = default_sigma if default_sigma is not None else tuple(0.2 * v for v in size)
    return SizePrior(size, sigma, weight=float(weight))
