"""Sources: each format read into the same types; detection; the data-set readers on small synthetic files."""

import json

import numpy as np
import pytest

from caal.errors import CaalError
from caal.io.radar_csv import read_radar_csv
from caal.sources import SOURCES, open_source, source_names
from caal.sources.base import pair_nearest

from conftest import shared_data


def write_vod_like(root, points_per_frame, columns, frames=3, seed=0):
    rng = np.random.default_rng(seed)
    (root / "velodyne").mkdir(parents=True)
    (root / "calib").mkdir()
    for k in range(frames):
        xyz = rng.uniform([2, -10, -1], [40, 10, 3], (points_per_frame, 3))
        if columns == 7:  # x y z RCS v_r v_r_compensated time
            data = np.column_stack([xyz, rng.normal(0, 5, len(xyz)), rng.normal(0, 2, len(xyz)), rng.normal(0, 0.5, len(xyz)), np.zeros(len(xyz))])
        else:  # x y z v_r range power alpha beta
            r = np.linalg.norm(xyz, axis=1)
            data = np.column_stack([xyz, rng.normal(0, 2, len(xyz)), r, rng.normal(20, 5, len(xyz)), np.arctan2(xyz[:, 1], xyz[:, 0]), np.arcsin(xyz[:, 2] / r)])
        data.astype("<f4").tofile(root / "velodyne" / f"{k:05d}.bin")
        (root / "calib" / f"{k:05d}.txt").write_text(
            "P2: 1000 0 960 0 0 1000 600 0 0 0 1 0\nTr_velo_to_cam: 0 -1 0 0 0 0 -1 0 1 0 0 0\nTr_imu_to_velo:\n"
        )
    return root


def test_registry_lists_every_source():
    assert source_names()[:6] == ["recording", "bag", "vod", "tj4d", "astyx", "aimotive"]
    assert "session" in source_names()  # alias of recording
    assert SOURCES.get("session").name == "recording"
    with pytest.raises(CaalError, match="unknown data source 'kitti' \\(known: recording, bag, vod"):
        SOURCES.get("kitti")


def test_view_of_delft_and_tj4d_are_told_apart(tmp_path):
    # 64 View-of-Delft points are 1792 bytes, also a whole number of 8-float points: the size cannot tell
    vod = write_vod_like(tmp_path / "vod", 64, 7)
    tj4d = write_vod_like(tmp_path / "tj4d", 56, 8)
    assert open_source(vod).name == "vod" and open_source(tj4d).name == "tj4d"
    frame = next(iter(open_source(tj4d).read_frames(["00000"])))[1]
    raw = np.fromfile(tj4d / "velodyne" / "00000.bin", dtype="<f4").reshape(-1, 8)
    np.testing.assert_array_equal(frame.scan.xyz_radar_m, raw[:, :3])
    np.testing.assert_array_equal(frame.scan.velocity_mps, raw[:, 3])
    assert frame.scan.strength_kind == "power_db" and frame.scan.velocity_compensated_mps is None
    # the wrong format is refused frame by frame, with the reason
    _, error = next(iter(open_source(tj4d, "vod").read_frames(["00000"])))
    assert isinstance(error, CaalError) and "is this --format tj4d" in str(error)


