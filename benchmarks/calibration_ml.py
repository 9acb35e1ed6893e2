"""The ML method vs the paper's vs the Cramér–Rao bound, on simulated sessions.

For each session (24 poses, 2 images and 3 radar frames per pose, with the default clutter, parked car,
ghosts and moving objects): calibrate with ``--method paper`` and the default ``ml``; errors against
the truth as rotation vectors about the camera axes and translation vectors. The Cramér–Rao bound is the
inverse Fisher information of the joint (extrinsic + board poses) problem at the true values, with the
simulator's Gaussian radar noise per frame (sigma_range, sigma_az, sigma_el, all frames of all poses)
and the corner noise the detector actually has on the rendered images (RMS against the true corners).
Cell-swapped radar peaks (10 % of frames) and wrong clusters are not in the bound: they are outliers.

    python benchmarks/calibration_ml.py --sessions 200 --workers 2
    python benchmarks/calibration_ml.py --sessions 40 --reflector-offset-m 0.05 --max-tilt-deg 40
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np
import yaml
from scipy.stats import chi2

from caal.calibration.ml import FusedPose, _Problem
from caal.calibration.pipeline import calibrate_session, read_session
from caal.config import CalibrationConfig
from caal.errors import CaalError
from caal.geometry import cartesian_to_spherical, matrix_to_rvec, project_points
from caal.io.target import TargetSpec
from caal.sim.calibration_session import SessionSpec, simulate_calibration_session


def error_vector(T_est: np.ndarray, T_true: np.ndarray) -> np.ndarray:
    """(6,) rotation error about the camera axes [rad] (R_est = exp(d) R_true), translation error [m]."""
    return np.concatenate([matrix_to_rvec(T_est[:3, :3] @ T_true[:3, :3].T), T_est[:3, 3] - T_true[:3, 3]])


def cramer_rao(session_dir: Path, spec: SessionSpec, corner_sigma_px: float) -> np.ndarray:
    """6x6 CRB covariance of (rotation about camera axes, translation) at the truth."""
    session = read_session(session_dir)
    truth = yaml.safe_load((session_dir / "truth.yaml").read_text())
    T_true = np.array(truth["T_cam_radar"])
    grid = session.target.corner_grid_board_m()
    poses, boards = [], []
    for pose in truth["poses"]:
        T_cam_board = np.array(pose["T_cam_board"])
        corners = project_points(grid, session.camera.camera_matrix, session.camera.dist_coeffs, T_cam_board)
        spherical = cartesian_to_spherical(np.array(pose["apex_radar_m"])[None])[0]
        frames = np.repeat(spherical[None], spec.radar_frames_per_pose, axis=0)
        poses.append(FusedPose(corners, spec.images_per_pose, spherical, frames, T_cam_board))
        boards.append(np.concatenate([matrix_to_rvec(T_cam_board[:3, :3]), T_cam_board[:3, 3]]))
    radar = spec.radar
    sigma = np.array([radar.range_sigma_m, radar.azimuth_sigma_rad, radar.elevation_sigma_rad])
    fused_corner_sigma = corner_sigma_px / np.sqrt(spec.images_per_pose)
    problem = _Problem(poses, grid, session.target.reflector_offset_m, session.camera, T_true[:3, :3], sigma, fused_corner_sigma)
    x = np.concatenate([np.zeros(3), T_true[:3, 3], [0.0]] + boards)  # log board scale 0: the true print
    J = problem.jacobian(x)
    return np.linalg.inv(J.T @ J)[:6, :6]


def detector_corner_sigma(result, session_dir: Path) -> float:
    """RMS per coordinate of the first image's detected corners against the rendered truth."""
    truth = {p["pose_id"]: p for p in yaml.safe_load((session_dir / "truth.yaml").read_text())["poses"]}
    grid = result.session.target.corner_grid_board_m()
    camera = result.session.camera
    errors = []
    for obs in result.observations:
        if obs.chessboard is None:
            continue
        expected = project_points(grid, camera.camera_matrix, camera.dist_coeffs, np.array(truth[obs.pose.pose_id]["T_cam_board"]))
        corners = obs.chessboard.corners_px
        if np.linalg.norm(corners[0] - expected[0]) > np.linalg.norm(corners[0] - expected[-1]):
            corners = corners[::-1]
        errors.append(corners - expected)
    return float(np.sqrt(np.mean(np.concatenate(errors) ** 2)))


