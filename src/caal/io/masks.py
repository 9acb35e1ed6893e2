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
from caal.io.rle_kernels import RLE_BAD_CHAR, RLE_OK, RLE_TOO_LARGE, RLE_TRUNCATED, column_table, decode_rle_strings, lookup_all_kernel, lookup_in_boxes_kernel, run_bounding_boxes, runs_to_ends


_RLE_ERRORS = {RLE_BAD_CHAR: "character outside the RLE alphabet", RLE_TRUNCATED: "truncated RLE string", RLE_TOO_LARGE: "RLE count too large"}


def _decode_strings(strings: list[str | bytes]) -> tuple[np.ndarray, np.ndarray, int, int]:
    """:func:`caal.io.rle_kernels.decode_rle_strings` of str or bytes strings (UnicodeEncodeError for non-ASCII)."""
    if all(type(s) is str for s in strings):  # one encode: an ASCII string has as many bytes as characters
        chars = np.array([len(s) for s in strings], dtype=np.int64)
        return decode_rle_strings(np.frombuffer("".join(strings).encode("ascii"), dtype=np.uint8), chars)
    encoded = [s.encode("ascii") if isinstance(s, str) else bytes(s) for s in strings]
    chars = np.array([len(b) for b in encoded], dtype=np.int64)
    return decode_rle_strings(np.frombuffer(b"".join(encoded), dtype=np.uint8), chars)


def rle_strings_to_counts(strings: list[str | bytes]) -> tuple[np.ndarray, np.ndarray]:
    """Decode many of COCO's compressed RLE strings at once (pycocotools ``rleFrString``, compiled:
    :func:`caal.io.rle_kernels.decode_rle_strings`).

    Returns
    -------
    counts : (C,) int64, the run lengths of every string, one after the other
    sizes : (len(strings),) int64, how many of ``counts`` each string holds

    ValueError for a character outside the alphabet, a truncated string or a count too large.
    """
    counts, sizes, error, _ = _decode_strings(strings)
    if error != RLE_OK:
        raise ValueError(_RLE_ERRORS[error])
    return counts, sizes


