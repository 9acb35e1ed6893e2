"""``caal check``: a calibration checked on drive data or on a target recording."""

from __future__ import annotations

import contextlib
import sys
from pathlib import Path

import numpy as np

from caal.errors import CaalError
from caal.io.outputs import output_folder
from caal.cli.args import add_source_options
from caal.cli.common import EXIT_OK, EXIT_POOR, labeling_source, print_skipped, source_from_args, warn_fit


def add_arguments(p) -> None:
    """The command's arguments."""
    add_source_options(p, "labeling")
    p.add_argument("--calibration", help="the rig calibration to check (a folder with extrinsics.yaml [, camera.yaml]); "
                                         "drive data: a data set's own calibration files when not given")
    p.add_argument("--masks", help="instance masks of the drive's images (caal segment); without it PATH is a target recording")
    p.add_argument("--target", help="target recording: target.yaml (default: the session's, else caal's board)")
    p.add_argument("--poses", metavar="CSV", help="target recording: poses.csv instead of finding the still windows")
    p.add_argument("--out", help="write check.yaml and the corrected calibration here (a new folder)")
    p.add_argument("--frames", type=int, default=300, help="frames used at most, spread over the drive (default 300)")
    p.add_argument("--min-drift-deg", type=float, default=None, help="flag a drift when the correction's 95 %% lower bound reaches this (default 0.2); "
                   "target recording: the smallest rotation difference flagged (default 0.2; translation: 2 cm)")
    p.add_argument("--force", action="store_true", help="replace a previous caal check output in --out (nothing else is ever replaced)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")


def run(args) -> int:
    """Score the calibration on drive data: exit 0 when it fits, 3 when it has drifted (a correction is estimated)."""
    import yaml

    from caal.check import CheckConfig, check_source, correction_yaml
    from caal.io.atomic import write_files_atomic
    from caal.io.camera_info import camera_info_text
    from caal.io.yamlio import read_yaml_mapping

    if args.frames < 10:
        raise CaalError(f"--frames must be at least 10, got {args.frames}")
    if args.min_drift_deg is not None and not 0 <= args.min_drift_deg <= 10:
        raise CaalError(f"--min-drift-deg must be from 0 to 10 degrees, got {args.min_drift_deg}")
    if args.masks is None:
        return _check_with_target(args)
    for flag, value in (("--target", args.target), ("--poses", args.poses)):
        if value:
            raise CaalError(f"{flag} is for a target recording (without --masks); drive data is checked by its masks")
    config = CheckConfig(max_frames=args.frames)
    if args.min_drift_deg is not None:
        config.min_drift_deg = args.min_drift_deg
    inputs = [args.source, args.masks, args.calibration, args.camera, *args.msg]
    with output_folder(args.out, inputs, kind="check", force=args.force) if args.out else contextlib.nullcontext():
        source = labeling_source(args)
        warn_fit(source, args.masks, args.calibration)
        try:
            result, rig, skipped = check_source(source, Path(args.masks), config, progress=not args.quiet)
        finally:
            print_skipped(source)
        if args.out:
            corrected, origin = {}, str(rig.source)
            if args.calibration:
                extrinsics_path = Path(args.calibration) / "extrinsics.yaml" if Path(args.calibration).is_dir() else Path(args.calibration)
                corrected, origin = read_yaml_mapping(extrinsics_path), str(extrinsics_path)
            from caal.geometry import matrix_to_rvec, quaternion_xyzw

            # a correction the data cannot tell from zero is not written: the input stays as it was
            T_out = np.asarray(result.T_cam_radar_corrected if result.flagged else rig.T_cam_radar, float)
            corrected["T_cam_radar"] = T_out.tolist()
            corrected.update(rotation_rvec=matrix_to_rvec(T_out[:3, :3]).tolist(), translation_m=T_out[:3, 3].tolist(),
                             quaternion_xyzw=quaternion_xyzw(T_out[:3, :3]).tolist())
            if result.flagged:
                for key in ("covariance", "sigma_rotation_deg", "sigma_translation_m"):
                    corrected.pop(key, None)  # they described the extrinsic before the correction
                corrected["corrected_by"] = {"command": "caal check", "from": origin, **correction_yaml(result)}
            else:
                corrected["checked_by"] = {"command": "caal check", "from": origin, "drift_flagged": False}
            files = {"check.yaml": yaml.safe_dump(correction_yaml(result) | {"skipped_frames": skipped}, sort_keys=False, default_flow_style=None),
                     "extrinsics.yaml": yaml.safe_dump(corrected, sort_keys=False, default_flow_style=None)}
            if rig.camera is not None and rig.camera.width_px > 0 and rig.camera.height_px > 0:  # a KITTI calib has no image size
                files["camera.yaml"] = camera_info_text(rig.camera)
            write_files_atomic(Path(args.out), files)
    if skipped:
        first_id, first_reason = next(iter(skipped.items()))
        print(f"skipped {len(skipped)} frames (no masks or unreadable); the first, frame {first_id}: {first_reason}")
    print(result.summary())
    for line in result.info:
        print(f"caal: note: {line}", file=sys.stderr)
    for note in result.notes:
        print(f"caal: warning: {note}", file=sys.stderr)
    if args.out:
        kind = "the corrected calibration" if result.flagged else "the calibration as given (no drift: nothing to correct)"
        print(f"wrote {Path(args.out) / 'check.yaml'} and {kind} {Path(args.out) / 'extrinsics.yaml'}")
    return EXIT_POOR if result.flagged else EXIT_OK


