"""Command line: ``caal demo | calibrate | check | simulate | label | evaluate | ablate | segment | view | target``.

Thin by design: parse arguments, open the source, call the pipeline, print, and map :class:`CaalError`
to one line on stderr and exit code 2. The choices of ``--format``, ``--method`` and ``--radar-preset``
come from the registries.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from caal import __version__
from caal.cores import usable_cores
from caal.errors import CaalError
from caal.io.outputs import check_output_file, new_folder, output_folder


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (the project's bad-input policy), exit code 2 as argparse has."""

    def error(self, message: str):
        self.exit(2, f"caal: error: {message} (see {self.prog} --help)\n")


def count_arg(text: str) -> int:
    """A whole number >= 1."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a whole number >= 1, got {text!r}")
    return value


def ranged(low: float, high: float, unit: str = ""):
    """An argparse type: a finite number in [low, high]."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            value = float("nan")
        if not low <= value <= high:  # NaN fails too
            raise argparse.ArgumentTypeError(f"must be a number from {low:g} to {high:g}{unit}, got {text!r}")
        return value

    return parse


def seed_arg(text: str) -> int:
    """``--seed``: a whole number >= 0 (numpy's generators take no negative seed)."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be a whole number >= 0, got {text!r}")
    return value


def workers_arg(text: str) -> int:
    """``--workers``: a whole number >= 1, or ``auto`` (the cores this process may run on)."""
    if text == "auto":
        return usable_cores()
    try:
        return count_arg(text)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(f"must be a whole number >= 1 or auto, got {text!r}") from None


def _add_config_options(parser: argparse.ArgumentParser, sections: str, example: str = "radar.rcs_min_dbsm=12") -> None:
    parser.add_argument("--config", metavar="YAML", help=f"YAML file overriding the defaults (sections: {sections})")
    parser.add_argument(
        "--set", metavar="SECTION.KEY=VALUE", action="append", default=[], help=f"override one setting, e.g. --set {example} (repeatable)"
    )


def _add_source_options(parser: argparse.ArgumentParser, kind: str) -> None:
    """PATH, --format and the options of the stream sources (topics, driver layout, pairing)."""
    from caal.io.radar_layouts import PRESETS
    from caal.sources import SOURCES, source_names

    names = source_names()
    formats = "; ".join(f"{name}: {cls.summary}" for name, cls in SOURCES.items())
    parser.add_argument("source", metavar="PATH", help="a session/recording folder, a data set folder, or a ROS bag")
    parser.add_argument("--format", choices=names, help=f"what PATH is (default: detected from its layout) - {formats}")
    group = parser.add_argument_group("recordings and ROS bags")
    group.add_argument("--image-topic", metavar="TOPIC", help="image topic (Image or CompressedImage); aimotive: the camera's name")
    if kind == "calibration":
        group.add_argument("--radar-topic", metavar="TOPIC", action="append",
                           help="radar topic (PointCloud2 or radar_msgs/RadarScan); repeat it for a rig with several radars")
        group.add_argument("--radar-dir", metavar="NAME", action="append",
                           help="the radar's sub-folder of a session or recording (default radar); repeat it for a rig with several radars")
    elif kind != "segment":
        group.add_argument("--radar-topic", metavar="TOPIC", help="radar topic (PointCloud2 or radar_msgs/RadarScan); aimotive: the radar's name")
    if kind != "segment":
        group.add_argument("--radar-preset", choices=list(PRESETS), help="radar driver layout (default: detected from the field names)")
        group.add_argument("--radar-fields", metavar="MAP", help="generic layout, e.g. x=x,y=y,z=z,velocity=doppler,rcs=rcs (see docs/sources.md)")
        group.add_argument("--max-dt-ms", type=float, metavar="MS", help="largest radar-image stamp difference of a pair (default 50)")
    group.add_argument("--msg", action="append", default=[], metavar="PATH", help="<pkg>/msg/<Name>.msg file or folder for types a bag does not define")
    group.add_argument("--stamps", metavar="MODE", help="bags: frame ids from the header stamps or the bag's log time: header|log|auto, "
                       "or per kind e.g. radar=log,image=header (default auto: header stamps unless they are 0, repeat, run backwards "
                       "or sit over 0.2 s from the log time)")
    if kind == "calibration":
        group.add_argument("--poses", metavar="CSV", help="poses.csv (pose_id,start_ns,end_ns) instead of finding the still windows (any source)")
    if kind != "segment":
        group.add_argument("--camera-info-topic", metavar="TOPIC", help="CameraInfo topic (default: the bag's only one)")
        group.add_argument("--camera", metavar="YAML", help="camera_info YAML with the intrinsics (instead of camera.yaml / a CameraInfo topic)")


def _open_source(args, calibration=None, target=None):
    from caal.io.camera_info import read_camera_info
    from caal.sources import open_source
    from caal.sources.base import DEFAULT_MAX_DT_NS, SourceOptions

    max_dt_ms = getattr(args, "max_dt_ms", None)
    if max_dt_ms is not None and not 0 < max_dt_ms <= 10_000:
        raise CaalError(f"--max-dt-ms must be from 0 to 10000 ms (a pair's stamps farther apart are not one moment), got {max_dt_ms}")
    radar_topic = getattr(args, "radar_topic", None)
    radar_dirs = getattr(args, "radar_dir", None) or ["radar"]
    options = SourceOptions(
        image_topic=args.image_topic,
        radar_topic=radar_topic[0] if isinstance(radar_topic, list) else radar_topic,
        radar_dir=radar_dirs[0],
        camera_info_topic=getattr(args, "camera_info_topic", None),
        camera=read_camera_info(args.camera) if getattr(args, "camera", None) else None,
        target=target,
        calibration=calibration,
        radar_preset=getattr(args, "radar_preset", None),
        radar_fields=getattr(args, "radar_fields", None),
        max_dt_ns=DEFAULT_MAX_DT_NS if max_dt_ms is None else int(round(max_dt_ms * 1e6)),
        labels_dir=getattr(args, "boxes", None),
        msg_paths=[Path(p) for p in args.msg],
        poses=Path(args.poses) if getattr(args, "poses", None) else None,
        stamps=_stamps_arg(args),
    )
    source = open_source(args.source, args.format, options)
    _warn_unused_stream_options(args, source.name)
    return source


def _stamps_arg(args) -> str | None:
    """``--stamps`` checked before any reading (a typo is one line, not a late failure)."""
    from caal.sources.stamps import parse_stamps

    text = getattr(args, "stamps", None)
    parse_stamps(text)
    return text


#: the stream options each source reads; any other source ignores them (and says so)
_STREAM_OPTIONS = ("image_topic", "radar_topic", "radar_preset", "radar_fields", "camera_info_topic", "msg", "stamps")
_SOURCE_OPTIONS = {"bag": _STREAM_OPTIONS, "aimotive": ("image_topic", "radar_topic")}


def _warn_unused_stream_options(args, source_name: str) -> None:
    used = _SOURCE_OPTIONS.get(source_name, ())
    ignored = [f"--{name.replace('_', '-')}" for name in _STREAM_OPTIONS if name not in used and getattr(args, name, None)]
    if ignored:
        print(f"caal: warning: {', '.join(ignored)} {'is' if len(ignored) == 1 else 'are'} for bags; {args.source} is read as {source_name} "
              f"and does not use {'it' if len(ignored) == 1 else 'them'} (ignored)", file=sys.stderr)


def _print_notes(source) -> None:
    """What the source said of how it was read (stamps used), each line once."""
    printed = getattr(source, "_notes_printed", 0)
    for line in list(dict.fromkeys(source.notes))[printed:]:
        print(f"caal: note: {line}", file=sys.stderr)
    source._notes_printed = len(dict.fromkeys(source.notes))


def _print_skipped(source) -> None:
    """The source's notes, then the messages it skipped, each reason once (with how many messages it cost)."""
    import re

    _print_notes(source)
    lines = list(dict.fromkeys(source.skipped))  # a problem met by several passes is one problem
    groups: dict[str, list[str]] = {}
    for line in lines:
        groups.setdefault(re.sub(r"(stamp|log time) \d+", r"\1 <t>", line), []).append(line)
    for reason, members in groups.items():
        if len(members) == 1:
            print(f"  skipped message {members[0]}", file=sys.stderr)
        else:
            print(f"  skipped {len(members)} messages {reason}", file=sys.stderr)
    if lines:
        print(f"caal: warning: {len(lines)} messages could not be read and were skipped", file=sys.stderr)


