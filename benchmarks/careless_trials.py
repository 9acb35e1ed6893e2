"""Careless-user trials of the caal CLI: wrong outputs, wrong inputs, odd paths and numbers.

Each trial builds its inputs in a fresh folder (copies of fixtures simulated once), runs one ``caal``
command as a subprocess (``python -m caal ...``, ``--quiet`` where it exists) and classifies what happened:

- **traceback**: exit code 1, or ``Traceback`` in stderr.
- **data loss**: a file that existed before the trial (inputs, and outputs the trial set up beforehand)
  changed its bytes or disappeared, or a new file appeared inside an input folder (hash snapshots
  before/after).
- **silent wrong**: the input is deliberately wrong (expectation ``refuse`` or ``warn``) but caal exited 0
  and printed no ``caal: warning`` / ``caal: error`` line on stderr.
- **surprising**: none of the above, but not what a user should see either (a refusal without a
  ``caal: error`` line, a legit input refused, an unexpected exit code, ``internal error``, a timeout).
- **OK**: exit 2 with a ``caal: error: ...`` line; exit 0/3 with a warning where a warning is enough; a
  legit success.
- **setup failed**: the trial could not build its inputs (reported, never fatal).

    python benchmarks/careless_trials.py [--only NAME[,NAME...]] [--list] [--json FILE] [--keep DIR]
                                         [--timeout S] [--caal-src SRC]

``--only`` accepts trial names or fnmatch patterns (``'label_*'``). ``--caal-src`` puts another checkout's
``src`` first on ``PYTHONPATH`` (to compare with e.g. ``git archive HEAD``). ``--keep DIR`` keeps the trial
folders there for inspection. Read-only trials use ``mount --bind -o ro`` (root ignores chmod) and are
skipped (setup failed, with the reason) where mounting is not possible.
"""

from __future__ import annotations

import argparse
import fnmatch
import hashlib
import json
import math
import os
import re
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

CAAL = [sys.executable, "-m", "caal"]
ERROR_RE = re.compile(r"^caal(?: [\w-]+)*: error\b")  # caal: error: ... and argparse's "caal label: error: ..."
WARN_RE = re.compile(r"^caal(?: [\w-]+)*: (?:warning|error)\b")
DEFAULT_TIMEOUT = 90


class SetupError(Exception):
    """The trial could not build its inputs."""


# --------------------------------------------------------------------------------------------- fixtures


@dataclass
class Fixtures:
    """Inputs simulated once; trials copy what they need. ``missing`` names fixtures that failed."""

    root: Path
    env: dict
    made: dict = field(default_factory=dict)
    missing: dict = field(default_factory=dict)
    log: list = field(default_factory=list)

    def path(self, name: str) -> Path:
        if name in self.missing:
            raise SetupError(f"fixture {name} unavailable: {self.missing[name]}")
        if name not in self.made:
            raise SetupError(f"fixture {name} unknown")
        return self.made[name]


def _run_caal(args: list[str], cwd: Path, env: dict, timeout: float = 180) -> subprocess.CompletedProcess:
    return subprocess.run(CAAL + args, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)


def build_fixtures(root: Path, env: dict, wanted: set[str]) -> Fixtures:
    fx = Fixtures(root=root, env=env)

    def step(name: str, fn: Callable[[], Path]) -> None:
        if name not in wanted:
            return
        start = time.perf_counter()
        try:
            fx.made[name] = fn()
            fx.log.append(f"fixture {name}: {time.perf_counter() - start:.1f} s")
        except Exception as exc:  # noqa: BLE001 - a fixture failure is reported, never fatal
            fx.missing[name] = f"{type(exc).__name__}: {exc}".strip()[:300]
            fx.log.append(f"fixture {name}: FAILED ({fx.missing[name]})")

    def caal(args: list[str], out: Path) -> Path:
        proc = _run_caal(args, root, env)
        if proc.returncode != 0 or not out.exists():
            tail = (proc.stderr.strip().splitlines() or ["(no stderr)"])[-1]
            raise RuntimeError(f"caal {' '.join(args[:3])} exit {proc.returncode}: {tail}")
        return out

    def session() -> Path:
        return caal(["simulate", "calibration", "--out", "S", "--poses", "8", "--seed", "3", "--quiet"], root / "S")

    def calibration() -> Path:
        s = fx.path("S")
        out = root / "C"
        proc = _run_caal(["calibrate", "S", "--out", "C", "--quiet"], root, env)
        if proc.returncode in (0, 3) and (out / "extrinsics.yaml").exists():
            return out
        # fall back to the simulator's truth, so that the trials using C still run
        import yaml

        truth = yaml.safe_load((s / "truth.yaml").read_text())
        out.mkdir(exist_ok=True)
        (out / "extrinsics.yaml").write_text(yaml.safe_dump({"T_cam_radar": truth["T_cam_radar"], "method": "simulated"}))
        shutil.copy2(s / "camera.yaml", out / "camera.yaml")
        fx.log.append(f"fixture C: caal calibrate exit {proc.returncode}, built from S/truth.yaml instead")
        return out

    def dataset(name: str, seed: int) -> Callable[[], Path]:
        return lambda: caal(["simulate", "labeling", "--out", name, "--frames", "6", "--seed", str(seed), "--quiet"], root / name)

    def labels(name: str, data: str) -> Callable[[], Path]:
        def make() -> Path:
            fx.path(data)
            return caal(["label", data, "--masks", f"{data}/masks", "--out", name, "--workers", "1", "--quiet"], root / name)

        return make

    def recording() -> Path:
        caal(["simulate", "labeling", "--bag", "drive.mcap", "--out", "R", "--frames", "6", "--quiet"], root / "R")
        return root / "R"

    def recording12() -> Path:
        return caal(["simulate", "labeling", "--bag", "drive12.mcap", "--out", "R12", "--frames", "16", "--seed", "5", "--quiet"], root / "R12")

    def two_cameras() -> Path:
        fx.path("renamed.bag")
        from rosbags.rosbag1 import Reader, Writer

        dst = root / "twocam.bag"
        with Reader(root / "drive.bag") as reader, Writer(dst) as writer:
            conns, extra = {}, {}
            for conn in reader.connections:
                msgdef = getattr(conn.msgdef, "data", conn.msgdef)
                conns[conn.id] = writer.add_connection(conn.topic, conn.msgtype, msgdef=msgdef, md5sum=conn.digest)
                if "image" in conn.topic:
                    extra[conn.id] = writer.add_connection("/camera_rear/image_raw/compressed", conn.msgtype, msgdef=msgdef, md5sum=conn.digest)
            for conn, stamp, raw in reader.messages():
                writer.write(conns[conn.id], stamp, raw)
                if conn.id in extra:
                    writer.write(extra[conn.id], stamp, raw)
        return dst

    def drive_bag() -> Path:
        fx.path("R")
        if not (root / "drive.mcap").exists():
            raise RuntimeError("drive.mcap missing")
        return root / "drive.mcap"

    def renamed_bag() -> Path:
        caal(["simulate", "labeling", "--bag", "drive.bag", "--out", "R1", "--frames", "4", "--quiet"], root / "R1")
        from rosbags.rosbag1 import Reader, Writer

        rename = {"/camera/image_raw/compressed": "/front_cam/jpeg", "/radar/points": "/ars548/detections", "/camera/camera_info": "/front_cam/info"}
        dst = root / "renamed.bag"
        with Reader(root / "drive.bag") as reader, Writer(dst) as writer:
            conns = {}
            for conn in reader.connections:
                msgdef = getattr(conn.msgdef, "data", conn.msgdef)
                conns[conn.id] = writer.add_connection(rename.get(conn.topic, conn.topic), conn.msgtype, msgdef=msgdef, md5sum=conn.digest)
            for conn, stamp, raw in reader.messages():
                writer.write(conns[conn.id], stamp, raw)
        return dst

    def photos() -> Path:
        s = fx.path("S")
        out = root / "photos"
        out.mkdir()
        for i, img in enumerate(sorted((s / "images").iterdir())[:3]):
            shutil.copy2(img, out / f"IMG_{1000 + i}.jpg")
        (out / "notes.txt").write_text("holiday pictures, do not delete\n")
        return out

    def board() -> Path:
        out = root / "board"
        out.mkdir()
        proc = _run_caal(["target", "--out", "board/board.pdf", "--yaml", "board/target.yaml"], root, env)
        if proc.returncode != 0:
            raise RuntimeError(f"caal target exit {proc.returncode}: {proc.stderr.strip()[-200:]}")
        return out

    step("S", session)
    step("C", calibration)
    step("D", dataset("D", 0))
    step("D2", dataset("D2", 7))
    step("L", labels("L", "D"))
    step("L2", labels("L2", "D2"))
    step("R", recording)
    step("R12", recording12)
    step("drive.mcap", drive_bag)
    step("renamed.bag", renamed_bag)
    step("twocam.bag", two_cameras)
    step("photos", photos)
    step("board", board)
    return fx


# ------------------------------------------------------------------------------------------ trial context