def run_one(seed: int, workdir: str, spec: SessionSpec, refine: str = "auto") -> dict:
    session_dir = Path(workdir) / f"s{seed}"
    simulate_calibration_session(session_dir, seed, spec, progress=False)
    T_true = np.array(yaml.safe_load((session_dir / "truth.yaml").read_text())["T_cam_radar"])
    row = {"seed": seed}
    for method in ("paper", "ml"):
        start = time.perf_counter()
        try:
            config = CalibrationConfig(method=method)
            config.intrinsics.refine = refine
            result = calibrate_session(session_dir, config, progress=False)
        except CaalError as exc:
            row[method] = {"failed": str(exc)}
            continue
        row[method] = {
            "error": error_vector(result.T_cam_radar, T_true),
            "seconds": time.perf_counter() - start,
            "covariance": result.covariance,
            "outliers": sum(1 for o in result.observations if o.reason and o.reason.startswith("outlier")),
        }
        if method == "ml":
            row["corner_sigma_px"] = detector_corner_sigma(result, session_dir)
    row["crb"] = cramer_rao(session_dir, spec, row.get("corner_sigma_px", 0.15))
    shutil.rmtree(session_dir, ignore_errors=True)
    return row


def rmse(errors: np.ndarray) -> tuple[float, float]:
    """Rotation RMSE [deg] and translation RMSE [cm] of (S, 6) error vectors."""
    return float(np.degrees(np.sqrt(np.mean(np.sum(errors[:, :3] ** 2, axis=1))))), float(100 * np.sqrt(np.mean(np.sum(errors[:, 3:] ** 2, axis=1))))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sessions", type=int, default=200)
    parser.add_argument("--first-seed", type=int, default=5000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--reflector-offset-m", type=float, default=0.0)
    parser.add_argument("--max-tilt-deg", type=float, default=25.0)
    parser.add_argument("--intrinsics-refine", choices=["auto", "on", "off"], default="auto",
                        help="ml's intrinsics.refine (the bound holds the intrinsics exact: off compares like with like)")
    args = parser.parse_args()
    spec = replace(SessionSpec(), target=TargetSpec(reflector_offset_m=args.reflector_offset_m), max_tilt_deg=args.max_tilt_deg)
    start = time.perf_counter()
    seeds = list(range(args.first_seed, args.first_seed + args.sessions))
    with tempfile.TemporaryDirectory(prefix="caal_ml_") as workdir, ProcessPoolExecutor(args.workers) as pool:
        rows = list(pool.map(run_one, seeds, [workdir] * len(seeds), [spec] * len(seeds), [args.intrinsics_refine] * len(seeds)))
    print(f"{args.sessions} simulated sessions (24 poses, 2 images + 3 radar frames each; reflector offset "
          f"{args.reflector_offset_m * 100:.0f} cm, tilt up to {args.max_tilt_deg:.0f} deg), {time.perf_counter() - start:.0f} s")
    ok = [r for r in rows if "error" in r["paper"] and "error" in r["ml"]]
    for method in ("paper", "ml"):
        failed = [r["seed"] for r in rows if "failed" in r[method]]
        if failed:
            print(f"  {method} failed on seeds {failed}")
    paper = np.array([r["paper"]["error"] for r in ok])
    ml = np.array([r["ml"]["error"] for r in ok])
    crb = np.array([r["crb"] for r in ok])
    bound_rot = float(np.degrees(np.sqrt(np.mean(np.trace(crb[:, :3, :3], axis1=1, axis2=2)))))
    bound_trans = float(100 * np.sqrt(np.mean(np.trace(crb[:, 3:, 3:], axis1=1, axis2=2))))
    print()
    print("| estimator | rotation RMSE [deg] | translation RMSE [cm] | worst rotation [deg] | worst translation [cm] | mean bias rot [deg] (x,y,z) | mean bias trans [cm] (x,y,z) |")
    print("|---|---|---|---|---|---|---|")
    for name, errors in (("paper (--method paper)", paper), ("ml (default)", ml)):
        rot, trans = rmse(errors)
        worst_rot = np.degrees(np.linalg.norm(errors[:, :3], axis=1)).max()
        worst_trans = 100 * np.linalg.norm(errors[:, 3:], axis=1).max()
        bias_rot = np.degrees(errors[:, :3].mean(axis=0))
        bias_trans = 100 * errors[:, 3:].mean(axis=0)
        print(f"| {name} | {rot:.3f} | {trans:.2f} | {worst_rot:.2f} | {worst_trans:.1f} | {np.array2string(bias_rot, precision=3)} | {np.array2string(bias_trans, precision=2)} |")
    print(f"| Cramér–Rao bound | {bound_rot:.3f} | {bound_trans:.2f} | | | | |")
    p_rot, p_trans = rmse(paper)
    m_rot, m_trans = rmse(ml)
    print(f"ml vs paper: {p_rot / m_rot:.2f}x (rotation), {p_trans / m_trans:.2f}x (translation); "
          f"ml vs bound: {m_rot / bound_rot:.2f}x (rotation), {m_trans / bound_trans:.2f}x (translation)")
    worst = max(ok, key=lambda r: np.linalg.norm(r["ml"]["error"][:3]))
    print(f"worst ml session: seed {worst['seed']}: {np.degrees(np.linalg.norm(worst['ml']['error'][:3])):.3f} deg, "
          f"{100 * np.linalg.norm(worst['ml']['error'][3:]):.2f} cm; outlier poses flagged by ml: "
          f"{sum(r['ml']['outliers'] for r in ok)} in {sum(r['ml']['outliers'] > 0 for r in ok)} sessions")
    # calibration of the reported uncertainty
    sigmas = np.array([np.sqrt(np.diag(r["ml"]["covariance"])) for r in ok])
    z = np.abs(ml) / sigmas
    mahalanobis = np.array([e @ np.linalg.solve(r["ml"]["covariance"], e) for e, r in zip(ml, ok)])
    print()
    print("reported 1-sigma of ml (covariance in extrinsics.yaml) against the true error:")
    print("| check | observed | Gaussian expectation |")
    print("|---|---|---|")
    print(f"| per axis, |error| < 1 sigma (6 axes x {len(ok)} sessions) | {100 * np.mean(z < 1):.1f} % | 68.3 % |")
    print(f"| per axis, |error| < 2 sigma | {100 * np.mean(z < 2):.1f} % | 95.4 % |")
    print(f"| 6-D, Mahalanobis^2 < chi2_6(68.3 %) = {chi2.ppf(0.683, 6):.2f} | {100 * np.mean(mahalanobis < chi2.ppf(0.683, 6)):.1f} % | 68.3 % |")
    print(f"| 6-D, Mahalanobis^2 < chi2_6(95.4 %) = {chi2.ppf(0.954, 6):.2f} | {100 * np.mean(mahalanobis < chi2.ppf(0.954, 6)):.1f} % | 95.4 % |")
    for axis, name in enumerate(("rot x", "rot y", "rot z", "t x", "t y", "t z")):
        print(f"  {name}: {100 * np.mean(z[:, axis] < 1):.0f} % within 1 sigma, {100 * np.mean(z[:, axis] < 2):.0f} % within 2 sigma")
    paper_s = np.array([r["paper"]["seconds"] for r in ok])
    ml_s = np.array([r["ml"]["seconds"] for r in ok])
    print()
    print(f"wall time per session (caal calibrate without writing outputs): paper {np.median(paper_s):.2f} s, ml {np.median(ml_s):.2f} s "
          f"(median), ratio {np.median(ml_s / paper_s):.2f}x; corner sigma of the detector {np.mean([r['corner_sigma_px'] for r in ok]):.3f} px")
    return 0


if __name__ == "__main__":
    sys.exit(main())