def _print_calibration(result, written, camera_frame: str = "camera_optical_frame", radar_frame: str = "radar") -> None:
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


def cmd_calibrate(args) -> int:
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
        source = _open_source(args, target=read_target(args.target) if args.target else None)
        try:
            result = calibrate(source, config, progress=not args.quiet)
        finally:
            _print_skipped(source)
        frames = _sensor_frames(args, source)
        result.extra.update({"camera_frame": frames["camera"], "radar_frame": frames["radar"]})
        written = write_calibration_outputs(result, args.out)
    _print_calibration(result, written, frames["camera"], frames["radar"])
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
        first = _open_source(args, target=read_target(args.target) if args.target else None)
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
        _print_calibration(result, [p for p in written if p.parent.name == radar_folder_name(name)], result.extra["camera_frame"],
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


def _session_spec(args):
    from caal.io.target import TargetSpec
    from caal.sim.calibration_session import SessionSpec

    if args.poses < 1:
        raise CaalError("--poses must be at least 1")
    spec = SessionSpec(num_poses=args.poses, images_per_pose=getattr(args, "images_per_pose", 2), radar_frames_per_pose=getattr(args, "radar_frames_per_pose", 3))
    spec.target = TargetSpec(reflector_offset_m=args.reflector_offset_m)
    spec.max_tilt_deg = args.max_tilt_deg
    return spec


def cmd_simulate(args) -> int:
    if args.out is None and args.bag is None:
        raise CaalError("give --out FOLDER, --bag PATH, or both")
    if args.out and args.bag and (Path(args.out).resolve() == Path(args.bag).resolve() or Path(args.out).resolve() in Path(args.bag).resolve().parents):
        raise CaalError("--bag must not lie inside --out: the folder is assembled elsewhere and renamed into place", args.bag)
    if args.bag:
        check_new_bag(args.bag)
    with new_folder(args.out, kind="simulation", force=args.force) if args.out else contextlib.nullcontext():
        return _simulate(args)


def check_new_bag(bag: str | Path, flag: str = "--bag") -> None:
    """A bag is only ever written new: refuse one that exists (a file or a ROS 2 folder) or cannot be written."""
    from caal.io.outputs import check_output_path, probe_writable

    bag = Path(bag)
    if bag.exists() or bag.is_symlink():
        raise CaalError(f"{flag} exists: caal never writes over a bag, even with --force; choose another path", bag)
    check_output_path(bag, (), flag, folder=False)
    probe_writable(next(p for p in bag.parents if p.exists()))


def _simulate(args) -> int:
    start = time.perf_counter()
    if args.what == "drive":
        from caal.sim.bags import simulate_drive_bag
        from caal.sim.drive import DriveSpec

        if args.bag is None or args.out is None:
            raise CaalError("simulate drive needs --bag PATH and --out FOLDER (the masks, the truth over time and the calibration)")
        if args.no_odometry and args.ego_topics != "odom":
            raise CaalError("--no-odometry leaves every ego-motion topic out: give it or --ego-topics, not both")
        written = simulate_drive_bag(args.bag, args.out, args.seed, DriveSpec(duration_s=args.seconds), args.radar_preset, progress=not args.quiet,
                                     odometry=not args.no_odometry, ego_topics=args.ego_topics)
        print(f"wrote {', '.join(map(str, written))} ({args.seconds:g} s drive at 13 Hz, seed {args.seed}) in {time.perf_counter() - start:.1f} s; "
              f"per-point track ids in {Path(args.out) / 'truth'}, the ego's motion in {Path(args.out) / 'truth' / 'ego.csv'}")
        return 0
    if args.what == "labeling":
        from caal.sim.labeling_scene import LabelingSceneSpec, simulate_labeling_dataset

        if args.frames < 1:
            raise CaalError("--frames must be at least 1")
        spec = LabelingSceneSpec(num_frames=args.frames)
        if args.bag:
            from caal.sim.bags import simulate_labeling_bag

            written = simulate_labeling_bag(args.bag, args.out, args.seed, spec, args.radar_preset, progress=not args.quiet)
            print(f"wrote {', '.join(map(str, written))} ({args.frames} frames, seed {args.seed}) in {time.perf_counter() - start:.1f} s")
            return 0
        simulate_labeling_dataset(args.out, args.seed, spec, progress=not args.quiet)
        print(f"wrote {args.out} ({args.frames} frames, seed {args.seed}) in {time.perf_counter() - start:.1f} s: "
              f"View-of-Delft layout + masks/ + per-point truth/")
        return 0
    if getattr(args, "time_offset_ms", 0.0) and not args.bag:
        raise CaalError("--time-offset-ms needs --bag: a session folder (poses.csv) has no moving target to estimate it from")
    if args.bag:
        from caal.sim.bags import RecordingSpec, simulate_calibration_bag

        if not (args.hold_s > 0 and args.move_s > 0):
            raise CaalError(f"--hold-s and --move-s must be positive, got {args.hold_s} and {args.move_s}")
        if not abs(args.time_offset_ms) < 1000:
            raise CaalError(f"--time-offset-ms must be within +-1000 ms, got {args.time_offset_ms}")
        spec = RecordingSpec(session=_session_spec(args), hold_s=args.hold_s, move_s=args.move_s, time_offset_s=args.time_offset_ms / 1000.0)
        written = simulate_calibration_bag(args.bag, args.out, args.seed, spec, args.radar_preset, progress=not args.quiet)
        print(f"wrote {', '.join(map(str, written))} ({args.poses} poses, continuous recording, seed {args.seed}) in {time.perf_counter() - start:.1f} s")
        return 0
    from caal.sim.calibration_session import simulate_calibration_session

    simulate_calibration_session(args.out, args.seed, _session_spec(args), progress=not args.quiet)
    print(f"wrote {args.out} ({args.poses} poses, seed {args.seed}) in {time.perf_counter() - start:.1f} s; truth in {Path(args.out) / 'truth.yaml'}")
    return 0


def cmd_demo(args) -> int:
    """Simulate a continuous recording as a bag, calibrate from it, label a simulated drive bag with the result."""
    if args.poses < 4:
        raise CaalError("--poses must be at least 4")
    # a previous demo (--force) is set aside and comes back if this one fails; the new folder is locked while it is written
    with new_folder(args.out, (), "OUT", kind="demo", force=args.force) as out, output_folder(out, (), "OUT", kind="demo") as out:
        return _demo(out, args)


def _demo(out: Path, args) -> int:
    from caal.calibration.outputs import write_calibration_outputs
    from caal.calibration.pipeline import calibrate_session
    from caal.geometry import rotation_angle_deg
    from caal.sim.bags import simulate_calibration_bag, truth_paths
    from caal.sim.recording import RecordingSpec

    bag, result_dir = out / "recording.mcap", out / "calibration"
    spec = RecordingSpec(_session_spec(args), hold_s=args.hold_s, move_s=args.move_s)
    print(f"[1/4] simulating a continuous recording (seed {args.seed}): {args.poses} poses, the target held {args.hold_s} s at each "
          f"and carried between them; 30 Hz camera, 15 Hz radar -> {bag} (ROS 2 mcap)")
    simulate_calibration_bag(bag, None, args.seed, spec, "ars548", progress=not args.quiet, jpeg_quality=80)
    print(f"[2/4] calibrating from the bag (no poses.csv: the still windows are found from the images) -> {result_dir}")
    result = calibrate_session(bag, progress=not args.quiet)
    written = write_calibration_outputs(result, result_dir)
    _print_calibration(result, written)
    T_true = np.array(__import__("yaml").safe_load(truth_paths(bag)[0].read_text())["T_cam_radar"])
    rotation_error = rotation_angle_deg(T_true[:3, :3], result.T_cam_radar[:3, :3])
    translation_error = float(np.linalg.norm(T_true[:3, 3] - result.T_cam_radar[:3, 3]))
    print("[3/4] calibration against the simulator's truth:")
    print(f"  rotation error    {rotation_error:.3f} deg")
    print(f"  translation error {translation_error * 100:.2f} cm")
    _demo_labeling(out, args, T_true, result.T_cam_radar)
    return 0


def _demo_labeling(out: Path, args, T_true, T_estimated) -> None:
    """Label a simulated drive (a ROS 1 bag) with the extrinsic error the calibration just made."""
    from caal.geometry import invert_transform
    from caal.io.atomic import write_bytes_atomic
    from caal.io.extrinsics import read_rig_calibration
    from caal.io.labels import read_label_file
    from caal.io.masks import read_frame_masks
    from caal.labeling.batch import ablate, label_dataset
    from caal.labeling.classes import ClassMap
    from caal.labeling.methods import LABELING_METHODS
    from caal.sim.bags import IMAGE_TOPIC, RADAR_TOPIC, simulate_labeling_bag
    from caal.sim.labeling_scene import LabelingSceneSpec
    from caal.sources import open_source
    from caal.sources.base import SourceOptions
    from caal.viz import labeling_report_png

    drive, sim, labels_dir = out / "drive.bag", out / "drive", out / "labels"
    spec = LabelingSceneSpec(num_frames=args.frames, calibration_error=T_estimated @ invert_transform(T_true))
    print(f"[4/4] labeling a simulated {args.frames}-frame drive ({drive}, ROS 1) with that extrinsic error -> {labels_dir}")
    simulate_labeling_bag(drive, sim, args.seed, spec, "ars548", progress=not args.quiet)
    method = LABELING_METHODS.get(DEFAULT_LABELING_METHOD)()
    config = method.config()
    options = SourceOptions(image_topic=IMAGE_TOPIC, radar_topic=RADAR_TOPIC, calibration=read_rig_calibration(sim / "calibration"))
    source = open_source(drive, None, options)
    print(f"  {source.pairing().summary()}")
    report = label_dataset(source, sim / "masks", labels_dir, config, 1, not args.quiet, method.name)
    paper, _ = ablate(source, sim / "masks", sim / "truth", None, ["A0", "full"], progress=False)
    robust, _ = ablate(source, sim / "masks", sim / "truth", None, [method.default_preset], progress=False, method=method.name)
    for title, s in (("paper, projection (A0)", paper["A0"]), ("paper, 4D-CAAL full", paper["full"]), (f"{method.name} (written)", robust[method.default_preset])):
        print(f"  {title:24s} " + "  ".join(f"{name} {percent(s, name, 1)} %" for name in ("PA", "mIoU", "precision", "recall")))
    frame_id = report.done[0]
    _, frame = next(iter(source.read_frames([frame_id])))
    masks = read_frame_masks(sim / "masks", frame.image_id)
    _, truth = read_label_file(sim / "truth" / f"{frame_id}.label", frame.num_points)
    picture = labeling_report_png(frame, masks, method.label(frame, masks, config, ClassMap()), truth.astype(int))
    write_bytes_atomic(labels_dir / "report.png", picture)
    print(f"wrote {len(report.done)} .label and .conf files, classes.json, {labels_dir / 'report.md'} and {labels_dir / 'report.png'} (one frame against the truth)")
    # the drive has its own rig: checking it against the calibration rig's extrinsic would "find" a drift
    print(f"next: caal check {drive} --masks {sim / 'masks'} --calibration {sim / 'calibration'}   (does the drive's extrinsic still fit?)")


def _require_rerun() -> None:
    try:
        import rerun  # noqa: F401
    except ImportError as exc:
        raise CaalError("a Rerun recording needs the optional extra: pip install 'caal[view]' (or use --html FOLDER, no extra)") from exc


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
    session = collect_session(_open_source(args), CalibrationConfig(), {stage: 0.0 for stage in TIMING_STAGES}, progress=False)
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


def cmd_view(args) -> int:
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
        source = _labeling_source(args)
        frame_ids = pick_frames(source.frame_ids(), args.frames)
        done, failed = write_recording(review_frames(source, labels, masks, frame_ids), out, class_map.names_by_id())
        where = out
        if not done:
            out.unlink(missing_ok=True)
    else:
        with output_folder(args.html, inputs, "--html", kind="review page", force=args.force):
            source = _labeling_source(args)
            frame_ids = pick_frames(source.frame_ids(), args.frames or 24)
            done, failed = write_html(review_frames(source, labels, masks, frame_ids), Path(args.html), f"{labels} on {args.source}")
            where = Path(args.html) / "index.html"
            if not done:  # inside the folder's block: a folder this run made is removed again
                _print_failed_frames(BatchReport(failed=failed))
                raise CaalError(f"no frame could be shown ({len(failed)} skipped, reasons above)", args.html)
    _print_skipped(source)
    _print_failed_frames(BatchReport(failed=failed))
    if not done:
        raise CaalError(f"no frame could be shown ({len(failed)} skipped, reasons above)", where)
    print(f"wrote {where}: {done} frames{f', {len(failed)} skipped' if failed else ''}")
    if args.out is not None:
        print(f"open it with: rerun {where}")
    return 2 if failed or source.skipped else 0


def cmd_intrinsics(args) -> int:
    from caal.calibration.windows import spread
    from caal.intrinsics import MIN_VIEWS, calibrate_camera, coverage_png, coverage_text, detect_views, image_files
    from caal.io.atomic import write_files_atomic
    from caal.io.camera_info import camera_info_text
    from caal.io.outputs import header_line, tag_png
    from caal.io.target import TargetSpec, read_target
    from caal.model import CameraImage
    from caal.progress import progress as progress_bar

    source = Path(args.source)
    out = check_output_file(args.out, [args.source, args.target], suffix=".yaml", kind="camera yaml", force=args.force)
    report = check_output_file(out.with_name(out.stem + "_coverage.png"), [args.source, args.target], "the coverage picture", kind="coverage png", force=args.force)
    target = read_target(args.target) if args.target else TargetSpec()
    if args.max_images < MIN_VIEWS:  # a fit needs this many views
        raise CaalError(f"--max-images must be at least {MIN_VIEWS}, got {args.max_images}")
    if not source.exists():
        raise CaalError("not found", source)
    if source.is_dir() and not (source / "metadata.yaml").exists():
        images = [CameraImage(p.stem, None, path=p) for p in spread(image_files(source), args.max_images)]
        if not images:
            raise CaalError("no .png or .jpg images here (nor in an images/ sub-folder)", source)
    else:
        from caal.sources.base import SourceOptions
        from caal.sources.rosbag import BagSource

        bag = BagSource(source, SourceOptions(image_topic=args.image_topic, msg_paths=list(args.msg)))
        images = list(bag.images(spread(list(bag.image_stamps()), args.max_images)))
        if not images:
            raise CaalError("no readable image on the image topic", source)
    with progress_bar(total=len(images), desc="board search", unit="image", enabled=not args.quiet) as bar:
        views, missing, size = detect_views(images, target, bar.update)
    if not views:
        cols, rows = target.inner_corners
        raise CaalError(f"the board was found in none of the {len(images)} images searched: check the target's inner_corners "
                        f"({cols} x {rows}: inner corners, where four squares meet, not squares) and pattern ({target.pattern})", args.target or source)
    result = calibrate_camera(views, size, args.model, args.camera_name)
    write_files_atomic(out.parent, {out.name: header_line("camera yaml", "caal intrinsics") + camera_info_text(result.camera),
                                    report.name: tag_png(coverage_png(result), "coverage png")}, replace=args.force)
    camera, sigma = result.camera, result.camera.intrinsics_sigma
    print(f"board found in {len(views)} of {len(images)} images")
    unreadable = [why for why in missing if not why.endswith(": no board")]
    no_board = [why for why in missing if why.endswith(": no board")]
    for why in no_board[:10]:
        print(f"  {why}")
    if len(no_board) > 10:
        print(f"  ... and {len(no_board) - 10} more without a board")
    for why in unreadable:
        print(f"  skipped image {why}", file=sys.stderr)
    if unreadable:
        print(f"caal: warning: {len(unreadable)} images could not be read and were skipped (listed above)", file=sys.stderr)
    for where, rms in result.dropped:
        print(f"  dropped {where}: RMS {rms:.2f} px, far above the other views'")
    print(f"{camera.distortion_model}: RMS {result.rms_px:.3f} px over {len(result.views)} views (per view {result.view_rms_px.min():.3f}-{result.view_rms_px.max():.3f} px)")
    for name, value in zip(camera.parameter_names, camera.parameters):
        print(f"  {name:>3} = {value:12.6g}  +- {sigma[name]:.3g}")
    print("coverage of the image by detected corners (# seen, . not):")
    for line in coverage_text(result.coverage):
        print(line)
    extra_terms = [n for n in camera.parameter_names[6:] if sigma[n] > abs(camera.parameters[camera.parameter_names.index(n)])]
    if camera.distortion_model != "plumb_bob" and (result.coverage.mean() < 0.5 or extra_terms):
        print(f"caal: warning: {camera.distortion_model}'s extra terms are poorly fixed by views covering {100 * result.coverage.mean():.0f} % of the image "
              "(they trade against each other); add views near the image's edges and corners, or use --model plumb_bob", file=sys.stderr)
    print(f"wrote {out}")
    print(f"wrote {report}")
    return EXIT_OK


def cmd_target(args) -> int:
    from caal.io.outputs import header_line
    from caal.io.target import PAPER_SIZES_M, TargetSpec, check_charuco, read_target, write_target
    from caal.viz import write_target_pdf

    if args.yaml and Path(args.yaml).resolve() == Path(args.out).resolve():
        raise CaalError("--yaml and --out name the same file", args.yaml)
    check_output_file(args.out, [args.target], suffix=".pdf", kind="target pdf", force=args.force)
    if args.yaml:
        check_output_file(args.yaml, [args.target], flag="--yaml", suffix=".yaml", kind="target yaml", force=args.force)
    if args.target:
        target = read_target(args.target)
    else:
        if min(args.inner_corners) < 2:
            raise CaalError(f"--inner-corners must be at least 2 2, got {' '.join(map(str, args.inner_corners))}")
        cols, rows = args.inner_corners
        page = PAPER_SIZES_M[args.paper]
        square = args.square_size_m if args.square_size_m is not None or args.paper != "A4" else 0.03  # caal's default board
        if square is None:  # the largest whole millimetre that fits the page (5 mm margins, the scale bar below)
            square = np.floor(1000 * min((page[0] - 0.01) / (cols + 1), (page[1] - 0.018) / (rows + 1))) / 1000
        if not square > 0:
            raise CaalError(f"--square-size-m must be positive, got {square}")
        extra = {}
        if args.pattern == "charuco":
            marker = args.marker_size_m if args.marker_size_m is not None else round(0.75 * square, 4)
            if not 0 < marker < square:
                raise CaalError(f"--marker-size-m must be positive and smaller than the square ({square} m), got {marker}")
            check_charuco((cols, rows), square, marker, args.dictionary)
            extra = {"pattern": "charuco", "marker_size_m": marker, "dictionary": args.dictionary}
        target = TargetSpec((cols, rows), float(square), page, 0.0, **extra)
    write_target_pdf(args.out, target, replace=args.force)
    if args.yaml:
        write_target(args.yaml, target, header=header_line("target yaml", "caal target"), replace=args.force)
    kind = f"ChArUco ({target.dictionary}, {target.marker_size_m * 1000:.1f} mm markers)" if target.is_charuco else "checkerboard"
    print(f"wrote {args.out}: {target.board_size_m[0] * 1000:.0f} x {target.board_size_m[1] * 1000:.0f} mm landscape, {kind}, "
          f"{target.inner_corners[0]}x{target.inner_corners[1]} inner corners, {target.square_size_m * 1000:.1f} mm squares. "
          f"Print at 100 % and check the 10 cm scale bar; mount the reflector's apex behind the red cross (the edge ticks mark its lines)."
          + (f" Board description: {args.yaml} (pass it as --target or put it in the session as target.yaml)." if args.yaml else ""))
    return 0


#: reasons for skipped frames listed (each once, with its frames); the rest are counted (a label run lists every frame in report.md)
_FAILED_FRAMES_SHOWN = 20


def _print_failed_frames(report) -> None:
    """Each reason once, with how many frames and which (a reason that names its frame's file counts as one)."""
    groups: dict[str, list[str]] = {}
    for frame_id, reason in sorted(report.failed.items()):
        groups.setdefault(str(reason).replace(str(frame_id), "<frame>"), []).append(str(frame_id))
    for shown, (reason, ids) in enumerate(groups.items()):
        if shown == _FAILED_FRAMES_SHOWN:
            print(f"  ... and {sum(len(i) for i in list(groups.values())[shown:])} more frames skipped for other reasons", file=sys.stderr)
            break
        if len(ids) == 1:
            print(f"  skipped frame {ids[0]}: {reason.replace('<frame>', ids[0])}", file=sys.stderr)
        else:
            print(f"  skipped {len(ids)} frames ({', '.join(ids[:3])}{', ...' if len(ids) > 3 else ''}): {reason}", file=sys.stderr)


def _report_failures(report, what: str) -> int:
    _print_failed_frames(report)
    if report.failed:
        print(f"caal: error: {len(report.failed)} of {len(report.done) + len(report.failed)} frames failed ({what} the rest)", file=sys.stderr)
        return 2
    return 0


def _labeling_source(args):
    from caal.io.extrinsics import read_rig_calibration

    source = _open_source(args, calibration=read_rig_calibration(args.calibration) if args.calibration else None)
    pairing = source.pairing()
    _print_notes(source)
    if pairing is not None:
        print(pairing.summary())
    layout = source.radar_layout() if hasattr(source, "radar_layout") else None
    if layout is not None and layout.note:
        print(f"caal: warning: radar layout {layout.name}: {layout.note}", file=sys.stderr)
    return source


def _warn_fit(source, masks: str, calibration: str | None) -> None:
    """A warning when the calibration puts almost no radar point into the images that have masks (a few frames)."""
    from caal.labeling.fit_check import fit_warning, points_in_image

    if not Path(masks).is_dir():
        return  # the batch says so, frame by frame
    message = fit_warning(points_in_image(source, masks, source.frame_ids()), calibration or "the data set's calibration")
    if message:
        print(f"caal: warning: {message}", file=sys.stderr)


def _absolute_paths_for_ray(args, names: tuple[str, ...]) -> None:
    """With ``--executor ray`` every path is made absolute: tasks on other nodes start in other folders.
    ``--ray-address`` without it is refused (it would be ignored)."""
    if getattr(args, "ray_address", None) and getattr(args, "executor", "local") != "ray":
        raise CaalError("--ray-address is for --executor ray; add --executor ray (or drop --ray-address to run locally)")
    if getattr(args, "executor", "local") == "ray":
        for name in names:
            if getattr(args, name, None):
                setattr(args, name, str(Path(getattr(args, name)).absolute()))


def cmd_label(args) -> int:
    from caal.labeling.batch import label_dataset
    from caal.labeling.classes import ClassMap, read_class_map
    from caal.labeling.methods import LABELING_METHODS

    _absolute_paths_for_ray(args, ("source", "masks", "out", "calibration", "classes", "boxes", "camera", "config"))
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
                                  *_stream_settings(args), *([{"temporal": "default"}] if args.temporal else []),
                                  *([{"fit_boxes": boxes}] if boxes is not None else []))
    with output_folder(args.out, inputs, kind="labels", force=args.force, resume=True, run=run, made_from=made_from):
        source = _labeling_source(args)
        over_time = "--temporal" if args.temporal else "--tracks" if args.tracks else "--accumulate" if args.accumulate else None
        if over_time and source.name not in ("bag", "recording"):
            raise CaalError(f"{over_time} needs a recording or a bag (scans with time stamps); this is a {source.name} data set", args.source)
        _warn_fit(source, args.masks, args.calibration)
        # with --temporal the per-frame labels are the refinement's input: they keep a folder (and a resumable run) of their own
        frames_out = Path(args.out) / "per_frame" if args.temporal else Path(args.out)
        start = time.perf_counter()
        try:
            report = label_dataset(source, args.masks, frames_out, config, args.workers, not args.quiet, method.name, class_map, args.force,
                                   args.preset or method.default_preset, args.executor, args.ray_address, write_report=not args.temporal,
                                   boxes=None if over_time else boxes)  # over time the boxes are fitted along the tracks
        finally:
            _print_skipped(source)
        if report.failed and not report.done and not report.resumed:
            _print_failed_frames(report)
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
    code = _report_failures(report, "labeled")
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