def test_detection_errors(tmp_path):
    with pytest.raises(CaalError, match="not found"):
        open_source(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(CaalError, match="cannot tell what this is .*pass --format"):
        open_source(tmp_path / "empty")


def test_astyx_reader_on_synthetic_files(tmp_path):
    root = tmp_path / "astyx"
    for sub in ("radar_6455", "calibration", "groundtruth_obj3d", "camera_front"):
        (root / sub).mkdir(parents=True)
    (root / "radar_6455" / "000001.txt").write_text("\nX Y Z V_r Mag\n10 1 0.5 -2 40\n12 -1 0.2 0 55\n")
    T_radar_cam = [[0, 0, 1, 0.1], [-1, 0, 0, 0.0], [0, -1, 0, 0.4], [0, 0, 0, 1]]
    calibration = {"sensors": [{"sensor_uid": "camera_front", "calib_data": {"T_to_ref_COS": T_radar_cam, "K": [[1000, 0, 1024], [0, 1000, 309], [0, 0, 1]]}}]}
    (root / "calibration" / "000001.json").write_text(json.dumps(calibration))
    box = {"center3d": [11, 0, 0.5], "dimension3d": [4, 2, 1.5], "orientation_quat": [1, 0, 0, 0], "classname": "Car"}
    (root / "groundtruth_obj3d" / "000001.json").write_text(json.dumps({"objects": [box]}))
    source = open_source(root)
    assert source.name == "astyx" and source.frame_ids() == ["000001"]
    _, frame = next(iter(source.read_frames(["000001"])))
    np.testing.assert_array_equal(frame.scan.xyz_radar_m, [[10, 1, 0.5], [12, -1, 0.2]])
    np.testing.assert_array_equal(frame.scan.velocity_mps, [-2, 0])
    assert frame.scan.strength_kind == "intensity" and frame.image_size is None
    np.testing.assert_allclose(frame.rig.T_cam_radar @ np.array(T_radar_cam), np.eye(4), atol=1e-12)
    assert frame.boxes[0].contains(frame.scan.xyz_radar_m).tolist() == [True, True]
    del box["orientation_quat"]
    (root / "groundtruth_obj3d" / "000001.json").write_text(json.dumps({"objects": [box]}))
    _, error = next(iter(source.read_frames(["000001"])))
    assert isinstance(error, CaalError) and "object 0: needs center3d, dimension3d, orientation_quat" in str(error)


def test_radar_csv_columns_by_name(tmp_path):
    path = tmp_path / "1700000000000000000.csv"
    path.write_text("rcs_dbsm,z_m,note,y_m,x_m,velocity_compensated_mps,velocity_mps\n12,0,7,4,3,0.05,-1.5\n")
    scan = read_radar_csv(path)
    assert scan.stamp_ns == 1700000000000000000 and scan.frame_id == "1700000000000000000"
    np.testing.assert_array_equal(scan.xyz_radar_m, [[3, 4, 0]])
    np.testing.assert_allclose(scan.spherical[0], [5, np.arctan2(4, 3), 0])
    assert scan.velocity_mps[0] == -1.5 and scan.velocity_compensated_mps[0] == 0.05 and scan.strength[0] == 12
    path.write_text("x_m,y_m,z_m,power_db\n3,4,0,-20\n")
    scan = read_radar_csv(path)
    assert scan.velocity_mps is None and not scan.has_doppler and scan.strength_kind == "power_db"
    np.testing.assert_allclose(scan.rcs_like_dbsm(), -20 + 40 * np.log10(5.0))  # range-compensated power


def test_pairing_takes_the_nearest_image_within_the_tolerance():
    radar = np.array([100, 200, 300, 400])
    images = np.array([90, 190, 215, 345, 1000])
    np.testing.assert_array_equal(pair_nearest(radar, images, 20), [0, 1, -1, -1])
    np.testing.assert_array_equal(pair_nearest(radar, images, 60), [0, 1, 3, 3])
    np.testing.assert_array_equal(pair_nearest(radar, np.array([], np.int64), 60), [-1, -1, -1, -1])


def test_aimotive_sample_moving_returns_fall_in_their_boxes():
    """The aiMotive reader's conventions (azimuth left, elevation down), checked on the real sample."""
    source = open_source(shared_data("aimotive"))
    assert source.name == "aimotive" and len(source.frame_ids()) == 10
    inside = moving = 0
    for frame_id, frame in source.read_frames(source.frame_ids()):
        assert frame.image_size == (1280, 704) and frame.rig.camera.dist_coeffs[0] < 0
        scan = frame.scan
        ego = np.median(scan.velocity_mps)  # highway: most returns are static
        is_moving = np.abs(scan.velocity_mps - ego) > 1.0
        hit = np.zeros(scan.num_points, bool)
        for box in frame.boxes:
            hit |= box.contains(scan.xyz_radar_m, 1.0)
        inside += int((hit & is_moving).sum())
        moving += int(is_moving.sum())
    assert moving > 40 and inside / moving > 0.5  # with the other elevation sign: 24 of 63 (and 0 with the other azimuth sign)
