"""read(write(x)) == x for every writer, over many random values."""

import json

import numpy as np
import pytest

from caal.geometry import make_transform
from caal.io.camera_info import camera_info_text, read_camera_info
from caal.io.extrinsics import ExtrinsicsRecord, PoseRecord, extrinsics_yaml_text, read_rig_calibration
from caal.io.kitti import kitti_calib_text, read_kitti_calib
from caal.io.labels import classes_json_text, pack_labels, read_label_file, write_label_file
from caal.io.masks import encode_masks_json, masks_from_entries
from caal.io.pointcloud2 import DATATYPES, CloudError, PointField, decode_fields, encode_fields
from caal.io.radar_csv import radar_csv_text, read_radar_csv
from caal.io.target import TargetSpec, read_target, target_text
from caal.labeling.classes import ClassMap
from caal.model import CameraModel, RadarScan

RNG = np.random.default_rng(42)


def random_transform(rng) -> np.ndarray:
    return make_transform(rng.normal(0, 1.5, 3), rng.uniform(-2, 2, 3))


def test_extrinsics_and_camera_round_trip_as_a_rig_calibration(tmp_path):
    for k in range(25):
        T = random_transform(RNG)
        A = RNG.normal(0, 1e-3, (6, 6))
        covariance = A @ A.T
        record = ExtrinsicsRecord(T, 1.5, 2.0, [PoseRecord("000", True, None, 1.2, 0.9, 10, 20, 3, 14), PoseRecord("001", False, "no reflector")], "ml", covariance)
        camera = CameraModel(np.array([[RNG.uniform(400, 2000), 0, RNG.uniform(300, 900)], [0, RNG.uniform(400, 2000), RNG.uniform(200, 600)], [0, 0, 1]]),
                             RNG.normal(0, 0.1, 5), 1920, 1080, f"cam{k}")
        folder = tmp_path / f"calib{k}"
        folder.mkdir()
        (folder / "extrinsics.yaml").write_text(extrinsics_yaml_text(record))
        (folder / "camera.yaml").write_text(camera_info_text(camera))
        rig = read_rig_calibration(folder)
        np.testing.assert_allclose(rig.T_cam_radar, T, atol=1e-11)
        np.testing.assert_allclose(rig.covariance, covariance, atol=1e-12)
        np.testing.assert_array_equal(rig.camera.camera_matrix, camera.camera_matrix)
        np.testing.assert_array_equal(rig.camera.dist_coeffs, camera.dist_coeffs)
        assert rig.camera.size == camera.size and rig.camera.name == camera.name


@pytest.mark.parametrize("model, count", [("plumb_bob", 5), ("rational_polynomial", 8), ("equidistant", 4)])
def test_camera_info_every_distortion_model(tmp_path, model, count):
    camera = CameraModel(np.array([[800.0, 0, 640], [0, 805, 360], [0, 0, 1]]), RNG.normal(0, 0.05, count), 1280, 720, "c", model)
    path = tmp_path / "camera.yaml"
    path.write_text(camera_info_text(camera))
    read = read_camera_info(path)
    assert read.distortion_model == model
    np.testing.assert_array_equal(read.dist_coeffs, camera.dist_coeffs)


def test_target_round_trip(tmp_path):
    target = TargetSpec((9, 6), 0.045, (0.5, 0.35), 0.012)
    (tmp_path / "t.yaml").write_text(target_text(target))
    assert read_target(tmp_path / "t.yaml") == target


def test_labels_round_trip(tmp_path):
    class_id = RNG.integers(0, 2**16, 1000).astype(np.uint16)
    instance_id = RNG.integers(0, 2**16, 1000).astype(np.uint16)
    write_label_file(tmp_path / "x.label", pack_labels(class_id, instance_id))
    read_class, read_instance = read_label_file(tmp_path / "x.label", 1000)
    np.testing.assert_array_equal(read_class, class_id)
    np.testing.assert_array_equal(read_instance, instance_id)
    assert (tmp_path / "x.label").stat().st_size == 4000
    names = ClassMap().names_by_id()
    assert {int(k): v for k, v in json.loads(classes_json_text(names)).items()} == names


def test_masks_round_trip():
    height, width = 97, 131
    masks = [(RNG.uniform(size=(height, width)) < p).astype(np.uint8) for p in (0.1, 0.5, 0.9)]
    entries = encode_masks_json(masks, [3, 7, 65535], ["car", "person", "truck"], [0.2, 0.9, 1.0])
    read = masks_from_entries(json.loads(json.dumps(entries)), (width, height))
    assert list(read.ids) == [3, 7, 65535] and read.labels == ["car", "person", "truck"] and read.size == (height, width)
    for j, mask in enumerate(masks):
        np.testing.assert_array_equal(read.decode(j), mask)
    u, v = RNG.integers(0, width, 500), RNG.integers(0, height, 500)
    np.testing.assert_array_equal(read.lookup(u, v), np.stack([m[v, u] > 0 for m in masks], axis=1))