#: ``caal label``'s method when none is named
DEFAULT_LABELING_METHOD = "robust"


def run_identity(args, names: tuple[str, ...], method: str | None, *settings) -> tuple[str, str]:
    """A fingerprint of what a resumable batch is made from (its inputs' resolved paths, method and settings) and
    those inputs in words: a rerun into the same folder resumes only the same run."""
    from caal.io.manifest import fingerprint, settings_fingerprint

    paths = {name: str(Path(getattr(args, name)).resolve()) for name in names if getattr(args, name, None)}
    words = ", ".join(f"{'PATH' if name == 'source' else '--' + name} {paths[name]}" for name in paths)
    if method is not None:
        words += f", method {method}" + (f" preset {args.preset}" if getattr(args, "preset", None) else "")
    return fingerprint(sorted(paths.items()), settings_fingerprint(method, *settings)), words


def _stream_settings(args) -> list[dict]:
    """The stream options that decide a bag's frames and ids (topics, layout, stamps, pairing), as a run setting;
    none given: nothing (runs made before these options existed still resume)."""
    from caal.sources.stamps import parse_stamps

    names = ("image_topic", "radar_topic", "radar_preset", "radar_fields", "max_dt_ms")
    given = {name: getattr(args, name) for name in names if getattr(args, name, None) is not None}
    stamps = parse_stamps(getattr(args, "stamps", None))  # "auto", "auto,auto" and none are one setting
    if set(stamps.values()) != {"auto"}:
        given["stamps"] = stamps
    return [given] if given else []


