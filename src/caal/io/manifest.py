"""Resumable batches: a manifest of finished frames in the output folder.

``OUT/.caal_manifest.jsonl`` holds one JSON line per finished frame: its id and a fingerprint of everything
its outputs depend on (the settings, and the size and modification time of each input file). A frame's line
is appended only after its outputs have been renamed into place, so after an interruption (even ``kill
-9``) a rerun with the same settings skips the frames on record whose inputs are unchanged and redoes the
rest; outputs are written atomically, so a frame is either complete or absent. A torn last line is ignored.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
from pathlib import Path
from stat import S_ISDIR

MANIFEST_NAME = ".caal_manifest.jsonl"
#: leftovers of an interrupted atomic write (tempfile names: ".<stem>.<random>.tmp<suffix>")
STALE_TEMPORARIES = ".*.tmp*"


@functools.lru_cache(maxsize=256)
def _resolved_folder(folder: str) -> str:
    return os.fspath(Path(folder).resolve())


def file_signature(path: str | os.PathLike) -> str:
    """``path:size:mtime_ns`` of a file (or of every file in a folder), ``path:missing`` when absent; the path
    resolved (its folder, once per folder), so a rerun may spell it differently."""
    path = os.fspath(path)
    folder, name = os.path.split(os.path.abspath(path))  # absolute first: the folder cache outlives a chdir
    resolved = os.path.join(_resolved_folder(folder), name)
    try:
        stat = os.stat(resolved)
    except OSError:
        return f"{resolved}:missing"
    if S_ISDIR(stat.st_mode):
        return ";".join(file_signature(p) for p in sorted(Path(path).rglob("*")) if p.is_file())
    return f"{resolved}:{stat.st_size}:{stat.st_mtime_ns}"


def fingerprint(*parts) -> str:
    """A short hash of strings (settings, file signatures)."""
    digest = hashlib.sha256()
    for part in parts:
        digest.update(str(part).encode("utf-8"))
        digest.update(b"\0")
    return digest.hexdigest()[:32]


def settings_fingerprint(*settings) -> str:
    """A hash of settings objects (dataclasses or plain values), stable across runs."""
    import dataclasses

    from caal import __version__

    def plain(value):
        if dataclasses.is_dataclass(value):
            return dataclasses.asdict(value)
        if hasattr(value, "__dict__"):
            return {k: v for k, v in vars(value).items() if not k.startswith("_")}
        return value

    return fingerprint(__version__, json.dumps([plain(s) for s in settings], sort_keys=True, default=str))


class Manifest:
    """The finished frames of a batch whose outputs go to ``out_dir``.

    ``force`` starts over: the old manifest is discarded and every frame recomputed.
    """

    def __init__(self, out_dir: str | os.PathLike, force: bool = False):
        self.path = Path(out_dir) / MANIFEST_NAME
        self.finished: dict[str, str] = {}
        if force:
            self.path.unlink(missing_ok=True)
        elif self.path.exists():
            lines = self.path.read_text(encoding="utf-8", errors="replace").splitlines()
            for line in lines:
                try:
                    record = json.loads(line)
                    self.finished[str(record["frame"])] = str(record["fingerprint"])
                except (ValueError, KeyError, TypeError):
                    continue  # a line torn by an interruption
            if len(lines) > 2 * len(self.finished) + 100:  # reruns appended superseded lines: keep the latest
                from caal.io.atomic import write_text_atomic

                write_text_atomic(self.path, "".join(json.dumps({"frame": f, "fingerprint": h}) + "\n" for f, h in self.finished.items()))

    def is_done(self, frame_id: str, frame_fingerprint: str, outputs: list[Path]) -> bool:
        """The frame is on record with this fingerprint and its outputs exist."""
        return self.finished.get(frame_id) == frame_fingerprint and all(Path(p).exists() for p in outputs)

    def record(self, frame_id: str, frame_fingerprint: str) -> None:
        """Append the frame's line (one write, so lines from several processes of one host never interleave;
        network file systems do not promise that, so a Ray batch records from its own process only)."""
        line = json.dumps({"frame": frame_id, "fingerprint": frame_fingerprint}) + "\n"
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o666)
        try:
            os.write(fd, line.encode("utf-8"))
        finally:
            os.close(fd)


def remove_stale_temporaries(out_dir: str | os.PathLike) -> int:
    """Delete temporary files an interrupted run left in ``out_dir``; returns how many."""
    removed = 0
    for path in Path(out_dir).glob(STALE_TEMPORARIES):
        if path.is_file():
            path.unlink(missing_ok=True)
            removed += 1
    return removed
