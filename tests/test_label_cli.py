"""Labeling end to end on simulated and (when present) real data; bad frames are skipped, not fatal."""

import json
import shutil

import numpy as np
import pytest

from caal.cli import main
from caal.config import load_labeling_config
from caal.sources import open_source
from caal.io.labels import read_label_file
from caal.labeling.batch import ablate
from caal.segmentation.box_masks import box_masks
from caal.sim.labeling_scene import LabelingSceneSpec, simulate_labeling_dataset

from conftest import shared_data


@pytest.fixture(scope="module")
def sim_dataset(tmp_path_factory):
    path = tmp_path_factory.mktemp("lab") / "dataset"
    simulate_labeling_dataset(path, seed=3, spec=LabelingSceneSpec(num_frames=60), progress=False)
    return path


def test_label_and_evaluate(sim_dataset, tmp_path, capsys):
    out = tmp_path / "labels"
    assert main(["label", str(sim_dataset), "--format", "vod", "--masks", str(sim_dataset / "masks"), "--out", str(out), "--quiet", "--workers", "2"]) == 0
    source = open_source(sim_dataset, "vod")
    classes = json.loads((out / "classes.json").read_text())
    # the fixed class map, whatever the batch holds; the simulator's COCO names map onto it
    assert classes == {"0": "unlabeled", "1": "car", "2": "pedestrian", "3": "cyclist", "4": "truck", "5": "bus", "6": "motorcycle", "7": "other"}
    expected_class = {"car": 1, "person": 2, "bicycle": 3, "truck": 4}
    for frame_id, frame in source.read_frames(source.frame_ids()[:5]):
        class_id, instance_id = read_label_file(out / f"{frame_id}.label", frame.num_points)
        masks = json.loads((sim_dataset / "masks" / f"{frame_id}.json").read_text())
        assert set(np.unique(instance_id)) <= {0} | {m["id"] for m in masks}  # instance id = the mask's id
        for m in masks:  # class id follows the mask's label
            assert set(np.unique(class_id[instance_id == m["id"]])) <= {expected_class[m["label"]]}
        assert ((class_id == 0) == (instance_id == 0)).all()
        stats = json.loads((out / f"{frame_id}.json").read_text())
        assert stats["points_labeled"] == int((instance_id > 0).sum())
    capsys.readouterr()
    assert main(["evaluate", str(sim_dataset), "--format", "vod", "--pred", str(out), "--truth", str(sim_dataset / "truth"), "--masks", str(sim_dataset / "masks")]) == 0
    out_text = capsys.readouterr().out
    line = [text for text in out_text.splitlines() if text.startswith("PA ")][0]
    pa = float(line.split("PA ")[1].split(" %")[0])
    assert pa > 85.0
    panoptic = [text for text in out_text.splitlines() if text.startswith("panoptic")][0]
    assert 0 < float(panoptic.split("PQ ")[1].split(" %")[0]) < 100


def test_labels_that_are_the_truth_score_full_panoptic_quality(sim_dataset, tmp_path, capsys):
    # the truth written as predictions (its own class names, mapped by name): every instance found exactly
    from caal.labeling.batch import evaluate_labels
    from caal.labeling.classes import ClassMap
    from caal.io.labels import classes_json_text, pack_labels, write_label_file

    source = open_source(sim_dataset, "vod")
    truth_names = json.loads((sim_dataset / "truth" / "classes.json").read_text())
    ours = ClassMap()
    pred = tmp_path / "pred"
    pred.mkdir()
    (pred / "classes.json").write_text(classes_json_text(ours.names_by_id()))
    dropped = None
    for frame_id, frame in source.read_frames(source.frame_ids()):
        class_id, instance = read_label_file(sim_dataset / "truth" / f"{frame_id}.label", frame.num_points)
        mapped = np.array([0 if c == 0 else ours.class_id(truth_names[str(c)]) for c in class_id], dtype=np.uint16)
        if dropped is None and (instance > 0).any():  # one instance left out in the first frame that has one
            dropped = int(instance[instance > 0][0])
            mapped[instance == dropped], instance = 0, np.where(instance == dropped, 0, instance)
        write_label_file(pred / f"{frame_id}.label", pack_labels(mapped, instance))
    scores, report = evaluate_labels(pred, source, sim_dataset / "truth", masks_dir=sim_dataset / "masks")
    p = scores["panoptic"]
    n = p["true_instances"]
    assert p["instance_precision"] == 1.0 and p["SQ"] == pytest.approx(1.0)
    # the one left out: recall (n - 1) / n, its IoU 0 in the mean (when it projects into the image)
    assert p["instance_recall"] == pytest.approx((n - 1) / n) and p["mIoU_all"] == pytest.approx((n - 1) / n)