def _labeling_method_for(method: str | None, preset: str | None) -> str:
    """The named method; otherwise the default, or the method a named preset belongs to (``--preset A0``: paper)."""
    from caal.labeling.methods import LABELING_METHODS

    if method is not None:
        return method
    if preset is None or preset in LABELING_METHODS.get(DEFAULT_LABELING_METHOD).presets:
        return DEFAULT_LABELING_METHOD
    return next((name for name in LABELING_METHODS.choices() if preset in LABELING_METHODS.get(name).presets), DEFAULT_LABELING_METHOD)


#: what a score reads as when there was nothing to compute it over (a NaN is never printed as a figure)
_NOTHING = {"PA": "no point to score", "mIoU": "no instance to score", "precision": "no labeled object", "recall": "no true object"}


def percent(scores: dict, name: str, digits: int = 2, delta_from: dict | None = None) -> str:
    """``scores[name]`` as a percentage (with its change from ``delta_from``), or why there is none."""
    value = scores.get(name, float("nan"))
    if not np.isfinite(value):
        return _NOTHING.get(name, "none")
    text = f"{100 * value:.{digits}f}"
    if delta_from is not None and np.isfinite(delta_from.get(name, float("nan"))):
        text += f" ({100 * (value - delta_from[name]):+.{digits}f})"
    return text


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


