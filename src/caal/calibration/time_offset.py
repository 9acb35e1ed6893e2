"""The radar-camera time offset, from the target carried between still windows.

While the target moves, the camera sees the board (its pose gives the reflector's apex, mapped into the
radar frame with the calibrated extrinsic) and the radar sees the reflector. A scan stamped ``t`` was
captured at camera time ``t + time_offset_s`` (DESIGN.md), so its reflector lies on the camera's apex
track at that time. The offset and a constant position bias ``b`` (3,) (what is left of the extrinsic's
error near the target) are fitted to every scan from shortly before each move to shortly after it:

    r_i = (sph(p_radar_i) - sph(track(t_i + offset) + b)) / sigma_radar

with a robust loss; ``track`` is a cubic spline through the per-image apex positions. Scans of the still
parts pin ``b``; the moving ones carry the offset. Its sigma comes from the Jacobian, scaled by the fit's
chi-square per degree of freedom.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.optimize import least_squares

from caal.calibration import FeatureNotFound
from caal.calibration.camera_features import BoardSearch
from caal.calibration.ml import apex_in_camera, board_pose, spherical_difference
from caal.config import CameraFeatureConfig, TimeOffsetConfig
from caal.cores import usable_cores
from caal.errors import CaalError
from caal.geometry import cartesian_to_spherical, invert_transform, spherical_to_cartesian, transform_points


#: in the still stretches around a move, every this many-th image gives a track sample
_STILL_IMAGE_STEP = 3


@dataclass
class TimeOffset:
    """An estimated offset: ``t_camera = t_radar_stamp + offset_s``.

    Attributes
    ----------
    offset_s, sigma_s : the estimate and its 1-sigma, s
    bias_radar_m : (3,) the fitted position bias of the radar's reflector against the camera's apex track
    scans_used, scans_moving : radar scans in the fit (inliers), and those among them with the target moving
    images_used : images whose board gave a track sample
    """

    offset_s: float
    sigma_s: float
    bias_radar_m: np.ndarray
    scans_used: int
    scans_moving: int
    images_used: int


@dataclass
class _Track:
    """The apex's path in the radar frame over one move: a cubic spline of camera time [s]."""

    spline: CubicSpline
    start_s: float
    end_s: float


def _segments(stamps_s: np.ndarray, max_gap_s: float) -> list[np.ndarray]:
    """Index runs of sorted times without a gap above ``max_gap_s``."""
    if len(stamps_s) == 0:
        return []
    breaks = np.flatnonzero(np.diff(stamps_s) > max_gap_s) + 1
    return [run for run in np.split(np.arange(len(stamps_s)), breaks)]


def camera_tracks(
    source, session, T_cam_radar: np.ndarray, moves_ns: list[tuple[int, int]], camera_config: CameraFeatureConfig, config: TimeOffsetConfig, t0_ns: int,
    starts: list | None = None,
) -> tuple[list[_Track], int]:
    """Apex tracks (radar frame, against camera time in s since ``t0_ns``) around each move, and how many
    images gave a sample.

    Every image of a move is used and every :data:`_STILL_IMAGE_STEP`-th of the still stretches around it
    (``hold_margin_s`` + ``max_offset_s`` on each side, where the board does not move). Moves are tracked
    in parallel threads, each image's search starting where the board's velocity over the two before puts
    it; ``starts``: per move, the board's detection in the still window before it (or None), where the first
    image's search starts.
    """
    camera, target = session.camera, session.target
    grid = target.corner_grid_board_m()
    T_radar_cam = invert_transform(T_cam_radar)
    image_stamps = np.asarray(source.image_stamps(), dtype=np.int64)
    margin_ns = int(round((config.hold_margin_s + config.max_offset_s) * 1e9))

    def track(move: tuple[int, int], start=None) -> tuple[list[_Track], int]:
        start_ns, end_ns = move
        around = image_stamps[(image_stamps >= start_ns - margin_ns) & (image_stamps <= end_ns + margin_ns)]
        moving = (around >= start_ns) & (around <= end_ns)
        keep = moving | (np.arange(len(around)) % _STILL_IMAGE_STEP == 0)
        search = BoardSearch(target.inner_corners, camera_config, target)
        if start is not None:
            search.start_from(start)
        times, apexes = [], []
        for image in source.images([int(s) for s in around[keep]]):
            try:
                detection = search.detect(image.gray(), image.stamp_ns)
            except (FeatureNotFound, CaalError):
                continue  # not found, or undecodable: one sample fewer
            points = grid if detection.corner_ids is None else grid[detection.corner_ids]
            T_cam_board = board_pose(detection.corners_px, points, camera.camera_matrix, camera.dist_coeffs)
            times.append((image.stamp_ns - t0_ns) / 1e9)
            apexes.append(transform_points(T_radar_cam, apex_in_camera(T_cam_board, target.reflector_offset_m)[None])[0])
        times, apexes = np.asarray(times), np.asarray(apexes)
        runs = [run for run in _segments(times, config.max_image_gap_s) if len(run) >= 4]
        return [_Track(CubicSpline(times[run], apexes[run], axis=0), float(times[run[0]]), float(times[run[-1]])) for run in runs], len(times)

    with ThreadPoolExecutor(max_workers=max(1, min(usable_cores(), len(moves_ns)))) as pool:
        results = list(pool.map(track, moves_ns, starts if starts is not None else [None] * len(moves_ns)))
    return [t for tracks, _ in results for t in tracks], sum(n for _, n in results)


