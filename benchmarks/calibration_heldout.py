"""Calibration accuracy as a new user meets it: held-out-style sessions and recordings, the default command.

Sessions are simulated over real street photographs (the Astyx camera images in ../shared/data, or the
procedural street without them), plain (24 poses, 2 images each) and hard (reflector 5 cm behind the
print, boards tilted up to 40 deg). Each is calibrated with ``caal calibrate`` in a subprocess, given a
camera.yaml without ``intrinsics_sigma`` that is exact or wrong (focal length -2 % / +2 %, k1 +0.02), with
the default and with ``--set intrinsics.refine=off`` / ``=on``. Continuous recordings over the same photo
are written as bags at 30 Hz and throttled to 3 Hz (5 images per 1.7 s hold, 8 while the board moves), with
each image's own focus (blur sigma 0.6-1.2 px) and noise level (x0.7-1.6) and two people or cars crossing
the view behind the board, and calibrated from the bag (still windows found; "poses found" counts the true
holds a used window overlaps) and from the same frames as a folder with the true poses.csv.

Errors are against the simulator's truth: median and worst rotation (deg) and translation (cm) over the
seeds, with the median of the reported 1-sigma ("bound"). ``--caal-src`` runs another checkout's ``src``
(e.g. 43379a9, before issue 12) on the same data, in the same run. Tune on some seeds (``--first-seed``),
report on others.

    python benchmarks/calibration_heldout.py --seeds 6 --first-seed 100 --workers 2 [--caal-src /tmp/caal_43379a9/src] [--parts recordings]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import yaml

from caal.geometry import rotation_angle_deg
from caal.io.camera_info import read_camera_info, write_camera_info
from caal.io.target import TargetSpec
from caal.sim.bags import simulate_calibration_bag
from caal.sim.calibration_session import SessionSpec, simulate_calibration_session
from caal.sim.recording import Recording, RecordingSpec
from caal.sim.rig import CameraSpec

ROOT = Path(__file__).resolve().parents[1]
PHOTOS = sorted((ROOT.parent / "shared" / "data" / "astyx_more" / "camera_front").glob("*.jpg"))
#: (name, focal factor - 1, k1 offset) of the camera.yaml the user gives
CAMERAS = [("exact", 0.0, 0.0), ("focal -2%", -0.02, 0.0), ("focal +2%", 0.02, 0.0), ("k1 +0.02", 0.0, 0.02)]
MODES = ("default", "off", "on")
KINDS = ("plain", "tilted 40°, offset 5 cm")
RATES = {"30 Hz": (30.0, 1.0, 0.6), "3 Hz": (3.0, 1.7, 2.7)}  # camera rate, hold s, move s


def _spec(kind: str, backdrop: str | None) -> SessionSpec:
    if kind == "plain":
        return SessionSpec(backdrop_image=backdrop)
    return SessionSpec(target=TargetSpec(reflector_offset_m=0.05), max_tilt_deg=40.0, backdrop_image=backdrop)


def _camera_yaml(source: Path, out: Path, focal: float, k1: float) -> Path:
    """camera.yaml with the focal length scaled by 1 + ``focal`` and ``k1`` added, without intrinsics_sigma."""
    camera = read_camera_info(source)
    K = camera.camera_matrix.copy()
    K[0, 0] *= 1 + focal
    K[1, 1] *= 1 + focal
    dist = camera.dist_coeffs.copy()
    dist[0] += k1
    write_camera_info(out, type(camera)(K, dist, camera.width_px, camera.height_px, camera.name, camera.distortion_model))
    return out


def calibrate(src: Path | None, data: Path, out: Path, extra: list[str]) -> dict:
    """``caal calibrate DATA --out OUT --quiet EXTRA`` run from ``src`` (None: this checkout): the errors against
    DATA's truth, the reported sigma, the poses found, or why it failed."""
    env = dict(os.environ, PYTHONPATH=str(src or ROOT / "src"))
    done = subprocess.run([sys.executable, "-m", "caal", "calibrate", str(data), "--out", str(out), "--quiet", *extra],
                          capture_output=True, text=True, env=env, timeout=900)
    if not (out / "extrinsics.yaml").exists():
        lines = [line for line in done.stderr.splitlines() if line.startswith("caal:")]
        return {"failed": (lines or [f"exit {done.returncode}"])[-1][:160]}
    result = yaml.safe_load((out / "extrinsics.yaml").read_text())
    truth = yaml.safe_load(Path(str(data) + ".truth.yaml").read_text()) if data.is_file() else yaml.safe_load((data / "truth.yaml").read_text())
    T, T_true = np.array(result["T_cam_radar"], float), np.array(truth["T_cam_radar"], float)
    row = {"rotation_deg": rotation_angle_deg(T[:3, :3], T_true[:3, :3]), "translation_cm": 100 * float(np.linalg.norm(T[:3, 3] - T_true[:3, 3]))}
    if "sigma_translation_m" in result:
        row["sigma_cm"] = 100 * float(np.linalg.norm(result["sigma_translation_m"]))
        row["sigma_deg"] = float(np.linalg.norm(result["sigma_rotation_deg"]))
    held = [(p["start_ns"], p["end_ns"]) for p in truth.get("poses", []) if "start_ns" in p]  # recordings: the true holds
    found = [(p["start_ns"], p["end_ns"]) for p in result.get("poses", []) if p.get("used") and "start_ns" in p]
    if held and "--poses" not in extra:
        row["found"] = sum(any(a < e and s < b for a, b in found) for s, e in held)
        row["held"] = len(held)
    return row


