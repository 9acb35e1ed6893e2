import shutil

import numpy as np
import pytest

from caal.calibration.pipeline import read_session
from caal.config import CalibrationConfig
from caal.errors import CaalError
from caal.io.camera_info import read_camera_info
from caal.io.radar_csv import read_radar_csv


def test_poses_csv_groups_frames(small_session):
    session = read_session(small_session)
    assert len(session.poses) == 12
    for pose in session.poses:
        assert len(pose.images) == 1 and len(pose.scans) == 2 and pose.problem is None and not pose.found


def test_without_poses_csv_still_windows_are_found(small_session, tmp_path):
    copy = tmp_path / "s"
    shutil.copytree(small_session, copy)
    (copy / "poses.csv").unlink()
    session = read_session(copy)
    # one image per pose, 8 s apart: each is a snapshot window, taking the scans within 50 ms
    assert len(session.poses) == 12
    for pose in session.poses:
        assert pose.found and len(pose.images) == 1
        # image at +10 ms, radar at +25 ms and +91.7 ms: only the first is within 50 ms
        assert len(pose.scans) == 1
        assert pose.radar_stamps_ns[0] - pose.image_stamps_ns[0] == 15_000_000
    config = CalibrationConfig()
    config.pairing.max_time_offset_s = 0.010
    strict = read_session(copy, config)
    assert all(p.problem == "no radar scan inside the still window" for p in strict.poses)


def test_cartesian_radar_csv_is_converted(tmp_path):
    path = tmp_path / "1.csv"
    path.write_text("x_m,y_m,z_m,velocity_mps,rcs_dbsm\n3,4,0,0.1,12\n")
    frame = read_radar_csv(path).calibration_columns()
    np.testing.assert_allclose(frame[0], [5.0, np.arctan2(4, 3), 0.0, 0.1, 12.0])


@pytest.mark.parametrize(
    "text, message",
    [
        ("a,b,c\n1,2,3\n", "unexpected header"),
        ("range_m,azimuth_rad,elevation_rad,velocity_mps,rcs_dbsm\n1,2,3,4\n", "expected 5 columns, got 4"),
        ("range_m,azimuth_rad,elevation_rad,velocity_mps,rcs_dbsm\n1,2,3,4,inf\n", "NaN or inf on line 2"),
        ("range_m,azimuth_rad,elevation_rad,velocity_mps,rcs_dbsm\n-1,0,0,0,0\n", "negative range_m"),
    ],
)
def test_bad_radar_csv(tmp_path, text, message):
    path = tmp_path / "1.csv"
    path.write_text(text)
    with pytest.raises(CaalError, match=message) as info:
        read_radar_csv(path)
    assert str(path) in str(info.value)


def test_camera_info_validation(tmp_path):
    path = tmp_path / "camera.yaml"
    path.write_text("image_width: 10\nimage_height: 10\ncamera_matrix: {data: [1, 0, 5, 0, 1, 5, 0, 0, 1]}\ndistortion_coefficients: {data: [0, 0, .nan, 0, 0]}\n")
    with pytest.raises(CaalError, match="NaN"):
        read_camera_info(path)
    path.write_text("image_width: 10\nimage_height: 10\ncamera_matrix: {data: [1, 0, 5, 0, 1, 5]}\n")
    with pytest.raises(CaalError, match="expected 9 values"):
        read_camera_info(path)
