"""Tracking and temporal refinement on simulated drives: the robust method's per-frame labels tracked over time
(``caal.temporal.tracker``) and refined with the tracks (``caal.temporal.refine``), against the drives' truth.

**Tracks**, scored by motmetrics (MOTA, IDF1, id switches) and, with ``--trackeval``, by TrackEval's HOTA,
CLEAR and Identity (the official implementations, from a clone you name; not part of caal). Per frame, a
true object (its points, by the per-point truth) and a track (the points carrying its id) may match when their
point IoU is at least 0.5 (motmetrics' distance 1 - IoU, cut there; TrackEval's similarity = IoU, its CLEAR and
Identity at threshold 0.5, HOTA averaged over its thresholds 0.05-0.95). References in the same run: the per-frame instance ids as they come (a new id each
frame: what labels without time give) and the tracker on the truth's own instances (the tracker alone).

**Per-frame labels** before and after refinement, on the points in the image: panoptic quality and instance
recall / precision (``caal.metrics.PanopticScores``, every true instance counts) and the mean IoU over all
true instances (missed = 0); and the same recall and IoU on the *hard* instances only: a true object in a
frame where the segmenter missed it (no mask shows it) or split it (two or more masks do).

Ego poses and ego-compensated Doppler (the tracker's radial speeds, refinement's Doppler check) come from the
radar (``caal.temporal.ego_motion``), not from the truth. Seeds 10-19 were used to choose the refinement's settings; report on others (default 100-119).

On ``../shared/data/aimotive_seq`` (25 consecutive real frames at 15 Hz, front radar; ``--aimotive``): masks are
the boxes' silhouettes (``caal.segmentation.box_masks``), the truth of a point is the ``ObjectId`` of the box it
lies in (grown by 0.25 m), scored on the points in the image (what a camera-based labeler can label); stamps are
the boxes' ``Timestamp``.

    pip install motmetrics      # the field's MOT evaluator (not a caal dependency)
    git clone https://github.com/JonathonLuiten/TrackEval /tmp/TrackEval   # optional: HOTA
    python benchmarks/tracking.py [--drives 20] [--first-seed 100] [--seconds 6] [--trackeval /tmp/TrackEval] [--aimotive DIR]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from caal.ego_motion import compensate
from caal.io.masks import masks_from_entries
from caal.labeling.classes import ClassMap
from caal.labeling.methods import LABELING_METHODS
from caal.metrics import PanopticScores, match_instances
from caal.model import LabelingFrame, RadarScan, RigCalibration
from caal.sim.drive import DriveSpec, simulate_drive
from caal.sim.labeling_scene import CLASS_NAMES
from caal.temporal.ego_motion import integrate_poses, scan_motions
from caal.temporal.refine import FrameLabels, RefineConfig, refine_drive
from caal.temporal.tracker import track_instances

CLASS_MAP = ClassMap()
NAMES = CLASS_MAP.names_by_id()
CLASS_IDS = {name: k for k, name in NAMES.items()}
TRUE_CLASS_IDS = np.array([0, *CLASS_MAP.class_ids(CLASS_NAMES)], dtype=np.int64)  # sim class index -> caal id


def point_iou(truth: np.ndarray, hypothesis: np.ndarray) -> tuple[list[int], list[int], np.ndarray]:
    """A frame's true objects and hypotheses (ids > 0 of the two (N,) arrays) and their point IoU matrix."""
    objects, o_index = np.unique(truth, return_inverse=True)
    tracks, h_index = np.unique(hypothesis, return_inverse=True)
    inter = np.zeros((len(objects), len(tracks)))
    np.add.at(inter, (o_index, h_index), 1)
    iou = inter / (inter.sum(1)[:, None] + inter.sum(0)[None, :] - inter)
    keep_o, keep_h = objects > 0, tracks > 0
    return objects[keep_o].tolist(), tracks[keep_h].tolist(), iou[np.ix_(keep_o, keep_h)]