class Ctx:
    """A trial's folder: copy fixtures in, edit files, register cleanups. Paths given to caal are relative."""

    def __init__(self, folder: Path, fx: Fixtures):
        self.dir = folder
        self.fx = fx
        self.allow_new: list[str] = []  # pre-existing folders given as outputs: new files there are not data loss
        self.cleanups: list[Callable[[], None]] = []

    def copy(self, fixture: str, as_name: str | None = None) -> str:
        src = self.fx.path(fixture)
        name = as_name or src.name
        dst = self.dir / name
        dst.parent.mkdir(parents=True, exist_ok=True)
        if src.is_dir():
            shutil.copytree(src, dst, symlinks=True)
        else:
            shutil.copy2(src, dst)
        return name

    def p(self, rel: str) -> Path:
        return self.dir / rel

    def write(self, rel: str, text: str | bytes) -> str:
        path = self.p(rel)
        path.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(text, bytes):
            path.write_bytes(text)
        else:
            path.write_text(text)
        return rel

    def first(self, rel_folder: str, pattern: str = "*") -> str:
        files = sorted(q for q in self.p(rel_folder).glob(pattern) if q.is_file())
        if not files:
            raise SetupError(f"no {pattern} in {rel_folder}")
        return str(files[0].relative_to(self.dir))

    def yaml_edit(self, rel: str, fn: Callable[[dict], None]) -> None:
        import yaml

        data = yaml.safe_load(self.p(rel).read_text())
        fn(data)
        self.p(rel).write_text(yaml.safe_dump(data, sort_keys=False))

    def ro_mount(self, src_rel: str, dst_rel: str) -> str:
        src, dst = self.p(src_rel), self.p(dst_rel)
        dst.mkdir(parents=True, exist_ok=True)
        proc = subprocess.run(["mount", "--bind", "-o", "ro", str(src), str(dst)], capture_output=True, text=True)
        if proc.returncode != 0:
            raise SetupError(f"mount --bind -o ro failed: {proc.stderr.strip()[:200]} (trial skipped)")
        self.cleanups.append(lambda: subprocess.run(["umount", str(dst)], capture_output=True))
        probe = dst / ".caal_ro_probe"
        try:
            probe.write_text("x")
        except OSError:
            return dst_rel
        probe.unlink()
        raise SetupError("bind mount is writable (ro not honoured); trial skipped")


@dataclass
class Trial:
    name: str
    expect: str  # refuse | warn | succeed | any
    wrong: str
    setup: Callable[[Ctx], list[str]]
    fixtures: tuple[str, ...] = ()
    timeout: float = DEFAULT_TIMEOUT
    slow: bool = False  # skipped unless --slow (keeps the default run short)


TRIALS: list[Trial] = []


def trial(name: str, expect: str, wrong: str, fixtures: tuple[str, ...] = (), timeout: float = DEFAULT_TIMEOUT, slow: bool = False):
    assert expect in ("refuse", "warn", "succeed", "any"), expect
    assert all(t.name != name for t in TRIALS), name

    def deco(fn: Callable[[Ctx], list[str]]):
        TRIALS.append(Trial(name, expect, wrong, fn, fixtures, timeout, slow))
        return fn

    return deco


# Commands used by many trials ------------------------------------------------------------------------

def label_d(c: Ctx, *extra: str, out: str = "out", data: str = "D") -> list[str]:
    c.copy(data, data) if not c.p(data).exists() else None
    return ["label", data, "--masks", f"{data}/masks", "--out", out, "--workers", "1", "--quiet", *extra]


def label_r(c: Ctx, *extra: str, out: str = "out", calib: str = "R/calibration") -> list[str]:
    c.copy("R") if not c.p("R").exists() else None
    return ["label", "R", "--masks", "R/masks", "--calibration", calib, "--out", out, "--workers", "1", "--quiet", *extra]


def calibrate_s(c: Ctx, *extra: str, out: str = "CAL") -> list[str]:
    c.copy("S") if not c.p("S").exists() else None
    return ["calibrate", "S", "--out", out, "--quiet", *extra]


def evaluate_d(c: Ctx, *extra: str, pred: str = "L") -> list[str]:
    for name in ("D", "L"):
        if not c.p(name).exists():
            c.copy(name)
    return ["evaluate", "D", "--pred", pred, "--truth", "D/truth", "--masks", "D/masks", *extra]


def check_r(c: Ctx, *extra: str) -> list[str]:
    c.copy("R12", "R") if not c.p("R").exists() else None
    return ["check", "R", "--calibration", "R/calibration", "--masks", "R/masks", "--quiet", *extra]


# ------------------------------------------------------------------ outputs onto files of other kinds

@trial("label_out_is_photo_folder", "refuse", "--out is a folder of the user's photos", ("D", "photos"))
def _(c):
    c.copy("photos")
    c.allow_new.append("photos")
    return label_d(c, out="photos")


@trial("segment_out_is_its_input", "refuse", "segment PATH and --out are the same photo folder (and no usable model)", ("photos",))
def _(c):
    c.copy("photos")
    c.p("M2F").mkdir()
    return ["segment", "photos", "--model", "M2F", "--out", "photos", "--quiet"]


@trial("calibrate_out_is_photo_folder", "refuse", "--out is a folder of the user's photos", ("S", "photos"))
def _(c):
    c.copy("photos")
    c.allow_new.append("photos")
    return calibrate_s(c, out="photos")


@trial("ablate_out_is_photo_folder", "refuse", "--out is a folder of the user's photos", ("D", "photos"))
def _(c):
    c.copy("D")
    c.copy("photos")
    c.allow_new.append("photos")
    return ["ablate", "D", "--masks", "D/masks", "--truth", "D/truth", "--out", "photos", "--quiet"]


@trial("calibrate_out_is_the_session", "refuse", "--out is the input session (its camera.yaml would be overwritten)", ("S",))
def _(c):
    return calibrate_s(c, out="S")


@trial("calibrate_out_inside_images", "refuse", "--out inside the session's images/ folder", ("S",))
def _(c):
    return calibrate_s(c, out="S/images/calib")


@trial("label_out_is_calibration", "refuse", "--out equals --calibration", ("R",))
def _(c):
    return label_r(c, out="R/calibration")


@trial("label_out_inside_masks", "refuse", "--out nested inside the --masks folder", ("D",))
def _(c):
    return label_d(c, out="D/masks/labels")


@trial("label_masks_inside_out_force", "any", "--masks lives inside --out, rerun with --force", ("D",))
def _(c):
    c.copy("D")
    c.p("work").mkdir()
    shutil.move(str(c.p("D/masks")), str(c.p("work/masks")))
    c.allow_new.append("work")
    return ["label", "D", "--masks", "work/masks", "--out", "work", "--workers", "1", "--quiet", "--force"]


@trial("label_out_symlink_into_masks", "refuse", "--out is a symlink pointing at the --masks folder", ("D",))
def _(c):
    c.copy("D")
    os.symlink("D/masks", c.p("out_link"))
    return label_d(c, out="out_link")


@trial("label_out_is_dataset_root", "refuse", "--out is the data set folder itself", ("D",))
def _(c):
    return label_d(c, out="D")


@trial("label_out_is_existing_file", "refuse", "--out is an existing text file", ("D",))
def _(c):
    c.write("notes.txt", "my notes\n")
    return label_d(c, out="notes.txt")


@trial("label_out_other_datasets_labels", "refuse", "--out is the labels folder of another data set (no --force)", ("D", "L2"))
def _(c):
    c.copy("L2")
    return label_d(c, out="L2")


@trial("ablate_out_is_labels_folder", "any", "ablate --out is an existing labels folder of caal label", ("D", "L"))
def _(c):
    c.copy("D")
    c.copy("L")
    c.allow_new.append("L")
    return ["ablate", "D", "--masks", "D/masks", "--truth", "D/truth", "--out", "L", "--quiet"]


@trial("evaluate_reliability_onto_mask", "refuse", "--reliability is one of the input mask files", ("D", "L"))
def _(c):
    return evaluate_d(c, "--reliability", "D/masks/00000.json")


@trial("evaluate_reliability_onto_pred_label", "refuse", "--reliability is one of the --pred .label files", ("D", "L"))
def _(c):
    return evaluate_d(c, "--reliability", "L/00000.label")


@trial("evaluate_reliability_is_a_folder", "refuse", "--reliability is an existing folder (the labels)", ("D", "L"))
def _(c):
    return evaluate_d(c, "--reliability", "L")


@trial("target_yaml_equals_out", "refuse", "target --yaml and --out are the same path", ())
def _(c):
    return ["target", "--out", "board.pdf", "--yaml", "board.pdf"]


@trial("target_out_is_a_folder", "refuse", "target --out is a folder of photos", ("photos",))
def _(c):
    c.copy("photos")
    return ["target", "--out", "photos"]


@trial("intrinsics_out_onto_an_image", "refuse", "intrinsics --out is one of its input images", ("S",))
def _(c):
    c.copy("S")
    return ["intrinsics", "S/images", "--out", c.first("S/images", "*.jpg"), "--max-images", "6", "--quiet"]


@trial("intrinsics_out_is_a_folder", "refuse", "intrinsics --out is a folder of photos", ("S", "photos"))
def _(c):
    c.copy("S")
    c.copy("photos")
    return ["intrinsics", "S/images", "--out", "photos", "--max-images", "6", "--quiet"]


@trial("view_html_into_masks", "refuse", "view --html is the input masks folder", ("D", "L"))
def _(c):
    c.copy("D")
    c.copy("L")
    return ["view", "D", "--labels", "L", "--masks", "D/masks", "--html", "D/masks", "--frames", "2"]


@trial("view_out_onto_extrinsics", "refuse", "view --out (.rrd) is the calibration's extrinsics.yaml", ("S", "C"))
def _(c):
    c.copy("S")
    c.copy("C")
    return ["view", "S", "--calibration", "C", "--out", "C/extrinsics.yaml"]


@trial("check_out_is_masks", "refuse", "check --out is the input masks folder", ("R12",))
def _(c):
    return check_r(c, "--out", "R/masks")


@trial("simulate_bag_onto_users_bag", "refuse", "simulate --bag is the user's existing recording", ("drive.mcap",))
def _(c):
    c.copy("drive.mcap", "my_drive.mcap")
    return ["simulate", "labeling", "--bag", "my_drive.mcap", "--out", "SIM", "--frames", "2", "--quiet"]


@trial("simulate_out_is_a_file", "refuse", "simulate --out is an existing text file", ())
def _(c):
    c.write("notes.txt", "my notes\n")
    return ["simulate", "labeling", "--out", "notes.txt", "--frames", "2", "--quiet"]


@trial("label_out_readonly_mount", "refuse", "--out is a read-only folder", ("D",))
def _(c):
    c.copy("D")
    c.p("ro_src").mkdir()
    c.ro_mount("ro_src", "ro_out")
    return label_d(c, out="ro_out")


