"""The robust labeling method against the paper's on real frames with segmenter-like masks, and on the simulator.

Real frames: ../shared/data (View-of-Delft, Astyx, Astyx extra, aiMotive). They ship no masks, so two kinds are
made from the real images (caal.segmentation.silhouettes):

- ``silhouette``: GrabCut cut-outs seeded by each projected 3D box (hull = probable object, its core = object);
- ``perturbed``: those with a segmenter's errors (edges moved, shifts, merged neighbours, missed and false
  instances, random scores; seeded per frame).

Truth: radar points inside a 3D box grown by 0.25 m. **Tuning** used the even-numbered frames of astyx_extra
(24 frames); every table here is on the **rest** (the other real frames, astyx_more's 96 among them), unless it
says otherwise. Figures as ``caal evaluate`` defines them: panoptic quality (PQ, SQ, RQ over the object
classes, every true instance counts), the mean IoU over all true instances (a missed one 0), instance recall
and precision (matches at IoU > 0.5), then the older point accuracy (PA) and matched-pair mIoU. Also: the same on simulated frames, the ablation of robust's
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

from caal.io.masks import masks_from_entries
from caal.labeling.batch import boxes_truth
from caal.labeling.classes import ClassMap
from caal.labeling.methods import LABELING_METHODS
from caal.labeling.robust import FEATURES, assign_robust, confidence_of
from caal.metrics import LabelingScores, PanopticScores, correct_points, reliability
from caal.segmentation.silhouettes import id_map_entries, perturb_silhouettes, silhouette_id_map
from caal.sources import open_source
from caal.viz import reliability_png

SETS = {
    "vod": (Path("vod") / "radar" / "training", "vod"),
    "astyx": (Path("astyx"), "astyx"),
    "astyx_extra": (Path("astyx_extra"), "astyx"),
    "astyx_more": (Path("astyx_more"), "astyx"),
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
    names = {int(k): v for k, v in json.loads((folder / "truth" / "classes.json").read_text()).items()}
    lookup = np.array([0 if k == 0 else CLASS_MAP.class_id(names[k]) for k in range(max(names) + 1)], dtype=np.int64)
    items = []
    for index, (frame_id, frame) in enumerate(source.read_frames(source.frame_ids())):
        entries = json.loads((folder / "masks" / f"{frame.image_id}.json").read_text())
        classes, instance = read_label_file(folder / "truth" / f"{frame_id}.label", frame.num_points)
        items.append(("sim", index, frame, {"simulated": entries}, (lookup[classes], instance.astype(np.int64))))
    return items


CLASS_MAP = ClassMap()


def box_classes(frame, instance: np.ndarray) -> np.ndarray:
    """(N,) class id (caal's map) of box truth ``instance`` (N,) (box k + 1)."""
    return np.concatenate([[0], CLASS_MAP.class_ids([box.label for box in frame.boxes])]).astype(np.int64)[instance]


def score(items, kind: str, method: str, preset: str | None, truth_of) -> tuple[dict, float]:
    """Scores over ``items`` (the point figures, and the panoptic ones under ``panoptic``) and the labeling
    time per frame (ms). ``truth_of(item)``: (class (N,), instance (N,))."""
    labeling = LABELING_METHODS.get(method)()
    config = labeling.config(preset)
    scores, elapsed = LabelingScores(), 0.0
    names = CLASS_MAP.names_by_id()
    panoptic = PanopticScores(max(names) + 1)
    for item in items:
        frame, entries = item[2], item[3]
        masks = masks_from_entries(entries[kind], frame.image_size)
        start = time.perf_counter()
        labels = labeling.label(frame, masks, config, CLASS_MAP)
        elapsed += time.perf_counter() - start
        true_class, truth = truth_of(item)
        scores.add(labels.instance_id.astype(np.int64), truth, labels.valid)
        v = labels.valid
        panoptic.add(labels.class_id[v], labels.instance_id.astype(np.int64)[v], true_class[v], truth[v], np.linalg.norm(frame.scan.xyz_radar_m[v], axis=1))
    return scores.summary() | {"panoptic": panoptic.summary(names)}, 1000 * elapsed / max(len(items), 1)


def _p(value) -> str:
    return f"{100 * value:.1f}" if np.isfinite(value) else "-"


def comparison_table(items, kind: str, truth_of, breakdown: bool = True) -> str:
    rows = ["| method | PQ | SQ | RQ | mIoU, all true instances | instance recall | instance precision | point PA | matched-pair mIoU | ms / frame |",
            "|---|---|---|---|---|---|---|---|---|---|"]
    timings, summaries = {}, {}
    paper = {preset: score(items, kind, "paper", preset, truth_of) for preset in LABELING_METHODS.get("paper").presets}
    best = max((p for p in paper if p not in ("A0", "full")), key=lambda p: paper[p][0]["panoptic"]["PQ"])
    for title, method, preset in (("paper A0", "paper", "A0"), ("paper full", "paper", "full"), (f"paper {best} (best other row by PQ)", "paper", best),
                                  ("robust", "robust", None)):
        summary, ms = paper[preset] if method == "paper" else score(items, kind, method, preset, truth_of)
        timings[title], summaries[title] = ms, summary
        q = summary["panoptic"]
        rows.append(f"| {title} | {_p(q['PQ'])} | {_p(q['SQ'])} | {_p(q['RQ'])} | {_p(q['mIoU_all'])} | {_p(q['instance_recall'])} | "
                    f"{_p(q['instance_precision'])} | {_p(summary['PA'])} | {_p(summary['mIoU'])} | {ms:.2f} |")
    text = "\n".join(rows) + f"\n\n{summaries['robust']['panoptic']['true_instances']} true instances; robust / paper full time: {timings['robust'] / timings['paper full']:.2f}x"
    if breakdown:
        text += "\n\nper class and range band, PQ / mIoU over all true instances (instances), paper full -> robust:\n\n| class / range | paper full | robust |\n|---|---|---|"
        full, robust = summaries["paper full"]["panoptic"], summaries["robust"]["panoptic"]
        for group in ("per_class", "per_range"):
            for name in robust[group]:
                if name == "background":
                    continue
                cells = [f"{_p(r[group][name]['PQ'])} / {_p(r[group][name]['mIoU_all'])} ({r[group][name]['instances']})" if name in r[group] else "-"
                         for r in (full, robust)]
                text += f"\n| {name} | {cells[0]} | {cells[1]} |"
    return text


def panoptic_ablation(results: dict) -> str:
    """Robust's presets by the panoptic figures, each with its change against the whole method."""
    labeling = LABELING_METHODS.get("robust")
    base = results[labeling.ablation_base]["panoptic"]
    keys = ("PQ", "mIoU_all", "instance_recall", "instance_precision")
    lines = ["| configuration | PQ | mIoU, all true instances | instance recall | instance precision | point PA |", "|---|---|---|---|---|---|"]
    for name, summary in results.items():
        q = summary["panoptic"]
        cells = [_p(q[k]) + ("" if name == labeling.ablation_base else f" ({100 * (q[k] - base[k]):+.1f})") for k in keys]
        lines.append(f"| {labeling.titles.get(name, name)} | {' | '.join(cells)} | {_p(summary['PA'])} |")
    return "\n".join(lines)


def confidence_samples(items, kinds, truth_of):
    """(features, labelled, correct) over the points of ``items`` in the image (correct: its label is right)."""
    labeling = LABELING_METHODS.get("robust")()
    config = labeling.config()
    features, labelled, correct = [], [], []
    for item in items:
        frame = item[2]
        truth = truth_of(item)[1]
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
    outside = np.concatenate([truth_of(item)[1][~_in_image(item[2], item[3][KINDS[0]])] == 0 for item in items])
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
        box_truth = {key: (box_classes(item[2], box_truth[key]), box_truth[key]) for item in items for key in [id(item[2])]}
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
        print("| set | frames | PQ | mIoU, all true instances | instance recall | instance precision |\n|---|---|---|---|---|---|")
        for name in sets:
            group = [item for item in held_out if item[0] == name]
            paper_scores, robust_scores = (score(group, "silhouette", method, preset, real_truth)[0]["panoptic"] for method, preset in (("paper", "full"), ("robust", None)))
            cells = [f"{_p(paper_scores[key])} -> {_p(robust_scores[key])}" for key in ("PQ", "mIoU_all", "instance_recall", "instance_precision")]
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
            print(panoptic_ablation(results))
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
