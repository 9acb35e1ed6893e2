"""Chessboard detection on the real photos in ../shared/data (checkerboard_pjlab, checkerboard_tue).

Detection rate and time per image, and cv2.calibrateCamera RMS on the PJLab set as a check of corner
accuracy (the data set's README quotes about 0.26 px).

    python benchmarks/checkerboard_real.py [--data ../shared/data]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from caal.calibration import FeatureNotFound
from caal.calibration.camera_features import detect_chessboard
from caal.model import CameraImage

SETS = {"checkerboard_pjlab": ((15, 17), 0.05), "checkerboard_tue": ((14, 9), None)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default=str(Path(__file__).resolve().parents[1].parent / "shared" / "data"))
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    print("| set | images | size | found | mean time [s] | max time [s] | stage that found it |")
    print("|---|---|---|---|---|---|---|")
    pjlab_points, pjlab_size = [], None
    for name, (pattern, square) in SETS.items():
        folder = Path(args.data) / name
        if not folder.is_dir():
            print(f"| {name} | missing | | | | | |")
            continue
        images = sorted(p for p in folder.iterdir() if p.suffix.lower() in (".png", ".jpg"))
        times, found, stages = [], 0, []
        for path in images:
            gray = CameraImage(path.stem, None, path=path).gray()
            best = np.inf
            detection = None
            for _ in range(args.repeats):
                start = time.perf_counter()
                try:
                    detection = detect_chessboard(gray, pattern)
                except FeatureNotFound:
                    detection = None
                best = min(best, time.perf_counter() - start)
            times.append(best)
            if detection is not None:
                found += 1
                stages.append(f"{detection.detector}@{detection.scale:g}")
                if square:
                    pjlab_points.append(detection.corners_px.astype(np.float32))
                    pjlab_size = gray.shape[::-1]
        size = f"{gray.shape[1]}x{gray.shape[0]}"
        print(f"| {name} | {len(images)} | {size} | {found}/{len(images)} | {np.mean(times):.3f} | {np.max(times):.3f} | {', '.join(sorted(set(stages)))} |")
    if pjlab_points:
        cols, rows = SETS["checkerboard_pjlab"][0]
        grid = np.zeros((cols * rows, 3), np.float32)
        grid[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * SETS["checkerboard_pjlab"][1]
        rms, *_ = cv2.calibrateCamera([grid] * len(pjlab_points), pjlab_points, pjlab_size, None, None)
        print()
        print(f"cv2.calibrateCamera on the {len(pjlab_points)} PJLab detections: RMS {rms:.3f} px (README: about 0.26 px)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
