"""A rig with several radars: every ``T_cam_radar_i`` and the radar-to-radar transforms, with one covariance.

The camera's board detections are shared: the board is searched for once, each radar's scans give its
own reflector measurements of the same poses (a corner radar sees only the poses inside its field of
view). Each radar is first calibrated alone (method ``ml``: RANSAC, re-association, its own noise
estimate); then one joint maximum-likelihood problem refines all of them together:

    x = [omega_i, t_i for every radar i] + [log board scale] + [rvec_k, tvec_k for every pose k]

with the corner residuals of every pose once and the whitened radar residuals of every (radar, pose) the
single-radar fit kept. The inverse of its information matrix is the joint covariance; the radar-to-radar
transforms ``T_radarA_radarB = inv(T_cam_radarA) T_cam_radarB`` get theirs by first-order propagation.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.stats import chi2, norm
from threadpoolctl import threadpool_limits

from caal.calibration.methods import CALIBRATION_METHODS
from caal.calibration.ml import _JACOBIAN_STEP, _Problem, _rodrigues, board_pose, corner_jacobian, corner_sigma_px, pose_grid
from caal.calibration.observations import CalibrationSession, with_other_radar
from caal.calibration.pipeline import TIMING_STAGES, calibrate, pose_scan_range
from caal.calibration.quality import assess
from caal.calibration.windows import spread
from caal.calibration.result import CalibrationResult
from caal.config import CalibrationConfig
from caal.errors import CaalError
from caal.geometry import invert_transform, make_transform, matrix_to_rvec, project_points, rvec_to_matrix
from caal.metrics import mean_reprojection_error, rms_reprojection_error
from caal.sources import open_source


@dataclass
class RigResult:
    """Every radar of a rig calibrated against the camera.

    Attributes
    ----------
    names : the radars, in the order given (the first is the reference of the radar-to-radar transforms)
    results : per radar, its :class:`CalibrationResult` with the jointly refined ``T_cam_radar`` and its
        6x6 block of the joint covariance
    covariance : (6R, 6R) joint covariance of [omega_i, t_i] for every radar (rotation about the camera
        axes, rad; translation, m)
    radar_to_radar : ``{(a, b): (T_a_b (4, 4), covariance (6, 6))}`` for the first radar against each other;
        the covariance's rotation is about radar a's axes (left perturbation), translation in radar a's frame, m
    separate : per radar, ``T_cam_radar`` (4, 4) from its own calibration, before the joint refinement
    """

    names: list[str]
    results: list[CalibrationResult]
    covariance: np.ndarray
    radar_to_radar: dict
    separate: list[np.ndarray]


def radar_sources(path, names: list[str], options, fmt: str | None = None):
    """One source per radar: the same images, each with its own radar folder (``radar_dir``) or bag topic.
    ``fmt`` names the source format (``--format``), else it is detected."""
    first = open_source(path, fmt, options)
    kind = "radar_topic" if first.name == "bag" else "radar_dir"
    return [open_source(path, first.name, replace(options, **{kind: name})) for name in names]


def _other_radar_result(source, reference: CalibrationResult, config: CalibrationConfig, rng) -> CalibrationResult:
    """Calibrate the radar of ``source`` from the board detections of ``reference`` (same images, same poses),
    under the reference's camera model (refined when it was)."""
    session = replace(reference.session, camera=reference.camera)
    timings = dict.fromkeys(TIMING_STAGES, 0.0)
    stamps = np.asarray(source.scan_stamps(), dtype=np.int64)
    wanted, ranges = set(), []
    for obs in reference.observations:
        low, high = pose_scan_range(obs.pose, config)
        ranges.append((low, high))
        wanted.update(int(s) for s in stamps[(stamps >= low) & (stamps <= high)])
    scans = {scan.stamp_ns: scan for scan in source.scans(sorted(wanted))}
    observations = []
    for obs, (low, high) in zip(reference.observations, ranges):
        mine = [scans[s] for s in spread([s for s in sorted(scans) if low <= s <= high], config.windows.scans_per_window)]
        observations.append(with_other_radar(obs, mine, session, config, timings))
    # the reference's camera model held: one camera, one set of intrinsics for the rig
    own_session = CalibrationSession(source.path, session.camera, session.target, [o.pose for o in observations])
    held = replace(config, intrinsics=replace(config.intrinsics, refine="off"))
    result = CALIBRATION_METHODS.get("ml")().solve(own_session, held, observations, timings, rng)
    return result


