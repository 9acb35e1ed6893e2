"""Whole-source labeling, evaluation and ablation.

A frame whose data are bad (unreadable points, masks of the wrong size, ...) is recorded with its reason
and skipped; the rest are processed. Problems with the whole input (no frames, no masks folder) stop
the batch with a CaalError.
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import os
import signal
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from caal.config import LabelingConfig, apply_overrides
from caal.errors import CaalError
from caal.io.atomic import write_bytes_atomic, write_files_atomic, write_text_atomic
from caal.io.labels import classes_json_text, read_confidence_file, read_label_file, sidecar, write_confidence_file, write_label_file
from caal.io.manifest import Manifest, file_signature, fingerprint, remove_stale_temporaries, settings_fingerprint
from caal.io.masks import read_frame_masks
from caal.labeling.classes import ClassMap, instance_class_names
from caal.labeling.methods import LABELING_METHODS
from caal.labeling.report import ClassNames, LabelingStatistics, WrittenLabels, attach_images, overlay_bgr, overlay_grid_png, report_markdown, spread
from caal.labeling.warm import warm_up
from caal.memory import keep_freed_memory
from caal.metrics import LabelingScores, PanopticScores, correct_points, reliability
from caal.model import LabelingFrame
from caal.progress import progress as progress_bar

#: frames per job handed to a worker: large enough to amortise the hand-over, small enough to balance
_MAX_CHUNK = 64
#: batches of fewer frames than this run in the calling process whatever --workers says
_FEWEST_FRAMES_FOR_WORKERS = 16


@dataclass
class BatchReport:
    """What a batch did: the frames it finished, those it could not (with why), those already done before."""

    done: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)
    #: frames a previous, interrupted run had finished (same inputs and settings): left as they were
    resumed: int = 0
    total: int = 0


def masks_inputs(masks_dir: Path, image_id: str) -> list[Path]:
    """The files a frame's masks are read from (RLE JSON, or PNG id map + JSON)."""
    return [masks_dir / f"{image_id}.json", masks_dir / f"{image_id}.png"]


def frame_fingerprints(source, frame_ids: list[str], masks_dir: Path, settings: str) -> dict[str, str]:
    """Per frame, a hash of the settings and of the signature of every file its outputs depend on."""
    common = [file_signature(p) for p in source.common_inputs()]
    return {
        frame_id: fingerprint(settings, *common, *(file_signature(p) for p in source.frame_inputs(frame_id) + masks_inputs(masks_dir, source.image_id_of(frame_id))))
        for frame_id in frame_ids
    }


def boxes_truth(frame: LabelingFrame, margin_m: float) -> np.ndarray:
    """Truth instance per point (N,) from the frame's 3D boxes: inside box k (grown by margin) -> k + 1."""
    truth = np.zeros(frame.num_points, dtype=np.int64)
    for k, box in enumerate(frame.boxes):
        inside = box.contains(frame.scan.xyz_radar_m, margin_m) & (truth == 0)
        truth[inside] = k + 1
    return truth


