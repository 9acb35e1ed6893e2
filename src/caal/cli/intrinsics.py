"""``caal intrinsics``: the camera model from board images or a bag."""

from __future__ import annotations

import sys
from pathlib import Path

from caal.errors import CaalError
from caal.io.outputs import check_output_file
from caal.cli.common import EXIT_OK


def add_arguments(p) -> None:
    """The command's arguments."""
    p.add_argument("source", metavar="IMAGES|BAG", help="a folder of images (or its images/ sub-folder), or a bag")
    p.add_argument("--target", help="target.yaml of the board (default: caal's 7x4 inner corners, 30 mm squares)")
    p.add_argument("--out", required=True, help="camera.yaml to write (ROS camera_info with intrinsics_sigma); its _coverage.png beside it")
    p.add_argument("--model", choices=["plumb_bob", "rational_polynomial", "equidistant"], default="plumb_bob",
                   help="lens model: plumb_bob (k1 k2 p1 p2 k3, default), rational_polynomial (wide angle, k1-k6), equidistant (fisheye)")
    p.add_argument("--image-topic", help="bag: the image topic (default: the only one)")
    p.add_argument("--msg", action="append", default=[], help="bag: .msg file or folder with message definitions the bag lacks")
    p.add_argument("--max-images", type=int, default=60, help="search at most this many images, spread evenly (default 60)")
    p.add_argument("--camera-name", default="camera", help="camera_name in camera.yaml")
    p.add_argument("--force", action="store_true", help="replace a camera.yaml (and coverage picture) caal intrinsics wrote before; "
                   "a camera.yaml of any other origin is never replaced")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args) -> int:
    from caal.calibration.windows import spread
    from caal.intrinsics import MIN_VIEWS, calibrate_camera, coverage_png, coverage_text, detect_views, image_files
    from caal.io.atomic import write_files_atomic
    from caal.io.camera_info import camera_info_text
    from caal.io.outputs import header_line, tag_png
    from caal.io.target import TargetSpec, read_target
    from caal.model import CameraImage
    from caal.progress import progress as progress_bar

    source = Path(args.source)
    out = check_output_file(args.out, [args.source, args.target], suffix=".yaml", kind="camera yaml", force=args.force)
    report = check_output_file(out.with_name(out.stem + "_coverage.png"), [args.source, args.target], "the coverage picture", kind="coverage png", force=args.force)
    target = read_target(args.target) if args.target else TargetSpec()
    if args.max_images < MIN_VIEWS:  # a fit needs this many views
        raise CaalError(f"--max-images must be at least {MIN_VIEWS}, got {args.max_images}")
    if not source.exists():
        raise CaalError("not found", source)
    if source.is_dir() and not (source / "metadata.yaml").exists():
        images = [CameraImage(p.stem, None, path=p) for p in spread(image_files(source), args.max_images)]
        if not images:
            raise CaalError("no .png or .jpg images here (nor in an images/ sub-folder)", source)
    else:
        from caal.sources.base import SourceOptions
        from caal.sources.rosbag import BagSource

        bag = BagSource(source, SourceOptions(image_topic=args.image_topic, msg_paths=list(args.msg)))
        images = list(bag.images(spread(list(bag.image_stamps()), args.max_images)))
        if not images:
            raise CaalError("no readable image on the image topic", source)
    with progress_bar(total=len(images), desc="board search", unit="image", enabled=not args.quiet) as bar:
        views, missing, size = detect_views(images, target, bar.update)
    if not views:
        cols, rows = target.inner_corners
        raise CaalError(f"the board was found in none of the {len(images)} images searched: check the target's inner_corners "
                        f"({cols} x {rows}: inner corners, where four squares meet, not squares) and pattern ({target.pattern})", args.target or source)
    result = calibrate_camera(views, size, args.model, args.camera_name)
    write_files_atomic(out.parent, {out.name: header_line("camera yaml", "caal intrinsics") + camera_info_text(result.camera),
                                    report.name: tag_png(coverage_png(result), "coverage png")}, replace=args.force)
    camera, sigma = result.camera, result.camera.intrinsics_sigma
    print(f"board found in {len(views)} of {len(images)} images")
    unreadable = [why for why in missing if not why.endswith(": no board")]
    no_board = [why for why in missing if why.endswith(": no board")]
    for why in no_board[:10]:
        print(f"  {why}")
    if len(no_board) > 10:
        print(f"  ... and {len(no_board) - 10} more without a board")
    for why in unreadable:
        print(f"  skipped image {why}", file=sys.stderr)
    if unreadable:
        print(f"caal: warning: {len(unreadable)} images could not be read and were skipped (listed above)", file=sys.stderr)
    for where, rms in result.dropped:
        print(f"  dropped {where}: RMS {rms:.2f} px, far above the other views'")
    print(f"{camera.distortion_model}: RMS {result.rms_px:.3f} px over {len(result.views)} views (per view {result.view_rms_px.min():.3f}-{result.view_rms_px.max():.3f} px)")
    for name, value in zip(camera.parameter_names, camera.parameters):
        print(f"  {name:>3} = {value:12.6g}  +- {sigma[name]:.3g}")
    print("coverage of the image by detected corners (# seen, . not):")
    for line in coverage_text(result.coverage):
        print(line)
    extra_terms = [n for n in camera.parameter_names[6:] if sigma[n] > abs(camera.parameters[camera.parameter_names.index(n)])]
    if camera.distortion_model != "plumb_bob" and (result.coverage.mean() < 0.5 or extra_terms):
        print(f"caal: warning: {camera.distortion_model}'s extra terms are poorly fixed by views covering {100 * result.coverage.mean():.0f} % of the image "
              "(they trade against each other); add views near the image's edges and corners, or use --model plumb_bob", file=sys.stderr)
    print(f"wrote {out}")
    print(f"wrote {report}")
    return EXIT_OK
