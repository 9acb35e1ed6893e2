"""camera.yaml as a prior of the ML estimate: checked against the board views, refined, carried into the covariance.

A session's board views and the radar's ranges say something about the camera's focal length, principal
point and leading radial distortion, so the session can test the intrinsics it was given and refine
them. How much depends on the geometry: an A4 board 3-6 m away is nearly an affine view, where the
corners alone hardly fix the focal length, and what ties it down is the radar's range across the poses'
depth spread (about 0.5 % with 24 poses). The stage runs after the fixed-intrinsics fit of
:func:`caal.calibration.ml.solve_ml`:

1. **The session alone.** One Gauss-Newton step of the joint problem (board views and radar ranges) with
   the intrinsics free and no prior on them gives what the session says the intrinsics are, with their
   covariance (inflated when the poses scatter more than the noise model says: a pose-clustered sandwich).
2. **Check.** The difference to camera.yaml, against the sum of that covariance and camera.yaml's own
   covariance, is a chi-square on the free parameters, and the focal length's alone a one-parameter
   test (:func:`consistency`); when either fails (together at most ``1 - intrinsics.check_probability``
   of right camera.yamls) a one-line message names the estimated correction. camera.yaml's covariance is then scaled up until the
   disagreement is typical (:func:`prior_inflation`): its stated sigma was evidently too small.
3. **Refine** (``intrinsics.refine``; auto: when the check fails): the joint fit with the intrinsics
   free under camera.yaml's prior and the board scale held to the print (``board_scale_sigma``). The
   covariance is the joint one: it holds the intrinsics' uncertainty. A camera.yaml the check cannot
   fault is held: refining it adds the session's own noise (~0.5 % in focal length for 24 poses of an
   A4 board, as much as the prior) and costs the extrinsic more than it gains.
4. **Not refined**: the covariance adds what camera.yaml's uncertainty moves the extrinsic by (the
   first-order "consider" covariance ``A^-1 + S Sigma S^T``, ``S = A^-1 B`` the extrinsic's sensitivity to
   the intrinsics).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import least_squares
from scipy.special import chdtri
from threadpoolctl import threadpool_limits

from caal.calibration.ml import _MAX_FUNCTION_EVALUATIONS, _Problem
from caal.errors import CaalError

#: the camera parameters the joint estimate can refine (:attr:`caal.model.CameraModel.parameter_names`)
REFINABLE_INTRINSICS = ("fx", "fy", "cx", "cy", "k1", "k2")


@dataclass
class IntrinsicsPrior:
    """camera.yaml as a prior on the refinable intrinsics.

    Attributes
    ----------
    camera : the given model
    index : (n,) indices into ``camera.parameters`` of the free parameters
    covariance : (n, n) their prior covariance: camera.yaml's ``intrinsics_sigma`` (independent), else the
        configured defaults, where fx and fy share one focal-length error (their ratio, the pixels' aspect,
        known to ``aspect_sigma_fraction``)
    source : "camera.yaml", "defaults" or "camera.yaml and defaults"
    """

    camera: object
    index: np.ndarray
    covariance: np.ndarray
    source: str

    @property
    def sigma(self) -> np.ndarray:
        """(n,) prior 1-sigma."""
        return np.sqrt(np.diag(self.covariance))

    @property
    def sqrt_information(self) -> np.ndarray:
        """(n, n) W with W^T W = covariance^-1: the prior's residual rows are W (value - given)."""
        return np.linalg.cholesky(np.linalg.inv(self.covariance)).T

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self.camera.parameter_names[i] for i in self.index)

    @property
    def given(self) -> np.ndarray:
        return self.camera.parameters[self.index]

    def arrays(self, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(K (3, 3), distortion (D,)) with the free parameters set to ``values`` (n,)."""
        parameters = self.camera.parameters
        parameters[self.index] = values
        K = self.camera.camera_matrix.copy()
        K[0, 0], K[1, 1], K[0, 2], K[1, 2] = parameters[:4]
        return K, parameters[4:]


def intrinsics_prior(camera, config) -> IntrinsicsPrior | None:
    """The prior on :data:`REFINABLE_INTRINSICS` (a camera.yaml sigma of 0 holds that parameter); None for a
    fisheye, or when camera.yaml holds them all."""
    if camera.is_fisheye:
        return None
    stated = camera.intrinsics_sigma or {}
    settings = config.intrinsics
    names = camera.parameter_names
    K = camera.camera_matrix
    defaults = {"fx": settings.focal_sigma_fraction * K[0, 0], "fy": settings.focal_sigma_fraction * K[1, 1], "cx": settings.principal_point_sigma_px,
                "cy": settings.principal_point_sigma_px, "k1": settings.distortion_sigma, "k2": settings.distortion_sigma}
    values = dict(zip(names, camera.parameters))
    # a sigma of 0 (or one below double precision's reach of the value) holds the parameter as given
    free = [n for n in REFINABLE_INTRINSICS if n in names and stated.get(n, defaults[n]) > 1e-9 * max(1.0, abs(values[n]))]
    if not free:
        return None
    covariance = np.diag([stated.get(n, defaults[n]) ** 2 for n in free])
    if "fx" in free and "fy" in free and "fx" not in stated and "fy" not in stated:
        # one focal-length error for both axes; their ratio (the pixel aspect) is known to aspect_sigma_fraction
        i, j = free.index("fx"), free.index("fy")
        focal, aspect = settings.focal_sigma_fraction, settings.aspect_sigma_fraction
        covariance[i, i] = K[0, 0] ** 2 * (focal**2 + aspect**2 / 4)
        covariance[j, j] = K[1, 1] ** 2 * (focal**2 + aspect**2 / 4)
        covariance[i, j] = covariance[j, i] = K[0, 0] * K[1, 1] * (focal**2 - aspect**2 / 4)
    from_file = [n for n in REFINABLE_INTRINSICS if n in stated]
    source = "camera.yaml" if len(from_file) == len(REFINABLE_INTRINSICS) else "camera.yaml and defaults" if from_file else "defaults"
    return IntrinsicsPrior(camera, np.array([names.index(n) for n in free], dtype=int), covariance, source)


@dataclass
class IntrinsicsStage:
    """What :func:`intrinsics_stage` gives back.

    Attributes
    ----------
    camera : the camera model of the estimate (the refined one, with ``intrinsics_sigma``, or the given one)
    T_cam_radar : (4, 4); boards : (K, 6) rvec, tvec per pose; log_scale : the board scale's log
    covariance : (6, 6) of the extrinsic, the intrinsics' uncertainty included
    residuals : whitened residuals at the estimate; num_parameters : the parameters fitted
    report : extrinsics.yaml's ``intrinsics`` block (empty for a fisheye camera)
    """

    camera: object
    T_cam_radar: np.ndarray
    boards: np.ndarray
    log_scale: float
    covariance: np.ndarray
    residuals: np.ndarray
    num_parameters: int
    report: dict


def _inverse(matrix: np.ndarray, source) -> np.ndarray:
    try:
        inverse = np.linalg.inv(matrix)
    except np.linalg.LinAlgError as exc:
        raise CaalError("the estimate is not observable from these poses (singular information matrix)", source) from exc
    if not np.all(np.isfinite(inverse)):
        raise CaalError("the estimate is not observable from these poses (singular information matrix)", source)
    return inverse


def _state(T_cam_radar: np.ndarray, log_scale: float, intrinsics: np.ndarray, boards: np.ndarray) -> np.ndarray:
    """The parameter vector of a :class:`_Problem` with free intrinsics, linearised at ``T_cam_radar`` (omega = 0)."""
    return np.concatenate([np.zeros(3), T_cam_radar[:3, 3], [log_scale], intrinsics, np.asarray(boards, dtype=float).ravel()])


@dataclass
class ViewEstimate:
    """What the session alone (board views and radar ranges, no camera.yaml prior) says the free intrinsics are.

    Attributes
    ----------
    values : (n,); covariance : (n, n), the noise model's covariance times ``inflation``
    inflation : >= 1: how much more the estimate scatters between poses than the noise model says (the
        pose-clustered sandwich covariance over the model's, mean over the parameters' variances); real
        corner and radar errors are neither white nor Gaussian (detector biases, sidelobe peaks)
    """

    values: np.ndarray
    covariance: np.ndarray
    inflation: float


def board_view_estimate(problem: _Problem, x: np.ndarray, J: np.ndarray | None = None, r: np.ndarray | None = None) -> ViewEstimate | None:
    """The board views' own estimate of the free intrinsics (:class:`ViewEstimate`), or None when they do not
    fix them (a singular information matrix).

    One Gauss-Newton step from ``x`` over every row but the intrinsics' prior rows (the board-scale prior
    stays: it is the print, not camera.yaml). The sandwich's "meat" sums, per pose, the outer product of
    its rows' gradient at the linearised optimum. ``J``, ``r``: the problem's Jacobian and residuals at ``x``
    when the caller has them.
    """
    J = problem.jacobian(x) if J is None else J
    r = problem.residuals(x) if r is None else r
    start, n = int(problem.row_starts[-1]), problem.num_intrinsics
    keep = np.ones(len(r), dtype=bool)
    keep[start : start + n] = False
    information = J[keep].T @ J[keep]
    try:
        covariance = np.linalg.inv(information)
    except np.linalg.LinAlgError:
        return None
    if not np.all(np.isfinite(covariance)) or np.any(np.diag(covariance) <= 0):
        return None
    step = -covariance @ (J[keep].T @ r[keep])
    linearised = r + J @ step
    starts = problem.row_starts
    scores = np.array([J[a:b].T @ linearised[a:b] for a, b in zip(starts[:-1], starts[1:])])  # (K, P)
    poses = len(scores)
    sandwich = covariance @ (scores.T @ scores) @ covariance * poses / max(poses - 1, 1)
    block = slice(7, 7 + n)
    inflation = max(1.0, float(np.mean(np.diag(sandwich)[block] / np.diag(covariance)[block])))
    return ViewEstimate(x[block] + step[block], covariance[block, block] * inflation, inflation)


class _DataWeighted:
    """A :class:`_Problem` whose data rows (corners, radar) are scaled by ``weight``, its prior rows not."""

    def __init__(self, problem: _Problem, weight: float):
        self.problem, self.weight, self.rows = problem, weight, int(problem.row_starts[-1])

    def residuals(self, x):
        r = self.problem.residuals(x)
        r[: self.rows] *= self.weight
        return r

    def jacobian(self, x):
        J = self.problem.jacobian(x)
        J[: self.rows] *= self.weight
        return J


def _consider_covariance(J: np.ndarray, r: np.ndarray, row_starts: np.ndarray, n: int, prior_covariance: np.ndarray,
                         source) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(6, 6) covariance of the extrinsic estimated with the intrinsics held, plus what their prior covariance
    (n, n) moves it by: ``A^-1 + S Sigma S^T`` with ``S = A^-1 B``. ``J``, ``r``: the data rows' Jacobian and
    residuals (no prior rows) with the ``n`` intrinsics' columns after the board scale's; ``row_starts``
    (K + 1,): each pose's first row.

    ``A^-1`` is scaled, per parameter, by how much more the estimate scatters between poses than the noise
    model says (the pose-clustered sandwich over the model's variance, never below 1): what a pose's frames
    share (the reflector seen a little off its apex, a clutter return beside it) the model does not see,
    and two recordings of one rig then disagree by more than it says.

    Returns that covariance, the noise part ``A^-1`` (6, 6) alone and the extrinsic's rows of ``S`` (6, n):
    two sessions holding the same camera.yaml share its error, so their difference has covariance
    ``A1^-1 + A2^-1 + (S1 - S2) Sigma (S1 - S2)^T`` (:mod:`caal.calibration.target_check`)."""
    columns = np.ones(J.shape[1], dtype=bool)
    columns[7 : 7 + n] = False
    J_held, J_intrinsics = J[:, columns], J[:, ~columns]
    A_inverse = _inverse(J_held.T @ J_held, source)
    sensitivity = A_inverse @ (J_held.T @ J_intrinsics)  # minus d(estimate)/d(intrinsics)
    linearised = r - J_held @ (A_inverse @ (J_held.T @ r))
    scores = np.array([J_held[a:b].T @ linearised[a:b] for a, b in zip(row_starts[:-1], row_starts[1:])])  # (K, P)
    poses = len(scores)
    if poses > 7:  # fewer poses than the extrinsic and scale have parameters say nothing of their scatter
        sandwich = A_inverse @ (scores.T @ scores) @ A_inverse * poses / (poses - 1)
        scale = np.sqrt(np.maximum(1.0, np.diag(sandwich) / np.diag(A_inverse)))
        A_inverse = A_inverse * np.outer(scale, scale)
    covariance = A_inverse + sensitivity @ prior_covariance @ sensitivity.T
    return covariance[:6, :6], A_inverse[:6, :6], sensitivity[:6]


