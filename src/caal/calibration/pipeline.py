"""Calibration pipeline: a source's streams -> static poses -> features -> the method's estimate.

The pipeline never opens a file: it asks the source (:mod:`caal.sources`) for the camera model, the
board, the pose windows (poses.csv) or the image stream to find still windows in, and then for the
chosen images and radar scans of each window.
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from caal.calibration.camera_features import BoardSearch
from caal.calibration.methods import CALIBRATION_METHODS
from caal.calibration.observations import CalibrationSession, PoseFrames
from caal.calibration.quality import assess, scale_reason
from caal.calibration.result import CalibrationResult
from caal.calibration.still_regions import board_finder, find_still_windows
from caal.calibration.windows import FoundWindow, choose_images, settling_edges, spread, trim_edges
from caal.config import CalibrationConfig
from caal.cores import opencv_threads_per_caller, usable_cores
from caal.errors import CaalError
from caal.io.target import TargetSpec
from caal.model import PoseWindow
from caal.progress import progress as progress_bar
from caal.progress import stage as progress_stage
from caal.sources import open_source
from caal.sources.base import Source

TIMING_STAGES = ("read", "windows", "decode", "corners", "radar", "solve", "time_offset")
#: poses whose features one thread extracts in order, each board search starting from the last one's
#: board; fixed (not per core) so that the result does not depend on the machine
POSES_PER_THREAD = 6


def _in_range(stamps: np.ndarray, start: int, end: int) -> list[int]:
    return [int(s) for s in stamps[(stamps >= start) & (stamps <= end)]]


def plan_poses(windows: list[PoseWindow | FoundWindow], image_stamps: np.ndarray, scan_stamps: np.ndarray, config: CalibrationConfig):
    """Per window: its :class:`PoseFrames` (no frames yet), the image stamps and the scan stamps to use.

    Windows from poses.csv take up to ``windows.images_per_window`` images and ``windows.scans_per_window``
    scans (default: all) spread over them; windows found from the data drop their settling edges first,
    and a snapshot window takes the scans within ``pairing.max_time_offset_s`` of its images.
    """
    plans = []
    max_dt_ns = int(round(config.pairing.max_time_offset_s * 1e9))
    for window in windows:
        if isinstance(window, FoundWindow):
            chosen = choose_images(window.image_stamps_ns, config.windows, trim=not window.snapshot)
            if window.snapshot:
                low, high = window.window.start_ns - max_dt_ns, window.window.end_ns + max_dt_ns
            else:
                edge = settling_edges(window.image_stamps_ns, config.windows)
                kept = trim_edges(window.image_stamps_ns, edge)
                low, high = kept[0], kept[-1]
            pose = PoseFrames(window.window.pose_id, start_ns=window.window.start_ns, end_ns=window.window.end_ns, found=True)
            scans = _in_range(scan_stamps, low, high)
            if not window.snapshot and edge == 0 and config.windows.edge_scans:
                # a throttled camera: the hold reaches beyond the images, up to the nearest ones outside the window
                before, after = image_stamps[image_stamps < low], image_stamps[image_stamps > high]
                pose.edges_ns = (int(before[-1]) if len(before) else None, int(after[0]) if len(after) else None)
                outer_low = pose.edges_ns[0] + 1 if pose.edges_ns[0] is not None else low - int(config.windows.settle_s * 1e9)
                outer_high = pose.edges_ns[1] - 1 if pose.edges_ns[1] is not None else high + int(config.windows.settle_s * 1e9)
                edge_scans = [s for s in _in_range(scan_stamps, outer_low, outer_high) if not low <= s <= high]
                plans.append((pose, chosen, spread(scans, config.windows.scans_per_window) + edge_scans))
                continue
            if not scans:
                pose.problem = "no radar scan inside the still window"
        else:
            pose = PoseFrames(window.pose_id, start_ns=window.start_ns, end_ns=window.end_ns)
            chosen = choose_images(_in_range(image_stamps, window.start_ns, window.end_ns), config.windows, trim=False)
            scans = _in_range(scan_stamps, window.start_ns, window.end_ns)
            if not chosen:
                pose.problem = "no image inside the pose window"
            elif not scans:
                pose.problem = "no radar frame inside the pose window"
        plans.append((pose, chosen, spread(scans, config.windows.scans_per_window)))
    return plans


def pose_scan_range(pose: PoseFrames, config: CalibrationConfig) -> tuple[int, int]:
    """The radar stamps [low, high] ns that belong to a planned pose (see :func:`plan_poses`): its window from
    poses.csv; for a window found from the data, the span of its chosen images (settling edges trimmed), and
    for a snapshot the scans within ``pairing.max_time_offset_s`` of it."""
    if not pose.found or not pose.images:
        return pose.start_ns, pose.end_ns
    if pose.start_ns == pose.end_ns:
        max_dt_ns = int(round(config.pairing.max_time_offset_s * 1e9))
        return pose.start_ns - max_dt_ns, pose.end_ns + max_dt_ns
    return min(pose.image_stamps_ns), max(pose.image_stamps_ns)


def collect_session(source: Source, config: CalibrationConfig, timings: dict, progress: bool = True) -> CalibrationSession:
    """The camera, the board and every pose's chosen frames, read from ``source``.

    Raises
    ------
    CaalError
        No camera model, a fisheye camera, no still window, unreadable data, or radar scans without
        Doppler while the static filter needs it.
    """
    start = time.perf_counter()
    camera = source.require_camera()
    if camera.is_fisheye:
        raise CaalError("the camera model is equidistant (fisheye): calibration supports plumb_bob and rational_polynomial lenses", source.path)
    target = source.target() or TargetSpec()
    windows = source.pose_windows()
    misses: list[str] = []
    image_stamps, scan_stamps = source.image_stamps(), source.scan_stamps()
    timings["read"] += time.perf_counter() - start
    if windows is None:
        start = time.perf_counter()
        on_error = None
        if source.skips_bad_messages:  # a bag: an undecodable image is one message, reported

            def on_error(image, error):
                source.skipped.append(f"{image.where}: {error.reason}")

        with progress_bar(total=len(image_stamps), desc="still windows", unit="image", enabled=progress) as bar:
            windows, search = find_still_windows(source.images(), source.images, board_finder(target, config.camera), config.windows,
                                                 lambda _: bar.update(), on_error)
        misses = search.misses
        timings["windows"] += time.perf_counter() - start
    start = time.perf_counter()
    plans = plan_poses(windows, image_stamps, scan_stamps, config)
    wanted_images = sorted({s for _, images, _ in plans for s in images})
    wanted_scans = sorted({s for _, _, scans in plans for s in scans})
    images = {image.stamp_ns: image for image in source.images(wanted_images)}
    scans = {scan.stamp_ns: scan for scan in source.scans(wanted_scans)}
    timings["read"] += time.perf_counter() - start
    if config.radar.use_doppler and any(not scan.has_doppler for scan in scans.values()):
        raise CaalError(
            "the radar scans have no Doppler velocity, which the static filter (radar.velocity_max_mps) needs; "
            "calibrate without it with --set radar.use_doppler=false (then keep everything but the target still)",
            source.path,
        )
    poses = []
    for pose, image_list, scan_list in plans:
        # frames a bag could not decode are missing here (the source reported them)
        pose.images = [images[s] for s in image_list if s in images]
        pose.scans = [scans[s] for s in scan_list if s in scans]
        if pose.edges_ns is not None:  # the scans beyond the images' span: candidates (keep_still_edge_scans)
            low, high = min(pose.image_stamps_ns, default=0), max(pose.image_stamps_ns, default=0)
            pose.edge_scans = [s for s in pose.scans if not low <= s.stamp_ns <= high]
            pose.scans = [s for s in pose.scans if low <= s.stamp_ns <= high]
        if pose.problem is None and not pose.images:
            pose.problem = "no readable image inside the pose window"
        elif pose.problem is None and not pose.scans:
            pose.problem = "no readable radar scan inside the pose window"
        poses.append(pose)
    return CalibrationSession(source.path, camera, target, poses, misses)


#: what the radar clustering and the solvers import (SciPy: ~0.5 s), loaded beside the board search
SOLVER_MODULES = ("scipy.sparse.csgraph", "scipy.spatial", "scipy.optimize")


def calibrate(source: Source, config: CalibrationConfig | None = None, progress: bool = True, rng: np.random.Generator | None = None) -> CalibrationResult:
    """Calibrate ``T_cam_radar`` from a source (session or recording folder, bag).

    ``config.method`` names a registered method (:data:`~caal.calibration.methods.CALIBRATION_METHODS`):
    "ml" (default) uses every chosen frame, the board pose and the reflector apex, weights by the
    measurement noise, rejects outlier poses and reports a covariance; "paper" is the paper's method.
    ``rng`` draws the method's random samples (deterministic by default). ``progress`` shows bars on an
    interactive terminal. The result's ``extra["quality"]`` is "good" or "poor" (with
    ``extra["quality_reasons"]``, :mod:`caal.calibration.quality`).

    Raises
    ------
    CaalError
        On unreadable or malformed data, too few usable poses, or degenerate geometry.
    """
    from caal.preload import preload

    preload(*SOLVER_MODULES)  # imported while the images decode and the boards are searched
    config = config or CalibrationConfig()
    method = CALIBRATION_METHODS.get(config.method)()
    timings = {stage: 0.0 for stage in TIMING_STAGES}
    session = collect_session(source, config, timings, progress)
    observations = extract_features(method, session, config, timings, progress)
    scale = scale_reason(observations, session.target, session.camera)
    try:
        with progress_stage(f"solving ({config.method}, {len(observations)} poses)", progress):
            result = method.solve(session, config, observations, timings, rng)
    except CaalError as exc:
        if scale is None:
            raise
        raise CaalError(f"{exc.reason}; {scale}", exc.path) from exc
    if config.time_offset.enabled and any(pose.found for pose in session.poses):
        with progress_stage("time offset", progress):
            _add_time_offset(source, session, result, config)
    if session.window_misses:
        result.extra["still_window_misses"] = list(session.window_misses)
    reasons = ([scale] if scale else []) + assess(result)
    result.extra["quality"] = "poor" if reasons else "good"
    if reasons:
        result.extra["quality_reasons"] = reasons
    return result


def _add_time_offset(source: Source, session: CalibrationSession, result: CalibrationResult, config: CalibrationConfig) -> None:
    """The radar-camera time offset into ``result.extra`` (``time_offset_s``, ``sigma_time_offset_s``), or why not."""
    from caal.calibration.time_offset import estimate_time_offset

    start = time.perf_counter()
    estimate, why = estimate_time_offset(source, session, result, config)
    result.timings_s["time_offset"] = time.perf_counter() - start
    if estimate is None:
        result.extra["time_offset_not_estimated"] = why
        return
    result.extra["time_offset_s"] = estimate.offset_s
    result.extra["sigma_time_offset_s"] = estimate.sigma_s
    result.extra["time_offset_fit"] = {"scans": estimate.scans_used, "moving_scans": estimate.scans_moving, "images": estimate.images_used}


def extract_features(method, session: CalibrationSession, config: CalibrationConfig, timings: dict, progress: bool = True) -> list:
    """Every pose's :class:`PoseObservation`, in pose order, by ``method.extract``.

    Runs of :data:`POSES_PER_THREAD` poses go to a thread pool of the usable cores (OpenCV and the
    decoder release the GIL); within a run each board search starts from where the previous image
    found the board. ``timings`` gets each stage's time summed over the threads.
    """
    runs = [session.poses[k : k + POSES_PER_THREAD] for k in range(0, len(session.poses), POSES_PER_THREAD)]
    # leave=False + the context manager: an error clears the bar instead of sharing its line
    with progress_bar(total=len(session.poses), desc="poses", unit="pose", enabled=progress) as bar:

        def extract_run(poses):
            search, run_timings, observations = BoardSearch(session.target.inner_corners, config.camera, session.target), dict.fromkeys(TIMING_STAGES, 0.0), []
            for pose in poses:
                observations.append(method.extract(pose, session, config, run_timings, search))
                bar.update()
            return observations, run_timings

        threads = max(1, min(usable_cores(), len(runs)))
        with opencv_threads_per_caller(threads):  # until the runs in flight have ended, an error's too
            pool = ThreadPoolExecutor(max_workers=threads)
            try:
                results = list(pool.map(extract_run, runs))
            finally:  # an error (or Ctrl-C) does not wait for the runs that have not started
                pool.shutdown(wait=True, cancel_futures=True)
    for _, run_timings in results:
        for stage, seconds in run_timings.items():
            timings[stage] += seconds
    return [obs for observations, _ in results for obs in observations]


def read_session(path: str | Path, config: CalibrationConfig | None = None, options=None) -> CalibrationSession:
    """The camera, board and poses (with their chosen frames, nothing detected yet) of the source at ``path``."""
    timings = {stage: 0.0 for stage in TIMING_STAGES}
    return collect_session(open_source(path, None, options), config or CalibrationConfig(), timings, progress=False)


def calibrate_session(path: str | Path, config: CalibrationConfig | None = None, progress: bool = True, options=None) -> CalibrationResult:
    """:func:`calibrate` on the source at ``path`` (a session or recording folder, or a bag; detected)."""
    return calibrate(open_source(path, None, options), config, progress)
