"""What several commands do with their parsed arguments: open the source, print what it said and skipped, report failed frames, fingerprint a resumable run."""

from __future__ import annotations

import math
import sys
from pathlib import Path

from caal.errors import CaalError


#: exit codes (README): 0 done, 2 bad input or failed frames, 3 implausible result, 130 interrupted, 141 output pipe closed
EXIT_OK, EXIT_BUG, EXIT_INPUT, EXIT_POOR, EXIT_INTERRUPTED, EXIT_PIPE = 0, 1, 2, 3, 130, 141


def source_from_args(args, calibration=None, target=None):
    from caal.io.camera_info import read_camera_info
    from caal.sources import open_source
    from caal.sources.base import DEFAULT_MAX_DT_NS, SourceOptions

    max_dt_ms = getattr(args, "max_dt_ms", None)
    if max_dt_ms is not None and not 0 < max_dt_ms <= 10_000:
        raise CaalError(f"--max-dt-ms must be from 0 to 10000 ms (a pair's stamps farther apart are not one moment), got {max_dt_ms}")
    radar_topic = getattr(args, "radar_topic", None)
    radar_dirs = getattr(args, "radar_dir", None) or ["radar"]
    options = SourceOptions(
        image_topic=args.image_topic,
        radar_topic=radar_topic[0] if isinstance(radar_topic, list) else radar_topic,
        radar_dir=radar_dirs[0],
        camera_info_topic=getattr(args, "camera_info_topic", None),
        camera=read_camera_info(args.camera) if getattr(args, "camera", None) else None,
        target=target,
        calibration=calibration,
        radar_preset=getattr(args, "radar_preset", None),
        radar_fields=getattr(args, "radar_fields", None),
        max_dt_ns=DEFAULT_MAX_DT_NS if max_dt_ms is None else int(round(max_dt_ms * 1e6)),
        labels_dir=getattr(args, "boxes", None),
        msg_paths=[Path(p) for p in args.msg],
        poses=Path(args.poses) if getattr(args, "poses", None) else None,
        stamps=_stamps_arg(args),
    )
    source = open_source(args.source, args.format, options)
    _warn_unused_stream_options(args, source.name)
    return source


def _stamps_arg(args) -> str | None:
    """``--stamps`` checked before any reading (a typo is one line, not a late failure)."""
    from caal.sources.stamps import parse_stamps

    text = getattr(args, "stamps", None)
    parse_stamps(text)
    return text


#: the stream options each source reads; any other source ignores them (and says so)
_STREAM_OPTIONS = ("image_topic", "radar_topic", "radar_preset", "radar_fields", "camera_info_topic", "msg", "stamps")


_SOURCE_OPTIONS = {"bag": _STREAM_OPTIONS, "aimotive": ("image_topic", "radar_topic")}


def _warn_unused_stream_options(args, source_name: str) -> None:
    used = _SOURCE_OPTIONS.get(source_name, ())
    ignored = [f"--{name.replace('_', '-')}" for name in _STREAM_OPTIONS if name not in used and getattr(args, name, None)]
    if ignored:
        print(f"caal: warning: {', '.join(ignored)} {'is' if len(ignored) == 1 else 'are'} for bags; {args.source} is read as {source_name} "
              f"and does not use {'it' if len(ignored) == 1 else 'them'} (ignored)", file=sys.stderr)


def print_notes(source) -> None:
    """What the source said of how it was read (stamps used), each line once."""
    printed = getattr(source, "_notes_printed", 0)
    for line in list(dict.fromkeys(source.notes))[printed:]:
        print(f"caal: note: {line}", file=sys.stderr)
    source._notes_printed = len(dict.fromkeys(source.notes))


def print_skipped(source) -> None:
    """The source's notes, then the messages it skipped, each reason once (with how many messages it cost)."""
    import re

    print_notes(source)
    lines = list(dict.fromkeys(source.skipped))  # a problem met by several passes is one problem
    groups: dict[str, list[str]] = {}
    for line in lines:
        groups.setdefault(re.sub(r"(stamp|log time) \d+", r"\1 <t>", line), []).append(line)
    for reason, members in groups.items():
        if len(members) == 1:
            print(f"  skipped message {members[0]}", file=sys.stderr)
        else:
            print(f"  skipped {len(members)} messages {reason}", file=sys.stderr)
    if lines:
        print(f"caal: warning: {len(lines)} messages could not be read and were skipped", file=sys.stderr)


#: reasons for skipped frames listed (each once, with its frames); the rest are counted (a label run lists every frame in report.md)
_FAILED_FRAMES_SHOWN = 20