def test_stage_effects_have_the_papers_sign(sim_dataset):
    results, report = ablate(open_source(sim_dataset, "vod"), sim_dataset / "masks", sim_dataset / "truth", progress=False)
    assert not report.failed
    a0, a1, a4, full = (results[k] for k in ("A0", "A1", "A4", "full"))
    assert a1["PA"] > a0["PA"] and a1["precision"] > a0["precision"] + 0.05  # depth removes background
    assert a4["PA"] > a0["PA"] and full["PA"] >= a4["PA"] - 1e-9
    assert full["mIoU"] > a0["mIoU"]


def test_bad_frames_are_skipped_and_reported(sim_dataset, tmp_path, capsys):
    data = tmp_path / "data"
    shutil.copytree(sim_dataset, data)
    ids = open_source(data, "vod").frame_ids()
    (data / "velodyne" / f"{ids[0]}.bin").write_bytes(b"\0" * 30)  # not a whole number of 7-float points
    entries = json.loads((data / "masks" / f"{ids[1]}.json").read_text())
    entries[0]["segmentation"]["counts"] = "0"
    (data / "masks" / f"{ids[1]}.json").write_text(json.dumps(entries))
    points = np.fromfile(data / "velodyne" / f"{ids[2]}.bin", dtype="<f4")
    points[3] = np.nan
    points.tofile(data / "velodyne" / f"{ids[2]}.bin")
    calib = (data / "calib" / f"{ids[3]}.txt").read_text().replace("Tr_velo_to_cam", "Tr_velo_to_xyz")
    (data / "calib" / f"{ids[3]}.txt").write_text(calib)
    out = tmp_path / "labels"
    code = main(["label", str(data), "--format", "vod", "--masks", str(data / "masks"), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2
    assert "not a whole number of 7-float points" in err and "invalid RLE" in err and "NaN or inf" in err and "missing key Tr_velo_to_cam" in err
    assert "4 of 60 frames failed" in err
    for bad in ids[:4]:
        assert not (out / f"{bad}.label").exists()
    assert len(list(out.glob("*.label"))) == 56
    assert not list(out.glob(".*tmp*"))


def _real_ablation(root, fmt, tmp_path):
    source = open_source(root, fmt)
    masks_dir = tmp_path / "masks"
    masks_dir.mkdir()
    for frame_id, frame in source.read_frames(source.frame_ids()):
        (masks_dir / f"{frame.image_id}.json").write_text(json.dumps(box_masks(frame)))
    results, report = ablate(source, masks_dir, None, load_labeling_config(), progress=False)
    assert not report.failed, report.failed
    return results


def test_real_vod_with_box_masks(tmp_path):
    root = shared_data("vod") / "radar" / "training"
    results = _real_ablation(root, "vod", tmp_path)
    # box-hull masks hold much background (precision ~35 %): depth consistency must remove most of it
    assert results["A0"]["recall"] > 0.6
    assert results["A1"]["precision"] > results["A0"]["precision"] + 0.15
    assert results["full"]["PA"] > results["A0"]["PA"] + 0.05


def test_real_astyx_with_box_masks(tmp_path):
    results = _real_ablation(shared_data("astyx"), "astyx", tmp_path)
    assert results["A0"]["recall"] > 0.6
    assert results["A1"]["precision"] > results["A0"]["precision"] + 0.15
    assert results["full"]["PA"] > results["A0"]["PA"] + 0.03


def test_classes_file_sets_the_ids(sim_dataset, tmp_path, capsys):
    (tmp_path / "classes.yaml").write_text("classes: [vehicle, vru]\naliases: {car: vehicle, truck: vehicle, person: vru, bicycle: vru}\n")
    out = tmp_path / "labels"
    assert main(["label", str(sim_dataset), "--masks", str(sim_dataset / "masks"), "--out", str(out), "--classes", str(tmp_path / "classes.yaml"), "--quiet"]) == 0
    assert json.loads((out / "classes.json").read_text()) == {"0": "unlabeled", "1": "vehicle", "2": "vru", "3": "other"}
    source = open_source(sim_dataset)  # detected: a View-of-Delft layout
    assert source.name == "vod"
    expected = {"car": 1, "truck": 1, "person": 2, "bicycle": 2}
    for frame_id, frame in source.read_frames(source.frame_ids()[:5]):
        class_id, instance_id = read_label_file(out / f"{frame_id}.label", frame.num_points)
        for m in json.loads((sim_dataset / "masks" / f"{frame_id}.json").read_text()):
            assert set(np.unique(class_id[instance_id == m["id"]])) <= {expected[m["label"]]}
    (tmp_path / "bad.yaml").write_text("classes: car\n")
    assert main(["label", str(sim_dataset), "--masks", str(sim_dataset / "masks"), "--out", str(tmp_path / "l2"), "--classes", str(tmp_path / "bad.yaml")]) == 2
    assert "'classes' must be a non-empty list" in capsys.readouterr().err


def test_ablate_scores_panoptic_quality_as_evaluate_does(sim_dataset, tmp_path):
    from caal.labeling.batch import evaluate_labels

    out = tmp_path / "labels"
    assert main(["label", str(sim_dataset), "--format", "vod", "--masks", str(sim_dataset / "masks"), "--out", str(out), "--quiet", "--method", "robust"]) == 0
    evaluated, _ = evaluate_labels(out, open_source(sim_dataset, "vod"), sim_dataset / "truth", masks_dir=sim_dataset / "masks")
    results, report = ablate(open_source(sim_dataset, "vod"), sim_dataset / "masks", sim_dataset / "truth", presets=["default"], method="robust",
                             progress=False, out_dir=tmp_path / "ablation")
    assert not report.failed
    for key in ("PQ", "SQ", "RQ", "mIoU_all", "instance_recall", "instance_precision"):
        assert results["default"]["panoptic"][key] == pytest.approx(evaluated["panoptic"][key]), key
    # a rerun resumes from the kept frames, panoptic counts included
    again, report = ablate(open_source(sim_dataset, "vod"), sim_dataset / "masks", sim_dataset / "truth", presets=["default"], method="robust",
                           progress=False, out_dir=tmp_path / "ablation")
    assert report.resumed == len(report.done) > 0
    assert again["default"]["panoptic"]["PQ"] == pytest.approx(results["default"]["panoptic"]["PQ"])


def test_caals_processes_keep_freed_memory_on_glibc():
    """glibc's mallopt takes the settings (a wrong parameter number or value makes it return 0); elsewhere
    nothing is changed and it says so."""
    import platform
    import subprocess
    import sys

    # in a child process: the setting is process-wide, and the test's own process is a caller's
    script = "from caal.memory import keep_freed_memory; print(keep_freed_memory())"
    said = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True).stdout.strip()
    assert said == str(sys.platform.startswith("linux") and platform.libc_ver()[0] == "glibc")
