import numpy as np
import pytest

from caal.calibration.outputs import ros_static_transform_command, write_calibration_outputs
from caal.calibration.pipeline import calibrate_session
from caal.config import CalibrationConfig
from caal.geometry import quaternion_xyzw, rotation_angle_deg
from caal.io.extrinsics import read_rig_calibration
from caal.sim.calibration_session import read_truth
import yaml


@pytest.mark.parametrize("method", ["paper", "ml"])
def test_calibration_is_close_to_the_truth(small_session, tmp_path, method):
    result = calibrate_session(small_session, CalibrationConfig(method=method), progress=False)
    T_true = read_truth(small_session / "truth.yaml")
    assert rotation_angle_deg(T_true[:3, :3], result.T_cam_radar[:3, :3]) < 2.0
    assert np.linalg.norm(T_true[:3, 3] - result.T_cam_radar[:3, 3]) < 0.15
    assert len(result.used) >= 8
    assert 1.0 < result.mre_px < 20.0  # the simulator is noisy on purpose
    assert result.rmse_px >= result.mre_px

    written = write_calibration_outputs(result, tmp_path / "out")
    assert sorted(p.name for p in written) == ["calib_kitti.txt", "camera.yaml", "extrinsics.yaml", "report.png"]
    # the intrinsics used travel with the extrinsic: the folder is a rig calibration
    rig = read_rig_calibration(tmp_path / "out")
    np.testing.assert_allclose(rig.T_cam_radar, result.T_cam_radar, atol=1e-9)
    np.testing.assert_allclose(rig.camera.camera_matrix, result.session.camera.camera_matrix)
    np.testing.assert_allclose(rig.camera.dist_coeffs, result.session.camera.dist_coeffs)
    data = yaml.safe_load((tmp_path / "out" / "extrinsics.yaml").read_text())
    for key in ("T_cam_radar", "rotation_rvec", "translation_m", "quaternion_xyzw", "mre_px", "rmse_px", "num_poses", "poses", "method"):
        assert key in data
    np.testing.assert_allclose(data["T_cam_radar"], result.T_cam_radar, atol=1e-9)
    assert data["num_poses"] == len(result.used) and data["method"] == method
    if method == "ml":
        assert len(data["sigma_rotation_deg"]) == 3 and len(data["covariance"]) == 6
        assert "advice" in data["observability"]
    assert len(data["poses"]) == 12
    skipped = [p for p in data["poses"] if not p["used"]]
    assert all(p["reason"] and p["residual_px"] is None for p in skipped)
    residuals = [p["residual_px"] for p in data["poses"] if p["used"]]
    assert abs(np.sqrt(np.mean(np.square(residuals))) - data["rmse_px"]) < 1e-6  # Eq. 14 over the used poses

    # KITTI calib: Tr_velo_to_cam is T_cam_radar, P2 is K | 0
    rows = {}
    for line in (tmp_path / "out" / "calib_kitti.txt").read_text().splitlines():
        key, values = line.split(":", 1)
        rows[key] = np.array(values.split(), dtype=float)
    np.testing.assert_allclose(rows["Tr_velo_to_cam"].reshape(3, 4), result.T_cam_radar[:3], atol=1e-9)
    np.testing.assert_allclose(rows["P2"].reshape(3, 4)[:, :3], result.session.camera.camera_matrix, atol=1e-9)
    assert set(rows) == {"P0", "P1", "P2", "P3", "R0_rect", "Tr_velo_to_cam", "Tr_imu_to_velo"}


