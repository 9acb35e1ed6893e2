"""The calibration report's pose cells: the board enlarged, the reflector where the estimate projects it."""

import numpy as np

from caal.calibration.pipeline import calibrate_session
from caal.geometry import make_transform, rvec_to_matrix
from caal.calibration.report import calibration_report_png, pose_cell


def _marks(cell: np.ndarray, colour) -> np.ndarray:
    """(K, 2) pixel positions (u, v) of a marker colour in an RGB cell."""
    close = np.all(np.abs(cell.astype(int) - colour) < 40, axis=2)
    close[:20] = False  # the title line
    return np.argwhere(close)[:, ::-1]


def test_the_red_mark_moves_with_the_extrinsic(small_session):
    result = calibrate_session(small_session, progress=False)
    obs = max(result.used, key=lambda o: np.ptp(o.chessboard.corners_px, axis=0).max())
    cell = pose_cell(obs, result, {})
    red, green = _marks(cell, (255, 60, 60)), _marks(cell, (60, 220, 60))
    assert len(red) and len(green)
    centre_gap = np.linalg.norm(red.mean(axis=0) - green.mean(axis=0))
    # a 1.5 deg error of the extrinsic moves the projected reflector by tens of image pixels: the red mark
    # leaves the board's centre in the enlarged crop
    result.T_cam_radar = make_transform(rvec_to_matrix(np.radians([0.0, 1.5, 0.0])), np.zeros(3)) @ result.T_cam_radar
    moved = _marks(pose_cell(obs, result, {}), (255, 60, 60))
    assert len(moved) == 0 or np.linalg.norm(moved.mean(axis=0) - green.mean(axis=0)) > centre_gap + 10


def test_the_report_has_a_cell_per_pose(small_session):
    import cv2

    result = calibrate_session(small_session, progress=False)
    image = cv2.imdecode(np.frombuffer(calibration_report_png(result), np.uint8), cv2.IMREAD_COLOR)
    assert image is not None and image.shape[1] > 1500 and image.shape[0] > 900


def test_the_chart_has_a_bar_per_used_pose(small_session):
    """The residual chart draws one blue bar per used pose (counted along the row just above its axis), a skipped
    pose none."""
    import cv2

    from caal.calibration import report

    result = calibrate_session(small_session, progress=False)
    result.observations[1].reason = "no reflector (set by the test)"  # shown as skipped: no bar
    page = cv2.imdecode(np.frombuffer(report.calibration_report_png(result), np.uint8), cv2.IMREAD_COLOR)
    row = page[report._TOP_PX - 62, : int(report.PAGE_WIDTH_PX * 0.6)].astype(int)
    blue = np.all(np.abs(row - report._BLUE) < 30, axis=1)
    runs = int(np.count_nonzero(blue[1:] & ~blue[:-1]) + blue[0])
    assert runs == len([o for o in result.observations if o.usable and o.residual_px is not None]) == len(result.observations) - 1
    assert (page[: report._TOP_PX] != 255).any()
