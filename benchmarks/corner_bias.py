"""Corner-grid scale bias of the board detector against rendered truth, by depth and square size in pixels.

Simulated sessions (over Astyx photos when ../shared/data has them) give every image's true corners: the
board corners projected with the true board pose and camera. Each image's detected corners are compared
with them: the grid's scale (a least-squares similarity fit of detected to true, about the centroid: how
much larger the detected grid is, %) and the RMS corner error after removing the shift. A scale bias that
grows with depth mimics a longer focal length and a depth error; the issue-13 measurement found +0.05 %
at 3-4.6 m and +0.28 % at 4.6-5.6 m.

    python benchmarks/corner_bias.py --sessions 3 --first-seed 7000
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import yaml

from caal.calibration.camera_features import detect_chessboard
from caal.config import CameraFeatureConfig
from caal.errors import CaalError
from caal.io.camera_info import read_camera_info
from caal.io.target import read_target
from caal.sim.calibration_session import SessionSpec, simulate_calibration_session

ROOT = Path(__file__).resolve().parents[1]
PHOTOS = sorted((ROOT.parent / "shared" / "data" / "astyx_more" / "camera_front").glob("*.jpg"))
DEPTH_BINS_M = (3.0, 3.8, 4.6, 5.6)


def true_corners(session: Path) -> dict[str, tuple[np.ndarray, float]]:
    """pose id -> ((N, 2) true corner pixels, board depth m)."""
    truth = yaml.safe_load((session / "truth.yaml").read_text())
    camera = read_camera_info(session / "camera.yaml")
    grid = read_target(session / "target.yaml").corner_grid_board_m()
    out = {}
    for pose in truth["poses"]:
        T = np.array(pose["T_cam_board"], float)
        pixels, _ = cv2.projectPoints(grid, cv2.Rodrigues(T[:3, :3])[0], T[:3, 3], camera.camera_matrix, camera.dist_coeffs)
        out[pose["pose_id"]] = (pixels.reshape(-1, 2), float(T[2, 3]))
    return out


def pose_images(session: Path) -> dict[str, list[Path]]:
    """pose id -> its image files (poses.csv windows)."""
    stamps = {int(p.stem): p for p in (session / "images").glob("*.jpg")}
    out = {}
    for line in (session / "poses.csv").read_text().splitlines()[1:]:
        pose_id, start, end = line.split(",")
        out[pose_id] = [p for s, p in sorted(stamps.items()) if int(start) <= s <= int(end)]
    return out


def grid_errors(detected: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    """(scale - 1 in %, RMS px after the shift) of the detected grid (N, 2) against the true one, either
    corner order (a board seen upside down is numbered from the other end)."""
    best = None
    for candidate in (detected, detected[::-1]):
        d, t = candidate - candidate.mean(axis=0), truth - truth.mean(axis=0)
        scale = float(np.sum(d * t) / np.sum(t * t))
        rms = float(np.sqrt(np.mean(np.sum((d - t) ** 2, axis=1))))
        if best is None or rms < best[1]:
            best = (100.0 * (scale - 1.0), rms)
    return best


def spacing_px(truth: np.ndarray, cols: int) -> float:
    return float(np.median(np.linalg.norm(np.diff(truth.reshape(-1, cols, 2), axis=1), axis=2)))


VARIANTS = {"detector only (camera.saddle_refinement=false)": CameraFeatureConfig(saddle_refinement=False),
            "saddle-point refinement (default)": CameraFeatureConfig()}


def measure(session: Path, config: CameraFeatureConfig) -> list[tuple[float, float, float, float]]:
    """(depth m, square px, scale %, rms px) per detected image of a session."""
    target = read_target(session / "target.yaml")
    truths = true_corners(session)
    rows = []
    for pose_id, files in pose_images(session).items():
        truth, depth = truths[pose_id]
        for path in files:
            gray = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
            try:
                detection = detect_chessboard(gray, target.inner_corners, config)
            except CaalError:
                continue
            scale, rms = grid_errors(detection.corners_px, truth)
            rows.append((depth, spacing_px(truth, target.inner_corners[0]), scale, rms))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sessions", type=int, default=3)
    parser.add_argument("--first-seed", type=int, default=7000)
    parser.add_argument("--tilt-deg", type=float, default=None, help="SessionSpec.max_tilt_deg (default: the simulator's)")
    args = parser.parse_args()
    start = time.perf_counter()
    rows = {name: [] for name in VARIANTS}
    with tempfile.TemporaryDirectory() as work:
        for seed in range(args.first_seed, args.first_seed + args.sessions):
            backdrop = str(PHOTOS[seed % len(PHOTOS)]) if PHOTOS else None
            spec = SessionSpec(backdrop_image=backdrop) if args.tilt_deg is None else SessionSpec(backdrop_image=backdrop, max_tilt_deg=args.tilt_deg)
            session = Path(work) / f"s{seed}"
            simulate_calibration_session(session, seed, spec, progress=False)
            for name, config in VARIANTS.items():
                rows[name] += measure(session, config)
    print(f"{args.sessions} sessions from seed {args.first_seed}; {time.perf_counter() - start:.0f} s")
    print("| corners | board depth | images | square px (median) | grid scale bias % (mean +- s.e.) | corner RMS px (median) |")
    print("|---|---|---|---|---|---|")
    for name, found in rows.items():
        data = np.array(found)
        bins = [(low, high, f"{low:.1f}-{high:.1f} m") for low, high in zip(DEPTH_BINS_M[:-1], DEPTH_BINS_M[1:])] + [(0.0, np.inf, "all")]
        for low, high, text in bins:
            inside = data[(data[:, 0] >= low) & (data[:, 0] < high)]
            if len(inside):
                se = inside[:, 2].std(ddof=1) / np.sqrt(len(inside)) if len(inside) > 1 else float("nan")
                print(f"| {name} | {text} | {len(inside)} | {np.median(inside[:, 1]):.1f} | {inside[:, 2].mean():+.3f} +- {se:.3f} | {np.median(inside[:, 3]):.3f} |")


if __name__ == "__main__":
    main()
