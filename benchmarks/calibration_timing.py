"""Wall time of ``caal calibrate`` on a simulated 24-pose session, split into stages.

Also times caal's chessboard search against the plain reference of the paper's Algorithm 1
(findChessboardCorners on the full-resolution frame, then cornerSubPix) on the same frames.

    python benchmarks/calibration_timing.py [--repeats 3] [--reference-images 6]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from caal.calibration.camera_features import detect_chessboard
from caal.calibration.outputs import write_calibration_outputs
from caal.calibration.pipeline import calibrate_session, read_session
from caal.config import CalibrationConfig
from caal.sim.calibration_session import simulate_calibration_session


def reference_detect(gray: np.ndarray, pattern) -> bool:
    ok, corners = cv2.findChessboardCorners(gray, pattern)
    if ok:
        cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1), (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 40, 1e-3))
    return bool(ok)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--reference-images", type=int, default=6, help="frames for the slow reference search")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="caal_timing_") as tmp:
        session_dir = Path(tmp) / "session"
        simulate_calibration_session(session_dir, args.seed, progress=False)
        stages = ["read", "windows", "decode", "corners", "radar", "solve", "outputs", "total"]
        labels = {
            "read": "read session (YAML, listing, radar CSV parsing)",
            "windows": "still-window search (none: the session has poses.csv)",
            "decode": "image decoding",
            "corners": "chessboard corners",
            "radar": "radar reflector extraction",
            "solve": "solve (paper: PnP + LM; ml: RANSAC + joint ML + covariance + leave-one-out)",
            "outputs": "write outputs (incl. report.png)",
            "total": "total",
        }
        best = {}
        for method in ("paper", "ml"):
            runs = []
            for _ in range(args.repeats):
                start = time.perf_counter()
                result = calibrate_session(session_dir, CalibrationConfig(method=method), progress=False)
                compute = time.perf_counter() - start
                start = time.perf_counter()
                write_calibration_outputs(result, Path(tmp) / f"out_{method}")
                runs.append({**result.timings_s, "outputs": time.perf_counter() - start, "total": compute + time.perf_counter() - start})
            best[method] = {stage: min(r[stage] for r in runs) for stage in stages}
        poses = len(result.observations)
        print(f"caal calibrate on a simulated {poses}-pose session (1920x1080 JPEG, 2 images + 3 radar frames per pose), "
              f"best of {args.repeats}, {cv2.getNumThreads()} OpenCV threads. paper uses 1 image + 1 radar frame per pose, ml all of them.")
        print()
        print("| stage | paper [s] | ml [s] |")
        print("|---|---|---|")
        for stage in stages:
            print(f"| {labels[stage]} | {best['paper'][stage]:.3f} | {best['ml'][stage]:.3f} |")
        print(f"ml / paper total wall time: {best['ml']['total'] / best['paper']['total']:.2f}x")

        session = read_session(session_dir)
        pattern = session.target.inner_corners
        frames = [p.images[0].gray() for p in session.poses[: args.reference_images]]
        ours, reference, found_ours, found_ref = [], [], 0, 0
        for gray in frames:
            start = time.perf_counter()
            try:
                detect_chessboard(gray, pattern)
                found_ours += 1
            except Exception:
                pass
            ours.append(time.perf_counter() - start)
            start = time.perf_counter()
            found_ref += reference_detect(gray, pattern)
            reference.append(time.perf_counter() - start)
        print()
        print(f"chessboard search on {len(frames)} frames (A4 board, 3-5.5 m):")
        print("| method | found | mean [s] | max [s] |")
        print("|---|---|---|---|")
        print(f"| reference: full-res findChessboardCorners + cornerSubPix | {found_ref}/{len(frames)} | {np.mean(reference):.3f} | {np.max(reference):.3f} |")
        print(f"| caal: saddle-point crops + SB, coarse/half-res fallbacks | {found_ours}/{len(frames)} | {np.mean(ours):.3f} | {np.max(ours):.3f} |")
        print(f"speed-up (mean): {np.mean(reference) / np.mean(ours):.1f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
