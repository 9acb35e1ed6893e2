"""The result of a calibration: the extrinsic, every pose's contribution, timings and extras."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from caal.config import CalibrationConfig
from caal.io.extrinsics import ExtrinsicsRecord, PoseRecord


@dataclass
class CalibrationResult:
    """``T_cam_radar`` and what led to it.

    Attributes
    ----------
    session : the :class:`~caal.calibration.observations.CalibrationSession` calibrated
    T_cam_radar : (4, 4)
    observations : one :class:`~caal.calibration.observations.PoseObservation` per pose
    mre_px, rmse_px : Eqs. 13-14 over the used poses
    timings_s : seconds per stage: read, windows, decode, corners, radar, solve, time_offset (decode, corners
        and radar summed over the pose threads)
    covariance : (6, 6) rotation about the camera axes [rad] then translation [m], when the method estimates it
    extra : method-specific outputs written to extrinsics.yaml (noise, observability, leave-one-out, ...)
    refined_camera : the camera model the method ended with when it is not the session's (method ``ml``: the
        refined intrinsics, or camera.yaml's held with the larger sigma the session forced), else None;
        :attr:`camera` is the one the estimate holds for
    """

    session: object
    config: CalibrationConfig
    T_cam_radar: np.ndarray
    observations: list
    mre_px: float
    rmse_px: float
    timings_s: dict = field(default_factory=dict)
    covariance: np.ndarray | None = None
    extra: dict = field(default_factory=dict)
    refined_camera: object = None

    @property
    def camera(self):
        """The camera model ``T_cam_radar`` holds for: the refined one, else the session's."""
        return self.refined_camera if self.refined_camera is not None else self.session.camera

    @property
    def used(self) -> list:
        return [o for o in self.observations if o.usable]

    def to_record(self) -> ExtrinsicsRecord:
        loo = self.extra.get("leave_one_out_px", {})
        poses = [
            PoseRecord(
                o.pose.pose_id,
                o.usable,
                o.reason,
                None if o.residual_px is None or not o.usable else float(np.linalg.norm(o.residual_px)),
                loo.get(o.pose.pose_id),
                o.pose.start_ns,
                o.pose.end_ns,
                len(o.pose.images),
                len(o.pose.scans),
            )
            for o in self.observations
        ]
        extra = {k: v for k, v in self.extra.items() if k != "leave_one_out_px"}
        return ExtrinsicsRecord(self.T_cam_radar, self.mre_px, self.rmse_px, poses, self.config.method, self.covariance, extra)