def cmd_evaluate(args) -> int:
    from caal.labeling.batch import evaluate_labels

    if args.reliability:
        check_output_file(args.reliability, [args.source, args.pred, args.truth, args.masks], "--reliability", suffix=".png",
                          kind="reliability png", force=args.force)
    source = _labeling_source(args)
    try:
        scores, report = evaluate_labels(args.pred, source, args.truth, args.box_margin_m, args.masks)
    finally:
        _print_skipped(source)
    if not report.done:
        _print_failed_frames(report)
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
    return _report_failures(report, "evaluated")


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


def _labeling_presets() -> list[str]:
    from caal.labeling.methods import LABELING_METHODS

    return list(dict.fromkeys(name for method in LABELING_METHODS.choices() for name in LABELING_METHODS.get(method).presets))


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


def cmd_ablate(args) -> int:
    from caal.labeling.batch import ablate
    from caal.labeling.methods import LABELING_METHODS

    method = LABELING_METHODS.get(args.method)()
    base = method.config(None, args.config, args.set)
    inputs = [args.source, args.masks, args.truth, args.calibration, args.boxes, args.camera, args.config, *args.msg]
    run, made_from = run_identity(args, ("source", "masks", "truth", "calibration", "boxes", "camera"), method.name, base, args.box_margin_m,
                                  *_stream_settings(args))
    with output_folder(args.out, inputs, kind="ablation", force=args.force, resume=True, run=run, made_from=made_from) if args.out else contextlib.nullcontext():
        source = _labeling_source(args)
        try:
            results, report = ablate(source, args.masks, args.truth, base, None, args.box_margin_m, args.workers, not args.quiet, method.name,
                                     args.out, args.force)
        finally:
            _print_skipped(source)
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
    return _report_failures(report, "scored")