def _reflector_candidates(scan, predicted_radar_m: np.ndarray, gate_m: float, rcs_min_dbsm: float) -> np.ndarray | None:
    """The strongest detection (its spherical (3,) range, azimuth, elevation) of ``scan`` within ``gate_m`` of
    the predicted apex ``predicted_radar_m`` (3,) (Cartesian, radar frame), or None."""
    frame = scan.calibration_columns()
    if len(frame) == 0:
        return None
    points = spherical_to_cartesian(frame[:, 0], frame[:, 1], frame[:, 2])
    near = (np.linalg.norm(points - predicted_radar_m, axis=1) < gate_m) & (frame[:, 4] > rcs_min_dbsm)
    if not near.any():
        return None
    best = np.flatnonzero(near)[np.argmax(frame[near, 4])]
    return frame[best, :3]


def estimate_time_offset(source, session, result, config) -> tuple[TimeOffset | None, str]:
    """The time offset from the moves between ``session``'s still windows, or (None, why not).

    ``result`` is the calibration (its ``T_cam_radar`` and, for the ``ml`` method, the radar noise it
    estimated); ``config`` a :class:`~caal.config.CalibrationConfig` (``config.time_offset``).
    """
    settings = config.time_offset
    poses = [p for p in session.poses if p.found and p.start_ns is not None]
    pairs = [(a, b) for a, b in zip(poses, poses[1:]) if b.start_ns > a.end_ns]
    if len(pairs) < settings.min_moves:
        return None, f"the recording has {len(pairs)} moves between still windows (at least {settings.min_moves} needed)"
    if len(pairs) > settings.max_moves:
        pairs = [pairs[k] for k in np.unique(np.linspace(0, len(pairs) - 1, settings.max_moves).round().astype(int))]
    moves = [(a.end_ns, b.start_ns) for a, b in pairs]
    # each move's search starts from the board's last detection in the still window before it
    last_seen = {id(obs.pose): obs.board_detections[-1] if obs.board_detections else obs.chessboard for obs in result.observations}
    # scans from a little before each move to a little after it (the still ends pin the bias); images
    # further out by the search range, so that the track covers every scan at any offset tried
    hold_ns, search_ns = int(round(settings.hold_margin_s * 1e9)), int(round(settings.max_offset_s * 1e9))
    t0_ns = moves[0][0] - hold_ns - search_ns
    # the board poses under the camera model the extrinsic holds for (refined intrinsics, when they were)
    tracks, images_used = camera_tracks(source, replace(session, camera=result.camera), result.T_cam_radar, moves, config.camera, settings, t0_ns,
                                        [last_seen.get(id(a)) for a, _ in pairs])
    if not tracks:
        return None, "the board was not found in the images between the still windows"
    scan_stamps = np.asarray(source.scan_stamps(), dtype=np.int64)
    wanted = [int(s) for s in scan_stamps if any(start - hold_ns <= s <= end + hold_ns for start, end in moves)]
    noise = result.extra.get("noise", {})
    sigma = np.array([
        noise.get("range_sigma_m", settings.range_sigma_m),
        np.radians(noise.get("azimuth_sigma_deg", settings.angle_sigma_deg)),
        np.radians(noise.get("elevation_sigma_deg", settings.angle_sigma_deg)),
    ])
    times, measured, track_of = [], [], []
    for scan in source.scans(wanted):
        t_s = (scan.stamp_ns - t0_ns) / 1e9
        for k, track in enumerate(tracks):
            # the scan may belong to the track at any offset in the search range
            if track.start_s <= t_s + settings.max_offset_s and t_s - settings.max_offset_s <= track.end_s:
                centre = track.spline(np.clip(t_s, track.start_s, track.end_s))
                speed = float(np.linalg.norm(track.spline(np.clip(t_s, track.start_s, track.end_s), 1)))
                found = _reflector_candidates(scan, centre, settings.gate_m + speed * settings.max_offset_s, config.radar.rcs_min_dbsm)
                if found is not None:  # else a later track (the same move split by a gap) may see it
                    times.append(t_s)
                    measured.append(found)
                    track_of.append(k)
                    break
    if len(times) < settings.min_scans:
        return None, f"only {len(times)} radar scans saw the reflector near the board's track (at least {settings.min_scans} needed)"
    times, measured, track_of = np.asarray(times), np.asarray(measured), np.asarray(track_of)

    def predicted(offset_s: float, bias: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Spherical predictions for ``rows`` at ``offset_s`` and which of them the tracks cover."""
        out, covered = np.zeros((len(rows), 3)), np.zeros(len(rows), bool)
        for k, track in enumerate(tracks):
            mine = rows[track_of[rows] == k]
            t = times[mine] + offset_s
            inside = (t >= track.start_s) & (t <= track.end_s)
            index = np.searchsorted(rows, mine[inside])
            out[index] = cartesian_to_spherical(track.spline(t[inside]) + bias)
            covered[index] = True
        return out, covered

    rows_all = np.arange(len(times))
    # the apex and the reflector may sit apart by what is left of the extrinsic's error: bias from the still scans
    # is the start; the offset by a grid over the search range, then a robust fit of both
    best, best_cost = None, np.inf
    for offset in np.arange(-settings.max_offset_s, settings.max_offset_s + 1e-9, settings.grid_step_s):
        prediction, covered = predicted(offset, np.zeros(3), rows_all)
        if covered.sum() < settings.min_scans:
            continue
        cart_pred = spherical_to_cartesian(*prediction[covered].T)
        bias = np.median(spherical_to_cartesian(*measured[covered].T) - cart_pred, axis=0)
        prediction, covered = predicted(offset, bias, rows_all)
        whitened = spherical_difference(measured[covered], prediction[covered]) / sigma
        cost = float(np.mean(np.minimum(np.sum(whitened**2, axis=1), settings.outlier_sigmas**2)))
        if cost < best_cost:
            best, best_cost = (offset, bias), cost
    if best is None:
        return None, "the camera's track does not cover the radar scans"
    offset, bias = best
    # the fit uses the scans the track covers over the whole search range around the grid's best offset
    prediction, covered = predicted(offset, bias, rows_all)
    rows = rows_all[covered]
    for _ in range(2):  # robust fit, then drop the outliers and fit again for an honest covariance

        def residuals(x, rows=rows):
            prediction, covered = predicted(x[0], x[1:], rows)
            res = spherical_difference(measured[rows], prediction) / sigma
            res[~covered] = 0.0  # a scan pushed off the track's end by the offset: no information
            return res.ravel()

        fit = least_squares(residuals, np.concatenate([[offset], bias]), loss="soft_l1", f_scale=settings.outlier_sigmas / 2, x_scale=[0.01, 0.05, 0.05, 0.05])
        offset, bias = float(fit.x[0]), fit.x[1:]
        whitened = residuals(fit.x).reshape(-1, 3)
        keep = np.sum(whitened**2, axis=1) < settings.outlier_sigmas**2 * 3
        rows = rows[keep]
    final = least_squares(lambda x: residuals(x, rows), np.concatenate([[offset], bias]), x_scale=[0.01, 0.05, 0.05, 0.05])
    offset, bias = float(final.x[0]), final.x[1:]
    dof = max(final.fun.size - 4, 1)
    chi2_per_dof = float(final.fun @ final.fun) / dof
    try:
        covariance = np.linalg.inv(final.jac.T @ final.jac) * max(chi2_per_dof, 1.0)
    except np.linalg.LinAlgError:
        return None, "the moves do not constrain the time offset (the target hardly moved)"
    moving = 0
    for k, track in enumerate(tracks):
        mine = rows[track_of[rows] == k]
        t = np.clip(times[mine] + offset, track.start_s, track.end_s)
        moving += int((np.linalg.norm(track.spline(t, 1), axis=1) > settings.moving_speed_mps).sum())
    sigma_offset = float(np.sqrt(covariance[0, 0]))
    if moving < settings.min_scans // 2 or not np.isfinite(sigma_offset):
        return None, f"only {moving} scans saw the target moving"
    return TimeOffset(offset, sigma_offset, bias, len(rows), moving, images_used), ""
