"""``caal calibrate``: T_cam_radar from a session, a recording or a bag (several radars: a rig)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from caal.errors import CaalError
from caal.io.outputs import output_folder
from caal.cli.args import add_config_options, add_source_options
from caal.cli.common import EXIT_OK, EXIT_POOR, print_skipped, source_from_args


def add_arguments(p) -> None:
    """The command's arguments."""
    from caal.calibration.methods import CALIBRATION_METHODS

    add_source_options(p, "calibration")
    p.add_argument("--target", help="target.yaml (default: the session's, else caal's board: 7x4 inner corners, 30 mm squares)")
    p.add_argument("--out", required=True, help="output folder for extrinsics.yaml, camera.yaml, calib_kitti.txt, report.png")
    p.add_argument(
        "--method", choices=CALIBRATION_METHODS.choices(),
        help="; ".join(f"{name}{' (default)' if name == 'ml' else ''}: {cls.summary}" for name, cls in CALIBRATION_METHODS.items()),
    )
    add_config_options(p, "camera, radar, pairing, windows, solver, noise, robust")
    p.add_argument("--accept-poor", action="store_true", help="exit 0 even when the result looks implausible (it is still marked quality: poor)")
    p.add_argument("--camera-frame", help="ROS frame of the camera (OpenCV axes) in extrinsics.yaml and the printed static_transform_publisher line "
                   "(default: the image messages' frame_id, else camera_optical_frame)")
    p.add_argument("--radar-frame", help="ROS frame of the radar there (default: the radar messages' frame_id, else radar)")
    p.add_argument("--force", action="store_true", help="replace a previous caal calibrate output in --out (nothing else is ever replaced)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")


def run(args) -> int:
    from caal.calibration.outputs import write_calibration_outputs
    from caal.calibration.pipeline import calibrate
    from caal.config import load_calibration_config
    from caal.io.target import read_target

    overrides = list(args.set) + ([f"method={args.method}"] if args.method else [])
    if args.max_dt_ms is not None:
        overrides.append(f"pairing.max_time_offset_s={args.max_dt_ms / 1000.0}")
    config = load_calibration_config(args.config, overrides)
    inputs = [args.source, args.camera, args.target, args.poses, args.config, *args.msg]
    if args.radar_topic and args.radar_dir:
        raise CaalError("give --radar-topic (bags) or --radar-dir (folders), not both")
    radars = args.radar_topic or args.radar_dir or []
    if len(radars) > 1:
        return _calibrate_rig(args, config, radars, inputs)
    with output_folder(args.out, inputs, kind="calibration", force=args.force):
        source = source_from_args(args, target=read_target(args.target) if args.target else None)
        try:
            result = calibrate(source, config, progress=not args.quiet)
        finally:
            print_skipped(source)
        frames = _sensor_frames(args, source)
        result.extra.update({"camera_frame": frames["camera"], "radar_frame": frames["radar"]})
        written = write_calibration_outputs(result, args.out)
    print_calibration(result, written, frames["camera"], frames["radar"])
    return _poor_exit(result, args.accept_poor)


#: the ROS frames of the printed static_transform_publisher line when neither the data nor the user names them
DEFAULT_FRAMES = {"camera": "camera_optical_frame", "radar": "radar"}


def _sensor_frames(args, source) -> dict[str, str]:
    """The camera's and the radar's ROS frame ids: --camera-frame / --radar-frame, else the bag's, else the defaults."""
    found = source.sensor_frames()
    given = {"camera": args.camera_frame, "radar": args.radar_frame}
    return {k: given[k] or found.get(k) or DEFAULT_FRAMES[k] for k in DEFAULT_FRAMES}


def _calibrate_rig(args, config, radars: list[str], inputs) -> int:
    """Several radars: each one's outputs in OUT/<radar>/, the joint result in OUT/rig.yaml."""
    from caal.calibration.multi_radar import calibrate_radars, radar_folder_name, rig_yaml_text
    from caal.calibration.outputs import write_calibration_outputs
    from caal.io.atomic import write_bytes_atomic
    from caal.io.target import read_target

    folders = [radar_folder_name(name) for name in radars]
    if len(set(folders)) != len(folders):
        raise CaalError(f"the radars {radars} would share an output folder; name them apart")
    with output_folder(args.out, inputs, kind="calibration", force=args.force):
        first = source_from_args(args, target=read_target(args.target) if args.target else None)
        rig = calibrate_radars(args.source, radars, first.options, config, progress=not args.quiet, fmt=first.name)
        written = []
        for folder, result in zip(folders, rig.results):  # each radar its own frame (the --radar-frame of one radar does not apply)
            result.extra.update({"camera_frame": args.camera_frame or DEFAULT_FRAMES["camera"], "radar_frame": folder})
            written += write_calibration_outputs(result, Path(args.out) / folder)
        rig_path = Path(args.out) / "rig.yaml"
        write_bytes_atomic(rig_path, rig_yaml_text(rig).encode())
    exit_code = EXIT_OK
    for name, result in zip(radars, rig.results):
        print(f"== radar {name} ({len(result.used)} of {len(result.observations)} poses, refined jointly with the others)")
        print_calibration(result, [p for p in written if p.parent.name == radar_folder_name(name)], result.extra["camera_frame"],
                           result.extra["radar_frame"])
        exit_code = max(exit_code, _poor_exit(result, args.accept_poor))
    for (a, b), (T, covariance) in rig.radar_to_radar.items():
        from caal.geometry import matrix_to_rvec

        sigma = np.sqrt(np.diag(covariance))
        print(f"T_{radar_folder_name(a)}_{radar_folder_name(b)}: rotation_rvec {np.array2string(matrix_to_rvec(T[:3, :3]), precision=5)} rad, "
              f"translation {np.array2string(T[:3, 3], precision=4)} m; 1-sigma {np.array2string(np.degrees(sigma[:3]), precision=3)} deg, "
              f"{np.array2string(100 * sigma[3:], precision=2)} cm")
    print(f"wrote {rig_path}")
    return exit_code


