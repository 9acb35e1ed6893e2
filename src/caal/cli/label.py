"""``caal label``: labels (and tracks, accumulated scans, boxes) for every scan of a source."""

from __future__ import annotations

import time
from pathlib import Path

from caal.errors import CaalError
from caal.io.outputs import output_folder
from caal.cli.args import DEFAULT_LABELING_METHOD, add_config_options, add_executor_options, add_labeling_options, labeling_presets, workers_arg
from caal.cli.common import (absolute_paths_for_ray, labeling_source, print_failed_frames, print_skipped, report_failures, run_identity, stream_settings, warn_fit)


def add_arguments(p) -> None:
    """The command's arguments."""
    add_labeling_options(p, method_default=None)
    p.add_argument("--out", required=True, help="output folder for <frame_id>.label, .conf (robust), .json and classes.json")
    p.add_argument("--preset", choices=labeling_presets(), help="a preset of the method: the paper's Table IV rows A0-A5, full (its default); robust: default and its ablation rows")
    p.add_argument("--classes", metavar="FILE", help="class map YAML/JSON {classes: [...], aliases: {label: class}} (default: docs/classes.md)")
    p.add_argument("--force", action="store_true", help="recompute frames a previous run finished (default: resume, skipping them)")
    p.add_argument("--tracks", action="store_true",
                   help="recordings and bags: also track the labeled objects over the drive (ego motion from the bag's odometry, else from "
                        "the radar): <frame_id>.track, "
                        "tracks.jsonl, ego_motion.jsonl")
    p.add_argument("--temporal", action="store_true",
                   help="recordings and bags: track (as --tracks) and refine the labels with the tracks: objects the segmenter missed "
                        "for a few frames filled in, split instances joined, one- and two-frame instances dropped, class by the track's "
                        "vote; the per-frame labels stay in OUT/per_frame")
    p.add_argument("--accumulate", type=int, metavar="N",
                   help="recordings and bags: also each scan with the N-1 before it (N from 2 to 20), moved into its radar frame (tracked "
                        "objects along their tracks) and labeled: OUT/accumulated/<frame_id>.bin (View-of-Delft radar_5_scans columns) and .label; "
                        "tracks as --tracks")
    p.add_argument("--fit-boxes", action="store_true",
                   help="also a 3D box per labeled instance (radar points, the mask's frustum, the class's size prior): OUT/boxes/<frame_id>.txt "
                        "(KITTI label_2, camera frame, with a score) and .json (radar frame, with sigmas)")
    p.add_argument("--box-sizes", metavar="FILE", help="with --fit-boxes: class size priors YAML/JSON {class: [length, width, height] or "
                                                       "{size: [...], sigma: [...]}} over the defaults (docs/formats.md)")
    p.add_argument("--workers", type=workers_arg, default="auto", help="processes: a number or auto (default: the cores this process may use)")
    add_executor_options(p)
    add_config_options(p, "filter, completion, robust", "robust.elevation_sigma_deg=1.0")
    p.add_argument("--quiet", action="store_true", help="no progress bars")


