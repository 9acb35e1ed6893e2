"""Command line: ``caal demo | calibrate | simulate | target``.

Thin by design: parse arguments, call the pipeline, print, and map :class:`CaalError` to one line on
stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from caal import __version__
from caal.errors import CaalError


def _add_config_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", metavar="YAML", help="YAML file overriding the defaults (sections: camera, radar, pairing, solver)")
    parser.add_argument(
        "--set",
        metavar="SECTION.KEY=VALUE",
        action="append",
        default=[],
        help="override one setting, e.g. --set radar.rcs_min_dbsm=12 (repeatable)",
    )


def _print_calibration(result, out_dir: Path, written) -> None:
    from caal.calibration.outputs import ros_static_transform_command
    from caal.geometry import matrix_to_rvec

    used = result.used
    print(f"used {len(used)} of {len(result.observations)} poses, MRE {result.mre_px:.2f} px, RMSE {result.rmse_px:.2f} px")
    for obs in result.observations:
        if not obs.usable:
            print(f"  skipped pose {obs.pose.pose_id}: {obs.reason}")
    rvec = matrix_to_rvec(result.T_cam_radar[:3, :3])
    print(f"T_cam_radar: rotation_rvec {np.array2string(rvec, precision=5)} rad, translation {np.array2string(result.T_cam_radar[:3, 3], precision=4)} m")
    print(f"ROS: {ros_static_transform_command(result.T_cam_radar)}")
    for path in written:
        print(f"wrote {path}")


def cmd_calibrate(args) -> int:
    from caal.calibration.outputs import write_calibration_outputs
    from caal.calibration.pipeline import calibrate_session
    from caal.config import load_calibration_config

    config = load_calibration_config(args.config, args.set)
    result = calibrate_session(args.session, config, progress=not args.quiet)
    written = write_calibration_outputs(result, args.out)
    _print_calibration(result, Path(args.out), written)
    return 0


def _session_spec(args):
    from caal.io.target import TargetSpec
    from caal.sim.calibration_session import SessionSpec

    spec = SessionSpec(num_poses=args.poses, images_per_pose=args.images_per_pose, radar_frames_per_pose=args.radar_frames_per_pose)
    spec.target = TargetSpec(reflector_offset_m=args.reflector_offset_m)
    spec.max_tilt_deg = args.max_tilt_deg
    if args.poses < 1:
        raise CaalError("--poses must be at least 1")
    return spec


def cmd_simulate(args) -> int:
    from caal.sim.calibration_session import simulate_calibration_session

    if args.what != "calibration":
        raise CaalError(f"simulate {args.what!r} is not available yet (known: calibration)")
    start = time.perf_counter()
    simulate_calibration_session(args.out, args.seed, _session_spec(args), progress=not args.quiet)
    print(f"wrote {args.out} ({args.poses} poses, seed {args.seed}) in {time.perf_counter() - start:.1f} s; truth in {Path(args.out) / 'truth.yaml'}")
    return 0


def cmd_demo(args) -> int:
    from caal.calibration.outputs import write_calibration_outputs
    from caal.calibration.pipeline import calibrate_session
    from caal.geometry import rotation_angle_deg
    from caal.sim.calibration_session import read_truth, simulate_calibration_session

    out = Path(args.out)
    session_dir, result_dir = out / "session", out / "calibration"
    if session_dir.exists():
        if not (session_dir / "truth.yaml").exists():
            raise CaalError("exists and is not a caal demo session; choose another OUT", session_dir)
        shutil.rmtree(session_dir)  # a previous demo's simulated session
    print(f"[1/3] simulating a {args.poses}-pose calibration session (seed {args.seed}) -> {session_dir}")
    simulate_calibration_session(session_dir, args.seed, _session_spec(args), progress=not args.quiet)
    print(f"[2/3] calibrating -> {result_dir}")
    result = calibrate_session(session_dir, progress=not args.quiet)
    written = write_calibration_outputs(result, result_dir)
    _print_calibration(result, result_dir, written)
    T_true = read_truth(session_dir / "truth.yaml")
    rotation_error = rotation_angle_deg(T_true[:3, :3], result.T_cam_radar[:3, :3])
    translation_error = float(np.linalg.norm(T_true[:3, 3] - result.T_cam_radar[:3, 3]))
    print("[3/3] against the simulator's truth:")
    print(f"  rotation error    {rotation_error:.3f} deg")
    print(f"  translation error {translation_error * 100:.2f} cm")
    print("  (labeling demo: see issue 3; not part of this release)")
    return 0


def cmd_target(args) -> int:
    from caal.io.target import TargetSpec, read_target
    from caal.viz import write_target_pdf

    target = read_target(args.target) if args.target else TargetSpec(tuple(args.inner_corners), args.square_size_m)
    write_target_pdf(args.out, target)
    print(f"wrote {args.out}: A4 landscape, {target.inner_corners[0]}x{target.inner_corners[1]} inner corners, "
          f"{target.square_size_m * 1000:.1f} mm squares. Print at 100 % and check the 10 cm scale bar.")
    return 0


def _add_sim_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--poses", type=int, default=24, help="target poses (default 24, as the paper)")
    parser.add_argument("--images-per-pose", type=int, default=2)
    parser.add_argument("--radar-frames-per-pose", type=int, default=3)
    parser.add_argument("--reflector-offset-m", type=float, default=0.0, help="apex distance behind the board (default 0)")
    parser.add_argument("--max-tilt-deg", type=float, default=25.0, help="largest board tilt about each axis")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="caal", description="4D radar-camera calibration and radar auto-labeling (4D-CAAL)")
    parser.add_argument("--version", action="version", version=f"caal {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("demo", help="simulate a session, calibrate it, compare with the truth")
    p.add_argument("out", nargs="?", default="caal_demo", help="output folder (default ./caal_demo)")
    _add_sim_options(p)
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("calibrate", help="estimate T_cam_radar from a session folder")
    p.add_argument("session", help="session folder (camera.yaml, target.yaml, images/, radar/, poses.csv)")
    p.add_argument("--out", required=True, help="output folder for extrinsics.yaml, calib_kitti.txt, report.png")
    _add_config_options(p)
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=cmd_calibrate)

    p = sub.add_parser("simulate", help="write a simulated session with ground truth")
    p.add_argument("what", choices=["calibration"], help="what to simulate")
    p.add_argument("--out", required=True, help="session folder to create (must not exist or be empty)")
    _add_sim_options(p)
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("target", help="write the printable calibration board (PDF, exact scale)")
    p.add_argument("--out", required=True, help="PDF path")
    p.add_argument("--target", help="target.yaml to draw (default: caal's 7x4 inner corners, 30 mm squares)")
    p.add_argument("--inner-corners", type=int, nargs=2, default=[7, 4], metavar=("COLS", "ROWS"))
    p.add_argument("--square-size-m", type=float, default=0.03)
    p.set_defaults(func=cmd_target)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except CaalError as exc:
        print(f"caal: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("caal: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
