"""Panoptic quality as the SemanticKITTI benchmark counts it, against hand-computed cases."""

import numpy as np
import pytest

from caal.metrics import PanopticScores


def he_example():
    """The worked example of Kirillov et al. / the SemanticKITTI api (without its void points):
    classes 1 grass, 2 sky (stuff, instance 0), 3 person, 4 dog."""
    pred_c, pred_i, true_c, true_i = [], [], [], []

    def add(n, pc, pi, tc, ti):
        pred_c.extend([pc] * n), pred_i.extend([pi] * n), true_c.extend([tc] * n), true_i.extend([ti] * n)

    add(40, 1, 0, 1, 0), add(10, 2, 0, 1, 0)      # grass: 40 of 50 right, 10 called sky
    add(40, 2, 0, 2, 0), add(10, 1, 0, 2, 0)      # sky: 40 of 50 right, 10 called grass
    add(50, 3, 35, 4, 22)                         # a dog called a person
    add(150, 3, 8, 3, 33), add(50, 3, 8, 3, 42)   # persons: prediction 8 covers truth 33 and 42
    add(100, 3, 95, 3, 11)                        # prediction 95 is truth 11
    return [np.array(a) for a in (pred_c, pred_i, true_c, true_i)]


def test_the_worked_example_gives_the_published_figures():
    pred_c, pred_i, true_c, true_i = he_example()
    scores = PanopticScores(5)
    scores.add(pred_c, pred_i, true_c, true_i, np.full(len(pred_c), 10.0))
    s = scores.summary({1: "grass", 2: "sky", 3: "person", 4: "dog"})
    c = s["per_class"]
    # grass: IoU 40 / 60; person: IoUs 150/200 and 100/100, one FP (35), one FN (42); dog: one FN
    assert c["grass"]["SQ"] == pytest.approx(2 / 3) and c["grass"]["RQ"] == 1.0
    assert c["sky"]["PQ"] == pytest.approx(2 / 3)
    assert (c["person"]["TP"], c["person"]["FP"], c["person"]["FN"]) == (2, 1, 1)
    assert c["person"]["SQ"] == pytest.approx(0.875) and c["person"]["RQ"] == pytest.approx(2 / 3)
    assert c["dog"]["PQ"] == 0.0 and c["dog"]["FN"] == 1
    assert s["PQ"] == pytest.approx(0.47916666666666663)
    assert s["SQ"] == pytest.approx(0.5520833333333333)
    assert s["RQ"] == pytest.approx(2 / 3)


def test_a_missed_instance_counts_zero_and_its_range_band():
    # truth: a car near (10 points at 5 m) and one far (4 points at 50 m); the prediction finds only the near one
    true_c = np.array([1] * 14 + [0] * 6)
    true_i = np.array([1] * 10 + [2] * 4 + [0] * 6)
    pred_c = np.array([1] * 10 + [0] * 10)
    pred_i = np.array([7] * 10 + [0] * 10)
    range_m = np.array([5.0] * 10 + [50.0] * 4 + [30.0] * 6)
    scores = PanopticScores(3)
    scores.add(pred_c, pred_i, true_c, true_i, range_m)
    s = scores.summary()
    assert s["mIoU_all"] == pytest.approx(0.5)  # (1 + 0) / 2
    assert s["instance_recall"] == pytest.approx(0.5) and s["instance_precision"] == 1.0
    assert s["per_range"]["0-20 m"]["TP"] == 1 and s["per_range"]["40+ m"]["FN"] == 1
    assert s["per_range"]["40+ m"]["mIoU_all"] == 0.0
    # the background: 6 true points, the prediction's 10 hold them and the 4 missed ones
    assert s["per_class"]["background"]["SQ"] == pytest.approx(0.6)
    # with min_points 5, the missed 4-point car is not a false negative (as the LiDAR benchmark counts)
    small = PanopticScores(3, min_points=5)
    small.add(pred_c, pred_i, true_c, true_i, range_m)
    assert small.summary()["per_class"]["1"]["FN"] == 0


def test_frames_accumulate_the_same_however_they_are_split():
    rng = np.random.default_rng(2)
    frames = []
    for _ in range(6):
        n = 200
        tc = rng.integers(0, 3, n)
        ti = np.where(tc > 0, rng.integers(1, 5, n), 0)
        pc = np.where(rng.random(n) < 0.8, tc, rng.integers(0, 3, n))
        pi = np.where(pc > 0, np.where(rng.random(n) < 0.8, ti, rng.integers(1, 6, n)), 0)
        frames.append((pc, pi, tc, ti, rng.uniform(0, 60, n)))
    whole = PanopticScores(3)
    for f in frames:
        whole.add(*f)
    a, b = PanopticScores(3), PanopticScores(3)
    for f in frames[:2]:
        a.add(*f)
    for f in frames[2:]:
        b.add(*f)
    a = PanopticScores.from_dict(a.to_dict())
    a.merge(b)
    merged, direct = a.summary(), whole.summary()
    assert flat(merged).keys() == flat(direct).keys()
    for key, value in flat(direct).items():
        assert flat(merged)[key] == pytest.approx(value, nan_ok=True), key


def flat(tree, prefix=""):
    if isinstance(tree, dict):
        return {k: v for key, sub in tree.items() for k, v in flat(sub, f"{prefix}/{key}").items()}
    return {prefix: float(tree)}


def test_bad_arrays_are_refused():
    scores = PanopticScores(3)
    with pytest.raises(ValueError):
        scores.add(np.zeros(3), np.zeros(3), np.zeros(2), np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError):
        scores.add(np.array([5]), np.zeros(1), np.zeros(1), np.zeros(1), np.zeros(1))
