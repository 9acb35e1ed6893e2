"""Compiled kernels of the masks' run-length arithmetic (:mod:`caal.io.masks`): decoding COCO's compressed RLE
strings, each instance's run ends and bounding box, and membership of pixels answered from the run ends.

The kernels are plain loops writing into arrays numpy allocated: every numpy function used inside a kernel
adds to its compile time on a machine's first run. Checked against pycocotools and against decoded masks in
``tests/test_masks.py``.
"""

from __future__ import annotations

import numpy as np

from caal.jit import kernel

#: error codes of :func:`decode_rle_strings`
RLE_OK, RLE_BAD_CHAR, RLE_TRUNCATED, RLE_TOO_LARGE = 0, 1, 2, 3


@kernel
def _decode(data, chars, counts, sizes):
    """Decode the strings into ``counts`` (room for one count per char) and ``sizes``; returns (how many counts,
    error code, the string at fault or -1)."""
    at = 0
    m_all = 0
    for s in range(chars.size):
        end = at + chars[s]
        first = m_all
        while at < end:
            value = 0
            group = 0
            more = True
            while more:
                if at >= end:
                    return m_all, RLE_TRUNCATED, s
                c = np.int64(data[at]) - 48
                if c < 0 or c > 63:
                    return m_all, RLE_BAD_CHAR, s
                if group > 11:
                    return m_all, RLE_TOO_LARGE, s
                value |= (c & 0x1F) << (5 * group)
                more = (c & 0x20) != 0
                at += 1
                group += 1
                if not more and (c & 0x10) != 0:
                    value -= np.int64(1) << (5 * group)
            if m_all - first > 2:
                value += counts[m_all - 2]
            counts[m_all] = value
            m_all += 1
        sizes[s] = m_all - first
    return m_all, RLE_OK, -1


def decode_rle_strings(data: np.ndarray, chars: np.ndarray) -> tuple[np.ndarray, np.ndarray, int, int]:
    """COCO's ``rleFrString`` over many strings: ``data`` (B,) uint8 the strings one after the other,
    ``chars`` (S,) int64 each string's length.

    Each count is a little-endian base-32 number written as chars 48 + 5-bit groups, 0x20 = "more groups
    follow", 0x10 in the last group = negative; counts after the second are deltas to the count two places back.

    Returns (counts (C,) int64 every string's counts one after the other, sizes (S,) int64 how many each
    string holds, error code (``RLE_*``), the string at fault (-1 when none)).
    """
    counts = np.empty(len(data), dtype=np.int64)
    sizes = np.zeros(len(chars), dtype=np.int64)
    total, error, at = _decode(data, chars, counts, sizes)
    return counts[:total], sizes, int(error), int(at)


@kernel
def _ends(runs, lengths, pixels, ends, flat, offsets):
    at = 0
    for j in range(lengths.size):
        total = 0
        negative = False
        for r in range(at, at + lengths[j]):
            negative = negative or runs[r] < 0
            total += runs[r]
            ends[r] = total
            flat[r] = total + j * pixels
        at += lengths[j]
        offsets[j + 1] = at
        if negative or total != pixels:
            return j, total
    return -1, 0


def runs_to_ends(runs: np.ndarray, lengths: np.ndarray, pixels: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, int]:
    """Each instance's run lengths (``runs`` (R,) one instance after the other, ``lengths`` (M,) how many each
    holds) as cumulative ends: returns (ends (R,), flat (R,) the ends with instance j's shifted by j * pixels,
    offsets (M + 1,) where each instance's part starts, the first instance whose runs are negative or do not sum
    to ``pixels`` (-1 when none), that instance's sum)."""
    ends = np.empty(len(runs), dtype=np.int64)
    flat = np.empty(len(runs), dtype=np.int64)
    offsets = np.zeros(len(lengths) + 1, dtype=np.int64)
    bad, total = _ends(np.ascontiguousarray(runs, dtype=np.int64), lengths, int(pixels), ends, flat, offsets)
    return ends, flat, offsets, int(bad), int(total)


@kernel
def _boxes(flat, offsets, height, width, boxes):
    pixels = height * width
    for j in range(offsets.size - 1):
        base = j * pixels
        previous = base  # the end before instance j's first run
        for r in range(offsets[j], offsets[j + 1]):
            end = flat[r]
            if (r - offsets[j]) & 1 == 1 and end > previous:  # a set run: pixels previous .. end - 1
                first, last = previous - base, end - 1 - base
                u_first, u_last = first // height, last // height
                if u_first == u_last:
                    top, bottom = first % height, last % height
                else:  # across a column boundary: rows 0 to H - 1
                    top, bottom = 0, height - 1
                if boxes[j, 0] < 0:
                    boxes[j, 0], boxes[j, 1], boxes[j, 3] = u_first, top, bottom
                boxes[j, 2] = u_last
                boxes[j, 1] = min(boxes[j, 1], top)
                boxes[j, 3] = max(boxes[j, 3], bottom)
            previous = end


