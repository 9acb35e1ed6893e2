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
from tqdm import tqdm

from caal.errors import CaalError
from caal.io.atomic import write_text_atomic
from caal.io.masks import encode_masks_json
from caal.model import IMAGE_SUFFIXES



class Mask2FormerSegmenter:
    """Loads a Mask2Former checkpoint from ``model_dir`` and turns images into caal masks entries."""

    def __init__(self, model_dir: str | Path, device: str = "cpu", threshold: float = 0.5):
        os.environ.setdefault("HF_HUB_OFFLINE", "1")
        try:
            import torch
            from transformers import AutoImageProcessor, Mask2FormerForUniversalSegmentation
        except ImportError as exc:
            raise CaalError("caal segment needs the optional extra: pip install 'caal[segment]' (torch, transformers)") from exc
        model_dir = Path(model_dir)
        if not (model_dir / "config.json").exists():
            raise CaalError("not a model folder (no config.json); download the checkpoint first, see caal segment --help", model_dir)
        try:
            self.processor = AutoImageProcessor.from_pretrained(model_dir, local_files_only=True)
            self.model = Mask2FormerForUniversalSegmentation.from_pretrained(model_dir, local_files_only=True).to(device).eval()
        except (OSError, ValueError) as exc:
            raise CaalError(f"cannot load Mask2Former: {str(exc).splitlines()[0]}", model_dir) from exc
        self.torch = torch
        self.device = device
        self.threshold = threshold
        self.id2label = {int(k): v for k, v in self.model.config.id2label.items()}

    def segment(self, image_rgb: np.ndarray) -> list[dict]:
        """Masks JSON entries for one (H, W, 3) uint8 RGB image; ids 1..M in descending score."""
        height, width = image_rgb.shape[:2]
        inputs = self.processor(images=image_rgb, return_tensors="pt").to(self.device)
        with self.torch.no_grad():
            outputs = self.model(**inputs)
        result = self.processor.post_process_instance_segmentation(outputs, threshold=self.threshold, target_sizes=[(height, width)])[0]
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


def segment_images(images, model_dir: str | Path, out_dir: str | Path, threshold: float = 0.5, device: str = "cpu", progress: bool = True,
                   total: int | None = None, common_inputs: list[str] = (), force: bool = False):
    """Segment every :class:`~caal.model.CameraImage` into ``out_dir/<image.frame_id>.json``.

    Images that cannot be decoded are skipped and reported. Resumable: an image whose masks a previous run
    wrote with the same model, settings and input is skipped (``force`` redoes it; :mod:`caal.io.manifest`);
    ``common_inputs`` are signatures every image depends on (a bag's file).
    """
    from caal.io.manifest import Manifest, file_signature, fingerprint, remove_stale_temporaries, settings_fingerprint
    from caal.labeling.batch import BatchReport

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(out_dir)
    manifest = Manifest(out_dir, force)
    settings = settings_fingerprint(file_signature(model_dir), threshold, device, *common_inputs)
    segmenter = None
    report = BatchReport()
    for image in tqdm(images, total=total, desc="segment", unit="image", disable=None if progress else True, leave=False):
        report.total += 1
        frame_fingerprint = fingerprint(settings, image.frame_id, file_signature(image.path) if image.path is not None else "")
        output = out_dir / f"{image.frame_id}.json"
        if manifest.is_done(image.frame_id, frame_fingerprint, [output]):
            report.resumed += 1
            continue
        try:
            bgr = image.bgr()
        except CaalError as exc:
            report.failed[image.frame_id] = str(exc)
            continue
        segmenter = segmenter or Mask2FormerSegmenter(model_dir, device, threshold)
        entries = segmenter.segment(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
        write_text_atomic(output, json.dumps(entries))
        manifest.record(image.frame_id, frame_fingerprint)
        report.done.append(image.frame_id)
    return report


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
