"""The output policy's table: every command that writes, against every case of an existing or impossible output.

Shared by ``tests/test_output_policy.py`` (asserts each cell) and ``benchmarks/output_policy.py`` (prints the
table). Each command is built from :class:`Fixtures`; each case sets up what is at the output path before the
command runs and says what must happen to it.
"""

from __future__ import annotations

import contextlib
import hashlib
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

CASES = ("own kind", "own kind --force", "another kind --force", "not caal's --force", "inside an input", "read-only")


@dataclass
class Fixtures:
    """Inputs made once: a calibration session, a labeling data set with labels, and outputs of each kind."""

    root: Path
    session: Path
    dataset: Path
    labels: Path
    own_files: dict  # file kind -> a real output of that kind (written by the command itself)


@dataclass
class Command:
    name: str
    kind: str  # caal.io.outputs FOLDER_KINDS or FILE_KINDS key
    folder: bool
    argv: Callable[[Fixtures, Path], list[str]]
    input_folder: Callable[[Fixtures], Path] | None  # an input the output may not lie inside
    resumes: bool = False
    never_replaced: bool = False  # a bag: not even with --force
    slow: bool = False
    success: tuple = (0,)  # exit codes of a run that wrote its output (check: 3 = drift flagged)


def _session(f):
    return f.session


def _dataset(f):
    return f.dataset


COMMANDS = [
    Command("calibrate", "calibration", True, lambda f, out: ["calibrate", str(f.session), "--out", str(out), "--quiet"], _session),
    Command("check --out", "check", True,
            lambda f, out: ["check", str(f.dataset), "--masks", str(f.dataset / "masks"), "--out", str(out), "--frames", "20", "--quiet"], _dataset,
            success=(0, 3)),
    Command("label", "labels", True, lambda f, out: ["label", str(f.dataset), "--masks", str(f.dataset / "masks"), "--out", str(out), "--quiet"],
            _dataset, resumes=True),
    Command("ablate --out", "ablation", True,
            lambda f, out: ["ablate", str(f.dataset), "--masks", str(f.dataset / "masks"), "--truth", str(f.dataset / "truth"), "--out", str(out), "--quiet"],
            _dataset, resumes=True),
    Command("simulate calibration", "simulation", True, lambda f, out: ["simulate", "calibration", "--out", str(out), "--poses", "4", "--quiet"], None),
    Command("simulate labeling", "simulation", True, lambda f, out: ["simulate", "labeling", "--out", str(out), "--frames", "2", "--quiet"], None),
    Command("simulate --bag", "bag", False,
            lambda f, out: ["simulate", "labeling", "--bag", str(out), "--out", str(out.parent / f"{out.name}_truth"), "--frames", "2", "--quiet"],
            None, never_replaced=True),
    Command("demo", "demo", True, lambda f, out: ["demo", str(out), "--poses", "6", "--hold-s", "0.4", "--frames", "8", "--quiet"],
            None, slow=True),
    Command("view --html", "review page", True, lambda f, out: ["view", str(f.dataset), "--labels", str(f.labels), "--masks", str(f.dataset / "masks"),
                                                        "--html", str(out), "--frames", "2"],
            _dataset),
    Command("view --out", "rerun recording", False,
            lambda f, out: ["view", str(f.dataset), "--labels", str(f.labels), "--masks", str(f.dataset / "masks"),
                            "--out", str(out), "--frames", "2"], _dataset),
    Command("intrinsics", "camera yaml", False, lambda f, out: ["intrinsics", str(f.session / "images"), "--out", str(out), "--quiet"], _session),
    Command("target --out", "target pdf", False, lambda f, out: ["target", "--out", str(out)], None),
    Command("target --yaml", "target yaml", False, lambda f, out: ["target", "--out", str(out.parent / f"{out.stem}_board.pdf"), "--yaml", str(out)], None),
    Command("evaluate --reliability", "reliability png", False,
            lambda f, out: ["evaluate", str(f.dataset), "--pred", str(f.labels), "--truth", str(f.dataset / "truth"), "--masks", str(f.dataset / "masks"),
                            "--reliability", str(out)], _dataset),
]

SUFFIX = {"rerun recording": ".rrd", "camera yaml": ".yaml", "target yaml": ".yaml", "target pdf": ".pdf", "reliability png": ".png", "bag": ".mcap"}