def _accumulate(acc, truth: np.ndarray, hypothesis: np.ndarray) -> None:
    """One frame into a motmetrics accumulator: distance 1 - IoU where IoU >= 0.5 (as TrackEval's CLEAR and Identity)."""
    objects, tracks, iou = point_iou(truth, hypothesis)
    acc.update(objects, tracks, np.where(iou >= 0.5, 1.0 - iou, np.nan))


def trackeval_sequence(truths: list[np.ndarray], hypotheses: list[np.ndarray]) -> dict:
    """TrackEval's input for one sequence (its ``eval_sequence`` data dict: ids renumbered from 0)."""
    gt_all = np.unique(np.concatenate([t[t > 0] for t in truths] + [np.zeros(0, int)]))
    tr_all = np.unique(np.concatenate([h[h > 0] for h in hypotheses] + [np.zeros(0, int)]))
    data = {"gt_ids": [], "tracker_ids": [], "similarity_scores": [], "num_timesteps": len(truths),
            "num_gt_ids": len(gt_all), "num_tracker_ids": len(tr_all), "num_gt_dets": 0, "num_tracker_dets": 0}
    for truth, hypothesis in zip(truths, hypotheses):
        objects, tracks, iou = point_iou(truth, hypothesis)
        data["gt_ids"].append(np.searchsorted(gt_all, objects).astype(int))
        data["tracker_ids"].append(np.searchsorted(tr_all, tracks).astype(int))
        data["similarity_scores"].append(iou)
        data["num_gt_dets"] += len(objects)
        data["num_tracker_dets"] += len(tracks)
    return data


def label_drive(seed: int, seconds: float, method, config):
    """A simulated drive labeled frame by frame: per frame the scan's arrays, the labels, the pose from the radar."""
    drive = simulate_drive(seed, DriveSpec(duration_s=seconds))
    rig = RigCalibration(drive.camera, drive.T_cam_radar_written)
    size = (drive.camera.width_px, drive.camera.height_px)
    inputs = [(f.stamp_ns, f.columns[:, :3].astype(float), f.columns[:, 4].astype(float)) for f in drive.frames]
    motions = scan_motions(inputs)
    poses = integrate_poses([f.stamp_ns for f in drive.frames], motions)
    labeled = []
    for frame, pose, motion in zip(drive.frames, poses, motions):
        c = frame.columns.astype(float)
        scan = RadarScan.from_cartesian(str(frame.stamp_ns), frame.stamp_ns, c[:, :3], velocity_mps=c[:, 4], velocity_compensated_mps=c[:, 5],
                                        strength=c[:, 3], strength_kind="rcs_dbsm")
        labels = method.label(LabelingFrame(str(frame.stamp_ns), scan, rig, str(frame.stamp_ns), size), masks_from_entries(frame.masks, size), config, CLASS_MAP)
        radial = None if motion.velocity is None else compensate(c[:, :3], c[:, 4], motion.velocity.velocity_radar_mps)
        labeled.append((frame, pose, labels, radial))
    return drive, labeled


def class_of(class_id: np.ndarray, instance: np.ndarray) -> dict[int, str]:
    """{instance id: its points' majority class name}."""
    return {int(i): NAMES.get(int(np.bincount(class_id[instance == i]).argmax()), "other") for i in np.unique(instance) if i}


def hard_instances(frame, valid: np.ndarray) -> dict[int, str]:
    """{track id: "missed" | "split"} of the frame's true objects in the image that no mask or two or more masks show."""
    shown = np.bincount([t for t in frame.mask_track_ids.values() if t], minlength=1)
    out = {}
    for t in np.unique(frame.track_id[valid]):
        if t:
            count = shown[t] if t < len(shown) else 0
            if count != 1:
                out[int(t)] = "missed" if count == 0 else "split"
    return out


