"""ROS bags end to end: bags written with the rosbags writers in all three storages (ROS 1, ROS 2 sqlite3,
ROS 2 mcap) and every radar preset, then calibrated and labeled; and the bad-input policy for bags."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml

from caal.calibration.pipeline import calibrate
from caal.cli import main
from caal.config import CalibrationConfig
from caal.errors import CaalError
from caal.geometry import rotation_angle_deg
from caal.io.camera_info import read_camera_info
from caal.io.rosbag_writer import BagWriter, as_published
from caal.io.target import TargetSpec, write_target
from caal.model import CameraModel, RadarScan
from caal.sim.bags import CAMERA_INFO_TOPIC, IMAGE_TOPIC, RADAR_TOPIC, simulate_calibration_bag, simulate_labeling_bag, truth_paths
from caal.sim.calibration_session import SessionSpec
from caal.sim.labeling_scene import LabelingSceneSpec
from caal.sim.recording import Recording, RecordingSpec, encode_jpeg
from caal.sim.rig import CameraSpec
from caal.sources import open_source
from caal.sources.base import SourceOptions

#: a small camera and a board with 60 mm squares: the same pixels per square as the default rig, 4x fewer pixels
SMALL_CAMERA = CameraSpec(width_px=960, height_px=540)
BIG_SQUARES = TargetSpec((7, 4), 0.06, (0.6, 0.42))
STORAGES = ["rec.bag", "rec.db3", "rec.mcap", "rec_folder"]  # ROS 1, bare sqlite3, bare mcap, ROS 2 folder (sqlite3)


@pytest.fixture(scope="module")
def recording():
    """A 6-pose continuous recording, rendered once (JPEG-encoded) and written into several bags."""
    spec = RecordingSpec(SessionSpec(num_poses=6, target=BIG_SQUARES, camera=SMALL_CAMERA), hold_s=0.5, move_s=0.3)
    rec = Recording(11, spec)
    events = [replace(e, jpeg=encode_jpeg(e.image_bgr, 90), image_bgr=None) if e.kind == "image" else e for e in rec.events()]
    return rec, events


def _write(recording, path: Path, preset: str) -> dict:
    rec, events = recording
    simulate_calibration_bag(path, None, rec.seed, rec.spec, preset, False, recording=rec, events=events)
    return yaml.safe_load(truth_paths(path)[0].read_text())


@pytest.mark.parametrize(
    "name, preset", [("rec.bag", "ars548"), ("rec.db3", "smartmicro"), ("rec.mcap", "oculii"), ("rec_folder", "ti-mmwave"), ("rec2.mcap", "radar-msgs")]
)
def test_calibrate_a_continuous_recording_from_a_bag(recording, tmp_path, name, preset):
    truth = _write(recording, tmp_path / name, preset)
    config = CalibrationConfig()
    config.radar.use_doppler = preset != "ti-mmwave"  # its point cloud has no Doppler
    source = open_source(tmp_path / name, None, SourceOptions(target=BIG_SQUARES))
    assert source.name == "bag" and source.radar_layout().name == preset
    result = calibrate(source, config, progress=False)
    # every still pose found, and only those: windows inside the true holds
    poses = [o.pose for o in result.observations]
    assert len(poses) == len(truth["poses"])
    for pose, true in zip(poses, truth["poses"]):
        assert pose.found and true["start_ns"] - 40e6 <= pose.start_ns and pose.end_ns <= true["end_ns"] + 40e6
        assert len(pose.images) == 10 and len(pose.scans) >= 5  # windows.images_per_window of the hold's 15
    assert len(result.used) == len(poses)
    T_true = np.array(truth["T_cam_radar"])
    assert rotation_angle_deg(T_true[:3, :3], result.T_cam_radar[:3, :3]) < 1.5
    assert np.linalg.norm(T_true[:3, 3] - result.T_cam_radar[:3, 3]) < 0.08


def test_calibrate_cli_contract_line(recording, tmp_path, capsys):
    """caal calibrate BAG --image-topic T --radar-topic T --camera-info-topic T --target target.yaml --out CALIB"""
    truth = _write(recording, tmp_path / "rec.bag", "ars548")
    write_target(tmp_path / "target.yaml", BIG_SQUARES)
    out = tmp_path / "calib"
    code = main(["calibrate", str(tmp_path / "rec.bag"), "--image-topic", IMAGE_TOPIC, "--radar-topic", RADAR_TOPIC,
                 "--camera-info-topic", CAMERA_INFO_TOPIC, "--target", str(tmp_path / "target.yaml"), "--out", str(out), "--quiet"])
    printed = capsys.readouterr().out
    assert code == 0
    assert f"found {len(truth['poses'])} still windows" in printed
    data = yaml.safe_load((out / "extrinsics.yaml").read_text())
    assert all(p["used"] and p["images"] == 10 for p in data["poses"])
    camera = yaml.safe_load((out / "camera.yaml").read_text())
    assert camera["image_width"] == SMALL_CAMERA.width_px  # the CameraInfo topic's intrinsics, written beside
    # the same frames as a folder give the same calibration
    rec, events = recording
    simulate_calibration_bag(tmp_path / "again.bag", tmp_path / "folder", rec.seed, rec.spec, "ars548", False, recording=rec, events=events)
    assert main(["calibrate", str(tmp_path / "folder"), "--out", str(tmp_path / "calib_folder"), "--quiet"]) == 0
    folder = yaml.safe_load((tmp_path / "calib_folder" / "extrinsics.yaml").read_text())
    np.testing.assert_allclose(folder["T_cam_radar"], data["T_cam_radar"], atol=1e-12)


def test_radar_without_doppler_needs_the_flag(recording, tmp_path, capsys):
    _write(recording, tmp_path / "ti.bag", "ti-mmwave")
    code = main(["calibrate", str(tmp_path / "ti.bag"), "--out", str(tmp_path / "out"), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "no Doppler velocity" in err[0] and "radar.use_doppler=false" in err[0]
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("name, preset", [("drive.bag", "ars548"), ("drive.db3", "smartmicro"), ("drive.mcap", "oculii"), ("drive_folder", "ti-mmwave"), ("drive2.bag", "radar-msgs")])
def test_label_a_bag_like_the_same_frames_in_a_folder(tmp_path, name, preset, capsys):
    bag, sim = tmp_path / name, tmp_path / "sim"
    simulate_labeling_bag(bag, sim, 5, LabelingSceneSpec(num_frames=26), preset, progress=False)
    common = ["--calibration", str(sim / "calibration"), "--masks", str(sim / "masks"), "--quiet"]
    assert main(["label", str(bag), "--image-topic", IMAGE_TOPIC, "--radar-topic", RADAR_TOPIC, "--out", str(tmp_path / "from_bag")] + common) == 0
    assert "25 radar scans paired with an image" in capsys.readouterr().out  # the 25th is 60 ms from its image
    assert main(["label", str(sim), "--out", str(tmp_path / "from_folder")] + common) == 0
    from_bag = sorted(p.name for p in (tmp_path / "from_bag").glob("*.label"))
    assert len(from_bag) == 25 and from_bag == sorted(p.name for p in (tmp_path / "from_folder").glob("*.label"))
    for label in from_bag:
        assert (tmp_path / "from_bag" / label).read_bytes() == (tmp_path / "from_folder" / label).read_bytes()
    # and they are good labels
    capsys.readouterr()
    assert main(["evaluate", str(bag), "--calibration", str(sim / "calibration"), "--pred", str(tmp_path / "from_bag"), "--truth", str(sim / "truth"), "--masks", str(sim / "masks")]) == 0
    pa = float(capsys.readouterr().out.split("PA ")[1].split(" %")[0])
    assert pa > 85.0


# --- bad input ------------------------------------------------------------------------------------------


def _tiny_bag(path: Path, fields=("x", "y", "z", "v", "r", "RCS", "azimuth", "elevation"), stamps=(1, 2, 3), camera_matrix=None, corrupt_radar_at=None,
              bad_image_at=None, zero_stamps=False):
    """A bag of three radar scans (ars548 layout unless ``fields`` says otherwise), three JPEGs and a CameraInfo.

    Scan k has header stamp 1e18 + stamps[k] 1e8 (0 with ``zero_stamps``) and log time 1e18 + k 1e8; its image
    2 ms later in header stamps (0 too), 1 ns later in log time."""
    import cv2

    rng = np.random.default_rng(0)
    K = np.array([[400.0, 0, 160], [0, 400.0, 120], [0, 0, 1]]) if camera_matrix is None else camera_matrix
    camera = CameraModel(K, np.zeros(5), 320, 240)
    with BagWriter(path) as writer:
        writer.camera_info(CAMERA_INFO_TOPIC, 10**18, camera)
        for k, second in enumerate(stamps):
            stamp = 0 if zero_stamps else 10**18 + second * 10**8
            scan = RadarScan.from_cartesian(str(stamp), stamp, rng.uniform([4, -2, -1], [10, 2, 1], (20, 3)), velocity_mps=np.zeros(20), strength=np.full(20, 10.0), strength_kind="rcs_dbsm")
            if fields[0] != "x":  # a driver caal has no preset for
                from caal.io.pointcloud2 import encode_fields

                columns = {name: scan.xyz_radar_m[:, i % 3] for i, name in enumerate(fields)}
                dtypes = {name: 7 for name in fields}
                point_fields, data, step = encode_fields(columns, dtypes)
                types = writer.typestore.types
                message = types["sensor_msgs/msg/PointCloud2"](
                    header=writer._header(stamp, "radar"), height=1, width=20,
                    fields=[types["sensor_msgs/msg/PointField"](name=f.name, offset=f.offset, datatype=f.datatype, count=1) for f in point_fields],
                    is_bigendian=False, point_step=step, row_step=step * 20, data=np.frombuffer(data, np.uint8), is_dense=True)
                writer._write(RADAR_TOPIC, "sensor_msgs/msg/PointCloud2", message, 10**18 + k * 10**8)
            elif corrupt_radar_at == k:
                writer.write_raw(RADAR_TOPIC, "sensor_msgs/msg/PointCloud2", b"\x00\x01\x00\x00garbage", 10**18 + k * 10**8)
            else:
                writer.scan(RADAR_TOPIC, scan, "ars548", log_time_ns=10**18 + k * 10**8)
            # smooth noise: every image differs, and no board search drowns in a saddle at every pixel (3 s an image)
            blobs = cv2.resize(rng.integers(0, 255, (24, 32, 3), dtype=np.uint8), (320, 240), interpolation=cv2.INTER_LINEAR)
            ok, jpeg = cv2.imencode(".jpg", blobs)
            writer.image(IMAGE_TOPIC, 0 if zero_stamps else stamp + 2_000_000, jpeg=b"not a jpeg" if bad_image_at == k else jpeg.tobytes(), log_time_ns=10**18 + k * 10**8 + 1)
    return camera


def _empty(folder: Path) -> Path:
    folder.mkdir()
    return folder


def _hand_calibration(folder: Path) -> Path:
    """A hand-written rig calibration: extrinsics.yaml with T_cam_radar only, no camera.yaml."""
    calib = folder / "calib"
    calib.mkdir()
    (calib / "extrinsics.yaml").write_text("T_cam_radar: [[0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0], [0, 0, 0, 1]]\n")
    return calib


def _assert_one_line(capsys, code, *needles):
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("caal: error: "), err
    for needle in needles:
        assert needle in err[0], err[0]


def test_missing_topic_lists_the_topics(tmp_path, capsys):
    _tiny_bag(tmp_path / "b.mcap")
    code = main(["label", str(tmp_path / "b.mcap"), "--radar-topic", "/nope", "--calibration", str(_hand_calibration(tmp_path)), "--masks", str(_empty(tmp_path / "masks")), "--out", str(tmp_path / "o")])
    _assert_one_line(capsys, code, "no topic /nope", RADAR_TOPIC, IMAGE_TOPIC, CAMERA_INFO_TOPIC)


def test_fields_that_match_no_preset_are_listed(tmp_path, capsys):
    _tiny_bag(tmp_path / "b.bag", fields=("px", "py", "pz"))
    code = main(["calibrate", str(tmp_path / "b.bag"), "--out", str(tmp_path / "o")])
    _assert_one_line(capsys, code, "px, py, pz", "match no preset", "--radar-fields")
    # the generic mapping reads them
    source = open_source(tmp_path / "b.bag", None, SourceOptions(radar_fields="x=px,y=py,z=pz"))
    scans = list(source.scans())
    assert len(scans) == 3 and scans[0].num_points == 20 and scans[0].velocity_mps is None


def test_zero_camera_matrix(tmp_path, capsys):
    _tiny_bag(tmp_path / "b.db3", camera_matrix=np.zeros((3, 3)))
    code = main(["calibrate", str(tmp_path / "b.db3"), "--out", str(tmp_path / "o")])
    _assert_one_line(capsys, code, CAMERA_INFO_TOPIC, "all-zero K")


@pytest.mark.parametrize("stamps, word", [((1, 2, 2), "repeats"), ((1, 3, 2), "runs backwards"), ((0, 0, 0), "all 0")])
def test_header_stamps_that_cannot_be_frame_ids(tmp_path, capsys, stamps, word):
    """--stamps header refuses them in one line; the default (auto) takes the log time instead and says so."""
    _tiny_bag(tmp_path / "b.bag", stamps=stamps, zero_stamps=stamps == (0, 0, 0))
    args = ["label", str(tmp_path / "b.bag"), "--calibration", str(_hand_calibration(tmp_path)), "--masks", str(_empty(tmp_path / "masks"))]
    code = main(args + ["--out", str(tmp_path / "o"), "--stamps", "header"])
    _assert_one_line(capsys, code, RADAR_TOPIC, word, "--stamps log")
    source = open_source(tmp_path / "b.bag", None, SourceOptions())
    # the log times _tiny_bag wrote: radar k at 1e18 + k 1e8, image k 1 ns later
    assert source.scan_stamps().tolist() == [10**18 + k * 10**8 for k in range(3)]
    assert [s.frame_id for s in source.scans()] == [str(10**18 + k * 10**8) for k in range(3)]
    images = source.image_stamps().tolist()  # the images' header stamps have the same fault
    assert images == [10**18 + k * 10**8 + 1 for k in range(3)]
    assert [i.frame_id for i in source.images()] == [str(s) for s in images]
    assert len(source.notes) == 2 and all(word in note and "log time" in note for note in source.notes), source.notes
    assert RADAR_TOPIC in source.notes[0] and IMAGE_TOPIC in source.notes[1]


def test_stamps_option_per_kind(tmp_path):
    _tiny_bag(tmp_path / "b.mcap")
    header = [10**18 + s * 10**8 for s in (1, 2, 3)]
    log = [10**18 + k * 10**8 for k in range(3)]
    both = open_source(tmp_path / "b.mcap", None, SourceOptions(stamps="log"))
    assert both.scan_stamps().tolist() == log and both.image_stamps().tolist() == [t + 1 for t in log]
    radar = open_source(tmp_path / "b.mcap", None, SourceOptions(stamps="radar=log,image=header"))
    assert radar.scan_stamps().tolist() == log and radar.image_stamps().tolist() == [t + 2_000_000 for t in header]
    auto = open_source(tmp_path / "b.mcap", None, SourceOptions())
    assert auto.scan_stamps().tolist() == header and auto.notes == []  # 100 ms from the log time: header stamps kept
    with pytest.raises(CaalError, match="--stamps"):
        open_source(tmp_path / "b.mcap", None, SourceOptions(stamps="radar=lag")).scan_stamps()


def test_no_still_window(tmp_path, capsys):
    _tiny_bag(tmp_path / "b.mcap")  # three images of different noise, 100 ms apart: nothing is still
    code = main(["calibrate", str(tmp_path / "b.mcap"), "--out", str(tmp_path / "o")])
    _assert_one_line(capsys, code, "no still window found", "poses.csv")


def test_a_corrupt_message_is_skipped_and_reported(tmp_path):
    _tiny_bag(tmp_path / "b.bag", corrupt_radar_at=1, bad_image_at=2)
    source = open_source(tmp_path / "b.bag", None, SourceOptions())
    assert len(source.scan_stamps()) == 2  # the corrupt scan is left out, the others read
    assert len(source.skipped) == 1 and RADAR_TOPIC in source.skipped[0] and "cannot be decoded" in source.skipped[0]
    assert len(source.image_stamps()) == 2 and len(list(source.images())) == 2  # the image whose header is not an image too
    assert len(source.skipped) == 2 and IMAGE_TOPIC in source.skipped[1] and "image header cannot be read" in source.skipped[1]


def test_labeling_reports_skipped_messages_and_labels_the_rest(tmp_path, capsys):
    camera = _tiny_bag(tmp_path / "b.bag", corrupt_radar_at=1)
    calib = _hand_calibration(tmp_path)
    masks = tmp_path / "masks"
    masks.mkdir()
    source = open_source(tmp_path / "b.bag", None, SourceOptions())
    for stamp in source.image_stamps():
        (masks / f"{stamp}.json").write_text("[]")
    code = main(["label", str(tmp_path / "b.bag"), "--calibration", str(calib), "--masks", str(masks), "--out", str(tmp_path / "o"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and "skipped message" in err and "1 messages could not be read" in err
    assert len(list((tmp_path / "o").glob("*.label"))) == 2
    assert camera.width_px == 320


def _custom_radar_types(root: Path):
    """A radar package's .msg files under ``root`` (my_radar/msg/Detection.msg, Detections.msg), and a typestore knowing them."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    msg_dir = root / "my_radar" / "msg"
    msg_dir.mkdir(parents=True)
    (msg_dir / "Detection.msg").write_text("float32 x\nfloat32 y\nfloat32 z\nfloat32 v\nfloat32 rcs\n")
    (msg_dir / "Detections.msg").write_text("std_msgs/Header header\nmy_radar/Detection[] detections\n")
    typestore = get_typestore(Stores.ROS2_HUMBLE)
    for name in ("Detection", "Detections"):
        typestore.register(get_types_from_msg((msg_dir / f"{name}.msg").read_text(), f"my_radar/msg/{name}"))
    return typestore


