"""caal view: the static page (counts checked against edits made by hand, rendered in headless Chromium where
installed) and the Rerun recording (read back: points, classes and confidences as written)."""

import re
import shutil
import subprocess

import numpy as np
import pytest

from caal.cli import main
from caal.io.labels import read_confidence_file, read_label_file, write_label_file
from caal.io.masks import read_frame_masks
from caal.labeling.association import project_to_image
from caal.sim.labeling_scene import LabelingSceneSpec, simulate_labeling_dataset
from caal.sources import open_source

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")


@pytest.fixture(scope="module")
def labeled(tmp_path_factory):
    root = tmp_path_factory.mktemp("view")
    data, labels = root / "data", root / "labels"
    simulate_labeling_dataset(data, seed=8, spec=LabelingSceneSpec(num_frames=6), progress=False)
    assert main(["label", str(data), "--masks", str(data / "masks"), "--out", str(labels), "--quiet"]) == 0
    return data, labels


def counts(page: str, frame_id: str) -> list[int]:
    row = re.search(rf"<tr><td>{frame_id}</td>(.*?)</tr>", page).group(1)
    return [int(v) for v in re.findall(r"<td>(\d+)</td>", row)]


def test_the_page_counts_points_removed_and_added_and_renders(labeled, tmp_path):
    data, labels = labeled
    edited = tmp_path / "edited"
    shutil.copytree(labels, edited)
    # by hand: unlabel one point that projects inside a mask, label one point that projects inside none
    frame = dict(open_source(data).read_frames(["00001"]))["00001"]
    masks = read_frame_masks(data / "masks", frame.image_id)
    pixels, _, valid = project_to_image(frame.scan.xyz_radar_m, frame.rig.T_cam_radar, frame.rig.camera, (masks.size[1], masks.size[0]))
    member = np.zeros((frame.num_points, len(masks)), bool)
    member[valid] = masks.lookup(pixels[valid, 0], pixels[valid, 1])
    class_id, instance_id = read_label_file(labels / "00001.label", frame.num_points)
    inside_labeled = np.flatnonzero(valid & member.any(axis=1) & (instance_id > 0))[0]
    outside_unlabeled = np.flatnonzero(valid & ~member.any(axis=1) & (instance_id == 0))[0]
    class_id, instance_id = class_id.copy(), instance_id.copy()
    class_id[inside_labeled], instance_id[inside_labeled] = 0, 0
    class_id[outside_unlabeled], instance_id[outside_unlabeled] = 1, masks.ids[0]
    write_label_file(edited / "00001.label", (instance_id.astype(np.uint32) << 16) | class_id)

    pages = {}
    for name, folder in (("written", labels), ("edited", edited)):
        out = tmp_path / f"page_{name}"
        assert main(["view", str(data), "--labels", str(folder), "--masks", str(data / "masks"), "--html", str(out)]) == 0
        pages[name] = (out / "index.html").read_text()
        assert len(list((out / "frames").glob("*.jpg"))) == 6
    in_view, labeled_before, removed, added, _ = counts(pages["written"], "00001")
    assert in_view == int(valid.sum())
    assert counts(pages["edited"], "00001")[1:4] == [labeled_before, removed + 1, added + 1]  # one off, one on

    if CHROMIUM is None:
        pytest.skip("no chromium to render the page (Debian: apt-get install chromium)")
    shot = tmp_path / "shot.png"
    subprocess.run([CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
                    "--no-first-run", f"--user-data-dir={tmp_path / 'profile'}", "--window-size=1400,1200", f"--screenshot={shot}",
                    (tmp_path / "page_written" / "index.html").as_uri()], check=True, capture_output=True, timeout=60)
    import cv2

    picture = cv2.imread(str(shot))
    assert picture.shape[:2] == (1200, 1400)
    # the overlays are drawn: far more colours than a page of text on a dark background
    assert len(np.unique(picture.reshape(-1, 3) // 16, axis=0)) > 50


def test_the_recording_holds_the_written_points_classes_and_confidences(labeled, tmp_path):
    rerun = pytest.importorskip("rerun", reason="the view extra (rerun-sdk) is not installed")
    from rerun.chunk import RrdReader

    data, labels = labeled
    out = tmp_path / "review.rrd"
    assert main(["view", str(data), "--labels", str(labels), "--masks", str(data / "masks"), "--out", str(out)]) == 0
    columns = {}
    for chunk in RrdReader(str(out)).store().stream():
        if str(chunk.entity_path) == "/world/radar/by_class":
            batch = chunk.to_record_batch()
            for name in batch.schema.names:
                if name == "frame" or name.endswith(("positions", "class_ids", "confidence")):
                    columns.setdefault(name, []).extend(batch.column(name).to_pylist())
    frames = columns[next(n for n in columns if n == "frame")]
    position_column = next(n for n in columns if n.endswith("Points3D:positions"))
    class_column = next(n for n in columns if n.endswith("Points3D:class_ids"))
    confidence_column = next(n for n in columns if n.endswith("confidence"))
    assert sorted(frames) == list(range(6))
    source = open_source(data)
    for frame_id, frame in source.read_frames(source.frame_ids()):
        row = frames.index(int(frame_id))
        class_id, _ = read_label_file(labels / f"{frame_id}.label", frame.num_points)
        np.testing.assert_allclose(np.array(columns[position_column][row]), frame.scan.xyz_radar_m, atol=1e-5)
        np.testing.assert_array_equal(columns[class_column][row], class_id)
        np.testing.assert_allclose(columns[confidence_column][row], read_confidence_file(labels / f"{frame_id}.conf"), atol=1e-6)


def test_the_calibration_recording_puts_boards_and_apexes_where_the_simulator_had_them(tmp_path):
    pytest.importorskip("rerun", reason="the view extra (rerun-sdk) is not installed")
    import yaml
    from rerun.chunk import RrdReader

    from caal.io.target import read_target

    session, calibration, out = tmp_path / "session", tmp_path / "calib", tmp_path / "calib.rrd"
    # 10 poses of one image: what a board or an apex in the wrong place would show needs no more
    assert main(["simulate", "calibration", "--out", str(session), "--seed", "2", "--poses", "10", "--images-per-pose", "1", "--quiet"]) == 0
    assert main(["calibrate", str(session), "--out", str(calibration), "--quiet"]) == 0
    assert main(["view", str(session), "--calibration", str(calibration), "--out", str(out)]) == 0
    logged = {}
    for chunk in RrdReader(str(out)).store().stream():
        path = str(chunk.entity_path)
        if path.startswith("/world/boards/") and path.endswith(("/corners", "/apex")):
            batch = chunk.to_record_batch()
            column = next(n for n in batch.schema.names if n.endswith("Points3D:positions"))
            logged[path] = np.array(batch.column(column).to_pylist()[0])
    truth = yaml.safe_load((session / "truth.yaml").read_text())
    T_true = np.array(truth["T_cam_radar"])
    grid = read_target(session / "target.yaml").corner_grid_board_m()
    boards, apexes = 0, []
    for pose in truth["poses"]:
        T_cam_board = np.array(pose["T_cam_board"])
        corners = logged.get(f"/world/boards/{pose['pose_id']}/corners")
        if corners is not None:  # the board's corners from PnP, against the simulator's board pose
            boards += 1
            true_corners = grid @ T_cam_board[:3, :3].T + T_cam_board[:3, 3]
            # as sets (a detector may number the corners from either end of the board); a PnP depth of a small board far
            # off is good to ~2 % (seen: 0.02-2.0 %, along the viewing ray)
            gaps = np.linalg.norm(corners[:, None] - true_corners[None], axis=2)
            tolerance = 0.01 + 0.03 * np.linalg.norm(T_cam_board[:3, 3])
            assert gaps.min(axis=0).max() < tolerance and gaps.min(axis=1).max() < tolerance
        apex = logged.get(f"/world/boards/{pose['pose_id']}/apex")
        if apex is not None:  # the radar's reflector under the estimated extrinsic, against the true apex
            true_apex = T_true[:3, :3] @ np.array(pose["apex_radar_m"]) + T_true[:3, 3]
            apexes.append(np.linalg.norm(apex[0] - true_apex))
    # the reflector as detected (its strongest return, radar noise) lies near the true apex; a wrong or inverted
    # transform would put it metres away
    assert boards >= 8 and len(apexes) >= 8 and np.median(apexes) < 0.1 and max(apexes) < 0.3


def test_a_bag_review_shows_each_frame_with_its_paired_image(tmp_path):
    pytest.importorskip("rerun", reason="the view extra (rerun-sdk) is not installed")
    from rerun.chunk import RrdReader

    bag, sim, labels = tmp_path / "drive.bag", tmp_path / "sim", tmp_path / "labels"
    assert main(["simulate", "labeling", "--bag", str(bag), "--out", str(sim), "--frames", "5", "--quiet"]) == 0
    calibration = ["--calibration", str(sim / "calibration")]
    assert main(["label", str(bag), *calibration, "--masks", str(sim / "masks"), "--out", str(labels), "--quiet"]) == 0
    out = tmp_path / "bag.rrd"
    assert main(["view", str(bag), *calibration, "--labels", str(labels), "--masks", str(sim / "masks"), "--out", str(out)]) == 0
    frames_with_image = set()
    for chunk in RrdReader(str(out)).store().stream():
        if str(chunk.entity_path) == "/world/camera/image":
            batch = chunk.to_record_batch()
            blob = next((n for n in batch.schema.names if n.endswith("EncodedImage:blob")), None)
            if blob is not None:
                for frame, value in zip(batch.column("frame").to_pylist(), batch.column(blob).to_pylist()):
                    if value:
                        frames_with_image.add(frame)
    assert frames_with_image == set(range(5))  # every frame's JPEG, as the bag carries it
