"""The Ray executor against the local one on this machine: wall time, and whether the outputs are identical.

``caal label`` (defaults) on the throughput benchmark's data set, and ``caal segment`` with the small random
Mask2Former of the segmentation benchmark, each run locally and with ``--executor ray`` (a local Ray of
``--workers`` CPUs started by the run: its start-up is part of the wall time). Needs the extras
``caal[ray,segment]``.

    python benchmarks/ray_vs_local.py [--frames 2000] [--images 8] [--workers 2]
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from labeling_throughput import build_dataset  # noqa: E402
from segment_speed import write_images, write_model  # noqa: E402

#: outputs that tell two runs apart by design: the manifest's line order, the report's run time
RUN_RECORDS = {".caal_manifest.jsonl", "report.md"}


def outputs(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file() and p.name not in RUN_RECORDS}


def timed(command: list[str]) -> float:
    start = time.perf_counter()
    done = subprocess.run(command, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(command[:4])} failed ({done.returncode}): {done.stderr.strip()[-1500:]}")
    return time.perf_counter() - start


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=2000)
    parser.add_argument("--images", type=int, default=8)
    parser.add_argument("--workers", default="2")
    args = parser.parse_args()
    root = Path(tempfile.mkdtemp(prefix="caal_ray_"))
    caal = [sys.executable, "-m", "caal"]
    try:
        data, masks = build_dataset(root, args.frames)
        write_model(root / "model", "small")
        write_images(root / "images", args.images)
        rows = []
        for executor in ("local", "ray"):
            seconds = timed(caal + ["label", str(data), "--format", "vod", "--masks", str(masks), "--out", str(root / f"labels_{executor}"),
                                    "--workers", args.workers, "--executor", executor, "--quiet"])
            rows.append((f"caal label, {args.frames} frames", executor, seconds))
        same_labels = outputs(root / "labels_local") == outputs(root / "labels_ray")
        for executor in ("local", "ray"):
            seconds = timed(caal + ["segment", str(root / "images"), "--model", str(root / "model"), "--out", str(root / f"masks_{executor}"),
                                    "--batch-size", "2", "--workers", args.workers, "--executor", executor, "--quiet"])
            rows.append((f"caal segment, {args.images} images", executor, seconds))
        same_masks = outputs(root / "masks_local") == outputs(root / "masks_ray")
        print(f"--workers {args.workers}; wall time of the whole process (a local Ray's start-up included)")
        print("| run | executor | seconds |")
        print("|---|---|---|")
        for title, executor, seconds in rows:
            print(f"| {title} | {executor} | {seconds:.1f} |")
        print(f"labels identical byte for byte: {same_labels} ({len(outputs(root / 'labels_local'))} files); "
              f"masks identical byte for byte: {same_masks} ({len(outputs(root / 'masks_local'))} files)")
    finally:
        shutil.rmtree(root, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
