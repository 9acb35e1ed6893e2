"""Import a command's heavy modules in a background thread while its first work runs.

SciPy's optimisers and spatial structures take ~0.5 s to import, as long as a calibration's first images take to
decode and search; OpenCV releases the GIL while it works, so the two overlap. A module that fails to import here
is left alone: the import where it is used raises the error.
"""

from __future__ import annotations

import importlib
import threading


def preload(*modules: str) -> threading.Thread:
    """Start importing ``modules`` (dotted names) in a daemon thread; returns the thread."""

    def run() -> None:
        for name in modules:
            try:
                importlib.import_module(name)
            except Exception:  # noqa: BLE001 - reported where the module is used
                pass

    thread = threading.Thread(target=run, name="caal-preload", daemon=True)
    thread.start()
    return thread