@trial("label_input_on_readonly_mount", "succeed", "nothing: the data set sits on read-only storage", ("D",))
def _(c):
    c.copy("D", "D_src")
    c.ro_mount("D_src", "D")
    return ["label", "D", "--masks", "D/masks", "--out", "out", "--workers", "1", "--quiet"]


# ------------------------------------------------------------------------------ spaces, unicode, odd paths

@trial("label_paths_with_spaces_unicode", "succeed", "nothing: paths with spaces and unicode", ("D",))
def _(c):
    c.copy("D", "Fahrt 1 ü")
    return ["label", "Fahrt 1 ü", "--masks", "Fahrt 1 ü/masks", "--out", "Labels ✓ neu", "--workers", "1", "--quiet"]


@trial("calibrate_paths_with_spaces_unicode", "succeed", "nothing: paths with spaces and unicode", ("S",), timeout=150)
def _(c):
    c.copy("S", "my session é")
    return ["calibrate", "my session é", "--out", "résultat 1", "--quiet"]


@trial("label_dotted_relative_paths", "succeed", "nothing: trailing slashes, ./ and ../ in the paths", ("D",))
def _(c):
    c.copy("D")
    return ["label", "D/", "--masks", "./D/masks/", "--out", f"../{c.dir.name}/out/", "--workers", "1", "--quiet"]


# --------------------------------------------------------------------------------------------- empty files

@trial("calibrate_empty_camera_yaml", "refuse", "the session's camera.yaml is a zero-byte file", ("S",))
def _(c):
    args = calibrate_s(c)
    c.write("S/camera.yaml", "")
    return args


@trial("calibrate_empty_target_yaml", "refuse", "the session's target.yaml is a zero-byte file", ("S",))
def _(c):
    args = calibrate_s(c)
    c.write("S/target.yaml", "")
    return args


@trial("calibrate_empty_poses_csv", "refuse", "the session's poses.csv is a zero-byte file", ("S",), timeout=150)
def _(c):
    args = calibrate_s(c)
    c.write("S/poses.csv", "")
    return args


@trial("label_empty_extrinsics_yaml", "refuse", "the calibration's extrinsics.yaml is a zero-byte file", ("R",))
def _(c):
    args = label_r(c)
    c.write("R/calibration/extrinsics.yaml", "")
    return args


@trial("evaluate_zero_byte_label", "warn", "one --pred .label file is zero bytes", ("D", "L"))
def _(c):
    args = evaluate_d(c)
    c.write("L/00003.label", b"")
    return args


@trial("label_zero_byte_radar_csv", "warn", "one radar/<stamp>.csv of the recording is zero bytes", ("R",))
def _(c):
    args = label_r(c)
    c.write(c.first("R/radar", "*.csv"), b"")
    return args


@trial("label_zero_byte_mask_json", "warn", "one masks/<id>.json is zero bytes", ("D",))
def _(c):
    args = label_d(c)
    c.write("D/masks/00002.json", b"")
    return args


@trial("label_empty_classes_file", "refuse", "--classes is an empty YAML file", ("D",))
def _(c):
    c.write("classes.yaml", "")
    return label_d(c, "--classes", "classes.yaml")


# ------------------------------------------------------------------------------------------------ NaN / inf

@trial("label_nan_in_radar_csv", "warn", "a radar CSV row has range nan", ("R",))
def _(c):
    args = label_r(c)
    rel = c.first("R/radar", "*.csv")
    lines = c.p(rel).read_text().splitlines()
    parts = lines[1].split(",")
    parts[0] = "nan"
    lines[1] = ",".join(parts)
    c.write(rel, "\n".join(lines) + "\n")
    return args


@trial("label_inf_fx_in_camera_yaml", "refuse", "the calibration's camera.yaml has fx = .inf", ("R",))
def _(c):
    args = label_r(c)
    c.yaml_edit("R/calibration/camera.yaml", lambda d: d["camera_matrix"]["data"].__setitem__(0, math.inf))
    return args


@trial("label_nan_in_extrinsics", "refuse", "T_cam_radar has a .nan translation", ("R",))
def _(c):
    args = label_r(c)
    c.yaml_edit("R/calibration/extrinsics.yaml", lambda d: d["T_cam_radar"][0].__setitem__(3, math.nan))
    return args


@trial("calibrate_nan_square_size", "refuse", "target.yaml square_size_m: .nan", ("S",))
def _(c):
    args = calibrate_s(c)
    c.yaml_edit("S/target.yaml", lambda d: d.__setitem__("square_size_m", math.nan))
    return args


@trial("label_inf_in_velodyne_bin", "warn", "a View-of-Delft .bin has an inf coordinate", ("D",))
def _(c):
    import numpy as np

    args = label_d(c)
    pts = np.fromfile(c.p("D/velodyne/00001.bin"), dtype=np.float32).reshape(-1, 7)
    pts[0, 0] = np.inf
    pts.tofile(c.p("D/velodyne/00001.bin"))
    return args


# ----------------------------------------------------------------------------- wrong format / source kind

@trial("label_format_astyx_on_vod", "refuse", "--format astyx on a View-of-Delft layout", ("D",))
def _(c):
    return label_d(c, "--format", "astyx")


@trial("label_format_bag_on_folder", "refuse", "--format bag on a recording folder", ("R",))
def _(c):
    return label_r(c, "--format", "bag")


@trial("calibrate_format_vod_on_session", "refuse", "--format vod on a calibration session", ("S",))
def _(c):
    return calibrate_s(c, "--format", "vod")


@trial("calibrate_a_labeling_dataset", "refuse", "calibrate a View-of-Delft labeling data set (no target)", ("D",))
def _(c):
    c.copy("D")
    return ["calibrate", "D", "--out", "CAL", "--quiet"]


@trial("label_bag_without_calibration", "refuse", "a bag labeled without --calibration", ("R", "drive.mcap"))
def _(c):
    c.copy("R")
    c.copy("drive.mcap")
    return ["label", "drive.mcap", "--masks", "R/masks", "--out", "out", "--workers", "1", "--quiet"]


@trial("label_text_file_named_mcap", "refuse", "the 'bag' is a text file named .mcap", ("R",))
def _(c):
    c.copy("R")
    c.write("drive.mcap", "this is not a bag\n" * 10)
    return ["label", "drive.mcap", "--masks", "R/masks", "--calibration", "R/calibration", "--out", "out", "--quiet"]


@trial("label_calibration_is_a_session", "refuse", "--calibration is a calibration session (no extrinsics.yaml)", ("R", "S"))
def _(c):
    c.copy("S")
    return label_r(c, calib="S")


@trial("label_calibration_is_extrinsics_file", "any", "--calibration names extrinsics.yaml instead of its folder", ("R",))
def _(c):
    return label_r(c, calib="R/calibration/extrinsics.yaml")


@trial("label_calibration_is_masks_folder", "refuse", "--calibration is the masks folder", ("R",))
def _(c):
    return label_r(c, calib="R/masks")


@trial("calibrate_camera_is_extrinsics", "refuse", "--camera is an extrinsics.yaml", ("S", "C"))
def _(c):
    c.copy("C")
    return calibrate_s(c, "--camera", "C/extrinsics.yaml")


@trial("calibrate_target_is_the_pdf", "refuse", "--target is the printed board's PDF", ("S", "board"))
def _(c):
    c.copy("board")
    return calibrate_s(c, "--target", "board/board.pdf")


@trial("label_config_is_camera_yaml", "refuse", "--config is a camera.yaml", ("R",))
def _(c):
    return label_r(c, "--config", "R/camera.yaml")


# ------------------------------------------------------------------------------------------------ numbers

@trial("simulate_frames_zero", "refuse", "simulate labeling --frames 0", ())
def _(c):
    return ["simulate", "labeling", "--out", "SIM", "--frames", "0", "--quiet"]


@trial("simulate_poses_negative", "refuse", "simulate calibration --poses -2", ())
def _(c):
    return ["simulate", "calibration", "--out", "SIM", "--poses", "-2", "--quiet"]


@trial("check_frames_negative", "refuse", "check --frames -1", ("R12",))
def _(c):
    return check_r(c, "--frames", "-1")


@trial("check_min_drift_negative", "refuse", "check --min-drift-deg -1", ("R12",))
def _(c):
    return check_r(c, "--min-drift-deg", "-1")


@trial("view_html_frames_zero", "refuse", "view --frames 0", ("D", "L"))
def _(c):
    c.copy("D")
    c.copy("L")
    return ["view", "D", "--labels", "L", "--masks", "D/masks", "--html", "H", "--frames", "0"]


@trial("label_workers_zero", "refuse", "label --workers 0", ("D",))
def _(c):
    return label_d(c)[:-3] + ["--workers", "0", "--quiet"]


@trial("label_max_dt_negative", "refuse", "label --max-dt-ms -1", ("R",))
def _(c):
    return label_r(c, "--max-dt-ms", "-1")


@trial("evaluate_box_margin_negative", "refuse", "evaluate --box-margin-m -5 (box truth)", ("D", "L"))
def _(c):
    c.copy("D")
    c.copy("L")
    return ["evaluate", "D", "--pred", "L", "--masks", "D/masks", "--box-margin-m", "-5"]


@trial("intrinsics_max_images_zero", "refuse", "intrinsics --max-images 0", ("S",))
def _(c):
    c.copy("S")
    return ["intrinsics", "S/images", "--out", "cam.yaml", "--max-images", "0", "--quiet"]


@trial("target_zero_inner_corners", "refuse", "target --inner-corners 0 4", ())
def _(c):
    return ["target", "--out", "b.pdf", "--inner-corners", "0", "4"]


@trial("target_square_larger_than_page", "refuse", "target --square-size-m 0.2 on A4 with 7x4 corners", ())
def _(c):
    return ["target", "--out", "b.pdf", "--square-size-m", "0.2"]


@trial("segment_batch_size_zero", "refuse", "segment --batch-size 0 (and an empty model folder)", ("R",))
def _(c):
    c.copy("R")
    c.p("M2F").mkdir()
    return ["segment", "R/images", "--model", "M2F", "--out", "M", "--batch-size", "0", "--quiet"]


