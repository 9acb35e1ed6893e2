"""Per-pose features: the frames of a static pose in, chessboard corners and reflector points out.

``extract_first_frames`` is the paper's rule (first image, the radar scan nearest to it);
``extract_all_frames`` detects the board in every chosen image and the reflector in every scan and
fuses them (method "ml"). Unreadable data raise CaalError (the session is broken); a feature that is not
found only marks the pose as skipped.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from caal.calibration import FeatureNotFound
from caal.calibration.camera_features import BoardSearch, ChessboardDetection
from caal.calibration.ml import MAD_TO_SIGMA, FusedPose, board_pose, fuse_corners, fuse_radar
from caal.calibration.radar_features import ReflectorDetection, extract_reflector, filter_points
from caal.config import CalibrationConfig
from caal.errors import CaalError
from caal.io.target import TargetSpec
from caal.model import CameraImage, CameraModel, RadarScan, UnreadableImage


@dataclass
class PoseFrames:
    """The frames of one static target pose, in time order.

    Attributes
    ----------
    pose_id : from poses.csv, or 000, 001, ... for windows found from the data
    images, scans : the images and radar scans chosen in the window
    start_ns, end_ns : the window
    found : True when the window was found from the data (not given in poses.csv)
    problem : why the pose cannot be used (set while collecting frames), None when it can
    edge_scans : a found window of a throttled camera: the scans between its images' span and the nearest
        images outside it (the board came to rest, or began to move, somewhere in between); the fused methods
        add those up to halfway to those images in which the reflector stays put (:func:`keep_still_edge_scans`)
    edges_ns : the stamps of those nearest images outside (None: at the stream's ends)
    """

    pose_id: str
    images: list[CameraImage] = field(default_factory=list)
    scans: list[RadarScan] = field(default_factory=list)
    start_ns: int | None = None
    end_ns: int | None = None
    found: bool = False
    problem: str | None = None
    edge_scans: list[RadarScan] = field(default_factory=list)
    edges_ns: tuple | None = None

    @property
    def image_stamps_ns(self) -> list[int]:
        return [image.stamp_ns for image in self.images]

    @property
    def radar_stamps_ns(self) -> list[int]:
        return [scan.stamp_ns for scan in self.scans]


@dataclass
class CalibrationSession:
    """Everything a calibration method sees: the rig's camera, the board and the poses' frames."""

    root: object
    camera: CameraModel
    target: TargetSpec
    poses: list[PoseFrames]
    #: still boards the window search found but did not use, one line each (recordings without poses.csv)
    window_misses: list[str] = field(default_factory=list)


@dataclass
class PoseObservation:
    """What one pose contributed (features found), or why it could not."""

    pose: PoseFrames
    #: the image and scan shown in reports (the first whose feature was found)
    image: CameraImage | None = None
    radar_scan: RadarScan | None = None
    chessboard: ChessboardDetection | None = None
    reflector: ReflectorDetection | None = None
    #: (N, 5) range_m, azimuth_rad, elevation_rad, velocity_mps, RCS of ``radar_scan``
    radar_frame: np.ndarray | None = None
    reason: str | None = None
    residual_px: np.ndarray | None = None
    #: the correspondence the solver used: image point (2,) px and radar point (3,) m
    image_point_px: np.ndarray | None = None
    radar_point_m: np.ndarray | None = None
    #: all frames of the pose fused (method "ml")
    fused: FusedPose | None = None
    #: why no radar scan of the pose gave a reflector cluster (method "ml" still tries to re-associate)
    radar_problem: str | None = None
    #: images of the pose searched for the board, and those it was found in
    boards_searched: int = 0
    boards_found: int = 0
    #: every image's detection (method "ml"), and why the others had none
    board_detections: list = field(default_factory=list)
    board_reasons: list = field(default_factory=list)
    #: (u0, v0, (h, w) uint8) the image around the board where it was first found, for the report
    board_crop: tuple | None = None
    #: images of the pose that could not be decoded ("<where>: <why>"), skipped
    unreadable: list = field(default_factory=list)
    #: images at the ends of a found window dropped because the board moved in them
    images_moving: int = 0
    #: scans beyond the still images' span kept because the reflector stayed put in them
    edge_scans_kept: int = 0

    @property
    def usable(self) -> bool:
        return self.reason is None and self.image_point_px is not None and self.radar_point_m is not None


#: the report's crop around a board reaches this many board widths beyond its corners (at least 40 px)
_CROP_MARGIN_BOARDS = 0.6


def crop_around_board(gray: np.ndarray, corners_px: np.ndarray) -> tuple[int, int, np.ndarray]:
    """(u0, v0, crop) of ``gray`` around the corners: what the report shows of a pose (a copy, small)."""
    low, high = corners_px.min(axis=0), corners_px.max(axis=0)
    margin = max(40.0, _CROP_MARGIN_BOARDS * float(np.max(high - low)))
    u0, v0 = (np.maximum(low - margin, 0)).astype(int)
    u1, v1 = (np.minimum(high + margin, [gray.shape[1] - 1, gray.shape[0] - 1])).astype(int) + 1
    return int(u0), int(v0), gray[v0:v1, u0:u1].copy()


def decode_gray(image: CameraImage, camera: CameraModel, timings: dict) -> np.ndarray:
    """The image as 8-bit gray (H, W), checked against the camera model's size; decode time counted."""
    start = time.perf_counter()
    gray = image.gray()
    timings["decode"] += time.perf_counter() - start
    if gray.shape != (camera.height_px, camera.width_px):
        raise CaalError(f"image is {gray.shape[1]}x{gray.shape[0]}, the camera model says {camera.width_px}x{camera.height_px}", image.where)
    return gray


def _nearest_scan(pose: PoseFrames, stamp_ns: int) -> RadarScan:
    offsets = np.abs(np.asarray(pose.radar_stamps_ns, dtype=np.int64) - stamp_ns)
    return pose.scans[int(np.argmin(offsets))]


def _board_search(search: BoardSearch | None, session: CalibrationSession, config: CalibrationConfig, pose: PoseFrames) -> BoardSearch:
    search = search or BoardSearch(session.target.inner_corners, config.camera, session.target)
    search.new_pose()
    if not search.has_found and not session.target.is_charuco:  # a run's first poses: the radar's range says how large the board looks
        search.expect_spacing(expected_spacing_px(pose, session, config))
    return search


def expected_spacing_px(pose: PoseFrames, session: CalibrationSession, config: CalibrationConfig) -> float | None:
    """The corner spacing (px) of a board facing the camera at the range of the reflector in the pose's first
    radar scan: the focal length times the square size over the range. It tells the board search whether the
    quarter-scale pass can find the board (~90 ms saved on each small board it would fail on). None without a
    reflector there."""
    if not pose.scans or session.camera is None:
        return None
    try:
        reflector = extract_reflector(pose.scans[0].calibration_columns(), config.radar)
    except FeatureNotFound:
        return None
    range_m = float(np.linalg.norm(reflector.point_radar_m))
    return float(session.camera.camera_matrix[0, 0]) * session.target.square_size_m / max(range_m, 0.1)


def extract_first_frames(
    pose: PoseFrames, session: CalibrationSession, config: CalibrationConfig, timings: dict, search: BoardSearch | None = None
) -> PoseObservation:
    """Features of one pose with the paper's rule: its first image and the radar scan nearest to it.

    ``search`` carries what earlier poses' boards looked like (a faster search); None starts afresh.
    """
    obs = PoseObservation(pose)
    if pose.problem:
        obs.reason = pose.problem
        return obs
    obs.image = pose.images[0]
    obs.radar_scan = _nearest_scan(pose, pose.image_stamps_ns[0])
    try:
        gray = decode_gray(obs.image, session.camera, timings)
    except UnreadableImage as exc:  # skipped and listed, as a bag's undecodable message is
        obs.unreadable.append(str(exc))
        obs.reason = f"its image cannot be read ({exc.reason})"
        return obs
    obs.radar_frame = obs.radar_scan.calibration_columns()
    try:
        start = time.perf_counter()
        obs.boards_searched = 1
        obs.chessboard = _board_search(search, session, config, pose).detect(gray)
        obs.boards_found = 1
        obs.board_crop = crop_around_board(gray, obs.chessboard.corners_px)
        timings["corners"] += time.perf_counter() - start
        start = time.perf_counter()
        obs.reflector = extract_reflector(obs.radar_frame, config.radar)
        timings["radar"] += time.perf_counter() - start
    except FeatureNotFound as exc:
        timings["corners" if obs.chessboard is None else "radar"] += time.perf_counter() - start
        obs.reason = exc.reason
        return obs
    obs.image_point_px = obs.chessboard.center_px
    obs.radar_point_m = obs.reflector.point_radar_m
    return obs


def corner_disagreements_px(detections: list[np.ndarray], fused: np.ndarray) -> np.ndarray:
    """(N,) each image's median corner distance (px) to the fused corners (M, 2); ``detections``: N (M, 2)."""
    out = np.zeros(len(detections))
    for k, corners in enumerate(detections):
        if np.linalg.norm(corners[0] - fused[0]) > np.linalg.norm(corners[-1] - fused[0]):
            corners = corners[::-1]
        out[k] = float(np.median(np.linalg.norm(corners - fused, axis=1)))
    return out


def corner_disagreement_px(detections: list[np.ndarray], fused: np.ndarray) -> float:
    """Largest median corner distance (px) between one image's corners and the fused corners."""
    return float(corner_disagreements_px(detections, fused).max(initial=0.0))


def still_span(detections: list[ChessboardDetection], limit_px: float) -> tuple[int, int]:
    """[first, last) of the detections (in time order) whose boards agree within ``limit_px``: while some
    image's corners differ from the fused ones by more, the end image that differs more is dropped (a found
    window's first or last image may show the board arriving or leaving: a throttled camera's frame period
    is longer than the settling), down to two images."""
    first, last = 0, len(detections)
    while last - first > 2:
        corners, _, per_image = fuse_board(detections[first:last])
        moved = corner_disagreements_px(per_image, corners)
        if moved.max() <= limit_px:
            break
        if moved[0] >= moved[-1]:
            first += 1
        else:
            last -= 1
    return first, last


def _keep_still_span(obs: PoseObservation, detected: list[CameraImage], session: CalibrationSession, config: CalibrationConfig,
                     timings: dict) -> None:
    """Drop the found window's end images whose board moved (:func:`still_span`) from ``obs``: its
    detections, and the images and radar scans outside the span of those kept."""
    first, last = still_span(obs.board_detections, config.windows.corner_stability_px)
    if (first, last) == (0, len(detected)):
        return
    low, high = detected[first].stamp_ns, detected[last - 1].stamp_ns
    pose = obs.pose
    edges = pose.edges_ns
    if edges is not None:  # the images dropped are now the nearest outside the span
        edges = (detected[first - 1].stamp_ns if first > 0 else edges[0], detected[last].stamp_ns if last < len(detected) else edges[1])
    outside = [s for s in pose.scans + pose.edge_scans if not low <= s.stamp_ns <= high]
    obs.pose = replace(pose, images=[i for i in pose.images if low <= i.stamp_ns <= high], scans=[s for s in pose.scans if low <= s.stamp_ns <= high],
                       edges_ns=edges, edge_scans=[] if edges is None else sorted(
                           (s for s in outside if (edges[0] is None or s.stamp_ns > edges[0]) and (edges[1] is None or s.stamp_ns < edges[1])),
                           key=lambda s: s.stamp_ns))
    obs.images_moving = len(detected) - (last - first)
    obs.board_detections = obs.board_detections[first:last]
    obs.boards_found = last - first
    if first > 0:  # the report shows the first kept image
        obs.chessboard, obs.image = obs.board_detections[0], detected[first]
        obs.board_crop = crop_around_board(decode_gray(obs.image, session.camera, timings), obs.chessboard.corners_px)


def extract_all_frames(
    pose: PoseFrames, session: CalibrationSession, config: CalibrationConfig, timings: dict, search: BoardSearch | None = None
) -> PoseObservation:
    """Features of every chosen image and radar scan of a pose, fused (method "ml").

    The board is searched for where the pose's previous image had it first (``search``, see
    :class:`~caal.calibration.camera_features.BoardSearch`); None starts afresh.
    """
    obs = PoseObservation(pose)
    if pose.problem and not pose.images:
        obs.reason = pose.problem
        return obs
    search = _board_search(search, session, config, pose)
    # the board is searched for even when this radar has no scan: another radar of the rig may
    detected = []
    for image in pose.images:
        try:
            gray = decode_gray(image, session.camera, timings)
        except UnreadableImage as exc:  # the pose's other images still count; the image is listed
            obs.unreadable.append(str(exc))
            obs.board_reasons.append(f"image cannot be read ({exc.reason})")
            continue
        start = time.perf_counter()
        try:
            detection = search.detect(gray, still=True)  # a pose's images are of one static board
            obs.board_detections.append(detection)
            detected.append(image)
            if obs.chessboard is None:
                obs.chessboard, obs.image = detection, image
                obs.board_crop = crop_around_board(gray, detection.corners_px)
        except FeatureNotFound as exc:
            obs.board_reasons.append(exc.reason)
        timings["corners"] += time.perf_counter() - start
    obs.boards_searched, obs.boards_found = len(pose.images), len(obs.board_detections)
    if pose.problem:
        obs.reason = pose.problem
        return obs
    if pose.found and len(detected) > 2:
        _keep_still_span(obs, detected, session, config, timings)
    keep_still_edge_scans(obs, config, timings)
    return add_radar(obs, session, config, timings)


#: an edge scan's reflector counts as still when it lies within this many robust sigmas of the span's
#: scans' reflectors (their median), and at least _EDGE_STILL_MIN_M (a scan's own scatter is several cm at
#: range: only a board moved by more than that is told from a still one)
_EDGE_STILL_SIGMAS = 3.0
_EDGE_STILL_MIN_M = 0.004


def edge_scan_reach(pose: PoseFrames, reach: float) -> tuple[float, float]:
    """The stamps (ns) a found window's edge scans may lie between: ``reach`` of the way from its images' span to
    the nearest image outside it on each side (:class:`PoseFrames` ``edges_ns``; no bound at a stream's end,
    where planning bounded them)."""
    stamps = pose.image_stamps_ns or [s.stamp_ns for s in pose.scans]
    low, high = min(stamps), max(stamps)
    before, after = pose.edges_ns if pose.edges_ns is not None else (None, None)
    return (low - reach * (low - before) if before is not None else -np.inf,
            high + reach * (after - high) if after is not None else np.inf)


def keep_still_edge_scans(obs: PoseObservation, config: CalibrationConfig, timings: dict) -> None:
    """Add to ``obs.pose.scans`` its edge scans (:class:`PoseFrames`) up to ``windows.edge_scan_reach`` of the way
    to the nearest images outside the span (:func:`edge_scan_reach`), from the span outwards on each side up to
    the first whose reflector is missing or elsewhere than the span's scans have it (the board was moving
    there). A throttled camera's still span ends up to a frame period short of the hold: without these, a 3 Hz
    recording's pose keeps about 15 % fewer scans than its hold has."""
    pose = obs.pose
    if not pose.edge_scans or not pose.scans:
        return
    start = time.perf_counter()

    def reflector(scan):
        try:
            return extract_reflector(scan.calibration_columns(), config.radar).point_radar_m
        except FeatureNotFound:
            return None

    core = [p for p in (reflector(scan) for scan in pose.scans) if p is not None]
    if len(core) < 3:
        timings["radar"] += time.perf_counter() - start
        return
    core = np.array(core)
    median = np.median(core, axis=0)
    spread = MAD_TO_SIGMA * np.median(np.linalg.norm(core - median, axis=1))
    limit = max(_EDGE_STILL_SIGMAS * spread, _EDGE_STILL_MIN_M)
    low, high = pose.scans[0].stamp_ns, pose.scans[-1].stamp_ns
    reach_low, reach_high = edge_scan_reach(pose, config.windows.edge_scan_reach)
    kept = []
    for side in (sorted((s for s in pose.edge_scans if reach_low <= s.stamp_ns < low), key=lambda s: -s.stamp_ns),
                 sorted((s for s in pose.edge_scans if high < s.stamp_ns <= reach_high), key=lambda s: s.stamp_ns)):
        for scan in side:
            point = reflector(scan)
            if point is None or np.linalg.norm(point - median) > limit:
                break
            kept.append(scan)
    timings["radar"] += time.perf_counter() - start
    if kept:
        obs.pose = replace(pose, scans=sorted(pose.scans + kept, key=lambda s: s.stamp_ns))
        obs.edge_scans_kept = len(kept)


def with_other_radar(obs: PoseObservation, scans: list[RadarScan], session: CalibrationSession, config: CalibrationConfig, timings: dict) -> PoseObservation:
    """The pose's board as ``obs`` found it, with the radar side from ``scans`` (another radar of the rig)."""
    # the reference radar's own problems (no scan) are not this radar's; only the camera's are shared
    pose = replace(obs.pose, scans=scans, problem=obs.pose.problem if not obs.pose.images else None)
    if pose.problem is None and not scans:
        pose.problem = "no radar scan of this radar inside the pose window"
    other = PoseObservation(pose, image=obs.image, chessboard=obs.chessboard, boards_searched=obs.boards_searched, boards_found=obs.boards_found,
                            board_detections=obs.board_detections, board_reasons=obs.board_reasons, board_crop=obs.board_crop,
                            images_moving=obs.images_moving)
    if pose.problem:
        other.reason = pose.problem
        return other
    return add_radar(other, session, config, timings)


def add_radar(obs: PoseObservation, session: CalibrationSession, config: CalibrationConfig, timings: dict) -> PoseObservation:
    """The reflector in every scan of ``obs.pose``, fused with the board detections already in ``obs``."""
    pose = obs.pose
    reasons = list(obs.board_reasons)
    points, detections_per_frame = [], []
    for scan in pose.scans:
        start = time.perf_counter()
        frame = scan.calibration_columns()
        if obs.radar_frame is None:
            obs.radar_scan, obs.radar_frame = scan, frame
        # static detections in range, any RCS: the ML method re-picks the reflector among them once the
        # camera predicts where it is
        static = filter_points(frame, replace(config.radar, rcs_min_dbsm=-np.inf))
        detections_per_frame.append(frame[static][:, [0, 1, 2, 4]])
        try:
            reflector = extract_reflector(frame, config.radar)
            points.append(reflector.point_radar_m)
            if obs.reflector is None:
                obs.reflector, obs.radar_scan, obs.radar_frame = reflector, scan, frame
        except FeatureNotFound as exc:
            reasons.append(exc.reason)
        timings["radar"] += time.perf_counter() - start
    detections = obs.board_detections
    if not detections:
        obs.reason = reasons[0] if reasons else "no features"
        return obs
    if not points and not any(len(d) for d in detections_per_frame):
        obs.reason = reasons[0] if reasons else "no radar scan"
        return obs
    camera = session.camera
    corners, ids, per_image = fuse_board(detections)
    cols = session.target.inner_corners[0]
    if ids is not None and (len(ids) < 6 or len(np.unique(ids % cols)) < 2 or len(np.unique(ids // cols)) < 2):
        obs.reason = f"the pose's images share only {len(ids)} ChArUco corners (at least 6, over two rows and columns, are needed)"
        return obs
    if pose.found and len(detections) > 1:
        moved = corner_disagreement_px(per_image, corners)
        if moved > config.windows.corner_stability_px:
            obs.reason = f"the board moved during the window (its corners differ by {moved:.1f} px between images)"
            return obs
    if points:
        radar_spherical, frames = fuse_radar(np.array(points), config.robust.frame_consensus_m)
    else:
        # no scan had a reflector cluster (weak reflector): the camera-guided re-association may find it
        radar_spherical, frames = np.full(3, np.nan), np.zeros((0, 3))
        obs.radar_problem = reasons[0] if reasons else "no reflector cluster"
    points = session.target.corner_grid_board_m()
    points = points if ids is None else points[ids]
    try:
        T_cam_board = board_pose(corners, points, camera.camera_matrix, camera.dist_coeffs)
    except CaalError as exc:  # a degenerate view skips the pose, it does not stop the calibration
        obs.reason = exc.reason
        return obs
    obs.fused = FusedPose(corners, len(detections), radar_spherical, frames, T_cam_board, detections_per_frame, None if ids is None else points)
    return obs


def fuse_board(detections: list[ChessboardDetection]) -> tuple[np.ndarray, np.ndarray | None, list[np.ndarray]]:
    """The pose's corners fused over its images (median), their ids (ChArUco: the corners every image saw;
    None for a checkerboard, whose corners are all seen) and each image's corners of those ids."""
    if detections[0].corner_ids is None:
        per_image = [d.corners_px for d in detections]
        return fuse_corners(per_image), None, per_image
    common = detections[0].corner_ids
    for d in detections[1:]:
        common = np.intersect1d(common, d.corner_ids)
    per_image = [d.corners_px[np.searchsorted(d.corner_ids, common)] for d in detections]
    return np.median(np.stack(per_image), axis=0), common, per_image
