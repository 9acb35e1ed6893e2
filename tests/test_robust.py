"""The robust labeling method: soft membership by hand, the background-majority case the paper's median fails,
and the simulator against its truth."""

import numpy as np
import pytest

from caal.io.masks import encode_masks_json, masks_from_entries
from caal.labeling.classes import ClassMap
from caal.labeling.methods import LABELING_METHODS
from caal.labeling.robust import soft_membership
from caal.model import CameraModel, LabelingFrame, RadarScan, RigCalibration

#: camera looking along the radar's x axis (radar x forward, y left, z up -> camera x right, y down, z forward)
R_CAM_RADAR = np.array([[0.0, -1, 0], [0, 0, -1], [1, 0, 0]])


def rectangle_masks(width=200, height=100, box=(80, 30, 120, 70), label="car"):
    mask = np.zeros((height, width), np.uint8)
    x0, y0, x1, y1 = box
    mask[y0:y1, x0:x1] = 1
    return masks_from_entries(encode_masks_json([mask], [7], [label], [0.9]))


def test_soft_membership_by_hand():
    masks = rectangle_masks()
    pixels = np.array([[100, 50], [78, 50], [70, 50], [40, 50], [100, 50]])
    valid = np.array([True, True, True, True, False])
    prob = soft_membership(masks, pixels, valid, np.full(5, 5.0), (200, 100))[:, 0]
    ring, outer = 0.58348079, 0.29361613  # Gaussian mass of the 0.5-1.5 and 1.5-2.5 sigma annuli, normalised
    # deep inside: every sample; 2 px outside the left edge (x = 80): 3 of 8 samples on each ring reach x >= 80
    # (x = 83, 81.5, 81.5 and 88, 85, 85); 10 px outside: only the outer ring's rightmost sample (x = 80); far, invalid: 0
    assert prob[0] == pytest.approx(1.0)
    assert prob[1] == pytest.approx(3 / 8 * ring + 3 / 8 * outer, rel=1e-6)
    assert prob[2] == pytest.approx(outer / 8, rel=1e-6)
    assert prob[3] == 0 and prob[4] == 0


def test_soft_membership_reads_an_id_map_as_it_reads_run_lengths():
    """Masks given as an instance-id image give the same membership as the same masks in COCO RLE, bit for bit:
    three masks (one running off the image's edge, one empty), 2000 random pixels with per-point sigmas, some
    invalid. (The id-map path samples the image, the RLE path searches run ends: two ways to one answer.)"""
    from caal.io.masks import InstanceMasks

    rng = np.random.default_rng(4)
    width, height = 120, 80
    id_map = np.zeros((height, width), np.int64)
    id_map[10:40, 0:30] = 3
    id_map[50:70, 60:110] = 5
    ids = [3, 5, 9]
    rle = masks_from_entries(encode_masks_json([(id_map == i).astype(np.uint8) for i in ids], ids, ["car", "car", "car"], [0.9, 0.8, 0.7]))
    image = InstanceMasks(np.array(ids), ["car"] * 3, np.array([0.9, 0.8, 0.7]), (height, width), [], id_map)
    pixels = np.column_stack([rng.integers(0, width, 2000), rng.integers(0, height, 2000)])
    valid = rng.random(2000) < 0.9
    sigma = rng.uniform(0.5, 9.0, (2000, 2))
    expected = soft_membership(rle, pixels, valid, sigma, (width, height))
    assert expected[:, 0].max() == 1.0 and 0 < expected[:, 1].mean() < 1 and not expected[:, 2].any()  # not a vacuous case
    assert np.array_equal(soft_membership(image, pixels, valid, sigma, (width, height)), expected)


def frame_of(points_radar, focal_px=1000.0, size=(2000, 1000)):
    camera = CameraModel(np.array([[focal_px, 0, size[0] / 2], [0, focal_px, size[1] / 2], [0, 0, 1]]), np.zeros(5), *size)
    T = np.eye(4)
    T[:3, :3] = R_CAM_RADAR
    scan = RadarScan.from_cartesian("f", None, points_radar, velocity_mps=np.zeros(len(points_radar)), strength=np.zeros(len(points_radar)),
                                    strength_kind="rcs_dbsm")
    return LabelingFrame("f", scan, RigCalibration(camera, T), "f", size)


