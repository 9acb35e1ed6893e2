"""Labeling methods, registered by name (``caal label --method NAME``).

A method is one class: ``config`` builds its settings (presets, a YAML file, ``--set`` overrides) and
``label`` labels one frame from its masks. A second method plugs in as one more registered class.
"""

from __future__ import annotations

from typing import ClassVar

from caal.config import PRESET_TITLES, PRESETS, LabelingConfig, load_labeling_config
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
    #: the method gives each point a confidence (``FrameLabels.confidence``, written as ``<frame_id>.conf``)
    writes_confidence: ClassVar[bool] = False
    #: ``caal ablate``: row titles of the presets, and the row the others are compared with
    titles: ClassVar[dict] = {}
    ablation_base: ClassVar[str | None] = None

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
    titles = PRESET_TITLES
    ablation_base = "A0"

    def config(self, preset=None, path=None, set_options=None) -> LabelingConfig:
        return load_labeling_config(preset or self.default_preset, path, set_options)

    def label(self, frame, masks, config, class_map):
        return label_frame(frame, masks, config, class_map)


@LABELING_METHODS.register
class RobustLabeling(LabelingMethod):
    name = "robust"
    summary = "soft projection with the pixel uncertainty, the nearest substantial 3D cluster per mask bounded by the mask's height, per-point confidence"
    #: the whole method, each of its parts taken out, and candidates measured and left out (``caal ablate
    #: --method robust``: what each part adds)
    presets = {
        "default": {},
        "no-soft": {"robust": {"azimuth_sigma_deg": 1e-9, "elevation_sigma_deg": 1e-9, "min_sigma_px": 0.0}},
        "no-3d": {"robust": {"cluster_eps_m": 1000.0}},
        "largest": {"robust": {"support_fraction": 1.0}},
        "no-size": {"robust": {"max_depth_factor": 0.0}},
        "no-below": {"robust": {"below_mask_sigmas": 0.0}},
        "no-grow": {"robust": {"grow_radius_m": 0.0}},
        "plus-core": {"robust": {"core_membership": 0.4}},
        "plus-extent": {"robust": {"use_class_extent": True}},
    }
    titles = {
        "default": "robust",
        "no-soft": "- soft membership (pixel lookup instead)",
        "no-3d": "- 3D clustering (all candidates one cluster)",
        "largest": "- nearest cluster (largest instead)",
        "no-size": "- depth bound from the mask's height",
        "no-below": "- drop returns below the mask",
        "no-grow": "- grow the cluster by 0.3 m in 3D",
        "plus-core": "+ off-mask points only near on-mask ones",
        "plus-extent": "+ class extent about the cluster",
    }
    ablation_base = "default"
    default_preset = "default"
    writes_confidence = True

    def config(self, preset=None, path=None, set_options=None) -> LabelingConfig:
        return load_labeling_config(preset or self.default_preset, path, set_options, self.presets)

    def label(self, frame, masks, config, class_map):
        from caal.labeling.robust import label_frame_robust

        return label_frame_robust(frame, masks, config, class_map)
