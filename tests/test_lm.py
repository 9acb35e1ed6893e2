"""The Levenberg-Marquardt solver of the joint calibration fits, against known minima and SciPy's least_squares."""

import cv2
import numpy as np
import pytest
from scipy.optimize import least_squares

from caal.calibration.lm import robust_cost, robust_lm


def curve_problem(rng, outliers: float):
    """Residuals of y = a exp(-b t) + c sin(d t) + e (5 parameters, 60 samples) with Gaussian noise and a share of
    gross outliers; returns (fun, jac, truth, start)."""
    truth = np.array([rng.uniform(1, 3), rng.uniform(0.5, 1.5), rng.uniform(0.5, 2), rng.uniform(1, 3), rng.uniform(-1, 1)])
    t = np.linspace(0, 6, 60)

    def model(p):
        with np.errstate(over="ignore", invalid="ignore"):  # a rejected trial step may overflow
            return p[0] * np.exp(-p[1] * t) + p[2] * np.sin(p[3] * t) + p[4]

    y = model(truth) + rng.normal(0, 0.05, t.size)
    bad = rng.uniform(size=t.size) < outliers
    y[bad] += rng.choice([-1, 1], bad.sum()) * rng.uniform(1, 4, bad.sum())

    def fun(p):
        with np.errstate(over="ignore", invalid="ignore"):
            return (model(p) - y) / 0.05

    def jac(p):
        return np.stack([np.exp(-p[1] * t), -p[0] * t * np.exp(-p[1] * t), np.sin(p[3] * t), p[2] * t * np.cos(p[3] * t), np.ones_like(t)], axis=1) / 0.05

    return fun, jac, truth, truth + rng.normal(0, 0.05, 5)


def test_noise_free_data_gives_the_true_parameters():
    rng = np.random.default_rng(0)
    for _ in range(20):
        fun, jac, truth, start = curve_problem(rng, 0.0)
        y_clean = fun(truth) * 0.05  # the noise the problem drew, to remove it

        def clean(p, fun=fun, offset=y_clean):
            return fun(p) - offset / 0.05

        fit = robust_lm(clean, jac, start)
        assert fit.converged
        np.testing.assert_allclose(fit.x, truth, atol=1e-7)


@pytest.mark.parametrize("loss, outliers", [("linear", 0.0), ("huber", 0.15)])
def test_the_minimum_is_scipys_and_as_near(loss, outliers):
    rng = np.random.default_rng(1)
    for _ in range(30):
        fun, jac, truth, start = curve_problem(rng, outliers)
        ours = robust_lm(fun, jac, start, loss=loss, f_scale=2.0)
        theirs = least_squares(fun, start, jac=jac, method="trf", loss=loss, f_scale=2.0, x_scale="jac")
        # the minimum itself: SciPy's trust-region solver run far past its default tolerances
        minimum = least_squares(fun, start, jac=jac, method="trf", loss=loss, f_scale=2.0, x_scale="jac", ftol=1e-15, xtol=1e-15, gtol=1e-15)
        assert ours.converged
        assert ours.cost - minimum.cost <= max(10 * (theirs.cost - minimum.cost), 1e-8 * minimum.cost)
        # both stop at the same tolerances: ours lands about as near the minimum as SciPy's default stop
        assert np.abs(ours.x - minimum.x).max() <= max(10 * np.abs(theirs.x - minimum.x).max(), 1e-5)
        np.testing.assert_array_equal(ours.fun, fun(ours.x))


def test_huber_resists_outliers_that_pull_plain_least_squares_off():
    rng = np.random.default_rng(2)
    errors = {"linear": [], "huber": []}
    for _ in range(20):
        fun, jac, truth, start = curve_problem(rng, 0.2)
        for loss in errors:
            errors[loss].append(np.abs(robust_lm(fun, jac, start, loss=loss, f_scale=2.0).x - truth).max())
    assert np.median(errors["huber"]) < np.median(errors["linear"]) / 2


