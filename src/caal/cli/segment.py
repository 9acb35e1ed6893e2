"""``caal segment``: instance masks with Mask2Former."""

from __future__ import annotations

import time
from pathlib import Path

from caal.io.outputs import output_folder
from caal.cli.args import add_executor_options, add_source_options, count_arg, ranged, workers_arg
from caal.cli.common import absolute_paths_for_ray, print_skipped, report_failures, run_identity, source_from_args, stream_settings


def add_arguments(p) -> None:
    """The command's arguments."""
    add_source_options(p, "segment")
    p.add_argument("--model", required=True, help="local checkpoint folder (config.json, weights, preprocessor_config.json)")
    p.add_argument("--out", required=True, help="masks folder to write <image_id>.json into")
    p.add_argument("--threshold", type=ranged(0, 1), default=0.5, help="minimum instance score, 0-1 (default 0.5)")
    p.add_argument("--device", default="cpu", help="torch device: cpu (default), cuda, cuda:1, ...")
    p.add_argument("--batch-size", type=count_arg, default=1, help="images per forward pass (default 1; 4-8 on a GPU)")
    p.add_argument("--half", choices=["auto", "on", "off"], default="auto", help="float16 model: auto = on for cuda, off for cpu")
    p.add_argument("--decode-threads", type=count_arg, default=4, help="threads decoding images while the model runs (default 4)")
    p.add_argument("--workers", type=workers_arg, default=1, help="--executor ray on CPUs: model actors (default 1)")
    add_executor_options(p)
    p.add_argument("--force", action="store_true", help="recompute images a previous run finished (default: resume, skipping them)")
    p.add_argument("--quiet", action="store_true")


def run(args) -> int:
    from caal.io.manifest import file_signature
    from caal.model import IMAGE_SUFFIXES
    from caal.segmentation.mask2former import folder_images, segment_images

    absolute_paths_for_ray(args, ("source", "model", "out"))
    start = time.perf_counter()
    path, source = Path(args.source), None
    common = []
    if args.format is None and path.is_dir() and any(p.suffix.lower() in IMAGE_SUFFIXES for p in path.iterdir()):
        images = folder_images(path)  # a plain folder of images, masks named by file stem
        total = len(images)
    else:
        source = source_from_args(args)
        images, total = source.mask_images(), None
        common = [file_signature(source.path)] if source.name == "bag" else []
    run, made_from = run_identity(args, ("source", "model"), None, args.threshold, *stream_settings(args))
    with output_folder(args.out, [args.source, args.model, *args.msg], kind="masks", force=args.force, resume=True, run=run, made_from=made_from):
        try:
            report = segment_images(images, args.model, args.out, args.threshold, args.device, not args.quiet, total, common, args.force,
                                    args.batch_size, args.decode_threads, {"on": True, "off": False}.get(args.half), args.executor,
                                    args.ray_address, args.workers)
        finally:
            if source is not None:
                print_skipped(source)
    if report.resumed:
        print(f"resumed: {report.resumed} of {report.total} images already done (--force recomputes them)")
    elapsed = time.perf_counter() - start
    print(f"segmented {len(report.done)} images in {elapsed:.1f} s ({len(report.done) / max(elapsed, 1e-9):.2f} images/s, start-up included) -> {args.out}")
    code = report_failures(report, "segmented")
    return 2 if source is not None and source.skipped else code
