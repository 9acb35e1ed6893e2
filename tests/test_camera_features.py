import time

import cv2
import numpy as np
import pytest
import yaml

from caal.calibration import FeatureNotFound
from caal.calibration.camera_features import BoardSearch, detect_chessboard
from caal.geometry import project_points
from caal.calibration.pipeline import read_session
from caal.model import CameraImage
from caal.sim.calibration_session import SessionSpec, simulate_calibration_session

from conftest import shared_data


def true_corners(session, pose_truth):
    grid = session.target.corner_grid_board_m()
    return project_points(grid, session.camera.camera_matrix, session.camera.dist_coeffs, np.array(pose_truth["T_cam_board"]))


def test_simulated_corners_match_the_rendered_truth(small_session):
    session = read_session(small_session)
    truth = yaml.safe_load((small_session / "truth.yaml").read_text())
    rms, centre_errors = [], []
    for pose, pose_truth in zip(session.poses, truth["poses"]):
        gray = pose.images[0].gray()
        detection = detect_chessboard(gray, session.target.inner_corners)
        expected = true_corners(session, pose_truth)
        corners = detection.corners_px
        if np.linalg.norm(corners[0] - expected[0]) > np.linalg.norm(corners[0] - expected[-1]):
            corners = corners[::-1]  # OpenCV may start from the opposite corner
        rms.append(np.sqrt(np.mean(np.sum((corners - expected) ** 2, axis=1))))
        centre_errors.append(np.linalg.norm(detection.center_px - expected.mean(axis=0)))
    assert np.median(rms) < 0.4, rms
    assert max(rms) < 1.5, rms
    assert np.median(centre_errors) < 0.2, centre_errors


def corner_rms_px(detection, expected) -> float:
    corners = detection.corners_px
    if np.linalg.norm(corners[0] - expected[0]) > np.linalg.norm(corners[0] - expected[-1]):
        corners = corners[::-1]
    return float(np.sqrt(np.mean(np.sum((corners - expected) ** 2, axis=1))))


@pytest.fixture(scope="module")
def sky_session(tmp_path_factory):
    """Small boards (4.5-6 m) in front of a bright, almost white sky: the board's white margin vanishes into it."""
    root = tmp_path_factory.mktemp("sky")
    rng = np.random.default_rng(0)
    backdrop = np.clip(235 + 10 * rng.standard_normal((540, 960)), 0, 255).astype(np.uint8)
    backdrop[360:] = 90  # the street below the horizon
    cv2.imwrite(str(root / "sky.png"), np.dstack([backdrop] * 3))
    spec = SessionSpec(num_poses=8, backdrop_image=str(root / "sky.png"), range_m=(4.5, 6.0))
    simulate_calibration_session(root / "session", 3, spec, progress=False)
    return root / "session"


def test_small_boards_against_a_bright_sky_are_found_and_tracked(sky_session):
    # OpenCV's CALIB_CB_NORMALIZE_IMAGE lost 3 of these 16 boards; the crop search without it finds all,
    # and the pose's second image is found where the first one put the board
    session = read_session(sky_session)
    truth = yaml.safe_load((sky_session / "truth.yaml").read_text())
    search, errors, detectors = BoardSearch(session.target.inner_corners), [], []
    for pose, pose_truth in zip(session.poses, truth["poses"]):
        search.new_pose()
        for image in pose.images:
            detection = search.detect(image.gray())
            errors.append(corner_rms_px(detection, true_corners(session, pose_truth)))
            detectors.append(detection.detector)
    assert len(errors) == 16 and max(errors) < 0.5 and np.median(errors) < 0.2, errors
    assert detectors[1::2] == ["sb-tracked"] * 8, detectors