def _poor_exit(result, accept: bool) -> int:
    """Exit code 3 for an implausible result (it is written, marked poor) unless ``--accept-poor``."""
    reasons = result.extra.get("quality_reasons", [])
    for reason in reasons:
        print(f"caal: warning: the result looks wrong: {reason}", file=sys.stderr)
    if reasons and not accept:
        print("caal: error: implausible calibration (written, marked quality: poor); rerun with --accept-poor to use it anyway", file=sys.stderr)
        return EXIT_POOR
    return EXIT_OK


def print_calibration(result, written, camera_frame: str = "camera_optical_frame", radar_frame: str = "radar") -> None:
    from caal.calibration.outputs import ros_static_transform_command
    from caal.geometry import matrix_to_rvec

    used = result.used
    poses = [o.pose for o in result.observations]
    if poses and poses[0].found:
        print(f"found {len(poses)} still windows (no poses.csv):")
        t0 = poses[0].start_ns
        for pose in poses:
            print(f"  pose {pose.pose_id}: {(pose.start_ns - t0) / 1e9:7.2f}-{(pose.end_ns - t0) / 1e9:7.2f} s, "
                  f"{len(pose.images)} images, {len(pose.scans)} radar scans")
        for miss in result.extra.get("still_window_misses", []):
            print(f"  not a pose: {miss}")
    print(f"used {len(used)} of {len(result.observations)} poses, MRE {result.mre_px:.2f} px, RMSE {result.rmse_px:.2f} px")
    unreadable = [line for obs in result.observations for line in obs.unreadable]
    for line in unreadable:
        print(f"  skipped image {line}", file=sys.stderr)
    if unreadable:
        print(f"caal: warning: {len(unreadable)} images could not be decoded and were skipped (listed above)", file=sys.stderr)
    for obs in result.observations:
        if not obs.usable:
            print(f"  skipped pose {obs.pose.pose_id}: {obs.reason}")
    rvec = matrix_to_rvec(result.T_cam_radar[:3, :3])
    print(f"T_cam_radar: rotation_rvec {np.array2string(rvec, precision=5)} rad, translation {np.array2string(result.T_cam_radar[:3, 3], precision=4)} m")
    if result.covariance is not None:
        sigma = np.sqrt(np.diag(result.covariance))
        print(f"1-sigma: rotation {np.array2string(np.degrees(sigma[:3]), precision=3)} deg about camera x/y/z, "
              f"translation {np.array2string(100 * sigma[3:], precision=2)} cm")
        print(f"observability: {result.extra['observability']['advice']}")
    _print_intrinsics(result.extra.get("intrinsics"))
    if "time_offset_s" in result.extra:
        fit = result.extra["time_offset_fit"]
        print(f"time offset: t_camera = t_radar_stamp {1000 * result.extra['time_offset_s']:+.1f} ms (1-sigma {1000 * result.extra['sigma_time_offset_s']:.1f} ms; "
              f"from {fit['moving_scans']} radar scans of the moving target); caal label applies it when pairing")
    elif "time_offset_not_estimated" in result.extra:
        print(f"time offset not estimated: {result.extra['time_offset_not_estimated']}")
    print(f"ROS: {ros_static_transform_command(result.T_cam_radar, camera_frame, radar_frame)}")
    for path in written:
        print(f"wrote {path}")


def _print_intrinsics(report: dict | None) -> None:
    """One line on the camera model: refined (by how much) or held; a warning when the board views disagree."""
    if not report:
        return
    if report["refined"]:
        given, estimated, sigma = report["given"], report["estimated"], report["sigma"]
        parts = [f"{n} {100 * (estimated[n] / given[n] - 1):+.2f} % (+-{100 * sigma[n] / given[n]:.2f} %)" for n in ("fx", "fy") if n in given]
        parts += [f"{n} {estimated[n] - given[n]:+.1f} px (+-{sigma[n]:.1f})" for n in ("cx", "cy") if n in given]
        parts += [f"{n} {estimated[n] - given[n]:+.4f} (+-{sigma[n]:.4f})" for n in given if n.startswith("k")]
        print(f"intrinsics refined with camera.yaml as the prior ({report['why']}): {', '.join(parts)}")
    else:
        print(f"intrinsics held as camera.yaml gives them ({report['why']}); their uncertainty is in the 1-sigma")
    message = report.get("check", {}).get("message")
    if message:
        print(f"caal: warning: {message}", file=sys.stderr)
