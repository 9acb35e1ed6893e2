"""``caal demo``: simulate a recording, calibrate from it, label a simulated drive with the result."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np

from caal.errors import CaalError
from caal.io.outputs import new_folder, output_folder
from caal.cli.args import DEFAULT_LABELING_METHOD, count_arg, ranged, seed_arg
from caal.cli.common import percent
from caal.cli.calibrate import print_calibration
from caal.cli.simulate import session_spec
from caal.sim.rig import CameraSpec


def add_arguments(p) -> None:
    """The command's arguments."""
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


def run(args) -> int:
    """Simulate a continuous recording as a bag, calibrate from it, label a simulated drive bag with the result."""
    if args.poses < 4:
        raise CaalError("--poses must be at least 4")
    # a previous demo (--force) is set aside and comes back if this one fails; the new folder is locked while it is written
    with new_folder(args.out, (), "OUT", kind="demo", force=args.force) as out, output_folder(out, (), "OUT", kind="demo") as out:
        return _demo(out, args)


#: the demo's camera: 10 Hz and 1280x720 (70 deg across, so that the A4 board's squares are as large as the paper's 1080p
#: camera makes them): a third of the images and under half the pixels of the paper's 30 Hz 1920x1080, for a demo of
#: ~30 s and ~40 MB (the 30 Hz 1080p recording took ~80 s and 221 MB)
DEMO_CAMERA = CameraSpec(width_px=1280, height_px=720, horizontal_fov_rad=float(np.radians(70.0)), frame_rate_hz=10.0)


def _demo(out: Path, args) -> int:
    from caal.sim.recording import RecordingSpec

    bag, result_dir = out / "recording.mcap", out / "calibration"
    session = session_spec(args)
    session.camera = DEMO_CAMERA
    spec = RecordingSpec(session, hold_s=args.hold_s, move_s=args.move_s)
    camera = f"{DEMO_CAMERA.frame_rate_hz:g} Hz {DEMO_CAMERA.width_px}x{DEMO_CAMERA.height_px} camera ({np.degrees(DEMO_CAMERA.horizontal_fov_rad):.0f} deg)"
    print(f"[1/4] simulating a continuous recording (seed {args.seed}): {args.poses} poses, the target held {args.hold_s} s at each "
          f"and carried between them; {camera}, 15 Hz radar -> {bag} (ROS 2 mcap)")
    compiling = _compile_labeling_kernels()
    try:
        _calibrate_and_label(out, args, spec, bag, result_dir, compiling)
    finally:
        if compiling is not None and compiling.poll() is None:
            compiling.kill()
    return 0


def _compile_labeling_kernels() -> subprocess.Popen | None:
    """Start compiling the labeling kernels into numba's cache in another process (``python -m
    caal.labeling.warm``): on a machine's first run that takes ~10 s, which the simulation and calibration
    cover; with the cache in place it only loads them. None where no process can be started."""
    try:
        return subprocess.Popen([sys.executable, "-m", "caal.labeling.warm"], stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)
    except OSError:
        return None


def _calibrate_and_label(out: Path, args, spec, bag: Path, result_dir: Path, compiling: subprocess.Popen | None) -> None:
    from caal.calibration.outputs import write_calibration_outputs
    from caal.calibration.pipeline import calibrate_session
    from caal.geometry import rotation_angle_deg
    from caal.sim.bags import simulate_calibration_bag, truth_paths

    simulate_calibration_bag(bag, None, args.seed, spec, "ars548", progress=not args.quiet, jpeg_quality=80)
    print(f"[2/4] calibrating from the bag (no poses.csv: the still windows are found from the images) -> {result_dir}")
    result = calibrate_session(bag, progress=not args.quiet)
    written = write_calibration_outputs(result, result_dir)
    print_calibration(result, written)
    T_true = np.array(__import__("yaml").safe_load(truth_paths(bag)[0].read_text())["T_cam_radar"])
    rotation_error = rotation_angle_deg(T_true[:3, :3], result.T_cam_radar[:3, :3])
    translation_error = float(np.linalg.norm(T_true[:3, 3] - result.T_cam_radar[:3, 3]))
    print("[3/4] calibration against the simulator's truth:")
    print(f"  rotation error    {rotation_error:.3f} deg")
    print(f"  translation error {translation_error * 100:.2f} cm")
    if compiling is not None:
        try:  # the kernels from the cache, not compiled a second time here
            compiling.wait(timeout=_COMPILE_WAIT_S)
        except subprocess.TimeoutExpired:
            compiling.kill()
    _demo_labeling(out, args, T_true, result.T_cam_radar)


#: how long the labeling step waits for the kernels' compilation before compiling what it needs itself, s
_COMPILE_WAIT_S = 120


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
    from caal.labeling.report import overlay_bgr
    from caal.sim.bags import IMAGE_TOPIC, RADAR_TOPIC, simulate_labeling_bag
    from caal.sim.labeling_scene import LabelingSceneSpec
    from caal.sources import open_source
    from caal.sources.base import SourceOptions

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
    panel = overlay_bgr(frame, masks, method.label(frame, masks, config, ClassMap()), 1280, truth_instance=truth.astype(int))
    write_bytes_atomic(labels_dir / "report.png", cv2.imencode(".png", panel)[1].tobytes())
    print(f"wrote {len(report.done)} .label and .conf files, classes.json, {labels_dir / 'report.md'} and {labels_dir / 'report.png'} (one frame against the truth)")
    # the drive has its own rig: checking it against the calibration rig's extrinsic would "find" a drift
    print(f"next: caal check {drive} --masks {sim / 'masks'} --calibration {sim / 'calibration'}   (does the drive's extrinsic still fit?)")