def test_custom_message_type_from_msg_text(tmp_path, capsys):
    """A radar with its own message type, in a ROS 2 bag that carries no definitions: --msg gives them."""
    import sqlite3

    from rosbags.rosbag2 import Writer

    typestore = _custom_radar_types(tmp_path / "msgs")
    types = typestore.types
    with Writer(tmp_path / "bag", version=9) as writer:
        connection = writer.add_connection("/radar", "my_radar/msg/Detections", typestore=typestore)
        for k in range(3):
            header = types["std_msgs/msg/Header"](stamp=types["builtin_interfaces/msg/Time"](sec=100 + k, nanosec=0), frame_id="radar")
            detections = [types["my_radar/msg/Detection"](x=5.0 + i, y=0.1 * i, z=0.2, v=-0.5, rcs=10.0 + i) for i in range(4)]
            writer.write(connection, (100 + k) * 10**9, typestore.serialize_cdr(types["my_radar/msg/Detections"](header=header, detections=detections), "my_radar/msg/Detections"))
    database = sqlite3.connect(tmp_path / "bag" / "bag.db3")
    database.execute("delete from message_definitions")  # as an older recorder leaves it
    database.commit()
    database.close()
    options = dict(radar_topic="/radar", radar_fields="x=x,y=y,z=z,velocity=v,rcs=rcs")
    with pytest.raises(CaalError, match="--msg <package>/msg/Detections.msg"):
        list(open_source(tmp_path / "bag", None, SourceOptions(**options)).scans())
    scans = list(open_source(tmp_path / "bag", None, SourceOptions(**options, msg_paths=[tmp_path / "msgs"])).scans())
    assert [s.stamp_ns for s in scans] == [100 * 10**9, 101 * 10**9, 102 * 10**9]
    np.testing.assert_allclose(scans[0].xyz_radar_m[:, 0], [5, 6, 7, 8])
    np.testing.assert_allclose(scans[0].velocity_mps, -0.5)
    np.testing.assert_allclose(scans[0].strength, [10, 11, 12, 13])


