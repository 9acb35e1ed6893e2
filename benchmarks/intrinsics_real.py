"""``caal intrinsics`` on real board photos against OpenCV run directly.

Three fits of the same images (default ../shared/data/checkerboard_pjlab, 15x17 inner corners, 50 mm):

1. ``caal intrinsics`` (the command itself, in a temporary folder): caal's detector, OpenCV's fit, outlier
   views dropped, per-parameter sigma;
2. ``cv2.calibrateCamera`` run directly on caal's detections (the same corners, every view);
3. OpenCV's usual recipe end to end: ``findChessboardCorners`` + ``cornerSubPix`` (11x11), then ``calibrateCamera``.

Each parameter's difference to (1) is also given in (1)'s sigmas.

    python benchmarks/intrinsics_real.py [--data ../shared/data/checkerboard_pjlab]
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

from caal.intrinsics import detect_views, image_files
from caal.io.camera_info import read_camera_info
from caal.io.target import TargetSpec
from caal.model import CameraImage

NAMES = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")


def opencv_recipe(paths: list[Path], pattern: tuple[int, int], grid: np.ndarray):
    points, size = [], None
    for path in paths:
        gray = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        size = gray.shape[::-1]
        found, corners = cv2.findChessboardCorners(gray, pattern, cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
        if found:
            corners = cv2.cornerSubPix(gray, corners, (11, 11), (-1, -1), (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 100, 1e-4))
            points.append(corners)
    rms, K, dist, *_ = cv2.calibrateCamera([grid.astype(np.float32)] * len(points), points, size, None, None)
    return len(points), rms, np.concatenate([[K[0, 0], K[1, 1], K[0, 2], K[1, 2]], dist.ravel()[:5]])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default=str(Path(__file__).resolve().parents[1].parent / "shared" / "data" / "checkerboard_pjlab"))
    parser.add_argument("--inner-corners", type=int, nargs=2, default=[15, 17])
    parser.add_argument("--square-size-m", type=float, default=0.05)
    args = parser.parse_args()
    folder = Path(args.data)
    if not folder.is_dir():
        print(f"{folder} is missing")
        return 0
    pattern = tuple(args.inner_corners)
    target = TargetSpec(pattern, args.square_size_m, ((pattern[0] + 1) * args.square_size_m, (pattern[1] + 1) * args.square_size_m))
    paths = image_files(folder)
    with tempfile.TemporaryDirectory(prefix="caal_intrinsics_") as work:
        target_yaml = Path(work) / "target.yaml"
        target_yaml.write_text(f"inner_corners: [{pattern[0]}, {pattern[1]}]\nsquare_size_m: {args.square_size_m}\n"
                               f"board_size_m: [{target.board_size_m[0]}, {target.board_size_m[1]}]\n")
        start = time.perf_counter()
        run = subprocess.run([sys.executable, "-m", "caal", "intrinsics", str(folder), "--target", str(target_yaml), "--out", f"{work}/camera.yaml", "--quiet"],
                             capture_output=True, text=True)
        caal_seconds = time.perf_counter() - start
        if run.returncode != 0:
            print(run.stdout, run.stderr)
            return 1
        camera = read_camera_info(f"{work}/camera.yaml")
        caal_rms = float(next(line for line in run.stdout.splitlines() if "RMS" in line).split("RMS ")[1].split(" px")[0])
    caal_values, sigma = camera.parameters[:9], np.array([camera.intrinsics_sigma[n] for n in NAMES])
    views, _, size = detect_views([CameraImage(p.stem, None, path=p) for p in paths], target)
    grid = target.corner_grid_board_m().astype(np.float32)
    start = time.perf_counter()
    direct_rms, K, dist, *_ = cv2.calibrateCamera([v.grid_board_m.astype(np.float32) for v in views], [v.corners_px.astype(np.float32) for v in views], size, None, None)
    direct_seconds = time.perf_counter() - start
    direct = np.concatenate([[K[0, 0], K[1, 1], K[0, 2], K[1, 2]], dist.ravel()[:5]])
    start = time.perf_counter()
    recipe_views, recipe_rms, recipe = opencv_recipe(paths, pattern, grid)
    recipe_seconds = time.perf_counter() - start
    print(f"{folder.name}: {len(paths)} images, {size[0]}x{size[1]}, {pattern[0]}x{pattern[1]} inner corners")
    print()
    print("| fit | views | RMS [px] | seconds |")
    print("|---|---|---|---|")
    print(f"| caal intrinsics (whole command) | {len(views)} | {caal_rms:.3f} | {caal_seconds:.2f} |")
    print(f"| cv2.calibrateCamera on caal's detections | {len(views)} | {direct_rms:.3f} | {direct_seconds:.2f} (fit only) |")
    print(f"| OpenCV recipe (findChessboardCorners + cornerSubPix + calibrateCamera) | {recipe_views} | {recipe_rms:.3f} | {recipe_seconds:.2f} |")
    print()
    print("| parameter | caal intrinsics | 1-sigma (caal) | direct on caal's detections | diff [sigma] | OpenCV recipe | diff [sigma] |")
    print("|---|---|---|---|---|---|---|")
    for k, name in enumerate(NAMES):
        print(f"| {name} | {caal_values[k]:.6g} | {sigma[k]:.3g} | {direct[k]:.6g} | {(direct[k] - caal_values[k]) / sigma[k]:+.2f} | "
              f"{recipe[k]:.6g} | {(recipe[k] - caal_values[k]) / sigma[k]:+.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
