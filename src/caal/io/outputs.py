"""The output policy of every command: what may be written where, checked before any work.

- An output never overlaps an input: it is not an input, does not lie inside one and does not contain one.
  A session's or recording's ``images/`` sub-folder stands for the whole session (its ``camera.yaml`` is an
  input too).
- An output that exists is replaced only when it is caal's own output **of the same kind** and the user says
  so (``--force``), or when the command resumes its own run (``caal label``, ``segment``, ``ablate --out``).
  A file or folder of another kind -- a camera.yaml caal did not write, a session's target.yaml, someone's rig
  calibration, a folder of photographs -- is never written over, with or without ``--force``.
- Two runs cannot write into one output folder at once: the folder is locked (``flock``) while a run writes.
- A folder that cannot be created or written is one line (``cannot write here: Read-only file system``).

caal marks what it writes: an output folder holds a small hidden file :data:`MARKER_NAME` (its kind, the
command, caal's version, and for resumable batches what the run was made from); a YAML file starts with a
``# caal: <kind> ...`` comment; a PDF names caal in its Creator; a PNG carries a ``Software`` text chunk; a
Rerun recording has caal's application id. Folders written before markers existed are recognised by their
files (:func:`folder_kind`).
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import shutil
import struct
import tempfile
import time
import zlib
from pathlib import Path

from caal.errors import CaalError

#: the hidden file that says which kind of output a folder is (no extension: readers that glob *.json skip it)
MARKER_NAME = ".caal_output"

#: folder kinds, as the messages name them
FOLDER_KINDS = {
    "calibration": ("a rig calibration", "caal calibrate"),
    "check": ("a calibration check", "caal check"),
    "labels": ("labels", "caal label"),
    "masks": ("instance masks", "caal segment"),
    "ablation": ("an ablation", "caal ablate"),
    "simulation": ("a simulated data set", "caal simulate"),
    "demo": ("a demo's output", "caal demo"),
    "review page": ("a review page", "caal view --html"),
}
#: file kinds, as the messages name them
FILE_KINDS = {
    "target pdf": "a printable board (caal target)",
    "target yaml": "a board description (caal target --yaml)",
    "camera yaml": "camera intrinsics (caal intrinsics)",
    "coverage png": "a coverage picture (caal intrinsics)",
    "rerun recording": "a Rerun recording (caal view)",
    "reliability png": "a reliability diagram (caal evaluate)",
}
#: files a session or recording holds beside its images: an ``images/`` folder next to them means a session
SESSION_FILES = ("camera.yaml", "target.yaml", "poses.csv")
#: a session's or recording's sub-folders: given as an input, they stand for the whole session
SESSION_FOLDERS = ("images", "radar")


# --- what a path is ---------------------------------------------------------------------------------


def _input_roots(inputs) -> list[tuple[Path, str]]:
    """The inputs, and for a sub-folder of a session or recording (its ``images/``) the session itself; each with
    how a message names it."""
    roots = []
    for candidate in inputs:
        if candidate is None:
            continue
        path = Path(candidate)
        roots.append((path, str(path)))
        parent = path.resolve().parent
        if path.is_dir() and path.resolve().name in SESSION_FOLDERS and any((parent / name).exists() for name in SESSION_FILES):
            roots.append((parent, f"{parent} (the session or recording {path} belongs to)"))
    return roots


def _overlap(out: Path, inputs) -> tuple[str, str] | None:
    """The first input that ``out`` is, lies inside of or contains (resolved paths), and which; or None."""
    target = out.resolve()
    for path, candidate in _input_roots(inputs):
        source = path.resolve()
        if target == source:
            return candidate, "is"
        if source in target.parents:
            return candidate, "lies inside"
        if target in source.parents:
            return candidate, "contains"
    return None


def _read_marker(folder: Path) -> dict | None:
    try:
        marker = json.loads((folder / MARKER_NAME).read_text(encoding="utf-8"))
    except FileNotFoundError:
        return None
    except (OSError, UnicodeDecodeError, ValueError):
        return {"kind": "unreadable"}
    return marker if isinstance(marker, dict) else {"kind": "unreadable"}


def folder_kind(folder: str | os.PathLike) -> tuple[str | None, dict]:
    """Which kind of caal output ``folder`` is (a key of :data:`FOLDER_KINDS`) and its marker; ``(None, {})``
    when caal did not write it. Folders from before the marker are recognised by their files."""
    from caal.io.manifest import MANIFEST_NAME

    folder = Path(folder)
    marker = _read_marker(folder)
    if marker is not None:
        return marker.get("kind"), marker
    names = {p.name for p in folder.iterdir()} if folder.is_dir() else set()
    if ".caal_demo" in names:
        return "demo", {}
    if MANIFEST_NAME in names:
        return ("labels" if "classes.json" in names else "ablation" if "ablation.md" in names else "masks"), {}
    # only signatures a person's folder would not have: the simulators' truth files, calibrate's four files
    if {"check.yaml", "extrinsics.yaml", "calib_kitti.txt"} <= names:
        return "check", {}
    if {"extrinsics.yaml", "calib_kitti.txt", "report.png", "camera.yaml"} <= names:
        return "calibration", {}
    if {"truth.yaml", "poses.csv", "truth_radar_sources.npz"} <= names or {"truth_calibration.json", "truth", "masks"} <= names:
        return "simulation", {}
    return None, {}


def _text_kind(head: bytes) -> str | None:
    line = head.split(b"\n", 1)[0].decode("utf-8", "replace")
    if line.startswith("# caal: "):
        kind = line[len("# caal: "):].split(" (", 1)[0].strip()
        return kind if kind in FILE_KINDS else None
    return None


def file_kind(path: str | os.PathLike) -> str | None:
    """Which kind of caal output file ``path`` is (a key of :data:`FILE_KINDS`), or None when caal did not write it."""
    try:
        with open(path, "rb") as handle:
            head = handle.read(1 << 16)
    except OSError:
        return None
    if head.startswith(b"%PDF"):
        return "target pdf" if b"/Creator (caal target)" in head or _pdf_creator(path) else None
    if head.startswith(b"\x89PNG"):
        return png_kind(head)
    if head.startswith(b"RRF"):
        return "rerun recording" if b"caal" in head else None
    return _text_kind(head)


def _pdf_creator(path) -> bool:
    """matplotlib writes the Info dictionary at the end of the file."""
    with open(path, "rb") as handle:
        handle.seek(max(0, os.path.getsize(path) - (1 << 16)))
        return b"/Creator (caal target)" in handle.read()


def describe(path: Path) -> str:
    """What an existing path is, in words: caal's kind of output, or what it holds."""
    if path.is_dir():
        kind, marker = folder_kind(path)
        if kind in FOLDER_KINDS:
            return f"{FOLDER_KINDS[kind][0]} written by {marker.get('command') or FOLDER_KINDS[kind][1]}"
        if kind is not None:
            return "a caal output folder whose marker cannot be read"
        names = sorted(p.name for p in path.iterdir() if not p.name.startswith("."))
        return f"a folder of files caal did not write ({', '.join(names[:3])}{', ...' if len(names) > 3 else ''})"
    kind = file_kind(path)
    if kind is not None:
        return FILE_KINDS[kind]
    if path.name in SESSION_FILES and _is_session(path.parent):
        return f"the {path.name} of the session {path.parent}"
    return f"a {path.suffix[1:] or 'plain'} file caal did not write"


