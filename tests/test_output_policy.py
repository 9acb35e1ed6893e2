"""The output policy over every command that writes (tests/output_cases.py): an existing output is replaced only
when it is caal's own of the same kind and --force says so (or a batch resumes its own run); anything else at the
output path, an output inside an input and a read-only folder are one line and exit code 2, nothing changed."""

from __future__ import annotations

import fcntl
import json
import os
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

from output_cases import CASES, COMMANDS, expected_exit, has_rerun, make_fixtures, prepare, read_only, snapshot  # noqa: E402

from caal.cli import main  # noqa: E402


@pytest.fixture(scope="module")
def fixtures(tmp_path_factory):
    return make_fixtures(tmp_path_factory.mktemp("policy"))


def _cells():
    for command in COMMANDS:
        for case in CASES:
            if expected_exit(command, case) is None or (command.slow and case == "own kind --force"):
                continue
            yield pytest.param(command, case, id=f"{command.name}|{case}")


@pytest.mark.parametrize("command, case", _cells())
def test_output_case(command, case, fixtures, tmp_path, capsys):
    if command.kind == "rerun recording" and not has_rerun():
        pytest.skip("caal view --out needs the optional extra rerun-sdk")
    out, argv, guarded = prepare(command, case, fixtures, tmp_path / "work")
    before = snapshot(guarded) if guarded is not None else {}
    inode = out.stat().st_ino if out.is_file() else None
    if case == "read-only":
        with read_only(out.parent) as made:
            if not made:
                pytest.skip("a read-only bind mount needs root and mount(8)")
            code = main(argv)
    else:
        code = main(argv)
    err = capsys.readouterr().err
    assert code in expected_exit(command, case), (argv, code, err)
    assert "Traceback" not in err
    if code == 2:
        errors = [line for line in err.splitlines() if line.startswith("caal: error: ")]
        assert len(errors) == 1, err
    if case == "own kind --force" and code != 2:
        if command.folder:
            assert not (out / "previous.txt").exists()  # the previous run's file is gone with the run it belonged to
        else:
            assert out.stat().st_ino != inode  # replaced: a new file renamed into place
    elif case == "own kind" and command.resumes:
        assert (out / "previous.txt").read_text() == "a previous run's file\n"
    elif guarded is not None:
        assert snapshot(guarded) == before, f"{command.name}: {case}: the existing output changed"
    if case == "inside an input":
        assert not out.exists()
    if code == 2 and case in ("another kind --force", "not caal's --force"):
        assert "never writes over" in err and "even with --force" in err


def test_own_file_replaced_with_force_is_new_content(fixtures, tmp_path, capsys):
    """A camera.yaml caal intrinsics wrote is replaced by --force; the same path without --force is refused."""
    out = tmp_path / "camera.yaml"
    out.write_bytes(fixtures.own_files["camera yaml"].read_bytes().replace(b"camera_name: camera", b"camera_name: old"))
    assert main(["intrinsics", str(fixtures.session / "images"), "--out", str(out), "--quiet"]) == 2
    assert b"camera_name: old" in out.read_bytes()
    assert main(["intrinsics", str(fixtures.session / "images"), "--out", str(out), "--quiet", "--force"]) == 0
    assert b"camera_name: old" not in out.read_bytes() and out.read_text().startswith("# caal: camera yaml")


