"""Fuzzed readers: whatever the bytes, each reader either reads them or raises CaalError; nothing else escapes.

The examples mix arbitrary bytes and text with inputs that are almost right (the real keys, headers and
layouts with wrong, missing, extra or non-finite values), which is where readers break. The number of
examples per reader comes from the Hypothesis profile: ``ci`` (default, about two minutes in all) or
``long`` (``HYPOTHESIS_PROFILE=long pytest tests/test_fuzz.py --hypothesis-show-statistics``).
"""

import json
import os
import tempfile
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import yaml

hypothesis = pytest.importorskip("hypothesis", reason="the test extra's hypothesis is not installed")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from caal.errors import CaalError  # noqa: E402

settings.register_profile("ci", max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True)
settings.register_profile("long", max_examples=5000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

WORK = Path(tempfile.mkdtemp(prefix="caal_fuzz_"))

numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=64), st.integers(-(2**70), 2**70), st.sampled_from([0, 1, -1, 1e308, -0.0])
)
tokens = st.one_of(numbers.map(str), st.sampled_from(["nan", "inf", "-inf", "", " ", "x", "1e", "0x10", "1,2", "--"]), st.text(max_size=6))
scalars = st.one_of(numbers, st.text(max_size=8), st.booleans(), st.none())
values = st.recursive(scalars, lambda inner: st.one_of(st.lists(inner, max_size=10), st.dictionaries(st.text(max_size=8), inner, max_size=4)), max_leaves=20)


def reads_or_caal_error(function, *args):
    try:
        function(*args)
    except CaalError:
        pass


def write(name: str, data) -> Path:
    path = WORK / name
    if isinstance(data, bytes):
        path.write_bytes(data)
    else:
        path.write_text(data, encoding="utf-8", errors="surrogatepass") if isinstance(data, str) else path.write_bytes(bytes(data))
    return path


# --- radar CSV ---------------------------------------------------------------------------------------

HEADERS = ["range_m", "azimuth_rad", "elevation_rad", "x_m", "y_m", "z_m", "velocity_mps", "velocity_compensated_mps", "rcs_dbsm", "power_db", "intensity", "note"]


@st.composite
def radar_csv(draw):
    if draw(st.booleans()):
        return draw(st.binary(max_size=300))
    header = draw(st.lists(st.sampled_from(HEADERS), min_size=0, max_size=8))
    rows = draw(st.lists(st.lists(tokens, min_size=0, max_size=len(header) + 2), max_size=8))
    return "\n".join([",".join(header)] + [",".join(row) for row in rows]) + draw(st.sampled_from(["", "\n", "\n\n"]))


@given(radar_csv())
def test_fuzz_radar_csv(data):
    from caal.io.radar_csv import read_radar_csv

    reads_or_caal_error(read_radar_csv, write("1700000000000000000.csv", data))


# --- KITTI calib -------------------------------------------------------------------------------------


@st.composite
def kitti_calib(draw):
    if draw(st.booleans()):
        return draw(st.binary(max_size=300))
    lines = []
    for _ in range(draw(st.integers(0, 8))):
        key = draw(st.sampled_from(["P2", "Tr_velo_to_cam", "R0_rect", "Tr_imu_to_velo", "", "P2 extra"]) | st.text(max_size=5))
        lines.append(f"{key}{draw(st.sampled_from([':', '', '::']))} {' '.join(draw(st.lists(tokens, max_size=14)))}")
    return "\n".join(lines)


@given(kitti_calib())
def test_fuzz_kitti_calib_through_the_vod_reader(data):
    from caal.sources.vod import VodSource

    root = WORK / "vod"
    (root / "velodyne").mkdir(parents=True, exist_ok=True)
    (root / "calib").mkdir(exist_ok=True)
    np.zeros((3, 7), "<f4").tofile(root / "velodyne" / "00000.bin")
    write("vod/calib/00000.txt", data)
    source = VodSource(root)
    for _, frame in source.read_frames(["00000"]):
        assert isinstance(frame, CaalError) or frame.num_points == 3


# --- camera_info YAML, target.yaml, extrinsics.yaml --------------------------------------------------

CAMERA_KEYS = ["image_width", "image_height", "camera_name", "camera_matrix", "distortion_model", "distortion_coefficients"]
TARGET_KEYS = ["pattern", "inner_corners", "square_size_m", "board_size_m", "reflector_offset_m"]


@st.composite
def yaml_mapping(draw, keys):
    if draw(st.integers(0, 4)) == 0:
        return draw(st.binary(max_size=200))
    data = {}
    for key in draw(st.lists(st.sampled_from(keys), max_size=len(keys) + 1)):
        data[key] = draw(values | st.fixed_dictionaries({"data": st.lists(numbers, max_size=12)}) | st.lists(numbers, max_size=10))
    return yaml.safe_dump(data) if draw(st.booleans()) else json.dumps(data, default=str)


@given(yaml_mapping(CAMERA_KEYS))
def test_fuzz_camera_info(data):
    from caal.io.camera_info import read_camera_info

    reads_or_caal_error(read_camera_info, write("camera.yaml", data))


@given(yaml_mapping(TARGET_KEYS))
def test_fuzz_target_yaml(data):
    from caal.io.target import read_target

    reads_or_caal_error(read_target, write("target.yaml", data))


@given(yaml_mapping(["T_cam_radar", "covariance", "method"]))
def test_fuzz_rig_calibration(data):
    from caal.io.extrinsics import read_rig_calibration

    (WORK / "rig").mkdir(exist_ok=True)
    write("rig/extrinsics.yaml", data)
    reads_or_caal_error(read_rig_calibration, WORK / "rig")