def run_bounding_boxes(flat: np.ndarray, offsets: np.ndarray, height: int, width: int) -> np.ndarray:
    """(M, 4) int64 ``[u0, v0, u1, v1]`` of each instance's set pixels (-1s when none) from its run ends:
    ``flat`` (R,) every instance's cumulative run ends, instance j's shifted by j * H * W, its part
    ``flat[offsets[j]:offsets[j + 1]]``; runs alternate unset, set, unset, ... in column-major order."""
    boxes = np.full((len(offsets) - 1, 4), -1, dtype=np.int64)
    _boxes(flat, offsets, int(height), int(width), boxes)
    return boxes


@kernel
def _count_ends_up_to(flat, low, high, key):
    """How many of the sorted ``flat[low:high]`` are <= key, plus ``low`` (a binary search)."""
    while low < high:
        middle = (low + high) >> 1
        if flat[middle] <= key:
            low = middle + 1
        else:
            high = middle
    return low


@kernel
def _lookup(flat, offsets, table, start, boxes, height, width, mask_index, u_px, v_px, out):
    pixels = height * width
    for k in range(mask_index.size):
        j = mask_index[k]
        column = start[j] + u_px[k] - boxes[j, 0]
        position = _count_ends_up_to(flat, table[column], table[column + 1], j * pixels + u_px[k] * height + v_px[k])
        out[k] = ((position - offsets[j]) & 1) == 1


def lookup_in_boxes_kernel(flat, offsets, table, start, boxes, height, width, mask_index, u_px, v_px) -> np.ndarray:
    """(K,) bool: pixel k (column ``u_px[k]``, row ``v_px[k]``, inside instance ``mask_index[k]``'s bounding
    box) is set in that instance. ``table[start[j] + u - u0_j]`` is how many of ``flat``'s ends lie before
    column u's first pixel (:func:`column_table`); the pixel is set when an odd number of its instance's ends
    lie at or before it."""
    out = np.empty(len(mask_index), dtype=bool)
    _lookup(flat, offsets, table, start, boxes, int(height), int(width), mask_index, u_px, v_px, out)
    return out


@kernel
def _columns(flat, boxes, height, width, start, table):
    pixels = height * width
    position = 0  # how many ends lie before the current key
    for j in range(boxes.shape[0]):
        if boxes[j, 0] < 0:
            continue
        key = j * pixels + boxes[j, 0] * height  # keys only grow, over instances too: one walk over the ends
        for c in range(boxes[j, 2] - boxes[j, 0] + 2):
            while position < flat.size and flat[position] < key:
                position += 1
            table[start[j] + c] = position
            key += height


def column_table(flat: np.ndarray, boxes: np.ndarray, height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Per instance, for each column u of its bounding box and the one after: how many of ``flat``'s ends lie
    before the column's first pixel (instance j's columns at ``table[start[j]:]``; an empty instance has none).
    Returns (table, start)."""
    widths = np.where(boxes[:, 0] >= 0, boxes[:, 2] - boxes[:, 0] + 2, 0)
    start = np.cumsum(widths) - widths
    table = np.empty(int(widths.sum()), dtype=np.int64)
    _columns(flat, boxes, int(height), int(width), start, table)
    return table, start


@kernel
def _lookup_all(flat, offsets, table, start, boxes, height, width, u_px, v_px, out):
    pixels = height * width
    for i in range(u_px.size):
        u, v = u_px[i], v_px[i]
        for j in range(boxes.shape[0]):
            if u < boxes[j, 0] or u > boxes[j, 2] or v < boxes[j, 1] or v > boxes[j, 3]:
                continue
            column = start[j] + u - boxes[j, 0]
            position = _count_ends_up_to(flat, table[column], table[column + 1], j * pixels + u * height + v)
            out[i, j] = ((position - offsets[j]) & 1) == 1


def lookup_all_kernel(flat, offsets, table, start, boxes, height, width, u_px, v_px) -> np.ndarray:
    """(N, M) bool: whether pixel i (column ``u_px[i]``, row ``v_px[i]``) is set in instance j, for every pixel
    and instance (pixels outside an instance's bounding box are not; an empty instance's box is all -1)."""
    out = np.zeros((len(u_px), len(boxes)), dtype=bool)
    _lookup_all(flat, offsets, table, start, boxes, int(height), int(width), u_px, v_px, out)
    return out
