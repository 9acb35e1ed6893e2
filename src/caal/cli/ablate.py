"""``caal ablate``: the scores of every preset of a labeling method."""

from __future__ import annotations

import contextlib
from pathlib import Path

from caal.io.outputs import output_folder
from caal.cli.args import add_config_options, add_labeling_options, ranged, workers_arg
from caal.cli.common import labeling_source, percent, print_skipped, report_failures, run_identity, stream_settings


def add_arguments(p) -> None:
    """The command's arguments."""
    add_labeling_options(p)
    p.add_argument("--truth", help="folder of per-point truth .label files; default: the dataset's 3D boxes")
    p.add_argument("--box-margin-m", type=ranged(0, 5, " m"), default=0.25, help="box truth: grow boxes by this margin (default 0.25 m)")
    p.add_argument("--out", help="folder for the table (ablation.md) and each frame's scores, so that a rerun resumes")
    p.add_argument("--force", action="store_true", help="with --out: recompute frames a previous run scored")
    p.add_argument("--workers", type=workers_arg, default=1, help="processes: a number or auto (the cores this process may use; default 1)")
    add_config_options(p, "filter, completion, robust", "robust.elevation_sigma_deg=1.0")
    p.add_argument("--quiet", action="store_true")


def run(args) -> int:
    from caal.labeling.batch import ablate
    from caal.labeling.methods import LABELING_METHODS

    method = LABELING_METHODS.get(args.method)()
    base = method.config(None, args.config, args.set)
    inputs = [args.source, args.masks, args.truth, args.calibration, args.boxes, args.camera, args.config, *args.msg]
    run, made_from = run_identity(args, ("source", "masks", "truth", "calibration", "boxes", "camera"), method.name, base, args.box_margin_m,
                                  *stream_settings(args))
    with output_folder(args.out, inputs, kind="ablation", force=args.force, resume=True, run=run, made_from=made_from) if args.out else contextlib.nullcontext():
        source = labeling_source(args)
        try:
            results, report = ablate(source, args.masks, args.truth, base, None, args.box_margin_m, args.workers, not args.quiet, method.name,
                                     args.out, args.force)
        finally:
            print_skipped(source)
        truth = f"per-point truth in {args.truth}" if args.truth else f"points inside the 3D boxes (+{args.box_margin_m} m)"
        what = "the paper's Table IV" if method.name == "paper" else f"the {method.name} method's parts"
        title = f"ablation ({what}) on {len(report.done)} frames of {args.source}; truth: {truth}"
        table = ablation_table(results, method.name)
        if args.out:
            from caal.io.atomic import write_text_atomic

            write_text_atomic(Path(args.out) / "ablation.md", f"{title}\n\n{table}\n")
    if report.resumed:
        print(f"resumed: {report.resumed} of {report.total} frames already scored (--force recomputes them)")
    print(title)
    print(table)
    return report_failures(report, "scored")


def ablation_table(results: dict, method: str = "paper") -> str:
    """Markdown table of a method's presets (rows titled by the method), with each row's change against its base row."""
    from caal.labeling.methods import LABELING_METHODS

    labeling = LABELING_METHODS.get(method)
    base = results.get(labeling.ablation_base)
    # the paper's columns (point figures: PA counts background points, mIoU only matched pairs), then the
    # panoptic ones (every true instance counts) when the results have them
    panoptic = all("panoptic" in scores for scores in results.values()) and bool(results)
    head = "| Configuration | PA (%) | mIoU (%) | precision (%) | recall (%) |" + (" PQ (%) | mIoU, all true instances (%) |" if panoptic else "")
    lines = [head, "|---" * (head.count("|") - 1) + "|"]
    for name, scores in results.items():
        delta = base if base is not None and name != labeling.ablation_base else None
        cells = [percent(scores, "PA", delta_from=delta), percent(scores, "mIoU", delta_from=delta), percent(scores, "precision"), percent(scores, "recall")]
        if panoptic:
            figures, base_figures = scores["panoptic"], None if delta is None else delta["panoptic"]
            cells += [percent(figures, "PQ", delta_from=base_figures), percent(figures, "mIoU_all", delta_from=base_figures)]
        lines.append(f"| {labeling.titles.get(name, name)} | {' | '.join(cells)} |")
    return "\n".join(lines)
