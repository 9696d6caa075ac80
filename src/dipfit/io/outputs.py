"""Output folders you can trust: a run replaces only what dipfit wrote there, all or nothing.

A command writes into a staging folder and, when it has succeeded, moves its files into
``--out``. What is in ``--out`` besides:

- ``.dipfit-manifest.json``: every file the last run wrote (path, size, SHA-256) and the
  sub-folders it made. The next run replaces exactly those files, removes those it no longer
  produces, and never touches anything else: a file that is not in the manifest, or that was
  changed since dipfit wrote it, is the user's, and a run that would replace or remove it is
  refused before anything moves (naming the file). So is a run that would overwrite or remove
  one of its own inputs (``dipfit analyze s/steps.csv --out s``).
- ``.dipfit.lock`` while a run writes: its PID, host, process start time and command. A second
  run into the same folder is refused; a lock left by a killed run is recognised as stale
  (``flock`` on the file is released by the kernel when its holder dies; the PID, checked
  against the recorded start time, covers holders the kernel lock cannot see) and taken over.
- ``.dipfit-staging-<pid>-<random>/``: a run's files until it succeeds. The staging folder lives
  inside ``--out``, so on ``--out``'s own filesystem: a mounted volume, a docker volume or a
  symlink to ``/dev/shm`` as ``--out`` work (the files are renamed, never copied across a mount).
  A staging folder of a killed run is removed by the next run into the folder.

Moving the files in is guarded too: the manifest is first rewritten to list the old and the new
files with the staging folder's name, a visible ``INCOMPLETE.txt`` is written, then the files
are renamed into place one by one, the old ones removed, the final manifest written and
``INCOMPLETE.txt`` removed. A run killed in between (SIGKILL, a power cut) leaves a folder that
mixes two runs' files, and ``INCOMPLETE.txt`` says so where a user looks (which command, and how
to finish); the next run into the folder completes the move before it starts, says so on
stderr (one warning) and removes ``INCOMPLETE.txt``.

Failures are one [`OutputError`][dipfit.errors.OutputError] line: a folder that cannot be created or
is read-only, a full disk, a file in the way, a run already writing there.
"""

from __future__ import annotations

import contextlib
import datetime
import errno
import json
import os
import shutil
import signal
import socket
import sys
import tempfile
import threading
import warnings
from collections.abc import Iterable, Iterator
from pathlib import Path, PurePosixPath

from dipfit.errors import DipfitWarning, OutputError
from dipfit.io._atomic import copy_into_place, file_sha256, write_atomic

__all__ = ["INCOMPLETE_NAME", "LOCK_NAME", "MANIFEST_NAME", "STAGING_PREFIX", "OutputFolder", "output_folder",
           "read_manifest"]

#: The manifest of what the last run wrote (hidden; see the module docstring).
MANIFEST_NAME = ".dipfit-manifest.json"
#: The lock file a run holds while it writes.
LOCK_NAME = ".dipfit.lock"
#: Prefix of the staging folders inside the output folder.
STAGING_PREFIX = ".dipfit-staging-"
#: The visible note in a folder whose run was killed while it moved its files in.
INCOMPLETE_NAME = "INCOMPLETE.txt"
#: The first line of that note (a file of that name without it is the user's, and kept).
_INCOMPLETE_MARK = "dipfit: this folder mixes the files of two runs"
_RESERVED = (MANIFEST_NAME, LOCK_NAME, INCOMPLETE_NAME)
#: errno values that mean "this folder cannot take the results" rather than a bug.
_WRITE_ERRORS = {errno.ENOSPC, errno.EROFS, errno.EACCES, errno.EPERM, errno.EIO, errno.EFBIG,
                 getattr(errno, "EDQUOT", errno.ENOSPC)}


def _safe_relative(name) -> str | None:
    """``name`` as a clean relative POSIX path inside the folder, or None if it is not one (an
    absolute path, ``..``, a reserved name): a tampered manifest can never point outside."""
    if not isinstance(name, str) or not name or "\\" in name or "\0" in name:
        return None
    path = PurePosixPath(name)
    if path.is_absolute() or any(part in ("", ".", "..") for part in path.parts):
        return None
    if path.parts[0] in _RESERVED or path.parts[0].startswith(STAGING_PREFIX):
        return None
    return path.as_posix()