def _sigma_spherical(result: CalibrationResult) -> np.ndarray:
    noise = result.extra["noise"]
    return np.array([noise["range_sigma_m"], np.radians(noise["azimuth_sigma_deg"]), np.radians(noise["elevation_sigma_deg"])])


class _RigProblem:
    """The joint residuals and Jacobian of every radar's extrinsic, the board scale and the shared boards."""

    def __init__(self, corners: list[np.ndarray], grids: list[np.ndarray], per_radar: list[tuple[np.ndarray, _Problem]], camera, sigma_corner: float, radars: int):
        #: per shared pose its corners (N_k, 2) and their board points (N_k, 3); per radar: the indices of its
        #: poses among them and its radar problem
        self.corners, self.grids, self.per_radar = corners, grids, per_radar
        self.camera, self.sigma_corner = camera, sigma_corner
        self.globals = 6 * radars + 1
        self.corner_starts = np.concatenate([[0], np.cumsum([2 * len(g) for g in grids])]).astype(int)

    def split(self, x):
        return [x[6 * i : 6 * i + 6] for i in range(len(self.per_radar))], x[6 * len(self.per_radar)], x[self.globals :].reshape(-1, 6)

    def residuals(self, x):
        extrinsics, log_scale, boards = self.split(x)
        parts = []
        for corners, grid, board in zip(self.corners, self.grids, boards):
            projected, _ = cv2.projectPoints(grid * np.exp(log_scale), board[:3].copy(), board[3:].copy(), self.camera.camera_matrix, self.camera.dist_coeffs)
            parts.append(((projected.reshape(-1, 2) - corners) / self.sigma_corner).ravel())
        for (index, problem), T6 in zip(self.per_radar, extrinsics):
            parts.append(problem._radar_residuals(T6, boards[index]).ravel())
        return np.concatenate(parts)

    def camera_jacobian(self, x, index: np.ndarray) -> np.ndarray:
        """(rows, n) derivatives of the residuals by the camera parameters ``index`` (into
        :attr:`~caal.model.CameraModel.parameters`); the radar rows do not depend on them."""
        _, log_scale, boards = self.split(x)
        rows = int(self.corner_starts[-1]) + sum(3 * len(i) for i, _ in self.per_radar)
        J = np.zeros((rows, len(index)))
        for k, (grid, board) in enumerate(zip(self.grids, boards)):
            J[self.corner_starts[k] : self.corner_starts[k + 1]] = corner_jacobian(grid * np.exp(log_scale), board, self.camera, self.sigma_corner)[2][:, index]
        return J

    def jacobian(self, x):
        extrinsics, log_scale, boards = self.split(x)
        step, g = _JACOBIAN_STEP, self.globals
        rows = int(self.corner_starts[-1]) + sum(3 * len(index) for index, _ in self.per_radar)
        J = np.zeros((rows, len(x)))
        scale_column = 6 * len(self.per_radar)
        for k, (grid, board) in enumerate(zip(self.grids, boards)):
            r0, r1, c0 = self.corner_starts[k], self.corner_starts[k + 1], g + 6 * k
            J[r0:r1, c0 : c0 + 6], J[r0:r1, scale_column] = corner_jacobian(grid * np.exp(log_scale), board, self.camera, self.sigma_corner)[:2]
        row = int(self.corner_starts[-1])
        for i, ((index, problem), T6) in enumerate(zip(self.per_radar, extrinsics)):
            radar_rows = row + np.arange(3 * len(index)).reshape(-1, 3)
            mine = boards[index]
            for j in range(6):
                up, down = T6.copy(), T6.copy()
                up[j] += step
                down[j] -= step
                J[radar_rows, 6 * i + j] = (problem._radar_residuals(up, mine) - problem._radar_residuals(down, mine)) / (2 * step)
                # a board parameter moves only its own pose's residual: perturb it on every board at once
                up, down = mine.copy(), mine.copy()
                up[:, j] += step
                down[:, j] -= step
                derivative = (problem._radar_residuals(T6, up) - problem._radar_residuals(T6, down)) / (2 * step)
                J[radar_rows, (g + 6 * index + j)[:, None]] = derivative
            row += 3 * len(index)
        return J


