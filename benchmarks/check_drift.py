"""``caal check``: detection of extrinsic drift on simulated drives, false alarms, and the correction's error.

Each drive is the labeling simulator (View-of-Delft-like radar with ego-compensated Doppler, instance
masks with a segmenter's errors), 100 frames. The extrinsic judged is the true one composed with

* "correct": a calibration-grade error of 0.1 deg about a random axis (what a good calibration leaves);
* a drift of 0.5, 1 or 2 deg about a random axis, on top of that.

Per case: how often a drift is flagged, the correction's error against the truth (the rotation that
restores the true extrinsic), and how often the truth lies within the reported covariance's 95 %
region (3-DoF chi-square 7.81). Drives with seeds 0-3 were used to choose the settings; these start at
``--seed`` (default 100).

    python benchmarks/check_drift.py [--drives 50] [--frames 100] [--seed 100]
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from caal.check import CheckConfig, check_extrinsic, prepare_frame
from caal.geometry import make_transform, matrix_to_rvec, rvec_to_matrix
from caal.io.masks import masks_from_entries
from caal.sim.labeling_scene import LabelingSceneSpec, draw_rig, simulate_frame

CASES = [("correct", 0.0), ("drift 0.5 deg", 0.5), ("drift 1 deg", 1.0), ("drift 2 deg", 2.0)]
CHI2_3_95 = 7.81


def unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--drives", type=int, default=50)
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--seed", type=int, default=100)
    args = parser.parse_args()
    config = CheckConfig()
    outcome = {name: [] for name, _ in CASES}
    check_seconds = []
    for k in range(args.drives):
        seed = args.seed + k
        spec = LabelingSceneSpec(num_frames=args.frames)
        rng = np.random.default_rng(seed)
        T_true, _, camera = draw_rig(rng, spec)
        frames = []
        for index in range(args.frames):
            columns, _, _, _, entries = simulate_frame(rng, spec, T_true, camera.camera_matrix)
            prepared = prepare_frame(str(index), columns[:, :3], columns[:, 5], columns[:, 3], masks_from_entries(entries, spec.image_size), config)
            if prepared is not None:
                frames.append(prepared)
        errors_rng = np.random.default_rng([seed, 1])
        residual = rvec_to_matrix(unit(errors_rng) * np.radians(0.1))
        for name, drift in CASES:
            T = make_transform(rvec_to_matrix(unit(errors_rng) * np.radians(drift)) @ residual @ T_true[:3, :3], T_true[:3, 3])
            start = time.perf_counter()
            result = check_extrinsic(frames, T, camera, config)
            check_seconds.append(time.perf_counter() - start)
            truth = matrix_to_rvec(T_true[:3, :3] @ T[:3, :3].T)  # the correction that restores the truth
            error = result.correction_rvec - truth
            inside = float(error @ np.linalg.solve(result.covariance, error)) <= CHI2_3_95
            outcome[name].append((result.flagged, np.degrees(np.linalg.norm(truth)), np.degrees(np.linalg.norm(error)), inside, result.frames))
    print(f"caal check on {args.drives} simulated drives x {args.frames} frames (seeds {args.seed}-{args.seed + args.drives - 1}); "
          f"{np.mean([o[4] for o in outcome['correct']]):.0f} frames with moving points per drive; {np.mean(check_seconds):.2f} s per check")
    print()
    print("| extrinsic | flagged as drifted | true error [deg], mean | correction error [deg]: median / mean / max | truth in 95 % region |")
    print("|---|---|---|---|---|")
    for name, _ in CASES:
        o = np.array(outcome[name], dtype=float)
        print(f"| {name} | {int(o[:, 0].sum())} / {len(o)} ({100 * o[:, 0].mean():.0f} %) | {o[:, 1].mean():.2f} | "
              f"{np.median(o[:, 2]):.3f} / {o[:, 2].mean():.3f} / {o[:, 2].max():.3f} | {100 * o[:, 3].mean():.0f} % |")
    print("('correct' rows count false alarms: a 0.1 deg calibration-grade error is not a drift)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