def test_background_outnumbering_the_object_inside_its_mask():
    """8 returns of a car at 10 m and 20 of a wall at 30 m all project into the car's mask: the paper's depth
    filter keeps the median's (the wall's) points; robust keeps the car's nearest surface and drops the wall."""
    rng = np.random.default_rng(0)
    # the mask spans +-0.2 rad horizontally and +-0.15 rad vertically about the optical axis
    car = np.column_stack([10 + rng.uniform(0, 1.5, 8), rng.uniform(-0.9, 0.9, 8), rng.uniform(-0.6, 0.6, 8)])
    wall = np.column_stack([30 + rng.uniform(0, 0.3, 20), rng.uniform(-4, 4, 20), rng.uniform(-3.5, 3.5, 20)])
    frame = frame_of(np.vstack([car, wall]))
    masks = rectangle_masks(2000, 1000, (800, 350, 1200, 650))
    truth = np.r_[np.ones(8, bool), np.zeros(20, bool)]
    paper = LABELING_METHODS.get("paper")()
    labels_paper = paper.label(frame, masks, paper.config("A1"), ClassMap())
    assert labels_paper.valid.all()
    assert not (labels_paper.instance_id[:8] > 0).any() and (labels_paper.instance_id[8:] > 0).all()  # the failure
    robust = LABELING_METHODS.get("robust")()
    labels = robust.label(frame, masks, robust.config(), ClassMap())
    np.testing.assert_array_equal(labels.instance_id > 0, truth)
    assert (labels.instance_id[:8] == 7).all() and (labels.class_id[:8] == ClassMap().class_id("car")).all()
    assert labels.confidence is not None and labels.confidence.dtype == np.float32
    assert ((labels.confidence >= 0) & (labels.confidence <= 1)).all()


def test_returns_just_outside_the_mask_join_their_object():
    """A person's return 5 px outside its mask (within the 10.5 px pixel uncertainty of 0.6 deg) is labeled;
    the paper's pixel lookup misses it; clutter 3 m to the side is not labeled."""
    masks = rectangle_masks(2000, 1000, (960, 400, 1040, 600), label="person")  # 0.96 m x 2.4 m at 12 m
    inside = np.array([[12.0, 0.0, 0.0], [12.3, 0.1, 0.3], [12.2, -0.1, -0.4]])
    edge = np.array([[12.0, 0.48 + 0.06, 0.0]])  # 0.54 m left at 12 m: u = 1000 - 45 = 955, 5 px outside x = 960
    far_side = np.array([[12.0, 3.0, 0.0]])
    frame = frame_of(np.vstack([inside, edge, far_side]))
    robust = LABELING_METHODS.get("robust")()
    labels = robust.label(frame, masks, robust.config(), ClassMap())
    np.testing.assert_array_equal(labels.instance_id > 0, [True, True, True, True, False])
    paper = LABELING_METHODS.get("paper")()
    assert paper.label(frame, masks, paper.config("A0"), ClassMap()).instance_id[3] == 0


def test_robust_beats_the_paper_on_the_simulator(tmp_path):
    from caal.labeling.batch import ablate
    from caal.sim.labeling_scene import LabelingSceneSpec, simulate_labeling_dataset
    from caal.sources import open_source

    simulate_labeling_dataset(tmp_path / "d", seed=21, spec=LabelingSceneSpec(num_frames=30), progress=False)
    source = open_source(tmp_path / "d", "vod")
    paper, _ = ablate(source, tmp_path / "d" / "masks", tmp_path / "d" / "truth", None, ["A0", "full"], 0.25, 1, False, "paper")
    robust, _ = ablate(source, tmp_path / "d" / "masks", tmp_path / "d" / "truth", None, ["default"], 0.25, 1, False, "robust")
    best = max(paper.values(), key=lambda s: s["mIoU"])
    result = robust["default"]
    assert result["mIoU"] > best["mIoU"] and result["PA"] > best["PA"], (result, best)


def test_label_writes_confidence_and_picks_the_method_of_a_preset(tmp_path, capsys):
    from caal.cli import main
    from caal.io.labels import read_confidence_file, read_label_file
    from caal.sim.labeling_scene import LabelingSceneSpec, simulate_labeling_dataset

    data = tmp_path / "d"
    simulate_labeling_dataset(data, seed=3, spec=LabelingSceneSpec(num_frames=4), progress=False)
    assert main(["label", str(data), "--masks", str(data / "masks"), "--out", str(tmp_path / "robust"), "--quiet"]) == 0
    assert "method robust" in capsys.readouterr().out
    label_paths = sorted((tmp_path / "robust").glob("*.label"))
    assert len(label_paths) == 4
    for label_path in label_paths:
        count = len(read_label_file(label_path)[0])
        confidence = read_confidence_file(label_path.with_suffix(".conf"), count)
        assert len(confidence) == count and confidence.dtype == np.float32
    # a paper preset without --method means the paper's method (no confidence); a preset the method lacks is refused
    assert main(["label", str(data), "--masks", str(data / "masks"), "--out", str(tmp_path / "a0"), "--preset", "A0", "--quiet"]) == 0
    assert "method paper, preset A0" in capsys.readouterr().out and not list((tmp_path / "a0").glob("*.conf"))
    # the paper's labels into robust's folder: refused without --force (another run's labels); with it the old
    # confidences go (they would describe other labels)
    assert main(["label", str(data), "--masks", str(data / "masks"), "--out", str(tmp_path / "robust"), "--method", "paper", "--quiet"]) == 2
    assert "add --force to replace them" in capsys.readouterr().err and len(list((tmp_path / "robust").glob("*.conf"))) == 4
    assert main(["label", str(data), "--masks", str(data / "masks"), "--out", str(tmp_path / "robust"), "--method", "paper", "--quiet", "--force"]) == 0
    assert not list((tmp_path / "robust").glob("*.conf")) and len(list((tmp_path / "robust").glob("*.label"))) == 4
    capsys.readouterr()
    assert main(["evaluate", str(data), "--pred", str(tmp_path / "robust"), "--truth", str(data / "truth"), "--masks", str(data / "masks"),
                 "--reliability", str(tmp_path / "r.png")]) == 2
    assert "the scored frames have no .conf files" in capsys.readouterr().err and not (tmp_path / "r.png").exists()
    assert main(["label", str(data), "--masks", str(data / "masks"), "--out", str(tmp_path / "x"), "--method", "robust", "--preset", "full"]) == 2
    assert "method robust has no preset 'full'" in capsys.readouterr().err