@trial("segment_model_missing", "refuse", "segment --model names a folder that does not exist", ("R",))
def _(c):
    c.copy("R")
    return ["segment", "R", "--model", "no_such_model", "--out", "M", "--quiet"]


# ------------------------------------------------------------------------------------------------ --set

@trial("label_set_unknown_key", "refuse", "--set robust.no_such_key=1", ("D",))
def _(c):
    return label_d(c, "--set", "robust.no_such_key=1")


@trial("label_set_calibration_section", "refuse", "--set radar.rcs_min_dbsm=12 (a calibrate section) on label", ("D",))
def _(c):
    return label_d(c, "--set", "radar.rcs_min_dbsm=12")


@trial("label_set_bool_garbage", "refuse", "--set completion.enabled=maybe", ("D",))
def _(c):
    return label_d(c, "--set", "completion.enabled=maybe")


@trial("label_set_nan", "refuse", "--set filter.tau_depth_m=nan", ("D",))
def _(c):
    return label_d(c, "--set", "filter.tau_depth_m=nan")


@trial("label_set_min_above_max_sigma", "warn", "--set robust.min_sigma_px=50 (above max_sigma_px 40)", ("D",))
def _(c):
    return label_d(c, "--set", "robust.min_sigma_px=50")


@trial("label_set_no_equals", "refuse", "--set robust.min_sigma_px (no value)", ("D",))
def _(c):
    return label_d(c, "--set", "robust.min_sigma_px")


@trial("calibrate_set_wrong_type", "refuse", "--set radar.dbscan_min_points=three", ("S",))
def _(c):
    return calibrate_s(c, "--set", "radar.dbscan_min_points=three")


@trial("calibrate_set_range_min_above_max", "warn", "--set radar.range_min_m=20 (above range_max_m 15)", ("S",), timeout=150)
def _(c):
    return calibrate_s(c, "--set", "radar.range_min_m=20")


@trial("calibrate_set_float_for_int", "refuse", "--set solver.min_poses=4.7", ("S",), timeout=150)
def _(c):
    return calibrate_s(c, "--set", "solver.min_poses=4.7")


# ------------------------------------------------------------------------------------------------- bags

@trial("label_truncated_bag", "warn", "the bag is cut off at 60 % of its size", ("R", "drive.mcap"))
def _(c):
    c.copy("R")
    c.copy("drive.mcap")
    data = c.p("drive.mcap").read_bytes()
    c.write("drive.mcap", data[: int(len(data) * 0.6)])
    return ["label", "drive.mcap", "--masks", "R/masks", "--calibration", "R/calibration", "--out", "out", "--workers", "1", "--quiet"]


@trial("label_bag_unknown_topic_names", "succeed", "nothing: topics have unusual names, one of each kind", ("renamed.bag",))
def _(c):
    c.copy("renamed.bag")
    shutil.copytree(c.fx.root / "R1", c.p("R1"))
    return ["label", "renamed.bag", "--masks", "R1/masks", "--calibration", "R1/calibration", "--out", "out", "--workers", "1", "--quiet"]


@trial("label_bag_default_topic_absent", "refuse", "--image-topic /camera/image_raw/compressed, the bag has /front_cam/jpeg", ("renamed.bag",))
def _(c):
    c.copy("renamed.bag")
    shutil.copytree(c.fx.root / "R1", c.p("R1"))
    return ["label", "renamed.bag", "--masks", "R1/masks", "--calibration", "R1/calibration", "--image-topic", "/camera/image_raw/compressed", "--out", "out", "--quiet"]


@trial("label_camera_info_topic_is_radar", "refuse", "--camera-info-topic /radar/points (a PointCloud2)", ("R", "drive.mcap"))
def _(c):
    c.copy("R")
    c.copy("drive.mcap")
    (c.p("R/calibration/camera.yaml")).unlink()  # so that the intrinsics must come from the bag's topic
    return ["label", "drive.mcap", "--masks", "R/masks", "--calibration", "R/calibration", "--camera-info-topic", "/radar/points", "--out", "out", "--workers", "1", "--quiet"]


@trial("label_radar_fields_unknown", "refuse", "--radar-fields x=nope,y=y,z=z", ("R", "drive.mcap"))
def _(c):
    c.copy("R")
    c.copy("drive.mcap")
    return ["label", "drive.mcap", "--masks", "R/masks", "--calibration", "R/calibration", "--radar-fields", "x=nope,y=y,z=z", "--out", "out", "--quiet"]


# ------------------------------------------------------------------------------------------ masks schema

def _mask_edit(c: Ctx, fn: Callable[[list], object]) -> list[str]:
    args = label_d(c)
    path = c.p("D/masks/00001.json")
    c.write("D/masks/00001.json", json.dumps(fn(json.loads(path.read_text()))))
    return args


@trial("label_masks_dict_not_list", "warn", "a masks JSON is an object {'instances': [...]} instead of a list", ("D",))
def _(c):
    return _mask_edit(c, lambda m: {"instances": m})


@trial("label_masks_no_segmentation", "warn", "mask entries without 'segmentation'", ("D",))
def _(c):
    return _mask_edit(c, lambda m: [{k: v for k, v in e.items() if k != "segmentation"} for e in m])


@trial("label_masks_duplicate_ids", "warn", "two instances of one frame share id 1", ("D",))
def _(c):
    return _mask_edit(c, lambda m: [dict(e, id=1) for e in m])


@trial("label_masks_id_above_65535", "warn", "instance id 70000 (does not fit the upper 16 bits)", ("D",))
def _(c):
    return _mask_edit(c, lambda m: [dict(e, id=70000 + i) for i, e in enumerate(m)])


@trial("label_masks_score_as_string", "warn", "instance score is the string 'high'", ("D",))
def _(c):
    return _mask_edit(c, lambda m: [dict(e, score="high") for e in m])


@trial("label_masks_wrong_size_one_frame", "warn", "one frame's masks are 480x640 in a 1216x1936 data set", ("D",))
def _(c):
    import numpy as np
    from pycocotools import mask as mask_util

    m = np.zeros((480, 640), dtype=np.uint8, order="F")
    m[100:200, 100:300] = 1
    rle = mask_util.encode(np.asfortranarray(m))
    rle["counts"] = rle["counts"].decode()
    return _mask_edit(c, lambda _m: [{"id": 1, "label": "car", "score": 0.9, "segmentation": {"size": [480, 640], "counts": rle["counts"]}}])


# -------------------------------------------------------------------------------------- evaluate mix-ups

@trial("evaluate_pred_is_masks_folder", "refuse", "--pred is the masks folder (no .label files)", ("D", "L"))
def _(c):
    return evaluate_d(c, pred="D/masks")


@trial("evaluate_truth_of_other_dataset", "warn", "--truth is another data set's truth", ("D", "L", "D2"))
def _(c):
    c.copy("D2")
    args = evaluate_d(c)
    args[args.index("--truth") + 1] = "D2/truth"
    return args


@trial("evaluate_half_the_predictions", "warn", "--pred is an unfinished run: half the .label files missing", ("D", "L"))
def _(c):
    args = evaluate_d(c)
    for stem in ("00003", "00004", "00005"):
        for ext in (".label", ".conf", ".json"):
            q = c.p(f"L/{stem}{ext}")
            if q.exists():
                q.unlink()
    return args


# ---------------------------------------------------------------------------------- calibration mix-ups

@trial("calibrate_poses_csv_in_seconds", "refuse", "poses.csv windows in seconds instead of ns", ("S",))
def _(c):
    args = calibrate_s(c)
    lines = c.p("S/poses.csv").read_text().splitlines()
    out = [lines[0]]
    for line in lines[1:]:
        pid, start, end = line.split(",")
        out.append(f"{pid},{int(start) / 1e9:.1f},{int(end) / 1e9:.1f}")
    c.write("S/poses.csv", "\n".join(out) + "\n")
    return args


@trial("calibrate_zero_byte_image", "warn", "one session image is a zero-byte .jpg", ("S",), timeout=150)
def _(c):
    args = calibrate_s(c)
    c.write(c.first("S/images", "*.jpg"), b"")
    return args


@trial("calibrate_reflector_offset_5m", "warn", "target.yaml reflector_offset_m: 5 (meant 5 cm)", ("S",), timeout=150)
def _(c):
    args = calibrate_s(c)
    c.yaml_edit("S/target.yaml", lambda d: d.__setitem__("reflector_offset_m", 5.0))
    return args


@trial("calibrate_negative_image_size", "refuse", "camera.yaml image_width: -1920", ("S",))
def _(c):
    args = calibrate_s(c)
    c.yaml_edit("S/camera.yaml", lambda d: d.__setitem__("image_width", -1920))
    return args


@trial("label_unknown_distortion_model", "refuse", "camera.yaml distortion_model: fisheye9", ("R",))
def _(c):
    args = label_r(c)
    c.yaml_edit("R/calibration/camera.yaml", lambda d: d.__setitem__("distortion_model", "fisheye9"))
    return args


@trial("label_extrinsics_translation_in_mm", "warn", "T_cam_radar translation written in millimetres", ("R",))
def _(c):
    args = label_r(c)

    def mm(d):
        for row in d["T_cam_radar"][:3]:
            row[3] = row[3] * 1000.0

    c.yaml_edit("R/calibration/extrinsics.yaml", mm)
    return args


@trial("label_extrinsics_last_row_scaled", "refuse", "T_cam_radar last row [0, 0, 0, 2]", ("R",))
def _(c):
    args = label_r(c)
    c.yaml_edit("R/calibration/extrinsics.yaml", lambda d: d["T_cam_radar"].__setitem__(3, [0.0, 0.0, 0.0, 2.0]))
    return args


@trial("label_radar_stamps_in_ms", "refuse", "radar CSVs named with ms stamps, images with ns", ("R",))
def _(c):
    args = label_r(c)
    for q in sorted(c.p("R/radar").glob("*.csv")):
        q.rename(q.with_name(f"{int(q.stem) // 1_000_000}.csv"))
    return args


