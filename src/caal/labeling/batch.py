"""Whole-dataset labeling, evaluation and ablation; a bad frame is recorded and skipped, never fatal."""

from __future__ import annotations

import json
import re
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from caal.config import PRESETS, LabelingConfig, apply_overrides
from caal.errors import CaalError
from caal.io.atomic import write_text_atomic
from caal.io.datasets import RadarFrame, open_dataset
from caal.io.labels import read_label_file, sidecar, write_classes_json, write_label_file
from caal.io.masks import read_frame_masks
from caal.labeling.pipeline import label_frame
from caal.metrics import LabelingScores

_LABEL_RE = re.compile(r'"label"\s*:\s*"((?:[^"\\]|\\.)*)"')


@dataclass
class BatchReport:
    done: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)


def collect_class_ids(masks_dir: Path, frame_ids: list[str]) -> dict[str, int]:
    """Class name -> id (1..K, sorted names) over every frame's masks; a cheap text scan, no JSON parse."""
    names: set[str] = set()
    for frame_id in frame_ids:
        path = masks_dir / f"{frame_id}.json"
        try:
            names.update(json.loads(f'"{m}"') for m in _LABEL_RE.findall(path.read_text(encoding="utf-8")))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError):
            continue  # the frame itself will report the problem
    return {name: k for k, name in enumerate(sorted(names), start=1)}


def boxes_truth(frame: RadarFrame, margin_m: float) -> np.ndarray:
    """Truth instance per point (N,) from the frame's 3D boxes: inside box k (grown by margin) -> k + 1."""
    truth = np.zeros(frame.num_points, dtype=np.int64)
    for k, box in enumerate(frame.boxes):
        inside = box.contains(frame.xyz_radar_m, margin_m) & (truth == 0)
        truth[inside] = k + 1
    return truth


def _label_chunk(args) -> tuple[list[str], dict[str, str]]:
    root, fmt, labels_dir, masks_dir, out_dir, config, class_ids, frame_ids = args
    reader = open_dataset(root, fmt, labels_dir)
    done, failed = [], {}
    for frame_id in frame_ids:
        try:
            frame = reader.read(frame_id)
            masks = read_frame_masks(masks_dir, frame_id, frame.image_size)
            labels = label_frame(frame, masks, config, class_ids)
            write_label_file(Path(out_dir) / f"{frame_id}.label", labels.packed())
            write_text_atomic(Path(out_dir) / f"{frame_id}.json", json.dumps(sidecar(labels, masks), indent=1) + "\n")
            done.append(frame_id)
        except CaalError as exc:
            failed[frame_id] = str(exc)
    return done, failed


def _chunks(items: list[str], size: int) -> list[list[str]]:
    return [items[i : i + size] for i in range(0, len(items), size)]


