"""Wall time of ``caal calibrate`` against the time to decode the session's images, and boards found vs visible.

Sessions: 24 poses, 2 images (1920x1080 JPEG) and 3 radar scans per pose, the A4 board (30 mm squares) at
3.2-6 m, rendered over real street photographs from ``../shared/data`` (Astyx camera images, one per
session, none of those the detector was tuned on; the procedural street when the folder is absent: the
output says which).

Per session, in one run:

* **decode**: reading and decoding every image of the session, colour (``cv2.imread``) and grayscale
  (what the calibration decodes), one thread, best of 3;
* **caal calibrate**: the whole command (``python -m caal calibrate SESSION --out DIR``: start-up,
  reading, board and reflector search, solve, writing every output incl. report.png), best of
  ``--repeats``; and in-process, split into stages (thread time summed over the pose threads);
* **boards**: images whose board is fully inside the frame (from the simulator's truth: a person sees
  every one of them) against images where caal found it, and poses used by the solution.

Optionally (``--reference-images N``) the paper's Algorithm 1 search (findChessboardCorners on the full
frame + cornerSubPix) on N frames, as a plain reference.

    python benchmarks/calibration_timing.py [--sessions 4] [--repeats 2] [--reference-images 0]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import yaml

from caal.calibration.pipeline import calibrate_session
from caal.config import CalibrationConfig
from caal.geometry import project_points, transform_points
from caal.io.camera_info import read_camera_info
from caal.io.target import read_target
from caal.sim.calibration_session import SessionSpec, simulate_calibration_session

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"
#: held out: the detector's settings were chosen on sessions over VoD 00549 / 01201 and Astyx 000045 / 000360
BACKDROPS = [
    "astyx/camera_front/000135.jpg",
    "astyx/camera_front/000270.jpg",
    "astyx_extra/camera_front/000092.jpg",
    "astyx/camera_front/000450.jpg",
    "astyx_extra/camera_front/000310.jpg",
    "astyx/camera_front/000225.jpg",
]


def backdrops(count: int) -> list[str | None]:
    found = [str(SHARED / name) for name in BACKDROPS if (SHARED / name).is_file()]
    if not found:
        found = sorted(str(p) for p in (SHARED / "astyx" / "camera_front").glob("*.jpg"))
    return [found[k % len(found)] if found else None for k in range(count)]


def decode_seconds(images: list[Path], flag: int, repeats: int = 3) -> float:
    best = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        for path in images:
            cv2.imread(str(path), flag)
        best = min(best, time.perf_counter() - start)
    return float(best)


def visible_boards(session: Path) -> int:
    """Images whose board's corners all project inside the frame (the simulator's truth)."""
    camera, target = read_camera_info(session / "camera.yaml"), read_target(session / "target.yaml")
    truth = yaml.safe_load((session / "truth.yaml").read_text())
    images_per_pose = len(list((session / "images").glob("*.jpg"))) // len(truth["poses"])
    count = 0
    for pose in truth["poses"]:
        corners = transform_points(np.array(pose["T_cam_board"]), target.corner_grid_board_m())
        pixels = project_points(corners, camera.camera_matrix, camera.dist_coeffs)
        inside = (corners[:, 2] > 0).all() and (pixels >= 0).all() and (pixels[:, 0] < camera.width_px).all() and (pixels[:, 1] < camera.height_px).all()
        count += images_per_pose * bool(inside)
    return count


def command_seconds(session: Path, out: Path, repeats: int) -> float:
    best = np.inf
    for k in range(repeats):
        start = time.perf_counter()
        subprocess.run([sys.executable, "-m", "caal", "calibrate", str(session), "--out", str(out / f"run{k}"), "--quiet"], check=True, capture_output=True)
        best = min(best, time.perf_counter() - start)
    return float(best)


def reference_detect(gray: np.ndarray, pattern) -> bool:
    ok, corners = cv2.findChessboardCorners(gray, pattern)
    if ok:
        cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1), (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 40, 1e-3))
    return bool(ok)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sessions", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=2, help="runs of the whole command per session (best is reported)")
    parser.add_argument("--reference-images", type=int, default=0, help="frames for the paper's full-frame search (seconds each)")
    parser.add_argument("--method", default="ml")
    parser.add_argument("--seed", type=int, default=100)
    args = parser.parse_args()
    rows, stage_rows = [], []
    with tempfile.TemporaryDirectory(prefix="caal_timing_") as tmp:
        for k, backdrop in enumerate(backdrops(args.sessions)):
            session = Path(tmp) / f"session{k}"
            spec = SessionSpec(backdrop_image=backdrop, range_m=(3.2, 6.0))
            simulate_calibration_session(session, args.seed + k, spec, progress=False)
            images = sorted((session / "images").glob("*.jpg"))
            colour, gray = decode_seconds(images, cv2.IMREAD_COLOR), decode_seconds(images, cv2.IMREAD_GRAYSCALE)
            wall = command_seconds(session, Path(tmp) / f"out{k}", args.repeats)
            start = time.perf_counter()
            result = calibrate_session(session, CalibrationConfig(method=args.method), progress=False)
            compute = time.perf_counter() - start
            found = sum(o.boards_found for o in result.observations)
            searched = sum(o.boards_searched for o in result.observations)
            name = Path(backdrop).name if backdrop else "procedural street"
            rows.append((name, len(images), colour, gray, wall, compute, visible_boards(session), searched, found, len(result.used), len(result.observations)))
            stage_rows.append((name, result.timings_s))
            if args.reference_images and k == 0:
                pattern = read_target(session / "target.yaml").inner_corners
                reference = []
                for path in images[: args.reference_images]:
                    frame = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
                    begin = time.perf_counter()
                    ok = reference_detect(frame, pattern)
                    reference.append((time.perf_counter() - begin, ok))
    print(f"caal calibrate --method {args.method} on {len(rows)} simulated 24-pose sessions (1920x1080 JPEG, A4 board at 3.2-6 m, "
          f"backdrops: {'real street photos from ../shared/data' if rows[0][0] != 'procedural street' else 'procedural street (../shared/data absent)'}); "
          f"{cv2.getNumThreads()} OpenCV threads")
    print()
    print("| backdrop | images | decode colour [s] | decode gray [s] | caal calibrate, whole command [s] | ÷ colour decode | in-process [s] | ÷ colour decode | boards visible | searched | found | poses used |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for name, n, colour, gray, wall, compute, visible, searched, found, used, poses in rows:
        print(f"| {name} | {n} | {colour:.2f} | {gray:.2f} | {wall:.2f} | {wall / colour:.1f}x | {compute:.2f} | {compute / colour:.1f}x | {visible} | {searched} | {found} | {used}/{poses} |")
    totals = np.array([[r[2], r[4], r[5], r[6], r[8]] for r in rows]).sum(axis=0)
    print(f"| all | {sum(r[1] for r in rows)} | {totals[0]:.2f} | | {totals[1]:.2f} | {totals[1] / totals[0]:.1f}x | {totals[2]:.2f} | {totals[2] / totals[0]:.1f}x | {int(totals[3])} | | {int(totals[4])} | |")
    print()
    stages = list(stage_rows[0][1])
    print("in-process stages [s] (decode, corners and radar: thread time summed over the pose threads)")
    print("| backdrop | " + " | ".join(stages) + " |")
    print("|---|" + "---|" * len(stages))
    for name, timings in stage_rows:
        print(f"| {name} | " + " | ".join(f"{timings[s]:.2f}" for s in stages) + " |")
    if args.reference_images:
        times = [t for t, _ in reference]
        print()
        print(f"paper's Algorithm 1 (full-frame findChessboardCorners + cornerSubPix) on {len(reference)} frames of the first session: "
              f"found {sum(ok for _, ok in reference)}/{len(reference)}, mean {np.mean(times):.2f} s, max {np.max(times):.2f} s per frame")
    return 0


if __name__ == "__main__":
    sys.exit(main())
