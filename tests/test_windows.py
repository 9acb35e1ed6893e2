"""Still windows: a continuous recording is split where the board moves; snapshots are poses too."""

import cv2
import numpy as np
import pytest

from caal.calibration.windows import choose_images, find_still_windows, motion_score, still_runs, trim_edges
from caal.config import WindowConfig
from caal.errors import CaalError
from caal.model import CameraImage

CONFIG = WindowConfig()


def scene(rng, board_at=None, gain=1.0, shape=(360, 640)):
    """A textured grey scene (H, W) uint8 with a bright 40x30 'board' at (u, v), a little sensor noise."""
    base = np.random.default_rng(7).uniform(60, 160, (shape[0] // 8, shape[1] // 8)).astype(np.float32)
    image = cv2.resize(base, shape[::-1], interpolation=cv2.INTER_CUBIC)
    if board_at is not None:
        u, v = board_at
        image[v : v + 30, u : u + 40] = 230
    image = image * gain + rng.normal(0, 2.0, shape)
    return np.clip(image, 0, 255).astype(np.uint8)


def frame(stamp_ns, gray) -> CameraImage:
    ok, png = cv2.imencode(".png", gray)
    return CameraImage(str(stamp_ns), stamp_ns, encoded=png.tobytes())


def test_motion_score_sees_the_board_move_not_noise_or_exposure():
    rng = np.random.default_rng(0)
    still = scene(rng, (300, 150))
    r = CONFIG.thumbnail_reduction
    thumb = lambda g: frame(0, g).gray(r)  # noqa: E731
    assert motion_score(thumb(still), thumb(scene(rng, (300, 150))), CONFIG) <= CONFIG.motion_fraction  # new noise only
    assert motion_score(thumb(still), thumb(scene(rng, (300, 150), gain=1.15)), CONFIG) <= CONFIG.motion_fraction  # exposure
    assert motion_score(thumb(still), thumb(scene(rng, (316, 150))), CONFIG) > CONFIG.motion_fraction  # board moved 16 px
    assert motion_score(thumb(still), thumb(rng.integers(0, 255, still.shape, dtype=np.uint8)), CONFIG) == 1.0  # everything changed


def test_continuous_stream_gives_one_window_per_hold():
    rng = np.random.default_rng(1)
    period = 33_333_333
    images, truth = [], []
    t = 0
    for pose, (u, v) in enumerate([(100, 100), (300, 200), (500, 120)]):
        start = t
        for _ in range(15):  # 0.5 s still
            images.append(frame(t, scene(rng, (u, v))))
            t += period
        truth.append((start, t - period))
        if pose < 2:
            for k in range(1, 8):  # carried to the next pose
                images.append(frame(t, scene(rng, (u + 25 * k, v + 10 * k))))
                t += period
    found = find_still_windows(images, CONFIG)
    assert [f.window.pose_id for f in found] == ["000", "001", "002"]
    for f, (start, end) in zip(found, truth):
        assert not f.snapshot
        assert start <= f.window.start_ns <= start + period and end - period <= f.window.end_ns <= end
        chosen = choose_images(f.image_stamps_ns, CONFIG, trim=True)
        assert len(chosen) == 3 and chosen[0] > f.window.start_ns and chosen[-1] < f.window.end_ns  # settling edges dropped


def test_snapshots_are_poses_and_short_stills_are_not():
    rng = np.random.default_rng(2)
    images = [frame(k * 8_000_000_000, scene(rng, (80 * k, 100))) for k in range(4)]  # one image every 8 s
    found = find_still_windows(images, CONFIG)
    assert len(found) == 4 and all(f.snapshot and len(f.image_stamps_ns) == 1 for f in found)
    # 0.2 s still between motion, inside a continuous video: not a pose
    video = [frame(k * 33_333_333, scene(rng, (10 * k, 100))) for k in range(10)]
    video += [frame((10 + k) * 33_333_333, scene(rng, (100, 100))) for k in range(6)]
    video += [frame((16 + k) * 33_333_333, scene(rng, (100 + 12 * k, 100))) for k in range(1, 8)]
    with pytest.raises(CaalError, match="no still window found.*longest still stretch 0.17 s"):
        find_still_windows(video, CONFIG)


def test_undecodable_image_is_reported_or_fatal():
    rng = np.random.default_rng(3)
    images = [frame(k * 33_333_333, scene(rng, (100, 100))) for k in range(12)]
    images[5] = CameraImage("5", 5 * 33_333_333, encoded=b"not an image")
    with pytest.raises(CaalError, match="cannot be decoded"):
        still_runs(images, CONFIG)
    bad = []
    runs = still_runs(images, CONFIG, on_error=lambda image, error: bad.append(image.frame_id))
    assert bad == ["5"] and len(runs) == 1 and len(runs[0].stamps_ns) == 11


def test_frame_choice():
    assert trim_edges([1, 2, 3, 4, 5], 1) == [2, 3, 4]
    assert trim_edges([1, 2, 3], 1) == [1, 2, 3]  # too short to trim
    assert choose_images(list(range(11)), WindowConfig(images_per_window=3, edge_images=0), trim=True) == [0, 5, 10]
    assert choose_images([4, 5], WindowConfig(images_per_window=3), trim=False) == [4, 5]
