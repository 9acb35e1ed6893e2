"""Still windows: a continuous recording is split where the board moves; snapshots are poses too."""

import re

import cv2
import numpy as np
import pytest
import yaml

from caal.calibration.still_regions import board_finder, find_still_windows, moved, smooth
from caal.calibration.windows import choose_images, settling_edges, trim_edges
from caal.config import WindowConfig
from caal.errors import CaalError
from caal.io.target import TargetSpec
from caal.model import CameraImage

CONFIG = WindowConfig()
TARGET = TargetSpec()  # 7x4 inner corners


def scene(rng, board_at=None, gain=1.0, walker_at=None, shape=(360, 640)):
    """A textured grey scene (H, W) uint8 with a 7x4-inner-corner checkerboard of 10 px squares (white
    margin) at (u, v), a dark 'walker' at ``walker_at``, and a little sensor noise."""
    base = np.random.default_rng(7).uniform(60, 160, (shape[0] // 8, shape[1] // 8)).astype(np.float32)
    image = cv2.resize(base, shape[::-1], interpolation=cv2.INTER_CUBIC)
    if walker_at is not None:
        u, v = walker_at
        image[v : v + 60, u : u + 20] = 30
    if board_at is not None:
        u, v = board_at
        image[v : v + 70, u : u + 100] = 235
        squares = (np.add.outer(np.arange(50) // 10, np.arange(80) // 10) % 2) * 205 + 25
        image[v + 10 : v + 60, u + 10 : u + 90] = squares
    image = image * gain + rng.normal(0, 2.0, shape)
    return np.clip(image, 0, 255).astype(np.uint8)


def frame(stamp_ns, gray) -> CameraImage:
    ok, png = cv2.imencode(".png", gray)
    return CameraImage(str(stamp_ns), stamp_ns, encoded=png.tobytes())


def windows_of(images, config=CONFIG, **kwargs):
    by_stamp = {image.stamp_ns: image for image in images}
    return find_still_windows(images, lambda stamps: [by_stamp[s] for s in stamps], board_finder(TARGET), config, **kwargs)


def test_motion_test_sees_the_board_move_not_noise_or_exposure():
    rng = np.random.default_rng(0)
    still = scene(rng, (300, 150))
    r = CONFIG.thumbnail_reduction
    thumb = lambda g: smooth(frame(0, g).gray(r), CONFIG)[None]  # noqa: E731
    noise = 1.0
    assert not moved(thumb(scene(rng, (300, 150))), thumb(still), noise, CONFIG)[0]  # new noise only
    assert not moved(thumb(scene(rng, (300, 150), gain=1.08)), thumb(still), noise, CONFIG)[0]  # exposure
    assert moved(thumb(scene(rng, (316, 150))), thumb(still), noise, CONFIG)[0]  # board moved 16 px
    assert moved(thumb(rng.integers(0, 255, still.shape, dtype=np.uint8)), thumb(still), noise, CONFIG)[0]  # everything changed


def test_continuous_stream_gives_one_window_per_hold_while_someone_walks_by():
    # the walker crosses the view the whole time, never over the board: a whole-view stillness test saw
    # no still window at all here
    rng = np.random.default_rng(1)
    period = 33_333_333
    images, truth = [], []
    t, k = 0, 0
    for pose, (u, v) in enumerate([(120, 120), (600, 450), (1000, 240)]):
        start = t
        for _ in range(15):  # 0.5 s still
            images.append(frame(t, scene(rng, (u, v), walker_at=(int(20 + 12 * k) % 1200, 560 if v < 300 else 40), shape=(720, 1280))))
            t, k = t + period, k + 1
        truth.append((start, t - period))
        if pose < 2:
            for step in range(1, 8):  # carried to the next pose
                images.append(frame(t, scene(rng, (u + 50 * step, v + 20 * step), walker_at=(int(20 + 12 * k) % 1200, 300), shape=(720, 1280))))
                t, k = t + period, k + 1
    found, search = windows_of(images)
    assert [f.window.pose_id for f in found] == ["000", "001", "002"], search.misses
    for f, (start, end) in zip(found, truth):
        assert not f.snapshot
        assert start <= f.window.start_ns <= start + period and end - period <= f.window.end_ns <= end
        chosen = choose_images(f.image_stamps_ns, WindowConfig(images_per_window=3), trim=True)
        assert len(chosen) == 3 and chosen[0] > f.window.start_ns and chosen[-1] < f.window.end_ns  # settling edges dropped
    assert search.searched_images <= 6  # once per hold, not per image


def test_snapshots_are_poses_and_short_stills_are_listed_as_misses():
    rng = np.random.default_rng(2)
    images = [frame(k * 8_000_000_000, scene(rng, (80 * k, 100))) for k in range(4)]  # one image every 8 s
    found, _ = windows_of(images)
    assert len(found) == 4 and all(f.snapshot and len(f.image_stamps_ns) == 1 for f in found)
    # 0.17 s still between motion, inside a continuous video: not a pose, and said so
    video = [frame(k * 33_333_333, scene(rng, (10 * k, 100))) for k in range(10)]
    video += [frame((10 + k) * 33_333_333, scene(rng, (100, 100))) for k in range(6)]
    video += [frame((16 + k) * 33_333_333, scene(rng, (100 + 12 * k, 100))) for k in range(1, 8)]
    with pytest.raises(CaalError, match=r"no still window found in 23 images \(the board was still for 0.17 s at most; need 0.3 s\)"):
        windows_of(video)
    found, search = windows_of(video + [frame(40 * 33_333_333 + k * 33_333_333, scene(rng, (400, 200))) for k in range(15)])
    assert len(found) == 1 and len(search.misses) == 1
    assert re.match(r"a still board at 0.3-0.5 s \(at pixel 1(49|50), 135\) was not used: still for only 0.17 s in 6 images", search.misses[0]), search.misses


def test_undecodable_image_is_reported_or_fatal():
    rng = np.random.default_rng(3)
    images = [frame(k * 33_333_333, scene(rng, (100, 100))) for k in range(12)]
    images[5] = CameraImage("5", 5 * 33_333_333, encoded=b"not an image")
    with pytest.raises(CaalError, match="cannot be decoded"):
        windows_of(images)
    bad = []
    found, search = windows_of(images, on_error=lambda image, error: bad.append(image.frame_id))
    assert bad == ["5"] and search.images == 11 and len(found) == 1 and len(found[0].image_stamps_ns) == 11


def test_frame_choice():
    # settling images are dropped at a camera's full rate; at a throttled rate every still image is kept
    assert settling_edges([0, 33_000_000, 66_000_000], CONFIG) == 1 and settling_edges([0, 333_000_000, 666_000_000], CONFIG) == 0
    assert choose_images([0, 333_000_000, 666_000_000, 999_000_000], CONFIG, trim=True) == [0, 333_000_000, 666_000_000, 999_000_000]
    assert trim_edges([1, 2, 3, 4, 5], 1) == [2, 3, 4]
    assert trim_edges([1, 2, 3], 1) == [1, 2, 3]  # too short to trim
    assert choose_images(list(range(0, 11_000_000, 1_000_000)), WindowConfig(images_per_window=3, edge_images=0), trim=True) == [0, 5_000_000, 10_000_000]
    assert choose_images([4, 5], WindowConfig(images_per_window=3), trim=False) == [4, 5]


def _recording_images(spec, seed):
    from caal.sim.recording import Recording

    recording = Recording(seed, spec)
    images = [CameraImage(str(e.stamp_ns), e.stamp_ns, encoded=cv2.imencode(".jpg", e.image_bgr, [cv2.IMWRITE_JPEG_QUALITY, 92])[1].tobytes())
              for e in recording.events() if e.kind == "image"]
    return recording, images


@pytest.mark.parametrize("rate_hz, hold_s, move_s", [(3.0, 1.7, 2.7), (30.0, 1.0, 0.6)])
def test_every_hold_of_a_realistic_recording_is_found(rate_hz, hold_s, move_s):
    # a throttled and a full-rate camera; every image with its own focus and noise, two people or cars
    # crossing behind the board (the simulator's truth gives the holds)
    from caal.sim.calibration_session import SessionSpec
    from caal.sim.recording import RecordingSpec
    from caal.sim.rig import CameraSpec

    spec = RecordingSpec(SessionSpec(num_poses=4, camera=CameraSpec(frame_rate_hz=rate_hz)), hold_s=hold_s, move_s=move_s,
                         blur_sigma_px=(0.6, 1.2), noise_scale=(0.7, 1.6), distractors=2)
    recording, images = _recording_images(spec, 12)
    found, search = windows_of(images)
    holds = [(p["start_ns"], p["end_ns"]) for p in recording.truth()["poses"]]
    assert len(found) == len(holds), (search.misses, [(f.window.start_ns, f.window.end_ns) for f in found], holds)
    # the board hardly moves at the ends of its carry: an image there (at most one frame period, 1/3 s at
    # 3 Hz, from the hold) may pass the quarter-resolution stillness test
    slack = int(max(1.0 / rate_hz, 0.1) * 1e9) + 10_000_000
    for f, (start, end) in zip(found, holds):
        held = [s for s in (i.stamp_ns for i in images) if start <= s <= end]
        assert start - slack <= f.window.start_ns and f.window.end_ns <= end + slack
        assert len(set(f.image_stamps_ns) & set(held)) >= len(held) - 1  # every still image, bar at most one


def test_passers_by_never_cover_the_board():
    from caal.sim.calibration_session import SessionSpec
    from caal.sim.recording import Recording, RecordingSpec
    from caal.sim.rig import CameraSpec

    # a 960x540 camera: where the passers-by go needs no more pixels
    spec = RecordingSpec(SessionSpec(num_poses=2, target=TargetSpec((7, 4), 0.06, (0.6, 0.42)), camera=CameraSpec(width_px=960, height_px=540)),
                         hold_s=0.5, move_s=0.3)
    plain = [e for e in Recording(5, spec).events() if e.kind == "image"]
    walked = Recording(5, RecordingSpec(spec.session, hold_s=0.5, move_s=0.3, distractors=3))
    events = [e for e in walked.events() if e.kind == "image"]
    changed_frames = 0
    for a, b in zip(plain, events):
        differs = np.any(a.image_bgr != b.image_bgr, axis=2)
        changed_frames += bool(differs.any())
        placement, still = walked.path.pose_at((b.stamp_ns - events[0].stamp_ns) / 1e9)
        if still:
            grid = walked.target.corner_grid_board_m()
            from caal.geometry import project_points

            corners = project_points(grid, walked.rig.camera.camera_matrix, walked.rig.camera.dist_coeffs, placement.T_cam_board)
            (u0, v0), (u1, v1) = np.floor(corners.min(axis=0)).astype(int), np.ceil(corners.max(axis=0)).astype(int)
            assert not differs[v0 : v1 + 1, u0 : u1 + 1].any()  # the board's pixels are as without them
    assert changed_frames >= len(events) // 2  # and they are in the view


def _detections(shifts_px, rng):
    """Checkerboard detections (7x4 corners, 40 px squares) shifted by ``shifts_px`` each, 0.1 px noise."""
    from caal.calibration.camera_features import ChessboardDetection

    grid = np.stack(np.meshgrid(np.arange(7) * 40.0 + 300, np.arange(4) * 40.0 + 200), -1).reshape(-1, 2)
    out = []
    for shift in shifts_px:
        corners = grid + [shift, 0.0] + rng.normal(0, 0.1, grid.shape)
        out.append(ChessboardDetection(corners, corners.mean(axis=0), 1.0, "sb"))
    return out


def test_still_span_drops_the_ends_where_the_board_arrives_or_leaves():
    from caal.calibration.observations import still_span

    rng = np.random.default_rng(3)
    limit = CONFIG.corner_stability_px
    assert still_span(_detections([0, 0, 0, 0, 0], rng), limit) == (0, 5)  # still: all kept
    # a throttled camera's first image caught the board 2 px before it stopped, its last one 4 px after it left
    assert still_span(_detections([-2.0, 0, 0, 0, 0, 4.0], rng), limit) == (1, 5)
    assert still_span(_detections([0, 0, 0, 3.0], rng), limit) == (0, 3)
    # a board that kept moving never agrees: two images remain, and they still disagree (add_radar rejects)
    first, last = still_span(_detections([0, 5, 10, 15, 20], rng), limit)
    assert last - first == 2
    from caal.calibration.observations import corner_disagreement_px, fuse_board

    corners, _, per_image = fuse_board(_detections([0, 5, 10, 15, 20], rng)[first:last])
    assert corner_disagreement_px(per_image, corners) > limit


def test_edge_scans_join_the_window_halfway_to_the_next_images_while_the_reflector_stays_put():
    # hand-made: a window's 6 scans (300-800 ms) have the reflector at 8 m (1 mm noise); the nearest images outside
    # it are at 0 and 1000 ms, so by default its scans reach halfway: 150-900 ms. Before the span two scans with the
    # reflector still there, earlier one 5 cm off (the board still arriving) and, beyond it, one back on the spot;
    # after the span one still, then one off, then one on the spot again, and a still one beyond the halfway mark.
    from caal.calibration.observations import PoseFrames, PoseObservation, keep_still_edge_scans
    from caal.config import CalibrationConfig, load_calibration_config as load_config
    from caal.model import RadarScan

    rng = np.random.default_rng(1)

    def scan(stamp_ms, offset_m=0.0):
        reflector = np.array([8.0 + offset_m, 0.5, 0.2]) + rng.normal(0, 0.001, 3)
        cluster = reflector + np.array([[0, 0, 0], [0.05, 0.02, 0.0], [-0.04, 0.03, 0.01], [0.02, -0.05, 0.0]])
        clutter = np.array([[5.0, -3.0, 0.0], [12.0, 4.0, 0.5]])
        points = np.vstack([cluster, clutter])
        strength = np.array([25.0, 15.0, 15.0, 15.0, 5.0, 5.0])
        return RadarScan.from_cartesian(str(stamp_ms), stamp_ms * 1_000_000, points, velocity_mps=np.zeros(len(points)), strength=strength,
                                        strength_kind="rcs_dbsm")

    core = [scan(t) for t in range(300, 900, 100)]
    edges = [scan(160), scan(180, 0.05), scan(220), scan(260), scan(840), scan(870, 0.05), scan(880), scan(940)]

    def kept_with(config):
        obs = PoseObservation(PoseFrames("p", scans=list(core), found=True, edge_scans=edges, edges_ns=(0, 1_000_000_000)))
        keep_still_edge_scans(obs, config, {"radar": 0.0})
        return [s.stamp_ns // 1_000_000 for s in obs.pose.scans if s.stamp_ns // 1_000_000 % 100], obs.edge_scans_kept

    # nothing beyond a moved one, nothing past halfway
    assert kept_with(CalibrationConfig()) == ([220, 260, 840], 3)
    assert kept_with(load_config(None, ["windows.edge_scan_reach=0"])) == ([], 0)
    assert kept_with(load_config(None, ["windows.edge_scan_reach=1"])) == ([220, 260, 840], 3)  # the moved ones still stop it
    far = [scan(960)]  # the whole gap: a still scan just before the next image joins
    obs = PoseObservation(PoseFrames("p", scans=list(core), found=True, edge_scans=far, edges_ns=(0, 1_000_000_000)))
    keep_still_edge_scans(obs, load_config(None, ["windows.edge_scan_reach=1"]), {"radar": 0.0})
    assert obs.edge_scans_kept == 1
    obs = PoseObservation(PoseFrames("p", scans=list(core), found=True, edge_scans=far, edges_ns=(0, 1_000_000_000)))
    keep_still_edge_scans(obs, CalibrationConfig(), {"radar": 0.0})
    assert obs.edge_scans_kept == 0


def test_images_rendered_in_threads_are_the_ones_rendered_in_order():
    """Recording.events(workers=3) draws every random number in the same order as one thread: same pixels and
    scans (with passers-by, autofocus blur and gain changes, which draw from two generators), JPEGs the same bytes."""
    from caal.sim.calibration_session import SessionSpec
    from caal.sim.recording import Recording, RecordingSpec, encode_jpeg
    from caal.sim.rig import CameraSpec

    spec = RecordingSpec(SessionSpec(num_poses=2, target=TargetSpec((7, 4), 0.06, (0.6, 0.42)), camera=CameraSpec(width_px=640, height_px=360)),
                         hold_s=0.4, move_s=0.3, distractors=2, blur_sigma_px=(0.6, 1.4), noise_scale=(0.7, 1.4))
    plain = list(Recording(7, spec).events())
    threaded = list(Recording(7, spec).events(workers=3))
    encoded = list(Recording(7, spec).events(workers=2, jpeg_quality=90))
    assert [(e.kind, e.stamp_ns) for e in threaded] == [(e.kind, e.stamp_ns) for e in plain] == [(e.kind, e.stamp_ns) for e in encoded]
    images = [k for k, e in enumerate(plain) if e.kind == "image"]
    assert len(images) > 5 and len(images) < len(plain)
    # each frame's noise comes from its own offset into the pool: frames differ from one another
    assert any(np.any(plain[images[0]].image_bgr != plain[k].image_bgr) for k in images[1:])
    for a, b, c in zip(plain, threaded, encoded):
        if a.kind == "image":
            assert np.array_equal(a.image_bgr, b.image_bgr)
            assert c.image_bgr is None and c.jpeg == encode_jpeg(a.image_bgr, 90)
        else:
            assert np.array_equal(a.radar_frame, b.radar_frame) and np.array_equal(a.radar_sources, c.radar_sources)
