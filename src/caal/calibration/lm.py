"""Levenberg-Marquardt with an optional Huber loss, on the dense normal equations.

The joint calibration problems have ~1400 residuals and ~150 parameters (7 shared, 6 per board). SciPy's
trust-region solver (``least_squares(method="trf")``) takes a full SVD of the Jacobian at every step, ~15 ms
at that size; the normal equations ``J^T W J`` cost ~2 ms and their Cholesky solve a fraction of that. The
columns are scaled to a unit diagonal first (Jacobi), so that radians, metres and the log board scale weigh
alike (floored by the plain column norm under a robust loss), and the damping follows Nielsen's rule, starting
small: the fits start from Kabsch and planar PnP, near the minimum. A step never leaves a trust radius that
starts at the start's own scaled size and adapts as SciPy's does, so a poor start cannot run off to a plateau
far away (where every residual is beyond Huber's scale, the cost is flat too). For the Huber loss the gradient
weighs each residual by the loss's derivative (``min(1, f_scale / |r|)``) and the curvature by SciPy's
``rho' + 2 rho'' r^2`` (1 inside ``f_scale``, 0 outside); a step is kept only when it lowers the robust cost.

The cost is SciPy's (``0.5 * sum rho(r^2)``) and the tolerances its defaults (``ftol``, ``xtol``, ``gtol`` 1e-8,
with SciPy's rules for the first two; the gradient test is on the scaled gradient), so both stop near the same
minimum (tests/test_lm.py checks it against SciPy run to far tighter tolerances).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import LinAlgError, cho_factor, cho_solve

#: SciPy's default tolerances: relative cost change, relative step, largest scaled gradient entry
_FTOL = _XTOL = _GTOL = 1e-8
#: first damping, relative to the scaled normal matrix's unit diagonal (1e-3, the textbook start, took 9-10 steps
#: instead of 3-4 on 24-pose sessions)
_INITIAL_DAMPING = 1e-6
#: beyond this damping no step is worth trying: the fit has stalled
_MAX_DAMPING = 1e12
#: a column's scale is at least this fraction of its plain (unweighted) squared norm, under a robust loss
_SCALE_FLOOR = 1e-3


@dataclass
class LMResult:
    """x : (n,) the parameters; fun : (m,) the residuals there; cost : 0.5 * sum of the loss over them;
    nfev, njev : residual and Jacobian evaluations; converged : False when ``max_nfev`` ran out first."""

    x: np.ndarray
    fun: np.ndarray
    cost: float
    nfev: int
    njev: int
    converged: bool


def robust_cost(residuals: np.ndarray, loss: str, f_scale: float) -> float:
    """``0.5 * sum rho`` as SciPy's ``least_squares`` defines it: ``r^2`` ("linear") or Huber's ``r^2`` inside
    ``f_scale`` and ``2 f_scale |r| - f_scale^2`` outside ("huber")."""
    with np.errstate(over="ignore", invalid="ignore"):  # a wild trial step costs inf (or NaN) and is refused
        if loss == "linear":
            return 0.5 * float(residuals @ residuals)
        size = np.abs(residuals)
        return 0.5 * float(np.sum(np.where(size <= f_scale, size**2, 2.0 * f_scale * size - f_scale**2)))


def _weights(residuals: np.ndarray, loss: str, f_scale: float) -> np.ndarray:
    if loss == "linear":
        return np.ones_like(residuals)
    return np.minimum(1.0, f_scale / np.maximum(np.abs(residuals), 1e-300))


def _curvatures(residuals: np.ndarray, loss: str, f_scale: float) -> np.ndarray:
    """Each residual's weight in the Gauss-Newton curvature, SciPy's ``rho' + 2 rho'' r^2``: 1 inside Huber's
    ``f_scale`` and 0 outside (there the loss is linear in |r|: it pulls, but does not bend; SciPy floors it at
    machine epsilon)."""
    if loss == "linear":
        return np.ones_like(residuals)
    return (np.abs(residuals) <= f_scale).astype(float)


def robust_lm(fun, jac, x0: np.ndarray, loss: str = "linear", f_scale: float = 1.0, max_nfev: int = 100) -> LMResult:
    """Minimise ``0.5 * sum rho(fun(x)^2)`` from ``x0`` (n,); ``fun(x)`` gives the (m,) residuals and ``jac(x)``
    their (m, n) Jacobian; ``loss`` "linear" or "huber" with ``f_scale`` (> 0) the residual where it turns linear.

    ``converged`` is True only when a stopping rule held: the scaled gradient vanished, an accepted step changed
    the cost or the parameters by less than the tolerances, or the step left at small damping is that small. It is
    False when ``max_nfev`` ran out or the damping grew past :data:`_MAX_DAMPING` (the fit stalled)."""
    if loss not in ("linear", "huber"):
        raise ValueError(f"loss must be 'linear' or 'huber', not {loss!r}")
    if not f_scale > 0:
        raise ValueError(f"f_scale must be > 0, not {f_scale}")
    x = np.array(x0, dtype=float)
    r = fun(x)
    cost = robust_cost(r, loss, f_scale)
    nfev, njev, damping, growth, radius = 1, 0, _INITIAL_DAMPING, 2.0, None
    while nfev < max_nfev:
        J = jac(x)
        njev += 1
        gradient = J.T @ (_weights(r, loss, f_scale) * r)
        normal = (J * _curvatures(r, loss, f_scale)[:, None]).T @ J
        # unit diagonal; floored by the plain column norm, so that a parameter whose residuals all lie beyond
        # Huber's f_scale (no curvature) keeps its units instead of taking a huge step
        scale = np.sqrt(np.maximum(np.diag(normal), _SCALE_FLOOR * np.einsum("ij,ij->j", J, J)))
        scale[scale == 0] = 1.0  # a parameter no residual depends on: no gradient, no step
        normal /= np.outer(scale, scale)
        gradient /= scale
        if np.max(np.abs(gradient), initial=0.0) < _GTOL:
            return LMResult(x, r, cost, nfev, njev, True)
        if radius is None:  # SciPy's first trust radius: the start's own size, in the scaled units
            radius = float(np.linalg.norm(x * scale)) or 1.0
        while True:
            if damping > _MAX_DAMPING:  # no step lowers the cost: stalled
                return LMResult(x, r, cost, nfev, njev, False)
            try:
                step_scaled = -cho_solve(cho_factor(normal + damping * np.eye(len(x))), gradient)
            except LinAlgError:  # not positive definite at this damping
                damping, growth = damping * growth, growth * 2
                continue
            length = float(np.linalg.norm(step_scaled))
            if length > radius:  # a step never leaves the trust radius (a plateau far away is not a minimum)
                step_scaled *= radius / length
                length = radius
            step = step_scaled / scale
            if np.linalg.norm(step) < _XTOL * (_XTOL + np.linalg.norm(x)):
                # converged only where the damping is small: a large one makes any step tiny
                return LMResult(x, r, cost, nfev, njev, damping <= 1.0)
            x_new = x + step
            r_new = fun(x_new)
            nfev += 1
            cost_new = robust_cost(r_new, loss, f_scale)
            predicted = -(gradient @ step_scaled + 0.5 * step_scaled @ normal @ step_scaled)
            ratio = (cost - cost_new) / predicted if predicted > 0 else -1.0
            if ratio < 0.25:  # the model was poor at this length
                radius = 0.25 * length
            elif ratio > 0.75 and length >= 0.95 * radius:
                radius *= 2.0
            if ratio > 0:  # accepted: Nielsen's damping update
                damping *= max(1.0 / 3.0, 1.0 - (2.0 * ratio - 1.0) ** 3)
                growth = 2.0
                break
            damping, growth = damping * growth, growth * 2
            if nfev >= max_nfev:
                return LMResult(x, r, cost, nfev, njev, False)
        reduction = cost - cost_new
        x, r, cost_before, cost = x_new, r_new, cost, cost_new
        # SciPy's rules: a small relative cost change where the model predicted it well, or a small step
        if (reduction < _FTOL * cost_before and ratio > 0.25) or np.linalg.norm(step) < _XTOL * (_XTOL + np.linalg.norm(x)):
            return LMResult(x, r, cost, nfev, njev, True)
    return LMResult(x, r, cost, nfev, njev, False)