def _relative(T_cam_a: np.ndarray, T_cam_b: np.ndarray) -> np.ndarray:
    return invert_transform(T_cam_a) @ T_cam_b


def _relative_covariance(T_cam_a, T_cam_b, covariance_ab: np.ndarray) -> np.ndarray:
    """(6, 6) covariance of ``T_a_b`` (left rotation about a's axes, then translation in a), from the (12, 12)
    covariance of both extrinsics' [omega, t] (left rotations about the camera axes)."""
    T_ab = _relative(T_cam_a, T_cam_b)
    J = np.zeros((6, 12))
    step = 1e-6
    for j in range(12):
        deltas = []
        for sign in (1.0, -1.0):
            d = np.zeros(12)
            d[j] = sign * step
            Ta = make_transform(rvec_to_matrix(d[:3]) @ T_cam_a[:3, :3], T_cam_a[:3, 3] + d[3:6])
            Tb = make_transform(rvec_to_matrix(d[6:9]) @ T_cam_b[:3, :3], T_cam_b[:3, 3] + d[9:12])
            T = _relative(Ta, Tb)
            deltas.append(np.concatenate([matrix_to_rvec(T[:3, :3] @ T_ab[:3, :3].T), T[:3, 3] - T_ab[:3, 3]]))
        J[:, j] = (deltas[0] - deltas[1]) / (2 * step)
    return J @ covariance_ab @ J.T


def scatter_factors(residuals: np.ndarray, problem: _RigProblem, huber_sigmas: float) -> np.ndarray:
    """(R,) >= 1 per radar: the mean square of its whitened radar residuals at the joint fit over their degrees
    of freedom (3 per pose, less its 6 extrinsic parameters), residuals clipped at ``huber_sigmas`` as the fit
    did (and the expectation of a clipped unit normal's square divided out).

    The noise model gives each pose the frame-to-frame scatter over sqrt(frames); what the frames of a pose
    share (a clutter return beside the reflector, a corner radar's oblique view of it) it does not see, and
    the poses then scatter more than it says: a corner radar's 68 % region held the truth 42-67 % of the time.
    """
    clipped = chi2.cdf(huber_sigmas**2, 1) - 2 * huber_sigmas * norm.pdf(huber_sigmas) + huber_sigmas**2 * 2 * norm.sf(huber_sigmas)
    out, row = [], int(problem.corner_starts[-1])
    for index, _ in problem.per_radar:
        part = np.minimum(np.abs(residuals[row : row + 3 * len(index)]), huber_sigmas)
        row += 3 * len(index)
        dof = max(part.size - 6, 1)
        out.append(max(1.0, float(np.sum(part**2)) / dof / clipped))
    return np.array(out)


