"""``caal check`` with a target recording: false alarms on a correct extrinsic, and 5 cm / 0.5 deg drifts found.

Each rig is recorded twice (two simulated sessions of ``--poses`` poses, one rig and camera.yaml, their own
board poses and noise), both calibrated with the default settings. The later recording is checked against

- the truth, without a covariance (a hand-written extrinsics.yaml): false alarms;
- the earlier recording's calibration with its covariance (extrinsics.yaml as ``caal calibrate`` writes it):
  false alarms as a user meets them;
- that calibration of a rig whose radar has since moved by 5 cm along the camera x, y or z axis, or turned by
  0.5 deg about one of them (the earlier calibration's error carried over): detection.

    python benchmarks/check_target.py --sessions 20 --first-seed 100 --poses 12 --workers 2 [--save runs.pkl]
    python benchmarks/check_target.py --poses 24 --load runs_100.pkl runs_120.pkl     # pooled, no calibrating
"""

from __future__ import annotations

import argparse
import pickle
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import yaml

from caal.calibration.pipeline import calibrate_session
from caal.calibration.target_check import TargetCheckConfig, compare_extrinsics, extrinsic_difference
from caal.config import load_calibration_config
from caal.geometry import make_transform, rvec_to_matrix
from caal.sim.calibration_session import SessionSpec, simulate_calibration_session


#: the earlier recording of rig s is session seed s + EARLIER
EARLIER = 50_000


def calibrate_one(seed: int, rig_seed: int, poses: int, workdir: str) -> dict:
    session = Path(workdir) / f"s{seed}"
    simulate_calibration_session(session, seed, SessionSpec(num_poses=poses, rig_seed=rig_seed), progress=False)
    T_true = np.array(yaml.safe_load((session / "truth.yaml").read_text())["T_cam_radar"])
    result = calibrate_session(session, load_calibration_config(None, []), progress=False)
    return {"seed": seed, "T_true": T_true, "T_new": result.T_cam_radar, "covariance": result.covariance, "used": len(result.used),
            "intrinsics": result.extra.get("intrinsics"), "chi2_per_dof": result.extra.get("chi2_per_dof")}


def moved(T: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """``T`` (4, 4) with ``delta`` (6,) applied: rotation about the camera axes [rad], translation [m]."""
    return make_transform(rvec_to_matrix(delta[:3]) @ T[:3, :3], T[:3, 3] + delta[3:])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sessions", type=int, default=20)
    parser.add_argument("--first-seed", type=int, default=100)
    parser.add_argument("--poses", type=int, default=12, help="poses of each check recording (default 12)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--save", help="also pickle every calibration here (truth, estimate, covariance, intrinsics block)")
    parser.add_argument("--load", nargs="+", help="report on calibrations --save pickled earlier (several runs pooled) instead of calibrating")
    args = parser.parse_args()
    started = time.perf_counter()
    if args.load:
        runs, earlier_runs = [], []
        for path in args.load:
            with open(path, "rb") as file:
                saved = pickle.load(file)
            runs += saved[: len(saved) // 2]
            earlier_runs += saved[len(saved) // 2 :]
        seeds = [r["seed"] for r in runs]
    else:
        seeds = list(range(args.first_seed, args.first_seed + args.sessions))
        with tempfile.TemporaryDirectory() as workdir, ProcessPoolExecutor(args.workers) as pool:
            both = list(pool.map(calibrate_one, seeds + [s + EARLIER for s in seeds], seeds + seeds, [args.poses] * 2 * len(seeds), [workdir] * 2 * len(seeds)))
        runs, earlier_runs = both[: len(seeds)], both[len(seeds):]
        if args.save:
            with open(args.save, "wb") as file:
                pickle.dump(both, file)
    config = TargetCheckConfig()
    cases = {"truth, no covariance": [], "an earlier calibration (+ its covariance)": []}
    drifts = {}
    for axis, name in enumerate("xyz"):
        delta = np.zeros(6)
        delta[3 + axis] = 0.05
        drifts[f"5 cm along camera {name}"] = delta
    for axis, name in enumerate("xyz"):
        delta = np.zeros(6)
        delta[axis] = np.radians(0.5)
        drifts[f"0.5 deg about camera {name}"] = delta
    for name in drifts:
        cases[name] = []
    errors = []
    shared = 0
    for run, earlier in zip(runs, earlier_runs):
        errors.append(extrinsic_difference(run["T_new"], run["T_true"]))
        earlier_error = extrinsic_difference(earlier["T_new"], earlier["T_true"])

        def check(T, C, intrinsics=None):
            return compare_extrinsics(T, C, run["T_new"], run["covariance"], run["used"], config, intrinsics, run["intrinsics"])

        cases["truth, no covariance"].append(check(run["T_true"], None))
        same = check(earlier["T_new"], earlier["covariance"], earlier["intrinsics"])
        shared += same.shared_intrinsics
        cases["an earlier calibration (+ its covariance)"].append(same)
        for name, delta in drifts.items():
            # the radar moved by delta after the earlier recording: its calibration is the old truth plus its error
            cases[name].append(check(moved(moved(run["T_true"], -delta), earlier_error), earlier["covariance"], earlier["intrinsics"]))
    errors = np.array(errors)
    print(f"{len(runs)} rigs (seeds {min(seeds)}-{max(seeds)}, earlier recordings + {EARLIER}), {args.poses} poses each, default calibration; "
          f"poses used median {np.median([r['used'] for r in runs]):.0f}; camera.yaml's shared error taken out in {shared}/{len(runs)}; "
          f"{time.perf_counter() - started:.0f} s")
    print(f"new calibration vs truth: median {np.degrees(np.median(np.linalg.norm(errors[:, :3], axis=1))):.3f} deg, "
          f"{100 * np.median(np.linalg.norm(errors[:, 3:], axis=1)):.2f} cm; median 1-sigma translation "
          f"{100 * np.median([np.sqrt(np.diag(r['covariance'])[3:]).max() for r in runs]):.2f} cm (largest axis)")
    print()
    print(f"| stored extrinsic | flagged | median Mahalanobis^2 (threshold {cases['truth, no covariance'][0].threshold:.1f}) | median |rot| [deg] | median |trans| [cm] |")
    print("|---|---|---|---|---|")
    for name, results in cases.items():
        flagged = sum(r.flagged for r in results)
        print(f"| {name} | {flagged}/{len(results)} ({100 * flagged / len(results):.0f} %) | {np.median([r.mahalanobis2 for r in results]):.1f} | "
              f"{np.median([r.rotation_deg for r in results]):.3f} | {100 * np.median([r.translation_m for r in results]):.2f} |")
    false_alarms = [(run["seed"], r) for run, r in zip(runs, cases["an earlier calibration (+ its covariance)"]) if r.flagged]
    for seed, r in false_alarms:
        z = r.difference / r.sigma
        print(f"false alarm against the earlier calibration, rig {seed}: Mahalanobis^2 {r.mahalanobis2:.1f}; difference / sigma per axis "
              f"(rot x, y, z, t x, y, z) {np.array2string(z, precision=1)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
