"""Batch labeling throughput: ``caal label`` as a user runs it (whole process) against the read limit.

A View-of-Delft-layout data set of N frames, each with 1,000 radar points (``velodyne/*.bin``), a KITTI
calib file, and 20 instance masks at 1920x1080 in COCO RLE (``masks/*.json``); no images. Timed, in the
same run:

- **read limit**: one process reading every frame's inputs (point bytes -> float32 array, calib text
  parsed, masks JSON parsed) and nothing else, best of 3 (files in the page cache, as for the runs);
- ``caal label DATA --masks M --out O`` with defaults, and with ``--method paper``: wall time of the whole
  process (start-up, resume bookkeeping, every output a default run writes).

``--profile`` adds a cProfile of one in-process, one-worker run of each method (top functions by own time).

    python benchmarks/labeling_throughput.py [--frames 2000] [--workers auto] [--profile] [--compare-src OTHER/src]
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import os
import pstats
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from labeling_speed import synthetic_frame  # noqa: E402

#: distinct mask sets; frames cycle through them (encoding 1080p masks is the slow part of building the set)
MASK_SETS = 40


def build_dataset(root: Path, frames: int, seed: int = 0) -> tuple[Path, Path]:
    """``root/data`` (velodyne/, calib/) and ``root/masks``: ``frames`` frames of 1,000 points, 20 masks each."""
    rng = np.random.default_rng(seed)
    data, masks = root / "data", root / "masks"
    (data / "velodyne").mkdir(parents=True)
    (data / "calib").mkdir()
    masks.mkdir()
    mask_texts, calib_text = [], None
    for _ in range(MASK_SETS):
        frame, entries = synthetic_frame(rng)
        mask_texts.append(json.dumps(entries))
        if calib_text is None:
            K, T = frame.rig.camera.camera_matrix, frame.rig.T_cam_radar
            P2 = np.hstack([K, np.zeros((3, 1))])
            calib_text = f"P2: {' '.join(f'{v:.9g}' for v in P2.ravel())}\nTr_velo_to_cam: {' '.join(f'{v:.9g}' for v in T[:3].ravel())}\n"
    for k in range(frames):
        frame_id = f"{k:06d}"
        n = 1000
        points = np.column_stack([rng.uniform(3, 60, n), rng.uniform(-20, 20, n), rng.uniform(-1, 2, n), rng.normal(0, 6, n),
                                  rng.normal(0, 3, n), rng.normal(0, 1, n), np.zeros(n)]).astype("<f4")
        (data / "velodyne" / f"{frame_id}.bin").write_bytes(points.tobytes())
        (data / "calib" / f"{frame_id}.txt").write_text(calib_text)
        (masks / f"{frame_id}.json").write_text(mask_texts[k % MASK_SETS])
    return data, masks


def read_limit(data: Path, masks: Path) -> float:
    """Seconds to read every frame's inputs once (points, calib rows, masks JSON), one process."""
    from caal.io.kitti import read_kitti_calib

    start = time.perf_counter()
    for path in sorted((data / "velodyne").glob("*.bin")):
        np.frombuffer(path.read_bytes(), dtype="<f4").reshape(-1, 7)
        read_kitti_calib(data / "calib" / f"{path.stem}.txt")
        json.loads((masks / f"{path.stem}.json").read_bytes())
    return time.perf_counter() - start


def run_label(data: Path, masks: Path, out: Path, extra: list[str], caal_src: str | None = None) -> float:
    """Wall seconds of one ``caal label`` process (fresh output folder); ``caal_src``: another caal's ``src``."""
    shutil.rmtree(out, ignore_errors=True)
    command = [sys.executable, "-m", "caal", "label", str(data), "--format", "vod", "--masks", str(masks), "--out", str(out), "--quiet", *extra]
    env = dict(os.environ, PYTHONPATH=caal_src) if caal_src else None
    start = time.perf_counter()
    done = subprocess.run(command, capture_output=True, text=True, env=env)
    elapsed = time.perf_counter() - start
    if done.returncode != 0:
        raise SystemExit(f"caal label failed ({done.returncode}): {done.stderr.strip()[-2000:]}")
    return elapsed