def cmd_check(args) -> int:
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
        source = _labeling_source(args)
        _warn_fit(source, args.masks, args.calibration)
        try:
            result, rig, skipped = check_source(source, Path(args.masks), config, progress=not args.quiet)
        finally:
            _print_skipped(source)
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
        source = _open_source(args, target=read_target(args.target) if args.target else None)
        try:
            verdict, result = check_with_target(source, given.T_cam_radar, given.covariance, load_calibration_config(None, []), config,
                                                progress=not args.quiet, intrinsics_given=stored.get("intrinsics"))
        finally:
            _print_skipped(source)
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


def cmd_segment(args) -> int:
    from caal.io.manifest import file_signature
    from caal.model import IMAGE_SUFFIXES
    from caal.segmentation.mask2former import folder_images, segment_images

    _absolute_paths_for_ray(args, ("source", "model", "out"))
    start = time.perf_counter()
    path, source = Path(args.source), None
    common = []
    if args.format is None and path.is_dir() and any(p.suffix.lower() in IMAGE_SUFFIXES for p in path.iterdir()):
        images = folder_images(path)  # a plain folder of images, masks named by file stem
        total = len(images)
    else:
        source = _open_source(args)
        images, total = source.mask_images(), None
        common = [file_signature(source.path)] if source.name == "bag" else []
    run, made_from = run_identity(args, ("source", "model"), None, args.threshold, *_stream_settings(args))
    with output_folder(args.out, [args.source, args.model, *args.msg], kind="masks", force=args.force, resume=True, run=run, made_from=made_from):
        try:
            report = segment_images(images, args.model, args.out, args.threshold, args.device, not args.quiet, total, common, args.force,
                                    args.batch_size, args.decode_threads, {"on": True, "off": False}.get(args.half), args.executor,
                                    args.ray_address, args.workers)
        finally:
            if source is not None:
                _print_skipped(source)
    if report.resumed:
        print(f"resumed: {report.resumed} of {report.total} images already done (--force recomputes them)")
    elapsed = time.perf_counter() - start
    print(f"segmented {len(report.done)} images in {elapsed:.1f} s ({len(report.done) / max(elapsed, 1e-9):.2f} images/s, start-up included) -> {args.out}")
    code = _report_failures(report, "segmented")
    return 2 if source is not None and source.skipped else code


def _add_labeling_options(parser: argparse.ArgumentParser, masks: bool = True, method_default: str | None = "paper", method: bool = True) -> None:
    from caal.labeling.methods import LABELING_METHODS

    _add_source_options(parser, "labeling")
    if masks:
        parser.add_argument("--masks", required=True, help="folder of <image_id>.json instance masks (COCO RLE) or .png + .json")
    parser.add_argument("--calibration", metavar="CALIB", help="rig calibration folder (extrinsics.yaml [+ camera.yaml]) written by caal calibrate; "
                        "required for recordings and bags, replaces a data set's own calibration")
    parser.add_argument("--boxes", help="folder of KITTI label_2 boxes when it is not beside the dataset (View-of-Delft)")
    if method:
        default_text = f"default {method_default}" if method_default else f"default {DEFAULT_LABELING_METHOD}, or paper for its --preset A0-A5/full"
        parser.add_argument("--method", default=method_default, choices=LABELING_METHODS.choices(), help=f"labeling method ({default_text})")