def calibrate_radars(path, names: list[str], options, config: CalibrationConfig | None = None, progress: bool = True, rng=None,
                     fmt: str | None = None, scatter_inflation: bool = True) -> RigResult:
    """Calibrate every radar ``names`` (folders of a session, or topics of a bag) of the rig at ``path``
    (a source of format ``fmt``, detected when None).

    ``scatter_inflation``: each radar's information is scaled down by how much more its poses scatter about
    the joint fit than its noise model says (:func:`scatter_factors`); False keeps the noise model's.

    Raises
    ------
    CaalError
        Fewer than two radars, a method other than ``ml``, a radar with too few poses, or bad data.
    """
    config = config or CalibrationConfig()
    if len(names) < 2 or len(set(names)) != len(names):
        raise CaalError(f"a rig calibration needs two or more different radars, got {names}", path)
    if config.method != "ml":
        raise CaalError(f"several radars are calibrated jointly with method ml only (got {config.method})", path)
    sources = radar_sources(path, names, options, fmt)
    reference = calibrate(sources[0], config, progress, rng)
    results = [reference] + [_other_radar_result(source, reference, config, rng) for source in sources[1:]]
    separate = [r.T_cam_radar.copy() for r in results]
    session, camera = reference.session, reference.camera
    grid = session.target.corner_grid_board_m()
    # the shared poses: those any radar's fit kept
    used_by = [{o.pose.pose_id: o for o in result.used} for result in results]
    pose_ids = [o.pose.pose_id for o in reference.observations if any(o.pose.pose_id in used for used in used_by)]
    fused = {}
    for used in used_by:
        for pose_id, obs in used.items():
            fused.setdefault(pose_id, obs.fused)
    if reference.refined_camera is not None:  # the reference's boards were solved under camera.yaml's model
        fused = {k: replace(p, T_cam_board=board_pose(p.corners_px, pose_grid(p, grid), camera.camera_matrix, camera.dist_coeffs)) for k, p in fused.items()}
    corners = [fused[p].corners_px for p in pose_ids]
    grids = [pose_grid(fused[p], grid) for p in pose_ids]
    sigma_corner = corner_sigma_px([fused[p] for p in pose_ids], grid, camera, config)
    per_radar = []
    for result, used in zip(results, used_by):
        index = np.array([k for k, p in enumerate(pose_ids) if p in used], dtype=int)
        poses = [used[pose_ids[k]].fused for k in index]
        problem = _Problem(poses, grid, session.target.reflector_offset_m, camera, result.T_cam_radar[:3, :3], _sigma_spherical(result), sigma_corner)
        per_radar.append((index, problem))
    problem = _RigProblem(corners, grids, per_radar, camera, sigma_corner, len(results))
    x0 = np.concatenate(
        [np.concatenate([np.zeros(3), r.T_cam_radar[:3, 3]]) for r in results]
        + [[np.log(reference.extra.get("board_scale", 1.0))]]
        + [np.concatenate([matrix_to_rvec(fused[p].T_cam_board[:3, :3]), fused[p].T_cam_board[:3, 3]]) for p in pose_ids]
    )
    with threadpool_limits(1):
        fit = least_squares(problem.residuals, x0, jac=problem.jacobian, method="trf", loss="huber", f_scale=config.robust.huber_sigmas, x_scale="jac", max_nfev=100)
    extrinsics, _, _ = problem.split(fit.x)
    refined = [make_transform(_rodrigues(T6[:3]) @ r.T_cam_radar[:3, :3], T6[3:]) for T6, r in zip(extrinsics, results)]
    # the covariance at the optimum, re-linearised with omega = 0: its blocks are about the camera axes
    for (index, radar_problem), T in zip(per_radar, refined):
        radar_problem.R0 = T[:3, :3]
    x_final = np.concatenate([np.concatenate([np.zeros(3), T[:3, 3]]) for T in refined] + [fit.x[6 * len(results) :]])
    J = problem.jacobian(x_final)
    factors = scatter_factors(problem.residuals(x_final), problem, config.robust.huber_sigmas) if scatter_inflation else np.ones(len(results))
    row = int(problem.corner_starts[-1])
    for (index, _), factor in zip(per_radar, factors):
        J[row : row + 3 * len(index)] /= np.sqrt(factor)
        row += 3 * len(index)
    try:
        covariance_full = np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError as exc:
        raise CaalError("the rig is not observable from these poses (singular information matrix)", path) from exc
    intrinsics = reference.extra.get("intrinsics") or {}
    if intrinsics.get("covariance"):  # the camera is held here: add what its uncertainty moves the extrinsics by
        index = np.array([camera.parameter_names.index(n) for n in intrinsics["parameters"]], dtype=int)
        sensitivity = covariance_full @ (J.T @ problem.camera_jacobian(x_final, index))
        covariance_full = covariance_full + sensitivity @ np.array(intrinsics["covariance"]) @ sensitivity.T
    covariance = covariance_full[: 6 * len(results), : 6 * len(results)]
    for k, (result, T) in enumerate(zip(results, refined)):
        result.T_cam_radar = T
        result.covariance = covariance[6 * k : 6 * k + 6, 6 * k : 6 * k + 6]
        for obs in result.used:  # the residuals under the jointly refined extrinsic
            obs.residual_px = obs.image_point_px - project_points(obs.radar_point_m, camera.camera_matrix, camera.dist_coeffs, T)[0]
        residuals = np.array([o.residual_px for o in result.used])
        result.mre_px, result.rmse_px = mean_reprojection_error(residuals), rms_reprojection_error(residuals)
        result.extra["rig"] = {"radars": list(names), "this_radar": names[k], "refined_jointly": True, "scatter_factor": float(factors[k])}
        reasons = assess(result)
        result.extra["quality"] = "poor" if reasons else "good"
        result.extra.pop("quality_reasons", None)
        if reasons:
            result.extra["quality_reasons"] = reasons
    relative = {}
    for k in range(1, len(results)):
        block = np.zeros((12, 12))
        for a, i in enumerate((0, k)):
            for b, j in enumerate((0, k)):
                block[6 * a : 6 * a + 6, 6 * b : 6 * b + 6] = covariance[6 * i : 6 * i + 6, 6 * j : 6 * j + 6]
        relative[(names[0], names[k])] = (_relative(refined[0], refined[k]), _relative_covariance(refined[0], refined[k], block))
    return RigResult(list(names), results, covariance, relative, separate)