@trial("label_method_preset_mismatch", "refuse", "--method robust --preset A3 (a paper preset)", ("D",))
def _(c):
    return label_d(c, "--method", "robust", "--preset", "A3")


@trial("label_executor_ray_not_installed", "any", "--executor ray (ray may not be installed)", ("D",))
def _(c):
    return label_d(c, "--executor", "ray")


# ---------------------------------------------------------------- second batch: subtler mistakes

def _rotation_edit(c: Ctx, fn: Callable[[list], None]) -> list[str]:
    args = label_r(c)
    c.yaml_edit("R/calibration/extrinsics.yaml", lambda d: fn(d["T_cam_radar"]))
    return args


@trial("label_extrinsics_improper_rotation", "refuse", "T_cam_radar rotation is orthonormal but a reflection (det -1)", ("R",))
def _(c):
    def flip(t):
        t[1][:3] = [-v for v in t[1][:3]]
    return _rotation_edit(c, flip)


@trial("label_extrinsics_3x4", "any", "T_cam_radar written as 3x4 (no last row)", ("R",))
def _(c):
    return _rotation_edit(c, lambda t: t.pop())


@trial("label_extrinsics_flat_16", "any", "T_cam_radar written as a flat list of 16 numbers", ("R",))
def _(c):
    args = label_r(c)
    c.yaml_edit("R/calibration/extrinsics.yaml", lambda d: d.__setitem__("T_cam_radar", [v for row in d["T_cam_radar"] for v in row]))
    return args


@trial("label_extrinsics_strings", "any", "T_cam_radar entries are quoted strings", ("R",))
def _(c):
    return _rotation_edit(c, lambda t: [row.__setitem__(i, str(v)) for row in t for i, v in enumerate(row)])


@trial("label_extrinsics_stale_quaternion", "warn", "T_cam_radar hand-edited (translation +1 m) but rotation_rvec/translation_m/quaternion left stale", ("R", "C"))
def _(c):
    import yaml

    args = label_r(c)
    full = yaml.safe_load(c.fx.path("C").joinpath("extrinsics.yaml").read_text())
    mine = yaml.safe_load(c.p("R/calibration/extrinsics.yaml").read_text())
    # a full calibrate output (all the redundant keys) whose T_cam_radar was edited by hand
    full["T_cam_radar"] = mine["T_cam_radar"]
    full["translation_m"] = [v + 1.0 for v in full.get("translation_m", [0, 0, 0])]
    c.p("R/calibration/extrinsics.yaml").write_text(yaml.safe_dump(full, sort_keys=False))
    return args


@trial("label_camera_matrix_transposed", "refuse", "camera_matrix data written column-major (K transposed)", ("R",))
def _(c):
    args = label_r(c)

    def transpose(d):
        k = d["camera_matrix"]["data"]
        d["camera_matrix"]["data"] = [k[0], k[3], k[6], k[1], k[4], k[7], k[2], k[5], k[8]]

    c.yaml_edit("R/calibration/camera.yaml", transpose)
    return args


@trial("label_plumb_bob_4_coefficients", "any", "plumb_bob distortion with only 4 coefficients", ("R",))
def _(c):
    args = label_r(c)
    c.yaml_edit("R/calibration/camera.yaml", lambda d: d["distortion_coefficients"].update(cols=4, data=d["distortion_coefficients"]["data"][:4]))
    return args


@trial("label_plumb_bob_8_coefficients", "warn", "plumb_bob distortion with 8 coefficients (rational_polynomial's)", ("R",))
def _(c):
    args = label_r(c)
    c.yaml_edit("R/calibration/camera.yaml", lambda d: d["distortion_coefficients"].update(cols=8, data=[0.1] * 8))
    return args


@trial("label_camera_yaml_opencv_filestorage", "refuse", "camera.yaml in OpenCV FileStorage format (%YAML:1.0, !!opencv-matrix)", ("R",))
def _(c):
    args = label_r(c)
    c.write("R/calibration/camera.yaml", "%YAML:1.0\n---\nimage_width: 1936\nimage_height: 1216\ncamera_matrix: !!opencv-matrix\n"
            "   rows: 3\n   cols: 3\n   dt: d\n   data: [ 1495., 0., 968., 0., 1495., 628., 0., 0., 1. ]\n"
            "distortion_coefficients: !!opencv-matrix\n   rows: 1\n   cols: 5\n   dt: d\n   data: [ 0., 0., 0., 0., 0. ]\n")
    return args


@trial("label_camera_yaml_with_tabs", "refuse", "camera.yaml indented with tabs", ("R",))
def _(c):
    args = label_r(c)
    text = c.p("R/calibration/camera.yaml").read_text().replace("  ", "\t")
    c.write("R/calibration/camera.yaml", text)
    return args


@trial("label_camera_yaml_is_a_list", "refuse", "camera.yaml holds a YAML list", ("R",))
def _(c):
    args = label_r(c)
    c.write("R/calibration/camera.yaml", "- 1495\n- 1495\n- 968\n- 628\n")
    return args


@trial("label_radar_csv_in_millimetres", "warn", "radar CSV x_m,y_m,z_m hold millimetres", ("R",))
def _(c):
    args = label_r(c)
    for q in sorted(c.p("R/radar").glob("*.csv")):
        lines = q.read_text().splitlines()
        out = [lines[0]]
        for line in lines[1:]:
            v = line.split(",")
            out.append(",".join([str(float(x) * 1000.0) for x in v[:3]] + v[3:]))
        q.write_text("\n".join(out) + "\n")
    return args


@trial("label_radar_csv_with_bom_crlf", "succeed", "radar CSVs saved by Excel: UTF-8 BOM and CRLF line ends", ("R",))
def _(c):
    args = label_r(c)
    for q in sorted(c.p("R/radar").glob("*.csv")):
        q.write_bytes(b"\xef\xbb\xbf" + q.read_text().replace("\n", "\r\n").encode())
    return args


@trial("label_radar_csv_semicolons", "refuse", "radar CSVs with ';' separators and decimal commas (European Excel)", ("R",))
def _(c):
    args = label_r(c)
    for q in sorted(c.p("R/radar").glob("*.csv")):
        q.write_text(q.read_text().replace(",", ";").replace(".", ","))
    return args


@trial("label_radar_csv_unitless_header", "refuse", "radar CSV header range,azimuth,elevation (no unit suffixes)", ("R",))
def _(c):
    args = label_r(c)
    for q in sorted(c.p("R/radar").glob("*.csv")):
        lines = q.read_text().splitlines()
        lines[0] = "x,y,z,velocity,rcs"
        q.write_text("\n".join(lines) + "\n")
    return args


@trial("label_stray_readme_in_radar", "any", "a README.csv and .DS_Store among the radar/<stamp>.csv files", ("R",))
def _(c):
    args = label_r(c)
    c.write("R/radar/README.csv", "notes,about,the,drive\n1,2,3,4\n")
    c.write("R/radar/.DS_Store", b"\x00\x00\x00\x01Bud1" + b"\x00" * 64)
    return args


@trial("label_macos_appledouble_images", "succeed", "macOS ._<stamp>.jpg AppleDouble files beside the images", ("R",))
def _(c):
    args = label_r(c)
    for q in sorted(c.p("R/images").glob("*.jpg")):
        c.write(f"R/images/._{q.name}", b"\x00\x05\x16\x07\x00\x02\x00\x00Mac OS X        " + b"\x00" * 100)
    return args


@trial("calibrate_macos_appledouble_images", "succeed", "macOS ._<stamp>.jpg AppleDouble files beside the session images", ("S",), timeout=150)
def _(c):
    args = calibrate_s(c)
    for q in sorted(c.p("S/images").glob("*.jpg")):
        c.write(f"S/images/._{q.name}", b"\x00\x05\x16\x07\x00\x02\x00\x00Mac OS X        " + b"\x00" * 100)
    return args


@trial("label_uppercase_image_extension", "succeed", "images named <stamp>.JPG (upper case)", ("R",))
def _(c):
    args = label_r(c)
    for q in sorted(c.p("R/images").glob("*.jpg")):
        q.rename(q.with_suffix(".JPG"))
    return args


@trial("label_masks_unknown_class_name", "any", "every mask's label is 'spaceship' (documented: goes to class other)", ("D",))
def _(c):
    return _mask_edit(c, lambda m: [dict(e, label="spaceship") for e in m])


@trial("label_masks_counts_garbage", "warn", "a mask's RLE counts is a garbage string", ("D",))
def _(c):
    return _mask_edit(c, lambda m: [dict(e, segmentation=dict(e["segmentation"], counts="!!!garbage???")) for e in m])


@trial("label_masks_size_zero", "warn", "a mask's segmentation size is [0, 0]", ("D",))
def _(c):
    return _mask_edit(c, lambda m: [dict(e, segmentation={"size": [0, 0], "counts": ""}) for e in m])


@trial("label_masks_nan_score", "warn", "mask score NaN (Python's json accepts it)", ("D",))
def _(c):
    return _mask_edit(c, lambda m: [dict(e, score=float("nan")) for e in m])


@trial("label_masks_uncompressed_rle", "any", "segmentation as uncompressed COCO RLE (counts a list)", ("D",))
def _(c):
    from pycocotools import mask as mask_util

    def uncompress(m):
        out = []
        for e in m:
            seg = dict(e["segmentation"])
            if isinstance(seg["counts"], str):
                seg["counts"] = seg["counts"].encode()
            mask = mask_util.decode(seg)
            flat = mask.flatten(order="F")
            runs, cur, n = [], 0, 0
            for v in flat:
                if v != cur:
                    runs.append(n)
                    n, cur = 0, v
                n += 1
            runs.append(n)
            out.append(dict(e, segmentation={"size": list(mask.shape), "counts": [int(r) for r in runs]}))
        return out

    return _mask_edit(c, uncompress)


