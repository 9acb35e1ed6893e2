"""Output folders and files, checked before any work: never a file, never unwritable, never an input.

A command that writes a folder calls :func:`output_folder` first: it refuses a path that is a file, that
cannot be created or written, or that is an input, lies inside one or contains one, and removes the folder
again when the command fails before writing anything into it.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

from caal.errors import CaalError


def _overlap(out: Path, inputs) -> tuple[Path, str] | None:
    """The first input that ``out`` is, lies inside of or contains (resolved paths), and which; or None."""
    target = out.resolve()
    for candidate in inputs:
        if candidate is None:
            continue
        source = Path(candidate).resolve()
        if target == source:
            return Path(candidate), "is"
        if source in target.parents:
            return Path(candidate), "lies inside"
        if target in source.parents:
            return Path(candidate), "contains"
    return None


def check_output_path(out: str | os.PathLike, inputs=(), flag: str = "--out", folder: bool = True) -> Path:
    """Refuse ``out`` when it overlaps an input, or is a file where a folder goes (or a folder where a file goes).

    Raises
    ------
    CaalError
        Naming the output and the reason.
    """
    out = Path(out)
    overlap = _overlap(out, inputs)
    if overlap is not None:
        inside, relation = overlap
        raise CaalError(f"{flag} {relation} the input {inside}: caal never writes into an input; choose a folder outside it", out)
    if folder and out.exists() and not out.is_dir():
        raise CaalError(f"{flag} exists and is a file, not a folder", out)
    if not folder and out.is_dir():
        raise CaalError(f"{flag} is a folder; give a file name", out)
    for parent in [out, *out.parents] if folder else list(out.parents):
        if parent.exists():
            if not parent.is_dir():
                raise CaalError(f"cannot create {out}: {parent} is a file", out)
            break
    return out


def _probe(folder: Path) -> None:
    """Write and remove a file in ``folder`` (CaalError when the folder cannot be written)."""
    try:
        fd, probe = tempfile.mkstemp(prefix=".caal-write-check.", dir=folder)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise CaalError(f"cannot write here: {exc.strerror}", folder) from exc


@contextlib.contextmanager
def output_folder(out: str | os.PathLike, inputs=(), flag: str = "--out"):
    """Check, create and probe the output folder; yield it; remove it again if the block fails with it empty."""
    out = check_output_path(out, inputs, flag)
    created = not out.exists()
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CaalError(f"cannot create the folder: {exc.strerror}", out) from exc
    try:
        _probe(out)
        yield out
    except BaseException:
        if created:
            with contextlib.suppress(OSError):
                out.rmdir()  # only when nothing was written into it
        raise


def check_output_file(out: str | os.PathLike, inputs=(), flag: str = "--out", suffix: str | None = None) -> Path:
    """Refuse an output file that is a folder, overlaps an input, has the wrong suffix or cannot be written."""
    out = check_output_path(out, inputs, flag, folder=False)
    if suffix and out.suffix.lower() != suffix:
        raise CaalError(f"{flag} must end in {suffix} (the file is written as {suffix[1:].upper()})", out)
    existing = next(p for p in out.parents if p.exists())
    _probe(existing)
    return out