def test_a_still_boards_next_image_is_refitted_where_the_last_one_had_it(sky_session):
    # the images of one static pose: corners refitted to each image's saddles, as close to the rendered truth as a
    # full search finds them; a board that moved (another pose) is refused and searched for
    from caal.calibration.camera_features import refit_still_board

    session = read_session(sky_session)
    truth = yaml.safe_load((sky_session / "truth.yaml").read_text())
    pattern = session.target.inner_corners
    refitted, searched, firsts = [], [], []
    for pose, pose_truth in zip(session.poses, truth["poses"]):
        search = BoardSearch(pattern)
        firsts.append(search.detect(pose.images[0].gray(), still=True))  # no earlier image: a full search
        second = search.detect(pose.images[1].gray(), still=True)
        assert second.detector == "saddle-still" and firsts[-1].detector != "saddle-still"
        expected = true_corners(session, pose_truth)
        refitted.append(corner_rms_px(second, expected))
        searched.append(corner_rms_px(detect_chessboard(pose.images[1].gray(), pattern), expected))
    assert max(refitted) < 0.5 and np.median(refitted) <= np.median(searched) + 0.02, (refitted, searched)
    for k in range(len(session.poses) - 1):
        assert refit_still_board(session.poses[k + 1].images[0].gray(), firsts[k], pattern) is None


