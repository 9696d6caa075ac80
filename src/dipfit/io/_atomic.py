"""One way to write a file whole or not at all: beside it under a hidden name, fsync, rename.

Every writer in dipfit that must never leave a half-written file goes through here: the output
folders' manifest and the files moved into them ([`dipfit.io.outputs`][dipfit.io.outputs]), a
trial and its sidecar (``write_trial``, ``dipfit import``), a cohort's fits and its trials
folder, and the compiled-function cache. The steps are always the same:

1. the data go to a temporary file in the target's own folder (so the rename never crosses a
   mount point), named ``.<name>.<pid>-<random><suffix>`` (hidden, and recognisable as a
   leftover by the folder's owner);
2. the temporary file is flushed and fsynced;
3. ``os.replace`` puts it in place in one step (a reader sees the old file or the new one);
4. the folder is fsynced, so that the rename itself survives a power cut.

On any exception (Ctrl-C included) the temporary files are removed and the targets are left
as they were. Several files that belong together (a trial CSV and its sidecar) are staged
first and renamed one after the other, in the order given, only when all were written.

Private to dipfit (the names are public within the package): it depends on nothing but the
standard library, so that any layer can use it.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import os
import shutil
import uuid
from collections.abc import Iterator, Sequence
from pathlib import Path

__all__ = ["commit", "copy_into_place", "file_sha256", "fsync_folder", "staged", "staged_folder",
           "temporary_beside", "write_atomic"]


def file_sha256(path: Path) -> str:
    """The SHA-256 of a file's bytes, read a MiB at a time (a manifest's or a cache index's check)."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def temporary_beside(path: str | Path, *, suffix: str = ".tmp") -> Path:
    """A fresh hidden name beside ``path``: ``.<name>.<pid>-<random><suffix>`` (a name that is
    already hidden keeps its single leading dot)."""
    path = Path(path)
    hidden = path.name if path.name.startswith(".") else f".{path.name}"
    return path.with_name(f"{hidden}.{os.getpid()}-{uuid.uuid4().hex[:8]}{suffix}")


def fsync_folder(folder: str | Path) -> None:
    """fsync ``folder`` so that the renames in it are on disk (best effort: not every system
    can open a folder)."""
    with contextlib.suppress(OSError, AttributeError):
        fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _fsync_file(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_CLOEXEC", 0))
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _discard(paths) -> None:
    for path in paths:
        with contextlib.suppress(OSError):
            os.unlink(path)


def write_atomic(path: str | Path, data: bytes | str, *, mode: int = 0o666, suffix: str = ".tmp") -> Path:
    """Write ``data`` to ``path`` whole or not at all (module docstring).

    Parameters
    ----------
    path
        The file to write; its folder must exist.
    data
        The content: bytes, or text written as UTF-8.
    mode
        Permission bits of the new file, before the umask (0o600 for a file only its owner reads).
    suffix
        Suffix of the temporary file (a folder's owner may recognise its leftovers by it).

    Returns
    -------
    Path
        ``path``.
    """
    path = Path(path)
    content = data.encode("utf-8") if isinstance(data, str) else bytes(data)
    temporary = temporary_beside(path, suffix=suffix)
    try:
        fd = os.open(temporary, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0), mode)
        with os.fdopen(fd, "wb") as handle:
            handle.write(content)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(temporary, path)
    except BaseException:
        _discard([temporary])
        raise
    fsync_folder(path.parent)
    return path


def commit(pairs: Sequence[tuple[str | Path, str | Path]]) -> None:
    """Rename each finished temporary file onto its target, in the order given, after fsyncing
    them all; then fsync the targets' folders. A temporary that cannot be renamed is left for the
    caller to remove (``staged`` does)."""
    pairs = [(Path(source), Path(target)) for source, target in pairs]
    for source, _ in pairs:
        _fsync_file(source)
    for source, target in pairs:
        os.replace(source, target)
    for folder in dict.fromkeys(target.parent for _, target in pairs):
        fsync_folder(folder)


@contextlib.contextmanager
def staged(*targets: str | Path, suffix: str = ".tmp") -> Iterator[list[Path]]:
    """Temporary files beside ``targets``, renamed onto them (in that order) when the block ends
    without an exception; removed whatever happens.

    Use as ``with staged(sidecar, csv) as (sidecar_tmp, csv_tmp): write both``. A temporary the
    block did not create is an error on success (the target would otherwise silently keep its
    old content).
    """
    temporaries = [temporary_beside(target, suffix=suffix) for target in targets]
    try:
        yield temporaries
        commit(list(zip(temporaries, targets, strict=True)))
    finally:
        _discard(temporaries)


@contextlib.contextmanager
def staged_folder(folder: str | Path, *, suffix: str = ".partial") -> Iterator[Path]:
    """A hidden sibling of ``folder`` (not yet created) to be filled by the block, renamed onto
    ``folder`` when the block ends without an exception; removed whatever happens. An existing
    ``folder`` is replaced only if it is empty (``OSError`` otherwise, from ``os.rmdir``)."""
    folder = Path(folder)
    partial = temporary_beside(folder, suffix=suffix)
    try:
        yield partial
        if folder.exists():
            folder.rmdir()
        os.replace(partial, folder)
        fsync_folder(folder.parent)
    finally:
        shutil.rmtree(partial, ignore_errors=True)


def copy_into_place(source: str | Path, target: str | Path) -> None:
    """Move ``source`` onto ``target``: a rename, or, across a mount point, a copy beside the
    target renamed in (so the target is never half-written) and the source removed."""
    source, target = Path(source), Path(target)
    try:
        os.replace(source, target)
        return
    except OSError as exc:
        if exc.errno != errno.EXDEV:
            raise
    temporary = temporary_beside(target)
    try:
        shutil.copyfile(source, temporary)
        os.replace(temporary, target)
    except BaseException:
        _discard([temporary])
        raise
    source.unlink()
