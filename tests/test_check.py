"""caal check: a drifted extrinsic is flagged and corrected from drive data alone; a correct one is not."""

import numpy as np
import pytest
import yaml

from caal.cli import main
from caal.geometry import make_transform, matrix_to_rvec, rvec_to_matrix
from caal.sim.labeling_scene import LabelingSceneSpec, simulate_labeling_dataset

DRIFT_RVEC = np.radians([0.6, -1.2, 0.0])  # T_written = drift @ T_true


@pytest.fixture(scope="module")
def drives(tmp_path_factory):
    root = tmp_path_factory.mktemp("drives")
    drifted = make_transform(rvec_to_matrix(DRIFT_RVEC), np.zeros(3))
    simulate_labeling_dataset(root / "drifted", 31, LabelingSceneSpec(num_frames=60, calibration_error=drifted), progress=False)
    simulate_labeling_dataset(root / "correct", 32, LabelingSceneSpec(num_frames=60, calibration_error=np.eye(4)), progress=False)
    return root


def test_a_drift_is_flagged_and_its_correction_restores_the_truth(drives, tmp_path, capsys):
    data = drives / "drifted"
    code = main(["check", str(data), "--masks", str(data / "masks"), "--out", str(tmp_path / "fix"), "--quiet"])
    assert code == 3 and "DRIFT" in capsys.readouterr().out
    check = yaml.safe_load((tmp_path / "fix" / "check.yaml").read_text())
    truth = yaml.safe_load((data / "truth_calibration.json").read_text())
    T_true, T_written = np.array(truth["T_cam_radar_true"]), np.array(truth["T_cam_radar_written"])
    needed = matrix_to_rvec(T_true[:3, :3] @ T_written[:3, :3].T)  # = -DRIFT_RVEC
    error = np.array(check["correction_rvec"]) - needed
    # pitch and yaw move points the most; roll (about the optical axis) is the weak axis
    assert np.degrees(np.abs(error[:2])).max() < 0.3 and np.degrees(np.linalg.norm(error)) < 0.6
    assert error @ np.linalg.solve(np.array(check["correction_covariance"]), error) < 16.3  # chi-square 3 DoF, 99.9 %
    assert check["drift_flagged"] and check["inside_masks_after"] > check["inside_masks_before"]
    corrected = np.array(yaml.safe_load((tmp_path / "fix" / "extrinsics.yaml").read_text())["T_cam_radar"])
    residual = np.degrees(np.linalg.norm(matrix_to_rvec(T_true[:3, :3] @ corrected[:3, :3].T)))
    assert residual < 0.6
    # the corrected calibration, checked again on the same drive, fits
    assert main(["check", str(data), "--masks", str(data / "masks"), "--calibration", str(tmp_path / "fix"), "--quiet"]) == 0


def test_a_correct_extrinsic_is_not_flagged(drives, capsys):
    data = drives / "correct"
    assert main(["check", str(data), "--masks", str(data / "masks"), "--quiet"]) == 0
    assert "no drift detected" in capsys.readouterr().out


def test_too_few_frames_is_one_clear_error(drives, capsys):
    data = drives / "correct"
    assert main(["check", str(data), "--masks", str(data / "masks"), "--frames", "3", "--quiet"]) == 2
    assert "--frames must be at least 10" in capsys.readouterr().err


def test_the_radar_velocity_comes_from_a_scans_static_points():
    from caal.ego_motion import compensate, estimate_ego_velocity

    rng = np.random.default_rng(3)
    xyz = np.column_stack([rng.uniform(3, 60, 300), rng.uniform(-25, 25, 300), rng.uniform(-1, 3, 300)])
    u = xyz / np.linalg.norm(xyz, axis=1)[:, None]
    v_radar = np.array([9.0, 0.6, 0.0])
    own = np.zeros(300)
    own[:90] = rng.uniform(-8, 8, 90)  # 30 % of the points move, with their own radial speeds
    radial = own - u @ v_radar + rng.normal(0, 0.05, 300)
    ego = estimate_ego_velocity(xyz, radial)
    assert np.linalg.norm(ego.velocity_radar_mps[:2] - v_radar[:2]) < 0.05
    moving = np.abs(own) > 0.5
    assert not ego.static[moving].any() and ego.static[~moving].mean() > 0.95
    compensated = compensate(xyz, radial, ego.velocity_radar_mps)
    assert np.abs(compensated - own).max() < 0.5  # elevation leaves v_z loosely fixed: a few cm/s per point


@pytest.fixture(scope="module")
def drive_bags(tmp_path_factory):
    """Drives as bags: an ARS548 cloud publishes the raw Doppler only (no ego-compensated velocity)."""
    from caal.sim.bags import simulate_labeling_bag

    root = tmp_path_factory.mktemp("drive_bags")
    drifted = make_transform(rvec_to_matrix(DRIFT_RVEC), np.zeros(3))
    simulate_labeling_bag(root / "correct.mcap", root / "correct", 34, LabelingSceneSpec(num_frames=60, calibration_error=np.eye(4)), progress=False)
    simulate_labeling_bag(root / "drifted.mcap", root / "drifted", 35, LabelingSceneSpec(num_frames=60, calibration_error=drifted), progress=False)
    return root


