"""The CLI end to end, and the bad-input policy: one line naming the file, exit 2, no output files."""

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from caal.cli import main


def run_cli(*args, capsys=None):
    code = main([str(a) for a in args])
    captured = capsys.readouterr() if capsys else None
    return code, captured


@pytest.fixture()
def session_copy(small_session, tmp_path) -> Path:
    target = tmp_path / "session"
    shutil.copytree(small_session, target)
    return target


def assert_bad(capsys, out_dir: Path, args, *needles):
    code, captured = run_cli(*args, capsys=capsys)
    assert code == 2
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("caal: error: "), captured.err
    for needle in needles:
        assert str(needle) in lines[0]
    assert not out_dir.exists() or not any(out_dir.iterdir()), "no partial output"


def test_calibrate_writes_outputs(small_session, tmp_path, capsys):
    code, captured = run_cli("calibrate", small_session, "--out", tmp_path / "out", "--quiet", capsys=capsys)
    assert code == 0
    assert "ros2 run tf2_ros static_transform_publisher" in captured.out
    for name in ("extrinsics.yaml", "camera.yaml", "calib_kitti.txt", "report.png"):
        assert (tmp_path / "out" / name).stat().st_size > 0
    assert not list((tmp_path / "out").glob(".*tmp*")), "no temporary files left"


def test_missing_session(tmp_path, capsys):
    assert_bad(capsys, tmp_path / "out", ["calibrate", tmp_path / "nope", "--out", tmp_path / "out"], tmp_path / "nope", "not found")


def test_malformed_camera_yaml(session_copy, tmp_path, capsys):
    (session_copy / "camera.yaml").write_text("image_width: 1920\ncamera_matrix: {data: [1, 2\n")
    assert_bad(capsys, tmp_path / "out", ["calibrate", session_copy, "--out", tmp_path / "out"], "camera.yaml", "malformed YAML")


def test_camera_yaml_missing_key(session_copy, tmp_path, capsys):
    text = (session_copy / "camera.yaml").read_text().replace("camera_matrix", "kamera_matrix")
    (session_copy / "camera.yaml").write_text(text)
    assert_bad(capsys, tmp_path / "out", ["calibrate", session_copy, "--out", tmp_path / "out"], "camera.yaml", "camera_matrix")


def test_nan_in_radar_csv(session_copy, tmp_path, capsys):
    radar = sorted((session_copy / "radar").glob("*.csv"))[0]
    lines = radar.read_text().splitlines()
    lines[3] = "nan," + lines[3].split(",", 1)[1]
    radar.write_text("\n".join(lines) + "\n")
    assert_bad(capsys, tmp_path / "out", ["calibrate", session_copy, "--out", tmp_path / "out"], radar.name, "NaN or inf on line 4")


def test_malformed_radar_csv(session_copy, tmp_path, capsys):
    radar = sorted((session_copy / "radar").glob("*.csv"))[0]
    radar.write_text("range_m,azimuth_rad,elevation_rad,velocity_mps,rcs_dbsm\n1,2,3,4,5\n\n1,2,three,4,5\n")
    # the file's own line number and the column's name, not numpy's row/column of the body
    assert_bad(capsys, tmp_path / "out", ["calibrate", session_copy, "--out", tmp_path / "out"], radar.name, "line 4, column elevation_rad: 'three' is not a number")


def test_undecodable_image(session_copy, tmp_path, capsys):
    image = sorted((session_copy / "images").glob("*.jpg"))[0]
    image.write_bytes(b"not a jpeg at all")
    import yaml

    # skipped and listed, as a batch skips a bad frame: the pose is lost, the calibration goes on
    code, captured = run_cli("calibrate", session_copy, "--out", tmp_path / "out", capsys=capsys)
    assert code == 0, captured.err
    assert f"skipped image {image}: image cannot be decoded" in captured.err
    assert "caal: warning: 1 images could not be decoded and were skipped" in captured.err
    data = yaml.safe_load((tmp_path / "out" / "extrinsics.yaml").read_text())
    assert sum(not p["used"] for p in data["poses"]) == 1 and "cannot be read" in next(p["reason"] for p in data["poses"] if not p["used"])


def test_too_few_poses_lists_skip_reasons(session_copy, tmp_path, capsys):
    # blank out all but three images: the chessboard is not found there
    for image in sorted((session_copy / "images").glob("*.jpg"))[3:]:
        import cv2

        cv2.imwrite(str(image), np.full((1080, 1920, 3), 90, np.uint8))
    assert_bad(
        capsys, tmp_path / "out", ["calibrate", session_copy, "--out", tmp_path / "out"], session_copy, "at least 4 are needed", "not found"
    )


