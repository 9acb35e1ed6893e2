"""``caal check`` with a target: does a stored extrinsic still fit a new recording of the board?

The drive check (:mod:`caal.check`) judges rotation only: from masks at traffic ranges, centimetres move a
point by a pixel or less. With the target in view, a few poses fix the translation to about a centimetre,
so a stored ``T_cam_radar`` can be tested in all six degrees of freedom: the recording is calibrated from
scratch and the stored extrinsic compared with the new one,

    d = (rvec(R_new R_given^T), t_new - t_given)         rotation about the camera axes [rad], translation [m]
    m2 = d^T (C_new + C_given)^-1 d                      C: each calibration's (6, 6) covariance

with ``C_given`` taken as zero when the stored extrinsics.yaml has none (a hand-written one). Each
covariance holds camera.yaml's uncertainty, but two calibrations that held the *same* camera.yaml share
its error: then the difference's covariance is ``A_new^-1 + A_given^-1 + (S_new - S_given) Sigma (S_new -
S_given)^T`` (noise parts, sensitivities to the intrinsics and their prior covariance, all in the
``intrinsics:`` block of extrinsics.yaml), far smaller along the camera's depth axis, where a focal length
error moves both the same way. Under "the extrinsic has not changed" ``m2`` follows a chi-square with 6
degrees of freedom. A drift is flagged when ``m2`` exceeds its ``1 - alpha`` quantile *and* the difference
is one that matters: a rotation of at least ``min_drift_deg`` or a translation of at least ``min_shift_m``
(a very precise recording would otherwise flag millimetres).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.stats import chi2

from caal.geometry import matrix_to_rvec


@dataclass
class TargetCheckConfig:
    """Settings of the target check."""

    #: false-alarm rate of the chi-square test when the extrinsic has not changed
    alpha: float = 0.01
    #: smallest rotation difference flagged, deg
    min_drift_deg: float = 0.2
    #: smallest translation difference flagged, m
    min_shift_m: float = 0.02


@dataclass
class TargetCheckResult:
    """The verdict on a stored extrinsic against a new calibration of the same rig.

    Attributes
    ----------
    difference : (6,) new - given: rotation about the camera axes [rad] (``R_new = exp(d[:3]) R_given``),
        translation [m]
    covariance : (6, 6) of ``difference`` (both calibrations' covariances summed)
    mahalanobis2 : ``difference``'s squared Mahalanobis length
    threshold : the chi-square (6 dof) quantile it is compared with
    p_value : the chance of an ``mahalanobis2`` this large when nothing changed
    flagged : the stored extrinsic no longer fits (see the module docstring)
    T_cam_radar_given, T_cam_radar_new : (4, 4)
    poses_used : poses of the new recording the new calibration used
    given_has_covariance : the stored extrinsics.yaml carried a covariance
    shared_intrinsics : both calibrations held the same camera.yaml, whose error was taken out of ``covariance``
    """

    difference: np.ndarray
    covariance: np.ndarray
    mahalanobis2: float
    threshold: float
    p_value: float
    flagged: bool
    T_cam_radar_given: np.ndarray
    T_cam_radar_new: np.ndarray
    poses_used: int
    given_has_covariance: bool
    shared_intrinsics: bool
    notes: list[str] = field(default_factory=list)

    @property
    def rotation_deg(self) -> float:
        return float(np.degrees(np.linalg.norm(self.difference[:3])))

    @property
    def translation_m(self) -> float:
        return float(np.linalg.norm(self.difference[3:]))

    @property
    def sigma(self) -> np.ndarray:
        """(6,) 1-sigma of the difference: rad, then m."""
        return np.sqrt(np.abs(np.diag(self.covariance)))

    def summary(self) -> str:
        verdict = "DRIFT: the extrinsic no longer fits the target recording" if self.flagged else "no drift detected"
        rot = ", ".join(f"{np.degrees(v):+.3f}" for v in self.difference[:3])
        trans = ", ".join(f"{100 * v:+.2f}" for v in self.difference[3:])
        sigma = self.sigma
        return (f"{verdict}: new calibration - given: rotation {self.rotation_deg:.3f} deg (about camera x, y, z: {rot}; "
                f"1-sigma {', '.join(f'{np.degrees(s):.3f}' for s in sigma[:3])}), translation {100 * self.translation_m:.2f} cm "
                f"(x, y, z: {trans}; 1-sigma {', '.join(f'{100 * s:.2f}' for s in sigma[3:])}); Mahalanobis^2 {self.mahalanobis2:.1f} "
                f"vs {self.threshold:.1f} (p = {self.p_value:.2g}) from {self.poses_used} poses")

    def to_yaml(self) -> dict:
        """check.yaml's content."""
        return {
            "mode": "target",
            "drift_flagged": self.flagged,
            "rotation_difference_deg": self.rotation_deg,
            "translation_difference_m": self.translation_m,
            "difference": np.asarray(self.difference, float).tolist(),
            "difference_covariance": np.asarray(self.covariance, float).tolist(),
            "mahalanobis2": self.mahalanobis2,
            "threshold": self.threshold,
            "p_value": self.p_value,
            "given_has_covariance": self.given_has_covariance,
            "shared_intrinsics": self.shared_intrinsics,
            "poses_used": self.poses_used,
            "T_cam_radar_given": np.asarray(self.T_cam_radar_given, float).tolist(),
            "T_cam_radar_new": np.asarray(self.T_cam_radar_new, float).tolist(),
        }


def extrinsic_difference(T_new: np.ndarray, T_given: np.ndarray) -> np.ndarray:
    """(6,) rotation about the camera axes [rad] with ``R_new = exp(d) R_given``, then ``t_new - t_given`` [m]."""
    return np.concatenate([matrix_to_rvec(T_new[:3, :3] @ T_given[:3, :3].T), T_new[:3, 3] - T_given[:3, 3]])


def _held(intrinsics: dict | None) -> dict | None:
    """The ``intrinsics:`` block's parts the shared-error covariance needs, when camera.yaml was held."""
    keys = ("given", "parameters", "covariance", "extrinsic_covariance_intrinsics_exact", "extrinsic_sensitivity")
    if not isinstance(intrinsics, dict) or intrinsics.get("refined", True) or any(intrinsics.get(k) is None for k in keys):
        return None
    try:
        n = len(intrinsics["parameters"])
        parts = {"given": np.array([float(intrinsics["given"][name]) for name in intrinsics["parameters"]]),
                 "prior": np.asarray(intrinsics["covariance"], float).reshape(n, n),
                 "noise": np.asarray(intrinsics["extrinsic_covariance_intrinsics_exact"], float).reshape(6, 6),
                 "sensitivity": np.asarray(intrinsics["extrinsic_sensitivity"], float).reshape(6, n)}
    except (KeyError, TypeError, ValueError):
        return None
    return parts | {"names": list(intrinsics["parameters"])}


def difference_covariance(covariance_given: np.ndarray | None, covariance_new: np.ndarray, intrinsics_given: dict | None = None,
                          intrinsics_new: dict | None = None) -> tuple[np.ndarray, bool]:
    """(6, 6) covariance of new - given, and whether the shared camera.yaml's error was taken out of it.

    ``intrinsics_*``: the calibrations' ``intrinsics:`` blocks of extrinsics.yaml (or None)."""
    given, new = _held(intrinsics_given), _held(intrinsics_new)
    if (covariance_given is not None and given is not None and new is not None and given["names"] == new["names"]
            and np.allclose(given["given"], new["given"], rtol=1e-9, atol=1e-12)):
        dS = new["sensitivity"] - given["sensitivity"]
        return new["noise"] + given["noise"] + dS @ new["prior"] @ dS.T, True
    return np.asarray(covariance_new, float) + (0 if covariance_given is None else np.asarray(covariance_given, float)), False


def compare_extrinsics(T_given: np.ndarray, covariance_given: np.ndarray | None, T_new: np.ndarray, covariance_new: np.ndarray,
                       poses_used: int, config: TargetCheckConfig | None = None, intrinsics_given: dict | None = None,
                       intrinsics_new: dict | None = None) -> TargetCheckResult:
    """Test ``T_given`` (4, 4) against a new calibration ``T_new`` (4, 4) with covariance (6, 6) (module docstring).

    ``intrinsics_given`` / ``intrinsics_new``: the calibrations' ``intrinsics:`` blocks, when known."""
    config = config or TargetCheckConfig()
    difference = extrinsic_difference(np.asarray(T_new, float), np.asarray(T_given, float))
    covariance, shared = difference_covariance(covariance_given, covariance_new, intrinsics_given, intrinsics_new)
    mahalanobis2 = float(difference @ np.linalg.solve(covariance, difference))
    threshold = float(chi2.ppf(1 - config.alpha, 6))
    matters = np.degrees(np.linalg.norm(difference[:3])) >= config.min_drift_deg or np.linalg.norm(difference[3:]) >= config.min_shift_m
    notes = []
    if covariance_given is None:
        notes.append("the given extrinsics.yaml has no covariance: it is taken as exact, so only the new recording's uncertainty counts")
    elif not shared:
        notes.append("the two calibrations did not hold the same camera.yaml: camera.yaml's uncertainty counts in full (a weaker test along depth)")
    return TargetCheckResult(difference, covariance, mahalanobis2, threshold, float(chi2.sf(mahalanobis2, 6)), bool(mahalanobis2 > threshold and matters),
                             np.asarray(T_given, float), np.asarray(T_new, float), poses_used, covariance_given is not None, shared, notes)


def check_with_target(source, T_given: np.ndarray, covariance_given: np.ndarray | None, calibration_config=None,
                      config: TargetCheckConfig | None = None, progress: bool = True, intrinsics_given: dict | None = None):
    """Calibrate ``source`` (a target recording) and test ``T_given`` (4, 4) against it.

    Returns (:class:`TargetCheckResult`, the new :class:`~caal.calibration.result.CalibrationResult`).
    Raises :class:`~caal.errors.CaalError` when the recording cannot be calibrated, or its calibration
    gives no covariance (``--method paper``) or looks implausible (a verdict from it would be noise).
    """
    from caal.calibration.pipeline import calibrate
    from caal.errors import CaalError

    result = calibrate(source, calibration_config, progress=progress)
    path = getattr(source, "path", None)
    if result.covariance is None:
        raise CaalError(f"the {result.config.method} method gives no covariance, which the target check needs: use the default method (ml)", path)
    reasons = result.extra.get("quality_reasons", [])
    if reasons:
        raise CaalError(f"the target recording's calibration looks wrong ({reasons[0]}): no verdict on the given extrinsic", path)
    verdict = compare_extrinsics(T_given, covariance_given, result.T_cam_radar, result.covariance, len(result.used), config,
                                 intrinsics_given, result.extra.get("intrinsics"))
    return verdict, result