@pytest.mark.parametrize("name", ["s.bag", "s.db3", "s.mcap", "s_folder"])
@pytest.mark.parametrize("preset", ["ars548", "smartmicro", "oculii", "ti-mmwave", "radar-msgs"])
def test_every_storage_and_preset_round_trips(tmp_path, name, preset):
    """read(write(scan)) is the scan as the preset's field types carry it, in every storage."""
    rng = np.random.default_rng(1)
    scans = []
    with BagWriter(tmp_path / name) as writer:
        for k in range(3):
            stamp = 10**18 + k * 66_666_667
            scan = RadarScan.from_cartesian(str(stamp), stamp, rng.uniform([1, -10, -2], [60, 10, 4], (40, 3)), velocity_mps=rng.normal(0, 5, 40),
                                            strength=rng.normal(0, 10, 40), strength_kind="rcs_dbsm")
            writer.scan(RADAR_TOPIC, scan, preset)
            scans.append(scan)
    source = open_source(tmp_path / name, None, SourceOptions())
    assert source.radar_layout().name == preset  # detected from the field names
    read = list(source.scans())
    assert [s.stamp_ns for s in read] == [s.stamp_ns for s in scans]
    for got, sent in zip(read, scans):
        expected = as_published(sent, preset)
        np.testing.assert_array_equal(got.xyz_radar_m, expected.xyz_radar_m)
        np.testing.assert_allclose(got.xyz_radar_m, sent.xyz_radar_m, atol=1e-5 * 60)  # float32
        if preset == "ti-mmwave":
            assert got.velocity_mps is None  # no Doppler in that layout
        else:
            np.testing.assert_allclose(got.velocity_mps, sent.velocity_mps, atol=1e-5 * 20)


