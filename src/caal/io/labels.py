"""SemanticKITTI-style labels: ``<frame_id>.label`` (uint32 LE per point), classes.json, sidecars."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from caal.errors import CaalError
from caal.io.atomic import write_bytes_atomic


def pack_labels(class_id: np.ndarray, instance_id: np.ndarray) -> np.ndarray:
    """(N,) uint32 SemanticKITTI labels: class id in the lower 16 bits, instance id in the upper 16."""
    return (np.asarray(instance_id).astype(np.uint32) << 16) | np.asarray(class_id).astype(np.uint32)


def write_label_file(path: str | Path, packed: np.ndarray) -> None:
    write_bytes_atomic(path, np.asarray(packed, dtype="<u4").tobytes())


def _read_per_point(path: str | Path, dtype: str, what: str, values: str, num_points: int | None) -> np.ndarray:
    """One 4-byte little-endian ``dtype`` value per point from ``path``; CaalError naming the file when it is
    missing, unreadable, not a whole number of values, or of another length than ``num_points``."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError as exc:
        raise CaalError(f"{what} file not found", path) from exc
    except OSError as exc:
        raise CaalError(f"cannot read: {exc.strerror}", path) from exc
    if len(data) % 4:
        raise CaalError(f"size {len(data)} bytes is not a whole number of {np.dtype(dtype).name} {values}", path)
    array = np.frombuffer(data, dtype=dtype)
    if num_points is not None and len(array) != num_points:
        raise CaalError(f"{len(array)} {values} for {num_points} points", path)
    return array


def read_label_file(path: str | Path, num_points: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Read a .label file -> (class_id (N,) uint16, instance_id (N,) uint16)."""
    packed = _read_per_point(path, "<u4", "label", "labels", num_points)
    return (packed & 0xFFFF).astype(np.uint16), (packed >> 16).astype(np.uint16)


def write_confidence_file(path: str | Path, confidence: np.ndarray) -> None:
    """``<frame_id>.conf``: one little-endian float32 per point in [0, 1], the probability that its label is right."""
    write_bytes_atomic(path, np.clip(np.asarray(confidence, dtype="<f4"), 0.0, 1.0).tobytes())


def read_confidence_file(path: str | Path, num_points: int | None = None) -> np.ndarray:
    """Read a .conf file -> (N,) float32 in [0, 1]."""
    confidence = _read_per_point(path, "<f4", "confidence", "confidences", num_points)
    if not np.all((confidence >= 0) & (confidence <= 1)):
        raise CaalError("confidences must lie in [0, 1]", path)
    return confidence.astype(np.float32)


def classes_json_text(names_by_id: dict[int, str]) -> str:
    """``{"0": "unlabeled", "1": "car", ...}``: class id -> name."""
    return json.dumps({str(k): v for k, v in sorted(names_by_id.items())}, indent=2) + "\n"


def sidecar(labels, masks) -> dict:
    """Per-instance statistics of one labeled frame: points, score, how many each stage added/removed; with a
    confidence, how many points in the image have confidence >= 0.9 (``points_confident``) and < 0.5 (``points_doubtful``)."""
    count = len(masks.ids)
    index = np.asarray(labels.instance_index)
    labelled = index >= 0
    per_stage = {stage: np.bincount(index[labelled & (labels.stage == stage)], minlength=count).tolist() for stage in (1, 2)}
    totals = np.bincount(index[labelled], minlength=count).tolist()
    # Python numbers from .tolist(), one call per array: the same ints and floats as int() and float() of each
    instances = [
        {"id": instance_id, "label": label, "score": score, "points": points, "points_coarse": coarse, "points_completed": completed}
        for instance_id, label, score, points, coarse, completed
        in zip(np.asarray(masks.ids).tolist(), masks.labels, np.asarray(masks.scores, dtype=float).tolist(), totals, per_stage[1], per_stage[2])
    ]
    out = {
        "num_points": int(len(labels.stage)),
        "points_in_image": int(labels.valid.sum()),
        "points_labeled": int((labels.stage > 0).sum()),
        "points_removed_by_filter": int(labels.removed.sum()),
        "instances": instances,
    }
    if labels.confidence is not None:  # of the points in the image
        out["points_confident"] = int((labels.valid & (labels.confidence >= 0.9)).sum())
        out["points_doubtful"] = int((labels.valid & (labels.confidence < 0.5)).sum())
    return out
