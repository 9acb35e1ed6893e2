"""Tracking on simulated drives: the robust method's per-frame labels tracked over time
(``caal.temporal.tracker``), scored by motmetrics (MOTA, IDF1, id switches) against the drives' true track ids.

Per frame, a true object (its points, by the per-point truth) and a track (the points carrying its id) match
when their point IoU exceeds 0.5 (motmetrics' distance 1 - IoU, cut at 0.5). References in the same run:
the per-frame instance ids as they come (a new id each frame: what labels without time give) and the tracker
on the truth's own instances (the tracker alone, with perfect per-frame labels). Ego poses from the radar
(``integrate_poses``: Doppler velocity + registered yaw), not from the truth.

    pip install motmetrics      # the field's MOT evaluator (not a caal dependency)
    python benchmarks/tracking.py [--drives 10] [--first-seed 100] [--seconds 6]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from caal.io.masks import masks_from_entries
from caal.labeling.classes import ClassMap
from caal.labeling.methods import LABELING_METHODS
from caal.sim.drive import DriveSpec, simulate_drive
from caal.model import LabelingFrame, RadarScan, RigCalibration
from caal.sim.labeling_scene import CLASS_NAMES
from caal.temporal.ego_motion import integrate_poses, scan_motions
from caal.temporal.tracker import track_instances


def _accumulate(acc, truth: np.ndarray, hypothesis: np.ndarray) -> None:
    """One frame into a motmetrics accumulator: objects and hypotheses are point sets, distance 1 - IoU (< 0.5)."""
    objects = [int(t) for t in np.unique(truth) if t]
    tracks = [int(h) for h in np.unique(hypothesis) if h]
    distances = np.full((len(objects), len(tracks)), np.nan)
    for i, o in enumerate(objects):
        mine = truth == o
        for j, h in enumerate(tracks):
            theirs = hypothesis == h
            inter = np.count_nonzero(mine & theirs)
            if inter:
                iou = inter / np.count_nonzero(mine | theirs)
                if iou > 0.5:
                    distances[i, j] = 1.0 - iou
    acc.update(objects, tracks, distances)


def main() -> None:
    import motmetrics as mm

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--drives", type=int, default=10)
    parser.add_argument("--first-seed", type=int, default=100)
    parser.add_argument("--seconds", type=float, default=6.0)
    args = parser.parse_args()
    method = LABELING_METHODS.get("robust")()
    config = method.config(None)
    class_map = ClassMap()
    accumulators = {name: [] for name in ("per-frame ids (no tracking)", "tracked labels (caal)", "tracked truth instances (tracker alone)")}
    seconds, scans = 0.0, 0

    for seed in range(args.first_seed, args.first_seed + args.drives):
        drive = simulate_drive(seed, DriveSpec(duration_s=args.seconds))
        rig = RigCalibration(drive.camera, drive.T_cam_radar_written)
        size = (drive.camera.width_px, drive.camera.height_px)
        labeled, truth_frames = [], []
        inputs = [(f.stamp_ns, f.columns[:, :3].astype(float), f.columns[:, 4].astype(float)) for f in drive.frames]
        poses = integrate_poses([f.stamp_ns for f in drive.frames], scan_motions(inputs))
        for frame, pose in zip(drive.frames, poses):
            c = frame.columns.astype(float)
            scan = RadarScan.from_cartesian(str(frame.stamp_ns), frame.stamp_ns, c[:, :3], velocity_mps=c[:, 4], velocity_compensated_mps=c[:, 5],
                                            strength=c[:, 3], strength_kind="rcs_dbsm")
            masks = masks_from_entries(frame.masks, size)
            labels = method.label(LabelingFrame(str(frame.stamp_ns), scan, rig, str(frame.stamp_ns), size), masks, config, class_map)
            instance = labels.instance_id.astype(np.int64)
            class_of = {int(i): masks.labels[list(masks.ids).index(i)] for i in np.unique(instance) if i}
            labeled.append((frame.stamp_ns, c[:, :3], instance, class_of, pose))
            true_class = {int(t): CLASS_NAMES[frame.class_index[frame.track_id == t][0] - 1] for t in np.unique(frame.track_id) if t}
            truth_frames.append((frame.stamp_ns, c[:, :3], frame.track_id, true_class, pose))
        start = time.perf_counter()
        tracked, _ = track_instances(labeled)
        seconds += time.perf_counter() - start
        scans += len(labeled)
        tracked_truth, _ = track_instances(truth_frames)
        # per-frame ids made unique per frame (a segmenter's ids say nothing about the previous frame's)
        per_frame = [np.where(l[2] > 0, l[2] + 1000 * k, 0) for k, l in enumerate(labeled)]
        for name, hypotheses in zip(accumulators, (per_frame, tracked, tracked_truth)):
            acc = mm.MOTAccumulator(auto_id=True)
            for frame, hypothesis in zip(drive.frames, hypotheses):
                _accumulate(acc, frame.track_id, np.asarray(hypothesis))
            accumulators[name].append(acc)
    metrics = ["mota", "idf1", "num_switches", "num_unique_objects", "mostly_tracked", "num_false_positives", "num_misses"]
    host = mm.metrics.create()
    print(f"{args.drives} simulated drives (seeds {args.first_seed}-{args.first_seed + args.drives - 1}), {args.seconds:g} s at 13 Hz, {scans} scans; "
          f"tracking {1000 * seconds / max(scans, 1):.2f} ms per scan")
    print()
    print("| hypotheses | MOTA % | IDF1 % | id switches | true objects | mostly tracked | false positives | misses |")
    print("|---|---|---|---|---|---|---|---|")
    for name, accs in accumulators.items():
        summary = host.compute_many(accs, metrics=metrics, generate_overall=True).loc["OVERALL"]
        print(f"| {name} | {100 * summary['mota']:.1f} | {100 * summary['idf1']:.1f} | {int(summary['num_switches'])} | {int(summary['num_unique_objects'])} | "
              f"{int(summary['mostly_tracked'])} | {int(summary['num_false_positives'])} | {int(summary['num_misses'])} |")


if __name__ == "__main__":
    main()