def test_label_without_calibration_writes_nothing(tmp_path, capsys):
    _tiny_bag(tmp_path / "b.mcap")
    (tmp_path / "masks").mkdir()
    code = main(["label", str(tmp_path / "b.mcap"), "--masks", str(tmp_path / "masks"), "--out", str(tmp_path / "out")])
    _assert_one_line(capsys, code, "needs the rig's calibration", "--calibration")
    assert not (tmp_path / "out").exists()


def test_two_camera_info_topics_need_a_name(tmp_path, capsys):
    camera = _tiny_bag(tmp_path / "b.bag")
    with BagWriter(tmp_path / "c.bag") as writer:  # the same bag with a second camera
        for topic in (CAMERA_INFO_TOPIC, "/other/camera_info"):
            writer.camera_info(topic, 10**18, camera)
    source = open_source(tmp_path / "c.bag")
    with pytest.raises(CaalError, match="--camera-info-topic is needed: the bag has 2 CameraInfo topics"):
        source.camera()
    named = open_source(tmp_path / "c.bag", None, SourceOptions(camera_info_topic="/other/camera_info"))
    assert named.camera().size == camera.size


def test_an_empty_first_scan_and_the_layout_of_the_next(tmp_path):
    rng = np.random.default_rng(0)
    with BagWriter(tmp_path / "r.db3") as writer:
        for k, count in enumerate((0, 12, 0, 7)):
            stamp = 10**18 + k * 10**8
            writer.scan(RADAR_TOPIC, RadarScan.from_cartesian(str(stamp), stamp, rng.uniform(2, 9, (count, 3)), velocity_mps=np.zeros(count),
                                                              strength=np.zeros(count), strength_kind="rcs_dbsm"), "radar-msgs")
    source = open_source(tmp_path / "r.db3")
    assert [s.num_points for s in source.scans()] == [0, 12, 0, 7] and source.radar_layout().name == "radar-msgs"
    assert not source.skipped


