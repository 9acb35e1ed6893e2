"""The class map: segmenter labels -> caal's classes, with fixed ids (``classes.json``).

The ids are the same for every run and batch. A mask label is looked up case-insensitively (``_`` and
``-`` read as spaces) among the aliases; a label the map does not know keeps its instance under class
``other``. ``caal label --classes FILE`` replaces the map with a YAML or JSON file::

    classes: [car, pedestrian, cyclist, truck]     # ids 1, 2, 3, 4; "other" is appended when missing
    aliases: {person: pedestrian, bicycle: cyclist, van: car}
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from caal.errors import CaalError

OTHER = "other"
DEFAULT_CLASSES = ("car", "pedestrian", "cyclist", "truck", "bus", "motorcycle", OTHER)
#: COCO thing classes (Mask2Former), View-of-Delft, Astyx and aiMotive names -> caal classes
DEFAULT_ALIASES = {
    "person": "pedestrian",
    "people": "pedestrian",
    "bicycle": "cyclist",
    "bicyclist": "cyclist",
    "rider": "cyclist",
    "van": "car",
    "suv": "car",
    "trailer": "truck",
    "motorbike": "motorcycle",
    "motor": "motorcycle",
    "motorcyclist": "motorcycle",
    "moped scooter": "motorcycle",
    "scooter": "motorcycle",
}


def normalise(label: str) -> str:
    return " ".join(str(label).lower().replace("_", " ").replace("-", " ").split())


@lru_cache(maxsize=4096)  # a few dozen labels, asked for every mask of every frame
def canonical_class(label: str) -> str:
    """The default class a segmenter label names (``other`` when none): what its physical size is looked up by,
    whatever class map the labels are written with."""
    name = normalise(label)
    name = DEFAULT_ALIASES.get(name, name)
    return name if name in DEFAULT_CLASSES else OTHER


@dataclass
class ClassMap:
    """Class names (id = position + 1; 0 is unlabeled) and label aliases.

    Attributes
    ----------
    classes : class names in id order, ``other`` among them
    aliases : normalised segmenter label -> class name
    """

    classes: list[str] = field(default_factory=lambda: list(DEFAULT_CLASSES))
    aliases: dict[str, str] = field(default_factory=lambda: dict(DEFAULT_ALIASES))

    def __post_init__(self):
        self.classes = [normalise(c) for c in self.classes]
        if OTHER not in self.classes:
            self.classes.append(OTHER)
        self._ids = {name: k for k, name in enumerate(self.classes, start=1)}
        self._known: dict[str, int] = {}  # label -> id, as class_id has found it
        self.aliases = {normalise(k): normalise(v) for k, v in self.aliases.items()}
        unknown = sorted({v for v in self.aliases.values() if v not in self._ids})
        if unknown:
            raise CaalError(f"aliases map to classes that are not listed: {', '.join(unknown)}")

    def class_id(self, label: str) -> int:
        """The id of a segmenter label; unknown labels are ``other``."""
        known = self._known.get(label)
        if known is None:  # a few dozen labels, asked for every mask of every frame
            name = normalise(label)
            name = self.aliases.get(name, name)
            known = self._known[label] = self._ids.get(name, self._ids[OTHER])
        return known

    def class_ids(self, labels: list[str]) -> np.ndarray:
        """(M,) uint16 ids of M labels."""
        return np.array([self.class_id(label) for label in labels], dtype=np.uint16)

    def names_by_id(self) -> dict[int, str]:
        """``{0: "unlabeled", 1: ..., K: ...}`` (``classes.json``)."""
        return {0: "unlabeled"} | {k: name for name, k in self._ids.items()}


def read_class_map(path: str | Path) -> ClassMap:
    """A class map from YAML or JSON ``{classes: [...], aliases: {label: class}}``."""
    from caal.io.yamlio import read_yaml_mapping

    data = read_yaml_mapping(path)  # JSON is YAML
    classes = data.get("classes")
    aliases = data.get("aliases", {})
    if not isinstance(classes, list) or not classes or not all(isinstance(c, str) and c.strip() for c in classes):
        raise CaalError("'classes' must be a non-empty list of names", path)
    if not isinstance(aliases, dict):
        raise CaalError("'aliases' must map segmenter labels to class names", path)
    if len({normalise(c) for c in classes}) != len(classes):
        raise CaalError("class names repeat", path)
    try:
        return ClassMap(list(classes), {str(k): str(v) for k, v in aliases.items()})
    except CaalError as exc:
        raise CaalError(exc.reason, path) from exc


def instance_class_names(class_id: np.ndarray, instance_id: np.ndarray, names_by_id: dict[int, str]) -> dict[int, str]:
    """``{instance id: class name}`` of a frame's labels (N,) and (N,): the class most of the instance's points
    carry (the lowest class id among ties), ``other`` for an id ``names_by_id`` lacks; instance 0 left out."""
    instance, classes = np.asarray(instance_id, dtype=np.int64), np.asarray(class_id, dtype=np.int64)
    labeled = instance > 0
    if not labeled.any():
        return {}
    pairs, counts = np.unique(np.column_stack([instance[labeled], classes[labeled]]), axis=0, return_counts=True)
    pairs = pairs[np.lexsort((pairs[:, 1], -counts, pairs[:, 0]))]  # per instance: most points first, then lowest class
    first = np.concatenate([[True], pairs[1:, 0] != pairs[:-1, 0]])
    return {int(key): names_by_id.get(int(value), OTHER) for key, value in pairs[first]}