def test_ros_line_publishes_radar_pose_in_camera_frame():
    from caal.geometry import make_transform

    T_cam_radar = make_transform(np.array([0.0, 0.0, np.pi / 2]), [0.1, -0.2, 0.3])
    line = ros_static_transform_command(T_cam_radar)
    assert "--x 0.100000 --y -0.200000 --z 0.300000" in line
    q = quaternion_xyzw(T_cam_radar[:3, :3])
    assert f"--qz {q[2]:.8f} --qw {q[3]:.8f}" in line
    assert line.endswith("--frame-id camera_optical_frame --child-frame-id radar")  # the OpenCV axes are the optical frame's
    assert ros_static_transform_command(T_cam_radar, "front_cam_optical", "front_radar").endswith("--frame-id front_cam_optical --child-frame-id front_radar")


def test_centroids_within_equals_the_distance_table():
    """ITPC's neighbour pairs without the (pool, clusters) table: the same pairs in ``np.nonzero``'s order and the
    same distances, bit for bit, as the numpy table they replaced, on random pools (radius ties included)."""
    from caal.labeling.refinement import centroids_within

    rng = np.random.default_rng(2)
    for trial in range(50):
        xyz = rng.uniform(-10, 10, (int(rng.integers(1, 400)), 3))
        xyz = np.round(xyz) if trial % 5 == 0 else xyz
        pool = np.flatnonzero(rng.random(len(xyz)) < 0.6)
        centroids = rng.uniform(-10, 10, (int(rng.integers(1, 9)), 3))
        centroids = np.round(centroids) if trial % 5 == 0 else centroids
        offset = xyz[pool, None, :] - centroids[None, :, :]
        table = np.sqrt(np.add.reduce(offset * offset, axis=2))
        point, cluster = np.nonzero(table <= 3.0)
        got = centroids_within(xyz, pool, centroids, 3.0)
        assert np.array_equal(got[0], point) and np.array_equal(got[1], cluster) and got[2].tobytes() == table[point, cluster].tobytes()


def test_coarse_association_takes_the_first_highest_score_mask_as_argmax_does():
    """Eqs. 20-21 against their numpy formulation (highest score among the masks holding the point, the first of
    equal scores, -1 for none or an invalid point) on random memberships with tied scores."""
    from caal.labeling.association import coarse_association

    rng = np.random.default_rng(6)
    for masks in (1, 2, 5, 12):
        membership = rng.random((400, masks)) < 0.3
        scores = rng.choice([0.2, 0.5, 0.5, 0.9], masks)
        valid = rng.random(400) < 0.8
        candidate = np.where(membership & valid[:, None], scores[None, :], -np.inf)
        best = np.argmax(candidate, axis=1)
        expected = np.where(np.isfinite(candidate[np.arange(400), best]), best, -1)
        assert np.array_equal(coarse_association(membership, scores, valid), expected)
    assert np.array_equal(coarse_association(np.zeros((3, 0), bool), np.zeros(0), np.ones(3, bool)), [-1, -1, -1])


def test_opencv_runs_each_call_on_one_thread_while_the_pose_threads_search(small_session, monkeypatch):
    # two pose threads on two cores: OpenCV's own threads on top would only contend; its count is restored after
    import cv2

    import caal.calibration.pipeline as pipeline
    from caal.calibration.camera_features import BoardSearch
    from caal.cores import opencv_threads_per_caller

    seen, detect = [], BoardSearch.detect
    monkeypatch.setattr(BoardSearch, "detect", lambda self, *args, **kwargs: seen.append(cv2.getNumThreads()) or detect(self, *args, **kwargs))
    monkeypatch.setattr(pipeline, "usable_cores", lambda: 2)
    original = cv2.getNumThreads()
    cv2.setNumThreads(3)  # a count to restore that is not 1
    before = cv2.getNumThreads()
    try:
        calibrate_session(small_session, progress=False)
        assert seen and set(seen) == {1} and cv2.getNumThreads() == before
        with opencv_threads_per_caller(1):  # one caller: OpenCV keeps its threads
            assert cv2.getNumThreads() == before
        with pytest.raises(KeyError), opencv_threads_per_caller(2):
            raise KeyError
        assert cv2.getNumThreads() == before
    finally:
        cv2.setNumThreads(original)