def test_the_radar_range_says_how_large_the_board_looks_and_spares_the_quarter_scale_pass(small_session, monkeypatch):
    # focal length x square size / the reflector's range: within a third of the spacing the search measures; a
    # search told to expect a small board skips the quarter-scale pass (it would fail there) and still finds it
    import caal.calibration.camera_features as features
    from caal.calibration.observations import expected_spacing_px
    from caal.config import CalibrationConfig

    session = read_session(small_session)
    pattern = session.target.inner_corners
    ratios = []
    for pose in session.poses:
        expected = expected_spacing_px(pose, session, CalibrationConfig())
        if expected is not None:
            grid = detect_chessboard(pose.images[0].gray(), pattern).corners_px.reshape(pattern[1], pattern[0], 2)
            steps = np.concatenate([np.linalg.norm(np.diff(grid, axis=axis), axis=2).ravel() for axis in (0, 1)])
            ratios.append(expected / np.median(steps))
    assert len(ratios) >= 0.8 * len(session.poses) and 2 / 3 < min(ratios) and max(ratios) < 4 / 3, ratios
    searched, find = [], features._find_at_scale
    monkeypatch.setattr(features, "_find_at_scale", lambda image, *args, **kwargs: searched.append(image.shape) or find(image, *args, **kwargs))
    gray = session.poses[0].images[0].gray()
    quarter = (gray.shape[0] // 4, gray.shape[1] // 4)
    for spacing, quarter_first in ((None, True), (9.0, False)):
        searched.clear()
        search = BoardSearch(pattern)
        search.expect_spacing(spacing)
        search.detect(gray)
        assert (searched[0] == quarter) is quarter_first, searched


def test_a_hint_from_elsewhere_does_not_stop_the_search(small_session):
    # a board that moved (or a wrong hint) costs time, never the detection
    session = read_session(small_session)
    search = BoardSearch(session.target.inner_corners)
    search.detect(session.poses[0].images[0].gray())
    moved = search.detect(session.poses[3].images[0].gray())  # still "the same pose" to the search
    truth = yaml.safe_load((small_session / "truth.yaml").read_text())
    assert corner_rms_px(moved, true_corners(session, truth["poses"][3])) < 0.5


def test_board_not_found_raises():
    gray = np.full((1080, 1920), 128, np.uint8)
    cv2.rectangle(gray, (500, 300), (700, 450), 30, -1)
    with pytest.raises(FeatureNotFound, match="7x4 inner corners not found"):
        detect_chessboard(gray, (7, 4))


def test_small_board_is_not_slow(small_session):
    session = read_session(small_session)
    gray = session.poses[0].images[0].gray()
    detect_chessboard(gray, session.target.inner_corners)  # warm-up
    start = time.perf_counter()
    detect_chessboard(gray, session.target.inner_corners)
    # a full-resolution classic search can take 5-17 s on these frames; ours is ~0.1 s. Generous bound
    # for slow CI machines; the benchmark measures properly.
    assert time.perf_counter() - start < 2.0


@pytest.mark.parametrize("folder, pattern, minimum", [("checkerboard_tue", (14, 9), 3), ("checkerboard_pjlab", (15, 17), 6)])
def test_real_photos(folder, pattern, minimum):
    path = shared_data(folder)
    images = sorted(p for p in path.iterdir() if p.suffix.lower() in (".png", ".jpg"))
    found = 0
    for image in images:
        try:
            detection = detect_chessboard(CameraImage(image.stem, None, path=image).gray(), pattern)
        except FeatureNotFound:
            continue
        found += 1
        assert detection.corners_px.shape == (pattern[0] * pattern[1], 2)
    assert found >= minimum


def test_pjlab_corner_accuracy_via_calibrate_camera():
    path = shared_data("checkerboard_pjlab")
    grid = np.zeros((15 * 17, 3), np.float32)
    grid[:, :2] = np.mgrid[0:15, 0:17].T.reshape(-1, 2) * 0.05
    image_points, size = [], None
    for image in sorted(path.glob("*.png")):
        gray = CameraImage(image.stem, None, path=image).gray()
        size = gray.shape[::-1]
        image_points.append(detect_chessboard(gray, (15, 17)).corners_px.astype(np.float32))
    rms, *_ = cv2.calibrateCamera([grid] * len(image_points), image_points, size, None, None)
    assert rms < 0.5  # the data set's README: about 0.26 px with good corners


def test_window_facade_is_not_a_checkerboard():
    from caal.calibration.camera_features import looks_like_checkerboard

    # a wall with a regular grid of dark windows: its window corners form a 7x4 grid, but squares do not alternate
    wall = np.full((400, 600), 170, np.uint8)
    for row in range(6):
        for col in range(10):
            cv2.rectangle(wall, (40 + col * 50, 40 + row * 50), (40 + col * 50 + 25, 40 + row * 50 + 25), 50, -1)
    corners = np.array([[40 + c * 50 + 25, 40 + r * 50 + 25] for r in range(4) for c in range(7)], dtype=float)
    assert not looks_like_checkerboard(wall, corners, (7, 4))
    board = np.full((400, 600), 200, np.uint8)
    for r in range(5):
        for c in range(8):
            if (r + c) % 2 == 0:
                cv2.rectangle(board, (100 + c * 30, 100 + r * 30), (100 + c * 30 + 29, 100 + r * 30 + 29), 30, -1)
    corners = np.array([[130 + c * 30 - 0.5, 130 + r * 30 - 0.5] for r in range(4) for c in range(7)], dtype=float)
    assert looks_like_checkerboard(board, corners, (7, 4))


def grid_scale_percent(detected: np.ndarray, expected: np.ndarray) -> float:
    """How much larger the detected grid is than the true one, %: a least-squares similarity about the centroids."""
    if np.linalg.norm(detected[0] - expected[0]) > np.linalg.norm(detected[0] - expected[-1]):
        detected = detected[::-1]
    d, e = detected - detected.mean(axis=0), expected - expected.mean(axis=0)
    # |complex least-squares factor| of d = s e
    factor = np.sum((d[:, 0] + 1j * d[:, 1]) * np.conj(e[:, 0] + 1j * e[:, 1])) / np.sum(np.abs(e[:, 0] + 1j * e[:, 1]) ** 2)
    return 100.0 * (abs(factor) - 1.0)


def test_far_boards_have_no_grid_scale_bias(sky_session):
    # 4.5-6 m: 6-8 px squares, where the detector's grid alone came out ~0.2 % large (a longer focal length
    # and a depth error to the calibration); the saddle refinement must bring the mean within 0.05 %
    from caal.config import CameraFeatureConfig

    session = read_session(sky_session)
    truth = yaml.safe_load((sky_session / "truth.yaml").read_text())
    scales = {True: [], False: []}
    for saddle in scales:
        config = CameraFeatureConfig(saddle_refinement=saddle)
        for pose, pose_truth in zip(session.poses, truth["poses"]):
            for image in pose.images:
                detection = detect_chessboard(image.gray(), session.target.inner_corners, config=config)
                scales[saddle].append(grid_scale_percent(detection.corners_px, true_corners(session, pose_truth)))
    assert abs(np.mean(scales[True])) < 0.05, (np.mean(scales[True]), np.mean(scales[False]))


@pytest.mark.parametrize("angle_deg, skew_deg", [(0.0, 0.0), (17.0, 25.0), (-40.0, -10.0)])
def test_saddle_refinement_finds_a_rendered_corner(angle_deg, skew_deg):
    # an X-junction rendered at a known sub-pixel place (16x supersampled, the truth on that grid so the
    # rendering is exact; then blurred like a lens), the start off by up to 1.5 px: the refined corner is
    # within 0.03 px of the truth
    from caal.calibration.camera_features import refine_saddle

    rng = np.random.default_rng(4)
    spacing, up, size = 7.0, 16, 64
    truth = np.round((np.array([31.3, 29.8]) + rng.uniform(-0.5, 0.5, 2) + 0.5) * up) / up - 0.5
    ys, xs = (np.mgrid[0 : size * up, 0 : size * up] + 0.5) / up - 0.5
    a1, a2 = np.radians(angle_deg), np.radians(angle_deg + 90.0 + skew_deg)
    s1 = np.sign((xs - truth[0]) * -np.sin(a1) + (ys - truth[1]) * np.cos(a1))
    s2 = np.sign((xs - truth[0]) * -np.sin(a2) + (ys - truth[1]) * np.cos(a2))
    fine = np.where(s1 * s2 > 0, 200.0, 40.0)
    gray = fine.reshape(size, up, size, up).mean(axis=(1, 3))
    gray = np.clip(cv2.GaussianBlur(gray, (0, 0), 0.8) + rng.normal(0, 1.0, gray.shape), 0, 255).astype(np.uint8)
    starts = truth + rng.uniform(-1.5, 1.5, (5, 2))
    refined = refine_saddle(gray, starts, spacing)
    assert np.max(np.linalg.norm(refined - truth, axis=1)) < 0.03, refined - truth
    # large squares keep the detector's places (real photos: the detector already matches OpenCV's recipe)
    assert np.array_equal(refine_saddle(gray, starts, 40.0), starts)


def test_square_means_equal_the_whole_images_blur_sampled():
    """square_means blurs only around its samples: the values equal blurring the whole image and sampling it,
    for grids inside the image, across its edges and beyond them (samples off the image read its edge)."""
    from caal.calibration.camera_features import _corner_spacing_px, square_means

    draws = np.random.default_rng(3)
    gray = cv2.GaussianBlur(draws.integers(0, 256, (240, 320)).astype(np.uint8), (0, 0), 1.5)
    off_image = 0
    for _ in range(400):
        pattern = (int(draws.integers(3, 9)), int(draws.integers(3, 7)))
        spacing, angle = draws.uniform(2.0, 30.0), draws.uniform(0, np.pi)
        along = np.array([np.cos(angle), np.sin(angle)]) * spacing
        across = np.array([-np.sin(angle), np.cos(angle)]) * spacing * draws.uniform(0.6, 1.2)
        origin = draws.uniform([-60, -60], [380, 300])
        corners = np.array([origin + i * along + j * across for j in range(pattern[1]) for i in range(pattern[0])])
        # the reference: the grid extended by one square each side, the whole image blurred, then sampled
        cols, rows = pattern
        grid = corners.reshape(rows, cols, 2)
        grid = np.concatenate([2 * grid[:, :1] - grid[:, 1:2], grid, 2 * grid[:, -1:] - grid[:, -2:-1]], axis=1)
        grid = np.concatenate([2 * grid[:1] - grid[1:2], grid, 2 * grid[-1:] - grid[-2:-1]], axis=0)
        centres = ((grid[:-1, :-1] + grid[1:, :-1] + grid[:-1, 1:] + grid[1:, 1:]) / 4).reshape(1, -1, 2).astype(np.float32)
        smooth = cv2.GaussianBlur(gray, (0, 0), max(_corner_spacing_px(corners, pattern) / 6.0, 0.5)).astype(np.float32)
        expected = cv2.remap(smooth, centres[..., 0], centres[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        off_image += bool(np.any(centres < 0) or np.any(centres[..., 0] > 319) or np.any(centres[..., 1] > 239))
        assert np.array_equal(square_means(gray, corners, pattern).ravel(), expected.ravel())
    assert off_image > 100
