"""Ego-motion on simulated drives: the radar's velocity from each scan's Doppler and the yaw rate from registering
consecutive scans (``caal.temporal.ego_motion``), against the drive's truth.

Held-out drive seeds (``--first-seed``, default 100; tuning used seeds 4-6). References in the same run: a
yaw rate of zero (what a tool without registration assumes) and, for the velocity, the previous scan's
estimate (a tracker's prediction without this scan). Printed: median / 95th percentile of the error, the share
of scans whose velocity error lies inside its own 99 % covariance ellipse (horizontal), the dead-reckoned pose's
error at the end of each drive, and the time per scan.

On ``../shared/data/aimotive_seq`` (25 consecutive real frames at 15 Hz, front and rear long-range radar;
no odometry ships with it) the figures are what the data allows: both radars sit on one rigid body, so their
velocities (turned into the body frame) must agree along the car's axis, and their sideways difference over
the 4.9 m between them is the yaw rate (Kellner et al., two Doppler radars), against which the yaw rate from
registering the front radar's consecutive scans is compared.

With ``--bags N``: N of the drives also as bags whose ego motion is an IMU (``caal simulate drive --ego-topics imu``:
a gyro at 100 Hz with 0.3 deg/s noise per sample and a 0.05 deg/s bias) or nothing (``--no-odometry``), labeled with
``caal label --tracks``: the yaw rate in ``ego_motion.jsonl`` (the IMU's, or the registration's) against the truth.

    python benchmarks/ego_motion.py [--drives 20] [--first-seed 100] [--seconds 6] [--aimotive DIR] [--bags 0]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from scipy.stats import chi2

from caal.ego_motion import estimate_ego_velocity
from caal.sim.drive import DriveSpec, simulate_drive
from caal.temporal.ego_motion import integrate_poses, scan_motions


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--drives", type=int, default=20)
    parser.add_argument("--first-seed", type=int, default=100)
    parser.add_argument("--seconds", type=float, default=6.0)
    parser.add_argument("--aimotive", type=Path, default=Path(__file__).resolve().parents[1].parent / "shared" / "data" / "aimotive_seq")
    parser.add_argument("--bags", type=int, default=0, help="also this many drives as bags: the yaw rate from an IMU against registration")
    args = parser.parse_args()
    if args.bags:
        bags(args.first_seed, args.bags, args.seconds)
        print()
    if args.aimotive.is_dir():
        aimotive(args.aimotive)
        print()
    velocity_error, previous_error, inside, yaw_error, yaw_zero, seconds, scans = [], [], [], [], [], 0.0, 0
    no_estimate = 0
    drift, yaw_drift, yaw_z = [], [], []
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
                yaw_z.append((np.degrees(motion.yaw_rate_rad_s) - true) / np.degrees(motion.yaw_rate_sigma_rad_s))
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
    yaw_z = np.array(yaw_z)
    print(f"yaw-rate error within its own 1.96 sigma: {100 * np.mean(np.abs(yaw_z) < 1.96):.1f} % of scan pairs (rms error / sigma {np.sqrt(np.mean(yaw_z**2)):.2f})")
    print(f"velocity error inside its 99 % covariance ellipse: {100 * np.mean(inside):.1f} % of scans; time {1000 * seconds / scans:.1f} ms per scan")


def bags(first_seed: int, count: int, seconds: float) -> None:
    """The yaw rate ``caal label --tracks`` uses, from an IMU topic or from registration, on the same drives."""
    import contextlib
    import io
    import tempfile

    from caal.cli import main as caal

    errors = {"imu": [], "none": []}
    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(first_seed, first_seed + count):
            for ego, flags in (("imu", ["--ego-topics", "imu"]), ("none", ["--no-odometry"])):
                bag, sim, out = Path(tmp) / f"{seed}{ego}.mcap", Path(tmp) / f"{seed}{ego}", Path(tmp) / f"{seed}{ego}_labels"
                with contextlib.redirect_stdout(io.StringIO()):
                    caal(["simulate", "drive", "--bag", str(bag), "--out", str(sim), "--seconds", str(seconds), "--seed", str(seed), "--quiet", *flags])
                    caal(["label", str(bag), "--masks", str(sim / "masks"), "--calibration", str(sim / "calibration"), "--out", str(out), "--tracks", "--quiet"])
                truth = np.loadtxt(sim / "truth" / "ego.csv", delimiter=",", skiprows=1)
                rows = [json.loads(line) for line in (out / "ego_motion.jsonl").read_text().splitlines()]
                rates = np.array([np.nan if r["yaw_rate_rad_s"] is None else r["yaw_rate_rad_s"] for r in rows[1:]])
                error = np.degrees(np.abs(rates - (truth[1:, 20] + truth[:-1, 20]) / 2))
                errors[ego] += list(error[np.isfinite(error)])
    print(f"yaw rate as caal label --tracks uses it, {count} drive bags (seeds {first_seed}-{first_seed + count - 1}), |error| deg/s:")
    for ego, title in (("imu", "from the IMU topic (--ego-topics imu)"), ("none", "from registering the radar's scans (no ego topic)")):
        e = np.array(errors[ego])
        print(f"  {title}: median {np.median(e):.2f}, 95th percentile {np.percentile(e, 95):.2f} over {len(e)} scan pairs")


def aimotive(root: Path) -> None:
    """The two radars of aimotive_seq against each other (module docstring)."""
    from caal.sources import open_source
    from caal.sources.base import SourceOptions

    calibration = json.loads((root / "sensor" / "calibration" / "calibration.json").read_text())
    per_radar = {}
    for name in ("F_LRR_C", "B_LRR_C"):
        source = open_source(root, "aimotive", SourceOptions(radar_topic=name))
        T_body_radar = np.array(calibration[name]["RT_body_from_sensor"], dtype=float)
        frames = dict(source.read_frames(source.frame_ids()))
        per_radar[name] = (T_body_radar, frames)
    (T_front, front), (T_rear, rear) = per_radar["F_LRR_C"], per_radar["B_LRR_C"]
    common = sorted(set(front) & set(rear))
    stamps = [int(json.loads((root / "dynamic" / "box" / "3d_body" / f"frame_{k}.json").read_text())["Timestamp"]) for k in common]  # ns
    along, two_radar_rate, shares, velocities = [], [], [], []
    for k in common:
        ego_f = estimate_ego_velocity(front[k].scan.xyz_radar_m, front[k].scan.velocity_mps)
        ego_r = estimate_ego_velocity(rear[k].scan.xyz_radar_m, rear[k].scan.velocity_mps)
        if ego_f is None or ego_r is None:
            two_radar_rate.append(np.nan)
            continue
        v_f, v_r = T_front[:3, :3] @ ego_f.velocity_radar_mps, T_rear[:3, :3] @ ego_r.velocity_radar_mps
        along.append(abs(v_f[0] - v_r[0]))
        # v_rear = v_front + w x (r_rear - r_front): the sideways difference over the x baseline
        two_radar_rate.append((v_r[1] - v_f[1]) / (T_rear[0, 3] - T_front[0, 3]))
        shares.append(min(ego_f.static_share, ego_r.static_share))
        velocities.append(v_f[0])
    motions = scan_motions([(s, front[k].scan.xyz_radar_m, front[k].scan.velocity_mps) for s, k in zip(stamps, common)])
    registered = np.array([np.nan if m.yaw_rate_rad_s is None else m.yaw_rate_rad_s for m in motions])
    both = np.isfinite(registered) & np.isfinite(two_radar_rate)
    print(f"aimotive_seq ({root}): {len(common)} frames, both radars; ego speed {np.median(velocities):.2f} m/s (median), static share "
          f"{100 * np.median(shares):.0f} % (median, the smaller of the two radars)")
    print(f"  front vs rear radar speed along the car: |difference| median {np.median(along):.3f} m/s, worst {max(along):.3f} m/s")
    diff = np.degrees(registered[both] - np.array(two_radar_rate)[both])
    print(f"  yaw rate: two-radar {np.degrees(np.nanmedian(two_radar_rate)):+.2f} deg/s median (range {np.degrees(np.nanmin(two_radar_rate)):+.2f} .. "
          f"{np.degrees(np.nanmax(two_radar_rate)):+.2f}); front-radar registration minus two-radar: median {np.median(diff):+.2f}, "
          f"|.| median {np.median(np.abs(diff)):.2f} deg/s over {int(both.sum())} frame pairs")


if __name__ == "__main__":
    main()
