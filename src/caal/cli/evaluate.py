"""``caal evaluate``: panoptic and point figures of written labels, box AP, confidence calibration."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from caal.errors import CaalError
from caal.io.outputs import check_output_file
from caal.cli.args import add_labeling_options, ranged
from caal.cli.common import labeling_source, percent, print_failed_frames, print_skipped, report_failures


def add_arguments(p) -> None:
    """The command's arguments."""
    add_labeling_options(p, masks=False, method=False)
    p.add_argument("--pred", required=True, help="folder of .label files written by caal label")
    p.add_argument("--masks", help="masks folder: gives the image size for frames without an image")
    p.add_argument("--truth", help="folder of per-point truth .label files (simulated data); default: the dataset's 3D boxes")
    p.add_argument("--box-margin-m", type=ranged(0, 5, " m"), default=0.25, help="box truth: grow boxes by this margin (default 0.25 m)")
    p.add_argument("--reliability", metavar="PNG", help="write the confidences' reliability diagram here (labels with .conf files)")
    p.add_argument("--force", action="store_true", help="replace a reliability diagram caal wrote before at --reliability")


def run(args) -> int:
    from caal.labeling.batch import evaluate_labels

    if args.reliability:
        check_output_file(args.reliability, [args.source, args.pred, args.truth, args.masks], "--reliability", suffix=".png",
                          kind="reliability png", force=args.force)
    source = labeling_source(args)
    try:
        scores, report = evaluate_labels(args.pred, source, args.truth, args.box_margin_m, args.masks)
    finally:
        print_skipped(source)
    if not report.done:
        print_failed_frames(report)
        raise CaalError(f"no frame could be scored ({len(report.failed)} failed, reasons above)", args.pred)
    truth = f"per-point truth in {args.truth}" if args.truth else f"points inside the 3D boxes (+{args.box_margin_m} m)"
    print(f"{len(report.done)} frames, truth: {truth}")
    _print_panoptic(scores["panoptic"])
    print("point figures (background points included in PA; mIoU over matched instance pairs only, a missed instance costs nothing):")
    _print_scores(scores)
    if scores.get("without_confidence"):
        print(f"{scores['without_confidence']} of {len(report.done)} scored frames have no .conf file: no confidence figures")
    if args.reliability and "ece" not in scores:
        raise CaalError("no reliability diagram: the scored frames have no .conf files (label with --method robust)", args.pred)
    boxes_dir = Path(args.pred) / "boxes"
    if boxes_dir.is_dir():
        _print_box_ap(boxes_dir, source, report.done, args.masks)
    if "ece" in scores:
        right = f", {100 * scores['confident_right']:.1f} % of them right" if np.isfinite(scores["confident_right"]) else ""
        print(f"confidence (.conf): expected calibration error {100 * scores['ece']:.2f} %; {scores['confident_points']} points at >= 0.9{right}")
        if args.reliability:
            from caal.io.atomic import write_bytes_atomic
            from caal.viz import reliability_png

            from caal.io.outputs import tag_png

            picture = tag_png(reliability_png({"caal evaluate": (scores["reliability"], scores["ece"])}), "reliability png")
            write_bytes_atomic(args.reliability, picture, replace=args.force)
            print(f"wrote {args.reliability}")
    return report_failures(report, "evaluated")


def _print_scores(scores: dict) -> None:
    parts = [f"{name} {percent(scores, name)}{' %' if np.isfinite(scores[name]) else ''}" for name in ("PA", "mIoU", "precision", "recall")]
    print(f"{'  '.join(parts)}  ({scores['matched_instances']} matched of {scores['true_instances']} true instances)")


def _pct(value: float) -> str:
    return f"{100 * value:.1f}" if np.isfinite(value) else "-"


def _print_panoptic(panoptic: dict) -> None:
    """The panoptic figures of ``caal evaluate``: every true instance counts."""
    print(f"panoptic (every true instance counts; a match is IoU > 0.5): PQ {_pct(panoptic['PQ'])} %  SQ {_pct(panoptic['SQ'])} %  "
          f"RQ {_pct(panoptic['RQ'])} % (mean over object classes; with the background PQ_all {_pct(panoptic['PQ_all'])})")
    print(f"  mean IoU over all {panoptic['true_instances']} true instances (a missed one counts 0): {_pct(panoptic['mIoU_all'])} %; "
          f"instance recall {_pct(panoptic['instance_recall'])} %, precision {_pct(panoptic['instance_precision'])} %")
    print("  | class / range | PQ | SQ | RQ | mIoU (all instances) | instances | TP | FP | FN |")
    print("  |---|---|---|---|---|---|---|---|---|")
    rows = [(name, q) for name, q in panoptic["per_class"].items()] + [(band, q) for band, q in panoptic["per_range"].items()]
    for name, q in rows:
        print(f"  | {name} | {_pct(q['PQ'])} | {_pct(q['SQ'])} | {_pct(q['RQ'])} | {_pct(q['mIoU_all'])} | {q['instances']} | {q['TP']} | {q['FP']} | {q['FN']} |")


def _print_box_ap(boxes_dir: Path, source, frame_ids: list[str], masks_dir) -> None:
    """The AP table of written boxes (``--fit-boxes``) against the data set's own boxes."""
    from caal.boxes.evaluate import EVALUATED, evaluate_boxes

    try:
        ap = evaluate_boxes(boxes_dir, source, frame_ids, masks_dir)
    except CaalError as exc:
        print(f"3D boxes in {boxes_dir} not scored: {exc.reason}")
        return
    print(f"3D boxes ({boxes_dir}) against the data set's boxes: AP % as the View-of-Delft devkit computes it (11 recall points; IoU "
          f"{', '.join(f'{name} {threshold:g}' for name, threshold in EVALUATED)}; boxes under 40 px tall ignored; corridor: |x| <= 4 m, z <= 25 m)")
    print("| area | class | true boxes counted | BEV AP | 3D AP |")
    print("|---|---|---|---|---|")
    for area in ("entire", "corridor"):
        for name, _ in EVALUATED:
            bev, counted = ap[(area, name, "bev")]
            print(f"| {area} | {name} | {counted} | {bev:.1f} | {ap[(area, name, '3d')][0]:.1f} |")
