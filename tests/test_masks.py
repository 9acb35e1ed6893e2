import json

import cv2
import numpy as np
import pytest
from pycocotools import mask as mask_utils

from caal.errors import CaalError
from caal.io.masks import encode_masks_json, masks_from_entries, read_frame_masks, read_masks_json, rle_string_to_counts, rle_strings_to_counts


def random_masks(rng, count, size=(1080, 1920)):
    masks = []
    for _ in range(count):
        mask = np.zeros(size, np.uint8)
        centre = (int(rng.integers(0, size[1])), int(rng.integers(0, size[0])))
        cv2.ellipse(mask, centre, (int(rng.integers(3, 300)), int(rng.integers(3, 200))), float(rng.uniform(0, 180)), 0, 360, 1, -1)
        masks.append(mask)
    masks.append(np.zeros(size, np.uint8))  # empty
    masks.append(np.ones(size, np.uint8))  # full
    return masks


def test_rle_decoding_matches_pycocotools_and_lookup_matches_pixels(tmp_path):
    rng = np.random.default_rng(0)
    masks = random_masks(rng, 12)
    entries = encode_masks_json(masks, range(1, len(masks) + 1), ["car"] * len(masks), np.linspace(0.1, 0.9, len(masks)))
    for entry, mask in zip(entries, masks):
        # run lengths of the column-major mask, starting with a (possibly empty) run of zeros
        flat = mask.flatten(order="F")
        edges = np.concatenate([[0], np.flatnonzero(np.diff(flat)) + 1, [flat.size]])
        runs = np.diff(edges)
        if flat[0] == 1:
            runs = np.concatenate([[0], runs])
        np.testing.assert_array_equal(rle_string_to_counts(entry["segmentation"]["counts"]), runs)
        decoded = mask_utils.decode({"size": entry["segmentation"]["size"], "counts": entry["segmentation"]["counts"].encode()})
        np.testing.assert_array_equal(decoded, mask)  # the reference encoder/decoder agree with the input
    path = tmp_path / "f.json"
    path.write_text(json.dumps(entries))
    loaded = read_masks_json(path, (1920, 1080))
    u = rng.integers(0, 1920, 5000)
    v = rng.integers(0, 1080, 5000)
    expected = np.stack([m[v, u] for m in masks], axis=1).astype(bool)
    np.testing.assert_array_equal(loaded.lookup(u, v), expected)
    for j, mask in enumerate(masks):
        np.testing.assert_array_equal(loaded.decode(j), mask)


def test_many_strings_decode_at_once_as_one_by_one_and_small_masks_agree_with_their_pixels():
    rng = np.random.default_rng(5)
    for trial in range(40):
        height, width = (int(n) for n in rng.integers(1, 40, 2))
        masks = [(rng.random((height, width)) < rng.random()).astype(np.uint8) for _ in range(int(rng.integers(1, 7)))]
        masks[0][:] = trial % 2  # an empty or a full mask: the first run has length 0 or H*W
        entries = encode_masks_json(masks, range(1, len(masks) + 1), ["car"] * len(masks), [0.5] * len(masks))
        strings = [e["segmentation"]["counts"] for e in entries]
        counts, sizes = rle_strings_to_counts(strings)
        np.testing.assert_array_equal(sizes, [len(rle_string_to_counts(s)) for s in strings])
        np.testing.assert_array_equal(counts, np.concatenate([rle_string_to_counts(s) for s in strings]))
        loaded = masks_from_entries(entries, (width, height))
        u, v = rng.integers(0, width, 300), rng.integers(0, height, 300)
        np.testing.assert_array_equal(loaded.lookup(u, v), np.stack([m[v, u] > 0 for m in masks], axis=1))
        for j, mask in enumerate(masks):
            rows, columns = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
            expected = [columns[0], rows[0], columns[-1], rows[-1]] if len(rows) else [-1] * 4
            np.testing.assert_array_equal(loaded.bounding_boxes()[j], expected)
            np.testing.assert_array_equal(loaded.lookup_pairs(np.full(len(u), j), u, v), mask[v, u] > 0)


def write(tmp_path, entries):
    path = tmp_path / "00001.json"
    path.write_text(json.dumps(entries))
    return path


def one_entry(**changes):
    mask = np.zeros((10, 20), np.uint8)
    mask[2:5, 3:9] = 1
    entry = encode_masks_json([mask], [1], ["car"], [0.9])[0]
    entry.update(changes)
    return entry


@pytest.mark.parametrize(
    "entries, message",
    [
        ([one_entry(), one_entry()], "ids repeat"),
        ([one_entry(id=0)], "id must be an integer"),
        ([one_entry(score=1.5)], "score must be in"),
        ([one_entry(segmentation={"size": [10, 20], "counts": "0"})], "invalid RLE"),
        ([one_entry(segmentation={"size": [10, 20], "counts": "\x7f\x7f"})], "invalid RLE"),
        ([one_entry(segmentation={"size": [12, 20], "counts": one_entry()["segmentation"]["counts"]})], "differs from the image"),
        ({"id": 1}, "expected a JSON list"),
        ([one_entry(segmentation={"size": [], "counts": ""})], "segmentation size must be"),  # found by the fuzzer
        ([one_entry(segmentation={"size": [0, 20], "counts": ""})], "segmentation size must be"),
    ],
)
def test_bad_masks(tmp_path, entries, message):
    with pytest.raises(CaalError, match=message):
        read_masks_json(write(tmp_path, entries), (20, 10))