# --- masks JSON and RLE strings ----------------------------------------------------------------------

RLE_ALPHABET = "".join(chr(48 + k) for k in range(64))


@st.composite
def masks_json(draw):
    if draw(st.integers(0, 5)) == 0:
        return draw(st.binary(max_size=200))
    entries = []
    for _ in range(draw(st.integers(0, 4))):
        entry = {}
        for key in draw(st.lists(st.sampled_from(["id", "label", "score", "segmentation"]), max_size=5)):
            if key == "segmentation" and draw(st.booleans()):
                entry[key] = {"size": draw(st.lists(st.integers(-2, 40), max_size=3)), "counts": draw(st.text(RLE_ALPHABET, max_size=20) | st.lists(st.integers(-5, 500), max_size=8))}
            else:
                entry[key] = draw(values)
        entries.append(entry)
    return json.dumps(entries if draw(st.integers(0, 6)) else {"x": entries}, default=str)


@given(masks_json())
def test_fuzz_masks_json(data):
    from caal.io.masks import read_masks_json

    path = write("m.json", data)
    try:
        masks = read_masks_json(path)
    except CaalError:
        return
    if len(masks) and masks.size[0] * masks.size[1]:  # what reads must also look up and decode
        masks.lookup(np.zeros(1, int), np.zeros(1, int))
        masks.decode(0)


@given(st.text(max_size=40))
def test_fuzz_rle_strings(counts):
    from caal.io.masks import rle_string_to_counts

    try:
        rle_string_to_counts(counts)
    except (ValueError, UnicodeEncodeError):
        pass  # documented: read_masks_json turns these into CaalError naming the instance


# --- .bin point files --------------------------------------------------------------------------------


@given(st.binary(max_size=400) | st.lists(st.floats(width=32), max_size=40).map(lambda v: np.array(v, "<f4").tobytes()))
def test_fuzz_point_files(data):
    from caal.sources.vod import Tj4dSource, VodSource

    root = WORK / "bin"
    (root / "velodyne").mkdir(parents=True, exist_ok=True)
    (root / "calib").mkdir(exist_ok=True)
    (root / "calib" / "00000.txt").write_text("P2: 1000 0 960 0 0 1000 600 0 0 0 1 0\nTr_velo_to_cam: 0 -1 0 0 0 0 -1 0 1 0 0 0\n")
    write("bin/velodyne/00000.bin", data)
    for cls in (VodSource, Tj4dSource):
        for _, frame in cls(root).read_frames(["00000"]):
            assert isinstance(frame, CaalError) or np.all(np.isfinite(frame.scan.xyz_radar_m))


# --- PNG instance maps -------------------------------------------------------------------------------


@st.composite
def png_bytes(draw):
    import cv2

    if draw(st.booleans()):
        return draw(st.binary(max_size=200))
    shape = (draw(st.integers(1, 12)), draw(st.integers(1, 12))) + draw(st.sampled_from([(), (3,), (4,)]))
    dtype = draw(st.sampled_from([np.uint8, np.uint16]))
    array = np.array(draw(st.lists(st.integers(0, 300), min_size=int(np.prod(shape)), max_size=int(np.prod(shape))))).reshape(shape).astype(dtype)
    return cv2.imencode(".png", array)[1].tobytes()


@given(png_bytes(), masks_json(), st.sampled_from([None, (12, 12), (5, 7)]))
def test_fuzz_png_instance_maps(png, listing, size):
    from caal.io.masks import read_masks_png

    reads_or_caal_error(read_masks_png, write("m.png", png), write("m2.json", listing), size)


# --- PointCloud2 messages ----------------------------------------------------------------------------

FIELD_NAMES = ["x", "y", "z", "v", "r", "RCS", "azimuth", "elevation", "doppler", "power", "intensity", "rcs", "radial_speed"]


@st.composite
def pointcloud2(draw):
    fields = [
        SimpleNamespace(name=draw(st.sampled_from(FIELD_NAMES)), offset=draw(st.integers(-2, 40)), datatype=draw(st.integers(0, 10)), count=draw(st.integers(0, 3)))
        for _ in range(draw(st.integers(0, 9)))
    ]
    width, height = draw(st.integers(0, 6)), draw(st.integers(0, 3))
    point_step = draw(st.integers(0, 48))
    row_step = draw(st.integers(0, 300))
    data = np.frombuffer(draw(st.binary(max_size=600)), np.uint8)
    stamp = SimpleNamespace(sec=draw(st.integers(0, 2**31 - 1)), nanosec=draw(st.integers(0, 999_999_999)))
    return SimpleNamespace(header=SimpleNamespace(stamp=stamp, frame_id="radar"), fields=fields, width=width, height=height, point_step=point_step,
                           row_step=row_step, data=data, is_bigendian=draw(st.booleans()))


@given(pointcloud2(), st.sampled_from([None, "ars548", "smartmicro", "oculii", "ti-mmwave"]))
def test_fuzz_pointcloud2(msg, preset):
    from caal.io.radar_layouts import resolve_layout
    from caal.io.ros_messages import CLOUD_TYPE, radar_field_names, scan_from_message

    try:
        layout = resolve_layout(radar_field_names(msg, CLOUD_TYPE), preset)
        scan_from_message(msg, CLOUD_TYPE, layout, "fuzz")
    except CaalError:
        pass
