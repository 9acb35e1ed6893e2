"""Labeling methods, registered by name (``caal label --method NAME``).

A method is one class: ``config`` builds its settings (presets, a YAML file, ``--set`` overrides) and
``label`` labels one frame from its masks. A second method plugs in as one more registered class.
"""

from __future__ import annotations

from typing import ClassVar

from caal.config import PRESETS, LabelingConfig, load_labeling_config
from caal.io.masks import InstanceMasks
from caal.labeling.classes import ClassMap
from caal.labeling.pipeline import FrameLabels, label_frame
from caal.model import LabelingFrame
from caal.registry import Registry

LABELING_METHODS = Registry("labeling method")


class LabelingMethod:
    """Base class: ``name``, ``summary``, its ``presets`` and ``label``."""

    name: ClassVar[str]
    summary: ClassVar[str]
    presets: ClassVar[dict] = {}
    default_preset: ClassVar[str | None] = None

    def config(self, preset: str | None = None, path=None, set_options=None) -> LabelingConfig:
        raise NotImplementedError

    def label(self, frame: LabelingFrame, masks: InstanceMasks, config: LabelingConfig, class_map: ClassMap) -> FrameLabels:
        raise NotImplementedError


@LABELING_METHODS.register
class PaperLabeling(LabelingMethod):
    name = "paper"
    summary = "the paper's Algorithm 3: projection, highest-score mask, OTPF filtering, ITPC completion (presets A0-A5, full)"
    presets = PRESETS
    default_preset = "full"

    def config(self, preset=None, path=None, set_options=None) -> LabelingConfig:
        return load_labeling_config(preset or self.default_preset, path, set_options)

    def label(self, frame, masks, config, class_map):
        return label_frame(frame, masks, config, class_map)


@LABELING_METHODS.register
class RobustLabeling(LabelingMethod):
    name = "robust"
    summary = "soft projection with the pixel uncertainty, the nearest substantial 3D cluster per mask, the class's extent, per-point confidence"
    presets = {"default": {}}
    default_preset = "default"

    def config(self, preset=None, path=None, set_options=None) -> LabelingConfig:
        return load_labeling_config("A0", path, set_options)

    def label(self, frame, masks, config, class_map):
        from caal.labeling.robust import label_frame_robust

        return label_frame_robust(frame, masks, config, class_map)