def read_manifest(folder: str | Path) -> dict:
    """The manifest of ``folder``: ``{"files": {path: {"size", "sha256"}}, "folders": [...],
    "complete": bool, ...}``; empty lists when there is none. A manifest that cannot be read
    gives ``{"broken": True}`` with no files, so that nothing in the folder is taken for dipfit's.

    Parameters
    ----------
    folder
        An output folder.

    Returns
    -------
    dict
        The manifest, its entries checked to lie inside the folder.
    """
    path = Path(folder) / MANIFEST_NAME
    empty = {"files": {}, "folders": [], "complete": True}
    if not path.exists() and not path.is_symlink():
        return empty
    try:
        if not path.is_file() or path.stat().st_size > 50_000_000:
            raise ValueError("not a small regular file")
        data = json.loads(path.read_text(encoding="utf-8"))
        files = data["files"]
        if not isinstance(files, dict):
            raise ValueError("files is not an object")
        clean = {}
        for name, entry in files.items():
            rel = _safe_relative(name)
            if rel is not None and isinstance(entry, dict):
                sha = entry.get("sha256")
                clean[rel] = {"size": entry.get("size"), "sha256": sha if isinstance(sha, str) else None}
        folders = [f for f in (_safe_relative(f) for f in data.get("folders", [])) if f is not None]
        manifest = {**data, "files": clean, "folders": folders, "complete": data.get("complete", True) is True}
        return manifest
    except (OSError, ValueError, KeyError, TypeError, UnicodeDecodeError, RecursionError):
        return {**empty, "broken": True}


def _write_json_atomic(path: Path, data: dict) -> None:
    """Write ``data`` to ``path`` whole or not at all (``dipfit.io._atomic``; readable by its owner
    only, as the manifest always was)."""
    write_atomic(path, json.dumps(data, indent=1, sort_keys=True) + "\n", mode=0o600)


