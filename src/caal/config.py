"""Configuration: one dataclass per stage, the paper's Table II values as defaults.

The paper's symbols map to names here, once:

=================  ==========================  ========
paper (Table II)   name                        default
=================  ==========================  ========
R_min              ``range_min_m``             3.0 m
R_max              ``range_max_m``             15.0 m
v_th               ``velocity_max_mps``        0.5 m/s
rho_min            ``rcs_min_dbsm``            10.0 dBsm
epsilon            ``dbscan_eps_m``            0.3 m
N_min              ``dbscan_min_points``       3
=================  ==========================  ========

Overrides come from a YAML file shaped like the dataclasses (``{section: {key: value}}``) and/or from
``section.key=value`` strings (``caal calibrate --set radar.rcs_min_dbsm=12``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from caal.errors import CaalError
from caal.io.yamlio import read_yaml_mapping


@dataclass
class CameraFeatureConfig:
    """Chessboard detection (Alg. 1)."""

    #: whole-image scale tried first (finds a board that fills the view in ~25 ms); 0 disables it
    coarse_scale: float = 0.25
    #: whole-image scales tried after the saddle-point crops; corners are refined at full resolution
    search_scales: tuple[float, ...] = (0.5, 1.0)
    #: largest half-window of the full-resolution cornerSubPix refinement, px
    subpix_half_window_px: int = 11
    #: refine every detected checkerboard corner to the saddle point of the smoothed full-resolution image
    #: (removes the detector's grid-scale bias on small squares: +0.24 % at 5-6 px squares, which mimics a
    #: longer focal length and a depth error); false keeps the detector's corners
    saddle_refinement: bool = True


@dataclass
class RadarFeatureConfig:
    """Corner-reflector extraction (Alg. 2, Eqs. 4-7, Table II)."""

    range_min_m: float = 3.0
    range_max_m: float = 15.0
    velocity_max_mps: float = 0.5
    rcs_min_dbsm: float = 10.0
    dbscan_eps_m: float = 0.3
    dbscan_min_points: int = 3
    #: the static filter (|v| < velocity_max_mps) needs Doppler; false calibrates a radar without it
    #: (then moving objects are not removed: keep the scene still)
    use_doppler: bool = True


@dataclass
class PairingConfig:
    """Time pairing of radar scans and images (``--max-dt-ms``)."""

    #: a scan and an image further apart than this are not a pair; a still window found from a
    #: snapshot (an image with no neighbour within ``windows.max_gap_s``) takes the scans this close
    max_time_offset_s: float = 0.05


@dataclass
class TimeOffsetConfig:
    """The radar-camera time offset, estimated from the moves between still windows (recordings and bags)."""

    #: estimate it whenever the recording has the target moving between still windows
    enabled: bool = True
    #: offsets searched, s (either sign)
    max_offset_s: float = 0.1
    #: scans this far into the holds on either side of a move join the fit (they pin the position bias), s
    hold_margin_s: float = 0.2
    #: the grid the search starts from, s
    grid_step_s: float = 0.002
    #: a scan's reflector is its strongest detection within this of the camera's apex track (plus the
    #: distance the target covers in ``max_offset_s``), m
    gate_m: float = 0.3
    #: images further apart than this (board not found in between) split the camera's track, s
    max_image_gap_s: float = 0.15
    min_moves: int = 2
    #: at most this many moves are tracked, spread over the recording (each costs a board search per image; 12
    #: give a sub-millisecond sigma on simulated recordings, benchmarks/time_offset.py)
    max_moves: int = 12
    min_scans: int = 20
    #: whitened residuals beyond this are outliers (another object won the gate)
    outlier_sigmas: float = 4.0
    #: a scan "sees the target moving" above this apex speed, m/s
    moving_speed_mps: float = 0.1
    #: the radar's noise when the method did not estimate it (method paper)
    range_sigma_m: float = 0.05
    angle_sigma_deg: float = 0.3


@dataclass
class WindowConfig:
    """Still windows: where a recording without poses.csv holds the target still.

    Each of the view's overlapping regions keeps its own still runs (a compact region of changed pixels
    ends a run); where something arrived and stayed the board is searched for, and the board's window is
    the stillness of the regions that hold it (:mod:`caal.calibration.still_regions`). A window lasting
    ``min_still_s`` is a pose; so is a stretch in which nothing moved at all (an isolated snapshot). Within
    a window ``images_per_window`` images spread over it are used (every scan inside is).
    """

    #: images are compared at 1/thumbnail_reduction of their size (JPEG decodes at that size directly)
    thumbnail_reduction: int = 4
    #: a pixel has changed when it differs by more than this many gray levels ...
    motion_min_gray: float = 12.0
    #: ... and by more than this many robust noise sigmas
    motion_noise_sigmas: float = 5.0
    #: side of the square (thumbnail pixels) in which changed pixels are counted
    motion_box_px: int = 5
    #: an image shows motion when some box has this fraction of its pixels changed
    motion_fraction: float = 0.2
    #: shortest still run that is a pose, s
    min_still_s: float = 0.3
    #: images further apart than this are not consecutive frames of one video, s
    max_gap_s: float = 0.5
    #: images used per pose (spread over the window; all when it has fewer)
    images_per_window: int = 10
    #: radar scans used per pose (spread over the window); 0 = every scan inside it
    scans_per_window: int = 0
    #: images dropped at each end of a found window (the board may still be settling) ...
    edge_images: int = 1
    #: ... when its images come faster than one per this many seconds (a throttled camera's are all kept)
    settle_s: float = 0.15
    #: a throttled camera's found window also takes the scans between its images and the nearest images outside
    #: it (the hold reaches beyond the images) ...
    edge_scans: bool = True
    #: ... this fraction of the way towards those images (0.5: up to the midpoint, the likeliest moment the board
    #: began or stopped moving), while the reflector stays where the window's scans have it
    edge_scan_reach: float = 0.5
    #: a found window's images whose boards differ by more than this from the others' are not still (the
    #: window's ends are dropped until the rest agree; a window that never agrees is skipped), px
    corner_stability_px: float = 1.5
    #: recordings are checked for motion in overlapping square regions of this side (thumbnail px), so that
    #: people or cars moving elsewhere do not break the board's stillness
    region_px: int = 96
    #: thumbnails are smoothed with this Gaussian sigma first (thumbnail px): focus and noise changes
    #: between images are not motion
    smooth_sigma_px: float = 1.0


@dataclass
class SolverConfig:
    """Extrinsic estimation (Eqs. 8-12)."""

    #: fewest usable poses; 3 fix the 6 DoF, one more gives a residual to check
    min_poses: int = 4
    #: poses whose radar points spread less than this across their 2nd principal axis, relative to the
    #: 1st, are degenerate (nearly on one line)
    min_spread_ratio: float = 0.05
    max_iterations: int = 200


@dataclass
class NoiseConfig:
    """Measurement noise of the maximum-likelihood method (``method: ml``).

    The radar's spherical sigmas are per detection (one frame); with ``estimate_from_data`` they are
    replaced by the scatter of the reflector across the frames of each static pose when the session has
    enough of them (>= ``min_frames_for_estimate`` frames in total beyond one per pose).
    """

    range_sigma_m: float = 0.05
    azimuth_sigma_deg: float = 0.2
    elevation_sigma_deg: float = 0.4
    #: chessboard corner noise per coordinate, px; 0 = estimate from the board-pose fits
    corner_sigma_px: float = 0.0
    estimate_from_data: bool = True
    min_frames_for_estimate: int = 12


@dataclass
class RobustConfig:
    """Outlier handling of the ML method: RANSAC over poses, then a Huber loss."""

    ransac_iterations: int = 300
    #: a pose is an outlier when its whitened radar residual exceeds this (per axis, in sigmas)
    inlier_sigmas: float = 6.0
    huber_sigmas: float = 2.5
    #: a radar frame counts when its strongest detection near the fit's prediction lies within this many
    #: per-frame sigmas of it (every axis)
    frame_gate_sigmas: float = 3.5
    #: frames of one pose whose reflector lies further than this from the pose's median are dropped
    frame_consensus_m: float = 0.3
    #: leave-one-pose-out refits (cheap, T only) for the per-pose held-out reprojection error
    leave_one_out: bool = True


#: what ``intrinsics.refine`` may be
REFINE_CHOICES = ("auto", "on", "off")


@dataclass
class IntrinsicsConfig:
    """How the ML method treats camera.yaml: a prior to refine, to carry into the covariance and to check.

    The prior's 1-sigma comes from camera.yaml's ``intrinsics_sigma`` when it states one, else from the
    defaults here (a bench calibration that has since drifted: 0.5 % focal length, 0.05 % aspect ratio,
    2 px principal point, 0.01 on k1 and k2). The refined parameters are the focal lengths, the principal point and
    the leading radial terms k1, k2; the other coefficients stay as camera.yaml gives them.
    """

    #: "auto" refines when the check (``check_probability``) says camera.yaml disagrees with the session,
    #: and holds it otherwise; "on"; "off"
    refine: str = "auto"
    #: prior 1-sigma of the focal length as a fraction of its value, when camera.yaml states none
    focal_sigma_fraction: float = 0.005
    #: prior 1-sigma of fy / fx (the pixels' aspect ratio, fixed by the sensor), as a fraction
    aspect_sigma_fraction: float = 0.0005
    principal_point_sigma_px: float = 2.0
    distortion_sigma: float = 0.01
    #: 1-sigma of the printed board's scale while the intrinsics are refined (a free scale would trade
    #: against the focal length); printers and the detector's grid bias stay within a few tenths of a percent
    board_scale_sigma: float = 0.003
    #: the session disagrees with camera.yaml when its chi-square over the free parameters or the focal
    #: length's own test fails, each at half of ``1 - check_probability`` (a warning, and the trigger of
    #: refine=auto)
    check_probability: float = 0.95


@dataclass
class CalibrationConfig:
    """Everything ``caal calibrate`` needs besides the session itself."""

    #: "ml" (default: all frames, board pose + reflector apex, noise-weighted, robust, with covariance)
    #: or "paper" (the paper's single-frame centre-to-strongest-point method)
    method: str = "ml"
    camera: CameraFeatureConfig = field(default_factory=CameraFeatureConfig)
    radar: RadarFeatureConfig = field(default_factory=RadarFeatureConfig)
    pairing: PairingConfig = field(default_factory=PairingConfig)
    windows: WindowConfig = field(default_factory=WindowConfig)
    solver: SolverConfig = field(default_factory=SolverConfig)
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    robust: RobustConfig = field(default_factory=RobustConfig)
    time_offset: TimeOffsetConfig = field(default_factory=TimeOffsetConfig)
    intrinsics: IntrinsicsConfig = field(default_factory=IntrinsicsConfig)


def _coerce(value, like, key: str, source: str):
    """Convert ``value`` to the type of the default ``like``; CaalError when it cannot."""
    try:
        if isinstance(like, str) and isinstance(value, bool):  # YAML 1.1 reads a bare on / off as a boolean
            return "on" if value else "off"
        if isinstance(like, bool):
            if isinstance(value, str):
                if value.lower() in ("1", "true", "yes", "on"):
                    return True
                if value.lower() in ("0", "false", "no", "off"):
                    return False
                raise ValueError(value)
            return bool(value)
        if isinstance(like, tuple):
            if isinstance(value, str):
                value = yaml.safe_load(value if value.startswith("[") else f"[{value}]")
            return tuple(float(v) for v in value)
        if isinstance(like, int):
            if isinstance(value, float) and not value.is_integer():
                raise ValueError(value)
            return int(value)
        if isinstance(like, float):
            out = float(value)
            if out != out or out in (float("inf"), float("-inf")):
                raise ValueError(value)
            return out
        return type(like)(value)
    except (TypeError, ValueError, OverflowError) as exc:
        raise CaalError(f"config key {key!r}: cannot use {value!r} as {type(like).__name__}", source) from exc


def apply_overrides(config, overrides: dict, source: str = "config"):
    """Return a copy of the dataclass ``config`` with nested ``overrides`` applied.

    Unknown keys raise :class:`CaalError` so a typo never silently keeps a default.
    """
    if not isinstance(overrides, dict):
        raise CaalError("expected a mapping of config sections", source)
    changes = {}
    names = {f.name for f in dataclasses.fields(config)}
    for key, value in overrides.items():
        if key not in names:
            raise CaalError(f"unknown config key {key!r} (known: {', '.join(sorted(names))})", source)
        current = getattr(config, key)
        if dataclasses.is_dataclass(current):
            changes[key] = apply_overrides(current, value, source)
        else:
            changes[key] = _coerce(value, current, key, source)
    return dataclasses.replace(config, **changes)


def parse_set_options(items: list[str]) -> dict:
    """``["radar.rcs_min_dbsm=12", ...]`` -> nested dict ``{"radar": {"rcs_min_dbsm": "12"}}``."""
    nested: dict = {}
    for item in items or []:
        if "=" not in item:
            raise CaalError(f"--set expects section.key=value, got {item!r}")
        dotted, value = item.split("=", 1)
        parts = dotted.strip().split(".")
        node = nested
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = value.strip()
    return nested


# --- what each setting may be ------------------------------------------------------------------------
#
# One table for every numeric setting, so that no value reaches a library that would reject it with its
# own exception (scikit-learn's InvalidParameterError, OpenCV's assertion) or accept it silently.
# A rule is (kind, bound): "gt" > bound, "ge" >= bound, "unit" in [0, 1], "scale" in (0, 1] (each
# element of a tuple).
RULES: dict[str, tuple[str, float]] = {
    "camera.coarse_scale": ("unit", 0.0),  # 0 disables the coarse search
    "camera.search_scales": ("scale", 0.0),
    "camera.subpix_half_window_px": ("ge", 1),
    "radar.range_min_m": ("ge", 0.0),
    "radar.range_max_m": ("gt", 0.0),
    "radar.velocity_max_mps": ("gt", 0.0),
    "radar.rcs_min_dbsm": ("any", 0.0),
    "radar.dbscan_eps_m": ("gt", 0.0),
    "radar.dbscan_min_points": ("ge", 1),
    "pairing.max_time_offset_s": ("gt", 0.0),
    "time_offset.max_offset_s": ("gt", 0.0),
    "time_offset.hold_margin_s": ("ge", 0.0),
    "time_offset.grid_step_s": ("gt", 0.0),
    "time_offset.gate_m": ("gt", 0.0),
    "time_offset.max_image_gap_s": ("gt", 0.0),
    "time_offset.min_moves": ("ge", 1),
    "time_offset.max_moves": ("ge", 2),
    "time_offset.min_scans": ("ge", 5),
    "time_offset.outlier_sigmas": ("gt", 0.0),
    "time_offset.moving_speed_mps": ("ge", 0.0),
    "time_offset.range_sigma_m": ("gt", 0.0),
    "time_offset.angle_sigma_deg": ("gt", 0.0),
    "windows.thumbnail_reduction": ("ge", 1),
    "windows.motion_min_gray": ("gt", 0.0),
    "windows.motion_noise_sigmas": ("gt", 0.0),
    "windows.motion_box_px": ("ge", 1),
    "windows.motion_fraction": ("scale", 0.0),
    "windows.min_still_s": ("ge", 0.0),
    "windows.max_gap_s": ("gt", 0.0),
    "windows.images_per_window": ("ge", 1),
    "windows.scans_per_window": ("ge", 0),
    "windows.edge_images": ("ge", 0),
    "windows.edge_scan_reach": ("unit", 0.0),
    "windows.corner_stability_px": ("gt", 0.0),
    "windows.settle_s": ("ge", 0.0),
    "windows.region_px": ("ge", 8),
    "windows.smooth_sigma_px": ("ge", 0.0),
    "solver.min_poses": ("ge", 3),
    "solver.min_spread_ratio": ("unit", 0.0),
    "solver.max_iterations": ("ge", 1),
    "noise.range_sigma_m": ("gt", 0.0),
    "noise.azimuth_sigma_deg": ("gt", 0.0),
    "noise.elevation_sigma_deg": ("gt", 0.0),
    "noise.corner_sigma_px": ("ge", 0.0),  # 0: estimated from the board-pose fits
    "noise.min_frames_for_estimate": ("ge", 1),
    "intrinsics.focal_sigma_fraction": ("gt", 0.0),
    "intrinsics.aspect_sigma_fraction": ("gt", 0.0),
    "intrinsics.principal_point_sigma_px": ("gt", 0.0),
    "intrinsics.distortion_sigma": ("gt", 0.0),
    "intrinsics.board_scale_sigma": ("gt", 0.0),
    "intrinsics.check_probability": ("scale", 0.0),
    "robust.ransac_iterations": ("ge", 1),
    "robust.inlier_sigmas": ("gt", 0.0),
    "robust.huber_sigmas": ("gt", 0.0),
    "robust.frame_gate_sigmas": ("gt", 0.0),
    "robust.frame_consensus_m": ("gt", 0.0),
    "filter.tau_depth_m": ("gt", 0.0),
    "filter.kappa_rcs": ("gt", 0.0),
    "filter.kappa_velocity": ("gt", 0.0),
    "filter.velocity_static_mps": ("ge", 0.0),
    "filter.sigma_velocity_min_mps": ("gt", 0.0),
    "filter.min_cluster_points": ("ge", 1),
    "completion.search_radius_m": ("gt", 0.0),
    "completion.sigma_position_m": ("gt", 0.0),
    "completion.tau_affinity": ("unit", 0.0),
    "completion.sigma_velocity_min_mps": ("gt", 0.0),
    "completion.sigma_rcs_min_dbsm": ("gt", 0.0),
    "robust.azimuth_sigma_deg": ("gt", 0.0),
    "robust.elevation_sigma_deg": ("gt", 0.0),
    "robust.min_sigma_px": ("ge", 0.0),
    "robust.max_sigma_px": ("gt", 0.0),
    "robust.min_membership": ("scale", 0.0),
    "robust.cluster_eps_m": ("gt", 0.0),
    "robust.support_fraction": ("unit", 0.0),
    "robust.min_support": ("ge", 0.0),
    "robust.support_power": ("gt", 0.0),
    "robust.core_membership": ("unit", 0.0),
    "robust.attach_radius_m": ("gt", 0.0),
    "robust.max_depth_factor": ("ge", 0.0),
    "robust.grow_radius_m": ("ge", 0.0),
    "robust.grow_weight": ("unit", 0.0),
    "robust.below_mask_sigmas": ("ge", 0.0),
}
_RULE_TEXT = {"gt": "> {bound}", "ge": ">= {bound}", "unit": "in [0, 1]", "scale": "in (0, 1]", "any": "a number"}


def _passes(kind: str, bound: float, value) -> bool:
    values = value if isinstance(value, tuple) else (value,)
    if kind == "scale":
        return len(values) > 0 and all(0 < v <= 1 for v in values)
    checks = {"gt": lambda v: v > bound, "ge": lambda v: v >= bound, "unit": lambda v: 0 <= v <= 1, "any": lambda v: True}
    return all(checks[kind](v) for v in values)


def validate(config, source: str = "config", prefix: str = "") -> None:
    """Check every numeric setting of a config dataclass against :data:`RULES` (CaalError naming the key)."""
    for item in dataclasses.fields(config):
        value = getattr(config, item.name)
        key = f"{prefix}{item.name}"
        if dataclasses.is_dataclass(value):
            validate(value, source, f"{key}.")
            continue
        if isinstance(value, bool) or not isinstance(value, (int, float, tuple)):
            continue
        kind, bound = RULES[key]  # a numeric setting without a rule is a bug (a test checks)
        if not _passes(kind, bound, value):
            shown = list(value) if isinstance(value, tuple) else value
            raise CaalError(f"setting {key} must be {_RULE_TEXT[kind].format(bound=bound)}, got {shown}", source)
    if prefix == "" and isinstance(config, LabelingConfig) and config.robust.min_sigma_px > config.robust.max_sigma_px:
        raise CaalError(f"setting robust.min_sigma_px ({config.robust.min_sigma_px}) must not exceed robust.max_sigma_px ({config.robust.max_sigma_px})", source)
    if prefix == "" and isinstance(config, CalibrationConfig) and config.time_offset.min_moves > config.time_offset.max_moves:
        raise CaalError(f"setting time_offset.min_moves ({config.time_offset.min_moves}) must not exceed time_offset.max_moves "
                        f"({config.time_offset.max_moves})", source)
    if prefix == "" and isinstance(config, CalibrationConfig) and config.radar.range_min_m >= config.radar.range_max_m:
        raise CaalError(f"setting radar.range_min_m ({config.radar.range_min_m}) must be below radar.range_max_m ({config.radar.range_max_m})", source)


def _overridden(config, overrides: dict, source: str):
    config = apply_overrides(config, overrides, source)
    validate(config, source)
    return config


def load_calibration_config(path: str | Path | None = None, set_options: list[str] | None = None) -> CalibrationConfig:
    """Defaults, then the YAML file at ``path``, then ``--set`` strings; every value checked (:data:`RULES`)."""
    config = CalibrationConfig()
    if path is not None:
        config = _overridden(config, read_yaml_mapping(path, empty_ok=True), str(path))
    if set_options:
        config = _overridden(config, parse_set_options(set_options), "--set")
    from caal.calibration.methods import CALIBRATION_METHODS

    CALIBRATION_METHODS.get(config.method)  # CaalError naming the known methods
    if config.intrinsics.refine not in REFINE_CHOICES:
        raise CaalError(f"setting intrinsics.refine must be one of {', '.join(REFINE_CHOICES)}, got {config.intrinsics.refine!r}", path or "--set")
    return config


# --- auto-labeling (paper Sec. III-C, Table III) ---------------------------------------------------
#
# =================  ==========================  ========
# paper (Table III)  name                        default
# =================  ==========================  ========
# tau_d              ``tau_depth_m``             1.5 m
# kappa_rho          ``kappa_rcs``               2.5
# kappa_v            ``kappa_velocity``          2.0
# v_static           ``velocity_static_mps``     0.3 m/s
# sigma_v^min        ``sigma_velocity_min_mps``  0.2 m/s
# r_search           ``search_radius_m``         2.0 m
# sigma_pos          ``sigma_position_m``        0.8 m
# tau_A              ``tau_affinity``            0.6
# =================  ==========================  ========


@dataclass
class OutlierFilterConfig:
    """Out-of-target point filtering, OTPF (Eqs. 22-25)."""

    use_depth: bool = True
    use_rcs: bool = True
    use_velocity: bool = True
    tau_depth_m: float = 1.5
    kappa_rcs: float = 2.5
    kappa_velocity: float = 2.0
    velocity_static_mps: float = 0.3
    sigma_velocity_min_mps: float = 0.2
    #: clusters with fewer points keep them all (Alg. 3: "for each cluster with |C_j| >= n_min")
    min_cluster_points: int = 3


@dataclass
class PointCompletionConfig:
    """In-target point completion, ITPC (Eqs. 26-31)."""

    enabled: bool = True
    search_radius_m: float = 2.0
    sigma_position_m: float = 0.8
    tau_affinity: float = 0.6
    #: floors for the cluster's velocity and RCS spread in Eq. 28 (a one-point cluster has sigma 0)
    sigma_velocity_min_mps: float = 0.2
    sigma_rcs_min_dbsm: float = 1.0


@dataclass
class RobustLabelingConfig:
    """The ``robust`` labeling method (:mod:`caal.labeling.robust`); tuned on development frames."""

    #: the radar's azimuth and elevation noise, 1 sigma, deg: a point's pixel uncertainty along the image's columns
    #: and rows (the calibration's rotation uncertainty is added when extrinsics.yaml states it)
    azimuth_sigma_deg: float = 0.6
    elevation_sigma_deg: float = 0.6
    min_sigma_px: float = 2.0
    max_sigma_px: float = 40.0
    #: a point is an instance's candidate at this soft membership
    min_membership: float = 0.01
    #: candidates within this distance are one 3D cluster, m
    cluster_eps_m: float = 2.0
    #: a cluster qualifies with this much membership summed over its points
    min_support: float = 0.3
    #: the nearest qualifying cluster wins whose weight (sum of membership ** support_power: > 1 favours points
    #: well inside the mask) is at least this share of the heaviest one's
    support_fraction: float = 0.3
    support_power: float = 4.0
    #: points of the chosen cluster with less membership than this join only within attach_radius_m of one with
    #: more (0: off; measured, it did not pay on the tuning frames)
    core_membership: float = 0.0
    attach_radius_m: float = 1.0
    #: clusters farther than this times the depth the class's typical height gives the mask's pixel height
    #: are not the object (0: no bound); on the tuning frames the true depth never exceeded 1.5 times it
    max_depth_factor: float = 1.5
    #: candidates projecting more than this many pixel sigmas below a mask's bottom row are dropped (0: kept)
    below_mask_sigmas: float = 1.0
    #: points within this distance (m) of an instance's cluster join it with claim grow_weight * score, wherever
    #: they project, unless below the mask (a partial mask misses parts of the object); 0: off
    grow_radius_m: float = 0.3
    grow_weight: float = 0.01
    #: keep only the cluster's points within the class's extent (CLASS_EXTENT_M) of its centre (measured, it did
    #: not pay on the tuning frames)
    use_class_extent: bool = False


@dataclass
class LabelingConfig:
    """Everything ``caal label`` needs besides the data."""

    #: use the ego-motion-compensated radial velocity when the dataset has it (static world -> ~0 m/s)
    use_compensated_velocity: bool = True
    filter: OutlierFilterConfig = field(default_factory=OutlierFilterConfig)
    completion: PointCompletionConfig = field(default_factory=PointCompletionConfig)
    robust: RobustLabelingConfig = field(default_factory=RobustLabelingConfig)


#: the rows of the paper's Table IV
PRESETS = {
    "A0": {"filter": {"use_depth": False, "use_rcs": False, "use_velocity": False}, "completion": {"enabled": False}},
    "A1": {"filter": {"use_depth": True, "use_rcs": False, "use_velocity": False}, "completion": {"enabled": False}},
    "A2": {"filter": {"use_depth": False, "use_rcs": True, "use_velocity": False}, "completion": {"enabled": False}},
    "A3": {"filter": {"use_depth": False, "use_rcs": False, "use_velocity": True}, "completion": {"enabled": False}},
    "A4": {"filter": {"use_depth": True, "use_rcs": True, "use_velocity": True}, "completion": {"enabled": False}},
    "A5": {"filter": {"use_depth": False, "use_rcs": False, "use_velocity": False}, "completion": {"enabled": True}},
    "full": {"filter": {"use_depth": True, "use_rcs": True, "use_velocity": True}, "completion": {"enabled": True}},
}
PRESET_TITLES = {
    "A0": "A0: Baseline",
    "A1": "A1: + Depth",
    "A2": "A2: + RCS",
    "A3": "A3: + Velocity",
    "A4": "A4: + All OTPF",
    "A5": "A5: + All ITPC",
    "full": "4D-CAAL (full)",
}


def load_labeling_config(preset: str = "full", path: str | Path | None = None, set_options: list[str] | None = None,
                         presets: dict | None = None) -> LabelingConfig:
    """Defaults, then a preset (of ``presets``, default the paper's Table IV rows), then the YAML file at
    ``path``, then ``--set`` strings."""
    presets = PRESETS if presets is None else presets
    if preset not in presets:
        raise CaalError(f"unknown preset {preset!r} (known: {', '.join(presets)})")
    config = apply_overrides(LabelingConfig(), presets[preset], f"preset {preset}")
    if path is not None:
        config = _overridden(config, read_yaml_mapping(path, empty_ok=True), str(path))
    if set_options:
        config = _overridden(config, parse_set_options(set_options), "--set")
    return config