def test_a_session_camera_yaml_is_never_replaced(fixtures, tmp_path, capsys):
    """The issue's cases: a session's camera.yaml and target.yaml are not caal outputs: refused, even with --force."""
    session = tmp_path / "session"
    (session / "images").mkdir(parents=True)
    for name in ("camera.yaml", "target.yaml"):
        (session / name).write_bytes((fixtures.session / name).read_bytes())
    before = snapshot(session)
    assert main(["target", "--out", str(tmp_path / "t.pdf"), "--yaml", str(session / "target.yaml"), "--force"]) == 2
    assert main(["target", "--out", str(tmp_path / "t.pdf"), "--yaml", str(session / "camera.yaml"), "--force"]) == 2
    assert "the target.yaml of the session" in capsys.readouterr().err
    assert main(["intrinsics", str(fixtures.session / "images"), "--out", str(fixtures.session / "camera.yaml"), "--force", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "lies inside the input" in err and "the session or recording" in err
    assert snapshot(session) == before and not (tmp_path / "t.pdf").exists()
    # even a target.yaml caal target wrote is the session's once it is there (it may have been edited since)
    (session / "target.yaml").write_bytes(fixtures.own_files["target yaml"].read_bytes().replace(b"reflector_offset_m: 0.0", b"reflector_offset_m: 0.05"))
    before = snapshot(session)
    assert main(["target", "--out", str(tmp_path / "t.pdf"), "--yaml", str(session / "target.yaml"), "--force"]) == 2
    assert "the target.yaml of the session" in capsys.readouterr().err and snapshot(session) == before


def test_two_runs_into_one_folder_cannot_both_write(fixtures, tmp_path, capsys):
    """While one run holds the folder's lock, a second run into the same --out is refused and writes nothing."""
    out = tmp_path / "calib"
    out.mkdir()
    fd = os.open(out, os.O_RDONLY | os.O_DIRECTORY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        code = main(["calibrate", str(fixtures.session), "--out", str(out), "--quiet"])
    finally:
        os.close(fd)
    err = capsys.readouterr().err
    assert code == 2 and "another caal run is writing into this --out folder" in err
    assert list(out.iterdir()) == []


def test_a_resumed_batch_of_other_settings_needs_force(fixtures, tmp_path, capsys):
    """label into a folder of labels made with another method: refused (it would mix two runs); --force replaces."""
    out = tmp_path / "labels"
    args = ["label", str(fixtures.dataset), "--masks", str(fixtures.dataset / "masks"), "--out", str(out), "--quiet"]
    assert main(args) == 0
    before = snapshot(out)
    assert main(args + ["--method", "paper"]) == 2
    assert "by another run" in capsys.readouterr().err and snapshot(out) == before
    assert main(args + ["--method", "paper", "--force"]) == 0
    assert snapshot(out) != before
    assert main(args + ["--method", "paper"]) == 0  # the same run again: resumes
    assert "resumed: 20 of 20" in capsys.readouterr().out


def test_force_leaves_only_the_new_runs_files(fixtures, tmp_path, capsys):
    """A replaced calibration keeps none of the previous run's files (a rig's radar folders, say)."""
    out = tmp_path / "calib"
    assert main(["calibrate", str(fixtures.session), "--out", str(out), "--quiet"]) == 0
    (out / "radar_2").mkdir()  # as a rig calibration of two radars leaves it, and records it as its own
    (out / "radar_2" / "extrinsics.yaml").write_text("T_cam_radar: []\n")
    marker = json.loads((out / ".caal_output").read_text())
    (out / ".caal_output").write_text(json.dumps(marker | {"written": marker["written"] + ["radar_2"]}))
    assert main(["calibrate", str(fixtures.session), "--out", str(out), "--quiet", "--method", "paper", "--force"]) == 0
    names = sorted(p.name for p in out.iterdir())
    assert names == [".caal_output", "calib_kitti.txt", "camera.yaml", "extrinsics.yaml", "report.png"], names
    assert "method: paper" in (out / "extrinsics.yaml").read_text()


def test_a_failed_replacement_brings_the_previous_output_back(tmp_path, monkeypatch, capsys):
    """--force replaces an output only when the new run succeeds: a run that fails half-way leaves the old one."""
    import caal.sim.labeling_scene
    from caal.errors import CaalError

    out = tmp_path / "sim"
    assert main(["simulate", "labeling", "--out", str(out), "--frames", "2", "--quiet"]) == 0
    before = snapshot(out)

    def fails_half_way(path, *args, **kwargs):
        (Path(path) / "velodyne").mkdir(parents=True)
        (Path(path) / "velodyne" / "00000.bin").write_bytes(b"half")
        raise CaalError("the disk filled up", path)

    monkeypatch.setattr(caal.sim.labeling_scene, "simulate_labeling_dataset", fails_half_way)
    assert main(["simulate", "labeling", "--out", str(out), "--frames", "2", "--quiet", "--force"]) == 2
    assert "the disk filled up" in capsys.readouterr().err
    assert snapshot(out) == before and not list(tmp_path.glob(".sim.caal-previous.*"))


def test_force_removes_only_what_caal_wrote(fixtures, tmp_path, capsys):
    """--force replaces the previous run's own files; a file the user put beside them stays. A folder that merely
    holds a rig.yaml or a truth.yaml is not taken for caal's output at all."""
    out = tmp_path / "calib"
    assert main(["calibrate", str(fixtures.session), "--out", str(out), "--quiet"]) == 0
    (out / "my_notes.txt").write_text("mine\n")
    os.utime(out / "my_notes.txt", (0, 0))
    assert main(["calibrate", str(fixtures.session), "--out", str(out), "--quiet", "--method", "paper", "--force"]) == 0
    assert (out / "my_notes.txt").read_text() == "mine\n"
    users = tmp_path / "users"
    users.mkdir()
    for name in ("rig.yaml", "truth.yaml", "poses.csv", "notes.txt"):
        (users / name).write_text("mine\n")
    before = snapshot(users)
    for argv in (["calibrate", str(fixtures.session), "--out", str(users), "--quiet", "--force"],
                 ["simulate", "calibration", "--out", str(users), "--poses", "4", "--quiet", "--force"]):
        assert main(argv) == 2 and "caal did not write" in capsys.readouterr().err
    assert snapshot(users) == before


def test_a_file_system_that_cannot_lock_a_folder_still_runs(fixtures, tmp_path, monkeypatch, capsys):
    """NFS emulates flock with byte-range locks and refuses one on a folder (EBADF): the run goes on unlocked."""
    import errno
    import fcntl

    def refuses(fd, operation):
        raise OSError(errno.EBADF, "Bad file descriptor")

    monkeypatch.setattr(fcntl, "flock", refuses)
    assert main(["label", str(fixtures.dataset), "--masks", str(fixtures.dataset / "masks"), "--out", str(tmp_path / "l"), "--quiet"]) == 0


def test_a_replacement_waits_for_no_one_still_writing(tmp_path, capsys):
    """--force on an output another run is still writing (it holds the folder's lock) is refused; nothing moves."""
    out = tmp_path / "sim"
    assert main(["simulate", "labeling", "--out", str(out), "--frames", "2", "--quiet"]) == 0
    before = snapshot(out)
    fd = os.open(out, os.O_RDONLY | os.O_DIRECTORY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        code = main(["simulate", "labeling", "--out", str(out), "--frames", "2", "--quiet", "--force"])
    finally:
        os.close(fd)
    assert code == 2 and "another caal run is writing into this --out folder" in capsys.readouterr().err
    assert snapshot(out) == before and not list(tmp_path.glob(".sim.caal-previous.*"))
    assert main(["simulate", "labeling", "--out", str(out), "--frames", "2", "--quiet", "--force"]) == 0  # once it is free
