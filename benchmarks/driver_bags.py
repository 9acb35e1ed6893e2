"""Real radar drivers' bags: what caal reads from each, before and after, and how far its extrinsic is from the folder path.

Every driver of tests/driver_bags.py (fields, offsets, stamps, axes and frame ids as the driver's source code
publishes them; ROS 2 written with the official mcap writer) gets the same simulated 6-pose recording. Each
bag and its folder (the same values as the driver quantises them, under the true stamps) is calibrated with
``caal calibrate`` and the defaults, in a subprocess; ``--before-src`` runs an older caal checkout's ``src``
on the same bags for the "before" column.

    python benchmarks/driver_bags.py [--before-src /tmp/caal_before/src] [--only NAME] [--log]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from driver_bags import DRIVERS, write_driver_recording  # noqa: E402

from caal.geometry import rotation_angle_deg  # noqa: E402
from caal.io.target import TargetSpec, write_target  # noqa: E402
from caal.sim.bags import simulate_calibration_bag  # noqa: E402
from caal.sim.calibration_session import SessionSpec  # noqa: E402
from caal.sim.recording import Recording, RecordingSpec  # noqa: E402
from caal.sim.rig import CameraSpec  # noqa: E402

TARGET = TargetSpec((7, 4), 0.06, (0.6, 0.42))


def run_calibrate(src: Path, data: Path, out: Path, target: Path, topic: str | None, log: list | None = None) -> tuple[int, str, np.ndarray | None]:
    """(exit code, the first caal lines of stderr, T_cam_radar or None) of ``caal calibrate`` run from ``src``; its
    stderr and result lines are added to ``log``."""
    command = [sys.executable, "-m", "caal", "calibrate", str(data), "--target", str(target), "--out", str(out), "--quiet"]
    if topic:
        command += ["--radar-topic", topic]
    env = dict(os.environ, PYTHONPATH=str(src))
    done = subprocess.run(command, capture_output=True, text=True, env=env, timeout=600)
    lines = [line for line in done.stderr.splitlines() if line.startswith("caal:")]
    if log is not None:
        shown = [line for line in done.stdout.splitlines() if line.startswith(("used", "T_cam_radar", "ROS"))]
        log.append("\n".join([f"$ caal calibrate {data.name} --radar-topic {topic} --target target.yaml --out OUT   # exit {done.returncode}",
                               *done.stderr.strip().splitlines(), *shown]))
    T = None
    if (out / "extrinsics.yaml").exists():
        T = np.array(yaml.safe_load((out / "extrinsics.yaml").read_text())["T_cam_radar"], float)
    return done.returncode, " / ".join(lines[:2]) if lines else "", T


def difference(T: np.ndarray | None, reference: np.ndarray) -> str:
    if T is None:
        return "-"
    return f"{rotation_angle_deg(T[:3, :3], reference[:3, :3]):.2g}° / {100 * np.linalg.norm(T[:3, 3] - reference[:3, 3]):.2g} cm"


def what_is_read(data: Path, topic: str) -> str:
    from caal.sources import open_source
    from caal.sources.base import SourceOptions

    source = open_source(data, None, SourceOptions(radar_topic=topic))
    layout = source.radar_layout()
    stamps = "log time" if any("log time" in n for n in source.notes) else "header stamps"
    doppler = "Doppler joined from RadarScan" if layout.name == "ti-mmwave" and layout.velocity is None else ""
    return f"{layout.name}: {layout.describe()}{'; ' + doppler if doppler else ''}; frame ids from {stamps}"


def summary(code: int, line: str) -> str:
    return f"exit {code}" + (f": {line[:140]}" if line else "")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--before-src", type=Path, help="an older caal checkout's src folder (the 'before' column)")
    parser.add_argument("--only", action="append", help="driver names to run (default all)")
    parser.add_argument("--log", action="store_true", help="also print each bag's caal calibrate output (stderr, the result lines)")
    args = parser.parse_args()
    now_src = ROOT / "src"
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        spec = RecordingSpec(SessionSpec(num_poses=6, target=TARGET, camera=CameraSpec(width_px=960, height_px=540)), hold_s=0.5, move_s=0.3)
        simulate_calibration_bag(tmp / "sim.bag", tmp / "rec", 11, spec, "ars548", False, recording=Recording(11, spec))
        target = tmp / "target.yaml"
        write_target(target, TARGET)
        rows, log = [], []
        for name, driver in DRIVERS.items():
            if args.only and name not in args.only:
                continue
            case = tmp / f"d{len(rows)}"
            case.mkdir()
            bag, folder = case / f"bag{driver.suffix}", case / "folder"
            write_driver_recording(tmp / "rec", driver, bag, folder)
            _, _, reference = run_calibrate(now_src, folder, case / "from_folder", target, None)
            code, line, T = run_calibrate(now_src, bag, case / "now", target, driver.topic, log if args.log else None)
            before = "-"
            if args.before_src:
                old_code, old_line, old_T = run_calibrate(args.before_src, bag, case / "before", target, driver.topic)
                before = f"{summary(old_code, old_line)}; {difference(old_T, reference)} from the folder"
            rows.append((name, driver.msgtype.replace("/msg/", "/"), before, f"{summary(code, line)}; {what_is_read(bag, driver.topic)}",
                         difference(T, reference)))
            print(f"done: {name}", file=sys.stderr)
    print("| driver | message type | what caal read before | what it reads now | extrinsic difference from the folder path (rotation / translation) |")
    print("|---|---|---|---|---|")
    for row in rows:
        print("| " + " | ".join(cell.replace("|", "/") for cell in row) + " |")
    if log:
        print("\n```\n" + "\n\n".join(log) + "\n```")


if __name__ == "__main__":
    main()
