"""Ego-motion on simulated drives: the radar's velocity from each scan's Doppler and the yaw rate from registering
consecutive scans (``caal.temporal.ego_motion``), against the drive's truth.

Held-out drive seeds (``--first-seed``, default 100; tuning used seeds 4-6). References in the same run: a
yaw rate of zero (what a tool without registration assumes) and, for the velocity, the previous scan's
estimate (a tracker's prediction without this scan). Printed: median / 95th percentile of the error, the share
of scans whose velocity error lies inside its own 99 % covariance ellipse (horizontal), the dead-reckoned pose's
error at the end of each drive, and the time per scan.

    python benchmarks/ego_motion.py [--drives 20] [--first-seed 100] [--seconds 6]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.stats import chi2

from caal.sim.drive import DriveSpec, simulate_drive
from caal.temporal.ego_motion import integrate_poses, scan_motions


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--drives", type=int, default=20)
    parser.add_argument("--first-seed", type=int, default=100)
    parser.add_argument("--seconds", type=float, default=6.0)
    args = parser.parse_args()
    velocity_error, previous_error, inside, yaw_error, yaw_zero, seconds, scans = [], [], [], [], [], 0.0, 0
    no_estimate = 0
    drift, yaw_drift = [], []
    for seed in range(args.first_seed, args.first_seed + args.drives):
        drive = simulate_drive(seed, DriveSpec(duration_s=args.seconds, masks=False))
        inputs = [(f.stamp_ns, f.columns[:, :3].astype(float), f.columns[:, 4].astype(float)) for f in drive.frames]
        start = time.perf_counter()
        motions = scan_motions(inputs)
        seconds += time.perf_counter() - start
        scans += len(inputs)
        # dead reckoning over the whole drive: where the last scan's pose ends up, against the truth
        poses = integrate_poses([f.stamp_ns for f in drive.frames], motions)
        true = np.linalg.inv(drive.frames[0].T_world_radar) @ drive.frames[-1].T_world_radar
        drift.append(100 * np.linalg.norm(poses[-1, :2, 3] - true[:2, 3]) / max(np.linalg.norm(true[:2, 3]), 1.0))
        yaw_drift.append(abs(np.degrees(np.arctan2(poses[-1, 1, 0], poses[-1, 0, 0]) - np.arctan2(true[1, 0], true[0, 0]))))
        for k, (motion, frame) in enumerate(zip(motions, drive.frames)):
            if motion.velocity is None:
                no_estimate += 1
                continue
            error = motion.velocity.velocity_radar_mps[:2] - frame.velocity_radar_mps[:2]
            velocity_error.append(np.linalg.norm(error))
            inside.append(error @ np.linalg.solve(motion.velocity.covariance_mps2[:2, :2], error) <= chi2.ppf(0.99, 2))
            if k and motions[k - 1].velocity is not None:
                previous_error.append(np.linalg.norm(motions[k - 1].velocity.velocity_radar_mps[:2] - frame.velocity_radar_mps[:2]))
            if motion.yaw_rate_rad_s is not None:
                true = np.degrees((drive.frames[k - 1].yaw_rate_rad_s + frame.yaw_rate_rad_s) / 2)
                yaw_error.append(abs(np.degrees(motion.yaw_rate_rad_s) - true))
                yaw_zero.append(abs(true))
    print(f"{args.drives} drives (seeds {args.first_seed}-{args.first_seed + args.drives - 1}), {args.seconds:g} s at 13 Hz each, {scans} scans; "
          f"no velocity estimate on {no_estimate}")
    print()
    print("| quantity | caal: median | caal: 95th pct | reference | reference: median | reference: 95th pct |")
    print("|---|---|---|---|---|---|")
    print(f"| radar velocity error, m/s (horizontal) | {np.median(velocity_error):.3f} | {np.percentile(velocity_error, 95):.3f} | previous scan's estimate | "
          f"{np.median(previous_error):.3f} | {np.percentile(previous_error, 95):.3f} |")
    print(f"| yaw-rate error, deg/s | {np.median(yaw_error):.2f} | {np.percentile(yaw_error, 95):.2f} | zero yaw rate | {np.median(yaw_zero):.2f} | {np.percentile(yaw_zero, 95):.2f} |")
    print()
    print(f"dead reckoning over a drive: position error at its end {np.median(drift):.2f} % of the distance travelled (median; worst "
          f"{max(drift):.2f} %), heading error {np.median(yaw_drift):.2f} deg (worst {max(yaw_drift):.2f} deg)")
    print(f"velocity error inside its 99 % covariance ellipse: {100 * np.mean(inside):.1f} % of scans; time {1000 * seconds / scans:.1f} ms per scan")


if __name__ == "__main__":
    main()