def test_kitti_calib_round_trip(tmp_path):
    K = np.array([[1000.5, 0, 960.25], [0, 1001.5, 600.75], [0, 0, 1]])
    T = random_transform(RNG)
    (tmp_path / "calib.txt").write_text(kitti_calib_text(K, T))
    rows = read_kitti_calib(tmp_path / "calib.txt")
    np.testing.assert_allclose(rows["Tr_velo_to_cam"].reshape(3, 4), T[:3], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(rows["P2"].reshape(3, 4)[:, :3], K, rtol=1e-12)


@pytest.mark.parametrize("cartesian", [False, True])
def test_radar_csv_round_trip(tmp_path, cartesian):
    xyz = RNG.uniform([0.5, -30, -3], [80, 30, 5], (300, 3))
    scan = RadarScan.from_cartesian("1", 1, xyz, velocity_mps=RNG.normal(0, 3, 300), velocity_compensated_mps=RNG.normal(0, 1, 300),
                                    strength=RNG.normal(0, 8, 300), strength_kind="rcs_dbsm")
    path = tmp_path / "1.csv"
    path.write_text(radar_csv_text(scan, cartesian=cartesian))
    read = read_radar_csv(path)
    np.testing.assert_array_equal(read.xyz_radar_m if cartesian else read.spherical, scan.xyz_radar_m if cartesian else scan.spherical)
    for name in ("velocity_mps", "velocity_compensated_mps", "strength"):
        np.testing.assert_array_equal(getattr(read, name), getattr(scan, name))


@pytest.mark.parametrize("big_endian", [False, True])
def test_pointcloud2_every_datatype_padding_and_endianness(big_endian):
    count = 257
    datatypes = {f"f{code}": code for code in DATATYPES}
    columns = {}
    for name, code in datatypes.items():
        kind = np.dtype(DATATYPES[code])
        if kind.kind == "f":
            columns[name] = RNG.normal(0, 100, count)
        else:
            info = np.iinfo(kind)
            columns[name] = RNG.integers(max(info.min, -1000), min(info.max, 1000), count)
    fields, data, step = encode_fields(columns, datatypes, big_endian)
    decoded = decode_fields(fields, data, count, 1, step, step * count, big_endian)
    for name, code in datatypes.items():
        np.testing.assert_array_equal(decoded[name], columns[name].astype(DATATYPES[code]).astype(np.float64))
    # an organised cloud (height 2) with rows padded to row_step and a gap in every point record
    padded_step = step + 3
    width = 10
    records = np.frombuffer(data, np.uint8)[: 2 * width * step].reshape(2 * width, step)
    rows = np.zeros((2, width * padded_step + 5), np.uint8)
    rows[:, : width * padded_step].reshape(2, width, padded_step)[:, :, :step] = records.reshape(2, width, step)
    for payload in (rows.tobytes(), rows.tobytes()[:-5]):  # drivers may leave the last row unpadded
        decoded = decode_fields(fields, payload, width, 2, padded_step, width * padded_step + 5, big_endian)
        for name, code in datatypes.items():
            np.testing.assert_array_equal(decoded[name], columns[name][: 2 * width].astype(DATATYPES[code]).astype(np.float64))
    # only the fields asked for are read: a driver's extra field of an unknown type does not matter
    odd = fields + [PointField("odd", 0, 99)]
    assert set(decode_fields(odd, data, count, 1, step, step * count, big_endian, names=["f7"])) == {"f7"}


def test_pointcloud2_inconsistent_layouts_are_refused():
    fields = [PointField("x", 0, 7), PointField("y", 4, 7)]
    with pytest.raises(CloudError, match="does not fit"):
        decode_fields([PointField("x", 6, 7)], b"\0" * 80, 10, 1, 8, 80)
    with pytest.raises(CloudError, match="data holds 40 bytes; 1 rows of 10 points"):
        decode_fields(fields, b"\0" * 40, 10, 1, 8, 80)
    with pytest.raises(CloudError, match="unknown datatype 9"):
        decode_fields([PointField("x", 0, 9)], b"\0" * 80, 10, 1, 8, 80)
    with pytest.raises(CloudError, match="appears twice"):
        decode_fields([PointField("x", 0, 7), PointField("x", 4, 7)], b"\0" * 80, 10, 1, 8, 80)
