"""Every careless-user case of the reliability issue, with its behaviour now: one line and exit 2 (or 3 for an
implausible result), nothing of the user's touched, no traceback, files that follow the umask, batches that resume."""

import json
import os
import shutil
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from caal.cli import main
from caal.sim.labeling_scene import LabelingSceneSpec, simulate_labeling_dataset


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("careless") / "data"
    simulate_labeling_dataset(path, seed=8, spec=LabelingSceneSpec(num_frames=40), progress=False)
    return path


def one_line(capsys, code, *needles, exit_code=2):
    err = capsys.readouterr().err.strip().splitlines()
    assert code == exit_code and len(err) == 1 and err[0].startswith("caal: error: "), (code, err)
    for needle in needles:
        assert needle in err[0], err[0]
    return err[0]


def snapshot(folder: Path) -> dict:
    return {p.relative_to(folder): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


# --- outputs -----------------------------------------------------------------------------------------


def test_label_out_into_the_masks_is_refused_and_the_masks_are_kept(dataset, tmp_path, capsys):
    masks = tmp_path / "masks"
    shutil.copytree(dataset / "masks", masks)
    before = snapshot(masks)
    one_line(capsys, main(["label", str(dataset), "--masks", str(masks), "--out", str(masks)]), "--out is the input", "never writes into an input")
    one_line(capsys, main(["label", str(dataset), "--masks", str(masks), "--out", str(dataset / "labels")]), "--out lies inside the input")
    one_line(capsys, main(["label", str(dataset), "--masks", str(masks), "--out", str(tmp_path)]), "--out contains the input")
    assert snapshot(masks) == before and not (dataset / "labels").exists() and not list(tmp_path.glob("*.label"))


def test_a_batch_where_every_frame_fails_leaves_no_folder(dataset, tmp_path, capsys):
    (tmp_path / "no_masks").mkdir()
    code = main(["label", str(dataset), "--masks", str(tmp_path / "no_masks"), "--out", str(tmp_path / "out"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and "every frame failed (40, reasons above): nothing was labeled" in err and "masks file not found" in err
    assert not (tmp_path / "out").exists()


def test_resume_does_not_depend_on_how_paths_are_spelled(dataset, tmp_path, capsys, monkeypatch):
    assert main(["label", str(dataset), "--masks", str(dataset / "masks"), "--out", str(tmp_path / "l"), "--quiet"]) == 0
    capsys.readouterr()
    monkeypatch.chdir(dataset.parent)
    relative = os.path.relpath(tmp_path / "l", dataset.parent)
    assert main(["label", dataset.name, "--masks", f"{dataset.name}/masks", "--out", relative, "--quiet"]) == 0
    assert "resumed: 40 of 40 frames already done" in capsys.readouterr().out


@pytest.mark.parametrize("out, needle", [("file", "exists and is a file"), ("file/sub", "is a file"), ("/proc/caal_test", "cannot create the folder")])
def test_calibrate_out_that_cannot_be_a_folder_is_refused_before_any_work(small_session, tmp_path, capsys, out, needle):
    (tmp_path / "file").write_text("mine")
    out = out if out.startswith("/") else str(tmp_path / out)
    start = time.perf_counter()
    one_line(capsys, main(["calibrate", str(small_session), "--out", out, "--quiet"]), needle)
    assert time.perf_counter() - start < 2.0  # refused before the calibration ran (it takes several seconds)
    assert (tmp_path / "file").read_text() == "mine"


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0, reason="root writes into read-only folders")
def test_a_read_only_out_is_refused(small_session, tmp_path, capsys):
    (tmp_path / "ro").mkdir(mode=0o555)
    one_line(capsys, main(["calibrate", str(small_session), "--out", str(tmp_path / "ro"), "--quiet"]), "cannot write here")
    one_line(capsys, main(["calibrate", str(small_session), "--out", str(tmp_path / "ro" / "sub"), "--quiet"]), "cannot create the folder")


def test_an_unwritable_out_is_refused_whoever_runs_it(small_session, tmp_path, capsys, monkeypatch):
    """The write probe's failure (what a read-only folder gives a non-root user) becomes one line, and the folder is removed."""
    import caal.io.outputs

    def denied(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(caal.io.outputs.tempfile, "mkstemp", denied)
    one_line(capsys, main(["calibrate", str(small_session), "--out", str(tmp_path / "new"), "--quiet"]), "cannot write here: Permission denied")
    assert not (tmp_path / "new").exists()


def test_target_out_checks(tmp_path, capsys):
    (tmp_path / "folder").mkdir()
    one_line(capsys, main(["target", "--out", str(tmp_path / "folder")]), "is a folder")
    one_line(capsys, main(["target", "--out", str(tmp_path / "board.png")]), "must end in .pdf")
    one_line(capsys, main(["target", "--out", str(tmp_path / "t.pdf"), "--square-size-m", "-0.03"]), "--square-size-m must be positive")
    assert not (tmp_path / "t.pdf").exists() and not (tmp_path / "board.png").exists()


def test_demo_into_a_folder_of_the_users_is_refused(tmp_path, capsys):
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("keep")
    one_line(capsys, main(["demo", str(tmp_path / "mine"), "--quiet"]), "caal did not write", "even with --force")
    assert (tmp_path / "mine" / "notes.txt").read_text() == "keep" and len(list((tmp_path / "mine").iterdir())) == 1


def test_files_follow_the_umask(dataset, tmp_path):
    env = dict(os.environ)
    script = (f"import os, sys; os.umask(0o022); from caal.cli import main; "
              f"sys.exit(main(['label', {str(dataset)!r}, '--masks', {str(dataset / 'masks')!r}, '--out', {str(tmp_path / 'labels')!r}, '--quiet']) "
              f"or main(['simulate', 'labeling', '--out', {str(tmp_path / 'sim')!r}, '--frames', '2', '--quiet']))")
    subprocess.run([sys.executable, "-c", script], check=True, env=env, capture_output=True)
    modes = {p.name: stat.S_IMODE(p.stat().st_mode) for p in (tmp_path / "labels", tmp_path / "labels" / "classes.json", tmp_path / "labels" / "00000.label",
                                                             tmp_path / "sim", tmp_path / "sim" / "masks")}
    assert modes == {"labels": 0o755, "classes.json": 0o644, "00000.label": 0o644, "sim": 0o755, "masks": 0o755}, modes


# --- settings ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("setting, needle", [
    ("radar.dbscan_eps_m=-1", "radar.dbscan_eps_m must be > 0"),
    ("camera.search_scales=2", "camera.search_scales must be in (0, 1]"),
    ("radar.range_min_m=20", "must be below radar.range_max_m"),
    ("time_offset.min_moves=20", "time_offset.min_moves (20) must not exceed time_offset.max_moves (12)"),
])
def test_calibration_settings_out_of_range(small_session, tmp_path, capsys, setting, needle):
    one_line(capsys, main(["calibrate", str(small_session), "--out", str(tmp_path / "out"), "--set", setting]), needle)
    assert not (tmp_path / "out").exists()


def test_labeling_settings_and_workers(dataset, tmp_path, capsys):
    common = ["label", str(dataset), "--masks", str(dataset / "masks"), "--out", str(tmp_path / "out")]
    one_line(capsys, main(common + ["--set", "filter.tau_depth_m=-1"]), "filter.tau_depth_m must be > 0")
    for workers in ("0", "-3", "many"):
        with pytest.raises(SystemExit) as exit_info:
            main(common + ["--workers", workers])
        assert exit_info.value.code == 2
        one_line(capsys, 2, "--workers: must be a whole number >= 1 or auto")
    assert not (tmp_path / "out").exists()


def test_every_numeric_setting_has_a_rule():
    import dataclasses

    from caal.config import RULES, CalibrationConfig, LabelingConfig

    def numeric(config, prefix=""):
        for item in dataclasses.fields(config):
            value = getattr(config, item.name)
            if dataclasses.is_dataclass(value):
                yield from numeric(value, f"{prefix}{item.name}.")
            elif not isinstance(value, (bool, str)):
                yield f"{prefix}{item.name}"

    keys = set(numeric(CalibrationConfig())) | set(numeric(LabelingConfig()))
    assert keys == set(RULES)


# --- inputs ------------------------------------------------------------------------------------------


def test_camera_yaml_without_distortion_is_an_error(small_session, tmp_path, capsys):
    session = tmp_path / "session"
    shutil.copytree(small_session, session)
    camera = yaml.safe_load((session / "camera.yaml").read_text())
    del camera["distortion_coefficients"]
    (session / "camera.yaml").write_text(yaml.safe_dump(camera))
    one_line(capsys, main(["calibrate", str(session), "--out", str(tmp_path / "out")]), "camera.yaml", "no distortion_coefficients", "all zeros")
    camera["distortion_coefficients"] = {"rows": 1, "cols": 5, "data": [0, 0, 0, 0, 0]}  # stated as zero: accepted
    (session / "camera.yaml").write_text(yaml.safe_dump(camera))
    from caal.io.camera_info import read_camera_info

    assert not read_camera_info(session / "camera.yaml").dist_coeffs.any()


def test_half_resolution_masks_without_an_image_are_refused(dataset, tmp_path, capsys):
    masks = tmp_path / "masks"
    masks.mkdir()
    from caal.io.masks import encode_masks_json

    for path in (dataset / "masks").glob("*.json"):
        half = [np.zeros((608, 968), np.uint8)]
        half[0][300:350, 400:480] = 1
        (masks / path.name).write_text(json.dumps(encode_masks_json(half, [1], ["car"], [0.9])))
    code = main(["label", str(dataset), "--masks", str(masks), "--out", str(tmp_path / "out"), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and "masks are 968x608 but the calibration's principal point (968, 628) is not near their centre" in err
    assert not list((tmp_path / "out").glob("*.label"))


def test_radar_csv_messages_name_the_line_and_column(tmp_path):
    from caal.errors import CaalError
    from caal.io.radar_csv import read_radar_csv

    path = tmp_path / "1.csv"
    path.write_text("range_m,azimuth_rad,elevation_rad,velocity_mps,rcs_dbsm\n1,0,0,0,5\n2,0,0,0,5\n3,0,0,x,5\n")
    with pytest.raises(CaalError, match="line 4, column velocity_mps: 'x' is not a number"):
        read_radar_csv(path)
    path.write_text("range_m,azimuth_rad,elevation_rad,velocity_mps,rcs_dbsm\n1,0,0,0,5\n2,0,0,0\n")
    with pytest.raises(CaalError, match="line 3 has 4 values, the header names 5 columns") as info:
        read_radar_csv(path)
    assert "numpy" not in str(info.value) and "usecols" not in str(info.value)


def test_radar_csv_columns_are_found_by_name(tmp_path):
    """Reordered and extra columns are read; the values land in the right fields."""
    from caal.io.radar_csv import read_radar_csv

    path = tmp_path / "1.csv"
    path.write_text("rcs_dbsm,snr_db,velocity_mps,elevation_rad,azimuth_rad,range_m\n12,30,0.5,0.1,-0.2,7\n")
    scan = read_radar_csv(path)
    assert np.allclose(scan.spherical[0], [7, -0.2, 0.1]) and scan.velocity_mps[0] == 0.5 and scan.strength[0] == 12


def test_the_ros_line_names_the_users_frames(small_session, tmp_path, capsys):
    assert main(["calibrate", str(small_session), "--out", str(tmp_path / "c"), "--camera-frame", "front_cam_optical", "--radar-frame", "radar_front"]) == 0
    ros = [line for line in capsys.readouterr().out.splitlines() if line.startswith("ROS: ")]
    assert len(ros) == 1 and ros[0].endswith("--frame-id front_cam_optical --child-frame-id radar_front")


def test_evaluate_scores_the_points_ablate_scores(dataset, tmp_path, capsys):
    assert main(["label", str(dataset), "--masks", str(dataset / "masks"), "--out", str(tmp_path / "l"), "--quiet"]) == 0
    capsys.readouterr()
    assert main(["evaluate", str(dataset), "--pred", str(tmp_path / "l"), "--truth", str(dataset / "truth"), "--masks", str(dataset / "masks")]) == 0
    evaluated = [line for line in capsys.readouterr().out.splitlines() if line.startswith("PA ")][0]
    assert main(["ablate", str(dataset), "--masks", str(dataset / "masks"), "--truth", str(dataset / "truth"), "--method", "robust", "--quiet"]) == 0
    full = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| robust |")][0]  # caal label's default method
    pa, miou = full.split("|")[2].split()[0], full.split("|")[3].split()[0]
    assert f"PA {pa} %" in evaluated and f"mIoU {miou} %" in evaluated
    # without masks and without images the points in the image are unknown: said per frame, not scored differently
    assert main(["evaluate", str(dataset), "--pred", str(tmp_path / "l"), "--truth", str(dataset / "truth")]) == 2
    assert "give --masks" in capsys.readouterr().err
    one_line(capsys, main(["evaluate", str(dataset), "--pred", str(tmp_path / "nope")]), "labels folder not found")
    one_line(capsys, main(["ablate", str(dataset), "--masks", str(tmp_path / "nope")]), "masks folder not found")


# --- results -----------------------------------------------------------------------------------------


def test_implausible_paper_calibration_exits_3_unless_accepted(small_session, tmp_path, capsys):
    """A stronger object beside the reflector in 4 of 12 poses: the paper method fits wrong pairs; ml re-picks the reflector."""
    session = tmp_path / "session"
    shutil.copytree(small_session, session)
    poses = [line.split(",") for line in (session / "poses.csv").read_text().splitlines()[1:]]
    for pose_id, start, end in poses[::3]:
        for path in (session / "radar").glob("*.csv"):
            if int(start) <= int(path.stem) <= int(end):
                rows = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
                reflector = rows[np.argmax(rows[:, 4])]
                distractor = np.tile(reflector + [0.0, np.radians(20), 0.0, 0.0, 15.0], (4, 1))
                distractor[:, 0] += np.arange(4) * 0.05
                np.savetxt(path, np.vstack([rows, distractor]), delimiter=",", fmt="%.6f", comments="",
                           header="range_m,azimuth_rad,elevation_rad,velocity_mps,rcs_dbsm")
    code = main(["calibrate", str(session), "--out", str(tmp_path / "paper"), "--method", "paper", "--quiet"])
    err = capsys.readouterr().err
    assert code == 3 and "the result looks wrong" in err and "reprojection RMSE" in err and "--accept-poor" in err
    data = yaml.safe_load((tmp_path / "paper" / "extrinsics.yaml").read_text())
    assert data["quality"] == "poor" and data["quality_reasons"]  # written, marked
    assert main(["calibrate", str(session), "--out", str(tmp_path / "accepted"), "--method", "paper", "--accept-poor", "--quiet"]) == 0
    # ml finds the reflector where the camera puts it, in every pose: a good fit, exit 0
    assert main(["calibrate", str(session), "--out", str(tmp_path / "ml"), "--quiet"]) == 0
    data = yaml.safe_load((tmp_path / "ml" / "extrinsics.yaml").read_text())
    assert data["quality"] == "good" and data["num_poses"] == 12 and data["mre_px"] < 5


def test_normal_sessions_are_good_with_either_method(small_session, tmp_path):
    for method in ("paper", "ml"):
        assert main(["calibrate", str(small_session), "--out", str(tmp_path / method), "--method", method, "--quiet"]) == 0
        assert yaml.safe_load((tmp_path / method / "extrinsics.yaml").read_text())["quality"] == "good"


# --- the process ---------------------------------------------------------------------------------------


def test_a_closed_pipe_is_not_a_traceback(small_session, tmp_path):
    proc = subprocess.run(f"{sys.executable} -m caal calibrate {small_session} --out {tmp_path / 'out'} --quiet | head -1", shell=True,
                          capture_output=True, text=True, timeout=300)
    assert "Traceback" not in proc.stderr and "BrokenPipe" not in proc.stderr, proc.stderr
    assert (tmp_path / "out" / "extrinsics.yaml").exists()


def test_a_bug_keeps_its_traceback(monkeypatch, capsys):
    import caal.cli

    def broken(args):
        raise ZeroDivisionError("a bug")

    parser = caal.cli.build_parser()
    monkeypatch.setattr(caal.cli, "build_parser", lambda command=None: parser)
    parser._subparsers._group_actions[0].choices["target"].set_defaults(func=broken)
    assert main(["target", "--out", "x.pdf"]) == 1
    err = capsys.readouterr().err
    assert "Traceback" in err and "ZeroDivisionError" in err and "this is a bug in caal" in err


def test_simulate_help_lists_only_its_own_options(capsys):
    for what, own, foreign in (("calibration", "--poses", "--frames"), ("labeling", "--frames", "--poses")):
        with pytest.raises(SystemExit):
            main(["simulate", what, "--help"])
        text = capsys.readouterr().out
        assert own in text and foreign not in text


# --- resumable batches -------------------------------------------------------------------------------


def test_kill_9_then_rerun_gives_the_clean_runs_outputs(tmp_path):
    data = tmp_path / "data"
    simulate_labeling_dataset(data, seed=9, spec=LabelingSceneSpec(num_frames=120), progress=False)
    command = [sys.executable, "-m", "caal", "label", str(data), "--masks", str(data / "masks"), "--quiet"]
    subprocess.run(command + ["--out", str(tmp_path / "clean")], check=True, capture_output=True)
    out = tmp_path / "killed"
    proc = subprocess.Popen(command + ["--out", str(out)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    while proc.poll() is None and (not out.exists() or len(list(out.glob("[!.]*.label"))) < 30):
        time.sleep(0.002)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    # "[!.]": a kill can leave a half-written hidden temporary, which the rerun removes
    finished = {p.name: p.stat().st_mtime_ns for p in out.glob("[!.]*.label")}
    assert 0 < len(finished) < 120, "the kill came too late to test anything"
    (out / ".00001.abcd1234.tmp.label").write_bytes(b"half")  # what a kill in the middle of a write leaves
    rerun = subprocess.run(command + ["--out", str(out)], check=True, capture_output=True, text=True)
    resumed = int(rerun.stdout.split("resumed: ")[1].split()[0])
    assert resumed >= len(finished) - 2  # the frames on record (a kill between rename and record costs a redo)
    clean, killed = snapshot(tmp_path / "clean"), snapshot(out)
    # the folder's marker lists what each run wrote: the killed run's frames were written by the run before the rerun
    assert json.loads(killed.pop(Path(".caal_output")))["kind"] == json.loads(clean.pop(Path(".caal_output")))["kind"] == "labels"
    manifest, report = Path(".caal_manifest.jsonl"), Path("report.md")
    clean.pop(manifest), killed.pop(manifest)
    # the report tells the runs apart (time, frames resumed); its figures over all frames are the same
    assert killed.pop(report).split(b"## Points per class")[1] == clean.pop(report).split(b"## Points per class")[1]
    assert killed == clean  # byte-identical, no leftovers
    untouched = sum((out / name).stat().st_mtime_ns == mtime for name, mtime in finished.items())
    assert untouched >= resumed  # frames finished before the kill were not rewritten
    again = subprocess.run(command + ["--out", str(out), "--force"], check=True, capture_output=True, text=True)
    assert "resumed" not in again.stdout and "labeled 120 frames" in again.stdout
