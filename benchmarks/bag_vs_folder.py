"""Calibration from a continuous ROS bag without poses.csv vs the session-folder path, on the same simulated sessions.

For each seed the rig, the 24 target placements and the static scene are the same in both (the
simulators draw them identically); what differs is how the data were recorded:

- **folder**: ``caal simulate calibration --out`` (2 images + 3 radar frames per pose, poses.csv);
- **bag**: ``caal simulate calibration --bag`` (continuous 30 Hz camera and 15 Hz radar, the target held
  ``--hold-s`` at each pose and carried between poses in ``--move-s``), calibrated without poses.csv: the
  still windows are found from the images; with the defaults (3 images and every scan of a window) and,
  as **bag_2x3**, with as many frames per pose as the folder session has (2 images, 3 scans).

Reports the extrinsic error against the truth for both, and the still windows found against the true
holds (a found window matches a hold when it lies inside it; extra windows are false, unmatched holds missed).

    python benchmarks/bag_vs_folder.py --sessions 20 --workers 2
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import yaml

from caal.calibration.pipeline import calibrate_session
from caal.config import CalibrationConfig
from caal.geometry import matrix_to_rvec
from caal.sim.bags import simulate_calibration_bag, truth_paths
from caal.sim.calibration_session import SessionSpec, read_truth, simulate_calibration_session
from caal.sim.recording import RecordingSpec

#: a found window counts as the true hold it lies in, within this margin (one camera frame and jitter)
MATCH_MARGIN_NS = 40_000_000


def errors(T_est: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    """(rotation error deg, translation error m)."""
    return float(np.degrees(np.linalg.norm(matrix_to_rvec(T_est[:3, :3] @ T_true[:3, :3].T)))), float(np.linalg.norm(T_est[:3, 3] - T_true[:3, 3]))


def window_match(result, truth: dict) -> tuple[int, int, int]:
    """(found windows matching a true hold, false windows, missed holds)."""
    holds = [(p["start_ns"], p["end_ns"]) for p in truth["poses"]]
    matched = set()
    false = 0
    for obs in result.observations:
        hits = [k for k, (a, b) in enumerate(holds) if a - MATCH_MARGIN_NS <= obs.pose.start_ns and obs.pose.end_ns <= b + MATCH_MARGIN_NS]
        if hits:
            matched.add(hits[0])
        else:
            false += 1
    return len(matched), false, len(holds) - len(matched)


def run(job) -> dict:
    seed, hold_s, move_s, preset = job
    out: dict = {"seed": seed}
    with tempfile.TemporaryDirectory(prefix=f"caal_bag_{seed}_") as tmp:
        tmp = Path(tmp)
        start = time.perf_counter()
        simulate_calibration_session(tmp / "session", seed, SessionSpec(), progress=False)
        out["folder_sim_s"] = time.perf_counter() - start
        start = time.perf_counter()
        result = calibrate_session(tmp / "session", progress=False)
        out["folder_s"] = time.perf_counter() - start
        T_true = read_truth(tmp / "session" / "truth.yaml")
        out["folder_rot_deg"], out["folder_trans_m"] = errors(result.T_cam_radar, T_true)
        out["folder_used"] = len(result.used)
        shutil.rmtree(tmp / "session")

        bag = tmp / "session.bag"
        start = time.perf_counter()
        simulate_calibration_bag(bag, None, seed, RecordingSpec(SessionSpec(), hold_s=hold_s, move_s=move_s), preset, progress=False)
        out["bag_sim_s"] = time.perf_counter() - start
        out["bag_mb"] = bag.stat().st_size / 1e6
        truth = yaml.safe_load(truth_paths(bag)[0].read_text())
        np.testing.assert_allclose(truth["T_cam_radar"], T_true, atol=1e-9)  # the same rig in both
        start = time.perf_counter()
        result = calibrate_session(bag, progress=False)
        out["bag_s"] = time.perf_counter() - start
        out["windows_s"] = result.timings_s["windows"]
        out["bag_rot_deg"], out["bag_trans_m"] = errors(result.T_cam_radar, T_true)
        out["bag_used"] = len(result.used)
        out["matched"], out["false"], out["missed"] = window_match(result, truth)
        out["true_poses"] = len(truth["poses"])
        out["images"] = sum(len(o.pose.images) for o in result.observations)
        out["scans"] = sum(len(o.pose.scans) for o in result.observations)
        # the same bag with as many frames per pose as the folder session has: what the path itself costs
        matched = CalibrationConfig()
        matched.windows.images_per_window, matched.windows.scans_per_window = 2, 3
        result = calibrate_session(bag, matched, progress=False)
        out["bag_2x3_rot_deg"], out["bag_2x3_trans_m"] = errors(result.T_cam_radar, T_true)
        out["bag_2x3_used"] = len(result.used)
        out["bag_2x3_s"] = sum(result.timings_s.values())
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sessions", type=int, default=20)
    parser.add_argument("--first-seed", type=int, default=6000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--hold-s", type=float, default=1.0)
    parser.add_argument("--move-s", type=float, default=0.6)
    parser.add_argument("--radar-preset", default="ars548")
    args = parser.parse_args()
    jobs = [(seed, args.hold_s, args.move_s, args.radar_preset) for seed in range(args.first_seed, args.first_seed + args.sessions)]
    start = time.perf_counter()
    with ProcessPoolExecutor(args.workers) as pool:
        rows = list(pool.map(run, jobs))
    print(f"{len(rows)} sessions (seeds {jobs[0][0]}-{jobs[-1][0]}), 24 poses, method ml; bag: hold {args.hold_s} s, move {args.move_s} s, "
          f"30 Hz camera, 15 Hz radar ({args.radar_preset} PointCloud2), no poses.csv; {time.perf_counter() - start:.0f} s with {args.workers} workers")
    print()
    print("| seed | folder rot [deg] | folder t [cm] | bag rot [deg] | bag t [cm] | windows found / true | false | missed | bag frames used (images, scans) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['seed']} | {r['folder_rot_deg']:.3f} | {100 * r['folder_trans_m']:.2f} | {r['bag_rot_deg']:.3f} | {100 * r['bag_trans_m']:.2f} | "
              f"{r['matched']} / {r['true_poses']} | {r['false']} | {r['missed']} | {r['images']}, {r['scans']} |")
    print()
    print("| path | rot RMSE [deg] | rot median | rot worst | t RMSE [cm] | t median | t worst | poses used (mean) | calibrate wall [s] (mean) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name in ("folder", "bag", "bag_2x3"):
        rot = np.array([r[f"{name}_rot_deg"] for r in rows])
        trans = 100 * np.array([r[f"{name}_trans_m"] for r in rows])
        used = np.mean([r[f"{name}_used"] for r in rows])
        wall = np.mean([r[f"{name}_s"] for r in rows])
        print(f"| {name} | {np.sqrt(np.mean(rot**2)):.3f} | {np.median(rot):.3f} | {rot.max():.3f} | {np.sqrt(np.mean(trans**2)):.2f} | {np.median(trans):.2f} | "
              f"{trans.max():.2f} | {used:.1f} | {wall:.1f} |")
    print()
    matched = sum(r["matched"] for r in rows)
    true = sum(r["true_poses"] for r in rows)
    print(f"still windows: {matched} of {true} true holds found, {sum(r['false'] for r in rows)} false windows, {sum(r['missed'] for r in rows)} missed; "
          f"window search {np.mean([r['windows_s'] for r in rows]):.1f} s per bag (mean), bag {np.mean([r['bag_mb'] for r in rows]):.0f} MB (mean), "
          f"simulating it {np.mean([r['bag_sim_s'] for r in rows]):.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
