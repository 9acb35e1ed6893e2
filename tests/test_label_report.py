"""The report every ``caal label`` run writes: its figures against counts made independently from the written
labels and the masks, across a resumed run, with a skipped frame."""

import json
import re
from collections import Counter

import cv2
import numpy as np

from caal.cli import main
from caal.io.labels import read_label_file
from caal.labeling.classes import ClassMap
from caal.labeling.report import OVERLAY_FRAMES, PANEL_WIDTH_PX
from caal.sim.labeling_scene import LabelingSceneSpec, simulate_labeling_dataset


def class_table(report: str) -> dict[str, tuple[int, int, int]]:
    section = report.split("## Points per class and stage")[1].split("##")[0]
    return {m[0]: (int(m[1]), int(m[2]), int(m[3])) for m in re.findall(r"^\| (\w+) \| (\d+) \| (\d+) \| (\d+) \|", section, re.M)}


def test_the_report_counts_what_the_labels_and_masks_hold_and_survives_a_resume(tmp_path, capsys):
    data = tmp_path / "data"
    simulate_labeling_dataset(data, seed=4, spec=LabelingSceneSpec(num_frames=30), progress=False)
    (data / "masks" / "00007.json").write_text("[{broken")  # one frame cannot be labeled
    out = tmp_path / "labels"
    assert main(["label", str(data), "--masks", str(data / "masks"), "--out", str(out), "--method", "paper", "--quiet", "--workers", "1"]) == 2
    report = (out / "report.md").read_text()
    assert "## Frames skipped (1)" in report and "00007" in report and "malformed JSON" in report

    # independent counts: points per class from the .label files, instances per class from the masks files
    names = ClassMap().names_by_id()
    points, instances, masks_total = Counter(), Counter(), 0
    class_map = ClassMap()
    for label_file in sorted(out.glob("*.label")):
        class_id, _ = read_label_file(label_file)
        for cid, n in zip(*np.unique(class_id[class_id > 0], return_counts=True)):
            points[names[int(cid)]] += int(n)
        entries = json.loads((data / "masks" / f"{label_file.stem}.json").read_text())
        masks_total += len(entries)
        for entry in entries:
            instances[class_map.names_by_id()[int(class_map.class_ids([entry["label"]])[0])]] += 1
    table = class_table(report)
    assert sum(points.values()) > 100 and len(table) >= 3
    for name, (count, coarse, completed) in table.items():
        assert coarse + completed == points[name], name
        assert count == instances[name], name
    sizes = report.split("## Points per instance")[1].split("##")[0]
    assert sum(int(n) for n in re.findall(r"^\| [\d+-]+ \| (\d+) \|", sizes, re.M)) == masks_total

    picture = cv2.imdecode(np.fromfile(out / "report.png", np.uint8), cv2.IMREAD_COLOR)
    height, width = json.loads((data / "masks" / "00000.json").read_text())[0]["segmentation"]["size"]
    assert picture.shape[:2] == (OVERLAY_FRAMES // 3 * round(PANEL_WIDTH_PX * height / width), 3 * PANEL_WIDTH_PX)  # 12 panels, 3 a row

    # a rerun resumes every frame and reports the same figures, the kept frames read back from their sidecars
    capsys.readouterr()
    assert main(["label", str(data), "--masks", str(data / "masks"), "--out", str(out), "--method", "paper", "--quiet", "--workers", "1"]) == 2
    again = (out / "report.md").read_text()
    assert "0 labeled in this run" in again and "29 kept from an earlier run" in again
    assert class_table(again) == table


def test_a_frame_without_masks_and_without_a_known_image_size_is_reported_not_drawn(tmp_path):
    data = tmp_path / "data"
    simulate_labeling_dataset(data, seed=5, spec=LabelingSceneSpec(num_frames=3), progress=False)
    for path in (data / "masks").glob("*.json"):
        path.write_text("[]")  # no instances: nothing tells the image size (no images, a camera model without one)
    out = tmp_path / "labels"
    assert main(["label", str(data), "--masks", str(data / "masks"), "--out", str(out), "--quiet", "--workers", "1"]) == 0
    assert "3 labeled in this run" in (out / "report.md").read_text()
    assert not (out / "report.png").exists()
    for label_file in out.glob("*.label"):
        assert not read_label_file(label_file)[1].any()  # no masks: nothing labeled