def radar_folder_name(name: str) -> str:
    """The output sub-folder of a radar: its folder name, or its topic with slashes as underscores."""
    return name.strip("/").replace("/", "_") or "radar"


def rig_yaml_text(rig: RigResult) -> str:
    """``rig.yaml``: every radar's extrinsic and sigma, the joint covariance, the radar-to-radar transforms."""
    import yaml

    def floats(array):
        return np.asarray(array, dtype=float).round(12).tolist()

    data = {
        "radars": list(rig.names),
        "folders": {name: radar_folder_name(name) for name in rig.names},
        "T_cam_radar": {name: floats(r.T_cam_radar) for name, r in zip(rig.names, rig.results)},
        "sigma_rotation_deg": {name: floats(np.degrees(np.sqrt(np.diag(r.covariance)[:3]))) for name, r in zip(rig.names, rig.results)},
        "sigma_translation_m": {name: floats(np.sqrt(np.diag(r.covariance)[3:])) for name, r in zip(rig.names, rig.results)},
        "covariance_order": [f"{name}:{part}" for name in rig.names for part in ("rx", "ry", "rz", "tx", "ty", "tz")],
        "covariance": floats(rig.covariance),
        "radar_to_radar": [
            {
                "reference": a,
                "radar": b,
                "T_reference_radar": floats(T),
                "sigma_rotation_deg": floats(np.degrees(np.sqrt(np.diag(C)[:3]))),
                "sigma_translation_m": floats(np.sqrt(np.diag(C)[3:])),
                "covariance": floats(C),
            }
            for (a, b), (T, C) in rig.radar_to_radar.items()
        ],
    }
    return yaml.safe_dump(data, sort_keys=False, default_flow_style=None)
