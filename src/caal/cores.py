"""How many cores this process may use (for thread and process pools), and OpenCV's own threads while a pool calls it."""

from __future__ import annotations

import contextlib
import math
import os
from pathlib import Path


def usable_cores() -> int:
    """The cores this process may run on: its CPU affinity, capped by a cgroup v2 CPU quota (containers)."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    try:
        quota, period = Path("/sys/fs/cgroup/cpu.max").read_text(encoding="ascii").split()[:2]
        if quota != "max":
            cores = min(cores, max(1, math.ceil(int(quota) / int(period))))
    except (OSError, ValueError):
        pass
    return cores


@contextlib.contextmanager
def opencv_threads_per_caller(callers: int):
    """While ``callers`` threads call OpenCV at once (> 1), each of its calls runs on one thread: a pool of as
    many threads as cores already keeps them busy, and OpenCV's own threads on top only contend (~5-10 % of a
    calibration's board search measured on 2 cores). OpenCV's thread count is process-wide; restored after (two
    such blocks at once in one process, e.g. two calibrations in threads, would restore each other's)."""
    if callers <= 1:
        yield
        return
    import cv2

    before = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        yield
    finally:
        cv2.setNumThreads(before)