def snapshot(path: Path) -> dict:
    """Every file under ``path`` (or the file) with its content hash."""
    if path.is_file():
        return {path.name: hashlib.sha256(path.read_bytes()).hexdigest()}
    if not path.exists():
        return {}
    return {str(p.relative_to(path)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(path.rglob("*")) if p.is_file()}


def out_path(command: Command, folder: Path) -> Path:
    return folder / ("out" + SUFFIX.get(command.kind, ""))


def another_kind_file(command: Command, fixtures: Fixtures) -> Path:
    """An output of another kind for a file command: a camera.yaml for a target.yaml, a board for the rest."""
    return fixtures.own_files["camera yaml" if command.kind != "camera yaml" else "target yaml"]


def prepare(command: Command, case: str, fixtures: Fixtures, folder: Path) -> tuple[Path, list[str], Path | None]:
    """Set up ``case`` for ``command`` under ``folder``: (the output path, the argv, the path that must not change)."""
    from caal.io.outputs import write_marker

    folder.mkdir(parents=True, exist_ok=True)
    out = out_path(command, folder)
    force = ["--force"] if "--force" in case else []
    guarded = out
    if case.startswith("own kind"):
        if command.folder:
            out.mkdir()
            write_marker(out, command.kind, written=["previous.txt"])  # the previous run recorded it as its own
            (out / "previous.txt").write_text("a previous run's file\n")
        else:
            shutil.copyfile(fixtures.own_files[command.kind], out)
    elif case == "another kind --force":
        if command.folder:
            out.mkdir()
            write_marker(out, "calibration" if command.kind != "calibration" else "labels")
            (out / "extrinsics.yaml").write_text("T_cam_radar: [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]\n")
        else:
            shutil.copyfile(another_kind_file(command, fixtures), out)
    elif case == "not caal's --force":
        if command.folder:
            out.mkdir()
            (out / "holiday.jpg").write_bytes(b"\xff\xd8 my photo")
        else:
            out.write_bytes(b"someone else's file\n")
    elif case == "inside an input":
        if command.input_folder is None:
            return out, [], None  # the command reads no folder
        out = command.input_folder(fixtures) / ("caal_out" + SUFFIX.get(command.kind, ""))
        guarded = command.input_folder(fixtures)
    elif case == "read-only":
        out = folder / "ro" / ("out" + SUFFIX.get(command.kind, ""))
        guarded = None
    return out, command.argv(fixtures, out) + force, guarded


def expected_exit(command: Command, case: str) -> tuple[int, ...] | None:
    """The exit codes the case may give (None: the case does not apply)."""
    if case == "inside an input" and command.input_folder is None:
        return None
    if case == "own kind":
        return command.success if command.resumes else (2,)
    if case == "own kind --force":
        return (2,) if command.never_replaced else command.success
    return (2,)


@contextlib.contextmanager
def read_only(folder: Path):
    """``folder`` mounted read-only (root ignores file modes); yields False when the mount cannot be made."""
    folder.mkdir(parents=True, exist_ok=True)
    made = subprocess.run(["mount", "--bind", "-o", "ro", str(folder), str(folder)], capture_output=True).returncode == 0
    try:
        yield made
    finally:
        if made:
            subprocess.run(["umount", str(folder)], capture_output=True)


def has_rerun() -> bool:
    try:
        import rerun  # noqa: F401
    except ImportError:
        return False
    return True


def make_fixtures(root: Path) -> Fixtures:
    """The inputs and one real output of each file kind, written by caal's own commands."""
    from caal.cli import main
    from caal.sim.calibration_session import SessionSpec, simulate_calibration_session
    from caal.sim.labeling_scene import LabelingSceneSpec, simulate_labeling_dataset

    session, dataset, labels = root / "session", root / "dataset", root / "labels"
    simulate_calibration_session(session, seed=3, spec=SessionSpec(num_poses=8, images_per_pose=1, radar_frames_per_pose=2), progress=False)
    simulate_labeling_dataset(dataset, seed=3, spec=LabelingSceneSpec(num_frames=20), progress=False)
    own = root / "own"
    own.mkdir()
    runs = [
        ["label", str(dataset), "--masks", str(dataset / "masks"), "--out", str(labels), "--quiet"],
        ["target", "--out", str(own / "board.pdf"), "--yaml", str(own / "target.yaml")],
        ["intrinsics", str(session / "images"), "--out", str(own / "camera.yaml"), "--quiet"],
        ["evaluate", str(dataset), "--pred", str(labels), "--truth", str(dataset / "truth"), "--masks", str(dataset / "masks"),
         "--reliability", str(own / "reliability.png")],
        ["simulate", "labeling", "--bag", str(own / "drive.mcap"), "--out", str(own / "drive"), "--frames", "2", "--quiet"],
    ]
    if has_rerun():
        runs.append(["view", str(dataset), "--labels", str(labels), "--masks", str(dataset / "masks"), "--out", str(own / "review.rrd"), "--frames", "2"])
    for argv in runs:
        code = main(argv)
        assert code == 0, (argv, code)
    files = {"target pdf": own / "board.pdf", "target yaml": own / "target.yaml", "camera yaml": own / "camera.yaml",
             "reliability png": own / "reliability.png", "bag": own / "drive.mcap", "rerun recording": own / "review.rrd"}
    return Fixtures(root, session, dataset, labels, files)


def outcome(command: Command, case: str, code: int, before: dict, after: dict, previous_kept: bool | None) -> str:
    """What happened to what was at the output path, in words (for the table)."""
    if case == "own kind --force" and code in command.success:
        return "replaced (as asked)"
    if case == "own kind" and command.resumes and code in command.success:
        return "resumed; kept" if previous_kept else "resumed; previous file LOST"
    if not before:
        return "nothing written" if not after else "WRITTEN"
    return "unchanged" if before == after else "CHANGED"
