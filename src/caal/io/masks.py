"""Instance masks (DESIGN.md "Masks"): COCO compressed RLE in JSON, or a PNG id map + JSON.

Labeling needs mask values only at the N projected radar points, so :meth:`InstanceMasks.lookup`
answers membership straight from the run lengths (a binary search per point and mask) and never decodes
a full-resolution mask.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from caal.errors import CaalError
from caal.io.atomic import read_json


def rle_string_to_counts(counts: str | bytes) -> np.ndarray:
    """Decode COCO's compressed RLE string into run lengths (vectorised pycocotools ``rleFrString``).

    Each count is a little-endian base-32 number written as chars 48 + 5-bit groups, 0x20 = "more
    groups follow", 0x10 in the last group = negative; counts after the second are deltas to the count
    two places back.
    """
    data = np.frombuffer(counts.encode("ascii") if isinstance(counts, str) else counts, dtype=np.uint8).astype(np.int64) - 48
    if data.size == 0:
        return np.zeros(0, np.int64)
    if np.any((data < 0) | (data > 63)):
        raise ValueError("character outside the RLE alphabet")
    more = (data & 0x20) != 0
    if more[-1]:
        raise ValueError("truncated RLE string")
    ends = np.flatnonzero(~more)
    starts = np.concatenate([[0], ends[:-1] + 1])
    group = np.repeat(np.arange(len(ends)), ends - starts + 1)
    shift = 5 * (np.arange(data.size) - starts[group])
    if shift.max() > 55:
        raise ValueError("RLE count too large")
    values = np.add.reduceat((data & 0x1F) << shift, starts)
    lengths = ends - starts + 1
    negative = (data[ends] & 0x10) != 0
    values[negative] -= np.left_shift(1, 5 * lengths[negative])
    # counts[m] += counts[m - 2] for m > 2: running sums over the two interleaved sequences from index 1
    out = values.copy()
    if len(out) > 3:
        out[3::2] = np.cumsum(values[3::2]) + out[1]
    if len(out) > 4:
        out[4::2] = np.cumsum(values[4::2]) + out[2]
    return out


@dataclass
class InstanceMasks:
    """The instances of one frame.

    Attributes
    ----------
    ids : (M,) instance ids (>= 1, unique)
    labels : M class names
    scores : (M,) confidence in [0, 1]
    size : (height, width) of the masks
    run_ends : per instance, (R,) cumulative run lengths of its column-major RLE (None with ``id_map``)
    id_map : (H, W) instance-id image instead of RLE (the PNG form); 0 = no instance
    """

    ids: np.ndarray
    labels: list[str]
    scores: np.ndarray
    size: tuple[int, int]
    run_ends: list[np.ndarray] = field(default_factory=list)
    id_map: np.ndarray | None = None
    source: Path | None = None

    def __len__(self) -> int:
        return len(self.ids)

    def lookup(self, u_px: np.ndarray, v_px: np.ndarray) -> np.ndarray:
        """Membership (N, M) bool of integer pixels (column ``u_px``, row ``v_px``), all inside the image."""
        u_px = np.asarray(u_px, dtype=np.int64)
        v_px = np.asarray(v_px, dtype=np.int64)
        if self.id_map is not None:
            values = self.id_map[v_px, u_px]
            return values[:, None] == self.ids[None, :]
        height = self.size[0]
        index = u_px * height + v_px  # column-major (Fortran) pixel index, as COCO RLE counts
        member = np.zeros((len(index), len(self.ids)), dtype=bool)
        for j, ends in enumerate(self.run_ends):
            # runs alternate 0, 1, 0, ...: the pixel is set when it falls in an odd run
            member[:, j] = (np.searchsorted(ends, index, side="right") & 1) == 1
        return member

    def lookup_one(self, j: int, u_px: np.ndarray, v_px: np.ndarray) -> np.ndarray:
        """Membership (N,) bool of integer pixels in instance ``j`` alone (all inside the image)."""
        u_px = np.asarray(u_px, dtype=np.int64)
        v_px = np.asarray(v_px, dtype=np.int64)
        if self.id_map is not None:
            return self.id_map[v_px, u_px] == self.ids[j]
        return (np.searchsorted(self.run_ends[j], u_px * self.size[0] + v_px, side="right") & 1) == 1

    def bounding_boxes(self) -> np.ndarray:
        """(M, 4) int: each instance's first and last column and row, ``[u0, v0, u1, v1]`` (-1s for an empty mask)."""
        boxes = np.full((len(self.ids), 4), -1, dtype=np.int64)
        height = self.size[0]
        for j in range(len(self.ids)):
            if self.id_map is not None:
                covered = self.id_map == self.ids[j]
                rows, columns = np.flatnonzero(covered.any(axis=1)), np.flatnonzero(covered.any(axis=0))
                if len(rows):
                    boxes[j] = columns[0], rows[0], columns[-1], rows[-1]
                continue
            ends = self.run_ends[j]
            starts = np.concatenate([[0], ends[:-1]])
            first, last = starts[1::2], ends[1::2] - 1  # foreground runs are the odd ones
            keep = last >= first
            first, last = first[keep], last[keep]
            if len(first) == 0:
                continue
            same_column = first // height == last // height  # a run across a column boundary covers the rows from 0 to H-1
            boxes[j] = (first[0] // height, np.where(same_column, first % height, 0).min(),
                        last[-1] // height, np.where(same_column, last % height, height - 1).max())
        return boxes

    def decode(self, j: int) -> np.ndarray:
        """Full (H, W) uint8 mask of instance ``j`` (for pictures and reference checks, not for labeling)."""
        if self.id_map is not None:
            return (self.id_map == self.ids[j]).astype(np.uint8)
        height, width = self.size
        runs = np.diff(np.concatenate([[0], self.run_ends[j]]))
        flat = np.repeat((np.arange(len(runs)) % 2).astype(np.uint8), runs)  # runs alternate 0, 1, 0, ...
        return flat.reshape(width, height).T


def _validate_entries(entries, path) -> tuple[np.ndarray, list[str], np.ndarray]:
    if not isinstance(entries, list):
        raise CaalError("expected a JSON list of instances", path)
    ids, labels, scores = [], [], []
    for k, entry in enumerate(entries):
        if not isinstance(entry, dict):
            raise CaalError(f"instance {k}: expected an object", path)
        try:
            instance_id = entry["id"]
            label = entry["label"]
            score = float(entry.get("score", 1.0))
        except (KeyError, TypeError, ValueError, OverflowError) as exc:
            raise CaalError(f"instance {k}: needs id, label and a numeric score ({exc})", path) from exc
        if not isinstance(instance_id, int) or isinstance(instance_id, bool) or not 1 <= instance_id <= 65535:
            raise CaalError(f"instance {k}: id must be an integer in 1..65535, got {instance_id!r}", path)
        if not np.isfinite(score) or not 0.0 <= score <= 1.0:
            raise CaalError(f"instance {k}: score must be in [0, 1], got {score!r}", path)
        ids.append(instance_id)
        labels.append(str(label))
        scores.append(score)
    ids_array = np.array(ids, dtype=np.int64)
    if len(set(ids)) != len(ids):
        repeated = sorted({i for i in ids if ids.count(i) > 1})
        raise CaalError(f"instance ids repeat: {repeated}", path)
    return ids_array, labels, np.array(scores, dtype=float)


def read_masks_json(path: str | Path, image_size: tuple[int, int] | None = None) -> InstanceMasks:
    """Read ``<frame_id>.json`` (COCO RLE); ``image_size`` is (width, height) to check against."""
    path = Path(path)
    return masks_from_entries(read_json(path, "masks file"), image_size, path)


def masks_from_entries(entries, image_size: tuple[int, int] | None = None, path: Path | None = None) -> InstanceMasks:
    """:class:`InstanceMasks` of a masks JSON list (already parsed); ``path`` names it in errors."""
    ids, labels, scores = _validate_entries(entries, path)
    size = None if image_size is None else (int(image_size[1]), int(image_size[0]))
    run_ends = []
    for k, entry in enumerate(entries):
        segmentation = entry.get("segmentation")
        try:
            mask_size = tuple(int(v) for v in segmentation["size"])
            counts = segmentation["counts"]
        except (KeyError, TypeError, ValueError, OverflowError) as exc:
            raise CaalError(f"instance {k}: segmentation needs size [H, W] and counts", path) from exc
        if len(mask_size) != 2 or min(mask_size) < 1:
            raise CaalError(f"instance {k}: segmentation size must be [H, W] with H, W >= 1, got {list(mask_size)}", path)
        if size is None:
            size = mask_size
        if mask_size != size:
            raise CaalError(f"instance {k}: mask size {list(mask_size)} differs from the image ({size[0]}x{size[1]} HxW)", path)
        try:
            runs = np.asarray(counts, dtype=np.int64) if isinstance(counts, list) else rle_string_to_counts(counts)
        except (ValueError, TypeError, UnicodeEncodeError) as exc:
            raise CaalError(f"instance {k}: invalid RLE counts ({exc})", path) from exc
        if np.any(runs < 0) or runs.sum() != size[0] * size[1]:
            raise CaalError(f"instance {k}: invalid RLE: runs sum to {int(runs.sum())}, not H*W = {size[0] * size[1]}", path)
        run_ends.append(np.cumsum(runs))
    if size is None:
        size = (0, 0)
    return InstanceMasks(ids, labels, scores, size, run_ends, None, path)


def read_masks_png(png_path: str | Path, json_path: str | Path, image_size: tuple[int, int] | None = None) -> InstanceMasks:
    """Read an instance-id PNG (8 or 16 bit, 0 = none) and its ``[{id, label, score}]`` JSON."""
    import cv2

    png_path, json_path = Path(png_path), Path(json_path)
    id_map = cv2.imread(str(png_path), cv2.IMREAD_UNCHANGED)
    if id_map is None:
        raise CaalError("instance-id PNG cannot be decoded", png_path)
    if id_map.ndim != 2:
        raise CaalError("instance-id PNG must have one channel", png_path)
    if image_size is not None and (id_map.shape[1], id_map.shape[0]) != tuple(image_size):
        raise CaalError(f"id map is {id_map.shape[1]}x{id_map.shape[0]}, the image {image_size[0]}x{image_size[1]}", png_path)
    entries = read_json(json_path, "instance list")
    ids, labels, scores = _validate_entries(entries, json_path)
    return InstanceMasks(ids, labels, scores, id_map.shape[:2], [], id_map.astype(np.int64), png_path)


def read_frame_masks(masks_dir: str | Path, frame_id: str, image_size: tuple[int, int] | None = None) -> InstanceMasks:
    """The masks of one frame: ``<id>.png`` + ``<id>.json`` (id map) if the PNG exists, else ``<id>.json`` (RLE)."""
    masks_dir = Path(masks_dir)
    png = masks_dir / f"{frame_id}.png"
    if png.exists():
        return read_masks_png(png, masks_dir / f"{frame_id}.json", image_size)
    return read_masks_json(masks_dir / f"{frame_id}.json", image_size)


def encode_masks_json(masks: list[np.ndarray], ids, labels, scores) -> list[dict]:
    """Entries of the masks JSON from binary (H, W) masks, with pycocotools (DESIGN.md)."""
    from pycocotools import mask as mask_utils

    entries = []
    for mask, instance_id, label, score in zip(masks, ids, labels, scores):
        rle = mask_utils.encode(np.asfortranarray(mask.astype(np.uint8)))
        entries.append(
            {
                "id": int(instance_id),
                "label": str(label),
                "score": float(score),
                "segmentation": {"size": [int(v) for v in rle["size"]], "counts": rle["counts"].decode("ascii")},
            }
        )
    return entries
