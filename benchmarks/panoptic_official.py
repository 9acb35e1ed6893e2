"""caal evaluate's panoptic quality against the official SemanticKITTI evaluator, on the same label sets.

Each label set (simulated drives and the real Astyx frames, labeled by caal label with several methods) is
scored by ``caal evaluate``'s own code path; every frame's arrays that go into caal's accumulator also go
into the official ``PanopticEval`` (semantic-kitti-api ``auxiliary/eval_np.py``, from a clone you name:
it is not part of caal) with no ignored class and ``min_points`` 1. Prints both and the largest per-class
difference; counts (TP, FP, FN) must agree exactly.

    git clone https://github.com/PRBonn/semantic-kitti-api /tmp/semantic-kitti-api
    python benchmarks/panoptic_official.py --api /tmp/semantic-kitti-api [--data ../shared/data]
"""

import argparse
import contextlib
import io
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

import caal.metrics as metrics
from caal.labeling import batch
from caal.sources import open_source
from caal.segmentation.box_masks import box_masks

#: the official evaluator's class, imported from the clone given by --api
PanopticEval = None
#: id(caal accumulator) -> the official evaluator fed the same frames
official = {}
_caal_add = metrics.PanopticScores.add


def add_to_both(self, pred_class, pred_instance, true_class, true_instance, range_m):
    """caal's add, then the same arrays into the official evaluator."""
    _caal_add(self, pred_class, pred_instance, true_class, true_instance, range_m)
    if id(self) not in official:
        with contextlib.redirect_stdout(io.StringIO()):  # it prints its class lists
            official[id(self)] = PanopticEval(self.num_classes, ignore=[], min_points=self.min_points)
    as_int = [np.asarray(a, np.int64) for a in (pred_class, pred_instance, true_class, true_instance)]
    official[id(self)].addBatchPanoptic(*as_int)


def run(name, data, fmt, masks, truth, method, preset):
    work = Path(tempfile.mkdtemp())
    cmd = ["caal", "label", str(data), "--masks", str(masks), "--out", str(work / "l"), "--quiet", "--workers", "2", "--method", method]
    if fmt:
        cmd += ["--format", fmt]
    if preset:
        cmd += ["--preset", preset]
    subprocess.run(cmd, check=True, capture_output=True)
    official.clear()
    scores, report = batch.evaluate_labels(work / "l", open_source(data, fmt), truth, masks_dir=masks)
    ev = list(official.values())[0]
    _, _, _, pq_all, sq_all, rq_all = ev.getPQ()
    p = scores["panoptic"]
    names = batch.labels_class_map(work / "l").names_by_id() | {0: "background"}
    worst = 0.0
    present = [c for c in range(len(pq_all)) if ev.pan_tp[c] + ev.pan_fp[c] + ev.pan_fn[c] > 0]
    for c in present:
        q = p["per_class"][names[c]]
        worst = max(worst, abs(q["PQ"] - pq_all[c]), abs(q["SQ"] - sq_all[c]), abs(q["RQ"] - rq_all[c]))
        assert (q["TP"], q["FP"], q["FN"]) == (ev.pan_tp[c], ev.pan_fp[c], ev.pan_fn[c]), (name, names[c])
    objects = [c for c in present if c > 0]  # caal's PQ: the mean over the object classes present
    theirs = [float(np.mean(a[objects])) for a in (pq_all, sq_all, rq_all)]
    worst = max(worst, *(abs(t - p[k]) for t, k in zip(theirs, ("PQ", "SQ", "RQ"))))
    print(f"| {name} | {len(report.done)} | {len(objects)} | {100 * p['PQ']:.2f} / {100 * p['SQ']:.2f} / {100 * p['RQ']:.2f} | "
          f"{100 * theirs[0]:.2f} / {100 * theirs[1]:.2f} / {100 * theirs[2]:.2f} | {worst:.1e} |")


def main() -> int:
    global PanopticEval
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--api", required=True, help="a clone of PRBonn/semantic-kitti-api")
    parser.add_argument("--data", default=str(Path(__file__).resolve().parents[2] / "shared" / "data"), help="the real data root (astyx/ in it)")
    args = parser.parse_args()
    sys.path.insert(0, str(Path(args.api) / "auxiliary"))
    from eval_np import PanopticEval  # the official evaluator, from the clone

    metrics.PanopticScores.add = add_to_both
    tmp = Path(tempfile.mkdtemp())
    sim = tmp / "sim"
    subprocess.run(["caal", "simulate", "labeling", "--out", str(sim), "--frames", "60", "--seed", "300", "--quiet"], check=True, capture_output=True)
    astyx = Path(args.data) / "astyx"
    astyx_masks = tmp / "astyx_masks"
    if astyx.is_dir():
        astyx_masks.mkdir()
        source = open_source(astyx, "astyx")
        for _, frame in source.read_frames(source.frame_ids()):
            (astyx_masks / f"{frame.image_id}.json").write_text(json.dumps(box_masks(frame)))
    print("| label set | frames | object classes | caal PQ / SQ / RQ (%) | official PanopticEval PQ / SQ / RQ (%) | largest difference |")
    print("|---|---|---|---|---|---|")
    run("simulator, robust", sim, "vod", sim / "masks", sim / "truth", "robust", None)
    run("simulator, paper full", sim, "vod", sim / "masks", sim / "truth", "paper", "full")
    run("simulator, paper A0", sim, "vod", sim / "masks", sim / "truth", "paper", "A0")
    if astyx.is_dir():
        run("Astyx (box masks, box truth), robust", astyx, "astyx", astyx_masks, None, "robust", None)
        run("Astyx (box masks, box truth), paper A0", astyx, "astyx", astyx_masks, None, "paper", "A0")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