def test_poses_csv_for_a_bag(recording, tmp_path):
    truth = _write(recording, tmp_path / "rec.mcap", "ars548")
    poses = tmp_path / "poses.csv"
    poses.write_text("pose_id,start_ns,end_ns\n" + "".join(f"p{k},{p['start_ns']},{p['end_ns']}\n" for k, p in enumerate(truth["poses"][:5])))
    result = calibrate(open_source(tmp_path / "rec.mcap", None, SourceOptions(target=BIG_SQUARES, poses=poses)), progress=False)
    assert [o.pose.pose_id for o in result.observations] == ["p0", "p1", "p2", "p3", "p4"] and not result.observations[0].pose.found
    assert len(result.used) == 5


def test_a_camera_model_of_another_size_is_refused_per_frame(tmp_path):
    bag, sim = tmp_path / "d.bag", tmp_path / "sim"
    simulate_labeling_bag(bag, sim, 2, LabelingSceneSpec(num_frames=3), progress=False)
    text = (sim / "calibration" / "camera.yaml").read_text().replace("image_width: 1936", "image_width: 1920")
    (sim / "calibration" / "camera.yaml").write_text(text)
    from caal.io.extrinsics import read_rig_calibration
    from caal.labeling.batch import label_dataset
    from caal.labeling.methods import LABELING_METHODS

    source = open_source(bag, None, SourceOptions(calibration=read_rig_calibration(sim / "calibration")))
    report = label_dataset(source, sim / "masks", tmp_path / "out", LABELING_METHODS.get("paper")().config(), progress=False)
    assert not report.done and len(report.failed) == 3
    assert all("the camera model is 1920x1216 but the image is 1936x1216" in reason for reason in report.failed.values())


