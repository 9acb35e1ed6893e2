"""Calibration accuracy on simulated sessions against the simulator's truth.

For each session (24 poses, default simulator: clutter, a parked car, ground ghosts, moving objects):
calibrate with the paper's method on all poses and report rotation/translation error; then refit on a
random 2/3 of the usable poses and report MRE/RMSE on the held-out third.

    python benchmarks/calibration_accuracy.py --sessions 50 --workers 2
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

from caal.calibration.methods import reprojection_residuals, solve_observations
from caal.calibration.pipeline import calibrate_session
from caal.config import CalibrationConfig
from caal.errors import CaalError
from caal.geometry import rotation_angle_deg, spherical_to_cartesian
from caal.metrics import mean_reprojection_error, rms_reprojection_error
from caal.sim.calibration_session import SessionSpec, read_truth, simulate_calibration_session
from caal.sim.radar_scene import SOURCE_REFLECTOR


def count_wrong_clusters(session: Path, used) -> int:
    """Used poses whose radar point was not made by the reflector (simulator truth), e.g. the parked car."""
    sources = np.load(session / "truth_radar_sources.npz")
    wrong = 0
    for obs in used:
        frame = obs.radar_frame
        xyz = spherical_to_cartesian(frame[:, 0], frame[:, 1], frame[:, 2])
        nearest = int(np.argmin(np.linalg.norm(xyz - obs.reflector.point_radar_m, axis=1)))
        wrong += int(sources[obs.radar_scan.frame_id][nearest] != SOURCE_REFLECTOR)
    return wrong


def feature_errors(session: Path, result) -> tuple[float, float]:
    """Largest camera-centre error [px] and radar-point error [m] of the used poses, against the truth."""
    import yaml

    from caal.geometry import project_points

    truth = {p["pose_id"]: p for p in yaml.safe_load((session / "truth.yaml").read_text())["poses"]}
    camera = result.session.camera
    grid = result.session.target.corner_grid_board_m()
    worst_px = worst_m = 0.0
    for obs in result.used:
        pose = truth[obs.pose.pose_id]
        centre = project_points(grid, camera.camera_matrix, camera.dist_coeffs, np.array(pose["T_cam_board"])).mean(axis=0)
        worst_px = max(worst_px, float(np.linalg.norm(obs.chessboard.center_px - centre)))
        worst_m = max(worst_m, float(np.linalg.norm(obs.reflector.point_radar_m - np.array(pose["apex_radar_m"]))))
    return worst_px, worst_m


def run_one(seed: int, workdir: str, spec: SessionSpec, method: str = "paper") -> dict:
    session = Path(workdir) / f"session_{seed:04d}"
    simulate_calibration_session(session, seed, spec, progress=False)
    T_true = read_truth(session / "truth.yaml")
    row = {"seed": seed}
    try:
        result = calibrate_session(session, CalibrationConfig(method=method), progress=False)
    except CaalError as exc:
        shutil.rmtree(session, ignore_errors=True)
        return {**row, "failed": str(exc)}
    row["rotation_deg"] = rotation_angle_deg(T_true[:3, :3], result.T_cam_radar[:3, :3])
    row["translation_m"] = float(np.linalg.norm(T_true[:3, 3] - result.T_cam_radar[:3, 3]))
    row["mre_px"], row["rmse_px"], row["used"] = result.mre_px, result.rmse_px, len(result.used)
    row["wrong_cluster"] = count_wrong_clusters(session, result.used)
    row["worst_camera_px"], row["worst_radar_m"] = feature_errors(session, result)
    rng = np.random.default_rng(seed + 12345)
    used = result.used
    order = rng.permutation(len(used))
    n_fit = int(round(len(used) * 2 / 3))
    fit = [used[i] for i in order[:n_fit]]
    held = [used[i] for i in order[n_fit:]]
    try:
        # held-out check with the paper's objective on the method's own correspondences
        solution = solve_observations(fit, result.session.camera, result.config)
        residuals = reprojection_residuals(held, solution.T_cam_radar, result.session.camera)
        row["heldout_residuals"] = residuals
    except CaalError as exc:
        row["heldout_failed"] = str(exc)
    shutil.rmtree(session, ignore_errors=True)
    return row


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sessions", type=int, default=50)
    parser.add_argument("--first-seed", type=int, default=1000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--method", default="paper", choices=["paper", "ml"])
    args = parser.parse_args()
    spec = SessionSpec()
    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="caal_bench_") as workdir, ProcessPoolExecutor(args.workers) as pool:
        seeds = range(args.first_seed, args.first_seed + args.sessions)
        rows = list(pool.map(run_one, seeds, [workdir] * args.sessions, [spec] * args.sessions, [args.method] * args.sessions))
    ok = [r for r in rows if "rotation_deg" in r]
    failed = [r for r in rows if "failed" in r]
    print(f"{args.sessions} simulated sessions x {spec.num_poses} poses, method {args.method}, {time.perf_counter() - start:.0f} s")
    print(f"sessions calibrated: {len(ok)}, failed: {len(failed)}; mean poses used {np.mean([r['used'] for r in ok]):.1f}")
    for r in failed:
        print(f"  failed seed {r['seed']}: {r['failed']}")
    clean = [r for r in ok if r["wrong_cluster"] == 0]
    wrong_poses = sum(r["wrong_cluster"] for r in ok)
    print(f"used poses whose radar point was not the reflector (parked car / clutter won Eq. 6): {wrong_poses} "
          f"of {sum(r['used'] for r in ok)}, in {len(ok) - len(clean)} of {len(ok)} sessions")
    for title, subset in (("all sessions", ok), ("sessions where every used pose found the reflector", clean)):
        if not subset:
            continue
        rot = np.array([r["rotation_deg"] for r in subset])
        trans = np.array([r["translation_m"] for r in subset]) * 100
        fit_mre = np.array([r["mre_px"] for r in subset])
        fit_rmse = np.array([r["rmse_px"] for r in subset])
        held = np.vstack([r["heldout_residuals"] for r in subset if "heldout_residuals" in r])
        print()
        print(f"{title} ({len(subset)}):")
        print("| metric | median | 95th pct | max |")
        print("|---|---|---|---|")
        print(f"| rotation error [deg] | {np.median(rot):.3f} | {np.percentile(rot, 95):.3f} | {rot.max():.3f} |")
        print(f"| translation error [cm] | {np.median(trans):.2f} | {np.percentile(trans, 95):.2f} | {trans.max():.2f} |")
        print(f"| MRE on fitted poses [px] (per session) | {np.median(fit_mre):.2f} | {np.percentile(fit_mre, 95):.2f} | {fit_mre.max():.2f} |")
        print(f"| RMSE on fitted poses [px] (per session) | {np.median(fit_rmse):.2f} | {np.percentile(fit_rmse, 95):.2f} | {fit_rmse.max():.2f} |")
        print(f"held-out poses (fit on 2/3 of each session's usable poses; {len(held)} held-out poses pooled): "
              f"MRE {mean_reprojection_error(held):.2f} px, RMSE {rms_reprojection_error(held):.2f} px "
              "(paper, real data: MRE 5.25, RMSE 8.76)")
    print()
    print("sessions with rotation error > 2 deg (largest feature errors among used poses, against the truth):")
    for r in sorted(ok, key=lambda r: -r["rotation_deg"]):
        if r["rotation_deg"] > 2:
            print(f"  seed {r['seed']}: {r['rotation_deg']:.2f} deg, {r['translation_m'] * 100:.1f} cm; wrong-cluster poses "
                  f"{r['wrong_cluster']}, worst camera centre error {r['worst_camera_px']:.1f} px, worst radar point error {r['worst_radar_m']:.2f} m")
    worst = max(ok, key=lambda r: r["rotation_deg"])
    print(f"worst session: seed {worst['seed']}, rotation {worst['rotation_deg']:.2f} deg, "
          f"translation {worst['translation_m'] * 100:.1f} cm, {worst['wrong_cluster']} wrong-cluster poses")
    return 0


if __name__ == "__main__":
    sys.exit(main())