# -- the lock ----------------------------------------------------------------------------------
def _start_time(pid: int) -> str | None:
    """The start time of process ``pid`` (clock ticks since boot, /proc/PID/stat field 22), or
    None where /proc does not say: with the PID it names one process even after PID reuse."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
        return text[text.rindex(")") + 2 :].split()[19]
    except (OSError, ValueError, IndexError):
        return None


def _alive(holder: dict) -> bool:
    """Whether the process recorded in a lock still runs (on this host)."""
    pid = holder.get("pid")
    if not isinstance(pid, int) or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # another user's process: it exists
    except OSError:
        return False
    recorded, now = holder.get("start"), _start_time(pid)
    return not (recorded and now and recorded != now)  # the PID was reused by another process


class _Lock:
    """``.dipfit.lock`` in a folder, held for a run (see the module docstring)."""

    def __init__(self, folder: Path, command: str) -> None:
        self.folder, self.path, self.command = folder, folder / LOCK_NAME, command
        self.fd = -1
        self.stale: dict | None = None

    def _holder(self, fd: int) -> dict:
        try:
            data = json.loads(os.pread(fd, 65536, 0).decode("utf-8") or "{}")
            return data if isinstance(data, dict) else {}
        except (OSError, ValueError, UnicodeDecodeError):
            return {}

    def _refuse(self, holder: dict) -> OutputError:
        who = f"PID {holder.get('pid', '?')}"
        if holder.get("host") and holder.get("host") != socket.gethostname():
            who += f" on {holder['host']}"
        what = f" (`{holder['command']}`, since {holder.get('since', '?')})" if holder.get("command") else ""
        return OutputError(f"{self.folder}: another dipfit run, {who}{what}, is writing into this folder; "
                           f"wait for it to finish or choose another --out (if no such run exists, delete "
                           f"{self.path})")

    def acquire(self) -> None:
        for _ in range(20):
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0), 0o644)
            except OSError as exc:
                raise OutputError(f"{self.folder}: cannot write into the output folder ({exc.strerror}); "
                                  "choose another --out") from None
            kernel_lock = True
            try:
                import fcntl

                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = self._holder(fd)
                os.close(fd)
                raise self._refuse(holder) from None
            except (ImportError, OSError):
                kernel_lock = False  # no flock here (Windows, some network filesystems): PID only
            try:
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if not same:  # the previous holder removed the file between our open and our lock
                os.close(fd)
                continue
            holder = self._holder(fd)
            local = holder.get("host") in (None, socket.gethostname())
            if holder.get("pid") not in (None, os.getpid()) and (
                    (local and _alive(holder)) or (not local and not kernel_lock)):
                os.close(fd)
                raise self._refuse(holder)
            self.stale = holder or None
            mine = {"pid": os.getpid(), "host": socket.gethostname(), "start": _start_time(os.getpid()),
                    "command": self.command,
                    "since": datetime.datetime.now().astimezone().isoformat(timespec="seconds")}
            try:
                os.ftruncate(fd, 0)
                os.pwrite(fd, json.dumps(mine).encode(), 0)
                os.fsync(fd)
            except OSError as exc:
                os.close(fd)
                raise OutputError(f"{self.folder}: cannot write into the output folder ({exc.strerror}); "
                                  "choose another --out") from None
            self.fd = fd
            return
        raise OutputError(f"{self.folder}: could not take {self.path} (other runs keep replacing it); "
                          "choose another --out")

    def release(self) -> None:
        if self.fd < 0:
            return
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.path)
        os.close(self.fd)
        self.fd = -1


# -- the folder --------------------------------------------------------------------------------
@contextlib.contextmanager
def _signals_held() -> Iterator[None]:
    """Hold SIGINT and SIGTERM while files are moved into place (a Ctrl-C then takes effect
    right after, with the folder whole). Only the main thread can do this."""
    held = {signal.SIGINT, signal.SIGTERM}
    if threading.current_thread() is not threading.main_thread() or not hasattr(signal, "pthread_sigmask"):
        yield
        return
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, held)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def _walk(folder: Path) -> list[str]:
    """Relative POSIX paths of the regular files under ``folder``."""
    files = []
    for root, _, names in os.walk(folder):
        for name in names:
            path = Path(root) / name
            if path.is_file() and not path.is_symlink():
                files.append(path.relative_to(folder).as_posix())
    return sorted(files)


#: How a staged file goes into place (a module name of its own so that tests can interrupt a move).
_place = copy_into_place


class OutputFolder:
    """An output folder for one run: lock, staging, manifest (see the module docstring).

    Use [`output_folder`][dipfit.io.outputs.output_folder]; the object is the context manager
    behind it.

    Parameters
    ----------
    out : str or Path
        The output folder (``--out``); created if missing.
    inputs : iterable of str or Path, default ()
        Files the run reads: refused if the run would overwrite or remove one of them.
    produces : iterable of str, default ()
        Relative paths the run is known to write, checked before the run starts.
    command : str, optional
        The command line recorded in the lock and the manifest (default: ``sys.argv``).

    Raises
    ------
    OutputError
        If ``out`` is empty; the other refusals come when the context is entered or left.
    """

    def __init__(self, out: str | Path, *, inputs: Iterable[str | Path] = (), produces: Iterable[str] = (),
                 command: str | None = None) -> None:
        if str(out).strip() == "":
            raise OutputError("--out is empty; give the folder to write into")
        self.out = Path(out)
        self.inputs = [Path(p) for p in inputs]
        self.produces = [p for p in (_safe_relative(str(PurePosixPath(n))) for n in produces) if p]
        self.command = command or " ".join(["dipfit", *sys.argv[1:]])
        self.staging: Path | None = None
        self._created: list[Path] = []
        self._lock: _Lock | None = None
        self._moving = False  # files are being moved in: the staging folder is the next run's to finish

    # -- entering: folder, lock, recovery, early refusals, staging
    def __enter__(self) -> Path:
        out = self.out
        if out.is_symlink() and not out.exists():
            raise OutputError(f"{out}: is a broken symbolic link; fix it or choose another --out")
        if out.exists() and not out.is_dir():
            raise OutputError(f"{out}: exists and is not a folder; choose another --out")
        missing = []
        for folder in (out, *out.parents):
            if folder.exists() or str(folder) in ("", "."):
                break
            missing.append(folder)
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            parent = next((p for p in out.parents if p.is_dir()), None) if missing else None
            if parent is not None and exc.errno in (errno.EROFS, errno.EACCES, errno.EPERM):
                raise OutputError(f"{parent}: cannot create the output folder {out} in it ({exc.strerror}); "
                                  f"choose another --out, or make {parent} writable") from None
            raise OutputError(f"{out}: cannot create the output folder ({exc.strerror}); "
                              "choose another --out") from None
        self._created = missing  # deepest first
        try:
            self._lock = _Lock(out, self.command)
            with _signals_held():  # a Ctrl-C between creating the lock file and holding it left it behind
                self._lock.acquire()
            self._recover()
            self._remove_stale_staging()
            self.manifest = read_manifest(out)
            self._refuse_early()
            self.staging = Path(tempfile.mkdtemp(prefix=f"{STAGING_PREFIX}{os.getpid()}-", dir=out))
        except OSError as exc:
            self._abandon()
            raise OutputError(f"{out}: cannot write into the output folder ({exc.strerror}); "
                              "choose another --out") from None
        except BaseException:
            self._abandon()
            raise
        return self.staging

    def __exit__(self, kind, value, traceback) -> bool:
        if kind is None:
            try:
                with _signals_held():
                    self._commit()
            except OSError as exc:
                moving = self._moving
                self._abandon()
                then = ("the next run into the folder completes the move" if moving
                        else "nothing was written")
                raise OutputError(f"{self.out}: the results could not be moved into the folder ({exc.strerror}"
                                  f"{', ' + str(exc.filename) if exc.filename else ''}); {then}") from None
            except BaseException:
                self._abandon()
                raise
            self._release()
            return False
        self._abandon()
        if isinstance(value, OSError) and value.errno in _WRITE_ERRORS and self._in_staging(value):
            raise OutputError(f"{self.out}: {value.strerror.lower()} while writing the results; "
                              f"{'free some space or ' if value.errno in (errno.ENOSPC, errno.EFBIG) else ''}"
                              "choose another --out; nothing was written") from None
        return False

    def _in_staging(self, exc: OSError) -> bool:
        if not exc.filename:
            return True  # a write through an open file (numpy, matplotlib): the only files open are ours
        try:
            return self.staging is not None and Path(exc.filename).resolve().is_relative_to(self.staging.resolve())
        except (OSError, ValueError):
            return False

    def _release(self) -> None:
        if self._lock is not None:
            self._lock.release()
            self._lock = None

    def _abandon(self) -> None:
        """Remove the staging folder (unless files were being moved in: the manifest then names it for
        the next run to finish), the folders this run created if they are empty, the lock."""
        if self.staging is not None and not self._moving:
            shutil.rmtree(self.staging, ignore_errors=True)
        self.staging = None
        self._release()
        for folder in self._created:
            with contextlib.suppress(OSError):
                folder.rmdir()

    # -- ownership
    def _owned(self, rel: str) -> str | None:
        """None if ``out/rel`` is absent or dipfit's to replace; else why it is the user's."""
        target = self.out / rel
        if not target.exists() and not target.is_symlink():
            return None
        entry = self.manifest["files"].get(rel)
        if entry is None:
            note = " (its manifest is unreadable)" if self.manifest.get("broken") else ""
            return f"exists and was not written by dipfit{note}"
        if target.is_symlink() or not target.is_file():
            return "is no longer the file dipfit wrote"
        if entry.get("sha256") is not None:
            try:
                if target.stat().st_size != entry.get("size") or file_sha256(target) != entry["sha256"]:
                    return "was changed since dipfit wrote it"
            except OSError as exc:
                return f"cannot be read ({exc.strerror})"
        return None

    def _input_at(self, rel: str) -> Path | None:
        target = self.out / rel
        for path in self.inputs:
            with contextlib.suppress(OSError):
                if target.exists() and path.exists() and os.path.samefile(path, target):
                    return path
        return None

    def _refuse_early(self) -> None:
        """Before anything runs: the outputs known in advance and the inputs in the way."""
        for rel in self.produces:
            path = self._input_at(rel)
            if path is not None:
                raise OutputError(f"{path}: this run writes {rel} into {self.out} and would overwrite its own "
                                  "input; choose another --out")
        for rel in self.manifest["files"]:
            path = self._input_at(rel)
            if path is not None:
                raise OutputError(f"{path}: written by the last dipfit run into {self.out}, which this run "
                                  "replaces; it would overwrite or remove its own input: copy the input "
                                  "elsewhere or choose another --out")
        for rel in self.produces:
            for parent in PurePosixPath(rel).parents:
                folder = self.out / parent
                if str(parent) != "." and folder.exists() and not folder.is_dir():
                    raise OutputError(f"{folder}: this run writes a folder there and a file is in the way; "
                                      "move it or choose another --out")
            why = self._owned(rel)
            if why is not None:
                raise OutputError(f"{self.out / rel}: {why}; this run would replace it: move it away or "
                                  "choose another --out")

    # -- recovery and stale staging
    def _remove_stale_staging(self) -> None:
        """Staging folders of killed runs: any in the folder, since this run holds the lock."""
        for entry in self.out.iterdir():
            if entry.name.startswith(STAGING_PREFIX) and entry.is_dir() and not entry.is_symlink():
                shutil.rmtree(entry, ignore_errors=True)

    def _recover(self) -> None:
        """Complete the move of a run killed while it moved its files in (see the module docstring)."""
        manifest = read_manifest(self.out)
        pending = manifest.get("pending")
        if manifest["complete"] or not isinstance(pending, dict):
            return
        name = pending.get("staging")
        staging = self.out / name if isinstance(name, str) and name.startswith(STAGING_PREFIX) else None
        files = {r: e for r, e in ((_safe_relative(k), v) for k, v in dict(pending.get("files", {})).items()) if r}
        if staging is None or not staging.is_dir():  # gone: the manifest keeps listing old and new files
            warnings.warn(f"{self.out}: the last run into this folder (`{pending.get('command')}`) did not finish "
                          "moving its results in and left a mix of two runs' files; this run replaces them",
                          DipfitWarning, stacklevel=4)
            return
        remove = [r for r in (_safe_relative(k) for k in pending.get("remove", []))
                  if r and self._unchanged(manifest, r)]
        folders = [f for f in (_safe_relative(k) for k in pending.get("folders", [])) if f]
        needed = {str(p) for rel in files for p in PurePosixPath(rel).parents if str(p) != "."}
        blocking = [self.out / rel for rel in files if (self.out / rel).is_dir() and not (self.out / rel).is_symlink()]
        try:
            _move_in(self.out, staging, files, remove, set(manifest["folders"]) - needed, blocking)
        except OSError:
            return  # best effort: the manifest still lists old and new files as dipfit's
        _write_json_atomic(self.out / MANIFEST_NAME, {**self._manifest_header(pending.get("command")),
                                                     "files": files, "folders": folders, "complete": True})
        self._remove_incomplete_note()
        warnings.warn(f"{self.out}: the last run into this folder (`{pending.get('command')}`) did not finish "
                      "moving its results in; this run completed that move first", DipfitWarning, stacklevel=4)

    def _write_incomplete_note(self) -> None:
        """``INCOMPLETE.txt``, visible for as long as the files are being moved in (a user's file of
        that name is left alone)."""
        note = self.out / INCOMPLETE_NAME
        if (note.exists() or note.is_symlink()) and not self._incomplete_note_is_ours():
            return
        write_atomic(note, f"{_INCOMPLETE_MARK}.\n\nThe run `{self.command}` was stopped while it moved its "
                     "results into this folder: some files here are from that run, some from the run before.\n"
                     "Run a dipfit command into this folder again (the same command, say): it completes the move "
                     "first and removes this file.\n")

    def _incomplete_note_is_ours(self) -> bool:
        note = self.out / INCOMPLETE_NAME
        try:
            return note.is_file() and not note.is_symlink() and note.read_text(
                encoding="utf-8", errors="replace").startswith(_INCOMPLETE_MARK)
        except OSError:
            return False

    def _remove_incomplete_note(self) -> None:
        if self._incomplete_note_is_ours():
            with contextlib.suppress(OSError):
                (self.out / INCOMPLETE_NAME).unlink()

    def _unchanged(self, manifest: dict, rel: str) -> bool:
        """Whether ``out/rel`` is still the file ``manifest`` records (a file edited since is kept)."""
        entry, target = manifest["files"].get(rel), self.out / rel
        if entry is None or not target.is_file() or target.is_symlink():
            return False
        try:
            return entry.get("sha256") is None or file_sha256(target) == entry["sha256"]
        except OSError:
            return False

    def _manifest_header(self, command: str | None = None) -> dict:
        return {"format": 1, "command": command or self.command,
                "written": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
                "note": "written by dipfit: the files its last run wrote into this folder; "
                        "the next run replaces exactly these"}

    # -- committing
    def _commit(self) -> None:
        out, staging, old = self.out, self.staging, self.manifest
        files = _walk(staging)
        problems, remove = [], []
        for rel in old["files"]:
            if rel in files or not ((out / rel).exists() or (out / rel).is_symlink()):
                continue
            why = self._owned(rel)
            if why is not None:
                problems.append(f"{out / rel}: {why}; this run no longer writes it and would remove it")
            else:
                remove.append(rel)
        going = set(remove)  # dipfit's old files, removed first: they may stand where a folder goes
        blocking = []  # dipfit's folders where this run writes a file, holding only files that are going
        for rel in files:
            for parent in PurePosixPath(rel).parents:
                folder = out / parent
                if (str(parent) != "." and (folder.is_symlink() or folder.exists()) and not folder.is_dir()
                        and parent.as_posix() not in going):
                    problems.append(f"{folder}: a file is in the way of the folder this run writes")
            target = out / rel
            if target.is_dir() and not target.is_symlink():
                inside = [q.relative_to(out).as_posix() for q in target.rglob("*") if not q.is_dir()]
                if rel in old["folders"] and all(q in going for q in inside):  # dipfit's, emptied
                    blocking.append(target)
                else:
                    problems.append(f"{target}: a folder is in the way of a file this run writes")
                continue
            why = self._owned(rel)
            if why is not None:
                problems.append(f"{target}: {why}; this run would replace it")
        inputs = [f"{path}: this run's {rel} would overwrite its own input" if rel in files else
                  f"{path}: this run would remove its own input (written by the last run as {rel})"
                  for rel, path in ((r, self._input_at(r)) for r in files + remove) if path is not None]
        problems = inputs + problems
        if problems:
            more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
            raise OutputError(f"{problems[0]}{more}: move it away or choose another --out; nothing was written")

        entries = {rel: {"size": (staging / rel).stat().st_size, "sha256": file_sha256(staging / rel)} for rel in files}
        needed = {str(p) for rel in files for p in PurePosixPath(rel).parents if str(p) != "."}
        created = sorted(f for f in needed if not (out / f).is_dir() or f in going)
        folders = sorted((set(old["folders"]) & needed) | set(created))
        union = {**old["files"], **{rel: {"size": None, "sha256": None} for rel in files}}
        _write_json_atomic(out / MANIFEST_NAME, {
            **self._manifest_header(), "files": union, "folders": sorted(set(old["folders"]) | set(folders)),
            "complete": False,
            "pending": {"staging": staging.name, "files": entries, "folders": folders, "remove": remove,
                        "command": self.command}})
        self._moving = True
        self._write_incomplete_note()
        _move_in(out, staging, files, remove, set(old["folders"]) - needed, blocking)
        _write_json_atomic(out / MANIFEST_NAME, {**self._manifest_header(), "files": entries,
                                                 "folders": [f for f in folders if (out / f).is_dir()],
                                                 "complete": True})
        self._remove_incomplete_note()
        self._moving = False
        shutil.rmtree(staging, ignore_errors=True)
        self.staging = None


def _move_in(out: Path, staging: Path, files, remove, unused_folders, blocking=()) -> None:
    """Remove dipfit's old files, then the folders it no longer needs or that stand where a file
    goes (each only if empty), then rename the new files into place."""
    for rel in remove:
        with contextlib.suppress(FileNotFoundError):
            (out / rel).unlink()
    empty = [out / f for f in unused_folders]
    for folder in blocking:
        empty += [q for q in folder.rglob("*") if q.is_dir()] + [folder]
    for folder in sorted(empty, key=lambda f: -len(f.parts)):
        with contextlib.suppress(OSError):
            folder.rmdir()  # only if empty: a user's file keeps its folder
    for rel in files:
        source = staging / rel
        if source.is_file() and not source.is_symlink():
            (out / rel).parent.mkdir(parents=True, exist_ok=True)
            _place(source, out / rel)


def output_folder(out: str | Path, *, inputs: Iterable[str | Path] = (), produces: Iterable[str] = (),
                  command: str | None = None) -> OutputFolder:
    """A staging folder for a run's files, moved into ``out`` only when the run succeeds.

    Use as ``with output_folder(out, inputs=[trial]) as staging: write(staging / "x.csv")``.
    On any exception (Ctrl-C included) the staging folder is removed and ``out`` is left as it
    was; on success the files replace the previous run's, per the manifest (module docstring).

    Parameters
    ----------
    out
        The output folder (``--out``); created if missing.
    inputs
        Files the run reads: refused if the run would overwrite or remove one of them.
    produces
        Relative paths the run is known to write, checked before the run starts (the full list
        is checked again when it ends); a user's file at one of them refuses the run at once.
    command
        The command line, recorded in the lock and the manifest (default: ``sys.argv``).

    Returns
    -------
    OutputFolder
        A context manager whose ``__enter__`` returns the staging folder.

    Raises
    ------
    OutputError
        At once if ``out`` is empty; on entering, if ``out`` is not a folder or cannot be
        created or written, another run holds its lock, or the run would replace a file that is
        not dipfit's or one of its ``inputs``; on leaving, if the files cannot be moved in, or
        the run failed for want of room or permission in the staging folder.
    """
    return OutputFolder(out, inputs=inputs, produces=produces, command=command)