def test_msg_types_are_added_to_a_bag_that_defines_others(tmp_path):
    """A recorder without the radar's package stores the standard types' definitions but not the radar's."""
    import sqlite3

    from rosbags.rosbag2 import Writer

    typestore = _custom_radar_types(tmp_path / "msgs")
    types = typestore.types
    with Writer(tmp_path / "bag", version=9) as writer:
        radar = writer.add_connection("/radar", "my_radar/msg/Detections", typestore=typestore)
        info = writer.add_connection("/camera/camera_info", "sensor_msgs/msg/CameraInfo", typestore=typestore)
        header = types["std_msgs/msg/Header"](stamp=types["builtin_interfaces/msg/Time"](sec=100, nanosec=0), frame_id="radar")
        detections = [types["my_radar/msg/Detection"](x=5.0, y=0.0, z=0.2, v=0.0, rcs=10.0)]
        writer.write(radar, 100 * 10**9, typestore.serialize_cdr(types["my_radar/msg/Detections"](header=header, detections=detections), "my_radar/msg/Detections"))
        roi = types["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        camera_info = types["sensor_msgs/msg/CameraInfo"](header=header, height=480, width=640, distortion_model="plumb_bob", d=np.zeros(5),
                                                          k=np.array([500.0, 0, 320, 0, 500, 240, 0, 0, 1]), r=np.eye(3).ravel(), p=np.zeros(12),
                                                          binning_x=0, binning_y=0, roi=roi)
        writer.write(info, 100 * 10**9, typestore.serialize_cdr(camera_info, "sensor_msgs/msg/CameraInfo"))
    database = sqlite3.connect(tmp_path / "bag" / "bag.db3")
    database.execute("delete from message_definitions where topic_type like 'my_radar%'")
    database.commit()
    database.close()
    options = dict(radar_topic="/radar", radar_fields="x=x,y=y,z=z,velocity=v,rcs=rcs")
    with pytest.raises(CaalError, match="--msg"):
        list(open_source(tmp_path / "bag", None, SourceOptions(**options)).scans())
    source = open_source(tmp_path / "bag", None, SourceOptions(**options, msg_paths=[tmp_path / "msgs"]))
    assert [s.num_points for s in source.scans()] == [1] and source.camera().size == (640, 480)


