"""Metrics: calibration MRE/RMSE (paper Eqs. 13-14) and labeling PA, mIoU, precision, recall (Eqs. 32-33)."""

from __future__ import annotations

import numpy as np


def mean_reprojection_error(residuals_px: np.ndarray) -> float:
    """Eq. 13: mean Euclidean length of residuals (K, 2), px."""
    residuals_px = np.asarray(residuals_px, dtype=float).reshape(-1, 2)
    return float(np.mean(np.linalg.norm(residuals_px, axis=1))) if len(residuals_px) else float("nan")


def rms_reprojection_error(residuals_px: np.ndarray) -> float:
    """Eq. 14: root of the mean squared Euclidean residual (K, 2), px."""
    residuals_px = np.asarray(residuals_px, dtype=float).reshape(-1, 2)
    return float(np.sqrt(np.mean(np.sum(residuals_px**2, axis=1)))) if len(residuals_px) else float("nan")


# --- labeling metrics (paper Eqs. 32-33) -----------------------------------------------------------


def match_instances(pred_instance: np.ndarray, true_instance: np.ndarray) -> dict[int, tuple[int, float]]:
    """One-to-one matching of predicted to true instances of one frame by point IoU (Hungarian).

    Parameters
    ----------
    pred_instance, true_instance : (N,) instance ids per point, 0 = none

    Returns
    -------
    {pred_id: (true_id, IoU)} for pairs that share at least one point
    """
    from scipy.optimize import linear_sum_assignment

    pred_ids = np.unique(pred_instance[pred_instance > 0])
    true_ids = np.unique(true_instance[true_instance > 0])
    if len(pred_ids) == 0 or len(true_ids) == 0:
        return {}
    pred_index = np.searchsorted(pred_ids, pred_instance)
    true_index = np.searchsorted(true_ids, true_instance)
    both = (pred_instance > 0) & (true_instance > 0)
    intersection = np.zeros((len(pred_ids), len(true_ids)))
    np.add.at(intersection, (pred_index[both], true_index[both]), 1)
    pred_sizes = np.bincount(pred_index[pred_instance > 0], minlength=len(pred_ids))
    true_sizes = np.bincount(true_index[true_instance > 0], minlength=len(true_ids))
    iou = intersection / (pred_sizes[:, None] + true_sizes[None, :] - intersection)
    rows, cols = linear_sum_assignment(-iou)
    return {int(pred_ids[r]): (int(true_ids[c]), float(iou[r, c])) for r, c in zip(rows, cols) if intersection[r, c] > 0}


class LabelingScores:
    """Accumulates PA, mIoU, precision and recall over frames.

    Definitions (per frame, instances matched one-to-one by point IoU with the Hungarian method, then
    pooled over frames). Only points that project into the image are scored (nothing else can be
    labeled from a camera):

    - a point is *correct* if truth and prediction both call it background, or both put it on an
      object and the predicted instance is matched to its true instance;
    - PA = correct / scored points (Eq. 32), so false positives and misses both cost;
    - mIoU = mean point IoU over matched instance pairs (Eq. 33);
    - precision = correct object points / predicted object points; recall = correct object points /
      true object points.
    """

    def __init__(self):
        self.correct = self.correct_objects = self.annotated = self.predicted = self.truth = 0
        self.ious: list[float] = []
        self.true_instances = 0

    def add(self, pred_instance: np.ndarray, true_instance: np.ndarray, in_image: np.ndarray | None = None) -> None:
        if in_image is not None:
            pred_instance, true_instance = pred_instance[in_image], true_instance[in_image]
        matches = match_instances(pred_instance, true_instance)
        mapped = np.zeros(len(pred_instance), dtype=np.int64)
        for pred_id, (true_id, iou) in matches.items():
            mapped[pred_instance == pred_id] = true_id
            self.ious.append(iou)
        pred_obj, true_obj = pred_instance > 0, true_instance > 0
        correct_objects = int(np.sum(pred_obj & true_obj & (mapped == true_instance)))
        self.correct_objects += correct_objects
        self.correct += correct_objects + int(np.sum(~pred_obj & ~true_obj))
        self.annotated += len(pred_instance)
        self.predicted += int(pred_obj.sum())
        self.truth += int(true_obj.sum())
        self.true_instances += len(np.unique(true_instance[true_obj]))

    _COUNTS = ("correct", "correct_objects", "annotated", "predicted", "truth", "true_instances")

    def to_dict(self) -> dict:
        """The accumulated counts (JSON-ready), e.g. one frame's, for a resumable batch."""
        return {name: int(getattr(self, name)) for name in self._COUNTS} | {"ious": [float(v) for v in self.ious]}

    @classmethod
    def from_dict(cls, data: dict) -> "LabelingScores":
        scores = cls()
        for name in cls._COUNTS:
            setattr(scores, name, int(data[name]))
        scores.ious = [float(v) for v in data["ious"]]
        return scores

    def merge(self, other: "LabelingScores") -> None:
        """Add another accumulator's counts (a worker's share of the frames)."""
        self.correct += other.correct
        self.correct_objects += other.correct_objects
        self.annotated += other.annotated
        self.predicted += other.predicted
        self.truth += other.truth
        self.true_instances += other.true_instances
        self.ious += other.ious

    def summary(self) -> dict[str, float]:
        return {
            "PA": self.correct / self.annotated if self.annotated else float("nan"),
            "mIoU": float(np.mean(self.ious)) if self.ious else float("nan"),
            "precision": self.correct_objects / self.predicted if self.predicted else float("nan"),
            "recall": self.correct_objects / self.truth if self.truth else float("nan"),
            "matched_instances": len(self.ious),
            "true_instances": self.true_instances,
        }


def correct_points(pred_instance: np.ndarray, true_instance: np.ndarray) -> np.ndarray:
    """(N,) bool: the points :class:`LabelingScores` counts as correct (background on both sides, or an object
    point whose predicted instance is matched to its true instance), for one frame's scored points."""
    mapped = np.zeros(len(pred_instance), dtype=np.int64)
    for pred_id, (true_id, _) in match_instances(pred_instance, true_instance).items():
        mapped[pred_instance == pred_id] = true_id
    return np.where(pred_instance > 0, (true_instance > 0) & (mapped == true_instance), true_instance == 0)


def reliability(confidence: np.ndarray, correct: np.ndarray, bins: int = 10) -> tuple[list[tuple], float]:
    """Reliability of confidences (N,) against outcomes (N,) bool, in ``bins`` equal-width bins.

    Returns
    -------
    rows : per non-empty bin ``(low, high, count, mean confidence, fraction correct)``
    ece : expected calibration error, sum over bins of (bin share) * |mean confidence - fraction correct|
    """
    confidence, correct = np.asarray(confidence, dtype=float), np.asarray(correct, dtype=bool)
    edges = np.linspace(0.0, 1.0, bins + 1)
    index = np.clip(np.digitize(confidence, edges[1:-1]), 0, bins - 1)
    rows, ece = [], 0.0
    for b in range(bins):
        here = index == b
        if here.any():
            rows.append((float(edges[b]), float(edges[b + 1]), int(here.sum()), float(confidence[here].mean()), float(correct[here].mean())))
            ece += here.mean() * abs(confidence[here].mean() - correct[here].mean())
    return rows, float(ece)
