"""Extrinsic error when camera.yaml is wrong: intrinsics held vs refined, how often the check fires, sigma coverage.

Each simulated session (24 poses, 2 images + 3 radar frames each, default clutter) is rendered with its
true camera; the calibration is then given a camera.yaml with the focal length (fx and fy together) or k1
off by a known amount, and run twice: ``--set intrinsics.refine=off`` and ``=on``. The errors are against
the simulated truth (rotation vector about the camera axes, translation), the check is extrinsics.yaml's
``intrinsics.check.consistent``, and the coverage counts the true error inside the reported covariance's
68 % / 95 % regions (per axis and 6-D Mahalanobis).

    python benchmarks/intrinsics_refinement.py --sessions 20 --workers 2
    python benchmarks/intrinsics_refinement.py --sessions 8 --first-seed 7000    # the tuning seeds
    python benchmarks/intrinsics_refinement.py --modes off --conditions exact,-2.0%,+2.0%   # only how often the check fires
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import yaml
from scipy.stats import chi2

from caal.calibration.pipeline import calibrate_session
from caal.config import load_calibration_config
from caal.errors import CaalError
from caal.geometry import matrix_to_rvec
from caal.io.camera_info import read_camera_info, write_camera_info
from caal.sim.calibration_session import simulate_calibration_session

#: (name, focal factor - 1, k1 offset)
CONDITIONS = [("exact", 0.0, 0.0)] + [(f"focal {e:+.1%}", e, 0.0) for e in (-0.02, -0.01, -0.005, 0.005, 0.01, 0.02)] + [
    (f"k1 {d:+.2f}", 0.0, d) for d in (-0.02, -0.01, 0.01, 0.02)
]
MODES = ("off", "on", "auto")


def error_vector(T_est: np.ndarray, T_true: np.ndarray) -> np.ndarray:
    """(6,) rotation error about the camera axes [rad] (R_est = exp(d) R_true), translation error [m]."""
    return np.concatenate([matrix_to_rvec(T_est[:3, :3] @ T_true[:3, :3].T), T_est[:3, 3] - T_true[:3, 3]])


def perturbed_session(session: Path, out: Path, focal_error: float, k1_offset: float) -> Path:
    """``out``: the session's images and radar (symlinked) with a camera.yaml whose focal length / k1 is off."""
    out.mkdir(parents=True)
    for name in os.listdir(session):
        if name != "camera.yaml":
            os.symlink(session / name, out / name)
    camera = read_camera_info(session / "camera.yaml")
    parameters = camera.parameters
    parameters[:2] *= 1.0 + focal_error
    parameters[4] += k1_offset
    write_camera_info(out / "camera.yaml", camera.with_parameters(parameters))
    return out


def run_one(seed: int, workdir: str, modes=MODES, conditions=CONDITIONS) -> list[dict]:
    session = Path(workdir) / f"s{seed}"
    simulate_calibration_session(session, seed, progress=False)
    T_true = np.array(yaml.safe_load((session / "truth.yaml").read_text())["T_cam_radar"])
    rows = []
    for name, focal_error, k1_offset in conditions:
        folder = perturbed_session(session, Path(workdir) / f"s{seed}_{len(rows)}", focal_error, k1_offset)
        row = {"seed": seed, "condition": name}
        for mode in modes:
            config = load_calibration_config(None, [f"intrinsics.refine={mode}", "robust.leave_one_out=false", "time_offset.enabled=false"])
            try:
                result = calibrate_session(folder, config, progress=False)
            except CaalError as exc:
                row[mode] = {"failed": str(exc)}
                continue
            report = result.extra["intrinsics"]
            row[mode] = {"error": error_vector(result.T_cam_radar, T_true), "covariance": result.covariance, "refined": report["refined"],
                         "fired": report["check"].get("consistent") is False, "ratio": report.get("focal_sigma_ratio"),
                         "chi2": report["check"].get("chi2")}
        rows.append(row)
        shutil.rmtree(folder)
    shutil.rmtree(session)
    return rows


