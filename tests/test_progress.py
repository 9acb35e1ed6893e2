"""Progress in a log (stderr not a terminal): a line every few seconds for long stages, nothing for short ones."""

import os
import subprocess
import sys
import time

from caal.progress import LogProgress, progress, stage


def test_a_short_stage_prints_nothing_and_a_long_one_logs_its_count(monkeypatch, capsys):
    monkeypatch.setenv("CAAL_PROGRESS_S", "0.2")
    with progress(total=3, desc="quick", unit="frame") as bar:
        bar.update(3)
    assert capsys.readouterr().err == ""
    with progress(total=4, desc="label", unit="frame") as bar:
        assert isinstance(bar, LogProgress)  # stderr is captured: not a terminal
        for _ in range(4):
            time.sleep(0.15)
            bar.update()
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) >= 2 and all(line.startswith("caal: label: ") for line in lines), lines
    assert lines[-1].startswith("caal: label: 4/4 frames (")  # the last line: where it ended
    assert "left)" in lines[0] and "frames/s" in lines[0]


def test_a_stage_without_a_count_says_how_long_it_has_run(monkeypatch, capsys):
    monkeypatch.setenv("CAAL_PROGRESS_S", "0.2")
    with stage("solving (ml, 24 poses)"):
        time.sleep(0.5)
    lines = capsys.readouterr().err.splitlines()
    assert lines[0] == "caal: solving (ml, 24 poses): 0 s so far" and lines[-1].startswith("caal: solving (ml, 24 poses): done in 0.")


def test_quiet_prints_nothing(monkeypatch, capsys):
    monkeypatch.setenv("CAAL_PROGRESS_S", "0.1")
    for item in progress(range(3), desc="x", enabled=False):
        time.sleep(0.1)
    assert capsys.readouterr().err == ""


def test_a_command_in_a_log_prints_progress_lines(tmp_path):
    env = dict(os.environ, CAAL_PROGRESS_S="0.3")
    run = subprocess.run([sys.executable, "-m", "caal", "simulate", "labeling", "--out", str(tmp_path / "d"), "--frames", "40"],
                         capture_output=True, text=True, env=env, timeout=300)
    assert run.returncode == 0, run.stderr
    lines = [line for line in run.stderr.splitlines() if line.startswith("caal: simulate: ")]
    assert lines and "\r" not in run.stderr and lines[-1].startswith("caal: simulate: 40/40 frames"), run.stderr