def camera_pose_problem(rng):
    """Residuals (px / 0.5 px) of 60 points at 3-6 m projected by a pinhole camera at pose (rvec, tvec), a fifth of
    them moved by up to 80 px; returns (fun, jac, truth)."""
    camera = np.array([[800.0, 0, 640], [0, 800.0, 360], [0, 0, 1]])
    points = rng.uniform([-1, -1, 3], [1, 1, 6], (60, 3))
    truth = np.concatenate([rng.normal(size=3) * 0.2, rng.normal(size=3) * 0.2])
    seen = cv2.projectPoints(points, truth[:3], truth[3:], camera, np.zeros(5))[0].reshape(-1, 2) + rng.normal(0, 0.5, (60, 2))
    moved = rng.uniform(size=60) < 0.2
    seen[moved] += rng.uniform(-80, 80, (int(moved.sum()), 2))

    def fun(x):
        return ((cv2.projectPoints(points, x[:3].copy(), x[3:].copy(), camera, np.zeros(5))[0].reshape(-1, 2) - seen) / 0.5).ravel()

    def jac(x):
        return cv2.projectPoints(points, x[:3].copy(), x[3:].copy(), camera, np.zeros(5))[1][:, :6] / 0.5

    return fun, jac, truth


def test_far_starts_with_outliers_reach_the_minimum_and_say_so():
    """Starts up to ~0.2 rad and ~0.4 m off, most residuals beyond Huber's f_scale at first: the fit neither runs
    off to a plateau far away nor claims a minimum it has not reached."""
    # seed 8: without the trust radius 2 of its 40 fits run off to a plateau far away; seed 16: without the
    # column scale's floor one stops short
    rng = np.random.default_rng(8)
    for trial in range(80):
        if trial == 40:
            rng = np.random.default_rng(16)
        fun, jac, truth = camera_pose_problem(rng)
        start = truth + rng.normal(size=6) * [0.05, 0.05, 0.05, 0.1, 0.1, 0.1] * (1 + trial % 4)
        ours = robust_lm(fun, jac, start, loss="huber", f_scale=2.0)
        minimum = least_squares(fun, start, jac=jac, method="trf", loss="huber", f_scale=2.0, x_scale="jac", ftol=1e-15, xtol=1e-15, gtol=1e-15, max_nfev=2000)
        assert ours.converged
        assert ours.cost - minimum.cost <= 1e-8 * minimum.cost
        np.testing.assert_allclose(ours.x, minimum.x, atol=1e-6)


def test_a_fit_that_cannot_lower_the_cost_says_it_did_not_converge():
    rng = np.random.default_rng(5)
    fun, jac, truth = camera_pose_problem(rng)
    start = truth + 0.05
    fit = robust_lm(fun, lambda x: -jac(x), start, loss="huber", f_scale=2.0)  # every step points uphill
    assert not fit.converged
    assert fit.cost <= robust_cost(fun(start), "huber", 2.0)
    np.testing.assert_array_equal(fit.x, start)


def test_the_cost_is_scipys_definition():
    r = np.array([0.5, -1.0, 3.0, -7.0])
    assert robust_cost(r, "linear", 2.0) == pytest.approx(0.5 * np.sum(r**2))
    # Huber: r^2 within f_scale = 2, 2 * 2 |r| - 4 beyond
    assert robust_cost(r, "huber", 2.0) == pytest.approx(0.5 * (0.25 + 1.0 + (12 - 4) + (28 - 4)))


def test_running_out_of_evaluations_is_reported():
    rng = np.random.default_rng(3)
    fun, jac, truth, start = curve_problem(rng, 0.0)
    fit = robust_lm(fun, jac, start + 0.5, max_nfev=2)
    assert not fit.converged and fit.nfev <= 2


def test_an_unknown_loss_or_a_scale_that_is_not_positive_is_refused():
    with pytest.raises(ValueError, match="loss"):
        robust_lm(lambda x: x, lambda x: np.eye(2), np.zeros(2), loss="cauchy")
    with pytest.raises(ValueError, match="f_scale"):
        robust_lm(lambda x: x, lambda x: np.eye(2), np.zeros(2), loss="huber", f_scale=0.0)