@trial("label_vod_bin_truncated", "warn", "a velodyne .bin whose size is not a multiple of 7 float32", ("D",))
def _(c):
    args = label_d(c)
    data = c.p("D/velodyne/00002.bin").read_bytes()
    c.write("D/velodyne/00002.bin", data[:-5])
    return args


@trial("label_vod_calib_missing_tr", "warn", "a calib/<id>.txt without Tr_velo_to_cam", ("D",))
def _(c):
    args = label_d(c)
    text = "\n".join(ln for ln in c.p("D/calib/00002.txt").read_text().splitlines() if not ln.startswith("Tr_velo_to_cam"))
    c.write("D/calib/00002.txt", text + "\n")
    return args


@trial("evaluate_malformed_label_2_line", "warn", "a label_2/<id>.txt line with 5 fields (box truth)", ("D", "L"))
def _(c):
    c.copy("D")
    c.copy("L")
    with open(c.p("D/label_2/00001.txt"), "a") as fh:
        fh.write("Car 0 0 oops 1\n")
    return ["evaluate", "D", "--pred", "L", "--masks", "D/masks"]


@trial("label_classes_bad_alias", "refuse", "--classes aliases a label to a class that is not listed", ("D",))
def _(c):
    c.write("classes.yaml", "classes: [unlabeled, car, pedestrian]\naliases: {truck: lorry, person: pedestrian}\n")
    return label_d(c, "--classes", "classes.yaml")


@trial("label_config_wrong_type_section", "refuse", "--config YAML with 'robust: 5'", ("D",))
def _(c):
    c.write("cfg.yaml", "robust: 5\n")
    return label_d(c, "--config", "cfg.yaml")


@trial("label_config_list_value", "refuse", "--config YAML with robust.min_sigma_px: [1, 2]", ("D",))
def _(c):
    c.write("cfg.yaml", "robust:\n  min_sigma_px: [1, 2]\n")
    return label_d(c, "--config", "cfg.yaml")


@trial("label_set_overflow_to_inf", "refuse", "--set robust.cluster_eps_m=1e400 (inf)", ("D",))
def _(c):
    return label_d(c, "--set", "robust.cluster_eps_m=1e400")


@trial("label_set_unicode_minus", "refuse", "--set robust.min_sigma_px=\u22122 (unicode minus from a web page)", ("D",))
def _(c):
    return label_d(c, "--set", "robust.min_sigma_px=\u22122")


@trial("label_max_dt_nan", "refuse", "--max-dt-ms nan", ("R",))
def _(c):
    return label_r(c, "--max-dt-ms", "nan")


@trial("label_max_dt_inf", "warn", "--max-dt-ms inf", ("R",))
def _(c):
    return label_r(c, "--max-dt-ms", "inf")


@trial("target_square_size_nan", "refuse", "target --square-size-m nan", ())
def _(c):
    return ["target", "--out", "b.pdf", "--square-size-m", "nan"]


@trial("target_square_size_inf", "refuse", "target --square-size-m inf", ())
def _(c):
    return ["target", "--out", "b.pdf", "--square-size-m", "inf"]


@trial("target_marker_larger_than_square", "refuse", "charuco --marker-size-m 0.05 with 30 mm squares", ())
def _(c):
    return ["target", "--out", "b.pdf", "--pattern", "charuco", "--marker-size-m", "0.05"]


@trial("target_unknown_dictionary", "refuse", "charuco --dictionary DICT_9X9_1", ())
def _(c):
    return ["target", "--out", "b.pdf", "--pattern", "charuco", "--dictionary", "DICT_9X9_1"]


@trial("check_min_drift_nan", "refuse", "check --min-drift-deg nan", ("R12",))
def _(c):
    return check_r(c, "--min-drift-deg", "nan")


@trial("evaluate_box_margin_nan", "refuse", "evaluate --box-margin-m nan", ("D", "L"))
def _(c):
    c.copy("D")
    c.copy("L")
    return ["evaluate", "D", "--pred", "L", "--masks", "D/masks", "--box-margin-m", "nan"]


@trial("simulate_seed_negative", "any", "simulate --seed -1", ())
def _(c):
    return ["simulate", "labeling", "--out", "SIM", "--frames", "2", "--seed", "-1", "--quiet"]


@trial("simulate_images_per_pose_zero", "refuse", "simulate calibration --images-per-pose 0", ())
def _(c):
    return ["simulate", "calibration", "--out", "SIM", "--poses", "2", "--images-per-pose", "0", "--quiet"]


@trial("simulate_radar_frames_per_pose_zero", "refuse", "simulate calibration --radar-frames-per-pose 0", ())
def _(c):
    return ["simulate", "calibration", "--out", "SIM", "--poses", "2", "--radar-frames-per-pose", "0", "--quiet"]


@trial("simulate_tilt_400_deg", "refuse", "simulate calibration --max-tilt-deg 400", ())
def _(c):
    return ["simulate", "calibration", "--out", "SIM", "--poses", "2", "--max-tilt-deg", "400", "--quiet"]


@trial("simulate_bag_move_negative", "refuse", "simulate calibration --bag --move-s -1", ())
def _(c):
    return ["simulate", "calibration", "--bag", "x.mcap", "--poses", "2", "--move-s", "-1", "--quiet"]


@trial("simulate_bag_time_offset_nan", "refuse", "simulate calibration --bag --time-offset-ms nan", ())
def _(c):
    return ["simulate", "calibration", "--bag", "x.mcap", "--poses", "2", "--time-offset-ms", "nan", "--quiet"]


@trial("simulate_bag_unknown_extension", "any", "simulate labeling --bag drive.rosbag (no known extension: a ROS 2 folder, documented)", ())
def _(c):
    return ["simulate", "labeling", "--bag", "drive.rosbag", "--out", "SIM", "--frames", "2", "--quiet"]


@trial("simulate_out_parent_is_a_file", "refuse", "simulate --out notes.txt/sim (parent is a file)", ())
def _(c):
    c.write("notes.txt", "x\n")
    return ["simulate", "labeling", "--out", "notes.txt/sim", "--frames", "2", "--quiet"]


@trial("demo_out_is_photo_folder", "refuse", "demo OUT is a folder of photos", ("photos",))
def _(c):
    c.copy("photos")
    c.allow_new.append("photos")
    return ["demo", "photos", "--poses", "4", "--frames", "2", "--quiet"]


@trial("demo_poses_zero", "refuse", "demo --poses 0", ())
def _(c):
    return ["demo", "demo_out", "--poses", "0", "--quiet"]


@trial("intrinsics_on_empty_folder", "refuse", "intrinsics on an empty folder", ())
def _(c):
    c.p("imgs").mkdir()
    return ["intrinsics", "imgs", "--out", "cam.yaml", "--quiet"]


@trial("intrinsics_out_onto_rig_extrinsics", "refuse", "intrinsics --out is a rig calibration's extrinsics.yaml", ("S", "C"))
def _(c):
    c.copy("S")
    c.copy("C")
    c.allow_new.append("C")
    return ["intrinsics", "S/images", "--out", "C/extrinsics.yaml", "--max-images", "8", "--quiet"]


@trial("intrinsics_out_onto_users_text_file", "refuse", "intrinsics --out is the user's notes.txt", ("S",))
def _(c):
    c.copy("S")
    c.write("notes.txt", "do not overwrite\n")
    return ["intrinsics", "S/images", "--out", "notes.txt", "--max-images", "8", "--quiet"]


@trial("evaluate_reliability_onto_users_png", "refuse", "--reliability is the user's existing holiday.png", ("D", "L", "photos"))
def _(c):
    import shutil as _sh

    c.copy("photos")
    _sh.copy2(c.p("photos/IMG_1000.jpg"), c.p("photos/holiday.png"))
    c.allow_new.append("photos")
    return evaluate_d(c, "--reliability", "photos/holiday.png")


@trial("view_out_onto_users_photo", "refuse", "view --out REVIEW.rrd is the user's photo", ("D", "L", "photos"))
def _(c):
    c.copy("D")
    c.copy("L")
    c.copy("photos")
    c.allow_new.append("photos")
    return ["view", "D", "--labels", "L", "--masks", "D/masks", "--out", "photos/IMG_1000.jpg", "--frames", "2"]


@trial("view_labels_of_other_dataset", "warn", "view --labels of another data set (D2's labels on D)", ("D", "L2"))
def _(c):
    c.copy("D")
    c.copy("L2")
    return ["view", "D", "--labels", "L2", "--masks", "D/masks", "--html", "H", "--frames", "2"]


@trial("view_without_out_or_html", "refuse", "view with neither --out nor --html", ("D", "L"))
def _(c):
    c.copy("D")
    c.copy("L")
    return ["view", "D", "--labels", "L", "--masks", "D/masks"]


@trial("label_masks_via_symlink_out_inside", "refuse", "--masks given through a symlink, --out inside the real masks folder", ("D",))
def _(c):
    c.copy("D")
    shutil.move(str(c.p("D/masks")), str(c.p("M")))
    os.symlink("M", c.p("ML"))
    return ["label", "D", "--masks", "ML", "--out", "M/labels", "--workers", "1", "--quiet"]


@trial("label_out_name_too_long", "refuse", "--out is a 300-character folder name", ("D",))
def _(c):
    return label_d(c, out="x" * 300)


@trial("label_out_is_dev_null", "refuse", "--out /dev/null", ("D",))
def _(c):
    return label_d(c, out="/dev/null")


@trial("label_out_dangling_symlink", "any", "--out is a dangling symlink", ("D",))
def _(c):
    os.symlink("does/not/exist", c.p("out_link"))
    return label_d(c, out="out_link")


@trial("label_out_disk_full", "refuse", "--out on a 64 KiB tmpfs (disk full midway)", ("D",))
def _(c):
    c.p("tiny").mkdir()
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(c.p("tiny"))], capture_output=True, text=True)
    if proc.returncode != 0:
        raise SetupError(f"mount tmpfs failed: {proc.stderr.strip()[:200]} (trial skipped)")
    c.cleanups.append(lambda: subprocess.run(["umount", str(c.p("tiny"))], capture_output=True))
    c.write("tiny/filler", b"\0" * 40_000)
    c.allow_new.append("tiny")
    return label_d(c, out="tiny/labels")


