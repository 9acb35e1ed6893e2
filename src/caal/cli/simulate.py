"""``caal simulate calibration|labeling|drive``: simulated data with ground truth."""

from __future__ import annotations

import contextlib
import time
from pathlib import Path

from caal.errors import CaalError
from caal.io.outputs import new_folder
from caal.cli.args import Parser, add_sim_options, ranged, seed_arg


def add_arguments(p) -> None:
    """The command's arguments."""
    from caal.io.radar_layouts import PRESETS as RADAR_PRESETS

    kinds = p.add_subparsers(dest="what", required=True, parser_class=Parser)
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
            add_sim_options(k)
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


def run(args) -> int:
    if args.out is None and args.bag is None:
        raise CaalError("give --out FOLDER, --bag PATH, or both")
    if args.out and args.bag and (Path(args.out).resolve() == Path(args.bag).resolve() or Path(args.out).resolve() in Path(args.bag).resolve().parents):
        raise CaalError("--bag must not lie inside --out: the folder is assembled elsewhere and renamed into place", args.bag)
    if args.bag:
        check_new_bag(args.bag)
    with new_folder(args.out, kind="simulation", force=args.force) if args.out else contextlib.nullcontext():
        return _simulate(args)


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
        spec = RecordingSpec(session=session_spec(args), hold_s=args.hold_s, move_s=args.move_s, time_offset_s=args.time_offset_ms / 1000.0)
        written = simulate_calibration_bag(args.bag, args.out, args.seed, spec, args.radar_preset, progress=not args.quiet)
        print(f"wrote {', '.join(map(str, written))} ({args.poses} poses, continuous recording, seed {args.seed}) in {time.perf_counter() - start:.1f} s")
        return 0
    from caal.sim.calibration_session import simulate_calibration_session

    simulate_calibration_session(args.out, args.seed, session_spec(args), progress=not args.quiet)
    print(f"wrote {args.out} ({args.poses} poses, seed {args.seed}) in {time.perf_counter() - start:.1f} s; truth in {Path(args.out) / 'truth.yaml'}")
    return 0


def check_new_bag(bag: str | Path, flag: str = "--bag") -> None:
    """A bag is only ever written new: refuse one that exists (a file or a ROS 2 folder) or cannot be written."""
    from caal.io.outputs import check_output_path, probe_writable

    bag = Path(bag)
    if bag.exists() or bag.is_symlink():
        raise CaalError(f"{flag} exists: caal never writes over a bag, even with --force; choose another path", bag)
    check_output_path(bag, (), flag, folder=False)
    probe_writable(next(p for p in bag.parents if p.exists()))


def session_spec(args):
    from caal.io.target import TargetSpec
    from caal.sim.calibration_session import SessionSpec

    if args.poses < 1:
        raise CaalError("--poses must be at least 1")
    spec = SessionSpec(num_poses=args.poses, images_per_pose=getattr(args, "images_per_pose", 2), radar_frames_per_pose=getattr(args, "radar_frames_per_pose", 3))
    spec.target = TargetSpec(reflector_offset_m=args.reflector_offset_m)
    spec.max_tilt_deg = args.max_tilt_deg
    return spec
