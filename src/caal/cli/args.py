"""The argument types and the option groups several commands share (no numpy: ``caal --help`` stays light)."""

from __future__ import annotations

import argparse

from caal.cores import usable_cores


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors (the project's bad-input policy), exit code 2 as argparse has."""

    def error(self, message: str):
        self.exit(2, f"caal: error: {message} (see {self.prog} --help)\n")


def count_arg(text: str) -> int:
    """A whole number >= 1."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a whole number >= 1, got {text!r}")
    return value


def ranged(low: float, high: float, unit: str = ""):
    """An argparse type: a finite number in [low, high]."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            value = float("nan")
        if not low <= value <= high:  # NaN fails too
            raise argparse.ArgumentTypeError(f"must be a number from {low:g} to {high:g}{unit}, got {text!r}")
        return value

    return parse


def seed_arg(text: str) -> int:
    """``--seed``: a whole number >= 0 (numpy's generators take no negative seed)."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be a whole number >= 0, got {text!r}")
    return value


def workers_arg(text: str) -> int:
    """``--workers``: a whole number >= 1, or ``auto`` (the cores this process may run on)."""
    if text == "auto":
        return usable_cores()
    try:
        return count_arg(text)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(f"must be a whole number >= 1 or auto, got {text!r}") from None


#: ``caal label``'s method when none is named
DEFAULT_LABELING_METHOD = "robust"


def add_config_options(parser: argparse.ArgumentParser, sections: str, example: str = "radar.rcs_min_dbsm=12") -> None:
    parser.add_argument("--config", metavar="YAML", help=f"YAML file overriding the defaults (sections: {sections})")
    parser.add_argument(
        "--set", metavar="SECTION.KEY=VALUE", action="append", default=[], help=f"override one setting, e.g. --set {example} (repeatable)"
    )


def add_source_options(parser: argparse.ArgumentParser, kind: str) -> None:
    """PATH, --format and the options of the stream sources (topics, driver layout, pairing)."""
    from caal.io.radar_layouts import PRESETS
    from caal.sources import SOURCES, source_names

    names = source_names()
    formats = "; ".join(f"{name}: {cls.summary}" for name, cls in SOURCES.items())
    parser.add_argument("source", metavar="PATH", help="a session/recording folder, a data set folder, or a ROS bag")
    parser.add_argument("--format", choices=names, help=f"what PATH is (default: detected from its layout) - {formats}")
    group = parser.add_argument_group("recordings and ROS bags")
    group.add_argument("--image-topic", metavar="TOPIC", help="image topic (Image or CompressedImage); aimotive: the camera's name")
    if kind == "calibration":
        group.add_argument("--radar-topic", metavar="TOPIC", action="append",
                           help="radar topic (PointCloud2 or radar_msgs/RadarScan); repeat it for a rig with several radars")
        group.add_argument("--radar-dir", metavar="NAME", action="append",
                           help="the radar's sub-folder of a session or recording (default radar); repeat it for a rig with several radars")
    elif kind != "segment":
        group.add_argument("--radar-topic", metavar="TOPIC", help="radar topic (PointCloud2 or radar_msgs/RadarScan); aimotive: the radar's name")
    if kind != "segment":
        group.add_argument("--radar-preset", choices=list(PRESETS), help="radar driver layout (default: detected from the field names)")
        group.add_argument("--radar-fields", metavar="MAP", help="generic layout, e.g. x=x,y=y,z=z,velocity=doppler,rcs=rcs (see docs/sources.md)")
        group.add_argument("--max-dt-ms", type=float, metavar="MS", help="largest radar-image stamp difference of a pair (default 50)")
    group.add_argument("--msg", action="append", default=[], metavar="PATH", help="<pkg>/msg/<Name>.msg file or folder for types a bag does not define")
    group.add_argument("--stamps", metavar="MODE", help="bags: frame ids from the header stamps or the bag's log time: header|log|auto, "
                       "or per kind e.g. radar=log,image=header (default auto: header stamps unless they are 0, repeat, run backwards "
                       "or sit over 0.2 s from the log time)")
    if kind == "calibration":
        group.add_argument("--poses", metavar="CSV", help="poses.csv (pose_id,start_ns,end_ns) instead of finding the still windows (any source)")
    if kind != "segment":
        group.add_argument("--camera-info-topic", metavar="TOPIC", help="CameraInfo topic (default: the bag's only one)")
        group.add_argument("--camera", metavar="YAML", help="camera_info YAML with the intrinsics (instead of camera.yaml / a CameraInfo topic)")


def add_labeling_options(parser: argparse.ArgumentParser, masks: bool = True, method_default: str | None = "paper", method: bool = True) -> None:
    from caal.labeling.methods import LABELING_METHODS

    add_source_options(parser, "labeling")
    if masks:
        parser.add_argument("--masks", required=True, help="folder of <image_id>.json instance masks (COCO RLE) or .png + .json")
    parser.add_argument("--calibration", metavar="CALIB", help="rig calibration folder (extrinsics.yaml [+ camera.yaml]) written by caal calibrate; "
                        "required for recordings and bags, replaces a data set's own calibration")
    parser.add_argument("--boxes", help="folder of KITTI label_2 boxes when it is not beside the dataset (View-of-Delft)")
    if method:
        default_text = f"default {method_default}" if method_default else f"default {DEFAULT_LABELING_METHOD}, or paper for its --preset A0-A5/full"
        parser.add_argument("--method", default=method_default, choices=LABELING_METHODS.choices(), help=f"labeling method ({default_text})")


def add_executor_options(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("beyond one machine (optional extra: pip install 'caal[ray]')")
    group.add_argument("--executor", choices=["local", "ray"], default="local",
                       help="local: processes on this machine (default); ray: Ray tasks (inputs and --out on storage every node sees)")
    group.add_argument("--ray-address", metavar="ADDRESS", help="a running Ray cluster (auto, or ray://HOST:10001); default: a local Ray of --workers CPUs")


def add_sim_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--poses", type=int, default=24, help="target poses (default 24, as the paper)")
    parser.add_argument("--images-per-pose", type=count_arg, default=2)
    parser.add_argument("--radar-frames-per-pose", type=count_arg, default=3)
    parser.add_argument("--reflector-offset-m", type=ranged(0, 0.5, " m"), default=0.0, help="apex distance behind the board (default 0)")
    parser.add_argument("--max-tilt-deg", type=ranged(0, 80, " deg"), default=25.0, help="largest board tilt about each axis")


def labeling_presets() -> list[str]:
    from caal.labeling.methods import LABELING_METHODS

    return list(dict.fromkeys(name for method in LABELING_METHODS.choices() for name in LABELING_METHODS.get(method).presets))
