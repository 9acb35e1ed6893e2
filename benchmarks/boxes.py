"""3D boxes from labels (``caal label --fit-boxes``) against the data sets' own boxes: KITTI-style AP as the View-of-Delft
devkit computes it, and box errors per range band; caal's fit beside the plain baseline (the class's prior box at
the instance's radar centroid, its length along the camera ray), same labels, same run.

Per set, each frame is labeled by the robust method from its masks (the simulator's segmenter-like masks; on the
real sets the silhouettes of the projected true boxes, ``caal.segmentation.box_masks``, as the data sets ship no
masks), and a box is fitted to every labeled instance. The true boxes, caal's and the baseline's are written as
KITTI ``label_2`` files (camera frame; the true boxes' 2D boxes are their projections, occlusion 0) and scored by
``caal.boxes.ap`` and, with ``--devkit DIR --devkit-python PY``, by the devkit's own evaluation on the same files
(``benchmarks/vod_devkit_eval.py``; entire area and driving corridor; 11-point AP; IoU 0.5 cars, 0.25 pedestrians
and cyclists; boxes under 40 px tall ignored). Box errors: each fitted box against the true box holding most of
its instance's points (grown by 0.25 m): centre (bird's-eye, m), size (mean |relative error| of l w h, %), yaw
(deg, modulo 180: the sign of a heading is not scored by AP).

A data set's own vans (aiMotive's ``VAN``) are written as ``Van``, which the evaluation neither counts nor misses
beside its cars (KITTI's rule); ``aimotive_vans`` scores the same frames with the vans as cars, as caal's classes
(and a COCO segmenter's "car") hold them.

Tuning and reporting apart: ``--sets`` default reports on the held-out ones (simulator seed 300, astyx_extra +
astyx_more, View-of-Delft, aiMotive); ``sim-tune`` (seed 200) and ``astyx`` are the tuning sets.

    python benchmarks/boxes.py [--sets sim,astyx_more,...] [--frames 200] [--devkit DIR --devkit-python PY]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from caal.boxes.ap import CORRIDOR, Filter, FrameBoxes, average_precision
from caal.boxes.evaluate import EVALUATED, level_box, truth_lines
from caal.boxes.fit import frame_boxes
from caal.geometry import wrap_angle
from caal.io.box_files import kitti_box_line
from caal.io.kitti import read_kitti_rows
from caal.io.masks import masks_from_entries, read_frame_masks
from caal.labeling.batch import boxes_truth
from caal.labeling.classes import ClassMap, instance_class_names
from caal.labeling.methods import LABELING_METHODS
from caal.segmentation.box_masks import box_masks
from caal.sources import open_source

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
#: name -> (folders under the data root, format); "sim-*" are simulated (seed)
REAL = {"astyx": (["astyx"], "astyx"), "astyx_more": (["astyx_extra", "astyx_more"], "astyx"), "vod": (["vod/radar/training"], "vod"),
        "aimotive": (["aimotive", "aimotive_seq"], "aimotive"), "aimotive_vans": (["aimotive", "aimotive_seq"], "aimotive")}
#: sets whose true vans are scored as cars (caal's classes, like a COCO segmenter's, hold vans in "car"); elsewhere a
#: data set's van stays a Van, which KITTI's evaluation neither counts nor misses beside its cars
VANS_AS_CARS = {"aimotive_vans"}
SIM = {"sim": 300, "sim-tune": 200}
BANDS = ((0, 20), (20, 40), (40, np.inf))


def frames_of(name: str, frames: int, tmp: Path):
    """(frame, masks entries or None (read from the folder), masks folder) of a set."""
    if name in SIM:
        from caal.sim.labeling_scene import LabelingSceneSpec, simulate_labeling_dataset

        root = simulate_labeling_dataset(tmp / name, seed=SIM[name], spec=LabelingSceneSpec(num_frames=frames), progress=False)
        source = open_source(root, "vod")
        for frame_id, frame in source.read_frames(source.frame_ids()):
            yield frame, read_frame_masks(root / "masks", frame.image_id, frame.image_size)
        return
    folders, fmt = REAL[name]
    for folder in folders:
        if not (DATA / folder).is_dir():
            continue
        source = open_source(DATA / folder, fmt)
        for frame_id, frame in source.read_frames(source.frame_ids()):
            if isinstance(frame, Exception) or not frame.boxes:
                continue
            if name in VANS_AS_CARS:
                frame = replace(frame, boxes=[replace(b, label="car") if b.label.lower() == "van" else b for b in frame.boxes])
            yield frame, masks_from_entries(box_masks(frame), frame.image_size)


def _devkit_ap(devkit: str | None, devkit_python: str | None, folders: dict, kinds: tuple, ids: list[str]) -> dict:
    """{kind: the devkit's numbers} for the boxes in ``folders[kind]`` against ``folders["truth"]`` ({} without a devkit)."""
    official = {}
    for kind in kinds if devkit else ():
        out = subprocess.run([devkit_python or sys.executable, str(Path(__file__).with_name("vod_devkit_eval.py")), devkit, str(folders["truth"]),
                              str(folders[kind]), *ids], capture_output=True, text=True)
        if out.returncode:
            print(f"devkit failed on {kind}: {out.stderr.strip().splitlines()[-1:]}")
        else:
            official[kind] = json.loads(out.stdout.strip().splitlines()[-1])
    return official


def run_set(name: str, frames: int, tmp: Path, devkit: str | None, devkit_python: str | None) -> None:
    method, class_map = LABELING_METHODS.get("robust")(), ClassMap()
    config, names = method.config(None, None, None), class_map.names_by_id()
    folders = {kind: tmp / f"{name}_{kind}" for kind in ("truth", "fit", "baseline")}
    for folder in folders.values():
        folder.mkdir()
    errors = {"fit": [], "baseline": []}
    ids, seconds = [], 0.0
    for count, (frame, masks) in enumerate(frames_of(name, frames, tmp)):
        frame_id = f"{count:06d}"
        ids.append(frame_id)
        rig, camera = frame.rig, frame.rig.camera
        image_size = (int(masks.size[1]), int(masks.size[0]))
        truth = [level_box(b, k + 1) for k, b in enumerate(frame.boxes)]
        (folders["truth"] / f"{frame_id}.txt").write_text("".join(line + "\n" for line in truth_lines(frame, image_size)))
        labels = method.label(frame, masks, config, class_map)
        instance = labels.instance_id.astype(np.int64)
        classes = instance_class_names(labels.class_id, instance, names)
        owner = boxes_truth(frame, 0.25)  # the true box each point lies in (k + 1)
        for kind in ("fit", "baseline"):
            start = time.perf_counter()
            boxes = frame_boxes(frame.scan.xyz_radar_m, instance, classes, masks, image_size, camera.camera_matrix, camera.dist_coeffs,
                                rig.T_cam_radar, baseline=kind == "baseline")
            seconds += (time.perf_counter() - start) if kind == "fit" else 0.0
            lines = [kitti_box_line(b, rig.T_cam_radar, camera.camera_matrix, camera.dist_coeffs, image_size) for b in boxes]
            (folders[kind] / f"{frame_id}.txt").write_text("".join(line + "\n" for line in lines))
            for box in boxes:
                inside = owner[instance == box.instance_id]
                inside = inside[inside > 0]
                if not len(inside):
                    continue
                t = truth[int(np.bincount(inside).argmax()) - 1]
                errors[kind].append((np.linalg.norm(t.centre_m[:2]), np.linalg.norm(box.centre_m[:2] - t.centre_m[:2]),
                                     100 * np.mean(np.abs(box.size_m - t.size_m) / t.size_m),
                                     abs(np.degrees(wrap_angle(2 * (box.yaw_rad - t.yaw_rad)) / 2)), t.class_name))
    if not ids:
        print(f"## {name}: no frames (data missing), skipped\n")
        return
    read = {kind: [FrameBoxes.from_rows(read_kitti_rows(folder / f"{f}.txt")) for f in ids] for kind, folder in folders.items()}
    official = _devkit_ap(devkit, devkit_python, folders, ("fit", "baseline"), ids)
    print(f"## {name}: {len(ids)} frames, {sum(len(f.types) for f in read['truth'])} true boxes; fit {1000 * seconds / len(ids):.1f} ms per frame")
    print()
    print("| area | class | counted true boxes | metric | caal | baseline | caal - baseline | devkit: caal | devkit: baseline | caal's AP = devkit's |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for area, flt in (("entire_area", Filter()), ("roi", Filter(corridor=CORRIDOR))):
        for cls, threshold in EVALUATED:
            for metric, kind in (("BEV AP", "bev"), ("3D AP", "3d")):
                ours = {k: average_precision(read["truth"], read[k], cls, threshold, kind, flt) for k in ("fit", "baseline")}
                key = f"{cls}_{kind}_all"
                dev = {k: official[k][area][key] for k in official}
                same = "—" if not dev else ("yes" if all(abs(dev[k] - ours[k][0]) < 1e-6 for k in dev) else
                                             f"NO ({', '.join(f'{k} {dev[k]:.2f}' for k in dev)})")
                print(f"| {'entire' if area == 'entire_area' else 'corridor'} | {cls} | {ours['fit'][1]} | {metric} | {ours['fit'][0]:.1f} | "
                      f"{ours['baseline'][0]:.1f} | {ours['fit'][0] - ours['baseline'][0]:+.1f} | "
                      f"{dev.get('fit', float('nan')):.1f} | {dev.get('baseline', float('nan')):.1f} | {same} |")
    print()
    print("| class | range band | boxes | centre error m: caal | baseline | size error %: caal | baseline | yaw error deg: caal | baseline |")
    print("|---|---|---|---|---|---|---|---|---|")
    for cls in ("car", "van", "pedestrian", "cyclist", "truck"):
        for low, high in BANDS:
            rows = {k: np.array([e[1:4] for e in v if e[4] == cls and low <= e[0] < high]).reshape(-1, 3) for k, v in errors.items()}
            if not len(rows["fit"]):
                continue
            f, b = np.median(rows["fit"], axis=0), np.median(rows["baseline"], axis=0)
            print(f"| {cls} | {low}-{high if np.isfinite(high) else ''} m | {len(rows['fit'])} | {f[0]:.2f} | {b[0]:.2f} | {f[1]:.0f} | {b[1]:.0f} | {f[2]:.1f} | {b[2]:.1f} |")
    print()


def run_drives(seeds: list[int], seconds: float, tmp: Path, devkit: str | None, devkit_python: str | None) -> None:
    """Simulated drives as bags, labeled with ``--fit-boxes`` per frame and along the tracks (``--tracks --fit-boxes``):
    AP against the drives' true boxes (those in front of the camera whose centre projects into the image) and how
    much one object's box length varies over its frames."""
    from caal.cli import main as caal
    from caal.io.boxes import Box3D
    from caal.io.extrinsics import read_rig_calibration

    folders = {kind: tmp / f"drive_{kind}" for kind in ("truth", "per_frame", "tracks")}
    for folder in folders.values():
        folder.mkdir()
    ids, lengths = [], {"per_frame": {}, "tracks": {}}
    for seed in seeds:
        bag, sim = tmp / f"drive{seed}.mcap", tmp / f"drive{seed}"
        with contextlib.redirect_stdout(io.StringIO()):
            caal(["simulate", "drive", "--bag", str(bag), "--out", str(sim), "--seconds", str(seconds), "--seed", str(seed), "--quiet"])
            for kind, flags in (("per_frame", []), ("tracks", ["--tracks"])):
                caal(["label", str(bag), "--masks", str(sim / "masks"), "--calibration", str(sim / "calibration"), "--out", str(tmp / f"{kind}{seed}"),
                      "--quiet", "--fit-boxes", *flags])
        rig = read_rig_calibration(sim / "calibration")
        camera = rig.camera
        image_size = camera.size
        for truth_path in sorted((sim / "truth" / "boxes").glob("*.json")):
            stamp = truth_path.stem
            frame_id = f"{seed}_{stamp}"
            objects = json.loads(truth_path.read_text())
            boxes = [Box3D(np.array(o["center_m"]), np.array(o["size_m"]), np.array(o["rotation"]), o["class"]) for o in objects]
            centres_cam = np.array([rig.T_cam_radar[:3, :3] @ b.center_m + rig.T_cam_radar[:3, 3] for b in boxes]).reshape(-1, 3)
            keep = []
            for b, c in zip(boxes, centres_cam):
                if c[2] > 1.0:
                    u, v = camera.project(c[None])[0]
                    keep.append(0 <= u < image_size[0] and 0 <= v < image_size[1])
                else:
                    keep.append(False)
            lines = [kitti_box_line(level_box(b, k + 1), rig.T_cam_radar, camera.camera_matrix, camera.dist_coeffs, image_size)
                     for k, (b, kept) in enumerate(zip(boxes, keep)) if kept]
            (folders["truth"] / f"{frame_id}.txt").write_text("".join(line + "\n" for line in lines))
            for kind in ("per_frame", "tracks"):
                written = tmp / f"{kind}{seed}" / "boxes" / f"{stamp}.txt"
                (folders[kind] / f"{frame_id}.txt").write_text(written.read_text() if written.exists() else "")
                box_json = tmp / f"{kind}{seed}" / "boxes" / f"{stamp}.json"
                if box_json.exists():
                    truth_tracks = _instances(sim / "truth" / f"{stamp}.label")
                    instance = _instances(tmp / f"{kind}{seed}" / f"{stamp}.label")
                    for box in json.loads(box_json.read_text())["boxes"]:
                        # the true object of the box: the truth's track id most of its instance's points carry
                        owners = truth_tracks[instance == box["instance_id"]]
                        owners = owners[owners > 0]
                        if len(owners):
                            lengths[kind].setdefault((seed, int(np.bincount(owners).argmax())), []).append(box["size_m"][0])
            ids.append(frame_id)
    read = {kind: [FrameBoxes.from_rows(read_kitti_rows(folder / f"{f}.txt")) for f in ids] for kind, folder in folders.items()}
    print(f"## drives: {len(seeds)} simulated drives (seeds {seeds[0]}-{seeds[-1]}, {seconds:g} s, 13 Hz), {len(ids)} scans, "
          f"{sum(len(f.types) for f in read['truth'])} true boxes in view")
    print()
    official = _devkit_ap(devkit, devkit_python, folders, ("per_frame", "tracks"), ids)
    print("| area | class | counted true boxes | metric | per frame | along the tracks | tracks - per frame | caal's AP = devkit's |")
    print("|---|---|---|---|---|---|---|---|")
    for area, flt in (("entire_area", Filter()), ("roi", Filter(corridor=CORRIDOR))):
        for cls, threshold in EVALUATED:
            for metric, kind in (("BEV AP", "bev"), ("3D AP", "3d")):
                per, counted = average_precision(read["truth"], read["per_frame"], cls, threshold, kind, flt)
                along, _ = average_precision(read["truth"], read["tracks"], cls, threshold, kind, flt)
                dev = {k: official[k][area][f"{cls}_{kind}_all"] for k in official}
                same = "—" if not dev else "yes" if abs(dev["per_frame"] - per) < 1e-6 and abs(dev["tracks"] - along) < 1e-6 else \
                    f"NO (devkit {dev['per_frame']:.2f}, {dev['tracks']:.2f})"
                print(f"| {'entire' if area == 'entire_area' else 'corridor'} | {cls} | {counted} | {metric} | {per:.1f} | {along:.1f} | {along - per:+.1f} | {same} |")
    print()
    for kind, title in (("per_frame", "per frame"), ("tracks", "along the tracks")):
        spread = [np.std(v) for v in lengths[kind].values() if len(v) >= 5]
        print(f"one object's box length over its frames ({title}): std median {np.median(spread):.2f} m over {len(spread)} objects seen in 5+ frames")
    print()


def _instances(path: Path) -> np.ndarray:
    """(N,) a .label file's instance field (in the simulated drive's truth: the true track id per point)."""
    return (np.fromfile(path, dtype="<u4") >> 16).astype(np.int64)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sets", default="sim,astyx_more,vod,aimotive,aimotive_vans", help=f"comma-separated from {', '.join([*SIM, *REAL])}")
    parser.add_argument("--frames", type=int, default=200, help="frames of a simulated set")
    parser.add_argument("--drives", type=int, default=0, help="also this many simulated drives (seeds 400, 401, ...): boxes per frame and along the tracks")
    parser.add_argument("--seconds", type=float, default=20.0, help="length of a simulated drive")
    parser.add_argument("--devkit", help="a checkout of github.com/tudelft-iv/view-of-delft-dataset: its evaluation scores the same files")
    parser.add_argument("--devkit-python", help="a Python with the devkit's dependencies (numba); default: this one")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        for name in filter(None, args.sets.split(",")):
            run_set(name.strip(), args.frames, Path(tmp), args.devkit, args.devkit_python)
        if args.drives:
            run_drives(list(range(400, 400 + args.drives)), args.seconds, Path(tmp), args.devkit, args.devkit_python)


if __name__ == "__main__":
    main()