def _add_executor_options(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("beyond one machine (optional extra: pip install 'caal[ray]')")
    group.add_argument("--executor", choices=["local", "ray"], default="local",
                       help="local: processes on this machine (default); ray: Ray tasks (inputs and --out on storage every node sees)")
    group.add_argument("--ray-address", metavar="ADDRESS", help="a running Ray cluster (auto, or ray://HOST:10001); default: a local Ray of --workers CPUs")


def _add_sim_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--poses", type=int, default=24, help="target poses (default 24, as the paper)")
    parser.add_argument("--images-per-pose", type=count_arg, default=2)
    parser.add_argument("--radar-frames-per-pose", type=count_arg, default=3)
    parser.add_argument("--reflector-offset-m", type=ranged(0, 0.5, " m"), default=0.0, help="apex distance behind the board (default 0)")
    parser.add_argument("--max-tilt-deg", type=ranged(0, 80, " deg"), default=25.0, help="largest board tilt about each axis")


def build_parser() -> argparse.ArgumentParser:
    from caal.calibration.methods import CALIBRATION_METHODS
    from caal.io.radar_layouts import PRESETS as RADAR_PRESETS

    parser = _Parser(prog="caal", description="4D radar-camera calibration and radar auto-labeling (4D-CAAL)")
    parser.add_argument("--version", action="version", version=f"caal {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser("demo", help="simulate a recording as a bag, calibrate from it, compare with the truth, label a simulated drive bag")
    p.add_argument("out", nargs="?", default="caal_demo", help="output folder (default ./caal_demo)")
    p.add_argument("--seed", type=seed_arg, default=0)
    p.add_argument("--poses", type=int, default=24, help="target poses (default 24, as the paper)")
    p.add_argument("--hold-s", type=ranged(0.05, 60, " s"), default=0.5, help="how long the target is held still at each pose (default 0.5 s)")
    p.add_argument("--move-s", type=ranged(0.05, 60, " s"), default=0.4, help="how long carrying it to the next pose takes (default 0.4 s)")
    p.add_argument("--reflector-offset-m", type=ranged(0, 0.5, " m"), default=0.0, help="apex distance behind the board (default 0)")
    p.add_argument("--max-tilt-deg", type=ranged(0, 80, " deg"), default=25.0, help="largest board tilt about each axis")
    p.add_argument("--frames", type=count_arg, default=40, help="drive frames to label (default 40)")
    p.add_argument("--force", action="store_true", help="replace a previous caal demo's output in OUT (nothing else is ever replaced)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("calibrate", help="estimate T_cam_radar from a session folder, a recording or a bag")
    _add_source_options(p, "calibration")
    p.add_argument("--target", help="target.yaml (default: the session's, else caal's board: 7x4 inner corners, 30 mm squares)")
    p.add_argument("--out", required=True, help="output folder for extrinsics.yaml, camera.yaml, calib_kitti.txt, report.png")
    p.add_argument(
        "--method", choices=CALIBRATION_METHODS.choices(),
        help="; ".join(f"{name}{' (default)' if name == 'ml' else ''}: {cls.summary}" for name, cls in CALIBRATION_METHODS.items()),
    )
    _add_config_options(p, "camera, radar, pairing, windows, solver, noise, robust")
    p.add_argument("--accept-poor", action="store_true", help="exit 0 even when the result looks implausible (it is still marked quality: poor)")
    p.add_argument("--camera-frame", help="ROS frame of the camera (OpenCV axes) in extrinsics.yaml and the printed static_transform_publisher line "
                   "(default: the image messages' frame_id, else camera_optical_frame)")
    p.add_argument("--radar-frame", help="ROS frame of the radar there (default: the radar messages' frame_id, else radar)")
    p.add_argument("--force", action="store_true", help="replace a previous caal calibrate output in --out (nothing else is ever replaced)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=cmd_calibrate)

    p = sub.add_parser("simulate", help="write a simulated session, recording, drive or bag with ground truth")
    kinds = p.add_subparsers(dest="what", required=True, parser_class=_Parser)
    for what, help_text in (("calibration", "a calibration session (--out) or a continuous recording as a bag (--bag)"),
                            ("labeling", "a labeling data set in the View-of-Delft layout (--out) or a drive as a bag (--bag --out)"),
                            ("drive", "a drive with time as a bag (--bag --out): ego motion, objects on tracks, per-frame masks, truth over time")):
        k = kinds.add_parser(what, help=help_text, description=help_text)
        k.add_argument("--out", help="folder to create (must not exist or be empty); with --bag: the same frames as a folder"
                       + (" and the masks, truth and calibration" if what == "labeling" else ""))
        k.add_argument("--bag", help="write a ROS bag: PATH.bag (ROS 1), PATH.db3 or PATH.mcap (ROS 2, one file), or a ROS 2 folder")
        k.add_argument("--radar-preset", default="ars548", choices=list(RADAR_PRESETS), help="radar driver layout written into the bag (default ars548)")
        k.add_argument("--seed", type=seed_arg, default=0)
        if what == "calibration":
            _add_sim_options(k)
            k.add_argument("--hold-s", type=ranged(0.05, 60, " s"), default=1.0, help="--bag: how long the target is held still at each pose (default 1 s)")
            k.add_argument("--move-s", type=ranged(0.05, 60, " s"), default=0.6, help="--bag: how long carrying it to the next pose takes (default 0.6 s)")
            k.add_argument("--time-offset-ms", type=float, default=0.0,
                           help="--bag: the radar clock's offset, t_camera = t_radar_stamp + offset (default 0; calibrate estimates it)")
        elif what == "labeling":
            k.add_argument("--frames", type=int, default=200, help="frames to simulate (default 200)")
        else:
            k.add_argument("--seconds", type=ranged(0.2, 600, " s"), default=10.0, help="length of the drive (default 10 s, scans at 13 Hz)")
            k.add_argument("--no-odometry", action="store_true", help="leave the ego's motion (odometry, /tf, IMU) and /tf_static out of the bag")
            k.add_argument("--ego-topics", choices=("odom", "tf", "imu"), default="odom",
                           help="how the bag carries the ego's motion: odom (nav_msgs/Odometry on /odom, 50 Hz; the default), tf (base_link in "
                                "odom on /tf, 50 Hz), imu (sensor_msgs/Imu on /imu, 100 Hz, a noisy gyro with a bias: the turn only); with /tf_static")
        k.add_argument("--force", action="store_true", help="replace a previous caal simulate output in --out (a bag is never replaced)")
        k.add_argument("--quiet", action="store_true", help="no progress bars")
        k.set_defaults(func=cmd_simulate)

    p = sub.add_parser("label", help="label every radar scan of a recording, bag or data set from camera instance masks")
    _add_labeling_options(p, method_default=None)
    p.add_argument("--out", required=True, help="output folder for <frame_id>.label, .conf (robust), .json and classes.json")
    p.add_argument("--preset", choices=_labeling_presets(), help="a preset of the method: the paper's Table IV rows A0-A5, full (its default); robust: default and its ablation rows")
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
    _add_executor_options(p)
    _add_config_options(p, "filter, completion, robust", "robust.elevation_sigma_deg=1.0")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=cmd_label)

    p = sub.add_parser("check", help="check a calibration on drive data (with --masks) or on a target recording: flag a drift, estimate its correction",
                       description="Drive data (--masks): radar points of moving objects should fall inside the camera's instance masks; a "
                                   "drifted extrinsic moves them out (rotation only). A target recording (no --masks): it is calibrated and "
                                   "the stored extrinsic tested against the result in rotation and translation. Exit code 0: no drift; "
                                   "3: drift flagged (the correction is printed, and written with --out).")
    _add_source_options(p, "labeling")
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
    p.set_defaults(func=cmd_check)

    p = sub.add_parser("evaluate", help="panoptic quality (PQ, SQ, RQ), IoU over all true instances, and the point figures of written labels")
    _add_labeling_options(p, masks=False, method=False)
    p.add_argument("--pred", required=True, help="folder of .label files written by caal label")
    p.add_argument("--masks", help="masks folder: gives the image size for frames without an image")
    p.add_argument("--truth", help="folder of per-point truth .label files (simulated data); default: the dataset's 3D boxes")
    p.add_argument("--box-margin-m", type=ranged(0, 5, " m"), default=0.25, help="box truth: grow boxes by this margin (default 0.25 m)")
    p.add_argument("--reliability", metavar="PNG", help="write the confidences' reliability diagram here (labels with .conf files)")
    p.add_argument("--force", action="store_true", help="replace a reliability diagram caal wrote before at --reliability")
    p.set_defaults(func=cmd_evaluate)

    p = sub.add_parser("ablate", help="scores of every preset of a method: the paper's Table IV (A0-A5, full), or robust's parts")
    _add_labeling_options(p)
    p.add_argument("--truth", help="folder of per-point truth .label files; default: the dataset's 3D boxes")
    p.add_argument("--box-margin-m", type=ranged(0, 5, " m"), default=0.25, help="box truth: grow boxes by this margin (default 0.25 m)")
    p.add_argument("--out", help="folder for the table (ablation.md) and each frame's scores, so that a rerun resumes")
    p.add_argument("--force", action="store_true", help="with --out: recompute frames a previous run scored")
    p.add_argument("--workers", type=workers_arg, default=1, help="processes: a number or auto (the cores this process may use; default 1)")
    _add_config_options(p, "filter, completion, robust", "robust.elevation_sigma_deg=1.0")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_ablate)

    p = sub.add_parser(
        "segment",
        help="instance masks with Mask2Former (optional extra: pip install 'caal[segment]')",
        description="Runs a Mask2Former checkpoint from a local folder (never downloads). Get one on a machine with "
        "network access, e.g. `huggingface-cli download facebook/mask2former-swin-large-coco-instance --local-dir M2F`. "
        "PATH is a folder of images, a recording, a data set or a bag (masks are named after the image ids).",
    )
    _add_source_options(p, "segment")
    p.add_argument("--model", required=True, help="local checkpoint folder (config.json, weights, preprocessor_config.json)")
    p.add_argument("--out", required=True, help="masks folder to write <image_id>.json into")
    p.add_argument("--threshold", type=ranged(0, 1), default=0.5, help="minimum instance score, 0-1 (default 0.5)")
    p.add_argument("--device", default="cpu", help="torch device: cpu (default), cuda, cuda:1, ...")
    p.add_argument("--batch-size", type=count_arg, default=1, help="images per forward pass (default 1; 4-8 on a GPU)")
    p.add_argument("--half", choices=["auto", "on", "off"], default="auto", help="float16 model: auto = on for cuda, off for cpu")
    p.add_argument("--decode-threads", type=count_arg, default=4, help="threads decoding images while the model runs (default 4)")
    p.add_argument("--workers", type=workers_arg, default=1, help="--executor ray on CPUs: model actors (default 1)")
    _add_executor_options(p)
    p.add_argument("--force", action="store_true", help="recompute images a previous run finished (default: resume, skipping them)")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_segment)

    p = sub.add_parser("view", help="review written labels (a Rerun recording, extra caal[view], or a static HTML page) or a calibration",
                       description="Labels (--labels): per frame the image, the masks, the radar points in 3D and in the image, coloured by "
                       "class and instance, points the method removed (in a mask, unlabeled) or added (labeled off its mask), and confidence. "
                       "A calibration (PATH a session, recording or bag, --calibration CALIB, --out): every board and reflector in 3D, "
                       "per pose the image, the corners and the reflector's residual.")
    _add_labeling_options(p, masks=False, method=False)
    p.add_argument("--labels", help="folder written by caal label (.label, .conf); without it, PATH is a calibration session and "
                   "--calibration CALIB the result to review (boards, reflector apexes, residuals)")
    p.add_argument("--masks", help="the masks folder the labels were made from (shows masks, removed and added points)")
    p.add_argument("--classes", metavar="FILE", help="class map the labels were written with (default: docs/classes.md)")
    p.add_argument("--out", metavar="REVIEW.rrd", help="write a Rerun recording (open it with: rerun REVIEW.rrd)")
    p.add_argument("--html", metavar="FOLDER", help="write a static page (FOLDER/index.html) of overlay images instead")
    p.add_argument("--frames", type=count_arg, metavar="N", help="this many frames spread over the source (default: all for --out, 24 for --html)")
    p.add_argument("--force", action="store_true", help="replace a recording or page caal view wrote before (nothing else is ever replaced)")
    p.set_defaults(func=cmd_view)

    p = sub.add_parser("intrinsics", help="calibrate the camera (camera.yaml with per-parameter sigma) from board images or a bag")
    p.add_argument("source", metavar="IMAGES|BAG", help="a folder of images (or its images/ sub-folder), or a bag")
    p.add_argument("--target", help="target.yaml of the board (default: caal's 7x4 inner corners, 30 mm squares)")
    p.add_argument("--out", required=True, help="camera.yaml to write (ROS camera_info with intrinsics_sigma); its _coverage.png beside it")
    p.add_argument("--model", choices=["plumb_bob", "rational_polynomial", "equidistant"], default="plumb_bob",
                   help="lens model: plumb_bob (k1 k2 p1 p2 k3, default), rational_polynomial (wide angle, k1-k6), equidistant (fisheye)")
    p.add_argument("--image-topic", help="bag: the image topic (default: the only one)")
    p.add_argument("--msg", action="append", default=[], help="bag: .msg file or folder with message definitions the bag lacks")
    p.add_argument("--max-images", type=int, default=60, help="search at most this many images, spread evenly (default 60)")
    p.add_argument("--camera-name", default="camera", help="camera_name in camera.yaml")
    p.add_argument("--force", action="store_true", help="replace a camera.yaml (and coverage picture) caal intrinsics wrote before; "
                   "a camera.yaml of any other origin is never replaced")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_intrinsics)

    p = sub.add_parser("target", help="write the printable calibration board (PDF, exact scale) and its target.yaml")
    p.add_argument("--out", required=True, help="PDF path")
    p.add_argument("--yaml", metavar="TARGET.yaml", help="also write the board's description here (for --target / the session)")
    p.add_argument("--target", help="target.yaml to draw (default: caal's 7x4 inner corners, 30 mm squares on A4)")
    p.add_argument("--paper", choices=["A4", "A3", "A2", "A1"], default="A4",
                   help="page (landscape), also the board's size; larger boards reach further (A4 ~6 m, A1 ~15 m in 1080p)")
    p.add_argument("--pattern", choices=["checkerboard", "charuco"], default="checkerboard",
                   help="charuco: ArUco markers in the white squares, found when part of the board is hidden or out of the image")
    p.add_argument("--inner-corners", type=int, nargs=2, default=[7, 4], metavar=("COLS", "ROWS"))
    p.add_argument("--square-size-m", type=float, help="default: 30 mm on A4, else the largest whole millimetre that fits the page")
    p.add_argument("--marker-size-m", type=float, help="charuco: marker edge (default 3/4 of the square)")
    p.add_argument("--dictionary", default="DICT_4X4_50", help="charuco: OpenCV ArUco dictionary (default DICT_4X4_50)")
    p.add_argument("--force", action="store_true", help="replace a PDF or target.yaml caal target wrote before; any other file is never replaced")
    p.set_defaults(func=cmd_target)
    return parser