def test_confidence_file_checks(tmp_path):
    from caal.errors import CaalError
    from caal.io.labels import read_confidence_file, write_confidence_file

    write_confidence_file(tmp_path / "a.conf", np.array([0.0, 0.25, 1.0]))
    np.testing.assert_array_equal(read_confidence_file(tmp_path / "a.conf", 3), np.float32([0.0, 0.25, 1.0]))
    assert (tmp_path / "a.conf").read_bytes() == np.float32([0.0, 0.25, 1.0]).astype("<f4").tobytes()
    with pytest.raises(CaalError, match="3 confidences for 4 points"):
        read_confidence_file(tmp_path / "a.conf", 4)
    (tmp_path / "b.conf").write_bytes(np.float32([1.5]).tobytes())
    with pytest.raises(CaalError, match=r"must lie in \[0, 1\]"):
        read_confidence_file(tmp_path / "b.conf")


def test_evaluate_reports_the_confidences_calibration(tmp_path, capsys):
    """On simulated frames (the confidence model was fitted on real ones) the confidences are calibrated:
    a constant 0.5 would give an ECE near 0.45 here, a model that ignores its features several times 0.05."""
    from caal.cli import main
    from caal.sim.labeling_scene import LabelingSceneSpec, simulate_labeling_dataset

    data = tmp_path / "d"
    simulate_labeling_dataset(data, seed=31, spec=LabelingSceneSpec(num_frames=30), progress=False)
    assert main(["label", str(data), "--masks", str(data / "masks"), "--out", str(tmp_path / "l"), "--quiet"]) == 0
    capsys.readouterr()
    png = tmp_path / "reliability.png"
    assert main(["evaluate", str(data), "--pred", str(tmp_path / "l"), "--truth", str(data / "truth"), "--masks", str(data / "masks"),
                 "--reliability", str(png)]) == 0
    line = [text for text in capsys.readouterr().out.splitlines() if text.startswith("confidence (.conf)")][0]
    ece = float(line.split("expected calibration error ")[1].split(" %")[0]) / 100
    right = float(line.split("points at >= 0.9, ")[1].split(" %")[0]) / 100
    assert ece < 0.08 and right > 0.9, line
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_degenerate_frames():
    """No points, no masks, an empty mask, points on the image border: labels of the right length, no error."""
    robust = LABELING_METHODS.get("robust")()
    config = robust.config()
    empty = masks_from_entries(encode_masks_json([np.zeros((1000, 2000), np.uint8)], [3], ["car"], [0.8]))
    for points in (np.zeros((0, 3)), np.array([[10.0, 0.0, 0.0]])):
        frame = frame_of(points)
        for masks in (rectangle_masks(2000, 1000, (800, 350, 1200, 650)), empty, masks_from_entries([])):
            labels = robust.label(frame, masks, config, ClassMap())
            assert len(labels.instance_id) == len(labels.confidence) == len(points)
    # a car cut by the left image border: its returns at the border keep full membership
    mask = np.zeros((1000, 2000), np.uint8)
    mask[400:600, 0:300] = 1
    masks = masks_from_entries(encode_masks_json([mask], [1], ["car"], [1.0]))
    prob = soft_membership(masks, np.array([[0, 500]]), np.array([True]), np.array([10.0]), (2000, 1000))
    assert prob[0, 0] == pytest.approx(1.0)  # the samples left of the image are not counted against it
    border = frame_of(np.array([[10.0, 9.99, 0.0]]))  # u = 1000 - 1000 * 9.99 / 10 = 1
    assert robust.label(border, masks, config, ClassMap()).instance_id[0] == 1


def test_sigma_settings_are_checked():
    from caal.errors import CaalError

    robust = LABELING_METHODS.get("robust")()
    with pytest.raises(CaalError, match="robust.min_sigma_px .* must not exceed robust.max_sigma_px"):
        robust.config(set_options=["robust.min_sigma_px=50", "robust.max_sigma_px=10"])
    with pytest.raises(CaalError, match="robust.min_membership"):
        robust.config(set_options=["robust.min_membership=0"])