def _is_session(folder: Path) -> bool:
    return (folder / "images").is_dir() or (folder / "radar").is_dir() or (folder / "poses.csv").exists()


def header_line(kind: str, command: str) -> str:
    """The first line of a YAML file caal writes as ``kind``: ``# caal: <kind> (written by <command> <version>)``."""
    from caal import __version__

    return f"# caal: {kind} (written by {command}, caal {__version__})\n"


def tag_png(data: bytes, kind: str) -> bytes:
    """``data`` (a PNG) with a ``Software`` text chunk naming caal's kind of picture, after its header chunk."""
    chunk = b"Software\0caal " + kind.encode("latin-1")
    record = struct.pack(">I", len(chunk)) + b"tEXt" + chunk + struct.pack(">I", zlib.crc32(b"tEXt" + chunk) & 0xFFFFFFFF)
    end_of_header = 8 + 8 + struct.unpack(">I", data[8:12])[0] + 4
    return data[:end_of_header] + record + data[end_of_header:]


def png_kind(head: bytes) -> str | None:
    """The kind a PNG's caal ``Software`` chunk names (:func:`tag_png`), read from its first bytes."""
    at = head.find(b"tEXtSoftware\0caal ")
    if at < 4:
        return None
    (length,) = struct.unpack(">I", head[at - 4 : at])
    kind = head[at + 4 : at + 4 + length].split(b"\0", 1)[1][len(b"caal "):].decode("latin-1")
    return kind if kind in FILE_KINDS else None


# --- checks ----------------------------------------------------------------------------------------


def check_output_path(out: str | os.PathLike, inputs=(), flag: str = "--out", folder: bool = True) -> Path:
    """Refuse ``out`` when it overlaps an input, or is a file where a folder goes (or a folder where a file goes).

    Raises
    ------
    CaalError
        Naming the output and the reason.
    """
    out = Path(out)
    if out.is_symlink() and not out.exists():
        raise CaalError(f"{flag} is a symbolic link to {os.readlink(out)}, which does not exist", out)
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


