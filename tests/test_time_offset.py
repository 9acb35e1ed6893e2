"""The radar-camera time offset: estimated from the moves of a recording, written, read back and applied in pairing."""

from pathlib import Path

import numpy as np
import pytest
import yaml

from caal.calibration.outputs import write_calibration_outputs
from caal.calibration.pipeline import calibrate, calibrate_session
from caal.errors import CaalError
from caal.io.extrinsics import read_rig_calibration
from caal.io.target import TargetSpec
from caal.sim.bags import simulate_calibration_bag
from caal.sim.calibration_session import SessionSpec
from caal.sim.recording import RecordingSpec
from caal.sim.rig import CameraSpec
from caal.sources import open_source
from caal.sources.base import SourceOptions

SMALL_CAMERA = CameraSpec(width_px=960, height_px=540)
BIG_SQUARES = TargetSpec((7, 4), 0.06, (0.6, 0.42))
TRUE_OFFSET_S = 0.040


@pytest.fixture(scope="module")
def late_radar(tmp_path_factory) -> Path:
    """A 6-pose recording folder whose radar stamps run 40 ms behind the camera's clock."""
    root = tmp_path_factory.mktemp("offset")
    spec = RecordingSpec(SessionSpec(num_poses=6, target=BIG_SQUARES, camera=SMALL_CAMERA), hold_s=0.5, move_s=0.4, time_offset_s=TRUE_OFFSET_S)
    simulate_calibration_bag(root / "rec.mcap", root / "folder", 21, spec, progress=False)
    return root / "folder"


def test_the_offset_is_estimated_from_the_moves_and_written(late_radar, tmp_path):
    result = calibrate(open_source(late_radar), progress=False)
    estimate, sigma = result.extra["time_offset_s"], result.extra["sigma_time_offset_s"]
    assert abs(estimate - TRUE_OFFSET_S) < max(4 * sigma, 0.001) and abs(estimate - TRUE_OFFSET_S) < 0.005, (estimate, sigma)
    assert 0.0001 < sigma < 0.005
    assert result.extra["time_offset_fit"]["moving_scans"] >= 20
    write_calibration_outputs(result, tmp_path / "calib")
    written = yaml.safe_load((tmp_path / "calib" / "extrinsics.yaml").read_text())
    assert written["time_offset_s"] == pytest.approx(estimate) and written["sigma_time_offset_s"] == pytest.approx(sigma)
    assert read_rig_calibration(tmp_path / "calib").time_offset_s == pytest.approx(estimate)


def test_labeling_pairs_each_scan_with_the_image_taken_when_it_was_captured(late_radar, tmp_path):
    extrinsics = {"T_cam_radar": np.eye(4).tolist(), "time_offset_s": TRUE_OFFSET_S}
    (tmp_path / "calib").mkdir()
    (tmp_path / "calib" / "extrinsics.yaml").write_text(yaml.safe_dump(extrinsics))
    shifted = open_source(late_radar, None, SourceOptions(calibration=read_rig_calibration(tmp_path / "calib")))
    plain = open_source(late_radar, None, SourceOptions(calibration=read_rig_calibration(tmp_path / "calib")))
    plain.options.calibration.time_offset_s = 0.0
    pairs, plain_pairs = shifted._pair(), plain._pair()
    captured = np.array([int(r) + int(TRUE_OFFSET_S * 1e9) for r in pairs])
    gaps = np.abs(np.array(list(pairs.values())) - captured)
    # 30 Hz camera, +-1 ms stamp jitter on both clocks: the right image is within half a frame (+ jitter)
    assert gaps.max() <= 1e9 / 30 / 2 + 2e6
    assert sum(pairs[k] != plain_pairs.get(k) for k in pairs) > len(pairs) / 2  # without the offset most pairs differ
    assert "+40.0 ms time offset" in shifted.pairing().summary()


def test_no_offset_from_a_session_with_poses_csv(small_session):
    result = calibrate_session(small_session, progress=False)
    assert "time_offset_s" not in result.extra and "time_offset_not_estimated" not in result.extra


@pytest.mark.parametrize("value", ["soon", 30, True])
def test_a_bad_time_offset_is_one_clear_error(tmp_path, value):
    (tmp_path / "extrinsics.yaml").write_text(yaml.safe_dump({"T_cam_radar": np.eye(4).tolist(), "time_offset_s": value}))
    with pytest.raises(CaalError, match="time_offset_s must be a number of seconds") as info:
        read_rig_calibration(tmp_path)
    assert "extrinsics.yaml" in str(info.value)