def test_pixel_sigma_adds_the_extrinsics_rotation_uncertainty():
    from caal.labeling.robust import pixel_sigma

    robust = LABELING_METHODS.get("robust")()
    settings = robust.config(set_options=["robust.azimuth_sigma_deg=0.5", "robust.elevation_sigma_deg=1.0"]).robust
    camera = CameraModel(np.array([[1000.0, 0, 1000], [0, 800.0, 500], [0, 0, 1]]), np.zeros(5), 2000, 1000)
    np.testing.assert_allclose(pixel_sigma(RigCalibration(camera, np.eye(4)), settings), [1000 * np.radians(0.5), 800 * np.radians(1.0)])
    # rotation about the camera's y axis moves points along the columns, about x along the rows; about z: left out
    covariance = np.diag([np.radians(0.3) ** 2, np.radians(0.8) ** 2, 1.0, 1e-4, 1e-4, 1e-4])
    np.testing.assert_allclose(pixel_sigma(RigCalibration(camera, np.eye(4), covariance), settings),
                               [1000 * np.radians(np.hypot(0.5, 0.8)), 800 * np.radians(np.hypot(1.0, 0.3))])


def test_elevation_noise_widens_membership_along_the_rows_only():
    masks = rectangle_masks()  # x 80..119, y 30..69
    below, beside = np.array([[100, 75]]), np.array([[75, 50]])  # 6 px below the bottom row, 5 px left of the edge
    valid = np.array([True])
    rows_only = np.array([[1.0, 6.0]])
    assert soft_membership(masks, below, valid, rows_only, (200, 100))[0, 0] > 0
    assert soft_membership(masks, beside, valid, rows_only, (200, 100))[0, 0] == 0


def test_a_bad_conf_file_fails_its_frame_before_it_is_scored(tmp_path, capsys):
    from caal.cli import main
    from caal.sim.labeling_scene import LabelingSceneSpec, simulate_labeling_dataset

    data = tmp_path / "d"
    simulate_labeling_dataset(data, seed=5, spec=LabelingSceneSpec(num_frames=6), progress=False)
    assert main(["label", str(data), "--masks", str(data / "masks"), "--out", str(tmp_path / "l"), "--quiet"]) == 0
    evaluate = ["evaluate", str(data), "--pred", str(tmp_path / "l"), "--truth", str(data / "truth"), "--masks", str(data / "masks")]
    capsys.readouterr()
    main(evaluate)
    whole = [line for line in capsys.readouterr().out.splitlines() if line.startswith("PA ")][0]
    conf = sorted((tmp_path / "l").glob("*.conf"))[0]
    conf.write_bytes(conf.read_bytes()[:-4])  # one value short
    assert main(evaluate) == 2
    out, err = capsys.readouterr()
    assert "1 of 6 frames failed" in err and "confidences for" in err
    short = [line for line in out.splitlines() if line.startswith("PA ")][0]
    assert short != whole  # the failed frame's labels are not in the scores
    conf.unlink()
    assert main(evaluate) == 0
    assert "1 of 6 scored frames have no .conf file" in capsys.readouterr().out


def test_instance_components_link_only_within_an_instance_by_hand():
    """Points on a line 1 m apart, eps 1.5 m: instance 0 holds points 0, 1, 3, 4 (2 is not its candidate, so 0-1 and
    3-4 are two clusters of it), instance 1 holds 1, 2, 3 (one cluster: 1-2-3); a point of both instances is in one
    cluster of each. Worked out by hand; the pairs come in np.nonzero's order, as the memberships give them."""
    from caal.labeling.robust_kernels import linked_components

    points = np.column_stack([np.arange(5.0), np.zeros(5), np.zeros(5)])
    prob = np.zeros((5, 2))
    prob[[0, 1, 3, 4], 0] = 0.8
    prob[[1, 2, 3], 1] = 0.6
    point, instance = np.nonzero(prob)
    cluster = linked_components(points[point], instance, 1.5)
    groups = {}
    for p, j, c in zip(point.tolist(), instance.tolist(), cluster.tolist()):
        groups.setdefault(c, set()).add((p, j))
    assert sorted(map(sorted, groups.values())) == [[(0, 0), (1, 0)], [(1, 1), (2, 1), (3, 1)], [(3, 0), (4, 0)]]
    # each cluster is numbered by its smallest (point, instance) pair's index, in np.nonzero order
    assert all(c == min(k for k, (p, j) in enumerate(zip(point.tolist(), instance.tolist())) if (p, j) in members)
               for c, members in groups.items())


def test_membership_pairs_are_the_dense_memberships_nonzero_entries_in_row_major_order():
    """The pairs the kernel writes are exactly the nonzero entries of the dense table, in np.nonzero's order, and
    ``at`` reads any pair back (0 where there is none), on random masks and points (some invalid, some off the image)."""
    from caal.io.masks import encode_masks_json, masks_from_entries
    from caal.labeling.robust import membership_pairs

    rng = np.random.default_rng(21)
    width, height = 160, 90
    for trial in range(20):
        masks = []
        for _ in range(int(rng.integers(1, 8))):
            mask = np.zeros((height, width), np.uint8)
            u, v = int(rng.integers(0, width)), int(rng.integers(0, height))
            mask[max(v - 20, 0) : v + 20, max(u - 30, 0) : u + 30] = 1
            masks.append(mask)
        rle = masks_from_entries(encode_masks_json(masks, range(1, len(masks) + 1), ["car"] * len(masks), [0.5] * len(masks)), (width, height))
        pixels = np.column_stack([rng.integers(-10, width + 10, 300), rng.integers(-10, height + 10, 300)])
        valid = (pixels[:, 0] >= 0) & (pixels[:, 0] < width) & (pixels[:, 1] >= 0) & (pixels[:, 1] < height) & (rng.random(300) < 0.9)
        pairs = membership_pairs(rle, pixels, valid, np.full(300, 4.0), (width, height))
        dense = soft_membership(rle, pixels, valid, np.full(300, 4.0), (width, height))
        point, mask = np.nonzero(dense)
        assert np.array_equal(pairs.point, point) and np.array_equal(pairs.mask, mask) and np.array_equal(pairs.prob, dense[point, mask])
        assert not np.any(dense[~valid])
        ask_point, ask_mask = rng.integers(0, 300, 500), rng.integers(0, len(masks), 500)
        assert np.array_equal(pairs.at(ask_point, ask_mask), dense[ask_point, ask_mask])


