"""The robust labeling method against the paper's on real frames with segmenter-like masks, and on the simulator.

Real frames: ../shared/data (View-of-Delft, Astyx, Astyx extra, aiMotive). They ship no masks, so two kinds are
made from the real images (caal.segmentation.silhouettes):

- ``silhouette``: GrabCut cut-outs seeded by each projected 3D box (hull = probable object, its core = object);
- ``perturbed``: those with a segmenter's errors (edges moved, shifts, merged neighbours, missed and false
  instances, random scores; seeded per frame).

Truth: radar points inside a 3D box grown by 0.25 m. **Tuning** used the even-numbered frames of astyx_extra
(24 frames); every table here is on the **rest** (48 real frames), unless it says otherwise. PA, mIoU,
precision and recall as ``caal evaluate`` defines them; precision and recall count a point only when its
instance is right (instance precision / recall). Also: the same on simulated frames, the ablation of robust's
parts, the confidence's reliability (expected calibration error, a diagram), and the time per frame.

    python benchmarks/labeling_robust.py [--data ../shared/data] [--cache DIR] [--sim-frames 200] [--out DIR]
    python benchmarks/labeling_robust.py --fit-confidence     # refit the confidence model on the tuning frames
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from caal.cli import ablation_table
from caal.io.masks import masks_from_entries
from caal.labeling.batch import boxes_truth
from caal.labeling.classes import ClassMap
from caal.labeling.methods import LABELING_METHODS
from caal.labeling.robust import FEATURES, assign_robust, confidence_of
from caal.metrics import LabelingScores, correct_points, reliability
from caal.segmentation.silhouettes import id_map_entries, perturb_silhouettes, silhouette_id_map
from caal.sources import open_source
from caal.viz import reliability_png

SETS = {
    "vod": (Path("vod") / "radar" / "training", "vod"),
    "astyx": (Path("astyx"), "astyx"),
    "astyx_extra": (Path("astyx_extra"), "astyx"),
    "aimotive": (Path("aimotive"), "aimotive"),
}
KINDS = ("silhouette", "perturbed")
MARGIN_M = 0.25


def is_tuning(set_name: str, index: int) -> bool:
    return set_name == "astyx_extra" and index % 2 == 0


def real_frames(data: Path, cache: Path):
    """[(set, index, frame, {kind: masks entries})] for every real frame; masks cached under ``cache``."""
    items = []
    for name, (sub, fmt) in SETS.items():
        root = data / sub
        if not root.is_dir():
            print(f"{name}: {root} missing, skipped", file=sys.stderr)
            continue
        source = open_source(root, fmt)
        for index, (frame_id, frame) in enumerate(source.read_frames(source.frame_ids())):
            entries = {}
            for kind in KINDS:
                path = cache / name / kind / f"{frame.image_id}.json"
                if path.exists():
                    entries[kind] = json.loads(path.read_text())
            if len(entries) < len(KINDS):
                id_map = silhouette_id_map(frame, frame.image.bgr(), seed=index)
                labels = {k + 1: box.label for k, box in enumerate(frame.boxes)}
                entries = {"silhouette": id_map_entries(id_map, labels),
                           "perturbed": perturb_silhouettes(id_map, labels, np.random.default_rng(1000 + index))}
                for kind in KINDS:
                    path = cache / name / kind / f"{frame.image_id}.json"
                    path.parent.mkdir(parents=True, exist_ok=True)
                    path.write_text(json.dumps(entries[kind]))
            frame.image = None
            items.append((name, index, frame, entries))
    return items


def simulated_frames(count: int, folder: Path):
    from caal.sim.labeling_scene import LabelingSceneSpec, simulate_labeling_dataset
    from caal.io.labels import read_label_file

    simulate_labeling_dataset(folder, seed=11, spec=LabelingSceneSpec(num_frames=count), progress=False)
    source = open_source(folder, "vod")
    items = []
    for index, (frame_id, frame) in enumerate(source.read_frames(source.frame_ids())):
        entries = json.loads((folder / "masks" / f"{frame.image_id}.json").read_text())
        truth = read_label_file(folder / "truth" / f"{frame_id}.label", frame.num_points)[1].astype(np.int64)
        items.append(("sim", index, frame, {"simulated": entries}, truth))
    return items


def score(items, kind: str, method: str, preset: str | None, truth_of) -> tuple[dict, float]:
    """Scores over ``items`` and the labeling time per frame (ms)."""
    labeling = LABELING_METHODS.get(method)()
    config = labeling.config(preset)
    scores, elapsed = LabelingScores(), 0.0
    class_map = ClassMap()
    for item in items:
        frame, entries = item[2], item[3]
        masks = masks_from_entries(entries[kind], frame.image_size)
        start = time.perf_counter()
        labels = labeling.label(frame, masks, config, class_map)
        elapsed += time.perf_counter() - start
        scores.add(labels.instance_id.astype(np.int64), truth_of(item), labels.valid)
    return scores.summary(), 1000 * elapsed / max(len(items), 1)


def comparison_table(items, kind: str, truth_of) -> str:
    rows = ["| method | PA (%) | mIoU (%) | instance precision (%) | instance recall (%) | ms / frame |", "|---|---|---|---|---|---|"]
    timings = {}
    paper = {preset: score(items, kind, "paper", preset, truth_of) for preset in LABELING_METHODS.get("paper").presets}
    best = max((p for p in paper if p not in ("A0", "full")), key=lambda p: paper[p][0]["mIoU"])
    for title, method, preset in (("paper A0", "paper", "A0"), ("paper full", "paper", "full"), (f"paper {best} (best other row)", "paper", best),
                                  ("robust", "robust", None)):
        summary, ms = paper[preset] if method == "paper" else score(items, kind, method, preset, truth_of)
        timings[title] = ms
        rows.append(f"| {title} | {100 * summary['PA']:.1f} | {100 * summary['mIoU']:.1f} | {100 * summary['precision']:.1f} | "
                    f"{100 * summary['recall']:.1f} | {ms:.2f} |")
    return "\n".join(rows) + f"\n\nrobust / paper full time: {timings['robust'] / timings['paper full']:.2f}x"


def confidence_samples(items, kinds, truth_of):
    """(features, labelled, correct) over the points of ``items`` in the image (correct: its label is right)."""
    labeling = LABELING_METHODS.get("robust")()
    config = labeling.config()
    features, labelled, correct = [], [], []
    for item in items:
        frame = item[2]
        truth = truth_of(item)
        for kind in kinds:
            masks = masks_from_entries(item[3][kind], frame.image_size)
            assignment = assign_robust(frame, masks, config)
            pred = np.zeros(frame.num_points, dtype=np.int64)
            has = assignment.instance_index >= 0
            pred[has] = masks.ids[assignment.instance_index[has]]
            valid = assignment.valid  # scored points only, as caal evaluate scores them
            features.append(assignment.features[valid])
            labelled.append(has[valid])
            correct.append(correct_points(pred[valid], truth[valid]))
    return np.vstack(features), np.concatenate(labelled), np.concatenate(correct)


def fit_confidence(items, truth_of) -> None:
    """Print the confidence model fitted on ``items`` (paste into caal/labeling/robust.py)."""
    from sklearn.linear_model import LogisticRegression

    features, labelled, correct = confidence_samples(items, KINDS, truth_of)
    for name, rows in (("CONFIDENCE_LABELED", labelled), ("CONFIDENCE_UNLABELED", ~labelled)):
        model = LogisticRegression(C=10.0, max_iter=5000).fit(features[rows], correct[rows])
        coefficients = np.concatenate([model.intercept_, model.coef_[0]])
        print(f"{name} = np.array([{', '.join(f'{c:.4f}' for c in coefficients)}])  # {rows.sum()} points, {100 * correct[rows].mean():.1f} % right")
    outside = np.concatenate([truth_of(item)[~_in_image(item[2], item[3][KINDS[0]])] == 0 for item in items])
    print(f"CONFIDENCE_OUT_OF_IMAGE = {outside.mean():.4f}  # {len(outside)} points outside the image")


def _in_image(frame, entries) -> np.ndarray:
    from caal.labeling.association import project_to_image
    from caal.labeling.pipeline import check_mask_size

    size = check_mask_size(frame, masks_from_entries(entries, frame.image_size))
    return project_to_image(frame.scan.xyz_radar_m, frame.rig.T_cam_radar, frame.rig.camera, size)[2]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default=str(Path(__file__).resolve().parents[1].parent / "shared" / "data"))
    parser.add_argument("--cache", help="folder to keep the generated masks in (reruns skip GrabCut)")
    parser.add_argument("--sim-frames", type=int, default=200)
    parser.add_argument("--out", default="benchmarks_out", help="folder for reliability.png (default ./benchmarks_out)")
    parser.add_argument("--fit-confidence", action="store_true", help="print confidence coefficients fitted on the tuning frames, then stop")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="caal_robust_") as tmp:
        cache = Path(args.cache) if args.cache else Path(tmp) / "masks"
        items = real_frames(Path(args.data), cache)
        tune = [item for item in items if is_tuning(item[0], item[1])]
        held_out = [item for item in items if not is_tuning(item[0], item[1])]
        box_truth = {id(item[2]): boxes_truth(item[2], MARGIN_M) for item in items}
        real_truth = lambda item: box_truth[id(item[2])]  # noqa: E731
        if args.fit_confidence:
            fit_confidence(tune, real_truth)
            return 0
        sets = sorted({item[0] for item in held_out})
        print(f"# Robust vs paper labeling\n\nheld-out real frames: {len(held_out)} ({', '.join(f'{s} {sum(i[0] == s for i in held_out)}' for s in sets)}); "
              f"tuning frames (not scored): {len(tune)} (astyx_extra, even); truth = inside a 3D box + {MARGIN_M} m\n")
        for kind in KINDS:
            print(f"## Real frames, {kind} masks\n")
            print(comparison_table(held_out, kind, real_truth))
            print()
        print("## Per data set (held-out frames, silhouette masks): paper full -> robust\n")
        print("| set | frames | PA (%) | mIoU (%) | instance precision (%) | instance recall (%) |\n|---|---|---|---|---|---|")
        for name in sets:
            group = [item for item in held_out if item[0] == name]
            paper_scores, robust_scores = (score(group, "silhouette", method, preset, real_truth)[0] for method, preset in (("paper", "full"), ("robust", None)))
            cells = [f"{100 * paper_scores[key]:.1f} -> {100 * robust_scores[key]:.1f}" for key in ("PA", "mIoU", "precision", "recall")]
            print(f"| {name} | {len(group)} | {' | '.join(cells)} |")
        print()
        sim = simulated_frames(args.sim_frames, Path(tmp) / "sim")
        sim_truth = lambda item: item[4]  # noqa: E731
        print(f"## Simulated frames ({args.sim_frames}, seed 11, the simulator's masks and per-point truth)\n")
        print(comparison_table(sim, "simulated", sim_truth))
        print()
        labeling = LABELING_METHODS.get("robust")
        for title, group, kind, truth_of in (("real held-out frames, silhouette masks", held_out, "silhouette", real_truth),
                                             ("simulated frames", sim, "simulated", sim_truth)):
            print(f"## Ablation of robust's parts ({title}); (change) against the whole method\n")
            results = {name: score(group, kind, "robust", name, truth_of)[0] for name in labeling.presets}
            print(ablation_table(results, "robust"))
            print()
        print("## Confidence (points in the image: held-out real frames, both mask kinds; simulated frames)\n")
        curves = {}
        for title, group, kinds, truth_of in (("real", held_out, KINDS, real_truth), ("simulated", sim, ("simulated",), sim_truth)):
            features, labelled, correct = confidence_samples(group, kinds, truth_of)
            confidence = confidence_of(features, labelled, np.ones(len(labelled), dtype=bool))
            rows, ece = reliability(confidence, correct)
            curves[title] = (rows, ece)
            sure = confidence >= 0.9
            print(f"{title}: {len(confidence)} points, expected calibration error {100 * ece:.2f} %; confidence >= 0.9: "
                  f"{sure.sum()} points ({100 * sure.mean():.0f} %), right {100 * correct[sure].mean():.1f} %")
            print("| confidence | points | mean confidence | right |\n|---|---|---|---|")
            for low, high, count, mean, accuracy in rows:
                print(f"| {low:.1f}-{high:.1f} | {count} | {mean:.3f} | {accuracy:.3f} |")
            print()
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "reliability.png").write_bytes(reliability_png(curves))
        print(f"reliability diagram: {out / 'reliability.png'} (features: {', '.join(FEATURES)})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