def norms(errors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return np.degrees(np.linalg.norm(errors[:, :3], axis=1)), 100 * np.linalg.norm(errors[:, 3:], axis=1)


def coverage(rows: list[dict]) -> tuple[float, float, float, float]:
    """% per axis within 1 / 2 sigma, % 6-D Mahalanobis^2 within the 68.3 / 95.4 % chi-square quantiles."""
    errors = np.array([r["error"] for r in rows])
    covariances = np.array([r["covariance"] for r in rows])
    z = np.abs(errors) / np.sqrt(np.diagonal(covariances, axis1=1, axis2=2))
    mahalanobis = np.array([e @ np.linalg.solve(c, e) for e, c in zip(errors, covariances)])
    return (100 * np.mean(z < 1), 100 * np.mean(z < 2), 100 * np.mean(mahalanobis < chi2.ppf(0.683, 6)), 100 * np.mean(mahalanobis < chi2.ppf(0.954, 6)))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sessions", type=int, default=20)
    parser.add_argument("--first-seed", type=int, default=8000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--save", help="also pickle every run's rows here (errors, covariances, chi-square)")
    parser.add_argument("--modes", default=",".join(MODES), help="intrinsics.refine modes to run, comma-separated (off alone: the check's rates)")
    parser.add_argument("--conditions", help="only the camera.yaml errors whose names contain one of these, comma-separated (e.g. exact,-2.0%%)")
    args = parser.parse_args()
    modes = tuple(m for m in args.modes.split(",") if m)
    conditions = [c for c in CONDITIONS if not args.conditions or any(part in c[0] for part in args.conditions.split(","))]
    start = time.perf_counter()
    seeds = list(range(args.first_seed, args.first_seed + args.sessions))
    with tempfile.TemporaryDirectory(prefix="caal_intr_") as workdir, ProcessPoolExecutor(args.workers) as pool:
        n = len(seeds)
        rows = [row for session_rows in pool.map(run_one, seeds, [workdir] * n, [modes] * n, [conditions] * n) for row in session_rows]
    if args.save:
        import pickle

        Path(args.save).write_bytes(pickle.dumps(rows))
    print(f"{args.sessions} simulated sessions (seeds {seeds[0]}-{seeds[-1]}; 24 poses, 2 images + 3 radar frames each), "
          f"{len(conditions)} camera.yaml errors x {len(modes)} modes, {time.perf_counter() - start:.0f} s")
    failed = [(r["seed"], r["condition"], m) for r in rows for m in modes if "failed" in r[m]]
    if failed:
        print(f"failed: {failed}")
    ok = [r for r in rows if all("error" in r[m] for m in modes)]
    print()
    print("extrinsic error, median / 90th percentile over sessions: rotation [deg], translation [cm]; check = sessions where it fired "
          "(the same with refinement off or on: it tests camera.yaml before refining)")
    titles = {"off": "held (refine=off)", "on": "refined (refine=on)", "auto": "auto"}
    print(f"| camera.yaml | {' | '.join(titles[m] for m in modes)} |{' auto refined |' if 'auto' in modes else ''} check fired |")
    print("|---|" + "---|" * (len(modes) + ("auto" in modes) + 1))
    for name, _, _ in conditions:
        chosen = [r for r in ok if r["condition"] == name]
        cells = []
        for mode in modes:
            rot, trans = norms(np.array([r[mode]["error"] for r in chosen]))
            cells.append(f"{np.median(rot):.3f} / {np.percentile(rot, 90):.3f}°, {np.median(trans):.2f} / {np.percentile(trans, 90):.2f} cm")
        if "auto" in modes:
            cells.append(f"{sum(r['auto']['refined'] for r in chosen)}/{len(chosen)}")
        fired = sum(r[modes[0]]["fired"] for r in chosen)
        print(f"| {name} | {' | '.join(cells)} | {fired}/{len(chosen)} ({100 * fired / len(chosen):.0f} %) |")
    print()
    print("coverage of the reported covariance against the true error (68.3 / 95.4 % expected):")
    print("| camera.yaml | mode | per axis within 1σ | within 2σ | 6-D within 68.3 % | 6-D within 95.4 % |")
    print("|---|---|---|---|---|---|")
    groups = {"exact": lambda r: r["condition"] == "exact", "focal ±0.5 %": lambda r: "0.5%" in r["condition"],
              "focal ±1 %": lambda r: "1.0%" in r["condition"], "focal ±2 %": lambda r: "2.0%" in r["condition"],
              "k1 ±0.01": lambda r: "0.01" in r["condition"], "k1 ±0.02": lambda r: "0.02" in r["condition"],
              "all with an error": lambda r: r["condition"] != "exact"}
    for label, wanted in groups.items():
        for mode in modes:
            if not any(wanted(r) for r in ok):
                continue
            c = coverage([r[mode] for r in ok if wanted(r)])
            print(f"| {label} | {mode} | {c[0]:.0f} % | {c[1]:.0f} % | {c[2]:.0f} % | {c[3]:.0f} % |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