def test_intrinsics_from_a_bag(recording, tmp_path, capsys):
    """caal intrinsics BAG --image-topic T --target target.yaml --out camera.yaml: the bag's own CameraInfo is the truth."""
    _write(recording, tmp_path / "rec.mcap", "oculii")
    write_target(tmp_path / "target.yaml", BIG_SQUARES)
    out = tmp_path / "cam" / "camera.yaml"
    assert main(["intrinsics", str(tmp_path / "rec.mcap"), "--image-topic", IMAGE_TOPIC, "--target", str(tmp_path / "target.yaml"),
                 "--out", str(out), "--quiet", "--max-images", "30"]) == 0
    printed = capsys.readouterr().out
    found = int(printed.split("board found in ")[1].split(" of ")[0])
    assert found >= 6
    fitted = read_camera_info(out)
    truth = open_source(tmp_path / "rec.mcap", None, SourceOptions()).require_camera()
    for k, name in enumerate(("fx", "fy", "cx", "cy")):
        assert fitted.intrinsics_sigma[name] < 0.05 * truth.parameters[0], name
        assert abs(fitted.parameters[k] - truth.parameters[k]) < 4 * fitted.intrinsics_sigma[name], name


def test_a_throttled_camera_uses_every_hold(tmp_path):
    # 3 Hz during holds and carries (a throttled topic): a found window's first or last image may catch the
    # board arriving or leaving; that image is dropped, not the pose (seed 7 has two such windows)
    spec = RecordingSpec(SessionSpec(num_poses=6, target=BIG_SQUARES, camera=replace(SMALL_CAMERA, frame_rate_hz=3.0)), hold_s=1.7, move_s=2.7,
                         blur_sigma_px=(0.6, 1.2), noise_scale=(0.7, 1.6), distractors=2)
    rec = Recording(7, spec)
    simulate_calibration_bag(tmp_path / "rec.bag", None, rec.seed, rec.spec, "ars548", False, recording=rec)
    truth = yaml.safe_load(truth_paths(tmp_path / "rec.bag")[0].read_text())
    result = calibrate(open_source(tmp_path / "rec.bag", None, SourceOptions(target=BIG_SQUARES)), CalibrationConfig(), progress=False)
    assert len(result.used) == len(truth["poses"]) == 6
    trimmed = 0
    for planned, obs, true in zip(result.session.poses, result.observations, truth["poses"]):
        dropped = {i.stamp_ns for i in planned.images} - {i.stamp_ns for i in obs.pose.images}
        assert len(dropped) == obs.images_moving
        trimmed += obs.images_moving
        # only images outside the true hold were dropped, and the scans follow the images kept: inside their span,
        # or up to halfway to the nearest images outside it (the edge scans)
        assert all(not true["start_ns"] <= s <= true["end_ns"] for s in dropped)
        first, last = obs.pose.images[0].stamp_ns, obs.pose.images[-1].stamp_ns
        beyond = [s.stamp_ns for s in obs.pose.scans if not first <= s.stamp_ns <= last]
        assert len(beyond) == obs.edge_scans_kept
        low, high = obs.pose.edges_ns  # None at the stream's ends: the planning's settle_s beyond the span
        low, high = first - 0.15e9 if low is None else (low + first) / 2, last + 0.15e9 if high is None else (last + high) / 2
        assert all(low <= s <= high for s in beyond)
    assert sum(obs.edge_scans_kept for obs in result.observations) >= 1
    assert trimmed >= 1
    T_true = np.array(truth["T_cam_radar"])
    assert rotation_angle_deg(T_true[:3, :3], result.T_cam_radar[:3, :3]) < 0.5


