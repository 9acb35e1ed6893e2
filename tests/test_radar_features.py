import glob
from pathlib import Path

import numpy as np
import pytest

from caal.calibration import FeatureNotFound
from caal.calibration.radar_features import extract_reflector
from caal.config import RadarFeatureConfig
from caal.geometry import cartesian_to_spherical, spherical_to_cartesian
from caal.io.radar_csv import read_radar_csv
from caal.sim.radar_scene import SOURCE_REFLECTOR


def frame_from(points_xyz, velocity, rcs):
    sph = cartesian_to_spherical(np.asarray(points_xyz, dtype=float))
    count = len(sph)
    return np.column_stack([sph, np.broadcast_to(velocity, count), np.broadcast_to(rcs, count)])


def test_hand_built_frame_picks_strongest_point_of_strongest_cluster():
    reflector = [[6.0, 0.5, 0.2], [6.1, 0.5, 0.2], [6.0, 0.6, 0.25], [6.0, 0.45, 0.1]]
    reflector_rcs = [18.0, 13.0, 14.0, 12.0]  # mean 14.25, strongest is the first point
    wall = [[9.0, -2.0, 0.0], [9.1, -2.0, 0.1], [9.0, -2.1, 0.0], [9.05, -2.05, 0.2], [9.1, -2.1, 0.1]]
    wall_rcs = [25.0, 11.0, 11.0, 11.0, 11.0]  # one brighter point but a lower mean (13.8)
    moving = [[5.0, -1.0, 0.0], [5.1, -1.0, 0.0], [5.0, -1.1, 0.0]]  # strongest of all, but moving
    far = [[20.0, 0.0, 0.0], [20.1, 0.0, 0.0], [20.0, 0.1, 0.0]]  # strong but beyond R_max
    weak = [[4.0, 1.0, 0.0], [4.05, 1.0, 0.0], [4.0, 1.05, 0.0]]  # below rho_min
    frame = np.vstack(
        [
            frame_from(reflector, 0.0, reflector_rcs),
            frame_from(wall, 0.1, wall_rcs),
            frame_from(moving, 2.0, 30.0),
            frame_from(far, 0.0, 30.0),
            frame_from(weak, 0.0, 5.0),
        ]
    )
    detection = extract_reflector(frame[::-1].copy())  # order must not matter
    np.testing.assert_allclose(detection.point_radar_m, reflector[0], atol=1e-9)
    assert len(detection.cluster_points_radar_m) == 4
    assert detection.num_clusters == 2  # reflector and wall survive the filter


def test_no_cluster_raises_with_reason():
    isolated = frame_from([[5, 0, 0], [7, 2, 0], [9, -2, 0]], 0.0, 20.0)
    with pytest.raises(FeatureNotFound, match="cluster"):
        extract_reflector(isolated)
    with pytest.raises(FeatureNotFound, match="0 radar points pass"):
        extract_reflector(frame_from([[5, 0, 0]], 0.0, 0.0))


def test_thresholds_come_from_config():
    frame = frame_from([[6.0, 0.5, 0.2], [6.1, 0.5, 0.2], [6.0, 0.6, 0.25]], 0.0, 12.0)
    extract_reflector(frame, RadarFeatureConfig())
    with pytest.raises(FeatureNotFound):
        extract_reflector(frame, RadarFeatureConfig(rcs_min_dbsm=13.0))


def test_simulated_frames_mostly_pick_the_reflector(small_session: Path):
    sources = np.load(small_session / "truth_radar_sources.npz")
    hits = total = 0
    for path in sorted(glob.glob(str(small_session / "radar" / "*.csv"))):
        frame = read_radar_csv(path).calibration_columns()
        total += 1
        try:
            detection = extract_reflector(frame)
        except FeatureNotFound:
            continue
        xyz = spherical_to_cartesian(frame[:, 0], frame[:, 1], frame[:, 2])
        nearest = np.argmin(np.linalg.norm(xyz - detection.point_radar_m, axis=1))
        hits += sources[Path(path).stem][nearest] == SOURCE_REFLECTOR
    assert hits / total >= 0.75


