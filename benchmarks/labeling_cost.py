"""Labeling cost growth: how one frame's time grows with its radar points and its instance masks.

One synthetic frame (``labeling_speed.synthetic_frame``: points uniform over 3-60 m ahead, elliptical masks at
1920x1080 in COCO RLE) per size; each method's ``label`` on the decoded masks (the masks JSON parsed and the RLE
strings turned into runs once, outside the timing), best of ``--repeats``, one process, one thread. The cost
per point is the slope between two point counts at 20 masks, the cost per mask the slope between two mask
counts at 10^4 points; a fixed numpy kernel's time is printed beside them (these VMs' speed varies).

    python benchmarks/labeling_cost.py [--repeats 5] [--methods robust,paper]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

sys.path.insert(0, str(Path(__file__).resolve().parent))
from labeling_speed import instance_masks, synthetic_frame  # noqa: E402

from caal.labeling.classes import ClassMap  # noqa: E402
from caal.labeling.methods import LABELING_METHODS  # noqa: E402

POINTS = (1_000, 10_000, 100_000)
MASKS = (5, 20, 80)


def machine_kernel_ms() -> float:
    """A fixed numpy workload (sort 10^6 floats, a 300x300 matrix product), best of 5, ms: the machine's speed."""
    rng = np.random.default_rng(0)
    values, matrix = rng.random(1_000_000), rng.random((300, 300))
    best = np.inf
    for _ in range(5):
        start = time.perf_counter()
        np.sort(values)
        matrix @ matrix
        best = min(best, time.perf_counter() - start)
    return 1000 * best


def frame_seconds(method, points: int, masks: int, repeats: int) -> float:
    frame, entries = synthetic_frame(np.random.default_rng(points + masks), points, masks)
    decoded = instance_masks(entries)
    config = method.config()
    best = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        method.label(frame, decoded, config, ClassMap())
        best = min(best, time.perf_counter() - start)
    return best


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--methods", default="robust,paper")
    args = parser.parse_args()
    print(f"machine: fixed numpy kernel {machine_kernel_ms():.1f} ms (sort 1e6 + 300x300 matmul, best of 5)")
    with threadpool_limits(1):
        for name in args.methods.split(","):
            method = LABELING_METHODS.get(name)()
            print(f"\nmethod {name}: ms per frame (label only; masks parsed beforehand)")
            print("| points \\ masks | " + " | ".join(str(m) for m in MASKS) + " |")
            print("|---" * (len(MASKS) + 1) + "|")
            table = {}
            for points in POINTS:
                table[points] = [frame_seconds(method, points, masks, args.repeats) for masks in MASKS]
                print(f"| {points} | " + " | ".join(f"{1000 * s:.2f}" for s in table[points]) + " |")
            at20 = MASKS.index(20)
            per_point = [(table[b][at20] - table[a][at20]) / (b - a) for a, b in zip(POINTS, POINTS[1:])]
            per_mask = {points: (table[points][-1] - table[points][0]) / (MASKS[-1] - MASKS[0]) for points in POINTS[1:]}
            print(f"per point (20 masks): {', '.join(f'{1e6 * c:.2f} us ({a}-{b})' for c, a, b in zip(per_point, POINTS, POINTS[1:]))}")
            print(f"per mask: {', '.join(f'{1e6 * c:.0f} us at {p} points' for p, c in per_mask.items())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