def print_failed_frames(report) -> None:
    """Each reason once, with how many frames and which (a reason that names its frame's file counts as one)."""
    groups: dict[str, list[str]] = {}
    for frame_id, reason in sorted(report.failed.items()):
        groups.setdefault(str(reason).replace(str(frame_id), "<frame>"), []).append(str(frame_id))
    for shown, (reason, ids) in enumerate(groups.items()):
        if shown == _FAILED_FRAMES_SHOWN:
            print(f"  ... and {sum(len(i) for i in list(groups.values())[shown:])} more frames skipped for other reasons", file=sys.stderr)
            break
        if len(ids) == 1:
            print(f"  skipped frame {ids[0]}: {reason.replace('<frame>', ids[0])}", file=sys.stderr)
        else:
            print(f"  skipped {len(ids)} frames ({', '.join(ids[:3])}{', ...' if len(ids) > 3 else ''}): {reason}", file=sys.stderr)


def report_failures(report, what: str) -> int:
    print_failed_frames(report)
    if report.failed:
        print(f"caal: error: {len(report.failed)} of {len(report.done) + len(report.failed)} frames failed ({what} the rest)", file=sys.stderr)
        return 2
    return 0


def labeling_source(args):
    from caal.io.extrinsics import read_rig_calibration

    source = source_from_args(args, calibration=read_rig_calibration(args.calibration) if args.calibration else None)
    pairing = source.pairing()
    print_notes(source)
    if pairing is not None:
        print(pairing.summary())
    layout = source.radar_layout() if hasattr(source, "radar_layout") else None
    if layout is not None and layout.note:
        print(f"caal: warning: radar layout {layout.name}: {layout.note}", file=sys.stderr)
    return source


def warn_fit(source, masks: str, calibration: str | None) -> None:
    """A warning when the calibration puts almost no radar point into the images that have masks (a few frames)."""
    from caal.labeling.fit_check import fit_warning, points_in_image

    if not Path(masks).is_dir():
        return  # the batch says so, frame by frame
    message = fit_warning(points_in_image(source, masks, source.frame_ids()), calibration or "the data set's calibration")
    if message:
        print(f"caal: warning: {message}", file=sys.stderr)


def absolute_paths_for_ray(args, names: tuple[str, ...]) -> None:
    """With ``--executor ray`` every path is made absolute: tasks on other nodes start in other folders.
    ``--ray-address`` without it is refused (it would be ignored)."""
    if getattr(args, "ray_address", None) and getattr(args, "executor", "local") != "ray":
        raise CaalError("--ray-address is for --executor ray; add --executor ray (or drop --ray-address to run locally)")
    if getattr(args, "executor", "local") == "ray":
        for name in names:
            if getattr(args, name, None):
                setattr(args, name, str(Path(getattr(args, name)).absolute()))


def run_identity(args, names: tuple[str, ...], method: str | None, *settings) -> tuple[str, str]:
    """A fingerprint of what a resumable batch is made from (its inputs' resolved paths, method and settings) and
    those inputs in words: a rerun into the same folder resumes only the same run."""
    from caal.io.manifest import fingerprint, settings_fingerprint

    paths = {name: str(Path(getattr(args, name)).resolve()) for name in names if getattr(args, name, None)}
    words = ", ".join(f"{'PATH' if name == 'source' else '--' + name} {paths[name]}" for name in paths)
    if method is not None:
        words += f", method {method}" + (f" preset {args.preset}" if getattr(args, "preset", None) else "")
    return fingerprint(sorted(paths.items()), settings_fingerprint(method, *settings)), words


def stream_settings(args) -> list[dict]:
    """The stream options that decide a bag's frames and ids (topics, layout, stamps, pairing), as a run setting;
    none given: nothing (runs made before these options existed still resume)."""
    from caal.sources.stamps import parse_stamps

    names = ("image_topic", "radar_topic", "radar_preset", "radar_fields", "max_dt_ms")
    given = {name: getattr(args, name) for name in names if getattr(args, name, None) is not None}
    stamps = parse_stamps(getattr(args, "stamps", None))  # "auto", "auto,auto" and none are one setting
    if set(stamps.values()) != {"auto"}:
        given["stamps"] = stamps
    return [given] if given else []


#: what a score reads as when there was nothing to compute it over (a NaN is never printed as a figure)
_NOTHING = {"PA": "no point to score", "mIoU": "no instance to score", "precision": "no labeled object", "recall": "no true object"}


def percent(scores: dict, name: str, digits: int = 2, delta_from: dict | None = None) -> str:
    """``scores[name]`` as a percentage (with its change from ``delta_from``), or why there is none."""
    value = scores.get(name, float("nan"))
    if not math.isfinite(value):
        return _NOTHING.get(name, "none")
    text = f"{100 * value:.{digits}f}"
    if delta_from is not None and math.isfinite(delta_from.get(name, float("nan"))):
        text += f" ({100 * (value - delta_from[name]):+.{digits}f})"
    return text