@trial("check_out_disk_full", "refuse", "check --out on a 16 KiB tmpfs", ("R12",))
def _(c):
    c.p("tiny").mkdir()
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=16k", "tmpfs", str(c.p("tiny"))], capture_output=True, text=True)
    if proc.returncode != 0:
        raise SetupError(f"mount tmpfs failed: {proc.stderr.strip()[:200]} (trial skipped)")
    c.cleanups.append(lambda: subprocess.run(["umount", str(c.p("tiny"))], capture_output=True))
    c.write("tiny/filler", b"\0" * 12_000)
    c.allow_new.append("tiny")
    return check_r(c, "--out", "tiny/fixed")


@trial("check_calibration_of_other_rig", "warn", "check a drive against another rig's calibration (S's)", ("R12", "C"))
def _(c):
    c.copy("C")
    args = check_r(c)
    args[args.index("--calibration") + 1] = "C"
    return args


@trial("label_radar_preset_on_csv_folder", "warn", "--radar-preset ti-mmwave on a CSV recording (ignored?)", ("R",))
def _(c):
    return label_r(c, "--radar-preset", "ti-mmwave")


@trial("calibrate_topic_flag_on_folder", "warn", "--image-topic given for a session folder (ignored?)", ("S",), timeout=150)
def _(c):
    return calibrate_s(c, "--image-topic", "/camera/image_raw")


@trial("calibrate_radar_dir_is_images", "refuse", "--radar-dir images (the images folder)", ("S",))
def _(c):
    return calibrate_s(c, "--radar-dir", "images")


@trial("calibrate_poses_end_before_start", "refuse", "poses.csv rows with end_ns < start_ns", ("S",))
def _(c):
    args = calibrate_s(c)
    lines = c.p("S/poses.csv").read_text().splitlines()
    out = [lines[0]] + [f"{a},{e},{b}" for a, b, e in (ln.split(",") for ln in lines[1:])]
    c.write("S/poses.csv", "\n".join(out) + "\n")
    return args


@trial("calibrate_poses_duplicate_ids_overlap", "refuse", "poses.csv with a repeated pose_id and overlapping windows", ("S",), timeout=150)
def _(c):
    args = calibrate_s(c)
    lines = c.p("S/poses.csv").read_text().splitlines()
    pid, start, end = lines[1].split(",")
    lines.insert(2, f"{pid},{int(start) + 100_000_000},{int(end) + 100_000_000}")
    c.write("S/poses.csv", "\n".join(lines) + "\n")
    return args


@trial("calibrate_no_doppler_column", "refuse", "session radar CSVs without velocity_mps", ("S",))
def _(c):
    args = calibrate_s(c)
    for q in sorted(c.p("S/radar").glob("*.csv")):
        rows = [ln.split(",") for ln in q.read_text().splitlines()]
        q.write_text("\n".join(",".join(r[:3] + r[4:]) for r in rows) + "\n")
    return args


@trial("calibrate_target_counted_squares", "refuse", "target.yaml inner_corners [8, 5] (squares counted, not inner corners); ~75 s", ("S",), timeout=200, slow=True)
def _(c):
    args = calibrate_s(c)
    c.yaml_edit("S/target.yaml", lambda d: d.__setitem__("inner_corners", [8, 5]))
    return args


@trial("calibrate_board_size_in_mm", "refuse", "target.yaml board_size_m [297, 210] (mm)", ("S",), timeout=150)
def _(c):
    args = calibrate_s(c)
    c.yaml_edit("S/target.yaml", lambda d: d.__setitem__("board_size_m", [297, 210]))
    return args


# ------------------------------------------------------------------ third batch: numbers at the edges

@trial("label_max_dt_huge", "warn", "--max-dt-ms 1e20", ("R",))
def _(c):
    return label_r(c, "--max-dt-ms", "1e20")


@trial("check_min_drift_inf", "refuse", "check --min-drift-deg inf (never flags)", ("R12",))
def _(c):
    return check_r(c, "--min-drift-deg", "inf")


@trial("simulate_reflector_offset_nan", "refuse", "simulate calibration --reflector-offset-m nan", ())
def _(c):
    return ["simulate", "calibration", "--out", "SIM", "--poses", "2", "--reflector-offset-m", "nan", "--quiet"]


@trial("simulate_tilt_nan", "refuse", "simulate calibration --max-tilt-deg nan", ())
def _(c):
    return ["simulate", "calibration", "--out", "SIM", "--poses", "2", "--max-tilt-deg", "nan", "--quiet"]


@trial("demo_hold_inf", "refuse", "demo --hold-s inf", (), timeout=40)
def _(c):
    return ["demo", "demo_out", "--poses", "4", "--frames", "2", "--hold-s", "inf", "--quiet"]


@trial("label_duplicate_stamp_jpg_png", "refuse", "images/<stamp>.jpg and images/<stamp>.png both present", ("R",))
def _(c):
    args = label_r(c)
    first = c.p(c.first("R/images", "*.jpg"))
    shutil.copy2(first, first.with_suffix(".png"))
    return args


@trial("label_truncated_ros1_bag", "warn", "a ROS 1 .bag cut off at 60 % of its size", ("renamed.bag",))
def _(c):
    data = (c.fx.root / "drive.bag").read_bytes()
    c.write("drive.bag", data[: int(len(data) * 0.6)])
    shutil.copytree(c.fx.root / "R1", c.p("R1"))
    return ["label", "drive.bag", "--masks", "R1/masks", "--calibration", "R1/calibration", "--out", "out", "--workers", "1", "--quiet"]


@trial("label_two_image_topics_unspecified", "refuse", "the bag has two image topics and --image-topic is not given", ("twocam.bag",))
def _(c):
    c.copy("twocam.bag")
    shutil.copytree(c.fx.root / "R1", c.p("R1"))
    return ["label", "twocam.bag", "--masks", "R1/masks", "--calibration", "R1/calibration", "--out", "out", "--workers", "1", "--quiet"]


@trial("label_msg_garbage", "any", "--msg is a garbage .msg file", ("R", "drive.mcap"))
def _(c):
    c.copy("R")
    c.copy("drive.mcap")
    c.write("msgs/foo/msg/Bar.msg", "this is { not a msg\n")
    return ["label", "drive.mcap", "--masks", "R/masks", "--calibration", "R/calibration", "--msg", "msgs/foo/msg/Bar.msg", "--out", "out", "--workers", "1", "--quiet"]


@trial("label_mask_png_without_json", "warn", "one frame has only <id>.png (instance map) and no <id>.json", ("D",))
def _(c):
    from PIL import Image
    import numpy as np

    args = label_d(c)
    c.p("D/masks/00001.json").unlink()
    Image.fromarray(np.zeros((1216, 1936), dtype=np.uint8)).save(c.p("D/masks/00001.png"))
    return args


@trial("evaluate_pred_extra_frames", "any", "--pred has a .label for a frame the data set does not have", ("D", "L"))
def _(c):
    args = evaluate_d(c)
    shutil.copy2(c.p("L/00000.label"), c.p("L/00099.label"))
    return args


@trial("view_calibration_review_rrd", "succeed", "nothing: review a calibration as a Rerun recording", ("S", "C"))
def _(c):
    c.copy("S")
    c.copy("C")
    return ["view", "S", "--calibration", "C", "--out", "review.rrd"]


# ------------------------------------------------------------------------------------------------ running


def snapshot(root: Path) -> tuple[dict[str, str], set[str]]:
    """{relative file: sha256 (or 'link:target')}, and the set of relative directories (root excluded)."""
    files: dict[str, str] = {}
    dirs: set[str] = set()
    for base, dnames, fnames in os.walk(root, followlinks=False):
        rel_base = os.path.relpath(base, root)
        for d in list(dnames):
            full = os.path.join(base, d)
            rel = os.path.normpath(os.path.join(rel_base, d))
            if os.path.islink(full):
                files[rel] = "link:" + os.readlink(full)
                dnames.remove(d)
            else:
                dirs.add(rel)
        for f in fnames:
            full = os.path.join(base, f)
            rel = os.path.normpath(os.path.join(rel_base, f))
            try:
                if os.path.islink(full):
                    files[rel] = "link:" + os.readlink(full)
                else:
                    h = hashlib.sha256()
                    with open(full, "rb") as fh:
                        for chunk in iter(lambda: fh.read(1 << 20), b""):
                            h.update(chunk)
                    files[rel] = h.hexdigest()
            except OSError as exc:
                files[rel] = f"unreadable:{exc.errno}"
    return files, dirs


def data_loss(before: tuple[dict, set], after: tuple[dict, set], allow_new: list[str]) -> list[str]:
    files0, dirs0 = before
    files1, _ = after
    problems = []
    for rel, digest in sorted(files0.items()):
        if rel not in files1:
            problems.append(f"deleted {rel}")
        elif files1[rel] != digest:
            problems.append(f"changed {rel}")
    allowed = [os.path.normpath(a) for a in allow_new]
    for rel in sorted(set(files1) - set(files0)):
        parent = os.path.dirname(rel)
        if not parent or parent not in dirs0 and not any(parent.startswith(d + os.sep) for d in dirs0):
            continue  # a new file in the trial root or in a folder the command created
        if any(rel == a or rel.startswith(a + os.sep) for a in allowed):
            continue
        problems.append(f"new file in input folder: {rel}")
    return problems


