"""Mask2Former instance segmentation through Hugging Face transformers (optional extra ``segment``).

Weights are loaded from a local directory only (``local_files_only=True``, offline mode): caal never
downloads a model. Get a COCO instance checkpoint once, e.g. ``facebook/mask2former-swin-large-coco-instance``
(or the small ``facebook/mask2former-swin-tiny-coco-instance``) with ``huggingface-cli download`` on a
machine with network access, and pass its folder (config.json, model.safetensors,
preprocessor_config.json) as ``--model``.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import cv2
import numpy as np

from caal.errors import CaalError
from caal.io.atomic import write_text_atomic
from caal.io.masks import encode_masks_json
from caal.model import IMAGE_SUFFIXES
from caal.progress import progress as progress_bar



def check_model_folder(model_dir: str | Path) -> Path:
    """The checkpoint folder, or a one-line CaalError naming the file it lacks (before torch or Ray start)."""
    model_dir = Path(model_dir)
    if not (model_dir / "config.json").exists():
        raise CaalError("not a model folder (no config.json); download the checkpoint first, see caal segment --help", model_dir)
    if not (model_dir / "preprocessor_config.json").exists():
        raise CaalError("the model folder has no preprocessor_config.json (the image processor's settings): download the whole checkpoint", model_dir)
    if not any(model_dir.glob("*.safetensors")) and not any(model_dir.glob("*.bin")):
        raise CaalError("the model folder has no weights (*.safetensors or *.bin): download the whole checkpoint", model_dir)
    return model_dir


class Mask2FormerSegmenter:
    """Loads a Mask2Former checkpoint from ``model_dir`` and turns images into caal masks entries.

    ``half``: run the model in float16 (default: on a CUDA device, where it is about twice as fast; CPUs gain
    nothing from it).
    """

    def __init__(self, model_dir: str | Path, device: str = "cpu", threshold: float = 0.5, half: bool | None = None):
        os.environ.setdefault("HF_HUB_OFFLINE", "1")
        try:
            import torch
            from transformers import AutoImageProcessor, Mask2FormerForUniversalSegmentation
        except ImportError as exc:
            raise CaalError("caal segment needs the optional extra: pip install 'caal[segment]' (torch, transformers)") from exc
        model_dir = check_model_folder(model_dir)
        try:
            self.processor = AutoImageProcessor.from_pretrained(model_dir, local_files_only=True)
            self.model = Mask2FormerForUniversalSegmentation.from_pretrained(model_dir, local_files_only=True).to(device).eval()
        except (OSError, ValueError) as exc:
            raise CaalError(f"cannot load Mask2Former: {str(exc).splitlines()[0]}", model_dir) from exc
        except RuntimeError as exc:  # e.g. a CUDA device that is not there
            raise CaalError(f"cannot put the model on {device}: {str(exc).splitlines()[0]}") from exc
        self.half = str(device).startswith("cuda") if half is None else half
        if self.half:
            self.model = self.model.half()
        self.torch = torch
        self.device = device
        self.threshold = threshold
        self.id2label = {int(k): v for k, v in self.model.config.id2label.items()}

    def segment(self, image_rgb: np.ndarray) -> list[dict]:
        """Masks JSON entries for one (H, W, 3) uint8 RGB image; ids 1..M in descending score."""
        return self.segment_batch([image_rgb])[0]

    def segment_batch(self, images_rgb: list[np.ndarray]) -> list[list[dict]]:
        """:meth:`segment` of several images in one forward pass (images of one size: the processor pads
        others to a common size, which post-processing does not undo)."""
        inputs = self.processor(images=list(images_rgb), return_tensors="pt").to(self.device)
        if self.half:
            inputs["pixel_values"] = inputs["pixel_values"].half()
        with self.torch.inference_mode():
            outputs = self.model(**inputs)
            outputs.class_queries_logits = outputs.class_queries_logits.float()
            outputs.masks_queries_logits = outputs.masks_queries_logits.float()
            results = self.processor.post_process_instance_segmentation(
                outputs, threshold=self.threshold, target_sizes=[image.shape[:2] for image in images_rgb])
        return [self._entries(result) for result in results]

    def _entries(self, result: dict) -> list[dict]:
        segmentation = result["segmentation"].cpu().numpy()
        infos = sorted(result["segments_info"], key=lambda s: -float(s["score"]))
        masks, labels, scores = [], [], []
        for info in infos:
            mask = (segmentation == info["id"]).astype(np.uint8)
            if mask.any():
                masks.append(mask)
                labels.append(self.id2label.get(int(info["label_id"]), str(info["label_id"])))
                scores.append(float(np.clip(info["score"], 0.0, 1.0)))
        return encode_masks_json(masks, range(1, len(masks) + 1), labels, scores)


def _decoded(image) -> tuple[object, np.ndarray | CaalError]:
    """(image, its RGB pixels) or (image, the CaalError that decoding raised); runs in the decoding threads."""
    try:
        return image, cv2.cvtColor(image.bgr(), cv2.COLOR_BGR2RGB)
    except CaalError as exc:
        return image, exc


def _prefetched(images, threads: int, ahead: int):
    """:func:`_decoded` of each image, decoded ``threads`` at a time in a thread pool while the caller runs the
    model (OpenCV releases the GIL), at most ``ahead`` images ahead of it; in order."""
    from collections import deque
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max(1, threads), thread_name_prefix="caal-decode") as pool:
        queue = deque()
        for image in images:
            queue.append(pool.submit(_decoded, image))
            if len(queue) >= ahead:
                yield queue.popleft().result()
        while queue:
            yield queue.popleft().result()


def segment_images(images, model_dir: str | Path, out_dir: str | Path, threshold: float = 0.5, device: str = "cpu", progress: bool = True,
                   total: int | None = None, common_inputs: list[str] = (), force: bool = False, batch_size: int = 1,
                   decode_threads: int = 4, half: bool | None = None, executor: str = "local", ray_address: str | None = None,
                   workers: int = 1):
    """Segment every :class:`~caal.model.CameraImage` into ``out_dir/<image.frame_id>.json``.

    Images go through the model ``batch_size`` at a time (images of one size batched together), decoded in
    ``decode_threads`` threads while the model runs. Images that cannot be decoded are skipped and reported.
    Resumable: an image whose masks a previous run wrote with the same model, settings and input is skipped
    (``force`` redoes it; :mod:`caal.io.manifest`); ``common_inputs`` are signatures every image depends on
    (a bag's file). ``executor`` "ray" runs the model in a pool of Ray Data actors (:func:`segment_with_ray`).
    """
    from caal.io.manifest import Manifest, file_signature, fingerprint, remove_stale_temporaries, settings_fingerprint
    from caal.labeling.batch import BatchReport

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(out_dir)
    manifest = Manifest(out_dir, force)
    # batch size and precision are left out: they do not change which masks an image gets, beyond float noise
    settings = settings_fingerprint(file_signature(model_dir), threshold, *common_inputs)
    report = BatchReport()
    fingerprints = {}

    def todo():
        for image in images:
            report.total += 1
            fingerprints[image.frame_id] = fingerprint(settings, image.frame_id, file_signature(image.path) if image.path is not None else "")
            if manifest.is_done(image.frame_id, fingerprints[image.frame_id], [out_dir / f"{image.frame_id}.json"]):
                report.resumed += 1
                bar.update(1)
                continue
            yield image

    def write(image, entries) -> None:
        write_text_atomic(out_dir / f"{image.frame_id}.json", json.dumps(entries))
        manifest.record(image.frame_id, fingerprints[image.frame_id])
        report.done.append(image.frame_id)

    check_model_folder(model_dir)
    with progress_bar(total=total, desc="segment", unit="image", enabled=progress) as bar:
        if executor == "ray":
            for image, result in segment_with_ray(todo(), model_dir, threshold, device, batch_size, half, ray_address, workers):
                if isinstance(result, str):
                    report.failed[image.frame_id] = result
                else:
                    write(image, result)
                bar.update(1)
            return report
        segmenter = None
        waiting: dict[tuple, list] = {}  # image size -> decoded images waiting for a batch

        def run(batch) -> None:
            nonlocal segmenter
            segmenter = segmenter or Mask2FormerSegmenter(model_dir, device, threshold, half)
            for (image, _), entries in zip(batch, segmenter.segment_batch([rgb for _, rgb in batch])):
                write(image, entries)
            bar.update(len(batch))

        for image, rgb in _prefetched(todo(), decode_threads, max(2 * batch_size, decode_threads)):
            if isinstance(rgb, CaalError):
                report.failed[image.frame_id] = str(rgb)
                bar.update(1)
                continue
            batch = waiting.setdefault(rgb.shape, [])
            batch.append((image, rgb))
            if len(batch) >= batch_size:
                run(waiting.pop(rgb.shape))
            elif sum(len(b) for b in waiting.values()) >= 2 * batch_size:
                run(waiting.pop(next(iter(waiting))))  # images of many sizes: the oldest group goes as it is, memory stays bounded
        for batch in waiting.values():
            run(batch)
    return report


class _RaySegmenter:
    """A Ray Data actor: loads the model once, then segments batches of ``{"frame_id", "path", "encoded"}`` rows."""

    def __init__(self, model_dir: str, device: str, threshold: float, half: bool | None):
        self.segmenter = Mask2FormerSegmenter(model_dir, device, threshold, half)

    def __call__(self, batch: dict) -> dict:
        from caal.model import CameraImage

        decoded = []
        for frame_id, path, encoded in zip(batch["frame_id"], batch["path"], batch["encoded"]):
            image = CameraImage(str(frame_id), None, path=Path(path) if path else None, encoded=bytes(encoded) if not path else None)
            _, rgb = _decoded(image)
            decoded.append(rgb)
        good = [k for k, rgb in enumerate(decoded) if not isinstance(rgb, CaalError)]
        by_size: dict[tuple, list[int]] = {}
        for k in good:
            by_size.setdefault(decoded[k].shape, []).append(k)
        entries = {}
        for members in by_size.values():
            for k, result in zip(members, self.segmenter.segment_batch([decoded[k] for k in members])):
                entries[k] = json.dumps(result)
        results = [entries[k] if k in entries else "!" + str(decoded[k]) for k in range(len(decoded))]
        return {"frame_id": list(batch["frame_id"]), "result": results}


def segment_with_ray(images, model_dir: str | Path, threshold: float, device: str, batch_size: int, half: bool | None,
                     address: str | None, workers: int):
    """(image, masks entries or the reason it failed) of each image, segmented by a pool of Ray Data actors
    (one per GPU with ``device`` cuda, else ``workers`` CPU actors); the images travel as paths (storage every
    node sees) or as encoded bytes (a bag's)."""
    from caal.ray_executor import connect

    ray = connect(address, workers)
    images = list(images)  # a bag's images are held here as encoded bytes until the pool has them
    if not images:
        return
    gpu = str(device).startswith("cuda")
    gpus = int(ray.cluster_resources().get("GPU", 0))
    if gpu and gpus == 0:
        raise CaalError(f"--device {device} with --executor ray: the Ray cluster has no GPUs")
    rows = [{"frame_id": image.frame_id, "path": str(Path(image.path).absolute()) if image.path is not None else "",
             "encoded": b"" if image.path is not None else _encoded_bytes(image)} for image in images]
    # each GPU actor sees its own GPU as the only one: "cuda:1" would name a device it does not have
    actor_device = "cuda" if gpu else device
    dataset = ray.data.from_items(rows).map_batches(
        _RaySegmenter, fn_constructor_args=(str(Path(model_dir).absolute()), actor_device, threshold, half), batch_size=batch_size,
        batch_format="numpy", num_gpus=1 if gpu else 0, concurrency=gpus if gpu else max(1, workers))
    by_id = {image.frame_id: image for image in images}
    try:
        for row in dataset.iter_rows():
            result = row["result"]
            yield by_id[str(row["frame_id"])], (result[1:] if result.startswith("!") else json.loads(result))
    except ray.exceptions.RayError as exc:  # a worker's CaalError (a model folder a node lacks, ...) comes wrapped
        cause = getattr(exc, "cause", None)
        message = str(cause) if isinstance(cause, CaalError) else str(exc).strip().splitlines()[-1]
        raise CaalError(f"the Ray segmentation failed: {message}") from exc


def _encoded_bytes(image) -> bytes:
    """An image without a file as encoded bytes for the cluster: its own (a CompressedImage's), or raw pixels as PNG."""
    if image.encoded is not None:
        return bytes(image.encoded)
    ok, png = cv2.imencode(".png", image.bgr())
    return png.tobytes()


def folder_images(images_dir: str | Path) -> list:
    """The .jpg/.png images of a plain folder, as :class:`~caal.model.CameraImage` named by file stem."""
    from caal.model import CameraImage

    images_dir = Path(images_dir)
    if not images_dir.is_dir():
        raise CaalError("images folder not found", images_dir)
    images = sorted(p for p in images_dir.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not images:
        raise CaalError("no .jpg/.png images", images_dir)
    return [CameraImage(p.stem, None, path=p) for p in images]