def label_dataset(
    root: str | Path,
    fmt: str,
    masks_dir: str | Path,
    out_dir: str | Path,
    config: LabelingConfig,
    workers: int = 1,
    progress: bool = True,
    labels_dir: str | Path | None = None,
) -> BatchReport:
    """Label every frame; writes ``<id>.label``, ``<id>.json`` sidecars and ``classes.json`` into ``out_dir``."""
    reader = open_dataset(root, fmt, labels_dir)
    masks_dir, out_dir = Path(masks_dir), Path(out_dir)
    if not masks_dir.is_dir():
        raise CaalError("masks folder not found", masks_dir)
    frame_ids = reader.frame_ids()
    if not frame_ids:
        raise CaalError("no frames found", root)
    class_ids = collect_class_ids(masks_dir, frame_ids)
    out_dir.mkdir(parents=True, exist_ok=True)
    write_classes_json(out_dir / "classes.json", class_ids)
    report = BatchReport()
    chunk_size = max(1, min(64, len(frame_ids) // (4 * max(workers, 1)) or 1))
    jobs = [(str(root), fmt, labels_dir, str(masks_dir), str(out_dir), config, class_ids, chunk) for chunk in _chunks(frame_ids, chunk_size)]
    with tqdm(total=len(frame_ids), desc="label", unit="frame", disable=None if progress else True, leave=False) as bar:
        if workers > 1:
            with ProcessPoolExecutor(workers) as pool:
                for done, failed in pool.map(_label_chunk, jobs):
                    report.done += done
                    report.failed.update(failed)
                    bar.update(len(done) + len(failed))
        else:
            for job in jobs:
                done, failed = _label_chunk(job)
                report.done += done
                report.failed.update(failed)
                bar.update(len(done) + len(failed))
    return report


def _truth_for(frame: RadarFrame, truth_dir: Path | None, margin_m: float) -> np.ndarray:
    if truth_dir is not None:
        _, instance = read_label_file(truth_dir / f"{frame.frame_id}.label", frame.num_points)
        return instance.astype(np.int64)
    return boxes_truth(frame, margin_m)


def _ablate_chunk(args):
    root, fmt, labels_dir, masks_dir, truth_dir, margin_m, configs, frame_ids = args
    reader = open_dataset(root, fmt, labels_dir)
    scores = {name: LabelingScores() for name in configs}
    failed = {}
    class_ids = {}
    for frame_id in frame_ids:
        try:
            frame = reader.read(frame_id)
            masks = read_frame_masks(masks_dir, frame_id, frame.image_size)
            truth = _truth_for(frame, None if truth_dir is None else Path(truth_dir), margin_m)
            for label in masks.labels:
                class_ids.setdefault(label, len(class_ids) + 1)
            for name, config in configs.items():
                labels = label_frame(frame, masks, config, class_ids)
                scores[name].add(labels.instance_id.astype(np.int64), truth, labels.valid)
        except CaalError as exc:
            failed[frame_id] = str(exc)
    return scores, failed


def _merge(total: LabelingScores, part: LabelingScores) -> None:
    total.correct += part.correct
    total.correct_objects += part.correct_objects
    total.annotated += part.annotated
    total.predicted += part.predicted
    total.truth += part.truth
    total.true_instances += part.true_instances
    total.ious += part.ious


def ablate(
    root: str | Path,
    fmt: str,
    masks_dir: str | Path,
    truth_dir: str | Path | None = None,
    base: LabelingConfig | None = None,
    presets: list[str] | None = None,
    box_margin_m: float = 0.25,
    workers: int = 1,
    progress: bool = True,
    labels_dir: str | Path | None = None,
) -> tuple[dict[str, dict], BatchReport]:
    """Scores of each Table IV preset on one dataset (frames read once, every preset run on each)."""
    base = base or LabelingConfig()
    presets = presets or list(PRESETS)
    configs = {name: apply_overrides(base, PRESETS[name], f"preset {name}") for name in presets}
    reader = open_dataset(root, fmt, labels_dir)
    frame_ids = reader.frame_ids()
    if not frame_ids:
        raise CaalError("no frames found", root)
    totals = {name: LabelingScores() for name in presets}
    report = BatchReport()
    jobs = [
        (str(root), fmt, labels_dir, str(masks_dir), None if truth_dir is None else str(truth_dir), box_margin_m, configs, chunk)
        for chunk in _chunks(frame_ids, max(1, min(50, len(frame_ids) // (4 * max(workers, 1)) or 1)))
    ]
    with tqdm(total=len(frame_ids), desc="ablate", unit="frame", disable=None if progress else True, leave=False) as bar:
        results = ProcessPoolExecutor(workers).map(_ablate_chunk, jobs) if workers > 1 else map(_ablate_chunk, jobs)
        for (scores, failed), job in zip(results, jobs):
            for name in presets:
                _merge(totals[name], scores[name])
            report.failed.update(failed)
            report.done += [f for f in job[-1] if f not in failed]
            bar.update(len(job[-1]))
    return {name: totals[name].summary() for name in presets}, report


def evaluate_labels(
    pred_dir: str | Path,
    root: str | Path,
    fmt: str,
    truth_dir: str | Path | None = None,
    box_margin_m: float = 0.25,
    labels_dir: str | Path | None = None,
    masks_dir: str | Path | None = None,
) -> tuple[dict, BatchReport]:
    """Score written ``.label`` files against per-point truth (``truth_dir``) or the dataset's boxes.

    Points are scored when they project into the image; its size comes from the frame's image or, for
    frames without one, from ``masks_dir``. With neither, every point is scored.
    """
    from caal.labeling.association import project_to_image

    reader = open_dataset(root, fmt, labels_dir)
    scores = LabelingScores()
    report = BatchReport()
    for frame_id in reader.frame_ids():
        try:
            frame = reader.read(frame_id)
            _, pred = read_label_file(Path(pred_dir) / f"{frame_id}.label", frame.num_points)
            truth = _truth_for(frame, None if truth_dir is None else Path(truth_dir), box_margin_m)
            in_image = None
            size = frame.image_size
            if size is None and masks_dir is not None:
                height, width = read_frame_masks(masks_dir, frame_id).size
                size = (width, height) if width else None
            if size is not None:
                _, _, in_image = project_to_image(frame.xyz_radar_m, frame.T_cam_radar, frame.camera_matrix, frame.dist_coeffs, size)
            scores.add(pred.astype(np.int64), truth, in_image)
            report.done.append(frame_id)
        except CaalError as exc:
            report.failed[frame_id] = str(exc)
    return scores.summary(), report