def test_png_id_map(tmp_path):
    id_map = np.zeros((10, 20), np.uint16)
    id_map[1:4, 2:6] = 3
    id_map[5:9, 10:15] = 7
    cv2.imwrite(str(tmp_path / "f.png"), id_map)
    (tmp_path / "f.json").write_text(json.dumps([{"id": 3, "label": "car", "score": 0.8}, {"id": 7, "label": "person", "score": 0.6}]))
    masks = read_frame_masks(tmp_path, "f", (20, 10))
    member = masks.lookup(np.array([3, 12, 0]), np.array([2, 6, 0]))
    np.testing.assert_array_equal(member, [[True, False], [False, True], [False, False]])
    with pytest.raises(CaalError, match="id map is 20x10"):
        read_frame_masks(tmp_path, "f", (30, 10))


def test_bounding_boxes_match_the_decoded_masks():
    """First and last covered column and row of random masks, RLE (runs crossing column boundaries included) and id maps."""
    from caal.io.masks import InstanceMasks, encode_masks_json, masks_from_entries

    rng = np.random.default_rng(1)
    for _ in range(200):
        height, width = rng.integers(1, 30, 2)
        masks = [(rng.random((height, width)) < rng.random() * 0.3).astype(np.uint8) for _ in range(3)]
        from_rle = masks_from_entries(encode_masks_json(masks, [1, 2, 3], ["car"] * 3, [1.0] * 3)).bounding_boxes()
        id_map = np.zeros((height, width), np.int32)
        for j, mask in enumerate(masks):
            id_map[(mask > 0) & (id_map == 0)] = j + 1
        from_map = InstanceMasks(np.array([1, 2, 3]), ["car"] * 3, np.ones(3), (height, width), [], id_map).bounding_boxes()
        for j, mask in enumerate(masks):
            for boxes, covered in ((from_rle, mask > 0), (from_map, id_map == j + 1)):
                rows, columns = np.flatnonzero(covered.any(axis=1)), np.flatnonzero(covered.any(axis=0))
                want = (columns[0], rows[0], columns[-1], rows[-1]) if len(rows) else (-1, -1, -1, -1)
                assert tuple(boxes[j]) == want


def test_lookup_one_agrees_with_lookup():
    from caal.io.masks import InstanceMasks, encode_masks_json, masks_from_entries

    rng = np.random.default_rng(2)
    masks = [(rng.random((40, 60)) < 0.3).astype(np.uint8) for _ in range(3)]
    id_map = np.zeros((40, 60), np.int32)
    for j, mask in enumerate(masks):
        id_map[(mask > 0) & (id_map == 0)] = j + 1
    u, v = rng.integers(0, 60, 500), rng.integers(0, 40, 500)
    for instances in (masks_from_entries(encode_masks_json(masks, [1, 2, 3], ["car"] * 3, [1.0] * 3)),
                      InstanceMasks(np.array([1, 2, 3]), ["car"] * 3, np.ones(3), (40, 60), [], id_map)):
        every = instances.lookup(u, v)
        for j in range(3):
            np.testing.assert_array_equal(instances.lookup_one(j, u, v), every[:, j])


def test_entries_other_writers_make_read_as_the_mask_they_hold(tmp_path):
    """Entries not as pycocotools writes them (a numeric string or no score, a size of floats, uncompressed counts, an
    id and score beside compressed ones) are read the careful way: the same 10 x 20 mask, with the score they say."""
    mask = np.zeros((10, 20), np.uint8)
    mask[2:5, 3:9] = 1
    clean = one_entry()
    runs = [int(n) for n in rle_string_to_counts(clean["segmentation"]["counts"])]
    variants = [
        ({"score": "0.25"}, 0.25),
        ({"score": 1}, 1.0),
        ({"segmentation": {"size": [10.0, 20.0], "counts": clean["segmentation"]["counts"]}}, 0.9),
        ({"segmentation": {"size": [10, 20], "counts": runs}}, 0.9),
    ]
    for changes, score in variants:
        loaded = read_masks_json(write(tmp_path, [one_entry(**changes), one_entry(id=2, label="person", score=0.5)]), (20, 10))
        np.testing.assert_array_equal(loaded.decode(0), mask)
        np.testing.assert_array_equal(loaded.decode(1), mask)
        assert loaded.scores.tolist() == [score, 0.5] and loaded.labels == ["car", "person"] and loaded.ids.tolist() == [1, 2]
    unscored = clean.copy()
    del unscored["score"]
    assert read_masks_json(write(tmp_path, [unscored]), (20, 10)).scores.tolist() == [1.0]