def probe_writable(folder: Path) -> None:
    """Write and remove a file in ``folder`` (CaalError when the folder cannot be written)."""
    try:
        fd, probe = tempfile.mkstemp(prefix=".caal-write-check.", dir=folder)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise CaalError(f"cannot write here: {exc.strerror}", folder) from exc


def _mkdir(out: Path) -> None:
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CaalError(f"cannot create the folder: {exc.strerror}", out) from exc


def _visible_entries(folder: Path) -> list[Path]:
    """What a folder holds, less caal's marker and the leftovers of interrupted atomic writes."""
    return [p for p in folder.iterdir() if p.name != MARKER_NAME and not (p.name.startswith(".") and ".tmp" in p.name)]


def check_existing_folder(out: Path, kind: str, flag: str = "--out", force: bool = False, resume: bool = False, run: str | None = None,
                          made_from: str | None = None) -> bool:
    """Whether ``out`` (an existing or new folder) may be written as ``kind``; True when it holds a previous
    output that this run replaces (``force``). CaalError when it may not be written."""
    if not out.is_dir() or not _visible_entries(out):
        return False
    existing, marker = folder_kind(out)
    what = describe(out)
    if existing is None:
        raise CaalError(f"{flag} exists and is {what}: caal never writes over them, even with --force; choose a new or empty folder", out)
    if existing != kind:
        mine = FOLDER_KINDS[kind][0]
        raise CaalError(f"{flag} exists and is {what}, not {mine}: caal never writes over it, even with --force; choose another folder", out)
    if resume and not force:
        if run is not None and marker.get("run") not in (None, run):
            before = marker.get("made_from")
            differs = f"that run: {before}; this run: {made_from}" if before != made_from else f"{made_from}, with other settings"
            raise CaalError(f"{flag} holds {what} by another run ({differs}); add --force to replace them, or choose another folder", out)
        return False
    if not force:
        raise CaalError(f"{flag} exists and holds {what}; add --force to replace it, or choose another folder", out)
    return True


@contextlib.contextmanager
def _locked(out: Path, flag: str):
    """Hold an exclusive ``flock`` on the folder itself while the block runs; CaalError when another run holds it.
    Where the file system cannot lock a folder (NFS emulates flock with byte-range locks), the run goes on unlocked."""
    import fcntl

    fd = os.open(out, os.O_RDONLY | os.O_DIRECTORY)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise CaalError(f"another caal run is writing into this {flag} folder right now; wait for it to finish or choose another folder",
                                out) from exc
            if exc.errno not in (errno.EBADF, errno.ENOLCK, errno.EOPNOTSUPP, errno.EINVAL, errno.ENOSYS):
                raise
        yield
    finally:
        os.close(fd)  # releases the lock


def write_marker(folder: Path, kind: str, run: str | None = None, made_from: str | None = None, written: list[str] | None = None) -> None:
    """Write the folder's :data:`MARKER_NAME` (kind, command, caal version, the run's fingerprint, and once the run
    has ended the top-level names it wrote: all a later ``--force`` may remove)."""
    from caal import __version__
    from caal.io.atomic import write_text_atomic

    record = {"kind": kind, "command": FOLDER_KINDS[kind][1], "caal": __version__}
    if run is not None:
        record.update(run=run, made_from=made_from)
    if written is not None:
        record["written"] = sorted(written)
    write_text_atomic(folder / MARKER_NAME, json.dumps(record) + "\n")


