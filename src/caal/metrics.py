"""Metrics: calibration MRE/RMSE (paper Eqs. 13-14), labeling PA, mIoU, precision, recall (Eqs. 32-33) and panoptic quality."""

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

# --- panoptic quality (Kirillov et al.; the SemanticKITTI panoptic benchmark) ----------------------

#: range bands of the per-range figures, m: [0, 20), [20, 40), [40, inf)
RANGE_BANDS_M = (20.0, 40.0)


def _segments(classes: np.ndarray, instances: np.ndarray, cl: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Segment index per point of class ``cl`` (-1 elsewhere), the segments' ids and sizes."""
    in_class = classes == cl
    ids, index, sizes = np.unique(instances[in_class], return_inverse=True, return_counts=True)
    out = np.full(len(classes), -1, dtype=np.int64)
    out[in_class] = index
    return out, ids, sizes


def _band(range_m: float, bands_m=RANGE_BANDS_M) -> int:
    return int(np.searchsorted(np.asarray(bands_m), range_m, side="right"))


class PanopticScores:
    """Panoptic quality over frames, as the SemanticKITTI panoptic benchmark counts it, plus per-instance IoU.

    Per frame and class, the predicted and true *segments* are the points of that class with one instance
    id (class 0, the background, is one segment per frame: it is a class here, not void). A predicted and a
    true segment match when their point IoU exceeds 0.5 (then the match is unique): a true positive adds its
    IoU; an unmatched true segment is a false negative, an unmatched predicted one a false positive, both
    counted only with at least ``min_points`` points (1: every instance counts; the LiDAR benchmark uses 30).
    Per class ``SQ = sum IoU / TP``, ``RQ = TP / (TP + FP / 2 + FN / 2)``, ``PQ = SQ RQ``; ``PQ`` is their mean
    over the object classes present (in truth or prediction), ``PQ_all`` includes the background.

    Besides: every true object instance's IoU with the predicted instance the Hungarian matching gives it
    (class-blind, as :class:`LabelingScores`), 0 when it gets none - ``mIoU_all`` is their mean; instance
    recall and precision are TP / (TP + FN) and TP / (TP + FP) over the object classes pooled. Per range
    band (a segment's median point range, ``RANGE_BANDS_M``) the object classes are pooled.
    """

    def __init__(self, num_classes: int, min_points: int = 1, bands_m=RANGE_BANDS_M):
        self.num_classes, self.min_points, self.bands_m = int(num_classes), int(min_points), tuple(bands_m)
        shape = (self.num_classes,)
        self.tp, self.fp, self.fn = (np.zeros(shape, np.int64) for _ in range(3))
        self.iou = np.zeros(shape)
        bands = len(self.bands_m) + 1
        self.band_tp, self.band_fp, self.band_fn = (np.zeros(bands, np.int64) for _ in range(3))
        self.band_iou = np.zeros(bands)
        self.instance_ious: list[tuple[int, int, float]] = []  # (class, band, IoU) per true object instance

    def add(self, pred_class, pred_instance, true_class, true_instance, range_m) -> None:
        """One frame's scored points: classes and instance ids (N,) of prediction and truth, range (N,) m."""
        pred_class, true_class = np.asarray(pred_class, np.int64), np.asarray(true_class, np.int64)
        pred_instance, true_instance = np.asarray(pred_instance, np.int64), np.asarray(true_instance, np.int64)
        range_m = np.asarray(range_m, float)
        if not len(pred_class) == len(pred_instance) == len(true_class) == len(true_instance) == len(range_m):
            raise ValueError("every per-point array of a frame must have the same length")
        if max(pred_class.max(initial=0), true_class.max(initial=0)) >= self.num_classes or min(pred_class.min(initial=0), true_class.min(initial=0)) < 0:
            raise ValueError(f"class ids must lie in 0..{self.num_classes - 1}")
        for cl in np.union1d(np.unique(pred_class), np.unique(true_class)):
            p_index, _, p_sizes = _segments(pred_class, pred_instance, cl)
            t_index, _, t_sizes = _segments(true_class, true_instance, cl)
            both = (p_index >= 0) & (t_index >= 0)
            inter = np.zeros((len(p_sizes), len(t_sizes)))
            np.add.at(inter, (p_index[both], t_index[both]), 1)
            iou = inter / (p_sizes[:, None] + t_sizes[None, :] - inter) if inter.size else inter
            p_hit, t_hit = np.nonzero(iou > 0.5)
            matched_p, matched_t = np.zeros(len(p_sizes), bool), np.zeros(len(t_sizes), bool)
            matched_p[p_hit], matched_t[t_hit] = True, True
            self.tp[cl] += len(p_hit)
            self.iou[cl] += float(iou[p_hit, t_hit].sum())
            self.fn[cl] += int(np.sum(~matched_t & (t_sizes >= self.min_points)))
            self.fp[cl] += int(np.sum(~matched_p & (p_sizes >= self.min_points)))
            if cl == 0:
                continue
            t_band = np.array([_band(np.median(range_m[t_index == k]), self.bands_m) for k in range(len(t_sizes))], dtype=np.int64)
            p_band = np.array([_band(np.median(range_m[p_index == k]), self.bands_m) for k in range(len(p_sizes))], dtype=np.int64)
            np.add.at(self.band_tp, t_band[t_hit], 1)
            np.add.at(self.band_iou, t_band[t_hit], iou[p_hit, t_hit])
            np.add.at(self.band_fn, t_band[~matched_t & (t_sizes >= self.min_points)], 1)
            np.add.at(self.band_fp, p_band[~matched_p & (p_sizes >= self.min_points)], 1)
        # class-blind instance IoU of every true object instance (missed = 0)
        pred_obj = np.where(pred_class > 0, pred_instance + 1, 0)
        true_obj = np.where(true_class > 0, true_instance + 1, 0)
        matches = {t: iou for t, iou in match_instances(pred_obj, true_obj).values()}
        for t in np.unique(true_obj[true_obj > 0]):
            here = true_obj == t
            cl = int(np.bincount(true_class[here]).argmax())
            self.instance_ious.append((cl, _band(np.median(range_m[here]), self.bands_m), float(matches.get(int(t), 0.0))))

    _ARRAYS = ("tp", "fp", "fn", "iou", "band_tp", "band_fp", "band_fn", "band_iou")

    def to_dict(self) -> dict:
        """The accumulated counts (JSON-ready), for a resumable batch."""
        return {"num_classes": self.num_classes, "min_points": self.min_points, "bands_m": list(self.bands_m),
                "instance_ious": [list(v) for v in self.instance_ious]} | {name: getattr(self, name).tolist() for name in self._ARRAYS}

    @classmethod
    def from_dict(cls, data: dict) -> "PanopticScores":
        scores = cls(data["num_classes"], data["min_points"], data["bands_m"])
        for name in cls._ARRAYS:
            setattr(scores, name, np.asarray(data[name], dtype=getattr(scores, name).dtype))
        scores.instance_ious = [(int(c), int(b), float(v)) for c, b, v in data["instance_ious"]]
        return scores

    def merge(self, other: "PanopticScores") -> None:
        """Add another accumulator's counts (a worker's share of the frames)."""
        for name in self._ARRAYS:
            setattr(self, name, getattr(self, name) + getattr(other, name))
        self.instance_ious += other.instance_ious

    @staticmethod
    def _quality(tp, fp, fn, iou) -> dict:
        sq = iou / tp if tp else 0.0
        rq = tp / (tp + 0.5 * fp + 0.5 * fn) if tp + fp + fn else float("nan")
        return {"PQ": sq * rq, "SQ": sq, "RQ": rq, "TP": int(tp), "FP": int(fp), "FN": int(fn)}

    def summary(self, class_names: dict[int, str] | None = None) -> dict:
        """PQ, SQ, RQ (object classes), PQ_all, mIoU_all, instance recall / precision, ``per_class`` and ``per_range``."""
        names = {0: "background"} | {k: v for k, v in (class_names or {}).items() if k > 0}
        present = [c for c in range(self.num_classes) if self.tp[c] + self.fp[c] + self.fn[c] > 0]
        per_class = {names.get(c, str(c)): self._quality(self.tp[c], self.fp[c], self.fn[c], self.iou[c]) for c in present}
        objects = [names.get(c, str(c)) for c in present if c > 0]
        ious = np.array([v for _, _, v in self.instance_ious]) if self.instance_ious else np.zeros(0)
        for c in present:
            mine = [v for k, _, v in self.instance_ious if k == c]
            per_class[names.get(c, str(c))]["mIoU_all"] = float(np.mean(mine)) if mine else float("nan")
            per_class[names.get(c, str(c))]["instances"] = len(mine)
        tp, fp, fn = (int(sum(a[c] for c in present if c > 0)) for a in (self.tp, self.fp, self.fn))
        edges = (0.0, *self.bands_m)
        per_range = {}
        for b in range(len(edges)):
            mine = [v for _, k, v in self.instance_ious if k == b]
            band = f"{edges[b]:g}-{edges[b + 1]:g} m" if b + 1 < len(edges) else f"{edges[b]:g}+ m"
            per_range[band] = self._quality(self.band_tp[b], self.band_fp[b], self.band_fn[b], self.band_iou[b]) | {
                "mIoU_all": float(np.mean(mine)) if mine else float("nan"), "instances": len(mine)}
        mean = lambda key, keys: float(np.mean([per_class[k][key] for k in keys])) if keys else float("nan")  # noqa: E731
        return {
            "PQ": mean("PQ", objects), "SQ": mean("SQ", objects), "RQ": mean("RQ", objects),
            "PQ_all": mean("PQ", list(per_class)),
            "mIoU_all": float(ious.mean()) if len(ious) else float("nan"),
            "instance_recall": tp / (tp + fn) if tp + fn else float("nan"),
            "instance_precision": tp / (tp + fp) if tp + fp else float("nan"),
            "true_instances": len(ious),
            "per_class": per_class,
            "per_range": per_range,
        }