class HardScores:
    """Recall (class-blind IoU > 0.5 with a predicted instance) and mean IoU over the hard instances."""

    def __init__(self):
        self.ious = {"missed": [], "split": []}

    def add(self, pred_instance: np.ndarray, true_instance: np.ndarray, hard: dict[int, str]) -> None:
        matches = {t: iou for t, iou in match_instances(pred_instance, true_instance).values()}
        for t, kind in hard.items():
            self.ious[kind].append(matches.get(t, 0.0))

    def summary(self, kinds=("missed", "split")) -> tuple[int, float, float]:
        values = np.array([v for k in kinds for v in self.ious[k]])
        return len(values), float(np.mean(values > 0.5)) if len(values) else float("nan"), float(np.mean(values)) if len(values) else float("nan")


def main() -> None:
    import motmetrics as mm

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--drives", type=int, default=20)
    parser.add_argument("--first-seed", type=int, default=100)
    parser.add_argument("--seconds", type=float, default=6.0)
    parser.add_argument("--trackeval", help="a clone of github.com/JonathonLuiten/TrackEval: HOTA, CLEAR and Identity by its code too")
    parser.add_argument("--spurious", choices=("drop", "keep"), default=RefineConfig.spurious)
    parser.add_argument("--aimotive", type=Path, default=Path(__file__).resolve().parents[1].parent / "shared" / "data" / "aimotive_seq")
    args = parser.parse_args()
    method = LABELING_METHODS.get("robust")()
    config = method.config(None)
    refine_config = RefineConfig(spurious=args.spurious)
    if args.aimotive.is_dir():
        aimotive(args.aimotive, method, config, refine_config, args.trackeval)
    else:
        print(f"aimotive_seq: {args.aimotive} missing, skipped")
    print()
    accumulators = {name: [] for name in ROWS}
    sequences = {name: [] for name in ROWS}
    panoptic = {name: PanopticScores(max(NAMES) + 1) for name in ("before", "after")}
    hard = {name: HardScores() for name in ("before", "after")}
    seconds, scans, events = 0.0, 0, {}

    for seed in range(args.first_seed, args.first_seed + args.drives):
        drive, labeled = label_drive(seed, args.seconds, method, config)
        frames = []
        for frame, pose, labels, radial in labeled:
            instance = labels.instance_id.astype(np.int64)
            frames.append((frame.stamp_ns, frame.columns[:, :3].astype(float), instance, class_of(labels.class_id, instance), pose, radial))
        start = time.perf_counter()
        tracked, tracker = track_instances(frames)
        refine_input = [FrameLabels(f[1], radial, labels.class_id.astype(np.int64), f[2], labels.confidence, t, f[4])
                        for f, t, (_, _, labels, radial) in zip(frames, tracked, labeled)]
        refined, _, _ = refine_drive(refine_input, tracker.ended + tracker.tracks, CLASS_IDS, refine_config)
        seconds += time.perf_counter() - start
        scans += len(frames)
        for r in refined:
            for event in r.events:
                events[event["kind"]] = events.get(event["kind"], 0) + 1
        truth_frames = [(f.stamp_ns, f.columns[:, :3].astype(float), f.track_id, {int(t): CLASS_NAMES[f.class_index[f.track_id == t][0] - 1] for t in np.unique(f.track_id) if t},
                         pose, radial) for f, pose, _, radial in labeled]
        tracked_truth, _ = track_instances(truth_frames)
        per_frame = [np.where(f[2] > 0, f[2] + 1000 * k, 0) for k, f in enumerate(frames)]
        refined_tracks = [r.track_id.astype(np.int64) for r in refined]
        truths = [f.track_id.astype(np.int64) for f in drive.frames]
        for name, hypotheses in zip(ROWS, (per_frame, tracked, refined_tracks, tracked_truth)):
            acc = mm.MOTAccumulator(auto_id=True)
            for truth, hypothesis in zip(truths, hypotheses):
                _accumulate(acc, truth, np.asarray(hypothesis, dtype=np.int64))
            accumulators[name].append(acc)
            sequences[name].append(trackeval_sequence(truths, [np.asarray(h, dtype=np.int64) for h in hypotheses]))
        for (frame, _, labels, _), r in zip(labeled, refined):
            v = labels.valid
            true_class, truth = TRUE_CLASS_IDS[frame.class_index[v]], frame.track_id[v].astype(np.int64)
            range_m = np.linalg.norm(frame.columns[v, :3], axis=1)
            difficult = hard_instances(frame, v)
            for name, cls, inst in (("before", labels.class_id, labels.instance_id), ("after", r.class_id, r.instance_id)):
                panoptic[name].add(np.asarray(cls, np.int64)[v], np.asarray(inst, np.int64)[v], true_class, truth, range_m)
                hard[name].add(np.asarray(inst, np.int64)[v], truth, difficult)

    print(f"{args.drives} simulated drives (seeds {args.first_seed}-{args.first_seed + args.drives - 1}), {args.seconds:g} s at 13 Hz, {scans} scans; "
          f"tracking + refinement {1000 * seconds / max(scans, 1):.2f} ms per scan (ego motion not included); refinement events: "
          + ", ".join(f"{k} {v}" for k, v in sorted(events.items())))
    print()
    print(motmetrics_table(accumulators))
    if args.trackeval:
        print()
        print(trackeval_table(args.trackeval, sequences))
    print()
    print("| per-frame labels (points in the image) | PQ % | instance recall % | instance precision % | mIoU, all true instances % | "
          "hard instances: recall % | hard: mean IoU % | missed: recall % | split: recall % |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name, label in (("before", "per frame (robust)"), ("after", "refined with the tracks")):
        s = panoptic[name].summary(NAMES)
        count, recall, iou = hard[name].summary()
        _, missed, _ = hard[name].summary(("missed",))
        _, split, _ = hard[name].summary(("split",))
        print(f"| {label} | {100 * s['PQ']:.1f} | {100 * s['instance_recall']:.1f} | {100 * s['instance_precision']:.1f} | {100 * s['mIoU_all']:.1f} | "
              f"{100 * recall:.1f} (of {count}) | {100 * iou:.1f} | {100 * missed:.1f} ({len(hard[name].ious['missed'])}) | {100 * split:.1f} ({len(hard[name].ious['split'])}) |")


ROWS = ("per-frame ids (no tracking)", "tracked labels (caal)", "tracked + refined labels (caal --temporal)", "tracked truth instances (tracker alone)")


def motmetrics_table(accumulators: dict) -> str:
    import motmetrics as mm

    metrics = ["mota", "idf1", "num_switches", "num_unique_objects", "mostly_tracked", "num_false_positives", "num_misses"]
    lines = ["| hypotheses | MOTA % | IDF1 % | id switches | true objects | mostly tracked | false positives | misses |", "|---|---|---|---|---|---|---|---|"]
    for name, accs in accumulators.items():
        summary = mm.metrics.create().compute_many(accs, metrics=metrics, generate_overall=True).loc["OVERALL"]
        lines.append(f"| {name} | {100 * summary['mota']:.1f} | {100 * summary['idf1']:.1f} | {int(summary['num_switches'])} | {int(summary['num_unique_objects'])} | "
                     f"{int(summary['mostly_tracked'])} | {int(summary['num_false_positives'])} | {int(summary['num_misses'])} |")
    return "\n".join(lines)


def aimotive(root: Path, method, config, refine_config: RefineConfig, trackeval: str | None) -> None:
    """Tracking and refinement on aimotive_seq (module docstring): the front radar, silhouette masks, ObjectId truth."""
    import motmetrics as mm

    from caal.labeling.batch import boxes_truth
    from caal.segmentation.box_masks import box_masks
    from caal.sources import open_source

    source = open_source(root, "aimotive")
    ids = source.frame_ids()
    frames = dict(source.read_frames(ids))
    boxes_dir = root / "dynamic" / "box" / "3d_body"
    objects = {k: json.loads((boxes_dir / f"frame_{k}.json").read_text()) for k in ids}
    stamps = [int(objects[k]["Timestamp"]) for k in ids]  # ns, 66.7 ms apart
    motions = scan_motions([(s, frames[k].scan.xyz_radar_m, frames[k].scan.velocity_mps) for s, k in zip(stamps, ids)])
    poses = integrate_poses(stamps, motions)
    labeled, truths, tracker_truth = [], [], []
    for k, stamp, pose, motion in zip(ids, stamps, poses, motions):
        frame = frames[k]
        masks = masks_from_entries(box_masks(frame), frame.image_size)
        labels = method.label(frame, masks, config, CLASS_MAP)
        object_ids = np.array([0] + [int(o["ObjectId"]) + 1 for o in objects[k]["CapturedObjects"]], dtype=np.int64)  # ObjectId 0 is an object too
        truth = np.where(labels.valid, object_ids[boxes_truth(frame, 0.25)], 0)
        truths.append(truth)
        xyz = frame.scan.xyz_radar_m
        instance = labels.instance_id.astype(np.int64)
        radial = None if motion.velocity is None else compensate(xyz, frame.scan.velocity_mps, motion.velocity.velocity_radar_mps)
        labeled.append((stamp, xyz, instance, class_of(labels.class_id, instance), pose, labels, radial))
        true_class = {int(t): frame.boxes[int(np.flatnonzero(object_ids == t)[0]) - 1].label for t in np.unique(truth) if t}
        tracker_truth.append((stamp, xyz, truth, true_class, pose, radial))
    tracked, tracker = track_instances([(*f[:5], f[6]) for f in labeled])
    refine_input = [FrameLabels(f[1], f[6], f[5].class_id.astype(np.int64), f[2], f[5].confidence, t, f[4]) for f, t in zip(labeled, tracked)]
    refined, _, _ = refine_drive(refine_input, tracker.ended + tracker.tracks, CLASS_IDS, refine_config)
    tracked_truth, _ = track_instances(tracker_truth)
    per_frame = [np.where(f[2] > 0, f[2] + 1000 * k, 0) for k, f in enumerate(labeled)]
    accumulators, sequences = {}, {}
    for name, hypotheses in zip(ROWS, (per_frame, tracked, [r.track_id.astype(np.int64) for r in refined], tracked_truth)):
        acc = mm.MOTAccumulator(auto_id=True)
        for truth, hypothesis in zip(truths, hypotheses):
            _accumulate(acc, truth, np.asarray(hypothesis, dtype=np.int64))
        accumulators[name] = [acc]
        sequences[name] = [trackeval_sequence(truths, [np.asarray(h, dtype=np.int64) for h in hypotheses])]
    objects_in_view = len(np.unique(np.concatenate(truths)[np.concatenate(truths) > 0]))
    print(f"aimotive_seq ({root}): {len(ids)} frames at 15 Hz, front radar, silhouette masks; {objects_in_view} true objects with points in the image")
    print()
    print(motmetrics_table(accumulators))
    if trackeval:
        print()
        print(trackeval_table(trackeval, sequences))


def trackeval_table(path: str, sequences: dict) -> str:
    """HOTA, DetA, AssA (TrackEval's HOTA), MOTA (its CLEAR) and IDF1 (its Identity), combined over the drives."""
    np.float, np.int = float, int  # the aliases TrackEval still uses (removed from numpy 1.24)
    sys.path.insert(0, path)
    from trackeval.metrics import CLEAR, HOTA, Identity

    lines = ["| hypotheses (TrackEval) | HOTA % | DetA % | AssA % | MOTA % | IDF1 % | id switches |", "|---|---|---|---|---|---|---|"]
    for name, datas in sequences.items():
        results = {}
        for metric in (HOTA(), CLEAR({"THRESHOLD": 0.5, "PRINT_CONFIG": False}), Identity({"THRESHOLD": 0.5, "PRINT_CONFIG": False})):
            results[type(metric).__name__] = metric.combine_sequences({str(k): metric.eval_sequence(d) for k, d in enumerate(datas)})
        hota, clear, identity = results["HOTA"], results["CLEAR"], results["Identity"]
        lines.append(f"| {name} | {100 * np.mean(hota['HOTA']):.1f} | {100 * np.mean(hota['DetA']):.1f} | {100 * np.mean(hota['AssA']):.1f} | "
                     f"{100 * clear['MOTA']:.1f} | {100 * identity['IDF1']:.1f} | {int(clear['IDSW'])} |")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
