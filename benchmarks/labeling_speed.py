"""Labeling speed: per-frame latency against a literal per-point/per-mask reference, and throughput.

1. One synthetic frame with 1,000 radar points and 20 instance masks at 1920x1080: caal's
   ``label_frame`` (RLE lookup at the projected pixels, vectorised OTPF/ITPC) against a literal
   implementation (decode every mask with pycocotools, loop over points and masks, per-point filters),
   checking both give the same labels.
2. Whole-dataset throughput of ``caal label`` on a simulated View-of-Delft-layout dataset.

    python benchmarks/labeling_speed.py [--frames 3000] [--workers 2]
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
from pycocotools import mask as mask_utils

from caal.config import LabelingConfig
from caal.geometry import make_transform, rvec_to_matrix
from caal.io.masks import InstanceMasks, encode_masks_json, rle_string_to_counts
from caal.labeling.batch import label_dataset
from caal.labeling.classes import ClassMap
from caal.labeling.methods import LABELING_METHODS
from caal.labeling.pipeline import label_frame
from caal.sim.labeling_scene import LabelingSceneSpec, simulate_labeling_dataset
from caal.model import CameraModel, LabelingFrame, RadarScan, RigCalibration
from caal.sim.rig import R_CAM_RADAR_NOMINAL
from caal.sources import open_source


def synthetic_frame(rng, num_points=1000, num_masks=20, size=(1920, 1080)):
    width, height = size
    K = np.array([[1400.0, 0, width / 2], [0, 1400.0, height / 2], [0, 0, 1]])
    T = make_transform(rvec_to_matrix(np.radians([0.5, -0.3, 0.2])) @ R_CAM_RADAR_NOMINAL, [0.0, 0.3, 0.1])
    xyz = np.column_stack([rng.uniform(3, 60, num_points), rng.uniform(-20, 20, num_points), rng.uniform(-1, 2, num_points)])
    rcs, velocity, compensated = rng.normal(0, 6, num_points), rng.normal(0, 3, num_points), rng.normal(0, 1, num_points)
    scan = RadarScan.from_cartesian("bench", None, xyz, velocity_mps=velocity, velocity_compensated_mps=compensated, strength=rcs, strength_kind="rcs_dbsm")
    frame = LabelingFrame("bench", scan, RigCalibration(CameraModel(K, np.zeros(5), *size), T), "bench", size)
    masks = []
    for _ in range(num_masks):
        mask = np.zeros((height, width), np.uint8)
        centre = (int(rng.uniform(100, width - 100)), int(rng.uniform(200, height - 200)))
        cv2.ellipse(mask, centre, (int(rng.uniform(30, 250)), int(rng.uniform(30, 180))), float(rng.uniform(0, 180)), 0, 360, 1, -1)
        masks.append(mask)
    entries = encode_masks_json(masks, range(1, num_masks + 1), ["car"] * num_masks, rng.uniform(0.3, 0.99, num_masks))
    return frame, entries


def instance_masks(entries) -> InstanceMasks:
    height, width = entries[0]["segmentation"]["size"]
    run_ends = [np.cumsum(rle_string_to_counts(e["segmentation"]["counts"])) for e in entries]
    return InstanceMasks(np.array([e["id"] for e in entries]), [e["label"] for e in entries], np.array([e["score"] for e in entries]), (height, width), run_ends)


def reference_label(frame: LabelingFrame, entries, config: LabelingConfig) -> np.ndarray:
    """The paper's Algorithm 3 written literally: full masks, loops over points and masks."""
    xyz = frame.scan.xyz_radar_m
    rcs_dbsm = frame.scan.strength
    decoded = [mask_utils.decode({"size": e["segmentation"]["size"], "counts": e["segmentation"]["counts"].encode()}) for e in entries]
    height, width = decoded[0].shape
    R, t = frame.rig.T_cam_radar[:3, :3], frame.rig.T_cam_radar[:3, 3]
    K = frame.rig.camera.camera_matrix
    n = frame.num_points
    coarse, depth = [-1] * n, [0.0] * n
    for i in range(n):
        p = R @ xyz[i] + t
        depth[i] = p[2]
        if p[2] <= 1e-3 or math.hypot(p[0], p[1]) / p[2] >= 3.0:
            continue
        u = math.floor(K[0, 0] * p[0] / p[2] + K[0, 2] + 0.5)
        v = math.floor(K[1, 1] * p[1] / p[2] + K[1, 2] + 0.5)
        if not (0 <= u < width and 0 <= v < height):
            continue
        best, best_score = -1, -1.0
        for j, mask in enumerate(decoded):
            if mask[v, u] and entries[j]["score"] > best_score:
                best, best_score = j, entries[j]["score"]
        coarse[i] = best
    velocity = frame.scan.velocity_compensated_mps
    refined = list(coarse)
    fc = config.filter
    for j in range(len(entries)):
        members = [i for i in range(n) if coarse[i] == j]
        if len(members) < fc.min_cluster_points:
            continue
        d = sorted(depth[i] for i in members)
        median = (d[(len(d) - 1) // 2] + d[len(d) // 2]) / 2
        rcs = [rcs_dbsm[i] for i in members]
        mr = sum(rcs) / len(rcs)
        sr = math.sqrt(sum((r - mr) ** 2 for r in rcs) / len(rcs))
        vel = [velocity[i] for i in members]
        mv = sum(vel) / len(vel)
        sv = math.sqrt(sum((x - mv) ** 2 for x in vel) / len(vel))
        for i in members:
            ok = abs(depth[i] - median) < fc.tau_depth_m and abs(rcs_dbsm[i] - mr) <= fc.kappa_rcs * sr
            if abs(mv) > fc.velocity_static_mps:
                ok = ok and abs(velocity[i] - mv) <= fc.kappa_velocity * max(sv, fc.sigma_velocity_min_mps)
            if not ok:
                refined[i] = -1
    cc = config.completion
    final = list(refined)
    clusters = sorted({c for c in refined if c >= 0})
    stats = {}
    for c in clusters:
        members = [i for i in range(n) if refined[i] == c]
        centroid = xyz[members].mean(axis=0)
        vel = np.array([velocity[i] for i in members])
        rcs = np.array([rcs_dbsm[i] for i in members])
        stats[c] = (centroid, vel.mean(), max(vel.std(), cc.sigma_velocity_min_mps), rcs.mean(), max(rcs.std(), cc.sigma_rcs_min_dbsm))
    for i in range(n):
        if coarse[i] >= 0:
            continue
        best, best_a = -1, -1.0
        for c in clusters:
            centroid, mv, sv, mr, sr = stats[c]
            d_pos = float(np.linalg.norm(xyz[i] - centroid))
            if d_pos > cc.search_radius_m:
                continue
            a = math.exp(-(d_pos**2) / (2 * cc.sigma_position_m**2)) * math.exp(-((velocity[i] - mv) ** 2) / (2 * sv**2)) * math.exp(
                -((rcs_dbsm[i] - mr) ** 2) / (2 * sr**2)
            )
            if a > best_a:
                best, best_a = c, a
        if best >= 0 and best_a >= cc.tau_affinity:
            final[i] = best
    return np.array(final)


def best_of(fn, repeats):
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - start)
    return min(times), out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=3000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    frame, entries = synthetic_frame(rng)
    config = LabelingConfig()
    ours_s, labels = best_of(lambda: label_frame(frame, instance_masks(entries), config, ClassMap()), args.repeats)
    lookup_s, _ = best_of(lambda: instance_masks(entries), args.repeats)
    decode_s, _ = best_of(lambda: [mask_utils.decode({"size": e["segmentation"]["size"], "counts": e["segmentation"]["counts"].encode()}) for e in entries], args.repeats)
    robust = LABELING_METHODS.get("robust")()
    robust_config = robust.config()
    robust_s, _ = best_of(lambda: robust.label(frame, instance_masks(entries), robust_config, ClassMap()), args.repeats)
    reference_s, reference = best_of(lambda: reference_label(frame, entries, config), max(1, args.repeats // 2))
    same = np.array_equal(labels.instance_index, reference)
    print(f"one frame: {frame.num_points} points, {len(entries)} masks at 1920x1080, full preset; best of {args.repeats}")
    print("| implementation | ms per frame |")
    print("|---|---|")
    print(f"| literal reference (decode all masks, loops over points and masks) | {1000 * reference_s:.1f} |")
    print(f"| caal label_frame (RLE lookup at N pixels, vectorised) | {1000 * ours_s:.2f} |")
    print(f"| ... of which parsing the 20 RLE strings | {1000 * lookup_s:.2f} |")
    print(f"| caal robust method (soft membership: 17 lookups per point, 3D clusters, confidence) | {1000 * robust_s:.2f} |")
    print(f"| (decoding the 20 masks with pycocotools alone) | {1000 * decode_s:.1f} |")
    print(f"ratio reference / caal: {reference_s / ours_s:.0f}x; identical labels: {same}")

    with tempfile.TemporaryDirectory(prefix="caal_labbench_") as tmp:
        data = Path(tmp) / "data"
        start = time.perf_counter()
        simulate_labeling_dataset(data, seed=1, spec=LabelingSceneSpec(num_frames=args.frames), progress=False)
        sim_s = time.perf_counter() - start
        print()
        print(f"whole dataset: {args.frames} simulated frames (simulated in {sim_s:.0f} s), caal label")
        print("| method | workers | seconds | frames/s |")
        print("|---|---|---|---|")
        for method, method_config in (("paper", config), ("robust", robust_config)):
            for workers in sorted({1, args.workers}):
                start = time.perf_counter()
                report = label_dataset(open_source(data, "vod"), data / "masks", Path(tmp) / f"{method}{workers}", method_config, workers,
                                       progress=False, method=method)
                elapsed = time.perf_counter() - start
                assert not report.failed, report.failed
                print(f"| {method}{' (full)' if method == 'paper' else ''} | {workers} | {elapsed:.1f} | {len(report.done) / elapsed:.0f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
