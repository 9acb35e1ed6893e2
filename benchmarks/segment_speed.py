"""``caal segment`` throughput: images/s of Mask2Former with random weights (speed does not depend on them).

Writes a checkpoint folder (config, random weights, preprocessor) and N 1920x1080 JPEG images, then runs
``caal segment`` as a user does (whole process: start-up, decoding in threads, model, RLE encoding, writing)
for each batch size, and times decoding alone (the read limit) in the same run.

- ``--config small`` (default, for CPUs): Swin-Tiny Mask2Former (the architecture of
  facebook/mask2former-swin-tiny-coco-instance: 100 queries, 80 classes), input shortest edge 384 px.
- ``--config full``: Swin-Large Mask2Former (facebook/mask2former-swin-large-coco-instance: 200 queries,
  80 classes), input shortest edge 800 px: for a GPU (``--device cuda``; float16 by default there).

    python benchmarks/segment_speed.py [--config small|full] [--device cpu|cuda] [--images 16] [--batch-sizes 1 4 8]
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

CONFIGS = {
    # backbone (embed_dim, depths, heads, window), queries, input shortest edge
    "small": ((96, [2, 2, 6, 2], [3, 6, 12, 24], 7), 100, 384),
    "full": ((192, [2, 2, 18, 2], [6, 12, 24, 48], 12), 200, 800),
}


def write_model(folder: Path, config: str) -> None:
    import torch
    from transformers import Mask2FormerConfig, Mask2FormerForUniversalSegmentation, Mask2FormerImageProcessor, SwinConfig

    (embed, depths, heads, window), queries, edge = CONFIGS[config]
    torch.manual_seed(0)
    backbone = SwinConfig(embed_dim=embed, depths=depths, num_heads=heads, window_size=window, out_features=["stage1", "stage2", "stage3", "stage4"])
    labels = {k: f"class{k}" for k in range(80)}
    model = Mask2FormerForUniversalSegmentation(Mask2FormerConfig(backbone_config=backbone, num_queries=queries, num_labels=80, id2label=labels,
                                                                  label2id={v: k for k, v in labels.items()})).eval()
    model.save_pretrained(folder)
    Mask2FormerImageProcessor(size={"shortest_edge": edge, "longest_edge": int(edge * 1333 / 800)}).save_pretrained(folder)


def write_images(folder: Path, count: int) -> None:
    folder.mkdir(parents=True)
    rng = np.random.default_rng(0)
    base = cv2.resize(rng.integers(0, 255, (108, 192, 3), dtype=np.uint8), (1920, 1080), interpolation=cv2.INTER_CUBIC)
    for k in range(count):
        image = np.roll(base, 37 * k, axis=1)
        cv2.imwrite(str(folder / f"{k:06d}.jpg"), image, [cv2.IMWRITE_JPEG_QUALITY, 90])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", choices=list(CONFIGS), default="small")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--images", type=int, default=16)
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[1, 4])
    parser.add_argument("--threshold", type=float, default=0.5)
    args = parser.parse_args()
    root = Path(tempfile.mkdtemp(prefix="caal_segbench_"))
    try:
        start = time.perf_counter()
        write_model(root / "model", args.config)
        write_images(root / "images", args.images)
        print(f"model ({args.config}, random weights) and {args.images} 1920x1080 JPEGs written in {time.perf_counter() - start:.0f} s")
        start = time.perf_counter()
        for path in sorted((root / "images").glob("*.jpg")):
            cv2.imdecode(np.fromfile(path, np.uint8), cv2.IMREAD_COLOR)
        decode_s = time.perf_counter() - start
        print(f"device {args.device}; whole process per run (start-up and model loading included)")
        print("| run | seconds | images/s |")
        print("|---|---|---|")
        print(f"| decoding the JPEGs alone, 1 thread | {decode_s:.2f} | {args.images / decode_s:.1f} |")
        for batch in args.batch_sizes:
            out = root / f"out{batch}"
            command = [sys.executable, "-m", "caal", "segment", str(root / "images"), "--model", str(root / "model"), "--out", str(out),
                       "--device", args.device, "--batch-size", str(batch), "--threshold", str(args.threshold), "--quiet"]
            start = time.perf_counter()
            done = subprocess.run(command, capture_output=True, text=True)
            elapsed = time.perf_counter() - start
            if done.returncode != 0:
                raise SystemExit(f"caal segment failed: {done.stderr.strip()[-2000:]}")
            steady = done.stdout.strip().splitlines()[-1]
            print(f"| caal segment --batch-size {batch} | {elapsed:.1f} | {args.images / elapsed:.2f} |")
            print(f"|   (its own line: {steady.split(' -> ')[0]}) | | |")
    finally:
        shutil.rmtree(root, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