#: exit codes (README): 0 done, 2 bad input or failed frames, 3 implausible result, 130 interrupted, 141 output pipe closed
EXIT_OK, EXIT_BUG, EXIT_INPUT, EXIT_POOR, EXIT_INTERRUPTED, EXIT_PIPE = 0, 1, 2, 3, 130, 141


def main(argv: list[str] | None = None) -> int:
    """Run one command; user errors become one line and an exit code, a bug keeps its traceback."""
    args = build_parser().parse_args(argv)
    try:
        code = int(args.func(args) or 0)
        sys.stdout.flush()  # a closed pipe shows here, inside the handler, not at interpreter exit
        return code
    except CaalError as exc:
        print(f"caal: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except KeyboardInterrupt:
        resumes = args.command in RESUMABLE and (args.command != "ablate" or args.out)
        if resumes:
            said = "the finished frames are kept: rerun the same command to resume"
        elif args.command == "demo":
            said = f"the demo's output so far is in {args.out}; rerun with --force to start it again"
        else:
            said = "no file was left half-written (each is renamed into place only when complete)"
        print(f"caal: interrupted; {said}", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # `caal ... | head`: the reader left; say nothing more
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_PIPE
    except OSError as exc:
        if exc.errno not in _ENVIRONMENT_ERRORS:  # not the machine's doing: a bug, keep its traceback
            return _internal_error()
        where = exc.filename if exc.filename is not None else getattr(args, "out", None) or getattr(args, "html", None)
        print(f"caal: error: {f'{where}: ' if where else ''}{exc.strerror or exc}", file=sys.stderr)
        return EXIT_INPUT
    except Exception:
        return _internal_error()


#: commands whose batches resume where an interrupted run stopped
RESUMABLE = ("label", "segment", "ablate")
#: errors of the machine rather than of caal (a full disk, a read-only or vanished folder, no permission): one line
_ENVIRONMENT_ERRORS = {getattr(errno, name) for name in ("EACCES", "EPERM", "EROFS", "ENOSPC", "EDQUOT", "ENOENT", "ENOTDIR", "EISDIR",
                                                            "ENAMETOOLONG", "EIO", "EMFILE", "ENFILE", "ESTALE", "EXDEV") if hasattr(errno, name)}


def _internal_error() -> int:
    import traceback

    traceback.print_exc()
    print(f"caal: internal error: this is a bug in caal {__version__}, not a problem with your data; "
          "please report it with the command line and the traceback above", file=sys.stderr)
    return EXIT_BUG


if __name__ == "__main__":
    sys.exit(main())