def _check_with_target(args) -> int:
    """``caal check`` on a target recording: calibrate it and test the stored extrinsic against the result."""
    import yaml

    from caal.calibration.outputs import calibration_files
    from caal.calibration.target_check import TargetCheckConfig, check_with_target
    from caal.config import load_calibration_config
    from caal.io.atomic import write_files_atomic
    from caal.io.extrinsics import read_rig_calibration
    from caal.io.target import read_target
    from caal.io.yamlio import read_yaml_mapping

    if not args.calibration:
        raise CaalError("give --masks (drive data: checked by its instance masks) or --calibration with a target recording "
                        "(a session, recording or bag of the board: the extrinsic is tested against a new calibration)")
    config = TargetCheckConfig()
    if args.min_drift_deg is not None:
        config.min_drift_deg = args.min_drift_deg
    given = read_rig_calibration(args.calibration)
    extrinsics_path = Path(args.calibration) / "extrinsics.yaml" if Path(args.calibration).is_dir() else Path(args.calibration)
    stored = read_yaml_mapping(extrinsics_path)
    inputs = [args.source, args.calibration, args.camera, args.target, args.poses, *args.msg]
    with output_folder(args.out, inputs, kind="check", force=args.force) if args.out else contextlib.nullcontext():
        source = source_from_args(args, target=read_target(args.target) if args.target else None)
        try:
            verdict, result = check_with_target(source, given.T_cam_radar, given.covariance, load_calibration_config(None, []), config,
                                                progress=not args.quiet, intrinsics_given=stored.get("intrinsics"))
        finally:
            print_skipped(source)
        if args.out:
            check_text = yaml.safe_dump(verdict.to_yaml(), sort_keys=False, default_flow_style=None)
            if verdict.flagged:  # the new calibration replaces the stored one
                files = calibration_files(result) | {"check.yaml": check_text}
            else:
                kept = dict(stored, checked_by={"command": "caal check", "from": str(extrinsics_path), "drift_flagged": False,
                                                "target_recording": str(args.source)})
                files = {"check.yaml": check_text, "extrinsics.yaml": yaml.safe_dump(kept, sort_keys=False, default_flow_style=None)}
                if (extrinsics_path.parent / "camera.yaml").exists():
                    files["camera.yaml"] = (extrinsics_path.parent / "camera.yaml").read_bytes()
            write_files_atomic(Path(args.out), files)
    print(f"new calibration of the target recording: used {len(result.used)} of {len(result.observations)} poses, RMSE {result.rmse_px:.2f} px")
    print(verdict.summary())
    for note in verdict.notes:
        print(f"caal: note: {note}", file=sys.stderr)
    if args.out:
        kind = "the new calibration" if verdict.flagged else "the calibration as given (no drift)"
        print(f"wrote {Path(args.out) / 'check.yaml'} and {kind} {Path(args.out) / 'extrinsics.yaml'}")
    return EXIT_POOR if verdict.flagged else EXIT_OK