def _chunks(items: list[str], workers: int) -> list[list[str]]:
    size = max(1, min(_MAX_CHUNK, len(items) // (4 * max(workers, 1)) or 1))
    return [items[i : i + size] for i in range(0, len(items), size)]


#: prctl option: the signal a process gets when its parent dies (linux/prctl.h)
_PR_SET_PDEATHSIG = 1

#: what every chunk of a batch shares (the source, folders, settings), set once per worker process
_CONTEXT: dict = {}


def _set_context(context: dict) -> None:
    """A worker's start: die with the batch's process (a ``kill -9`` of it must not leave workers writing into
    the output while a rerun starts), keep freed memory (:mod:`caal.memory`), then keep the batch's context."""
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
    keep_freed_memory()
    _CONTEXT.clear()
    _CONTEXT.update(context)


def _orphaned() -> bool:
    """In a worker whose batch process has gone (where the death signal is not to be had): stop."""
    return "parent" in _CONTEXT and os.getppid() != _CONTEXT["parent"]


def _call(job):
    function, chunk = job
    return function(_CONTEXT, chunk)


def _run(function, context: dict, chunks: list[list[str]], workers: int, executor: str = "local", ray_address: str | None = None):
    """``function(context, chunk)`` for each chunk of frame ids, in a process pool when ``workers`` > 1, or as
    Ray tasks (``executor`` "ray", :mod:`caal.ray_executor`; results then come as they finish).

    The context (with the source and its indexes) travels to each worker once, not with every chunk.
    Lines the source adds to ``skipped`` in a worker come back with the chunk's result.
    """
    if executor == "ray":
        from caal.ray_executor import run_chunks

        for result in run_chunks(function, context, chunks, workers, ray_address):
            context["source"].skipped.extend(result[-1])
            yield result[:-1]
    elif workers > 1:
        # the batch's pid, taken here: a worker that reads its parent's after the parent died would never notice
        with ProcessPoolExecutor(workers, initializer=_set_context, initargs=(context | {"parent": os.getpid()},)) as pool:
            for result in pool.map(_call, [(function, chunk) for chunk in chunks]):
                context["source"].skipped.extend(result[-1])
                yield result[:-1]
    else:
        for chunk in chunks:
            yield function(context, chunk)[:-1]


def existing_folder(path: str | Path, what: str) -> Path:
    """``path`` as a Path; CaalError naming it when it is not a folder (``what`` says which)."""
    path = Path(path)
    if not path.is_dir():
        raise CaalError(f"{what} not found", path)
    return path


def _frame_ids(source) -> list[str]:
    frame_ids = source.frame_ids()
    if not frame_ids:
        raise CaalError("no frames found", source.path)
    return frame_ids


def _label_chunk(context: dict, frame_ids: list[str]) -> tuple[list[str], dict[str, str], LabelingStatistics, list[str]]:
    source, masks_dir, out_dir, config, class_map = (context[k] for k in ("source", "masks_dir", "out_dir", "config", "class_map"))
    method = LABELING_METHODS.get(context["method"])()
    done, failed = [], {}
    stats, class_names = LabelingStatistics(), ClassNames(class_map)
    skipped_before = len(source.skipped)
    out_prefix = os.fspath(out_dir)
    fingerprints = context["fingerprints"]
    unknown = [f for f in frame_ids if f not in fingerprints]
    if unknown:  # before their frames are read: a file changed meanwhile leaves the old signature, and a rerun redoes the frame
        fingerprints = fingerprints | frame_fingerprints(source, unknown, masks_dir, context["settings"])
    for frame_id, frame in source.read_frames(frame_ids):
        if _orphaned():
            os._exit(1)
        try:
            if isinstance(frame, CaalError):
                raise frame
            masks = read_frame_masks(masks_dir, frame.image_id, frame.image_size)
            labels = method.label(frame, masks, config, class_map)
            stem = os.path.join(out_prefix, frame_id)  # strings, not Paths: three files a frame
            write_label_file(stem + ".label", labels.packed())
            if labels.confidence is not None:
                write_confidence_file(stem + ".conf", labels.confidence)
            else:
                with contextlib.suppress(FileNotFoundError):  # a method without confidence: an earlier run's must not stay beside these labels
                    os.unlink(stem + ".conf")
            if context.get("boxes") is not None:
                _write_boxes(Path(out_dir), frame, masks, labels, class_map, context["boxes"])
            statistics = sidecar(labels, masks)
            write_text_atomic(stem + ".json", json.dumps(statistics) + "\n")  # no indent: the C encoder
            if context.get("record_in_worker", True):  # only once the outputs are in place
                context["manifest"].record(frame_id, fingerprints[frame_id])
            stats.add(statistics, class_names)
            done.append(frame_id)
        except CaalError as exc:
            failed[frame_id] = str(exc)
    return done, failed, stats, source.skipped[skipped_before:]


def _output_name(frame_id: str, suffix: str) -> str:
    """A frame's output file: ``<frame_id><suffix>``, or ``folder/<frame_id>.ext`` for a suffix ``folder/.ext``."""
    folder, _, ext = suffix.rpartition("/")
    return f"{folder}/{frame_id}{ext}" if folder else f"{frame_id}{suffix}"


def _write_boxes(out_dir: Path, frame: LabelingFrame, masks, labels, class_map: ClassMap, options: dict) -> None:
    """A frame's 3D boxes: ``boxes/<frame_id>.txt`` (KITTI) and ``.json`` (radar frame), written together."""
    from caal.boxes.fit import frame_boxes
    from caal.io.box_files import box_files

    instance = labels.instance_id.astype(np.int64)
    class_names = instance_class_names(labels.class_id, instance, class_map.names_by_id())
    camera, height_width = frame.rig.camera, masks.size
    image_size = (int(height_width[1]), int(height_width[0]))
    boxes = frame_boxes(frame.scan.xyz_radar_m, instance, class_names, masks, image_size, camera.camera_matrix, camera.dist_coeffs,
                        frame.rig.T_cam_radar, options.get("priors"), covariance=frame.rig.covariance)
    text, json_text = box_files(boxes, frame.rig.T_cam_radar, camera.camera_matrix, camera.dist_coeffs, image_size)
    write_files_atomic(out_dir / "boxes", {f"{frame.frame_id}.txt": text, f"{frame.frame_id}.json": json_text})


def label_dataset(
    source,
    masks_dir: str | Path,
    out_dir: str | Path,
    config: LabelingConfig,
    workers: int = 1,
    progress: bool = True,
    method: str = "paper",
    class_map: ClassMap | None = None,
    force: bool = False,
    preset: str | None = None,
    executor: str = "local",
    ray_address: str | None = None,
    write_report: bool = True,
    boxes: dict | None = None,
) -> BatchReport:
    """Label every frame of ``source`` (a :class:`caal.sources.base.Source`) from ``masks_dir``.

    Writes ``<frame_id>.label``, ``<frame_id>.json`` sidecars, ``<frame_id>.conf`` (when the method gives a
    confidence per point) and ``classes.json`` (the class map's fixed ids) into ``out_dir``; the masks of a frame are ``masks_dir/<image_id>.json``. Resumable: frames
    a previous run finished with the same inputs and settings are left as they are (``force`` redoes them;
    :mod:`caal.io.manifest`). ``executor`` "ray" runs the frames as Ray tasks (:mod:`caal.ray_executor`; a
    local Ray of ``workers`` CPUs, or the cluster at ``ray_address``); the outputs are the same. ``write_report``
    False: no report.md / report.png (a caller that writes its own over what it makes of these labels).
    ``boxes`` (``{"priors": {class: SizePrior} or None}``): also a 3D box per labeled instance
    (:mod:`caal.boxes.fit`), ``boxes/<frame_id>.txt`` (KITTI) and ``.json`` (radar frame; :mod:`caal.io.box_files`).
    """
    masks_dir, out_dir = Path(masks_dir), Path(out_dir)
    if not masks_dir.is_dir():
        raise CaalError("masks folder not found", masks_dir)
    class_map = class_map or ClassMap()
    LABELING_METHODS.get(method)
    frame_ids = _frame_ids(source)
    out_dir.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(out_dir)
    if (out_dir / "boxes").is_dir():
        remove_stale_temporaries(out_dir / "boxes")
    manifest = Manifest(out_dir, force)
    settings = settings_fingerprint(method, config, class_map, *([boxes] if boxes is not None else []))
    # Ray's workers may be on other hosts, whose appends to one file on a network file system can be lost:
    # the batch's process keeps the manifest there
    record_in_worker = executor != "ray"
    # frames not on record cannot be done: local workers fingerprint those themselves, each chunk before it reads
    # its frames (a fresh batch of 10^5 frames does not wait for 10^5 signatures before its first frame)
    fingerprints = frame_fingerprints(source, [f for f in frame_ids if f in manifest.finished] if record_in_worker else frame_ids, masks_dir, settings)
    suffixes = (".label", ".json") + ((".conf",) if LABELING_METHODS.get(method).writes_confidence else ())
    suffixes += ("boxes/.txt", "boxes/.json") if boxes is not None else ()
    todo = [f for f in frame_ids
            if not (f in fingerprints and manifest.is_done(f, fingerprints[f], [out_dir / _output_name(f, suffix) for suffix in suffixes]))]
    report = BatchReport(resumed=len(frame_ids) - len(todo), total=len(frame_ids))
    context = {"source": source, "masks_dir": masks_dir, "out_dir": out_dir, "method": method, "config": config, "class_map": class_map,
               "manifest": manifest, "fingerprints": {f: fingerprints[f] for f in todo if f in fingerprints}, "settings": settings,
               "boxes": boxes, "record_in_worker": record_in_worker}
    if executor == "local" and len(todo) < _FEWEST_FRAMES_FOR_WORKERS:
        workers = 1  # a few frames: starting processes costs more than they save
    if executor == "local" and workers > 1:  # load the compiled kernels once; the forked workers inherit them
        warm_up(LABELING_METHODS.get(method)(), config, class_map)
    start = time.perf_counter()
    stats = LabelingStatistics()
    with progress_bar(total=len(todo), desc="label", unit="frame", enabled=progress) as bar:
        for done, failed, chunk_stats in _run(_label_chunk, context, _chunks(todo, workers), workers, executor, ray_address):
            if not context["record_in_worker"]:
                for frame_id in done:
                    manifest.record(frame_id, fingerprints[frame_id])
            report.done += done
            report.failed.update(failed)
            stats.merge(chunk_stats)
            bar.update(len(done) + len(failed))
    classes = classes_json_text(class_map.names_by_id())
    if (report.done or report.resumed) and (not (out_dir / "classes.json").exists() or (out_dir / "classes.json").read_text(encoding="utf-8") != classes):
        write_text_atomic(out_dir / "classes.json", classes)  # once there are labels for it to describe
    if (report.done or report.resumed) and write_report:
        redone = set(todo)
        resumed = [f for f in frame_ids if f not in redone]
        run = {"method": method, "preset": preset, "source": source.path, "masks": masks_dir, "seconds": time.perf_counter() - start,
               "done": len(report.done), "resumed": report.resumed, "total": report.total}
        write_labeling_report(source, masks_dir, out_dir, stats, run, report, frame_ids, resumed, class_map)
    return report


def write_labeling_report(source, masks_dir: Path, out_dir: Path, stats: LabelingStatistics, run: dict, report: BatchReport,
                          frame_ids: list[str], resumed: list[str], class_map: ClassMap) -> None:
    """``report.md`` and ``report.png`` in ``out_dir`` (:mod:`caal.labeling.report`): this run's statistics, plus
    those of the frames an earlier run finished (read back from their sidecars); overlays of a few frames
    drawn from what was written (labels and confidences read back)."""
    class_names = ClassNames(class_map)
    for frame_id in resumed:
        with contextlib.suppress(OSError, ValueError, KeyError, TypeError):
            stats.add(json.loads((out_dir / f"{frame_id}.json").read_text(encoding="utf-8")), class_names)
    write_text_atomic(out_dir / "report.md", report_markdown(stats, run, report.failed))
    labeled = [f for f in frame_ids if f not in report.failed]
    panels = []
    frames = [frame for _, frame in source.read_frames(spread(labeled)) if not isinstance(frame, CaalError)]
    attach_images(source, frames)
    for frame in frames:
        frame_id = frame.frame_id
        with contextlib.suppress(CaalError):
            masks = read_frame_masks(masks_dir, frame.image_id, frame.image_size)
            _, instance_id = read_label_file(out_dir / f"{frame_id}.label", frame.num_points)
            conf_path = out_dir / f"{frame_id}.conf"
            confidence = read_confidence_file(conf_path, frame.num_points) if conf_path.exists() else None
            boxes_path = out_dir / "boxes" / f"{frame_id}.json"
            boxes = json.loads(boxes_path.read_text(encoding="utf-8"))["boxes"] if boxes_path.exists() else None
            panel = overlay_bgr(frame, masks, WrittenLabels.of(instance_id, masks, confidence), boxes_3d=boxes)
            if panel is not None:
                panels.append(panel)
    if panels:
        write_bytes_atomic(out_dir / "report.png", overlay_grid_png(panels))
    else:
        (out_dir / "report.png").unlink(missing_ok=True)  # an earlier run's would not show these labels


def labels_class_map(folder: Path | None) -> ClassMap:
    """The class map a labels folder was written with (its ``classes.json``), else the default one."""
    from caal.labeling.classes import DEFAULT_ALIASES

    path = None if folder is None else Path(folder) / "classes.json"
    if path is None or not path.exists():
        return ClassMap()
    try:
        names = {int(k): str(v) for k, v in json.loads(path.read_text(encoding="utf-8")).items()}
    except (ValueError, AttributeError, UnicodeDecodeError) as exc:
        raise CaalError(f"not a classes.json ({{\"id\": \"name\"}}): {exc}", path) from None
    classes = [names[k] for k in sorted(names) if k > 0]
    if not classes or sorted(k for k in names if k > 0) != list(range(1, len(classes) + 1)):
        raise CaalError("class ids must run 1, 2, ... without gaps", path)
    return ClassMap(classes, {k: v for k, v in DEFAULT_ALIASES.items() if v in [c.lower() for c in classes]})


def _truth_names(truth_dir: Path | None) -> dict[int, str] | None:
    """A truth folder's class names by id (its classes.json), or None (no folder, or no classes.json)."""
    if truth_dir is None or not (Path(truth_dir) / "classes.json").exists():
        return None
    return labels_class_map(truth_dir).names_by_id()


def _truth_classes(frame: LabelingFrame, truth_dir: Path | None, margin_m: float, class_map: ClassMap, truth_names: dict[int, str] | None):
    """(class (N,), instance (N,)) of the truth, classes in ``class_map``'s ids: a truth folder's own class ids
    mapped by name (its classes.json), or the 3D boxes' labels."""
    if truth_dir is not None:
        classes, instance = read_label_file(truth_dir / f"{frame.frame_id}.label", frame.num_points)
        classes = classes.astype(np.int64)
        if truth_names is not None:
            lookup = np.zeros(max(truth_names, default=0) + 1, dtype=np.int64)
            for k, name in truth_names.items():
                lookup[k] = 0 if k == 0 else class_map.class_id(name)
            classes = np.where(classes < len(lookup), lookup[np.minimum(classes, len(lookup) - 1)], class_map.class_id("other"))
        return classes, instance.astype(np.int64)
    instance = boxes_truth(frame, margin_m)
    box_classes = np.concatenate([[0], class_map.class_ids([box.label for box in frame.boxes])]).astype(np.int64)
    return box_classes[instance], instance


def _ablate_chunk(context: dict, frame_ids: list[str]):
    source, masks_dir, truth_dir, margin_m, configs = (context[k] for k in ("source", "masks_dir", "truth_dir", "margin_m", "configs"))
    method = LABELING_METHODS.get(context["method"])()
    class_map = ClassMap()
    classes = max(class_map.names_by_id()) + 1
    scores = {name: (LabelingScores(), PanopticScores(classes)) for name in configs}
    failed = {}
    skipped_before = len(source.skipped)
    for frame_id, frame in source.read_frames(frame_ids):
        if _orphaned():
            os._exit(1)
        try:
            if isinstance(frame, CaalError):
                raise frame
            masks = read_frame_masks(masks_dir, frame.image_id, frame.image_size)
            true_class, truth = _truth_classes(frame, None if truth_dir is None else Path(truth_dir), margin_m, class_map, context.get("truth_names"))
            range_m = np.linalg.norm(frame.scan.xyz_radar_m, axis=1)
            frame_scores = {name: (LabelingScores(), PanopticScores(classes)) for name in configs}
            for name, config in configs.items():
                labels = method.label(frame, masks, config, class_map)
                frame_scores[name][0].add(labels.instance_id.astype(np.int64), truth, labels.valid)
                v = labels.valid
                frame_scores[name][1].add(labels.class_id[v], labels.instance_id.astype(np.int64)[v], true_class[v], truth[v], range_m[v])
            if context.get("out_dir") is not None:  # kept per frame: a rerun resumes from them
                record = {name: points.to_dict() | {"panoptic": panoptic.to_dict()} for name, (points, panoptic) in frame_scores.items()}
                write_text_atomic(context["out_dir"] / "frames" / f"{frame_id}.json", json.dumps(record) + "\n")
                context["manifest"].record(frame_id, context["fingerprints"][frame_id])
            for name in configs:
                scores[name][0].merge(frame_scores[name][0])
                scores[name][1].merge(frame_scores[name][1])
        except CaalError as exc:
            failed[frame_id] = str(exc)
    return scores, failed, source.skipped[skipped_before:]


def ablate(
    source,
    masks_dir: str | Path,
    truth_dir: str | Path | None = None,
    base: LabelingConfig | None = None,
    presets: list[str] | None = None,
    box_margin_m: float = 0.25,
    workers: int = 1,
    progress: bool = True,
    method: str = "paper",
    out_dir: str | Path | None = None,
    force: bool = False,
) -> tuple[dict[str, dict], BatchReport]:
    """Scores of each of the method's presets (default: all of them) on one source; frames read once.

    Each preset's summary holds the point figures of :class:`~caal.metrics.LabelingScores` and, under
    ``panoptic``, :class:`~caal.metrics.PanopticScores`' (caal's fixed class map; a truth folder's classes
    mapped by name through its classes.json). With ``out_dir`` each frame's scores are kept there
    (``frames/<frame_id>.json``) and a rerun with the same inputs and settings resumes from them (``force``
    starts over; a frame kept without the panoptic counts, by an older caal, is scored again).
    """
    labeling = LABELING_METHODS.get(method)()
    base = base or labeling.config()
    presets = presets or list(labeling.presets)
    configs = {name: apply_overrides(base, labeling.presets[name], f"preset {name}") for name in presets}
    masks_dir = existing_folder(masks_dir, "masks folder")
    truth_dir = None if truth_dir is None else existing_folder(truth_dir, "truth folder")
    frame_ids = _frame_ids(source)
    names = ClassMap().names_by_id()
    totals = {name: (LabelingScores(), PanopticScores(max(names) + 1)) for name in presets}
    report = BatchReport(total=len(frame_ids))
    truth_names = _truth_names(truth_dir)
    context = {"source": source, "masks_dir": masks_dir, "truth_dir": truth_dir, "margin_m": box_margin_m, "method": method, "configs": configs,
               "truth_names": truth_names}
    todo = frame_ids
    if out_dir is not None:
        out_dir = Path(out_dir)
        (out_dir / "frames").mkdir(parents=True, exist_ok=True)
        remove_stale_temporaries(out_dir / "frames")
        manifest = Manifest(out_dir, force)
        settings = settings_fingerprint(method, configs, box_margin_m)
        fingerprints = frame_fingerprints(source, frame_ids, masks_dir, settings)
        if truth_dir is not None:
            fingerprints = {f: fingerprint(h, file_signature(truth_dir / f"{f}.label")) for f, h in fingerprints.items()}
        todo = []
        for frame_id in frame_ids:
            kept = out_dir / "frames" / f"{frame_id}.json"
            record = json.loads(kept.read_text(encoding="utf-8")) if manifest.is_done(frame_id, fingerprints[frame_id], [kept]) else None
            if record is not None and all("panoptic" in record.get(name, {}) for name in presets):
                for name in presets:
                    totals[name][0].merge(LabelingScores.from_dict(record[name]))
                    totals[name][1].merge(PanopticScores.from_dict(record[name]["panoptic"]))
                report.done.append(frame_id)
            else:
                todo.append(frame_id)
        report.resumed = len(report.done)
        context |= {"out_dir": out_dir, "manifest": manifest, "fingerprints": {f: fingerprints[f] for f in todo}}
    chunks = _chunks(todo, workers)
    with progress_bar(total=len(todo), desc="ablate", unit="frame", enabled=progress) as bar:
        for (scores, failed), chunk in zip(_run(_ablate_chunk, context, chunks, workers), chunks):
            for name in presets:
                totals[name][0].merge(scores[name][0])
                totals[name][1].merge(scores[name][1])
            report.failed.update(failed)
            report.done += [f for f in chunk if f not in failed]
            bar.update(len(chunk))
    return {name: totals[name][0].summary() | {"panoptic": totals[name][1].summary(names)} for name in presets}, report


def evaluate_labels(
    pred_dir: str | Path,
    source,
    truth_dir: str | Path | None = None,
    box_margin_m: float = 0.25,
    masks_dir: str | Path | None = None,
) -> tuple[dict, BatchReport]:
    """Score written ``.label`` files against per-point truth (``truth_dir``) or the source's boxes.

    The summary holds the point figures of :class:`~caal.metrics.LabelingScores` and, under ``panoptic``,
    :class:`~caal.metrics.PanopticScores`' (classes in the ids of ``pred_dir/classes.json``; a truth folder's
    classes mapped to them by name through its own classes.json, the boxes' by their labels).

    The points scored are those that project into the image, as :func:`ablate` scores them: the image's
    size comes from the frame's image, else from ``masks_dir``, else from the calibration's camera model;
    a frame whose image size is known from none of them fails (give ``masks_dir``). When every frame has a
    ``.conf`` file, the summary also holds the confidences' ``reliability`` (bins), ``ece`` (expected
    calibration error) and how many points have confidence >= 0.9 (``confident_points``) and how many of
    those are right (``confident_right``), over the scored points.
    """
    from caal.labeling.association import project_to_image

    pred_dir = existing_folder(pred_dir, "labels folder")
    truth_dir = None if truth_dir is None else existing_folder(truth_dir, "truth folder")
    masks_dir = None if masks_dir is None else existing_folder(masks_dir, "masks folder")
    scores = LabelingScores()
    class_map = labels_class_map(pred_dir)
    names = class_map.names_by_id()
    panoptic = PanopticScores(max(names) + 1)
    truth_names = _truth_names(truth_dir)
    report = BatchReport()
    confidences, outcomes, without_confidence = [], [], 0
    for frame_id, frame in source.read_frames(_frame_ids(source)):
        try:
            if isinstance(frame, CaalError):
                raise frame
            pred_class, pred = read_label_file(Path(pred_dir) / f"{frame_id}.label", frame.num_points)
            if pred_class.max(initial=0) > max(names):
                raise CaalError(f"class id {int(pred_class.max())} is not in the labels' classes.json (0-{max(names)})", Path(pred_dir) / f"{frame_id}.label")
            true_class, truth = _truth_classes(frame, None if truth_dir is None else Path(truth_dir), box_margin_m, class_map, truth_names)
            size, no_instances = frame.image_size, False
            if size is None and masks_dir is not None:
                height, width = read_frame_masks(masks_dir, frame.image_id).size
                size, no_instances = ((width, height) if width else None), not width
            if size is None and frame.rig.camera.width_px:
                size = frame.rig.camera.size
            if size is None and no_instances:  # no image and an empty masks list: nothing is scored, as ablate scores it
                in_image = np.zeros(frame.num_points, dtype=bool)
            elif size is None:
                raise CaalError("the image size is unknown (no image, no camera size): give --masks so the points in the image can be scored", frame.scan.source)
            else:
                _, _, in_image = project_to_image(frame.scan.xyz_radar_m, frame.rig.T_cam_radar, frame.rig.camera, size)
            conf_path = Path(pred_dir) / f"{frame_id}.conf"
            confidence = read_confidence_file(conf_path, frame.num_points)[in_image] if conf_path.exists() else None  # before scoring: a bad file fails the frame
            scores.add(pred.astype(np.int64), truth, in_image)
            range_m = np.linalg.norm(frame.scan.xyz_radar_m[in_image], axis=1)
            panoptic.add(pred_class[in_image], pred.astype(np.int64)[in_image], true_class[in_image], truth[in_image], range_m)
            if confidence is not None:
                confidences.append(confidence)
                outcomes.append(correct_points(pred.astype(np.int64)[in_image], truth[in_image]))
            else:
                without_confidence += 1
            report.done.append(frame_id)
        except CaalError as exc:
            report.failed[frame_id] = str(exc)
    summary = scores.summary()
    summary["panoptic"] = panoptic.summary(names)
    summary["without_confidence"] = without_confidence if confidences else 0
    if confidences and not without_confidence:
        confidence, correct = np.concatenate(confidences), np.concatenate(outcomes)
        summary["reliability"], summary["ece"] = reliability(confidence, correct)
        sure = confidence >= 0.9
        summary["confident_points"], summary["confident_right"] = int(sure.sum()), float(correct[sure].mean()) if sure.any() else float("nan")
    return summary, report