@contextlib.contextmanager
def output_folder(out: str | os.PathLike, inputs=(), flag: str = "--out", *, kind: str, force: bool = False, resume: bool = False,
                  run: str | None = None, made_from: str | None = None):
    """Check, create, lock and mark the output folder; yield it; undo what the run made if it fails.

    ``kind`` is a key of :data:`FOLDER_KINDS`. ``resume``: the command resumes its own run in a folder of its
    kind (``run`` fingerprints what it is made from; a folder of another run needs ``force``). Otherwise an
    existing output of the kind needs ``force``, and then the entries the run did not write again are
    removed when it succeeds, so the folder holds this run's output alone.
    """
    out = check_output_path(out, inputs, flag)
    check_existing_folder(out, kind, flag, force, resume, run, made_from)  # before touching it: another kind is never opened
    created = not out.exists()
    _mkdir(out)
    try:
        probe_writable(out)
        with _locked(out, flag):
            replacing = check_existing_folder(out, kind, flag, force, resume, run, made_from)  # again under the lock: a run may have finished meanwhile
            # what --force may remove: the names the previous run recorded as its own, nothing else in the folder
            earlier = set(folder_kind(out)[1].get("written", []))
            before = {p: p.lstat().st_mtime_ns for p in _visible_entries(out) if p.name in earlier} if replacing else {}
            had_marker = (out / MARKER_NAME).exists()
            start_ns = time.time_ns()
            try:
                write_marker(out, kind, run, made_from, sorted(earlier) if earlier else None)  # kept until this run ends
            except OSError as exc:
                raise CaalError(f"cannot write here: {exc.strerror}", out) from exc
            try:
                yield out
            except BaseException:
                if not had_marker and not _visible_entries(out):
                    (out / MARKER_NAME).unlink(missing_ok=True)
                raise
            for path, mtime_ns in before.items():  # the previous run's own entries this run did not write again
                with contextlib.suppress(OSError):
                    if path.lstat().st_mtime_ns == mtime_ns and mtime_ns < start_ns:
                        shutil.rmtree(path) if path.is_dir() and not path.is_symlink() else path.unlink()
            # the entries this run wrote (new or rewritten), and those of its earlier runs it resumed
            written = {p.name for p in _visible_entries(out) if p.lstat().st_mtime_ns >= start_ns}
            if not replacing:  # a resumed run's earlier entries are this run's too
                written |= {name for name in earlier if (out / name).exists()}
            with contextlib.suppress(OSError):
                write_marker(out, kind, run, made_from, sorted(written))
    except BaseException:
        if created:
            with contextlib.suppress(OSError):
                out.rmdir()  # only when nothing was written into it
        raise


@contextlib.contextmanager
def new_folder(out: str | os.PathLike, inputs=(), flag: str = "--out", *, kind: str, force: bool = False):
    """For commands that make the folder anew (the simulators assemble it elsewhere and rename it into place;
    the demo fills it): check the policy, set a previous output aside while the block runs (restored if the
    block fails, its partial folder removed; deleted if it succeeds), and mark the new folder."""
    out = check_output_path(out, inputs, flag)
    replacing = check_existing_folder(out, kind, flag, force)
    parent = next(p for p in [out.parent, *out.parent.parents] if p.exists())
    probe_writable(parent)
    empty = out.is_dir() and not replacing and not any(out.iterdir())
    if empty:
        out.rmdir()  # an empty folder: the new one takes its place (made again if the block fails)
    aside, held = None, contextlib.ExitStack()
    if replacing:  # a run still writing the previous output holds its lock: refused, nothing moved
        held.enter_context(_locked(out, flag))
        aside = Path(tempfile.mkdtemp(prefix=f".{out.name}.caal-previous.", dir=out.parent))
        os.replace(out, aside / "previous")
    try:
        yield out
        write_marker(out, kind)
    except BaseException:
        if aside is not None:
            if out.exists():  # what the failed run made: the previous output comes back instead
                shutil.rmtree(out)
            os.replace(aside / "previous", out)
            aside.rmdir()
        elif empty and not out.exists():
            out.mkdir()
        raise
    finally:
        held.close()
    if aside is not None:
        shutil.rmtree(aside, ignore_errors=True)


def check_output_file(out: str | os.PathLike, inputs=(), flag: str = "--out", suffix: str | None = None, *, kind: str | None = None,
                      force: bool = False) -> Path:
    """Refuse an output file that is a folder, overlaps an input, has the wrong suffix or cannot be written, or
    that exists and is not caal's ``kind`` of file (never replaced) or is, without ``force``."""
    out = check_output_path(out, inputs, flag, folder=False)
    if suffix and out.suffix.lower() != suffix:
        raise CaalError(f"{flag} must end in {suffix} (the file is written as {suffix[1:].upper()})", out)
    if out.is_symlink():
        raise CaalError(f"{flag} is a symbolic link (to {os.readlink(out)}): caal never writes through one; choose another path", out)
    if out.exists():
        what = describe(out)
        if out.name in SESSION_FILES and _is_session(out.parent):  # whoever wrote it, the session reads it
            raise CaalError(f"{flag} exists and is the {out.name} of the session {out.parent}: caal never writes over it, even with --force; "
                            "choose another path", out)
        if kind is None or file_kind(out) != kind:
            raise CaalError(f"{flag} exists and is {what}: caal never writes over it, even with --force; choose another path", out)
        if not force:
            raise CaalError(f"{flag} exists and is {what}; add --force to replace it, or choose another path", out)
    existing = next(p for p in out.parents if p.exists())
    probe_writable(existing)
    return out
