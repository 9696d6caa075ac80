"""Reading a user's file without ever blocking, and decoding its text whatever the BOM.

A FIFO, a device or a socket given where a file is expected would block ``open`` or ``read``
for good (``mkfifo trial.csv``: the reader waits for a writer that never comes). So a file is
opened with ``O_NONBLOCK`` (which makes ``open`` itself return at once, even on a FIFO), checked
with ``fstat`` to be a regular file, and only then read. Folders are refused the same way.

Private: ``dipfit.io`` and ``dipfit.Body.from_json`` use it; it depends on nothing but
``dipfit.errors``, so that the lowest layer (anthropometrics) can use it too.
"""

from __future__ import annotations

import difflib
import os
import stat
from pathlib import Path

from dipfit.errors import DataError

__all__ = ["decode_text", "did_you_mean", "file_kind", "read_bytes", "read_text", "require_file"]

#: The BOMs a text file may start with, longest first (UTF-32 LE starts like UTF-16 LE).
_BOMS = (
    (b"\xef\xbb\xbf", "utf-8"),
    (b"\xff\xfe\x00\x00", "utf-32-le"),
    (b"\x00\x00\xfe\xff", "utf-32-be"),
    (b"\xff\xfe", "utf-16-le"),
    (b"\xfe\xff", "utf-16-be"),
)


def file_kind(mode: int) -> str:
    """What a ``st_mode`` is, in words: "a folder", "a FIFO (named pipe)", ..."""
    if stat.S_ISDIR(mode):
        return "a folder"
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    if stat.S_ISCHR(mode):
        return "a character device"
    if stat.S_ISBLK(mode):
        return "a block device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


def require_file(path: str | Path, *, what: str = "file", error: type[Exception] = DataError) -> Path:
    """``path`` if it names a regular file, checked with ``stat`` (which never blocks): for the
    readers that open a file themselves (ezc3d, a line reader), where a FIFO would block them for
    good and a folder made ezc3d spin at full CPU, deaf to Ctrl-C (measured on ``mkdir x.c3d``).

    Parameters
    ----------
    path
        The file.
    what
        What the file should be, for the message.
    error
        The exception class raised.

    Returns
    -------
    pathlib.Path
        The path.
    """
    path = Path(path)
    try:
        info = os.stat(path)
    except FileNotFoundError:
        raise error(f"{path}: no such file; check the path") from None
    except OSError as exc:
        raise error(f"{path}: cannot read ({exc.strerror}); check the path and its permissions") from None
    if not stat.S_ISREG(info.st_mode):
        raise error(f"{path}: is {file_kind(info.st_mode)}, not a file; give the path of a {what}")
    return path


def read_bytes(path: str | Path, *, what: str = "file", limit: int | None = None,
               error: type[Exception] = DataError) -> bytes:
    """The bytes of the regular file ``path``, refusing anything that could block.

    Parameters
    ----------
    path
        The file to read.
    what
        What the file should be, for the message ("trial CSV", "JSON file").
    limit
        Largest size accepted [bytes]; None for no limit.
    error
        The exception class raised (a ``dipfit.errors.DipfitError`` subclass).

    Returns
    -------
    bytes
        The whole content.
    """
    path = Path(path)
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(path, flags)
    except FileNotFoundError:
        raise error(f"{path}: cannot read: no such file; check the path") from None
    except OSError as exc:
        raise error(f"{path}: cannot read ({exc.strerror}); check the path and its permissions") from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise error(f"{path}: is {file_kind(info.st_mode)}, not a file; give the path of a {what}")
        if limit is not None and info.st_size > limit:
            raise error(f"{path}: {info.st_size / 1e6:.1f} MB is too large for a {what} "
                        f"(at most {limit / 1e6:g} MB); check the path")
        with os.fdopen(fd, "rb") as handle:
            fd = -1  # the file object owns it now
            return handle.read()
    except OSError as exc:
        raise error(f"{path}: cannot read ({exc.strerror})") from None
    finally:
        if fd >= 0:
            os.close(fd)


def decode_text(data: bytes, path: str | Path, *, error: type[Exception] = DataError) -> str:
    """Text of ``data``: UTF-8 by default, any UTF BOM honoured and removed.

    A spreadsheet often saves CSV and JSON with a BOM; ``json.loads`` refuses one and pandas
    accepts one, so both readers go through here and accept the same files.
    """
    encoding, start = "utf-8", 0
    for bom, name in _BOMS:
        if data.startswith(bom):
            encoding, start = name, len(bom)
            break
    try:
        return data[start:].decode(encoding)
    except UnicodeDecodeError as exc:
        raise error(f"{path}: not {encoding.upper()} text (byte 0x{data[start + exc.start]:02x} at offset "
                    f"{start + exc.start}); save the file as UTF-8") from None


def read_text(path: str | Path, *, what: str = "file", limit: int | None = None,
              error: type[Exception] = DataError) -> str:
    """``read_bytes`` then ``decode_text``."""
    return decode_text(read_bytes(path, what=what, limit=limit, error=error), path, error=error)


def did_you_mean(name: str, choices, cutoff: float = 0.6) -> str:
    """" (did you mean 'x'?)" when ``name`` is close to one of ``choices`` other than itself, else ""
    (a key refused where it does not belong is never told it meant itself)."""
    close = difflib.get_close_matches(str(name), [str(c) for c in choices if str(c) != str(name)], n=1,
                                      cutoff=cutoff)
    return f" (did you mean {close[0]!r}?)" if close else ""