def run(args) -> int:
    from caal.labeling.batch import label_dataset
    from caal.labeling.classes import ClassMap, read_class_map
    from caal.labeling.methods import LABELING_METHODS

    absolute_paths_for_ray(args, ("source", "masks", "out", "calibration", "classes", "boxes", "camera", "config"))
    method = LABELING_METHODS.get(_labeling_method_for(args.method, args.preset))()
    if args.preset is not None and args.preset not in method.presets:
        raise CaalError(f"method {method.name} has no preset {args.preset!r} (presets: {', '.join(method.presets) or 'none'})")
    config = method.config(args.preset, args.config, args.set)
    class_map = read_class_map(args.classes) if args.classes else ClassMap()
    inputs = [args.source, args.masks, args.calibration, args.classes, args.boxes, args.camera, args.config, args.box_sizes, *args.msg]
    if args.accumulate is not None and not 2 <= args.accumulate <= 20:
        raise CaalError(f"--accumulate must be from 2 to 20 scans, got {args.accumulate}")
    boxes = None
    if args.fit_boxes:
        from caal.boxes.priors import read_size_priors

        boxes = {"priors": read_size_priors(args.box_sizes) if args.box_sizes else None}
    elif args.box_sizes:
        raise CaalError("--box-sizes is for --fit-boxes")
    run, made_from = run_identity(args, ("source", "masks", "calibration", "classes", "boxes", "camera"), method.name, args.preset, config,
                                  *stream_settings(args), *([{"temporal": "default"}] if args.temporal else []),
                                  *([{"fit_boxes": boxes}] if boxes is not None else []))
    with output_folder(args.out, inputs, kind="labels", force=args.force, resume=True, run=run, made_from=made_from):
        source = labeling_source(args)
        over_time = "--temporal" if args.temporal else "--tracks" if args.tracks else "--accumulate" if args.accumulate else None
        if over_time and source.name not in ("bag", "recording"):
            raise CaalError(f"{over_time} needs a recording or a bag (scans with time stamps); this is a {source.name} data set", args.source)
        warn_fit(source, args.masks, args.calibration)
        # with --temporal the per-frame labels are the refinement's input: they keep a folder (and a resumable run) of their own
        frames_out = Path(args.out) / "per_frame" if args.temporal else Path(args.out)
        start = time.perf_counter()
        try:
            report = label_dataset(source, args.masks, frames_out, config, args.workers, not args.quiet, method.name, class_map, args.force,
                                   args.preset or method.default_preset, args.executor, args.ray_address, write_report=not args.temporal,
                                   boxes=None if over_time else boxes)  # over time the boxes are fitted along the tracks
        finally:
            print_skipped(source)
        if report.failed and not report.done and not report.resumed:
            print_failed_frames(report)
            raise CaalError(f"every frame failed ({len(report.failed)}, reasons above): nothing was labeled", args.out)  # no folder left behind
        elapsed = time.perf_counter() - start
        tracking = None
        if over_time:
            from caal.temporal.pipeline import track_labels
            from caal.temporal.refine import RefineConfig

            start = time.perf_counter()
            refine = RefineConfig() if args.temporal else None
            tracking = track_labels(source, args.out, progress=not args.quiet, refine=refine, frames_dir=frames_out if args.temporal else None,
                                    accumulate=args.accumulate or 1, workers=args.workers, executor=args.executor, ray_address=args.ray_address,
                                    boxes=boxes, masks_dir=args.masks)
            if args.temporal:
                _refined_report(source, args, report, class_map, method.name, time.perf_counter() - start)
            tracking_s = time.perf_counter() - start
    preset = f", preset {args.preset or method.default_preset}" if method.presets else ""
    if report.resumed:
        print(f"resumed: {report.resumed} of {report.total} frames already done (--force recomputes them)")
    print(f"labeled {len(report.done)} frames in {elapsed:.1f} s ({len(report.done) / max(elapsed, 1e-9):.1f} frames/s), method {method.name}{preset} -> {args.out}")
    if (Path(args.out) / "report.md").exists():
        print(f"report: {Path(args.out) / 'report.md'} (points per class and stage, skipped frames), {Path(args.out) / 'report.png'} (overlays)")
    if tracking is not None:
        coasted = f"; {len(tracking.unlabeled)} scans without labels, tracks coasted through them" if tracking.unlabeled else ""
        kept = f" ({tracking.tracks} still label points after refinement)" if tracking.refined is not None else ""
        print(f"tracked {tracking.tracked} objects{kept} over {tracking.frames} scans in {tracking_s:.1f} s ({tracking.frames / max(tracking_s, 1e-9):.1f} scans/s) "
              f"-> {args.out}/*.track, tracks.jsonl, ego_motion.jsonl{coasted}; {tracking.poses}")
        if args.accumulate:
            print(f"accumulated {args.accumulate} scans per labeled scan -> {args.out}/accumulated/*.bin, *.label")
        if boxes is not None:
            print(f"fitted {tracking.boxes} 3D boxes along the tracks (one size per track, heading from its motion) -> {args.out}/boxes/*.txt, *.json")
        if tracking.refined is not None:
            r = tracking.refined
            print(f"refined with the tracks: {r['filled']} missed instances filled, {r['merged']} split ones joined, {r['dropped']} one- or two-frame "
                  f"instances dropped, {r['class']} points' class set by their track -> {args.out}/*.label (per-frame labels: {frames_out})")
    code = report_failures(report, "labeled")
    return 2 if source.skipped else code  # frames of unreadable messages are missing from the output


def _refined_report(source, args, report, class_map, method: str, seconds: float) -> None:
    """``report.md`` / ``report.png`` of the refined labels in ``--out`` (the per-frame run's are in per_frame/)."""
    from caal.labeling.batch import write_labeling_report
    from caal.labeling.report import LabelingStatistics

    frame_ids = source.frame_ids()
    labeled = [f for f in frame_ids if (Path(args.out) / f"{f}.json").exists()]
    run = {"method": f"{method} + temporal refinement", "preset": args.preset, "source": source.path, "masks": Path(args.masks), "seconds": seconds,
           "done": len(report.done), "resumed": report.resumed, "total": report.total}
    write_labeling_report(source, Path(args.masks), Path(args.out), LabelingStatistics(), run, report, frame_ids, labeled, class_map)


def _labeling_method_for(method: str | None, preset: str | None) -> str:
    """The named method; otherwise the default, or the method a named preset belongs to (``--preset A0``: paper)."""
    from caal.labeling.methods import LABELING_METHODS

    if method is not None:
        return method
    if preset is None or preset in LABELING_METHODS.get(DEFAULT_LABELING_METHOD).presets:
        return DEFAULT_LABELING_METHOD
    return next((name for name in LABELING_METHODS.choices() if preset in LABELING_METHODS.get(name).presets), DEFAULT_LABELING_METHOD)
