"""Throughput of ``caal label --temporal`` against ``caal label`` on the same drive, as a user runs it (the whole
command, default workers), runs interleaved so that both see the same machine.

Two simulated drives as bags (``caal simulate drive``): one with the ego's odometry (``/odom``, ``/tf_static``:
tracking takes its poses) and one without (the ego motion is registered from the radar). Printed per drive:
the median and the best wall time of each over the runs, and the ratio of throughputs (time without / time
with; the goal is >= 0.5).

    python benchmarks/temporal_throughput.py [--seconds 60] [--runs 5] [--seed 131]
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def wall_s(command: list[str]) -> float:
    start = time.perf_counter()
    subprocess.run(command, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--seed", type=int, default=131)
    args = parser.parse_args()
    caal = [sys.executable, "-m", "caal"]
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        print(f"drives of {args.seconds:g} s at 13 Hz ({int(args.seconds * 13)} scans), seed {args.seed}; {args.runs} runs each, interleaved")
        print()
        print("| drive | caal label: median s | best s | --temporal: median s | best s | throughput ratio (median) | (best) |")
        print("|---|---|---|---|---|---|---|")
        for name, extra in (("with odometry", []), ("without odometry (ego motion from the radar)", ["--no-odometry"])):
            bag, sim = tmp / f"{len(extra)}.mcap", tmp / f"sim{len(extra)}"
            subprocess.run(caal + ["simulate", "drive", "--bag", str(bag), "--out", str(sim), "--seconds", str(args.seconds), "--seed", str(args.seed),
                                   "--quiet", *extra], check=True, stdout=subprocess.DEVNULL)
            label = caal + ["label", str(bag), "--masks", str(sim / "masks"), "--calibration", str(sim / "calibration"), "--quiet"]
            times = {"plain": [], "temporal": []}
            for _ in range(args.runs):
                for kind, flags in (("plain", []), ("temporal", ["--temporal"])):
                    out = tmp / "labels"
                    shutil.rmtree(out, ignore_errors=True)
                    times[kind].append(wall_s(label + ["--out", str(out), *flags]))
            plain, temporal = np.array(times["plain"]), np.array(times["temporal"])
            print(f"| {name} | {np.median(plain):.2f} | {plain.min():.2f} | {np.median(temporal):.2f} | {temporal.min():.2f} | "
                  f"{np.median(plain) / np.median(temporal):.2f} | {plain.min() / temporal.min():.2f} |")


if __name__ == "__main__":
    main()