def run_seed(seed: int, workdir: str, caal_src: str | None, parts: tuple[str, ...] = ("folders", "recordings"),
             cameras: tuple[str, ...] = tuple(c[0] for c in CAMERAS), modes: tuple[str, ...] = MODES, rates: tuple[str, ...] = tuple(RATES)) -> list[tuple]:
    """Every condition of one seed: (row key, checkout, result)."""
    work = Path(workdir) / f"seed_{seed}"
    work.mkdir()
    backdrop = str(PHOTOS[seed % len(PHOTOS)]) if PHOTOS else None
    checkouts = [("main", None)] + ([("before", Path(caal_src))] if caal_src else [])
    rows = []
    for kind in KINDS if "folders" in parts else ():
        session = work / f"session_{KINDS.index(kind)}"
        simulate_calibration_session(session, seed, _spec(kind, backdrop), progress=False)
        for name, focal, k1 in [c for c in CAMERAS if c[0] in cameras]:
            camera = _camera_yaml(session / "camera.yaml", work / f"camera_{KINDS.index(kind)}_{CAMERAS.index((name, focal, k1))}.yaml", focal, k1)
            for mode in modes:
                for label, src in checkouts:
                    if label == "before" and mode != "default":
                        continue  # the older code has no intrinsics refinement to switch
                    extra = ["--camera", str(camera)] + ([] if mode == "default" else ["--set", f"intrinsics.refine={mode}"])
                    out = work / f"out_{len(rows)}"
                    rows.append(((f"folder, {kind}", name, mode), label, calibrate(src, session, out, extra)))
    for rate, (hz, hold, move) in [(r, v) for r, v in RATES.items() if r in rates] if "recordings" in parts else ():
        spec = RecordingSpec(SessionSpec(camera=CameraSpec(frame_rate_hz=hz), backdrop_image=backdrop), hold_s=hold, move_s=move,
                             blur_sigma_px=(0.6, 1.2), noise_scale=(0.7, 1.6), distractors=2)
        bag, folder = work / f"rec_{hz:g}.bag", work / f"rec_{hz:g}"
        simulate_calibration_bag(bag, folder, seed, spec, "ars548", False, recording=Recording(seed, spec))
        for label, src in checkouts:
            rows.append(((f"bag, continuous {rate}", "exact", "default"), label, calibrate(src, bag, work / f"out_{len(rows)}", [])))
            rows.append(((f"folder + true poses.csv, {rate}", "exact", "default"), label,
                         calibrate(src, folder, work / f"out_{len(rows)}", ["--poses", str(folder / "true_poses.csv")])))
    return rows


