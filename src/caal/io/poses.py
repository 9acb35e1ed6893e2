"""poses.csv: ``pose_id,start_ns,end_ns`` per static target pose (it replaces the still-window search)."""

from __future__ import annotations

import csv
from pathlib import Path

from caal.errors import CaalError
from caal.model import PoseWindow


def read_pose_windows(path: str | Path) -> list[PoseWindow]:
    """The windows of a poses.csv, in file order."""
    path = Path(path)
    try:
        with open(path, encoding="utf-8", newline="") as handle:
            rows = list(csv.DictReader(handle))
    except FileNotFoundError as exc:
        raise CaalError("poses file not found", path) from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise CaalError(f"cannot read: {exc}", path) from exc
    windows = []
    for line, row in enumerate(rows, start=2):
        try:
            window = PoseWindow(str(row["pose_id"]).strip(), int(row["start_ns"]), int(row["end_ns"]))
        except (KeyError, TypeError, ValueError, AttributeError, OverflowError) as exc:
            raise CaalError(f"line {line}: expected pose_id,start_ns,end_ns integers", path) from exc
        if window.end_ns < window.start_ns:
            raise CaalError(f"line {line}: end_ns is before start_ns", path)
        if any(w.pose_id == window.pose_id for w in windows):
            raise CaalError(f"line {line}: pose_id {window.pose_id} is listed twice (one line per pose)", path)
        overlap = next((w for w in windows if w.start_ns <= window.end_ns and window.start_ns <= w.end_ns), None)
        if overlap is not None:
            raise CaalError(f"line {line}: the window of pose {window.pose_id} overlaps pose {overlap.pose_id}'s: a frame belongs to one pose", path)
        windows.append(window)
    if not windows:
        raise CaalError("no poses listed", path)
    return windows