def _named(names, values) -> dict:
    return {name: float(v) for name, v in zip(names, values)}


def _correction_text(name: str, delta: float, sigma: float, given: float) -> str:
    if name in ("fx", "fy"):
        return f"{name} {100 * delta / given:+.2f} % (+-{100 * sigma / given:.2f} %)"
    if name in ("cx", "cy"):
        return f"{name} {delta:+.1f} px (+-{sigma:.1f})"
    return f"{name} {delta:+.4f} (+-{sigma:.4f})"


def consistency(prior: IntrinsicsPrior, estimate: ViewEstimate, views: int, probability: float) -> dict:
    """Whether the board views' intrinsics ``estimate`` agree with camera.yaml's: two tests, each at half the
    false-alarm rate ``1 - probability`` (together at most ``1 - probability``).

    - the chi-square of the difference over all free parameters, against the sum of both covariances;
    - a one-parameter test of the focal length alone (the mean relative difference of fx and fy): a
      focal length 1-2 % off, the common error, is diluted among six parameters in the chi-square.

    Returns ``{chi2, dof, limit, focal, consistent, corrections, correction_sigma}`` (``focal``: the
    relative difference, its sigma, z and the limit on z**2; absent without a free focal length) and,
    when inconsistent, ``message``: one line naming the parameters off by two (combined) sigmas or more,
    largest first (the focal lengths when only their test fired).
    """
    values, covariance = estimate.values, estimate.covariance
    delta = values - prior.given
    combined = covariance + prior.covariance
    chi2 = float(delta @ np.linalg.solve(combined, delta))
    dof = len(delta)
    each = 1.0 - 0.5 * (1.0 - probability)
    limit = float(chdtri(dof, 1.0 - each))
    sigma = np.sqrt(np.diag(combined))
    z = delta / sigma
    out = {"chi2": chi2, "dof": dof, "limit": limit, "corrections": _named(prior.names, delta),
           "correction_sigma": _named(prior.names, np.sqrt(np.diag(covariance)))}
    focal = [i for i, name in enumerate(prior.names) if name in ("fx", "fy")]
    focal_fails = False
    if focal:
        weights = np.zeros(dof)
        weights[focal] = 1.0 / (len(focal) * prior.given[focal])
        fraction, fraction_sigma = float(weights @ delta), float(np.sqrt(weights @ combined @ weights))
        focal_limit = float(chdtri(1, 1.0 - each))
        focal_z = fraction / fraction_sigma
        focal_fails = focal_z**2 > focal_limit
        out["focal"] = {"fraction": fraction, "sigma_fraction": fraction_sigma, "z": focal_z, "limit": focal_limit}
    chi2_fails = chi2 > limit
    out["consistent"] = not (chi2_fails or focal_fails)
    if not out["consistent"]:
        order = [i for i in range(dof) if abs(z[i]) >= 2.0] or [int(np.argmax(np.abs(z)))]  # camera.yaml's order
        if not chi2_fails:
            order = focal
        named = ", ".join(_correction_text(prior.names[i], delta[i], np.sqrt(covariance[i, i]), prior.given[i]) for i in order)
        tests = []
        if chi2_fails:
            tests.append(f"chi-square {chi2:.1f} on {dof} parameters, limit {limit:.1f}")
        if focal_fails:
            tests.append(f"focal length {100 * out['focal']['fraction']:+.2f} % = {out['focal']['z']:+.1f} sigma, limit {np.sqrt(out['focal']['limit']):.1f}")
        out["message"] = (f"camera.yaml disagrees with the {views} poses of this session ({'; '.join(tests)}; "
                          f"{100 * (1 - probability):.0f} % false alarms): the session alone says {named}")
    return out


