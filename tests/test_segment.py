"""Mask2Former backend with a tiny randomly initialised model saved to a temp dir (no download)."""

import json

import cv2
import numpy as np
import pytest

from caal.cli import main
from caal.io.masks import read_masks_json

torch = pytest.importorskip("torch", reason="optional extra 'segment' (torch) not installed")
transformers = pytest.importorskip("transformers", reason="optional extra 'segment' (transformers) not installed")


@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory):
    from transformers import Mask2FormerConfig, Mask2FormerForUniversalSegmentation, Mask2FormerImageProcessor, SwinConfig

    torch.manual_seed(0)
    backbone = SwinConfig(image_size=64, embed_dim=16, depths=[1, 1, 1, 1], num_heads=[1, 1, 1, 1], window_size=4, out_features=["stage1", "stage2", "stage3", "stage4"])
    config = Mask2FormerConfig(
        backbone_config=backbone,
        feature_size=32,
        mask_feature_size=32,
        hidden_dim=32,
        encoder_feedforward_dim=64,
        dim_feedforward=64,
        encoder_layers=1,
        decoder_layers=2,
        num_attention_heads=2,
        num_queries=6,
        num_labels=3,
        id2label={0: "car", 1: "person", 2: "bicycle"},
        label2id={"car": 0, "person": 1, "bicycle": 2},
    )
    model = Mask2FormerForUniversalSegmentation(config).eval()
    folder = tmp_path_factory.mktemp("m2f")
    model.save_pretrained(folder)
    Mask2FormerImageProcessor(size={"shortest_edge": 64, "longest_edge": 96}).save_pretrained(folder)
    return folder


def test_segment_writes_valid_masks(tiny_model, tmp_path, capsys):
    images = tmp_path / "image_2"
    images.mkdir()
    rng = np.random.default_rng(0)
    for name, size in (("00001", (120, 200)), ("00002", (90, 160))):
        cv2.imwrite(str(images / f"{name}.png"), rng.integers(0, 255, size + (3,), dtype=np.uint8))
    (images / "00003.jpg").write_bytes(b"broken")
    out = tmp_path / "masks"
    # threshold 0: a random model's scores are low, but every query must still make a valid entry
    code = main(["segment", str(images), "--model", str(tiny_model), "--out", str(out), "--threshold", "0.0", "--quiet"])
    assert code == 2  # the broken image is reported, the others are written
    assert "00003" in capsys.readouterr().err
    for name, (height, width) in (("00001", (120, 200)), ("00002", (90, 160))):
        masks = read_masks_json(out / f"{name}.json", (width, height))
        assert masks.size == (height, width)
        assert set(masks.labels) <= {"car", "person", "bicycle"}
        assert list(masks.ids) == list(range(1, len(masks) + 1))
        assert np.all(np.diff(masks.scores) <= 0)
        entries = json.loads((out / f"{name}.json").read_text())
        assert all(isinstance(e["segmentation"]["counts"], str) for e in entries)


def test_missing_model_folder(tmp_path, capsys):
    (tmp_path / "img").mkdir()
    cv2.imwrite(str(tmp_path / "img" / "a.png"), np.zeros((8, 8, 3), np.uint8))
    assert main(["segment", str(tmp_path / "img"), "--model", str(tmp_path / "nope"), "--out", str(tmp_path / "o")]) == 2
    assert "no config.json" in capsys.readouterr().err


def test_segment_a_bag_names_masks_by_image_stamp(tiny_model, tmp_path):
    """caal segment BAG --image-topic T --model M2F --out MASKS"""
    from caal.io.rosbag_writer import BagWriter

    rng = np.random.default_rng(1)
    stamps = [1_700_000_000_000_000_000 + k * 33_333_333 for k in range(3)]
    with BagWriter(tmp_path / "b.mcap") as writer:
        for k, stamp in enumerate(stamps):
            image = rng.integers(0, 255, (72, 128, 3), dtype=np.uint8)
            if k == 1:
                writer.image("/cam/raw", stamp, bgr=image)  # a sensor_msgs/Image on another topic
            ok, jpeg = cv2.imencode(".jpg", image)
            writer.image("/cam/compressed", stamp, jpeg=jpeg.tobytes())
    out = tmp_path / "masks"
    assert main(["segment", str(tmp_path / "b.mcap"), "--image-topic", "/cam/compressed", "--model", str(tiny_model), "--out", str(out), "--threshold", "0", "--quiet"]) == 0
    assert sorted(p.stem for p in out.glob("*.json")) == sorted(str(s) for s in stamps)
    assert read_masks_json(out / f"{stamps[0]}.json", (128, 72)).size == (72, 128)


def same_masks(a, b):
    """Two masks files hold the same instances (labels, scores within float noise, pixels)."""
    first, second = json.loads(a.read_text()), json.loads(b.read_text())
    assert [e["label"] for e in first] == [e["label"] for e in second]
    np.testing.assert_allclose([e["score"] for e in first], [e["score"] for e in second], atol=1e-4)
    assert [e["segmentation"] for e in first] == [e["segmentation"] for e in second]


def test_batches_give_the_masks_of_one_image_at_a_time(tiny_model, tmp_path):
    images = tmp_path / "images"
    images.mkdir()
    rng = np.random.default_rng(2)
    for k in range(5):  # four of one size (batched together), one of another (a batch of its own)
        size = (90, 160) if k < 4 else (120, 200)
        cv2.imwrite(str(images / f"{k:05d}.png"), rng.integers(0, 255, size + (3,), dtype=np.uint8))
    for batch in ("1", "4"):
        assert main(["segment", str(images), "--model", str(tiny_model), "--out", str(tmp_path / f"b{batch}"), "--threshold", "0",
                     "--batch-size", batch, "--decode-threads", "2", "--quiet"]) == 0
    for k in range(5):
        same_masks(tmp_path / "b1" / f"{k:05d}.json", tmp_path / "b4" / f"{k:05d}.json")


def test_ray_data_segments_as_the_local_executor(tiny_model, tmp_path):
    ray = pytest.importorskip("ray", reason="the ray extra is not installed")
    pytest.importorskip("ray.data", reason="the ray extra (ray[data]) is not installed")
    images = tmp_path / "images"
    images.mkdir()
    rng = np.random.default_rng(3)
    for k in range(6):
        cv2.imwrite(str(images / f"{k:05d}.png"), rng.integers(0, 255, (90, 160, 3), dtype=np.uint8))
    (images / "00099.jpg").write_bytes(b"broken")
    assert main(["segment", str(images), "--model", str(tiny_model), "--out", str(tmp_path / "local"), "--threshold", "0",
                 "--batch-size", "2", "--quiet"]) == 2
    try:
        assert main(["segment", str(images), "--model", str(tiny_model), "--out", str(tmp_path / "ray"), "--threshold", "0",
                     "--batch-size", "2", "--executor", "ray", "--workers", "2", "--quiet"]) == 2  # the broken image again
    finally:
        ray.shutdown()
    assert sorted(p.name for p in (tmp_path / "ray").glob("*.json")) == sorted(p.name for p in (tmp_path / "local").glob("*.json"))
    for k in range(6):
        same_masks(tmp_path / "local" / f"{k:05d}.json", tmp_path / "ray" / f"{k:05d}.json")
