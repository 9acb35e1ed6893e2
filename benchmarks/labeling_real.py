"""Table IV on the real frames in ../shared/data (View-of-Delft, Astyx, aiMotive), with masks from their 3D boxes,
and the robust method on the same masks (benchmarks/labeling_robust.py uses silhouette masks instead).

The data sets ship no instance masks, so each frame's masks are the convex hulls of its projected
ground-truth boxes, filled far-to-near (occlusion), score 1. Truth: radar points inside a box grown by
``--margin`` (default 0.25 m). Also prints what limits the scores.

    python benchmarks/labeling_real.py [--data ../shared/data] [--margin 0.25]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

from caal.cli.ablate import ablation_table
from caal.sources import open_source
from caal.labeling.association import project_to_image
from caal.labeling.batch import ablate, boxes_truth
from caal.segmentation.box_masks import box_masks

#: name -> (folder under the data root, format)
SETS = {
    "vod": (Path("vod") / "radar" / "training", "vod"),
    "astyx": (Path("astyx"), "astyx"),
    "astyx_extra": (Path("astyx_extra"), "astyx"),
    "aimotive": (Path("aimotive"), "aimotive"),
}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default=str(Path(__file__).resolve().parents[1].parent / "shared" / "data"))
    parser.add_argument("--margin", type=float, default=0.25)
    args = parser.parse_args()
    for name, (sub, fmt) in SETS.items():
        root = Path(args.data) / sub
        if not root.is_dir():
            print(f"{name}: {root} missing, skipped")
            continue
        source = open_source(root, fmt)
        ids = source.frame_ids()
        points = in_image = boxed = boxed_in_image = 0
        with tempfile.TemporaryDirectory() as masks_dir:
            for frame_id, frame in source.read_frames(ids):
                (Path(masks_dir) / f"{frame.image_id}.json").write_text(json.dumps(box_masks(frame)))
                _, _, valid = project_to_image(frame.scan.xyz_radar_m, frame.rig.T_cam_radar, frame.rig.camera, frame.image_size)
                truth = boxes_truth(frame, args.margin) > 0
                points += frame.num_points
                in_image += int(valid.sum())
                boxed += int(truth.sum())
                boxed_in_image += int((truth & valid).sum())
            results, report = ablate(source, masks_dir, None, None, None, args.margin, 1, False)
            robust, _ = ablate(source, masks_dir, None, None, ["default"], args.margin, 1, False, "robust")
        shown = ", ".join(ids) if len(ids) <= 12 else f"{', '.join(ids[:3])}, ..., {ids[-1]}"
        print(f"## {name} ({fmt}): {len(ids)} frames ({shown}); masks = projected 3D-box hulls; truth = inside a box + {args.margin} m")
        print(f"points {points}, in the image {in_image} ({100 * in_image / points:.0f} %), inside a box {boxed}, "
              f"inside a box and in the image {boxed_in_image} ({100 * boxed_in_image / max(in_image, 1):.0f} % of in-image points)")
        print(ablation_table(results))
        r = robust["default"]
        print(f"| robust (caal label's default) | {100 * r['PA']:.2f} | {100 * r['mIoU']:.2f} | {100 * r['precision']:.2f} | {100 * r['recall']:.2f} |")
        if report.failed:
            print("failed:", report.failed)
        print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
