"""Real radar drivers' bags (tests/driver_bags.py: written as each driver's source publishes them, with the
official mcap writer for ROS 2): each calibrates to the same extrinsic as the same values in a folder, and a
drive labels to the same labels; stamps the drivers leave at 0 or take from the sensor's own clock are
replaced by the log time, and said so."""

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mcap_ros2.writer", reason="the driver fixtures are written with the official mcap writers (pip install mcap-ros2-support)")

from caal.calibration.pipeline import calibrate  # noqa: E402
from caal.cli import main  # noqa: E402
from caal.config import CalibrationConfig  # noqa: E402
from caal.geometry import rotation_angle_deg  # noqa: E402
from caal.io.extrinsics import read_extrinsics_yaml  # noqa: E402
from caal.io.labels import read_label_file  # noqa: E402
from caal.sim.bags import simulate_calibration_bag, simulate_labeling_bag  # noqa: E402
from caal.sim.calibration_session import SessionSpec  # noqa: E402
from caal.sim.labeling_scene import LabelingSceneSpec  # noqa: E402
from caal.sim.recording import Recording, RecordingSpec  # noqa: E402
from caal.sources import open_source  # noqa: E402
from caal.sources.base import SourceOptions  # noqa: E402

from driver_bags import CAMERA_FRAME, DRIVERS, IMAGE_TOPIC, write_driver_recording  # noqa: E402
from test_bags import BIG_SQUARES, SMALL_CAMERA  # noqa: E402


@pytest.fixture(scope="module")
def recording_folder(tmp_path_factory) -> Path:
    """A 6-pose continuous calibration recording as a folder (the drivers' bags are written from it)."""
    root = tmp_path_factory.mktemp("drivers")
    spec = RecordingSpec(SessionSpec(num_poses=6, target=BIG_SQUARES, camera=SMALL_CAMERA), hold_s=0.5, move_s=0.3)
    simulate_calibration_bag(root / "sim.bag", root / "rec", 11, spec, "ars548", False, recording=Recording(11, spec))
    return root / "rec"


def _extrinsic_difference(a, b) -> tuple[float, float]:
    """(rotation deg, translation cm) between two T_cam_radar."""
    return rotation_angle_deg(a[:3, :3], b[:3, :3]), 100 * float(np.linalg.norm(a[:3, 3] - b[:3, 3]))


def _assert_same_scans(bag_source, folder_source):
    """Every scan of the bag equals the folder's: same frame ids, points, velocities and strengths (exactly)."""
    folder_scans = {scan.frame_id: scan for scan in folder_source.scans()}
    bag_scans = list(bag_source.scans())
    assert [s.frame_id for s in bag_scans] == sorted(folder_scans, key=int)
    for scan in bag_scans:
        expected = folder_scans[scan.frame_id]
        for name in ("xyz_radar_m", "spherical", "velocity_mps", "strength"):
            assert np.array_equal(getattr(scan, name), getattr(expected, name)), (scan.frame_id, name)
        assert scan.strength_kind == expected.strength_kind
    assert np.array_equal(bag_source.image_stamps(), folder_source.image_stamps())


@pytest.mark.parametrize("name", list(DRIVERS))
def test_a_driver_bag_reads_like_its_folder(recording_folder, tmp_path, name):
    """Each driver's bag gives the folder's scans exactly (so calibration and labeling see the same data), with
    the preset detected, no velocity dropped, TI's joined, frame names from the messages and the stamps said."""
    driver = DRIVERS[name]
    bag, folder = tmp_path / f"drv{driver.suffix}", tmp_path / "folder"
    write_driver_recording(recording_folder, driver, bag, folder)
    source = open_source(bag, None, SourceOptions(target=BIG_SQUARES, radar_topic=driver.topic))
    layout = source.radar_layout()
    assert layout.name == driver.preset and layout.note == "", (layout, source.notes)
    assert all(scan.has_doppler for scan in source.scans()), "no velocity field dropped, TI's joined from RadarScan"
    assert source.sensor_frames() == {"camera": CAMERA_FRAME, "radar": driver.frame_id}
    _assert_same_scans(source, open_source(folder, None, SourceOptions()))
    log_time = [n for n in source.notes if "log time" in n]
    if driver.stamps == "now":
        assert not log_time, source.notes
    else:  # stamps never set (TI) or from the sensor's clock, 3 s off (smartmicro): the log time, said once per topic
        assert len(log_time) == 1 and driver.topic in log_time[0], source.notes
        assert ("all 0" in log_time[0]) if driver.stamps == "zero" else ("3.000 s behind" in log_time[0])


