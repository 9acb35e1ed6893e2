"""Atomic file writes: write to a temporary name in the same folder, then rename. And whole-file reads.

Temporary files and folders are created private (0600 / 0700) and given the modes the user's umask
asks for when they take their final name, as files written directly would have.
"""

from __future__ import annotations

import contextlib
import itertools
import os
import tempfile
from pathlib import Path


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def publish_mode(path: str | os.PathLike, folder: bool = False) -> None:
    """Give a file (0666) or folder (0777) made private by ``tempfile`` the modes the umask allows."""
    os.chmod(path, (0o777 if folder else 0o666) & ~_umask())


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike):
    """Yield a temporary path beside ``path``; rename it onto ``path`` only if the block succeeds.

    The suffix is kept so writers that pick a format by extension (OpenCV, matplotlib) still work.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}", dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        publish_mode(tmp)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


#: numbers the temporary files of this process (with its pid: names no other process on this host uses; O_EXCL guards the rest)
_TEMPORARY = itertools.count()


def _open_temporary(path: str) -> tuple[int, str]:
    """A new private (0600) file beside ``path``, named as ``tempfile`` would (".<stem>.<unique>.tmp<suffix>") but
    without its random names: a batch writes thousands. Plain strings: this runs three times a labeled frame."""
    folder, name = os.path.split(path)
    stem, suffix = os.path.splitext(name)
    temporary = os.path.join(folder, f".{stem}.{os.getpid()}-{next(_TEMPORARY)}.tmp{suffix}")
    try:
        return os.open(temporary, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600), temporary
    except FileNotFoundError:
        os.makedirs(folder or ".", exist_ok=True)
        return _open_temporary(path)
    except FileExistsError:  # left by a killed process that had this pid
        return tempfile.mkstemp(prefix=f".{stem}.", suffix=f".tmp{suffix}", dir=folder or None)


def _publish(tmp: str | os.PathLike, path: str | os.PathLike, replace: bool) -> None:
    """Give ``tmp`` the name ``path``: renamed over it (``replace``), else linked, so that a file another run
    made meanwhile is never replaced (CaalError)."""
    if replace:
        os.replace(tmp, path)
        return
    try:
        os.link(tmp, path)
    except FileExistsError:
        from caal.errors import CaalError

        raise CaalError("was written by another run meanwhile; left as that run wrote it", path) from None
    except OSError:  # a file system without hard links: the check and the rename are not one step there
        if os.path.exists(path):
            from caal.errors import CaalError

            raise CaalError("was written by another run meanwhile; left as that run wrote it", path) from None
        os.replace(tmp, path)
        return
    os.unlink(tmp)


def write_bytes_atomic(path: str | os.PathLike, data: bytes, replace: bool = True) -> None:
    """Write ``data`` to a temporary file beside ``path``, give it the umask's modes, rename it onto ``path``
    (with ``replace=False`` only if no file of that name exists by then, CaalError otherwise)."""
    path = os.fspath(path)
    fd, tmp = _open_temporary(path)
    try:
        view = memoryview(data)
        while view:
            view = view[os.write(fd, view):]
        os.fchmod(fd, 0o666 & ~_umask())
        os.close(fd)
        fd = -1
        _publish(tmp, path, replace)
    except BaseException:
        if fd >= 0:
            os.close(fd)
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def write_text_atomic(path: str | os.PathLike, text: str, replace: bool = True) -> None:
    write_bytes_atomic(path, text.encode("utf-8"), replace)


def write_files_atomic(folder: str | os.PathLike, contents: dict[str, str | bytes], replace: bool = True) -> list[Path]:
    """Write ``{name: text or bytes}`` into ``folder``: every file to a temporary name first, then all renamed.

    If any write fails, no file of the set is replaced (the temporary files are removed). With
    ``replace=False`` a file that exists by then is left as it is (CaalError; the files before it are written).
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    staged: list[tuple[Path, Path]] = []
    try:
        for name, content in contents.items():
            path = folder / name
            fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}", dir=folder)
            with os.fdopen(fd, "wb") as handle:
                handle.write(content.encode("utf-8") if isinstance(content, str) else content)
            publish_mode(tmp)
            staged.append((Path(tmp), path))
    except BaseException:
        for tmp, _ in staged:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
        raise
    try:
        for tmp, path in staged:
            _publish(tmp, path, replace)
    finally:
        for tmp, _ in staged:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
    return [path for _, path in staged]


@contextlib.contextmanager
def staging_folder(out_dir: str | os.PathLike):
    """Yield a temporary folder beside ``out_dir``; it becomes ``out_dir`` only if the block succeeds.

    ``out_dir`` must not exist or be empty (CaalError otherwise), so nothing of the user's is replaced.
    """
    import shutil

    from caal.errors import CaalError

    out_dir = Path(out_dir)
    if out_dir.exists() and (not out_dir.is_dir() or any(out_dir.iterdir())):
        raise CaalError("output folder exists and is not empty", out_dir)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", dir=out_dir.parent))
    try:
        yield staging
        publish_mode(staging, folder=True)
        try:
            if out_dir.exists():
                out_dir.rmdir()
            os.replace(staging, out_dir)
        except OSError as exc:  # another run's folder took the name meanwhile (ENOTEMPTY, EEXIST)
            raise CaalError(f"was written by another run meanwhile; left as that run wrote it ({exc.strerror})", out_dir) from exc
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise


def read_whole_file(path: str | os.PathLike) -> bytes:
    """A file's bytes, read with one ``read`` where it can be (a quarter of ``Path.read_bytes``' time for the
    small files a batch reads per frame). Raises what ``open`` raises (FileNotFoundError, IsADirectoryError, ...)."""
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_CLOEXEC", 0))
    try:
        want = os.fstat(fd).st_size + 1  # one more than its size: a short read is its end, even if it grew meanwhile
        parts = [os.read(fd, want)]
        while len(parts[-1]) == want:  # it grew, or states no size (/proc): on to its end
            want = max(want, 1 << 16)
            parts.append(os.read(fd, want))
    finally:
        os.close(fd)
    return parts[0] if len(parts) == 1 else b"".join(parts)


def read_json(path: str | os.PathLike, what: str = "file"):
    """Parse a JSON file; CaalError naming the file when it is missing or malformed."""
    import json

    from caal.errors import CaalError

    try:
        return json.loads(read_whole_file(path).decode("utf-8"))
    except FileNotFoundError as exc:
        raise CaalError(f"{what} not found", path) from exc
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CaalError(f"malformed JSON: {exc}", path) from exc
