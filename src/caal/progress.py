"""Progress of long stages: a bar on a terminal, a line every few seconds in a log.

On a terminal (stderr is a TTY) :func:`progress` is a ``tqdm`` bar that clears itself. Elsewhere -- a log file,
CI, ``nohup`` -- a bar would be one endless line of carriage returns, so a stage that has run for
:data:`LOG_INTERVAL_S` seconds prints ``caal: <stage>: <done>/<total> <unit>s (<rate>/s, <elapsed> s, ~<left> s left)``
to stderr, then again every :data:`LOG_INTERVAL_S` seconds, and once more when it ends. A stage shorter than
that prints nothing. :func:`stage` does the same for work without a count (a solve, a report).
"""

from __future__ import annotations

import os
import sys
import threading
import time

#: seconds between the lines of a stage when stderr is not a terminal (``CAAL_PROGRESS_S`` overrides)
LOG_INTERVAL_S = 5.0


def _interval_s() -> float:
    try:
        return max(0.1, float(os.environ.get("CAAL_PROGRESS_S", LOG_INTERVAL_S)))
    except ValueError:
        return LOG_INTERVAL_S


class LogProgress:
    """A stage's progress as log lines (the part of ``tqdm``'s interface caal uses: ``update``, ``close``,
    iteration, ``with``). A background timer prints the lines, so a stage whose items are slow still shows."""

    def __init__(self, iterable=None, total: int | None = None, desc: str = "", unit: str = "it", enabled: bool = True):
        self.iterable = iterable
        self.total = total if total is not None else (len(iterable) if hasattr(iterable, "__len__") else None)
        self.desc, self.unit, self.n = desc, unit, 0
        self.start = time.monotonic()
        self.lines = 0
        self._stop = threading.Event()
        self._timer = None
        if enabled:
            self._timer = threading.Thread(target=self._run, name=f"caal progress {desc}", daemon=True)
            self._timer.start()

    def _run(self) -> None:
        interval = _interval_s()
        while not self._stop.wait(interval):
            self._line()

    def _line(self, final: bool = False) -> None:
        elapsed = time.monotonic() - self.start
        if self.total is None and self.n == 0:
            text = f"done in {elapsed:.1f} s" if final else f"{elapsed:.0f} s so far"
        else:
            rate = self.n / elapsed if elapsed > 0 else 0.0
            done = f"{self.n}/{self.total}" if self.total else f"{self.n}"
            left = f", ~{(self.total - self.n) / rate:.0f} s left" if self.total and rate > 0 and self.n < self.total else ""
            text = f"{done} {self.unit}s ({rate:.3g} {self.unit}s/s, {elapsed:.0f} s{left})"
        print(f"caal: {self.desc}: {text}", file=sys.stderr, flush=True)
        self.lines += 1

    def update(self, n: int = 1) -> None:
        self.n += n

    def close(self) -> None:
        if self._timer is None:
            return
        self._stop.set()
        self._timer.join()
        self._timer = None
        if self.lines:  # a stage that logged says where it ended
            self._line(final=True)

    def __iter__(self):
        try:
            for item in self.iterable:
                yield item
                self.n += 1
        finally:
            self.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def progress(iterable=None, total: int | None = None, desc: str = "", unit: str = "it", enabled: bool = True):
    """A progress display for a stage: ``tqdm`` on a terminal, :class:`LogProgress` lines elsewhere, nothing when
    ``enabled`` is False (``--quiet``). Use it as ``tqdm``: iterate over it, or ``with`` it and ``update()``."""
    if enabled and sys.stderr.isatty():
        from tqdm import tqdm

        return tqdm(iterable, total=total, desc=desc, unit=unit, leave=False)
    return LogProgress(iterable, total, desc, unit, enabled)


def stage(desc: str, enabled: bool = True) -> LogProgress:
    """A stage without a count (``with stage("solving"): ...``): after a few seconds, a line every few seconds
    saying how long it has run, on a terminal too."""
    return LogProgress(None, None, desc, "step", enabled)