def prior_inflation(prior: IntrinsicsPrior, estimate: ViewEstimate) -> float:
    """The factor (>= 1) on camera.yaml's covariance that makes the views' disagreement typical.

    camera.yaml is trusted as far as the views allow: the smallest ``s`` with
    ``delta^T (C_views + s Sigma)^-1 delta <= dof`` (``delta`` the views' estimate minus camera.yaml's), so
    that a camera.yaml the views contradict neither dominates the refinement nor understates the sigma.
    """
    delta = estimate.values - prior.given

    def excess(scale: float) -> float:
        return float(delta @ np.linalg.solve(estimate.covariance + scale * prior.covariance, delta)) - len(delta)

    if excess(1.0) <= 0:
        return 1.0
    low, high = 0.0, 12.0  # log10 of the factor; the excess falls monotonically as the factor grows
    for _ in range(40):
        middle = 0.5 * (low + high)
        low, high = (middle, high) if excess(10.0**middle) > 0 else (low, middle)
    return float(10.0**high)


def intrinsics_stage(poses, grid, offset_m, camera, T_cam_radar, boards, log_scale, sigma_spherical, sigma_corner, config, source=None) -> IntrinsicsStage:
    """Check, refine and account for camera.yaml's intrinsics at the fixed-intrinsics optimum (module docstring).

    Parameters
    ----------
    poses : the inlier :class:`~caal.calibration.ml.FusedPose` list the fit used; grid : (N, 3) board corners
    T_cam_radar : (4, 4), boards : (K, 6), log_scale : the fixed-intrinsics optimum
    sigma_spherical : (3,) per-frame radar sigmas; sigma_corner : px
    """
    settings = config.intrinsics
    prior = intrinsics_prior(camera, config)

    def problem(R0, with_prior: IntrinsicsPrior | None, prior_rows: bool = True, scale_sigma=settings.board_scale_sigma):
        return _Problem(poses, grid, offset_m, camera, R0, sigma_spherical, sigma_corner, with_prior, scale_sigma, prior_rows)

    if prior is None:  # a fisheye (OpenCV's pinhole projection has no such parameters), or all held: as given
        held = problem(T_cam_radar[:3, :3], None, scale_sigma=None)
        x = np.concatenate([np.zeros(3), T_cam_radar[:3, 3], [log_scale], np.asarray(boards).ravel()])
        J = held.jacobian(x)
        return IntrinsicsStage(camera, T_cam_radar, np.asarray(boards), log_scale, _inverse(J.T @ J, source)[:6, :6], held.residuals(x), len(x), {})
    views = len(poses)
    n = len(prior.index)
    x_given = _state(T_cam_radar, log_scale, prior.given, boards)
    at_given = problem(T_cam_radar[:3, :3], prior)
    J_given, r_given = at_given.jacobian(x_given), at_given.residuals(x_given)
    data_rows = int(at_given.row_starts[-1])  # the prior rows (intrinsics, board scale) follow
    estimate = board_view_estimate(at_given, x_given, J_given, r_given)
    check = None if estimate is None else consistency(prior, estimate, views, settings.check_probability)
    # a camera.yaml the views reject is trusted only as far as they allow (its stated sigma was wrong);
    # one they accept keeps its stated sigma
    inflation = 1.0 if check is None or check["consistent"] else prior_inflation(prior, estimate)
    trusted = replace(prior, covariance=prior.covariance * inflation)
    focal = [i for i, name in enumerate(prior.names) if name in ("fx", "fy")]
    ratio = None if estimate is None or not focal else max(float(np.sqrt(estimate.covariance[i, i]) / prior.sigma[i]) for i in focal)
    if settings.refine != "auto":
        refine, why = settings.refine == "on", f"intrinsics.refine is {settings.refine}"
    elif estimate is None:
        refine, why = False, "the session does not fix the intrinsics (too few or too similar poses)"
    elif not check["consistent"]:
        refine, why = True, "the session disagrees with camera.yaml"
    else:
        # refining a camera.yaml the session cannot fault only adds the session's noise to it
        refine, why = False, "the session agrees with camera.yaml (held; intrinsics.refine=on refines anyway)"
    if refine:
        # the data weighed as much as they scatter: an overstated noise model would overrule camera.yaml
        weight = 1.0 / np.sqrt(estimate.inflation) if estimate is not None else 1.0
        weighted = _DataWeighted(problem(T_cam_radar[:3, :3], trusted), weight)
        with threadpool_limits(1):
            fit = least_squares(weighted.residuals, x_given, jac=weighted.jacobian, method="trf", loss="huber",
                                f_scale=config.robust.huber_sigmas * weight, x_scale="jac", max_nfev=_MAX_FUNCTION_EVALUATIONS)
        T_fit, boards_fit = weighted.problem.unpack(fit.x)
        final = problem(T_fit[:3, :3], trusted)
        x_final = np.concatenate([np.zeros(3), T_fit[:3, 3], fit.x[6:]])
        J = _DataWeighted(final, weight).jacobian(x_final)
        covariance_full = _inverse(J.T @ J, source)
        values = x_final[7 : 7 + n]
        intrinsics_covariance = 0.5 * (covariance_full[7 : 7 + n, 7 : 7 + n] + covariance_full[7 : 7 + n, 7 : 7 + n].T)
        sigma = np.sqrt(np.diag(intrinsics_covariance))
        stated = dict(camera.intrinsics_sigma or {})
        stated.update(_named(prior.names, sigma))
        parameters = camera.parameters
        parameters[prior.index] = values
        used = camera.with_parameters(parameters, stated)
        residuals = final.residuals(x_final)
        covariance, T_out, boards_out, scale_out = covariance_full[:6, :6], T_fit, boards_fit, float(x_final[6])
    else:
        covariance, noise_covariance, sensitivity = _consider_covariance(J_given[:data_rows], r_given[:data_rows], at_given.row_starts, n,
                                                                         trusted.covariance, source)
        values, sigma, intrinsics_covariance = prior.given, trusted.sigma, trusted.covariance
        # held as given; a camera.yaml the session rejected is written with the sigma it was trusted to
        used = camera if inflation == 1.0 else camera.with_parameters(camera.parameters, {**(camera.intrinsics_sigma or {}), **_named(prior.names, sigma)})
        residuals = r_given[:data_rows]
        T_out, boards_out, scale_out = T_cam_radar, np.asarray(boards), log_scale
    report = {
        "refined": bool(refine),
        "why": why,
        "prior_sigma_from": prior.source,
        "prior_inflation": float(inflation),
        **({"focal_sigma_ratio": float(ratio)} if ratio is not None else {}),
        "given": _named(prior.names, prior.given),
        "prior_sigma": _named(prior.names, prior.sigma),
        "estimated": _named(prior.names, values),
        "sigma": _named(prior.names, sigma),
        "parameters": list(prior.names),
        "covariance": np.asarray(intrinsics_covariance, dtype=float).round(15).tolist(),
    }
    if not refine:
        # what a later session holding the same camera.yaml needs to tell a moved extrinsic from the shared
        # intrinsics error (caal check with a target)
        report["extrinsic_covariance_intrinsics_exact"] = np.asarray(noise_covariance, dtype=float).round(18).tolist()
        report["extrinsic_sensitivity"] = np.asarray(sensitivity, dtype=float).round(15).tolist()
    if check is None:
        report["check"] = {"consistent": None, "why": "the session does not fix the intrinsics: not checked"}
    else:
        report["from_board_views"] = {"values": _named(prior.names, estimate.values), "sigma": _named(prior.names, np.sqrt(np.diag(estimate.covariance))),
                                      "inflation": estimate.inflation}
        report["check"] = check
        if not check["consistent"]:
            check["message"] += ("; the refined intrinsics were used (camera.yaml beside extrinsics.yaml)" if refine else
                                 "; the extrinsic may be biased: rerun with --set intrinsics.refine=on (or auto), or calibrate the camera (caal intrinsics)")
    num_parameters = len(x_given) if refine else len(x_given) - len(prior.index)
    return IntrinsicsStage(used, T_out, np.asarray(boards_out), scale_out, covariance, residuals, num_parameters, report)