#: stages of a frame, by the function that does each (file suffix, name); cumulative times
STAGES = {
    "read the frame (points, calib)": ("sources/vod.py", "read_frame"),
    "read and decode the masks": ("io/masks.py", "read_frame_masks"),
    "label (the method)": ("labeling/methods.py", "label"),
    "sidecar statistics": ("io/labels.py", "sidecar"),
    "write .label/.conf/.json": ("io/atomic.py", "write_bytes_atomic"),
    "manifest line": ("io/manifest.py", "record"),
    "report.md/png": ("labeling/batch.py", "write_labeling_report"),
    "fingerprints (resume)": ("labeling/batch.py", "frame_fingerprints"),
}


def profile(data: Path, masks: Path, out: Path, method: str, top: int = 18) -> str:
    from caal.labeling.batch import label_dataset
    from caal.labeling.methods import LABELING_METHODS
    from caal.sources import open_source

    shutil.rmtree(out, ignore_errors=True)
    profiler = cProfile.Profile()
    profiler.enable()
    label_dataset(open_source(data, "vod"), masks, out, LABELING_METHODS.get(method)().config(), 1, progress=False, method=method)
    profiler.disable()
    stats = pstats.Stats(profiler)
    total = sum(entry[2] for entry in stats.stats.values())  # own times add up to the whole
    cumulative = {}
    for (filename, _, name), entry in stats.stats.items():
        for stage, (where, function) in STAGES.items():
            if filename.endswith(where) and name == function:
                cumulative[stage] = cumulative.get(stage, 0.0) + entry[3]
    lines = [f"| stage ({method}, 1 worker, under cProfile) | share of the time |", "|---|---|"]
    lines += [f"| {stage} | {100 * cumulative.get(stage, 0.0) / total:.0f} % |" for stage in STAGES]
    stream = io.StringIO()
    stats.stream = stream
    stats.sort_stats("tottime").print_stats(top)
    return "\n".join(lines) + "\n\n" + stream.getvalue()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=2000)
    parser.add_argument("--workers", default=None, help="--workers for caal label (default: caal's own default)")
    parser.add_argument("--profile", action="store_true", help="also profile one-worker runs in this process")
    parser.add_argument("--keep", metavar="DIR", help="build the data set here and keep it (reused when present)")
    parser.add_argument("--compare-src", metavar="SRC", help="also time another caal (its src folder, e.g. a git worktree of an earlier commit), run by run")
    args = parser.parse_args()
    root = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="caal_throughput_"))
    try:
        if not (root / "data").exists():
            start = time.perf_counter()
            build_dataset(root, args.frames)
            print(f"built {args.frames} frames (1000 points, 20 RLE masks at 1920x1080 each) in {time.perf_counter() - start:.0f} s")
        data, masks = root / "data", root / "masks"
        frames = len(list((data / "velodyne").glob("*.bin")))
        extra = [] if args.workers is None else ["--workers", args.workers]
        read_s = min(read_limit(data, masks) for _ in range(3))  # warm: the label runs read the files from the page cache too
        rows = [("read limit: points + calib + masks JSON, 1 process", read_s)]
        for title, flags in (("caal label (defaults: robust)", []), ("caal label --method paper", ["--method", "paper"])):
            title += f"{' --workers ' + args.workers if args.workers else ''}"
            if args.compare_src:  # the other caal first, then this one: interleaved, in the same run
                rows.append((f"{title}, {args.compare_src}", run_label(data, masks, root / "out", flags + extra, args.compare_src)))
            rows.append((title, run_label(data, masks, root / "out", flags + extra)))
        print(f"{frames} frames, {os.cpu_count()} cores; whole process, every output a default run writes")
        print("| run | seconds | frames/s | x read limit |")
        print("|---|---|---|---|")
        for title, seconds in rows:
            print(f"| {title} | {seconds:.2f} | {frames / seconds:.0f} | {seconds / read_s:.1f} |")
        if args.profile:
            for method in ("robust", "paper"):
                print(f"\nprofile, {method}, 1 worker, in process:")
                print(profile(data, masks, root / "out_profile", method))
    finally:
        if not args.keep:
            shutil.rmtree(root, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