def test_degenerate_geometry(session_copy, tmp_path, capsys):
    # keep only poses whose reflector lies on one line: rewrite every radar frame to one straight line
    import yaml

    truth = yaml.safe_load((session_copy / "truth.yaml").read_text())
    frames = sorted((session_copy / "radar").glob("*.csv"))
    header = "range_m,azimuth_rad,elevation_rad,velocity_mps,rcs_dbsm"
    for k, frame in enumerate(frames):
        r = 4.0 + 0.1 * k
        rows = [f"{r + dr},{0.1},{0.05},0.0,{20.0 - i}" for i, dr in enumerate((0.0, 0.05, 0.1))]
        frame.write_text(header + "\n" + "\n".join(rows) + "\n")
    assert truth["poses"]
    assert_bad(capsys, tmp_path / "out", ["calibrate", session_copy, "--out", tmp_path / "out"], "degenerate geometry")


def test_unknown_config_key(small_session, tmp_path, capsys):
    assert_bad(capsys, tmp_path / "out", ["calibrate", small_session, "--out", tmp_path / "out", "--set", "radar.eps=1"], "unknown config key")


def test_simulate_refuses_non_empty_folder(tmp_path, capsys):
    (tmp_path / "s").mkdir()
    (tmp_path / "s" / "keep.txt").write_text("mine")
    assert_bad(capsys, tmp_path / "nothing", ["simulate", "calibration", "--out", tmp_path / "s"], "caal did not write")
    assert (tmp_path / "s" / "keep.txt").read_text() == "mine"


def test_target_pdf_is_a4_at_exact_scale(tmp_path, capsys):
    code, captured = run_cli("target", "--out", tmp_path / "t.pdf", capsys=capsys)
    assert code == 0
    data = (tmp_path / "t.pdf").read_bytes()
    assert data.startswith(b"%PDF")
    # A4 landscape in PostScript points: 297 mm x 210 mm = 841.89 x 595.28 pt
    import re

    box = [float(v) for v in re.search(rb"/MediaBox\s*\[\s*([\d.\s]+)\]", data).group(1).split()]
    assert box[2] == pytest.approx(841.89, abs=0.5) and box[3] == pytest.approx(595.28, abs=0.5)


def test_target_too_big_for_a4(tmp_path, capsys):
    assert_bad(capsys, tmp_path / "x", ["target", "--out", tmp_path / "x" / "t.pdf", "--square-size-m", "0.05"], "does not fit")


def test_demo_small(tmp_path):
    """The installed console script, as a user runs it."""
    proc = subprocess.run(
        [sys.executable, "-m", "caal", "demo", str(tmp_path / "demo"), "--poses", "6", "--hold-s", "0.4", "--quiet", "--frames", "8"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr
    assert "rotation error" in proc.stdout and "translation error" in proc.stdout
    rotation = float(proc.stdout.split("rotation error")[1].split("deg")[0])
    assert rotation < 3.0
    assert "found 6 still windows" in proc.stdout  # from the bag, without poses.csv
    assert (tmp_path / "demo" / "calibration" / "extrinsics.yaml").exists() and (tmp_path / "demo" / "recording.mcap").is_file()
    assert len(list((tmp_path / "demo" / "labels").glob("*.label"))) == 8
    full_pa = float(proc.stdout.split("4D-CAAL full")[1].split("PA")[1].split("%")[0])
    assert full_pa > 80.0
    # the closing hint checks the drive against its own rig (not the calibration rig's extrinsic)
    hint = next(line for line in proc.stdout.splitlines() if line.startswith("next: caal check"))
    words = hint.split("   (")[0].split()
    assert words[words.index("--calibration") + 1].endswith("drive/calibration")
    assert all(Path(words[k]).exists() for k in (3, words.index("--masks") + 1, words.index("--calibration") + 1))


def test_calibrate_method_flag(small_session, tmp_path, capsys):
    import yaml

    assert main(["calibrate", str(small_session), "--out", str(tmp_path / "p"), "--method", "paper", "--quiet"]) == 0
    assert yaml.safe_load((tmp_path / "p" / "extrinsics.yaml").read_text())["method"] == "paper"
    assert main(["calibrate", str(small_session), "--out", str(tmp_path / "m"), "--quiet"]) == 0
    data = yaml.safe_load((tmp_path / "m" / "extrinsics.yaml").read_text())
    assert data["method"] == "ml" and len(data["sigma_translation_m"]) == 3
    assert "1-sigma: rotation" in capsys.readouterr().out


def _modules_after(code: str) -> set[str]:
    """The modules a fresh interpreter has imported after running ``code`` (caal's CLI called in it)."""
    script = f"import sys\nfrom caal.cli import main\ntry:\n    {code}\nexcept SystemExit:\n    pass\nprint(' '.join(sys.modules))"
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120, check=True)
    return set(proc.stdout.split())


def test_help_imports_no_numerical_library():
    """`caal --help` lists every command without building them: no numpy, OpenCV, scipy or command module."""
    loaded = _modules_after("main(['--help'])")
    assert not loaded & {"numpy", "cv2", "scipy", "sklearn", "matplotlib", "caal.cli.label", "caal.cli.calibrate"}, sorted(loaded)


def test_a_command_builds_only_its_own_parser():
    """`caal target --help` imports the target command, not the labeling or calibration pipelines."""
    loaded = _modules_after("main(['target', '--help'])")
    assert "caal.cli.target" in loaded
    assert not loaded & {"caal.cli.label", "caal.cli.calibrate", "caal.labeling.batch", "caal.calibration.pipeline", "sklearn"}, sorted(loaded)


def test_the_calibration_pipeline_imports_scipy_only_in_the_background():
    """Importing the calibration pipeline loads no SciPy (the solvers import it where they run); ``calibrate()``
    starts importing it in a background thread while the images decode."""
    loaded = _modules_after("import caal.calibration.pipeline")
    assert "caal.calibration.pipeline" in loaded and not loaded & {"scipy.optimize", "scipy.spatial", "scipy.sparse"}, sorted(loaded & {"scipy.optimize"})
    # a module that cannot be imported is left alone, the others are imported
    loaded = _modules_after("from caal.calibration.pipeline import SOLVER_MODULES; from caal.preload import preload; "
                            "preload('caal_no_such_module', *SOLVER_MODULES).join(60)")
    assert {"scipy.optimize", "scipy.spatial", "scipy.sparse.csgraph"} <= loaded


def _own_process(setup: str, argv: list[str]) -> subprocess.CompletedProcess:
    """caal's own process (``main()`` reading sys.argv, as the console script runs it) after ``setup``; stdout
    block-buffered, as on a pipe (PYTHONUNBUFFERED unset), so that an unflushed line would be lost."""
    import os

    script = f"import sys\n{setup}\nfrom caal.cli import main\nsys.argv = {['caal'] + argv!r}\nsys.exit(main())\n"
    environment = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}
    return subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120, env=environment)