def rle_string_to_counts(counts: str | bytes) -> np.ndarray:
    """Decode one of COCO's compressed RLE strings into its run lengths (:func:`rle_strings_to_counts`)."""
    return rle_strings_to_counts([counts])[0]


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
    _flat: tuple | None = field(default=None, repr=False, compare=False)
    _boxes: np.ndarray | None = field(default=None, repr=False, compare=False)
    _columns: tuple | None = field(default=None, repr=False, compare=False)

    def __len__(self) -> int:
        return len(self.ids)

    def _flat_run_ends(self) -> tuple[np.ndarray, np.ndarray]:
        """Every instance's run ends in one sorted array, instance j's shifted by j * H * W, and where each
        instance's part starts ((M + 1,) offsets); computed once."""
        if self._flat is None:
            pixels = self.size[0] * self.size[1]
            sizes = np.array([len(e) for e in self.run_ends], dtype=np.int64)
            shifted = [np.asarray(ends, dtype=np.int64) + j * pixels for j, ends in enumerate(self.run_ends)]
            self._flat = (np.concatenate(shifted) if shifted else np.zeros(0, np.int64), np.concatenate([[0], np.cumsum(sizes)]))
        return self._flat

    def _column_table(self) -> tuple[np.ndarray, np.ndarray]:
        """Per instance, for each column u of its bounding box and the one after, how many of its run ends (in
        the flat array) lie before the column's first pixel: ``table`` and each instance's start in it
        ((M,); computed once). The ends inside column u are then ``flat[table[c]:table[c + 1]]``."""
        if self._columns is None:
            flat, _ = self._flat_run_ends()
            self._columns = column_table(flat, self.bounding_boxes(), *self.size)
        return self._columns

    def lookup_pairs(self, mask_index: np.ndarray, u_px: np.ndarray, v_px: np.ndarray) -> np.ndarray:
        """(K,) bool: whether pixel k (column ``u_px[k]``, row ``v_px[k]``, inside the image) is in instance
        ``mask_index[k]``, for all pairs at once.

        Pixels outside the instance's bounding box are not in it; for the rest, the column's run ends are read
        from a per-column table and the few of them above the pixel counted (a binary search, over sorted
        pixels, where a column holds many runs).
        """
        u_px = np.asarray(u_px, dtype=np.int64)
        v_px = np.asarray(v_px, dtype=np.int64)
        mask_index = np.asarray(mask_index, dtype=np.int64)
        if self.id_map is not None:
            return self.id_map[v_px, u_px] == self.ids[mask_index]
        member = np.zeros(len(mask_index), dtype=bool)
        if len(mask_index) == 0:
            return member
        boxes = self.bounding_boxes()
        box = boxes[mask_index]
        pick = np.flatnonzero((u_px >= box[:, 0]) & (u_px <= box[:, 2]) & (v_px >= box[:, 1]) & (v_px <= box[:, 3]))
        member[pick] = self.lookup_in_boxes(mask_index[pick], u_px[pick], v_px[pick])
        return member

    def lookup_in_boxes(self, mask_index: np.ndarray, u_px: np.ndarray, v_px: np.ndarray) -> np.ndarray:
        """:meth:`lookup_pairs` for pixels known to lie inside their instance's bounding box."""
        u_px = np.ascontiguousarray(u_px, dtype=np.int64)  # one layout: one compiled kernel
        v_px = np.ascontiguousarray(v_px, dtype=np.int64)
        mask_index = np.ascontiguousarray(mask_index, dtype=np.int64)
        if self.id_map is not None:
            return self.id_map[v_px, u_px] == self.ids[mask_index]
        if len(mask_index) == 0:
            return np.zeros(0, dtype=bool)
        flat, offsets = self._flat_run_ends()
        table, start = self._column_table()
        height, width = self.size
        # column-major (Fortran) pixel index, as COCO RLE counts; runs alternate 0, 1, 0, ...: the pixel is set
        # when it falls in an odd run of its instance (a binary search over the ends in the pixel's column)
        return lookup_in_boxes_kernel(flat, offsets, table, start, self.bounding_boxes(), height, width, mask_index, u_px, v_px)

    def lookup(self, u_px: np.ndarray, v_px: np.ndarray) -> np.ndarray:
        """Membership (N, M) bool of integer pixels (column ``u_px``, row ``v_px``), all inside the image."""
        u_px = np.asarray(u_px, dtype=np.int64)
        v_px = np.asarray(v_px, dtype=np.int64)
        if self.id_map is not None:
            values = self.id_map[v_px, u_px]
            return values[:, None] == self.ids[None, :]
        flat, offsets = self._flat_run_ends()
        table, start = self._column_table()
        return lookup_all_kernel(flat, offsets, table, start, self.bounding_boxes(), *self.size, np.ascontiguousarray(u_px), np.ascontiguousarray(v_px))

    def lookup_one(self, j: int, u_px: np.ndarray, v_px: np.ndarray) -> np.ndarray:
        """Membership (N,) bool of integer pixels in instance ``j`` alone (all inside the image)."""
        return self.lookup_pairs(np.full(len(np.atleast_1d(u_px)), j), u_px, v_px)

    def bounding_boxes(self) -> np.ndarray:
        """(M, 4) int: each instance's first and last column and row, ``[u0, v0, u1, v1]`` (-1s for an empty mask); computed once."""
        if self._boxes is not None:
            return self._boxes
        boxes = np.full((len(self.ids), 4), -1, dtype=np.int64)
        height, width = self.size
        if self.id_map is not None:
            for j in range(len(self.ids)):
                covered = self.id_map == self.ids[j]
                rows, columns = np.flatnonzero(covered.any(axis=1)), np.flatnonzero(covered.any(axis=0))
                if len(rows):
                    boxes[j] = columns[0], rows[0], columns[-1], rows[-1]
        elif len(self.ids):
            flat, offsets = self._flat_run_ends()
            boxes = run_bounding_boxes(flat, offsets, height, width)
        self._boxes = boxes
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