def test_candidate_pairs_drop_weak_and_below_the_mask_points():
    """By hand: point 0 is strong and on mask 0's rows (kept for both masks); point 2's membership of mask 1 is too
    weak; point 3 lies 30 px below mask 0's bottom row 100 with a reach of 20 px (dropped there) and below mask 1
    whose bottom row is -1 (a mask of no pixels bounds nothing: kept)."""
    from caal.labeling.robust_kernels import candidate_pairs

    point, mask = np.array([0, 0, 2, 2, 3, 3]), np.array([0, 1, 0, 1, 0, 1])
    prob = np.array([0.9, 0.9, 0.9, 0.1, 0.9, 0.9])
    rows = np.array([100, 50, 90, 130])
    keep = candidate_pairs(point, mask, prob, rows, np.array([100, -1]), np.full(4, 20.0), 0.5)
    assert keep.tolist() == [True, True, True, False, False, True]
    keep = candidate_pairs(point, mask, prob, rows, np.array([100, -1]), None, 0.5)  # no reach: rows do not matter
    assert keep.tolist() == [True, True, True, False, True, True]


def test_linked_components_equal_scipys_on_random_clouds():
    """The grid kernel's clusters equal single linkage from SciPy (k-d tree pairs within eps, connected components),
    each point labelled with its cluster's smallest index, on 300 random clouds of 1-3000 points in 1-5 groups
    (points of different groups never linked; every third cloud on integer coordinates, so distances tie with eps)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    from caal.labeling.robust_kernels import linked_components

    rng = np.random.default_rng(3)
    for trial in range(300):
        count, eps = int(rng.integers(1, 3000)), float(rng.choice([1.0, 2.0]) if trial % 3 == 0 else rng.uniform(0.1, 3.0))
        xyz = rng.uniform(-30, 30, (count, 3)) * rng.uniform(0.01, 1.0)
        xyz = np.round(xyz) if trial % 3 == 0 else xyz
        group = rng.integers(0, int(rng.integers(1, 6)), count)
        links = cKDTree(np.column_stack([xyz, group * 1e4])).query_pairs(eps, output_type="ndarray")
        graph = coo_matrix((np.ones(len(links)), (links[:, 0], links[:, 1])), shape=(count, count))
        _, component = connected_components(graph, directed=False)
        _, smallest = np.unique(component, return_index=True)
        assert np.array_equal(linked_components(xyz, group, eps), smallest[component]), trial


def test_radix_order_equals_numpys_stable_argsort():
    """The grids' radix sort orders a subset of points by their keys as numpy's stable argsort does: keys of one to
    four 16-bit passes (the largest key at a pass's edge included), ties, a single point."""
    from caal.labeling.robust_kernels import _radix_order

    rng = np.random.default_rng(8)
    for top in (0, 1, 2**16 - 1, 2**16, 2**31 + 5, 2**47, 2**62):
        for size in (1, 50, 5000):
            keys = rng.integers(0, top + 1, 2 * size, dtype=np.int64)
            keys[rng.integers(0, 2 * size)] = top
            order = np.sort(rng.choice(2 * size, size, replace=False)).astype(np.int64)
            expected = order[np.argsort(keys[order], kind="stable")]
            _radix_order(keys, order, np.empty_like(order), np.empty(1 << 16, np.int64))
            assert np.array_equal(order, expected), (top, size)


def test_grid_neighbour_kernels_equal_scipys_k_d_tree():
    """``grown_pairs`` gives what SciPy's k-d tree's pairs closer than the radius give after the formulation it
    replaced (each query point with each near member's instance; numpy's ``isin`` drops the members' own pairs, the
    below-the-mask test the low ones, ``unique`` the repeats), and ``nearest_distance`` the tree's nearest-neighbour
    distances capped at the bound (bit for bit), on 300 random query and point sets of different spreads and sizes
    (a third dense enough for the two-level search; queries outside the points' grid included; every fourth set on
    integer coordinates: ties; queries that are members too, points in two instances)."""
    from scipy.spatial import cKDTree

    from caal.labeling.robust_kernels import grown_pairs, nearest_distance

    rng = np.random.default_rng(5)
    for trial in range(300):
        radius = float(rng.uniform(0.1, 6.0))
        query = rng.uniform(-40, 40, (int(rng.integers(1, 2000)), 3)) * rng.uniform(0.05, 1.0)
        points = rng.uniform(-30, 30, (int(rng.integers(2000, 6000) if trial % 3 == 1 else rng.integers(1, 800)), 3)) * rng.uniform(0.05, 1.0)
        if trial % 4 == 0:
            query, points = np.round(query), np.round(points)
        found = cKDTree(query).sparse_distance_matrix(cKDTree(points), radius, output_type="ndarray")
        found = found[found["v"] < radius]
        masks, universe = int(rng.integers(1, 12)), len(query) + len(points)
        query_point = rng.permutation(universe)[: len(query)]
        member_point = rng.integers(0, universe, len(points))
        member_point[: len(points) // 3] = rng.choice(query_point, len(points) // 3)  # queries that are members already
        member_instance = rng.integers(0, masks, len(points))
        row_px, bottom_px = rng.uniform(0, 100, universe), rng.integers(-1, 100, masks).astype(float)
        reach_px = rng.uniform(0, 20, universe) if trial % 2 else None
        point, instance = query_point[found["i"]], member_instance[found["j"]]
        pair = point * masks + instance
        keep = ~np.isin(pair, member_point * masks + member_instance)
        if reach_px is not None:
            keep &= row_px[point] <= bottom_px[instance] + reach_px[point]
        expected = np.unique(pair[keep])
        got_point, got_instance = grown_pairs(query, query_point, points, member_point, member_instance, masks, radius, row_px, bottom_px, reach_px)
        assert np.array_equal(got_point * masks + got_instance, expected), trial
        gap, _ = cKDTree(points).query(query, distance_upper_bound=radius)
        assert np.array_equal(nearest_distance(query, points, radius), np.minimum(gap, radius)), trial
    points, query = rng.uniform(-30, 30, (25_000, 3)), rng.uniform(-40, 40, (3000, 3))  # the k-d tree's branch
    gap, _ = cKDTree(points).query(query, distance_upper_bound=2.0)
    assert np.array_equal(nearest_distance(query, points, 2.0), np.minimum(gap, 2.0))


def test_warm_up_loads_every_kernel_of_both_methods_in_a_fresh_process():
    """A batch labels :func:`caal.labeling.warm.tiny_frame` before forking its workers so that they inherit the
    compiled kernels: in a fresh process, the warm-up of the robust and the paper method leaves every top-level
    kernel of the labeling path loaded (a kernel the tiny frame stops reaching would be loaded by each worker)."""
    import subprocess
    import sys

    code = (
        "from caal.labeling.warm import warm_up\n"
        "from caal.labeling.methods import LABELING_METHODS\n"
        "from caal.labeling.classes import ClassMap\n"
        "from caal.jit import KERNELS\n"
        "for name in ('robust', 'paper'):\n"
        "    method = LABELING_METHODS.get(name)()\n"
        "    warm_up(method, method.config(), ClassMap())\n"
        "print(' '.join(k.__name__ for k in KERNELS if k.signatures))\n"
    )
    loaded = set(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split())
    assert {"_decode", "_ends", "_boxes", "_columns", "_lookup_all", "_soft_membership", "_cell_keys", "_bounds", "_link", "_grown", "_radix_order", "_nearest", "_centroids_within", "_highest_score",
            "_choose_clusters", "_group_medians", "_candidate_pairs", "_final_choice"} <= loaded


def test_final_choice_equals_numpys_argmax_and_partition():
    """Over the claims as an (N, M) table (0 where a pair has none): each point's instance is ``np.argmax`` of its
    row where that claim is > 0 (the first of equal largest), its membership, score and distance features those of
    that instance, its rival feature the row's second largest claim (``np.partition``, repeats counted) over its
    own; an unlabeled point takes its likeliest mask's membership and score (0 in no mask), distance 1 and whether
    any membership reaches the minimum. On random claims with ties, zeros and 1 to 30 masks, the claims given in a
    shuffled order."""
    from caal.labeling.robust import Membership
    from caal.labeling.robust_kernels import final_choice

    rng = np.random.default_rng(8)
    for masks in (1, 2, 3, 7, 30):
        claim = np.round(rng.uniform(0, 1, (400, masks)), 1) * (rng.random((400, masks)) < 0.4)
        prob = np.round(rng.uniform(0, 1, (400, masks)), 1) * (rng.random((400, masks)) < 0.6)
        distance, joined, scores = rng.uniform(0, 2, (400, masks)), rng.random((400, masks)) < 0.3, rng.uniform(0.2, 1, masks)
        claimed = rng.permutation(np.flatnonzero((claim > 0) | (rng.random((400, masks)) < 0.05)))  # some zero claims listed too
        point, mask = claimed // masks, claimed % masks
        in_mask = np.flatnonzero(prob)
        membership = Membership(in_mask // masks, in_mask % masks, prob.ravel()[in_mask], (400, masks))
        features = np.full((400, 6), -7.0)
        final, grown = final_choice(point, mask, claim[point, mask], distance[point, mask], joined[point, mask], membership, scores, 0.5, features)
        rank, best, likeliest = np.arange(400), np.argmax(claim, axis=1), np.argmax(prob, axis=1)
        labelled = claim[rank, best] > 0
        assert np.array_equal(final, np.where(labelled, best, -1)) and np.array_equal(grown, labelled & joined[rank, best])
        assert np.array_equal(features[:, 0], np.where(labelled, prob[rank, best], prob[rank, likeliest]))
        assert np.array_equal(features[:, 1], np.where(labelled, scores[best], np.where(prob[rank, likeliest] > 0, scores[likeliest], 0.0)))
        assert np.array_equal(features[:, 3], np.where(labelled, distance[rank, best], 1.0))
        second = np.partition(claim, -2, axis=1)[:, -2] if masks > 1 else np.zeros(400)
        assert np.array_equal(features[labelled, 4], second[labelled] / claim[rank, best][labelled])
        assert np.array_equal(features[~labelled, 4], (prob[~labelled] >= 0.5).any(axis=1).astype(float))
        assert np.all(features[:, [2, 5]] == -7.0)  # left to the caller


def test_kernels_work_where_numba_cannot_cache_them(tmp_path):
    """A read-only installation and home leave numba no cache folder (it then refuses ``cache=True`` at import):
    caal compiles its kernels without a cache and labels, with one warning naming NUMBA_CACHE_DIR. Simulated with
    numba's own switch for its cache locators, set to one that never finds a folder. The paper method's kernels (11,
    nested ones among them) show it in half the compile time of the robust method's 20; caal.jit treats all alike."""
    import os
    import subprocess
    import sys

    (tmp_path / "nowhere.py").write_text("class NoLocator:\n    @classmethod\n    def from_function(cls, py_func, path):\n        return None\n")
    code = ("import warnings\nwarnings.simplefilter('always')\n"
            "from caal.labeling.warm import tiny_frame, warm_up\n"
            "from caal.labeling.methods import LABELING_METHODS\n"
            "from caal.labeling.classes import ClassMap\n"
            "method = LABELING_METHODS.get('paper')()\n"
            "frame, masks = tiny_frame()\n"
            "print(int((method.label(frame, masks, method.config(), ClassMap()).instance_id > 0).sum()))\n")
    env = dict(os.environ, NUMBA_CACHE_LOCATOR_CLASSES="nowhere.NoLocator", PYTHONPATH=os.pathsep.join([str(tmp_path), *sys.path]))
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    assert int(done.stdout.split()[-1]) >= 3  # the car's points are labeled
    assert done.stderr.count("NUMBA_CACHE_DIR") == 1


def test_the_farthest_plausible_depth_of_a_mask_hand_computed():
    # a car's 100-row mask with f_y 1000 px: its 1.5 m typical height spans 100 rows at 15 m; factor 2 allows 30 m.
    # A mask without rows, a class without a typical height, or factor 0: no bound
    from caal.labeling.robust import _farthest_depths

    rows = np.array([[100, 199], [-1, -1], [0, 49], [10, 59]])
    np.testing.assert_allclose(_farthest_depths(rows, ["car", "car", "other", "pedestrian"], 1000.0, 2.0), [30.0, np.inf, np.inf, 2 * 1000 * 1.7 / 50])
    assert np.isinf(_farthest_depths(rows, ["car"] * 4, 1000.0, 0.0)).all()


def test_group_medians_equal_numpys_median_per_group():
    """Per group, the kernel's median equals ``np.median`` of the group's values (the two middle values' mean for
    an even count) and, with ``lower``, the lower middle of the sorted values; empty groups give 0. Random groups of
    1-9 values with ties (values rounded), some groups empty, 1-3 columns."""
    from caal.labeling.groups import group_median, group_medians

    rng = np.random.default_rng(11)
    for trial in range(200):
        count = int(rng.integers(1, 12))
        groups = rng.integers(0, count, int(rng.integers(0, 60)))
        values = np.round(rng.normal(0, 3, (len(groups), int(rng.integers(1, 4)))), 1)
        for lower in (False, True):
            got = group_medians(values, groups, count, lower)
            for g in range(count):
                mine = values[groups == g]
                if len(mine) == 0:
                    assert np.all(got[g] == 0), trial
                    continue
                want = np.sort(mine, axis=0)[(len(mine) - 1) // 2] if lower else np.median(mine, axis=0)
                assert np.array_equal(got[g], want), (trial, g, lower)
            assert np.array_equal(group_median(values[:, 0], groups, count, lower), got[:, 0])


def test_unique_indices_equal_numpys_unique():
    """Counting gives ``np.unique(values, return_inverse=True)``: the same distinct values and places, on 200 random
    sets of mask indices (empty ones, repeats, gaps)."""
    from caal.labeling.groups import unique_indices

    rng = np.random.default_rng(13)
    for trial in range(200):
        values = rng.integers(0, int(rng.integers(1, 40)), int(rng.integers(0, 100)))
        distinct, place = unique_indices(values)
        want_distinct, want_place = np.unique(values, return_inverse=True)
        assert np.array_equal(distinct, want_distinct) and np.array_equal(place, want_place), trial


def _chosen_by_the_rules(cluster, instance, point, p, p_weighted, depth, farthest, min_support, support_fraction):
    """The cluster each instance keeps, by the rules of ``choose_clusters``' docstring, one cluster at a time."""
    keep = np.zeros(len(cluster), dtype=bool)
    for j in range(len(farthest)):
        names = sorted({c for c, i in zip(cluster.tolist(), instance.tolist()) if i == j})
        facts = {}
        for c in names:
            members = cluster == c
            mass, weight = float(np.sum(p[members])), float(np.sum(p_weighted[members]))
            near = np.sort(depth[members])[(members.sum() - 1) // 2]
            facts[c] = (mass >= min_support, mass >= min_support and near <= farthest[j], weight, near, int(point[members].min()))
        any_fits = any(f[1] for f in facts.values())
        eligible = {c: (f[1] if any_fits else f[0]) for c, f in facts.items()}
        heaviest = max([facts[c][2] for c in names if eligible[c]], default=0.0)
        strong = [c for c in names if eligible[c] and facts[c][2] >= support_fraction * heaviest]
        if strong:
            keep |= cluster == min(strong, key=lambda c: (facts[c][3], facts[c][4]))
    return keep


def test_choose_clusters_keeps_the_nearest_strong_cluster_of_each_instance():
    """By hand: instance 0 has a near cluster too light to qualify (mass 0.2), a near one of weight 0.8 and a farther
    one of weight 1.0 (the near one holds 80 % >= 30 %: it wins); instance 1's only clusters lie beyond its mask's
    farthest depth, so support alone decides, and its nearest qualifying one wins. Then on 300 random cases the
    kernel keeps exactly what the rules, applied one cluster at a time, keep."""
    from caal.labeling.robust_kernels import choose_clusters, linked_components

    # pairs: 0 (inst 0, light, 5 m), 1-2 (inst 0, 8 m), 3-4 (inst 0, 20 m), 5 (inst 1, 30 m), 6-7 (inst 1, 40 m)
    cluster = np.array([0, 1, 1, 3, 3, 5, 6, 6])
    instance = np.array([0, 0, 0, 0, 0, 1, 1, 1])
    point = np.array([0, 1, 2, 3, 4, 5, 6, 7])
    p = np.array([0.2, 0.9, 0.9, 1.0, 1.0, 0.5, 0.9, 0.9])
    p_weighted = np.array([0.04, 0.4, 0.4, 0.5, 0.5, 0.25, 0.4, 0.4])
    depth = np.array([5.0, 8.0, 8.0, 20.0, 20.0, 30.0, 40.0, 40.0])
    farthest = np.array([25.0, 10.0])
    kept = choose_clusters(cluster, instance, point, p, p_weighted, depth, farthest, 0.3, 0.3)
    assert kept.tolist() == [False, True, True, False, False, True, False, False]
    rng = np.random.default_rng(12)
    for trial in range(300):
        pairs = int(rng.integers(1, 200))
        instance = np.sort(rng.integers(0, int(rng.integers(1, 6)), pairs))
        point = rng.integers(0, 400, pairs)
        xyz = np.column_stack([rng.uniform(0, 30, pairs), rng.uniform(-3, 3, pairs), np.round(rng.uniform(3, 60, pairs))])
        cluster = linked_components(xyz, instance, float(rng.uniform(0.5, 4.0)))
        p = np.round(rng.uniform(0.05, 1.0, pairs), 2)
        farthest = rng.uniform(10, 70, instance.max() + 1)
        args = (cluster, instance, point, p, p**4, xyz[:, 2], farthest, float(rng.uniform(0, 1.5)), float(rng.uniform(0, 1)))
        assert np.array_equal(choose_clusters(*args), _chosen_by_the_rules(*args)), trial


def test_warm_module_leaves_every_methods_kernels_in_the_cache(tmp_path):
    """``python -m caal.labeling.warm`` (what caal demo starts while it calibrates) labels the tiny frame with every
    labeling method, compiling into an empty numba cache: a process after it loads every kernel that labeling
    compiles from the cache (numba's own count of cache hits and misses), robust's and paper's among them."""
    import os
    import subprocess
    import sys

    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    first = subprocess.run([sys.executable, "-m", "caal.labeling.warm"], capture_output=True, text=True, env=env, timeout=600)
    assert first.returncode == 0, first.stderr[-2000:]
    code = ("from caal.labeling.warm import warm_every_method\nwarm_every_method()\nfrom caal.jit import KERNELS\n"
            "for k in KERNELS:\n    if k.signatures:\n        print(k.py_func.__name__, sum(k.stats.cache_hits.values()), sum(k.stats.cache_misses.values()))\n")
    second = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=600)
    assert second.returncode == 0, second.stderr[-2000:]
    counts = {name: (int(hits), int(misses)) for name, hits, misses in (line.split() for line in second.stdout.splitlines())}
    assert {"_choose_clusters", "_link", "_soft_membership", "_lookup_all", "_decode"} <= set(counts)  # robust, paper's lookups, RLE
    assert all(hits >= 1 and misses == 0 for hits, misses in counts.values()), counts
