"""SemanticKITTI-style labels: ``<frame_id>.label`` (uint32 LE per point), classes.json, sidecars."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from caal.errors import CaalError
from caal.io.atomic import write_bytes_atomic, write_text_atomic


def write_label_file(path: str | Path, packed: np.ndarray) -> None:
    write_bytes_atomic(path, np.asarray(packed, dtype="<u4").tobytes())


def read_label_file(path: str | Path, num_points: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Read a .label file -> (class_id (N,) uint16, instance_id (N,) uint16)."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError as exc:
        raise CaalError("label file not found", path) from exc
    if len(data) % 4:
        raise CaalError(f"size {len(data)} bytes is not a whole number of uint32 labels", path)
    packed = np.frombuffer(data, dtype="<u4")
    if num_points is not None and len(packed) != num_points:
        raise CaalError(f"{len(packed)} labels for {num_points} points", path)
    return (packed & 0xFFFF).astype(np.uint16), (packed >> 16).astype(np.uint16)


def write_classes_json(path: str | Path, class_ids: dict[str, int]) -> None:
    """``{"0": "unlabeled", "1": "car", ...}``: class id -> name."""
    mapping = {"0": "unlabeled"} | {str(v): k for k, v in sorted(class_ids.items(), key=lambda kv: kv[1])}
    write_text_atomic(path, json.dumps(mapping, indent=2) + "\n")


def read_classes_json(path: str | Path) -> dict[int, str]:
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
        return {int(k): str(v) for k, v in data.items()}
    except FileNotFoundError as exc:
        raise CaalError("classes.json not found", path) from exc
    except (OSError, ValueError, AttributeError) as exc:
        raise CaalError(f"malformed classes.json: {exc}", path) from exc


def sidecar(labels, masks) -> dict:
    """Per-instance statistics of one labeled frame: points, score, how many each stage added/removed."""
    instances = []
    for j, instance_id in enumerate(masks.ids):
        here = labels.instance_index == j
        instances.append(
            {
                "id": int(instance_id),
                "label": masks.labels[j],
                "score": float(masks.scores[j]),
                "points": int(here.sum()),
                "points_coarse": int((here & (labels.stage == 1)).sum()),
                "points_completed": int((here & (labels.stage == 2)).sum()),
            }
        )
    return {
        "num_points": int(len(labels.stage)),
        "points_in_image": int(labels.valid.sum()),
        "points_labeled": int((labels.stage > 0).sum()),
        "points_removed_by_filter": int(labels.removed.sum()),
        "instances": instances,
    }
