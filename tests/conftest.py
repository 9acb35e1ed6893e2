"""Shared fixtures: small simulated sessions (self-contained) and the optional real data folder."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from caal.sim.calibration_session import SessionSpec, simulate_calibration_session

REPO_ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("CAAL_SHARED_DATA", REPO_ROOT.parent / "shared" / "data"))


def shared_data(name: str) -> Path:
    """A folder of ../shared/data, or skip the test when it is absent (a user's fresh clone)."""
    path = SHARED_DATA / name
    if not path.is_dir():
        pytest.skip(f"real data folder {path} not present")
    return path


@pytest.fixture(autouse=True)
def no_progress_lines(monkeypatch):
    """Tests read stderr line by line: the log lines of long stages (caal.progress) are tested on their own."""
    monkeypatch.setenv("CAAL_PROGRESS_S", "3600")


@pytest.fixture(scope="session")
def small_session(tmp_path_factory) -> Path:
    """A 12-pose simulated session (one image and two radar frames per pose)."""
    path = tmp_path_factory.mktemp("sim") / "session"
    simulate_calibration_session(path, seed=7, spec=SessionSpec(num_poses=12, images_per_pose=1, radar_frames_per_pose=2), progress=False)
    return path