@pytest.mark.parametrize("name", ["b.bag", "b.mcap"])
def test_a_bag_is_opened_once_for_many_reads_and_nested_reads_get_their_own_reader(tmp_path, monkeypatch, name):
    # opening a bag parses its message definitions and indexes (tens of ms): a source keeps its readers. Reads inside
    # a read (the still-window search reads images while it streams them) get a reader of their own, and see what a
    # fresh source sees
    from caal.sources.rosbag import BagSource

    _tiny_bag(tmp_path / name)
    fresh = open_source(tmp_path / name, None, SourceOptions())
    stamps = [int(s) for s in fresh.image_stamps()]
    expected = {s: fresh_image.gray(1) for s, fresh_image in zip(stamps, fresh.images(stamps))}
    scans = [scan.xyz_radar_m for scan in fresh.scans([int(s) for s in fresh.scan_stamps()])]

    opened = []
    original = BagSource._open
    monkeypatch.setattr(BagSource, "_open", lambda self: opened.append(1) or original(self))
    source = open_source(tmp_path / name, None, SourceOptions())
    source.image_stamps(), source.scan_stamps()
    for _ in range(5):
        assert [np.array_equal(i.gray(1), expected[i.stamp_ns]) for i in source.images(stamps)] == [True] * 3
    assert len(opened) == 1
    for image in source.images():  # a read inside a read
        inner = [scan.xyz_radar_m for scan in source.scans([int(s) for s in source.scan_stamps()])]
        assert all(np.array_equal(a, b) for a, b in zip(inner, scans)) and len(inner) == 3
        assert np.array_equal(image.gray(1), expected[image.stamp_ns])
    assert len(opened) == 2