def _well_formed(entries, size: tuple[int, int] | None):
    """``(ids, labels, scores, size, counts strings)`` of entries exactly as pycocotools and ``caal segment`` write
    them (int ids, str labels, numeric scores, string counts, one size), in one loop; None for anything else, which
    :func:`masks_from_entries` then reads the careful way (and names what is wrong)."""
    if type(entries) is not list or not entries:
        return None
    ids, labels, scores, strings = [], [], [], []
    try:
        if size is None:
            first = entries[0]["segmentation"]["size"]
            if type(first) is not list or len(first) != 2 or type(first[0]) is not int or type(first[1]) is not int:
                return None
            size = (first[0], first[1])
        if min(size) < 1:
            return None
        expected = [size[0], size[1]]
        for entry in entries:
            instance_id, label, score, segmentation = entry["id"], entry["label"], entry.get("score", 1.0), entry["segmentation"]
            counts = segmentation["counts"]
            if (type(instance_id) is not int or not 1 <= instance_id <= 65535 or type(label) is not str or type(counts) is not str
                    or type(score) not in (float, int) or not 0.0 <= score <= 1.0 or segmentation["size"] != expected):
                return None
            ids.append(instance_id)
            labels.append(label)
            scores.append(float(score))
            strings.append(counts)
    except (KeyError, TypeError, IndexError, AttributeError):
        return None
    if len(set(ids)) != len(ids):
        return None
    return np.array(ids, dtype=np.int64), labels, np.array(scores, dtype=float), size, strings


def masks_from_entries(entries, image_size: tuple[int, int] | None = None, path: Path | None = None) -> InstanceMasks:
    """:class:`InstanceMasks` of a masks JSON list (already parsed); ``path`` names it in errors."""
    size = None if image_size is None else (int(image_size[1]), int(image_size[0]))
    quick = _well_formed(entries, size)
    if quick is not None:  # the common case, checked in one loop; the same masks as the careful way below
        ids, labels, scores, size, runs_of = quick
    else:
        ids, labels, scores, size, runs_of = _careful_entries(entries, size, path)
    if not runs_of:
        return InstanceMasks(ids, labels, scores, size or (0, 0), [], None, path)
    return _masks_of_counts(ids, labels, scores, size, runs_of, path)


def _careful_entries(entries, size, path):
    """:func:`masks_from_entries`' reading of any entries, with a CaalError naming what is wrong."""
    ids, labels, scores = _validate_entries(entries, path)
    runs_of = []  # per instance: its counts, a string (decoded below, all at once) or a list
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
        if not isinstance(counts, (list, str, bytes)):
            raise CaalError(f"instance {k}: invalid RLE counts (a string or a list of numbers, not {type(counts).__name__})", path)
        runs_of.append(counts)
    return ids, labels, scores, size, runs_of


def _masks_of_counts(ids, labels, scores, size, runs_of, path) -> InstanceMasks:
    """The masks of checked entries: ``runs_of`` holds each instance's counts (a compressed string or a list)."""
    strings = [k for k, counts in enumerate(runs_of) if not isinstance(counts, list)]
    try:
        decoded, sizes, error, at = _decode_strings([runs_of[k] for k in strings])
    except UnicodeEncodeError as exc:
        at = next(k for k in strings if isinstance(runs_of[k], str) and not runs_of[k].isascii())
        raise CaalError(f"instance {at}: invalid RLE counts ({exc})", path) from exc
    if error != RLE_OK:  # name the instance at fault
        raise CaalError(f"instance {strings[at]}: invalid RLE counts ({_RLE_ERRORS[error]})", path)
    if len(strings) == len(runs_of):  # every instance a string (what pycocotools writes): already in order
        runs, lengths = decoded, sizes
    else:
        starts = np.cumsum(sizes) - sizes
        for k, start, size_k in zip(strings, starts, sizes):
            runs_of[k] = decoded[start : start + size_k]
        for k, counts in enumerate(runs_of):
            if isinstance(counts, list):
                try:
                    runs_of[k] = np.asarray(counts, dtype=np.int64).reshape(-1)
                except (ValueError, TypeError, OverflowError) as exc:
                    raise CaalError(f"instance {k}: invalid RLE counts ({exc})", path) from exc
        lengths = np.array([len(r) for r in runs_of], dtype=np.int64)
        runs = np.concatenate(runs_of)
    ends, flat, offsets, bad, total = runs_to_ends(runs, lengths, size[0] * size[1])
    if bad >= 0:
        raise CaalError(f"instance {bad}: invalid RLE: runs sum to {total}, not H*W = {size[0] * size[1]}", path)
    masks = InstanceMasks(ids, labels, scores, size, [ends[a:b] for a, b in zip(offsets[:-1].tolist(), offsets[1:].tolist())], None, path)
    masks._flat = (flat, offsets)
    return masks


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
        rle = mask_utils.encode(np.asfortranarray(mask, dtype=np.uint8))
        entries.append(
            {
                "id": int(instance_id),
                "label": str(label),
                "score": float(score),
                "segmentation": {"size": [int(v) for v in rle["size"]], "counts": rle["counts"].decode("ascii")},
            }
        )
    return entries
