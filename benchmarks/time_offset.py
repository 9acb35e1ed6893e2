"""Radar-camera time offset: caal calibrate's estimate against the simulator's truth.

Each session is a simulated continuous recording (a recording folder: 30 Hz camera, 15 Hz radar, the
target held still at each pose and carried between poses, stamp jitter +-1 ms) whose radar clock is off by
an offset drawn uniformly from -50...+50 ms. ``caal calibrate`` runs with its defaults (the offset is
estimated whenever the target moves between still windows) and the table compares its
``time_offset_s`` / ``sigma_time_offset_s`` with the truth.

    python benchmarks/time_offset.py [--sessions 20] [--poses 12] [--seed 500]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from caal.calibration.pipeline import calibrate_session
from caal.geometry import rotation_angle_deg
from caal.sim.bags import simulate_calibration_bag
from caal.sim.calibration_session import SessionSpec
from caal.sim.recording import RecordingSpec


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sessions", type=int, default=20)
    parser.add_argument("--poses", type=int, default=12)
    parser.add_argument("--max-offset-ms", type=float, default=50.0)
    parser.add_argument("--seed", type=int, default=500)
    args = parser.parse_args()
    offsets = np.random.default_rng(args.seed).uniform(-args.max_offset_ms, args.max_offset_ms, args.sessions) / 1000.0
    rows = []
    print(f"{args.sessions} simulated recordings, {args.poses} poses each (hold 1.0 s, move 0.6 s), offsets uniform in +-{args.max_offset_ms:g} ms")
    print()
    print("| seed | true offset [ms] | estimate [ms] | error [ms] | 1-sigma [ms] | error / sigma | scans (moving) | rotation error [deg] | translation error [cm] | time [s] |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory(prefix="caal_offset_") as tmp:
        for k, offset in enumerate(offsets):
            seed = args.seed + k
            folder = Path(tmp) / f"recording{k}"
            spec = RecordingSpec(SessionSpec(num_poses=args.poses), time_offset_s=float(offset))
            recording = simulate_calibration_bag(Path(tmp) / f"bag{k}.mcap", folder, seed, spec, progress=False)[0]
            start = time.perf_counter()
            result = calibrate_session(folder, progress=False)
            seconds = time.perf_counter() - start
            truth = __import__("yaml").safe_load((folder / "truth.yaml").read_text())
            T_true = np.array(truth["T_cam_radar"])
            rotation = rotation_angle_deg(T_true[:3, :3], result.T_cam_radar[:3, :3])
            translation = 100 * float(np.linalg.norm(T_true[:3, 3] - result.T_cam_radar[:3, 3]))
            if "time_offset_s" not in result.extra:
                print(f"| {seed} | {1000 * offset:+.1f} | not estimated: {result.extra.get('time_offset_not_estimated')} | | | | | {rotation:.3f} | {translation:.2f} | {seconds:.1f} |")
                rows.append((offset, np.nan, np.nan))
                continue
            estimate, sigma = result.extra["time_offset_s"], result.extra["sigma_time_offset_s"]
            fit = result.extra["time_offset_fit"]
            error = estimate - offset
            rows.append((offset, estimate, sigma))
            print(f"| {seed} | {1000 * offset:+.1f} | {1000 * estimate:+.1f} | {1000 * error:+.2f} | {1000 * sigma:.2f} | {error / sigma:+.2f} | "
                  f"{fit['scans']} ({fit['moving_scans']}) | {rotation:.3f} | {translation:.2f} | {seconds:.1f} |")
            del recording
    data = np.array(rows)
    estimated = np.isfinite(data[:, 1])
    errors = np.abs(data[estimated, 1] - data[estimated, 0])
    z = errors / data[estimated, 2]
    print()
    print(f"estimated in {int(estimated.sum())} of {len(data)} recordings")
    if estimated.any():
        print(f"|error|: mean {1000 * errors.mean():.2f} ms, RMS {1000 * np.sqrt(np.mean(errors**2)):.2f} ms, max {1000 * errors.max():.2f} ms; "
              f"within 2 ms: {int((errors <= 0.002).sum())} of {len(errors)}")
        print(f"reported 1-sigma: median {1000 * np.median(data[estimated, 2]):.2f} ms; truth within 1 sigma {100 * np.mean(z <= 1):.0f} % (68 % expected), "
              f"within 2 sigma {100 * np.mean(z <= 2):.0f} % (95 % expected)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