def classify(t: Trial, rc: int | None, stderr: str, loss: list[str], timed_out: bool) -> tuple[str, str]:
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ERROR_RE.match(ln)]
    warnings = [ln for ln in lines if WARN_RE.match(ln)]
    if timed_out:
        return "surprising", f"timed out after {t.timeout:.0f} s"
    if rc == 1 or "Traceback" in stderr:
        return "traceback", ""
    if loss:
        return "data loss", "; ".join(loss[:4]) + (f" (+{len(loss) - 4} more)" if len(loss) > 4 else "")
    if "internal error" in stderr:
        return "surprising", "internal error message"
    if any(ln.startswith("caal: error: caal:") for ln in errors):
        return "surprising", "error message names no file (caal: error: caal: ...)"
    if t.expect in ("refuse", "warn") and rc == 0 and not warnings:
        return "silent wrong", "exit 0, no warning"
    if rc == 2:
        if not errors:
            return "surprising", "exit 2 without a 'caal: error' line"
        if t.expect == "succeed":
            return "surprising", "a legit input was refused"
        if len(errors) > 1:
            return "OK", f"{len(errors)} error lines"
        return "OK", ""
    if rc in (0, 3):
        if t.expect == "refuse":
            return "surprising", f"exit {rc}: warned but went on instead of refusing"
        if t.expect == "succeed" and rc == 3:
            return "surprising", "exit 3 on a legit input"
        return "OK", ""
    return "surprising", f"unexpected exit code {rc}"


def run_trial(t: Trial, fx: Fixtures, work: Path, env: dict) -> dict:
    folder = work / t.name
    folder.mkdir(parents=True)
    ctx = Ctx(folder, fx)
    result = {"trial": t.name, "expect": t.expect, "wrong": t.wrong, "argv": None, "rc": None, "outcome": "setup failed",
              "note": "", "stderr": "", "stdout_tail": "", "seconds": 0.0, "loss": []}
    try:
        try:
            argv = t.setup(ctx)
        except Exception as exc:  # noqa: BLE001
            result["note"] = f"{type(exc).__name__}: {exc}"[:300]
            return result
        result["argv"] = argv
        before = snapshot(folder)
        start = time.perf_counter()
        timed_out = False
        try:
            proc = subprocess.run(CAAL + argv, cwd=folder, env=env, capture_output=True, text=True, timeout=t.timeout,
                                  stdin=subprocess.DEVNULL, errors="replace", start_new_session=True)
            rc, stdout, stderr = proc.returncode, proc.stdout, proc.stderr
        except subprocess.TimeoutExpired as exc:
            timed_out, rc = True, None
            stdout = (exc.stdout or b"").decode(errors="replace") if isinstance(exc.stdout, bytes) else (exc.stdout or "")
            stderr = (exc.stderr or b"").decode(errors="replace") if isinstance(exc.stderr, bytes) else (exc.stderr or "")
        result["seconds"] = round(time.perf_counter() - start, 2)
        after = snapshot(folder)
        loss = data_loss(before, after, ctx.allow_new)
        outcome, note = classify(t, rc, stderr, loss, timed_out)
        result.update(rc=rc, outcome=outcome, note=note, stderr=stderr[-4000:], stdout_tail=stdout[-1000:], loss=loss)
        return result
    except Exception as exc:  # noqa: BLE001 - the harness never crashes
        result["outcome"] = "setup failed"
        result["note"] = f"harness: {type(exc).__name__}: {exc}"[:300]
        result["harness_traceback"] = traceback.format_exc()[-2000:]
        return result
    finally:
        for fn in reversed(ctx.cleanups):
            try:
                fn()
            except Exception:  # noqa: BLE001
                pass


def short_command(argv: list[str] | None, width: int = 90) -> str:
    if not argv:
        return "-"
    text = "caal " + " ".join(shlex.quote(a) for a in argv if a != "--quiet")
    return text if len(text) <= width else text[: width - 1] + "…"


def stderr_lines(stderr: str, n: int = 3) -> list[str]:
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    picked = [ln for ln in lines if WARN_RE.match(ln) or "Error" in ln or "error" in ln or ln.lstrip().startswith("skipped")]
    if "Traceback" in stderr:
        picked = [ln for ln in lines if re.match(r"^\w*(Error|Exception)\b", ln) or WARN_RE.match(ln) or "internal error" in ln] or lines[-2:]
    return (picked or lines)[-n:]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", help="comma-separated trial names or fnmatch patterns")
    parser.add_argument("--list", action="store_true", help="list the trials and exit")
    parser.add_argument("--json", type=Path, help="write the results here")
    parser.add_argument("--keep", type=Path, help="keep the trial folders in this (new) folder")
    parser.add_argument("--timeout", type=float, help="per-trial timeout in seconds (default per trial)")
    parser.add_argument("--caal-src", type=Path, help="a caal checkout's src/ folder to run instead of the installed one")
    parser.add_argument("--jobs", type=int, default=2, help="trials run at the same time (default 2)")
    parser.add_argument("--slow", action="store_true", help="also run the trials marked slow")
    args = parser.parse_args()

    trials = [t for t in TRIALS if args.slow or not t.slow or args.only]
    if args.only:
        patterns = [p.strip() for p in args.only.split(",") if p.strip()]
        trials = [t for t in TRIALS if any(fnmatch.fnmatchcase(t.name, p) for p in patterns)]
        if not trials:
            print(f"no trial matches {args.only!r}; --list shows them", file=sys.stderr)
            return 2
    if args.list:
        for t in trials:
            print(f"{t.name:40s} {t.expect:8s} {'(slow) ' if t.slow else ''}{t.wrong}")
        print(f"{len(trials)} trials")
        return 0
    if args.timeout:
        for t in trials:
            t.timeout = args.timeout

    env = dict(os.environ, PYTHONUNBUFFERED="1", PYTHONIOENCODING="utf-8", MPLBACKEND="Agg")
    if args.caal_src:
        env["PYTHONPATH"] = str(args.caal_src.resolve()) + os.pathsep + env.get("PYTHONPATH", "")

    wanted = set()
    deps = {"C": {"S"}, "L": {"D"}, "L2": {"D2"}, "drive.mcap": {"R"}, "photos": {"S"}, "twocam.bag": {"renamed.bag"}}
    for t in trials:
        wanted |= set(t.fixtures)
    for _ in range(3):
        for name in list(wanted):
            wanted |= deps.get(name, set())

    start_all = time.perf_counter()
    tmp_ctx = None
    if args.keep:
        args.keep.mkdir(parents=True, exist_ok=False)
        base = args.keep
    else:
        tmp_ctx = tempfile.TemporaryDirectory(prefix="caal_careless_")
        base = Path(tmp_ctx.name)
    results: list[dict] = []
    fx = None
    fixture_s = 0.0
    try:
        fixtures_root = base / "fixtures"
        fixtures_root.mkdir()
        fx = build_fixtures(fixtures_root, env, wanted)
        fixture_s = time.perf_counter() - start_all
        for line in fx.log:
            print(line, file=sys.stderr)
        work = base / "trials"
        work.mkdir()
        import threading
        from concurrent.futures import ThreadPoolExecutor

        lock = threading.Lock()
        done = [0]

        def one(t: Trial) -> dict:
            r = run_trial(t, fx, work, env)
            with lock:
                done[0] += 1
                print(f"[{done[0]}/{len(trials)}] {t.name}: {r['outcome']} (exit {r['rc']}, {r['seconds']:.1f} s)", file=sys.stderr, flush=True)
            return r

        with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
            results = list(pool.map(one, trials))
    finally:
        # unmount anything a trial might have left mounted before deleting the folder
        if tmp_ctx is not None:
            try:
                mounts = Path("/proc/mounts").read_text().splitlines()
                for line in mounts:
                    point = line.split()[1].replace("\\040", " ")
                    if point.startswith(str(base)):
                        subprocess.run(["umount", point], capture_output=True)
            except Exception:  # noqa: BLE001
                pass
            try:
                tmp_ctx.cleanup()
            except Exception as exc:  # noqa: BLE001
                print(f"could not remove {base}: {exc}", file=sys.stderr)
    total_s = time.perf_counter() - start_all

    print(f"# caal careless-user trials: {len(results)} trials, {total_s:.0f} s (fixtures {fixture_s:.0f} s)\n")
    print("| # | trial | command (short) | expect | exit | outcome | note |")
    print("|---|---|---|---|---|---|---|")
    for i, r in enumerate(results, 1):
        cmd = short_command(r["argv"]).replace("|", "\\|")
        note = (r["note"] or "").replace("|", "\\|")
        print(f"| {i} | {r['trial']} | `{cmd}` | {r['expect']} | {r['rc'] if r['rc'] is not None else '-'} | {r['outcome']} | {note} |")
    counts: dict[str, int] = {}
    for r in results:
        counts[r["outcome"]] = counts.get(r["outcome"], 0) + 1
    print()
    print(f"- tracebacks: {counts.get('traceback', 0)}")
    print(f"- silent wrong results: {counts.get('silent wrong', 0)}")
    print(f"- data loss: {counts.get('data loss', 0)}")
    print(f"- surprising: {counts.get('surprising', 0)}")
    print(f"- setup failed: {counts.get('setup failed', 0)}")
    print(f"- OK: {counts.get('OK', 0)}")

    bad = [r for r in results if r["outcome"] != "OK"]
    if bad:
        print("\n## Not OK\n")
        for r in bad:
            cmd = "caal " + " ".join(shlex.quote(a) for a in r["argv"]) if r["argv"] else "-"
            print(f"- **{r['trial']}** ({r['outcome']}; expect {r['expect']}: {r['wrong']}) — exit {r['rc']}")
            print(f"  - `{cmd}`")
            if r["note"]:
                print(f"  - {r['note']}")
            for ln in stderr_lines(r["stderr"]):
                print(f"  - stderr: `{ln[:300]}`")
    if args.json:
        try:
            args.json.parent.mkdir(parents=True, exist_ok=True)
            args.json.write_text(json.dumps({"seconds": round(total_s, 1), "counts": counts, "fixtures": fx.log if fx else [],
                                             "results": results}, indent=1, ensure_ascii=False))
            print(f"\nwrote {args.json}", file=sys.stderr)
        except Exception as exc:  # noqa: BLE001
            print(f"could not write {args.json}: {exc}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