def _median_worst(values: list[float], digits: int) -> str:
    return f"{np.median(values):.{digits}f} ({max(values):.{digits}f})" if values else "-"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=6)
    parser.add_argument("--first-seed", type=int, default=100, help="report seeds start here (tune on others, e.g. 7000)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--caal-src", help="another checkout's src folder, run on the same data (the 'before' column)")
    parser.add_argument("--parts", default="folders,recordings", help="which rows: folders (sessions), recordings (bags vs folder + poses.csv), or both")
    parser.add_argument("--cameras", default=",".join(c[0] for c in CAMERAS), help="camera.yaml rows, comma-separated")
    parser.add_argument("--modes", default=",".join(MODES), help="intrinsics rows, comma-separated")
    parser.add_argument("--rates", default=",".join(RATES), help="recording rows' camera rates, comma-separated (e.g. '3 Hz')")
    args = parser.parse_args()
    parts = tuple(p for p in args.parts.split(",") if p)
    cameras, modes = tuple(args.cameras.split(",")), tuple(args.modes.split(","))
    start = time.perf_counter()
    results: dict = {}
    with tempfile.TemporaryDirectory() as workdir, ProcessPoolExecutor(args.workers) as pool:
        seeds = range(args.first_seed, args.first_seed + args.seeds)
        for seed, rows in zip(seeds, pool.map(run_seed, seeds, [workdir] * args.seeds, [args.caal_src] * args.seeds, [parts] * args.seeds,
                                                 [cameras] * args.seeds, [modes] * args.seeds, [tuple(args.rates.split(","))] * args.seeds)):
            print(f"seed {seed} done, {time.perf_counter() - start:.0f} s", file=sys.stderr, flush=True)
            for key, label, row in rows:
                results.setdefault(key, {}).setdefault(label, []).append(row)
    labels = ["main"] + (["before"] if args.caal_src else [])
    print(f"{args.seeds} seeds from {args.first_seed}, backdrops: {'Astyx photos' if PHOTOS else 'procedural'}; "
          f"median (worst) error against the truth; {time.perf_counter() - start:.0f} s")
    paired = len(labels) > 1
    print("| data | camera.yaml | intrinsics | " + " | ".join(f"{label}: rot ° | {label}: trans cm | {label}: bound ° / cm | {label}: poses found"
                                                       for label in labels) + (" | main − before, same seed: rot ° / trans cm (mean ± s.e.)" if paired else "") + " |")
    print("|---|---|---|" + "---|---|---|---|" * len(labels) + ("---|" if paired else ""))
    for key, by_label in results.items():
        cells = []
        for label in labels:
            rows = by_label.get(label, [])
            ok = [r for r in rows if "failed" not in r]
            failed = len(rows) - len(ok)
            bound = f"{np.median([r['sigma_deg'] for r in ok]):.3f} / {np.median([r['sigma_cm'] for r in ok]):.2f}" if ok and all("sigma_cm" in r for r in ok) else "-"
            found = [r["found"] for r in ok if r.get("found") is not None]
            found_text = f"{min(found)}-{max(found)} of {ok[0]['held']}" if found else "-"
            note = f" [{failed} failed: {next(r['failed'] for r in rows if 'failed' in r)}]" if failed else ""
            cells += [_median_worst([r["rotation_deg"] for r in ok], 3) + note, _median_worst([r["translation_cm"] for r in ok], 2), bound, found_text]
        if paired:
            pairs = [(m, b) for m, b in zip(by_label.get("main", []), by_label.get("before", [])) if "failed" not in m and "failed" not in b]
            if pairs:
                d = np.array([[m["rotation_deg"] - b["rotation_deg"], m["translation_cm"] - b["translation_cm"]] for m, b in pairs])
                se = d.std(axis=0, ddof=1) / np.sqrt(len(d)) if len(d) > 1 else np.full(2, np.nan)
                cells.append(f"{d[:, 0].mean():+.3f} ± {se[0]:.3f} / {d[:, 1].mean():+.2f} ± {se[1]:.2f}")
            else:
                cells.append("-")
        print("| " + " | ".join(key) + " | " + " | ".join(cells) + " |")
    # each continuous bag against its own frames with the true windows (poses.csv), seed by seed
    for rate in RATES:
        bag, folder = results.get((f"bag, continuous {rate}", "exact", "default"), {}), results.get((f"folder + true poses.csv, {rate}", "exact", "default"), {})
        pairs = [(b, f) for b, f in zip(bag.get("main", []), folder.get("main", [])) if "failed" not in b and "failed" not in f]
        if len(pairs) > 1:
            d = np.array([[b["rotation_deg"] - f["rotation_deg"], b["translation_cm"] - f["translation_cm"]] for b, f in pairs])
            se = d.std(axis=0, ddof=1) / np.sqrt(len(d))
            means = np.array([[[r["rotation_deg"], r["translation_cm"]] for r in pair] for pair in pairs]).mean(axis=0)  # (bag/folder, rot/trans)
            print(f"main, bag {rate} − its folder with the true poses.csv, same seed: {d[:, 0].mean():+.3f} ± {se[0]:.3f}° / {d[:, 1].mean():+.2f} ± {se[1]:.2f} cm "
                  f"(mean ± s.e.); bag better on {int((d[:, 1] < 0).sum())} of {len(d)} seeds in translation; mean error bag {means[0, 0]:.3f}° / "
                  f"{means[0, 1]:.2f} cm, folder {means[1, 0]:.3f}° / {means[1, 1]:.2f} cm: bag / folder {means[0, 0] / means[1, 0]:.2f} / {means[0, 1] / means[1, 1]:.2f}")
            print(f"  per seed from {args.first_seed}, bag | folder, rot ° / trans cm: " + ", ".join(
                f"{b['rotation_deg']:.3f}/{b['translation_cm']:.2f} | {f['rotation_deg']:.3f}/{f['translation_cm']:.2f}" for b, f in pairs))


if __name__ == "__main__":
    main()
