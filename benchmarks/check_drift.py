"""``caal check``: detection of extrinsic drift on simulated drives, false alarms, and the correction's error.

Each drive is the labeling simulator (View-of-Delft-like radar with ego-compensated Doppler, instance
masks with a segmenter's errors), 100 frames. The extrinsic judged is the true one composed with

* "correct": a calibration-grade error of 0.1 deg about a random axis (what a good calibration leaves);
* a drift of 0.5, 1 or 2 deg about a random axis, or of 5 or 10 cm along a random direction, on top of that.

Per case: how often a drift is flagged, the correction's error against the truth (the rotation that
restores the true extrinsic), and how often the truth lies within the reported covariance's 95 %
region (3-DoF chi-square 7.81). Drives with seeds 0-9 were used to choose the settings (the likelihood's
noise, floor and ``min_drift_deg``; 10-29 to confirm them); report on others: these start at ``--seed``
(default 100). ``--doppler raw`` gives the check the raw Doppler only, as most ROS drivers publish it
(bags and recordings): caal then compensates it with the radar velocity of each scan's static points, as
``caal check`` does. (A radar without Doppler is refused by ``caal check``.)

    python benchmarks/check_drift.py [--drives 50] [--frames 100] [--seed 100] [--doppler compensated|raw]
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from caal.check import CheckConfig, check_extrinsic, compensated_velocity, prepare_frame
from caal.geometry import make_transform, matrix_to_rvec, rvec_to_matrix
from caal.io.masks import masks_from_entries
from caal.sim.labeling_scene import LabelingSceneSpec, draw_rig, simulate_frame

#: (name, rotation drift deg, translation drift m), each about / along a random direction
CASES = [("correct", 0.0, 0.0), ("drift 0.5 deg", 0.5, 0.0), ("drift 1 deg", 1.0, 0.0), ("drift 2 deg", 2.0, 0.0),
         ("translation 5 cm", 0.0, 0.05)]
CHI2_3_95 = 7.81


def unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--drives", type=int, default=50)
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--seed", type=int, default=100)
    parser.add_argument("--doppler", choices=("compensated", "raw"), default="compensated",
                        help="what velocity the check gets: the data set's compensated one, or the raw Doppler (compensated by caal)")
    parser.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="a CheckConfig field, e.g. outlier_floor=0.2 (tuning)")
    args = parser.parse_args()
    config = CheckConfig(**{k: float(v) for k, v in (item.split("=", 1) for item in args.set)})
    outcome = {name: [] for name, _, _ in CASES}
    check_seconds = []
    for k in range(args.drives):
        seed = args.seed + k
        spec = LabelingSceneSpec(num_frames=args.frames)
        rng = np.random.default_rng(seed)
        T_true, _, camera = draw_rig(rng, spec)
        frames = []
        for index in range(args.frames):
            columns, _, _, _, entries = simulate_frame(rng, spec, T_true, camera.camera_matrix)
            velocity = columns[:, 5]
            if args.doppler == "raw":
                velocity, _ = compensated_velocity(columns[:, :3], columns[:, 4], None, np.random.default_rng([seed, index]))
            prepared = prepare_frame(str(index), columns[:, :3], velocity, masks_from_entries(entries, spec.image_size),
                                     float(camera.camera_matrix[0, 0]), config)
            if prepared is not None:
                frames.append(prepared)
        errors_rng = np.random.default_rng([seed, 1])
        residual = rvec_to_matrix(unit(errors_rng) * np.radians(0.1))
        for name, drift, shift in CASES:
            T = make_transform(rvec_to_matrix(unit(errors_rng) * np.radians(drift)) @ residual @ T_true[:3, :3], T_true[:3, 3] + unit(errors_rng) * shift)
            start = time.perf_counter()
            result = check_extrinsic(frames, T, camera, config)
            check_seconds.append(time.perf_counter() - start)
            truth = matrix_to_rvec(T_true[:3, :3] @ T[:3, :3].T)  # the correction that restores the truth
            error = result.correction_rvec - truth
            inside = float(error @ np.linalg.solve(result.covariance, error)) <= CHI2_3_95
            # is the written correction (when flagged) nearer the truth than the input?
            before = np.degrees(np.linalg.norm(truth)), 100 * np.linalg.norm(T_true[:3, 3] - T[:3, 3])
            out = result.T_cam_radar_corrected if result.flagged else T
            after = np.degrees(np.linalg.norm(matrix_to_rvec(T_true[:3, :3] @ out[:3, :3].T))), 100 * np.linalg.norm(T_true[:3, 3] - out[:3, 3])
            worse = result.flagged and (after[0] > before[0] + 0.05 or after[1] > before[1] + 1.0)
            outcome[name].append((result.flagged, before[0], np.degrees(np.linalg.norm(error)), inside, result.frames,
                                  getattr(result, "translation_flagged", False), before[1], after[1], worse))
    print(f"caal check on {args.drives} simulated drives x {args.frames} frames (seeds {args.seed}-{args.seed + args.drives - 1}, Doppler: {args.doppler}); "
          f"{np.mean([o[4] for o in outcome['correct']]):.0f} frames with moving points per drive; {np.mean(check_seconds):.2f} s per check")
    print()
    print("| extrinsic | flagged as drifted | of them for translation | true error [deg / cm], mean | rotation correction error [deg]: median / mean / max "
          "| truth in 95 % region | translation error written [cm], mean | written worse than the input |")
    print("|---|---|---|---|---|---|---|---|")
    for name, _, _ in CASES:
        o = np.array(outcome[name], dtype=float)
        print(f"| {name} | {int(o[:, 0].sum())} / {len(o)} ({100 * o[:, 0].mean():.0f} %) | {int(o[:, 5].sum())} | {o[:, 1].mean():.2f} / {o[:, 6].mean():.1f} | "
              f"{np.median(o[:, 2]):.3f} / {o[:, 2].mean():.3f} / {o[:, 2].max():.3f} | {100 * o[:, 3].mean():.0f} % | {o[:, 7].mean():.1f} | {int(o[:, 8].sum())} |")
    print("('correct' rows count false alarms: a 0.1 deg calibration-grade error is not a drift; 'worse': flagged and the written extrinsic "
          "is over 0.05 deg or 1 cm further from the truth than the input)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
