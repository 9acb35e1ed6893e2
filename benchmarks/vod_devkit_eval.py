"""Run the View-of-Delft devkit's own 3D-box evaluation on two folders of KITTI label files; print its numbers as JSON.

Not part of caal and never imported by it: ``benchmarks/boxes.py`` runs this with a Python that has the devkit's
dependencies (numba), on a checkout of https://github.com/tudelft-iv/view-of-delft-dataset. The devkit's label
reader (``vod.evaluation.evaluation_common.get_label_annotations``) reads both folders and its
``vod.evaluation.kitti_official_evaluate.get_official_eval_result`` scores them, over the entire annotated area
(``custom_method=0``) and the driving corridor (``custom_method=3``), as ``vod.evaluation.evaluate`` does.
Only stand-in package objects for ``vod`` and ``vod.frame`` are made here, so that importing the evaluation does
not run ``vod/__init__.py`` (its visualisation needs matplotlib, k3d and open3d).

    python benchmarks/vod_devkit_eval.py DEVKIT GT_DIR PRED_DIR FRAME_ID [FRAME_ID ...]
"""

from __future__ import annotations

import contextlib
import io
import json
import sys
import types
from pathlib import Path


def _package(name: str, path: Path) -> None:
    module = types.ModuleType(name)
    module.__path__ = [str(path)]
    sys.modules[name] = module


def main() -> None:
    devkit, gt_dir, pred_dir, *frames = sys.argv[1:]
    root = Path(devkit) / "vod"
    _package("vod", root)
    _package("vod.frame", root / "frame")
    sys.path.insert(0, str(devkit))
    from vod.common.file_handling import get_frame_list_from_folder

    sys.modules["vod"].get_frame_list_from_folder = get_frame_list_from_folder  # vod/evaluation/evaluate.py imports it from vod
    from vod.evaluation import evaluation_common, kitti_official_evaluate

    gt = evaluation_common.get_label_annotations(gt_dir, frames)
    pred = evaluation_common.get_label_annotations(pred_dir, frames)
    out = {}
    for area, method in (("entire_area", 0), ("roi", 3)):
        with contextlib.redirect_stdout(io.StringIO()):
            result = kitti_official_evaluate.get_official_eval_result(gt, pred, [0, 1, 2], custom_method=method)
        out[area] = {key: float(value) for key, value in result[area].items()}  # "Car_3d_all", "Car_bev_all", "Car_aos_all", ...
    print(json.dumps(out))


if __name__ == "__main__":
    main()
