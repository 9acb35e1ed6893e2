"""``caal view``: review labels (Rerun recording or static HTML) or a calibration (Rerun)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from caal.errors import CaalError
from caal.io.outputs import check_output_file, output_folder
from caal.cli.args import add_labeling_options, count_arg
from caal.cli.common import labeling_source, print_failed_frames, print_skipped, source_from_args


def add_arguments(p) -> None:
    """The command's arguments."""
    add_labeling_options(p, masks=False, method=False)
    p.add_argument("--labels", help="folder written by caal label (.label, .conf); without it, PATH is a calibration session and "
                   "--calibration CALIB the result to review (boards, reflector apexes, residuals)")
    p.add_argument("--masks", help="the masks folder the labels were made from (shows masks, removed and added points)")
    p.add_argument("--classes", metavar="FILE", help="class map the labels were written with (default: docs/classes.md)")
    p.add_argument("--out", metavar="REVIEW.rrd", help="write a Rerun recording (open it with: rerun REVIEW.rrd)")
    p.add_argument("--html", metavar="FOLDER", help="write a static page (FOLDER/index.html) of overlay images instead")
    p.add_argument("--frames", type=count_arg, metavar="N", help="this many frames spread over the source (default: all for --out, 24 for --html)")
    p.add_argument("--force", action="store_true", help="replace a recording or page caal view wrote before (nothing else is ever replaced)")


def run(args) -> int:
    from caal.labeling.batch import BatchReport
    from caal.labeling.classes import ClassMap, read_class_map
    from caal.review import pick_frames, review_frames, write_html, write_recording

    if (args.out is None) == (args.html is None):
        raise CaalError("give --out REVIEW.rrd (a Rerun recording) or --html FOLDER (a static page), one of them")
    if args.labels is None:
        return _view_calibration(args)
    labels = Path(args.labels)
    if not labels.is_dir():
        raise CaalError("labels folder not found", labels)
    masks = Path(args.masks) if args.masks else None
    if masks is not None and not masks.is_dir():
        raise CaalError("masks folder not found", masks)
    inputs = [args.source, args.labels, args.masks, args.calibration, args.boxes, args.camera, args.classes, *args.msg]
    class_map = read_class_map(args.classes) if args.classes else ClassMap()
    if args.out is not None:
        _require_rerun()
        out = check_output_file(args.out, inputs, suffix=".rrd", kind="rerun recording", force=args.force)
        source = labeling_source(args)
        frame_ids = pick_frames(source.frame_ids(), args.frames)
        done, failed = write_recording(review_frames(source, labels, masks, frame_ids), out, class_map.names_by_id())
        where = out
        if not done:
            out.unlink(missing_ok=True)
    else:
        with output_folder(args.html, inputs, "--html", kind="review page", force=args.force):
            source = labeling_source(args)
            frame_ids = pick_frames(source.frame_ids(), args.frames or 24)
            done, failed = write_html(review_frames(source, labels, masks, frame_ids), Path(args.html), f"{labels} on {args.source}")
            where = Path(args.html) / "index.html"
            if not done:  # inside the folder's block: a folder this run made is removed again
                print_failed_frames(BatchReport(failed=failed))
                raise CaalError(f"no frame could be shown ({len(failed)} skipped, reasons above)", args.html)
    print_skipped(source)
    print_failed_frames(BatchReport(failed=failed))
    if not done:
        raise CaalError(f"no frame could be shown ({len(failed)} skipped, reasons above)", where)
    print(f"wrote {where}: {done} frames{f', {len(failed)} skipped' if failed else ''}")
    if args.out is not None:
        print(f"open it with: rerun {where}")
    return 2 if failed or source.skipped else 0


def _view_calibration(args) -> int:
    """``caal view SESSION --calibration CALIB --out REVIEW.rrd``: boards, apexes and residuals."""
    from caal.calibration.pipeline import TIMING_STAGES, collect_session
    from caal.config import CalibrationConfig
    from caal.io.extrinsics import read_pose_results, read_rig_calibration
    from caal.review import calibration_poses, write_calibration_recording

    if args.calibration is None:
        raise CaalError("give --labels LABELS (review labels) or --calibration CALIB (review a calibration session)")
    if args.out is None:
        raise CaalError("a calibration is reviewed as a Rerun recording (--out REVIEW.rrd); its picture is CALIB/report.png")
    _require_rerun()
    out = check_output_file(args.out, [args.source, args.calibration, *args.msg], suffix=".rrd", kind="rerun recording", force=args.force)
    rig = read_rig_calibration(args.calibration)
    method, stated = read_pose_results(args.calibration)
    session = collect_session(source_from_args(args), CalibrationConfig(), {stage: 0.0 for stage in TIMING_STAGES}, progress=False)
    if rig.camera is not None:  # the camera model the extrinsic holds for (refined intrinsics, when they were)
        session = replace(session, camera=rig.camera)
    reviews = calibration_poses(session, rig.T_cam_radar)
    for review in reviews:
        review.calibration = stated.get(review.pose_id, {})
    write_calibration_recording(session, reviews, rig.T_cam_radar, out, method=method)
    found = [r for r in reviews if r.residual_px is not None]
    own = [p["residual_px"] for p in stated.values() if p.get("used") and isinstance(p.get("residual_px"), (int, float))]
    if own:
        print(f"the calibration ({method or 'its method'}): {len(own)} of {len(stated)} poses used, mean residual {np.mean(own):.2f} px")
    mean = f", mean residual {np.mean([r.residual_px for r in found]):.2f} px under the calibration" if found else ""
    print(f"wrote {out}: {len(reviews)} poses; re-detected from each pose's first frames (as --method paper finds them): "
          f"{len(found)} with board and reflector{mean}")
    print(f"open it with: rerun {out}")
    return 0


def _require_rerun() -> None:
    try:
        import rerun  # noqa: F401
    except ImportError as exc:
        raise CaalError("a Rerun recording needs the optional extra: pip install 'caal[view]' (or use --html FOLDER, no extra)") from exc