def test_the_own_process_ends_with_the_commands_code_its_output_and_its_exit_handlers(tmp_path):
    marker, teardown = tmp_path / "atexit", tmp_path / "teardown"
    setup = (f"import atexit\natexit.register(lambda: open({str(marker)!r}, 'w').write('ran'))\n"
             f"class Teardown:\n    def __del__(self):\n        open({str(teardown)!r}, 'w').write('torn down')\n"
             "kept = Teardown()")
    done = _own_process(setup, ["--help"])
    # all of it, as a normal exit prints it (argv given: no early end)
    normal = subprocess.run([sys.executable, "-c", "from caal.cli import main\nmain(['--help'])"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0 and done.stdout == normal.stdout and "target" in done.stdout
    assert marker.read_text() == "ran"  # a coverage tool's or Rerun's handler still runs
    assert not teardown.exists()  # the modules were not torn down: that is the time saved
    marker.unlink()
    bad = _own_process(setup, ["calibrate", str(tmp_path / "nowhere"), "--out", str(tmp_path / "o")])
    assert bad.returncode == 2 and bad.stderr.strip() == f"caal: error: {tmp_path / 'nowhere'}: not found"
    assert marker.read_text() == "ran"
    usage = _own_process("", ["calibrate"])
    assert usage.returncode == 2 and "required" in usage.stderr


def test_the_own_process_waits_for_a_thread_still_running_and_for_a_profiler(tmp_path):
    """A thread that is not a daemon is waited for, and a profiler gets its report, as with Python's own exit."""
    marker = tmp_path / "thread"
    setup = ("import threading, time\n"
             f"threading.Thread(target=lambda: (time.sleep(0.5), open({str(marker)!r}, 'w').write('done'))).start()")
    done = _own_process(setup, ["--version"])
    assert done.returncode == 0 and done.stdout.startswith("caal ")
    assert marker.read_text() == "done"
    profile = tmp_path / "profile.out"
    profiled = subprocess.run([sys.executable, "-m", "cProfile", "-o", str(profile), "-m", "caal", "--version"], capture_output=True, text=True, timeout=120)
    assert profiled.returncode == 0 and profile.stat().st_size > 0


def test_every_command_has_a_module_with_its_arguments(capsys):
    """The full parser (no command named) builds every command; each one's --help works and names its own flags."""
    from caal.cli import COMMANDS, build_parser

    parser = build_parser()
    choices = parser._subparsers._group_actions[0].choices
    assert list(choices) == [name for name, _, _ in COMMANDS]
    for name in choices:
        with pytest.raises(SystemExit) as exit_info:
            main([name, "--help"])
        assert exit_info.value.code == 0
        assert f"usage: caal {name}" in capsys.readouterr().out