def test_a_bag_with_raw_doppler_is_judged_like_a_data_set(drive_bags, tmp_path, capsys):
    # before: strong returns stood in for moving ones and a correct extrinsic was flagged ~1.4 deg off
    root = drive_bags
    args = ["--masks", str(root / "correct" / "masks"), "--calibration", str(root / "correct" / "calibration"), "--quiet"]
    assert main(["check", str(root / "correct.mcap"), *args, "--out", str(tmp_path / "same")]) == 0
    captured = capsys.readouterr()
    assert "no drift detected" in captured.out and "compensated for the radar's own motion" in captured.err
    given = np.array(yaml.safe_load((root / "correct" / "calibration" / "extrinsics.yaml").read_text())["T_cam_radar"])
    written = yaml.safe_load((tmp_path / "same" / "extrinsics.yaml").read_text())
    assert np.allclose(written["T_cam_radar"], given) and written["checked_by"]["drift_flagged"] is False  # nothing to correct
    drifted = root / "drifted"
    code = main(["check", str(root / "drifted.mcap"), "--masks", str(drifted / "masks"), "--calibration", str(drifted / "calibration"),
                 "--out", str(tmp_path / "fix"), "--quiet"])
    assert code == 3
    truth = yaml.safe_load((drifted / "truth_calibration.json").read_text())
    T_true = np.array(truth["T_cam_radar_true"])
    corrected = np.array(yaml.safe_load((tmp_path / "fix" / "extrinsics.yaml").read_text())["T_cam_radar"])
    assert np.degrees(np.linalg.norm(matrix_to_rvec(T_true[:3, :3] @ corrected[:3, :3].T))) < 0.6  # from 1.34 deg


def test_clutter_beside_the_masks_does_not_pull_the_rotation():
    """Hand-built frames: object points inside square masks with the exact extrinsic, and as many clutter points
    in a band 40-80 px to the right of every mask. With the likelihood's floor the clutter weighs the same
    wherever it is, so the correction stays at zero (a distance-to-mask cost would rotate towards the clutter)."""
    from caal.check import CheckConfig, check_extrinsic, prepare_frame
    from caal.geometry import invert_transform
    from caal.io.masks import encode_masks_json, masks_from_entries
    from caal.model import CameraModel

    rng = np.random.default_rng(5)
    width, height, f = 960, 600, 800.0
    camera = CameraModel(np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1.0]]), np.zeros(5), width, height)
    T = make_transform(np.array([[0, -1, 0], [0, 0, -1], [1, 0, 0]], float), np.array([0.0, 0.1, 0.0]))  # radar FLU -> camera
    T_radar_cam = invert_transform(T)
    frames = []
    for index in range(40):
        mask = np.zeros((height, width), np.uint8)
        points = []
        for _ in range(3):
            u0, v0, size, depth = rng.uniform(150, 650), rng.uniform(150, 400), rng.uniform(60, 120), rng.uniform(8, 30)
            mask[int(v0):int(v0 + size), int(u0):int(u0 + size)] = 1
            inside = np.column_stack([rng.uniform(u0 + 5, u0 + size - 5, 8), rng.uniform(v0 + 5, v0 + size - 5, 8)])
            clutter = np.column_stack([rng.uniform(u0 + size + 40, u0 + size + 80, 8), rng.uniform(v0, v0 + size, 8)])
            for uv in (inside, clutter):
                rays = np.column_stack([(uv - [width / 2, height / 2]) / f, np.ones(len(uv))]) * depth
                points.append(rays @ T_radar_cam[:3, :3].T + T_radar_cam[:3, 3])
        masks = masks_from_entries(encode_masks_json([mask], [1], ["car"], [0.9]), (width, height))
        xyz = np.vstack(points)
        frames.append(prepare_frame(str(index), xyz, np.full(len(xyz), 5.0), masks, f, CheckConfig()))
    result = check_extrinsic(frames, T, camera)
    assert np.degrees(np.abs(result.correction_rvec[:2])).max() < 0.1 and not result.flagged


def test_a_radar_without_doppler_is_refused_in_one_line(drives, capsys, monkeypatch):
    """Without Doppler there is no telling moving objects from walls behind them: the check refuses (exit 2)
    rather than judge by strong returns."""
    import caal.cli.check as cli

    opened = cli.labeling_source

    def without_doppler(args):
        source = opened(args)
        read = source.read_frames

        def read_frames(ids):
            for frame_id, frame in read(ids):
                if not isinstance(frame, Exception):
                    frame.scan.velocity_mps = frame.scan.velocity_compensated_mps = None
                yield frame_id, frame

        source.read_frames = read_frames
        return source

    monkeypatch.setattr(cli, "labeling_source", without_doppler)
    data = drives / "correct"
    assert main(["check", str(data), "--masks", str(data / "masks"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no Doppler velocity" in err[0] and "Traceback" not in err[0]