def test_a_driver_bag_calibrates_like_its_folder(recording_folder, tmp_path):
    """One end to end (benchmarks/driver_bags.py does every driver): ARS548's DetectionList, spherical, 800 slots."""
    driver = DRIVERS["ars548 DetectionList"]
    bag, folder = tmp_path / f"drv{driver.suffix}", tmp_path / "folder"
    write_driver_recording(recording_folder, driver, bag, folder)
    from_bag = calibrate(open_source(bag, None, SourceOptions(target=BIG_SQUARES)), CalibrationConfig(), progress=False)
    from_folder = calibrate(open_source(folder, None, SourceOptions(target=BIG_SQUARES)), CalibrationConfig(), progress=False)
    rotation_deg, translation_cm = _extrinsic_difference(from_bag.T_cam_radar, from_folder.T_cam_radar)
    assert rotation_deg < 1e-6 and translation_cm < 1e-6, (rotation_deg, translation_cm)
    assert len(from_bag.used) == len(from_folder.used) >= 5
    assert rotation_angle_deg(from_bag.T_cam_radar[:3, :3], np.eye(3)) > 0  # a real estimate, not a default


@pytest.mark.parametrize("name", ["TI ti_mmwave_rospkg (ROS 1)", "smartmicro (2023-12 on)"])
def test_zero_or_offset_stamps_calibrate_with_the_defaults(recording_folder, tmp_path, capsys, name):
    """The CLI with no stamp option: the TI bag (stamps 0) and smartmicro (sensor clock 3 s off) calibrate; the log says
    which stamps were used; extrinsics.yaml and the ROS line carry the bag's frame ids."""
    driver = DRIVERS[name]
    bag = tmp_path / f"drv{driver.suffix}"
    write_driver_recording(recording_folder, driver, bag, tmp_path / "folder")
    target = tmp_path / "target.yaml"
    from caal.io.target import write_target

    write_target(target, BIG_SQUARES)
    code = main(["calibrate", str(bag), "--radar-topic", driver.topic, "--target", str(target), "--out", str(tmp_path / "calib"), "--quiet"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert f"caal: note: topic {driver.topic}: frame ids are the bag's log time" in captured.err
    assert f"--frame-id {CAMERA_FRAME} --child-frame-id {driver.frame_id}" in captured.out  # the static_transform_publisher line
    import yaml

    data = yaml.safe_load((tmp_path / "calib" / "extrinsics.yaml").read_text())
    assert data["camera_frame"] == CAMERA_FRAME and data["radar_frame"] == driver.frame_id
    assert read_extrinsics_yaml(tmp_path / "calib" / "extrinsics.yaml").shape == (4, 4)


@pytest.mark.parametrize("name", ["ars548 DetectionList", "TI ti_mmwave_ros2_pkg (ROS 2)", "Oculii EAGLE PointCloud (ROS 1)"])
def test_a_driver_bag_labels_like_its_folder(tmp_path, capsys, name):
    """A simulated drive rewritten as the driver publishes it: the same labels, point for point, as the folder."""
    driver = DRIVERS[name]
    sim = tmp_path / "sim"
    simulate_labeling_bag(tmp_path / "sim.bag", sim, 5, LabelingSceneSpec(num_frames=6), "ars548", False)
    bag, folder = tmp_path / f"drv{driver.suffix}", tmp_path / "folder"
    write_driver_recording(sim, driver, bag, folder)
    common = ["--calibration", str(sim / "calibration"), "--masks", str(sim / "masks"), "--quiet"]
    assert main(["label", str(bag), "--radar-topic", driver.topic, "--image-topic", IMAGE_TOPIC, "--out", str(tmp_path / "from_bag")] + common) == 0
    assert main(["label", str(folder), "--out", str(tmp_path / "from_folder")] + common) == 0, capsys.readouterr().err
    labels = sorted((tmp_path / "from_folder").glob("*.label"))
    assert len(labels) >= 5
    labeled = 0
    for path in labels:
        expected = np.stack(read_label_file(path))
        got = np.stack(read_label_file(tmp_path / "from_bag" / path.name))
        assert np.array_equal(got, expected), path.name
        labeled += int((expected[0] > 0).sum())
    assert labeled > 0


def test_driver_bag_bad_input_is_one_line(recording_folder, tmp_path, capsys):
    """A channel named in --radar-fields that the PointCloud lacks: its fields listed, exit 2; --stamps header on TI's
    zero stamps: one line, exit 2."""
    oculii, ti = DRIVERS["Oculii EAGLE PointCloud (ROS 1)"], DRIVERS["TI ti_mmwave_rospkg (ROS 1)"]
    write_driver_recording(recording_folder, oculii, tmp_path / "o.bag", tmp_path / "of")
    write_driver_recording(recording_folder, ti, tmp_path / "t.bag", tmp_path / "tf")
    for args, needles in (
        (["calibrate", str(tmp_path / "o.bag"), "--radar-fields", "x=x,y=y,z=z,velocity=Speed", "--out", str(tmp_path / "c1")],
         ("'Speed'", "Doppler, Range, Power, Alpha, Beta")),
        (["calibrate", str(tmp_path / "t.bag"), "--radar-topic", ti.topic, "--stamps", "header", "--out", str(tmp_path / "c2")],
         (ti.topic, "all 0", "--stamps log")),
    ):
        code = main(args)
        err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
        assert code == 2 and len(err) == 1 and err[0].startswith("caal: error: "), err
        assert all(n in err[0] for n in needles), err[0]
        assert not (tmp_path / args[-1]).exists()


def test_two_ti_radars_take_the_radarscan_of_their_namespace(recording_folder, tmp_path):
    from dataclasses import replace

    base = DRIVERS["TI ti_mmwave_ros2_pkg (ROS 2)"]
    driver = replace(base, topic="/radar_1/ti_mmwave/radar_scan_pcl", extra=dict(base.extra, points_topic="/radar_1/ti_mmwave/radar_scan"))
    bag = tmp_path / "two.mcap"
    write_driver_recording(recording_folder, driver, bag, tmp_path / "f", decoy_points_topic="/radar_0/ti_mmwave/radar_scan")
    source = open_source(bag, None, SourceOptions(radar_topic=driver.topic))
    assert source.radar_layout().note == "" and all(scan.has_doppler for scan in source.scans())
    assert any("/radar_1/ti_mmwave/radar_scan " in note for note in source.notes), source.notes


def test_the_ars548_detection_cloud_is_chosen_beside_its_detection_list(recording_folder, tmp_path):
    """The ARS548 driver publishes /PointCloudDetection and /DetectionList: without --radar-topic the cloud is read."""
    driver = DRIVERS["ars548 PointCloud2"]
    bag = tmp_path / "ars.mcap"
    write_driver_recording(recording_folder, driver, bag, tmp_path / "f", also=DRIVERS["ars548 DetectionList"])
    source = open_source(bag, None, SourceOptions())
    assert source.radar_layout().velocity == "v"


def test_ti_radarscans_logged_just_after_their_cloud_still_join_it(recording_folder, tmp_path):
    driver = DRIVERS["TI ti_mmwave_rospkg (ROS 1)"]
    bag, folder = tmp_path / "late.bag", tmp_path / "f"
    write_driver_recording(recording_folder, driver, bag, folder, late_points=3)
    source = open_source(bag, None, SourceOptions(radar_topic=driver.topic))
    assert source.radar_layout().note == ""
    expected = {scan.frame_id: scan.velocity_mps for scan in open_source(folder, None, SourceOptions()).scans()}
    stamps = list(source.scan_stamps())
    got = {scan.frame_id: scan.velocity_mps for scan in source.scans(stamps[5:9])}  # a range read, not the index pass
    assert len(got) == 4 and all(np.array_equal(v, expected[k]) for k, v in got.items())