def test_dbscan_hand_case_core_border_and_noise():
    """Points on a line, worked out by hand: core points (>= min_samples within eps, itself included), their
    clusters, border points, noise, and a border point two clusters reach (it joins the one scikit-learn finds first)."""
    from caal.clustering import dbscan_labels

    x = np.array([0.0, 1.0, 2.0, 3.5, 10.0, 11.0, 12.0, 13.0, 14.0])
    # neighbours within 1 (itself included): 0:{0,1} 1:{0,1,2} 2:{1,2} 3:{3} 4:{4,5} 5:{4,5,6} 6:{5,6,7} 7:{6,7,8} 8:{7,8}
    # cores (>= 3): 1, 5, 6, 7; clusters: {1} + borders 0, 2 -> 0; {5, 6, 7} + borders 4, 8 -> 1; 3 noise
    labels = dbscan_labels(x[:, None], 1.0, 3)
    assert labels.tolist() == [0, 0, 0, -1, 1, 1, 1, 1, 1]
    # a border point reached by two clusters goes to the one with the lower-index core: point 2 between cores 1 and 3
    y = np.array([0.0, 0.9, 1.9, 2.0, 2.9, 3.8, 0.05, 3.85])
    # within 1: 0:{0,1,6} 1:{0,1,2,3,6} 2:{1,2,3,4} 3:{1,2,3,4} 4:{2,3,4,5,7} ... cores everywhere: one cluster
    assert set(dbscan_labels(y[:, None], 1.0, 3).tolist()) == {0}
    # min_samples 4: cores 0.6 ({0, 0.3, 0.6, 1.5}) and 2.4 ({1.5, 2.4, 2.7, 3.0}), 1.8 apart; 1.5 (3 neighbours) is a
    # border of both and joins the cluster of the lower-index core, listed last here so that order is by core, not by border
    z = np.array([2.4, 2.7, 3.0, 0.0, 0.3, 0.6, 1.5])
    assert dbscan_labels(z[:, None], 1.0, 4).tolist() == [0, 0, 0, 1, 1, 1, 0]
    assert dbscan_labels(np.zeros((0, 3)), 1.0, 3).tolist() == []


def test_dbscan_labels_equal_scikit_learns_on_random_clouds():
    """The same labels as scikit-learn's DBSCAN (the reference implementation) on 500 random clouds of both sizes, coincident
    points included (coordinates rounded to a grid; eps off the grid: a distance of exactly eps rounds differently in
    the two neighbour searches)."""
    sklearn_cluster = pytest.importorskip("sklearn.cluster", reason="scikit-learn (the test extra) is the reference")
    from caal.clustering import dbscan_labels

    rng = np.random.default_rng(7)
    for trial in range(500):
        # mostly calibration-sized clouds (numpy's pairs), every 25th past 256 points (SciPy's k-d tree)
        n, dims = int(rng.integers(1, 60) if trial % 25 else rng.integers(400, 1200)), int(rng.integers(1, 4))
        points = rng.uniform(0, rng.uniform(0.5, 5), (n, dims))
        if trial % 3 == 0:
            points = np.round(points, 1)
        eps, min_samples = float(rng.uniform(0.1, 1)), int(rng.integers(1, 6))
        expected = sklearn_cluster.DBSCAN(eps=eps, min_samples=min_samples).fit_predict(points)
        assert np.array_equal(dbscan_labels(points, eps, min_samples), expected), (trial, eps, min_samples)


def test_dense_pairs_are_the_kd_trees_even_at_exactly_eps():
    # coordinates on a 0.1 grid and eps on it: pairs at exactly eps are decided by the rounding of the summed squares,
    # which numpy's table must do as SciPy's k-d tree does (axis by axis)
    from scipy.spatial import cKDTree

    from caal.clustering import _dense_pairs

    rng = np.random.default_rng(11)
    for _ in range(300):
        n, dims = int(rng.integers(2, 120)), int(rng.integers(1, 4))
        points = np.round(rng.uniform(0, 2, (n, dims)), 1)
        eps = float(rng.choice([0.1, 0.2, 0.3, 0.5]))
        expected = {tuple(pair) for pair in cKDTree(points).query_pairs(eps, output_type="ndarray").tolist()}
        assert {tuple(pair) for pair in _dense_pairs(points, eps).tolist()} == expected, (n, dims, eps)
