"""Compile CasADi functions to C once and keep the shared libraries in a disk cache.

A simulation evaluates the closed loop hundreds of thousands of times. CasADi's virtual
machine does that about ten times slower than compiled C, and even a ``mapaccum`` over a
compiled step spends three quarters of its time in the virtual machine between the calls.
So ``rollout`` compiles the step together with a plain C loop over the samples and calls
that loop once through ``ctypes``; ``compiled`` compiles any function for use inside CasADi.

Libraries are named by a hash of what determines them: the functions (CasADi's serialised
form, so nothing is generated on a cache hit), the extra C source, the compiler (its path and
``--version``), the flags, CasADi's version and the machine (operating system and processor), so
a cache shared by the nodes of a cluster never hands one node another's library. Each library's
size and SHA-256 go into the cache's index (``dipfit-index.json``) as it is written, and are
checked before it is loaded: a library cut short (by a full disk, a copy, a crash) would
otherwise be mapped by the loader and kill the process with a bus error at its first call. A
damaged library is built again, after one warning; one that does not load is too. ``CC`` may
name a compiler wrapper (``CC="ccache gcc"``). Without a C compiler (or with
``DIPFIT_NO_COMPILE=1``) everything still runs in the virtual machine, after one warning.

The cache lives in ``$DIPFIT_CACHE_DIR`` or the user cache folder (platformdirs:
``$XDG_CACHE_HOME/dipfit`` or ``~/.cache/dipfit`` on Linux); ``dipfit cache info`` and
``dipfit cache clear`` show and empty it. A cache folder that cannot be written (read-only, a
file in the way) is one warning naming it, and the run compiles into a temporary cache of its
own, removed when it ends; the libraries already in a read-only cache are still used.
"""

from __future__ import annotations

import atexit
import contextlib
import ctypes
import errno
import hashlib
import json
import os
import platform
import re
import shlex
import shutil
import subprocess
import tempfile
import warnings
from collections.abc import Callable
from functools import lru_cache
from pathlib import Path

import casadi as ca
import numpy as np

from dipfit.errors import DipfitWarning
from dipfit.io._atomic import commit, file_sha256, write_atomic

__all__ = ["cache_dir", "cache_info", "clear_cache", "compiled", "compiled_all", "evaluate", "mapped", "rollout"]

_warned = False

#: The cache's index: ``{"libraries": {file name: {"size": bytes, "sha256": hex}}}``.
INDEX_NAME = "dipfit-index.json"
#: The lock the writers of the index hold (``flock``) while they update it and rename a library in.
_INDEX_LOCK = ".dipfit-index.lock"

#: A C loop over the samples around a generated ``sample_step(x, stages_k, p) -> (x_next, y_k)``.
_ROLLOUT_C = r"""
int dipfit_rollout(const casadi_real* x0, const casadi_real* stages, const casadi_real* p,
                   casadi_real* states, casadi_real* outputs, long long n) {
  casadi_int sz_arg, sz_res, sz_iw, sz_w;
  NAME_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  const casadi_real* arg[sz_arg > 3 ? sz_arg : 3];
  casadi_real* res[sz_res > 2 ? sz_res : 2];
  casadi_int iw[sz_iw > 0 ? sz_iw : 1];
  casadi_real w[sz_w > 0 ? sz_w : 1];
  const casadi_int nx = NAME_sparsity_out(0)[0];
  const casadi_int nr = NAME_sparsity_in(1)[0];
  const casadi_int ny = NAME_sparsity_out(1)[0];
  const casadi_real* x = x0;
  for (long long k = 0; k < n; ++k) {
    arg[0] = x; arg[1] = stages + k * nr; arg[2] = p;
    res[0] = states + k * nx; res[1] = outputs + k * ny;
    if (NAME(arg, res, iw, w, 0)) return 1;
    x = states + k * nx;
  }
  return 0;
}
"""

#: The same loop for a step whose state carries more than the run keeps (a delayed step's
#: history buffer): the first KEEP rows of each state are written out, the whole state is
#: carried from sample to sample in two work arrays.
_ROLLOUT_KEEP_C = r"""
#include <string.h>
int dipfit_rollout(const casadi_real* x0, const casadi_real* stages, const casadi_real* p,
                   casadi_real* states, casadi_real* outputs, long long n) {
  casadi_int sz_arg, sz_res, sz_iw, sz_w;
  NAME_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  const casadi_real* arg[sz_arg > 3 ? sz_arg : 3];
  casadi_real* res[sz_res > 2 ? sz_res : 2];
  casadi_int iw[sz_iw > 0 ? sz_iw : 1];
  casadi_real w[sz_w > 0 ? sz_w : 1];
  const casadi_int nx = NAME_sparsity_out(0)[0];
  const casadi_int nr = NAME_sparsity_in(1)[0];
  const casadi_int ny = NAME_sparsity_out(1)[0];
  const casadi_int keep = KEEP;
  casadi_real a[nx], b[nx];
  casadi_real* x = a;
  casadi_real* next = b;
  memcpy(x, x0, nx * sizeof(casadi_real));
  for (long long k = 0; k < n; ++k) {
    arg[0] = x; arg[1] = stages + k * nr; arg[2] = p;
    res[0] = next; res[1] = outputs + k * ny;
    if (NAME(arg, res, iw, w, 0)) return 1;
    memcpy(states + k * keep, next, keep * sizeof(casadi_real));
    casadi_real* t = x; x = next; next = t;
  }
  return 0;
}
"""


def cache_dir() -> Path:
    """The folder of the compiled libraries: ``$DIPFIT_CACHE_DIR``, else the user cache folder of
    platformdirs (``$XDG_CACHE_HOME/dipfit`` or ``~/.cache/dipfit`` on Linux)."""
    if os.environ.get("DIPFIT_CACHE_DIR"):
        return Path(os.environ["DIPFIT_CACHE_DIR"]).expanduser()
    import platformdirs

    return Path(platformdirs.user_cache_dir("dipfit", appauthor=False))


#: The fix named by every warning about the cache folder.
_CHOOSE = "set DIPFIT_CACHE_DIR to a writable folder to keep the compiled code between runs"


def _folder_problem(folder: Path) -> str | None:
    """Why ``folder`` cannot take new libraries (created if missing), or None if it can."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        return "is a file, not a folder"
    except OSError as exc:
        if exc.errno == errno.ENOTDIR:
            return "lies inside a file, not a folder"
        where = f" ({exc.filename})" if exc.filename and Path(exc.filename) != folder else ""
        return f"cannot be created: {(exc.strerror or str(exc)).lower()}{where}"
    try:
        fd, probe = tempfile.mkstemp(prefix=".dipfit-probe-", dir=folder)
    except OSError as exc:
        return f"cannot be written: {(exc.strerror or str(exc)).lower()}"
    os.close(fd)
    os.unlink(probe)
    return None


#: The folder new libraries go into, per cache folder: itself, or this run's temporary cache.
_build_folders: dict[Path, Path] = {}


def _build_folder() -> Path:
    """The folder to write a new library into: the cache, or (after one warning naming the
    cache and why) a temporary cache of this process's own, removed when it exits."""
    folder = cache_dir()
    if folder not in _build_folders:
        problem = _folder_problem(folder)
        if problem is None:
            _build_folders[folder] = folder
        else:
            temporary = Path(tempfile.mkdtemp(prefix="dipfit-cache-"))
            atexit.register(shutil.rmtree, temporary, True)
            warnings.warn(f"{folder}: the compiled-code cache folder {problem}; this run compiles into a "
                          f"temporary cache ({temporary}, removed at the end); {_CHOOSE}", DipfitWarning,
                          stacklevel=4)
            _build_folders[folder] = temporary
    return _build_folders[folder]


def _read_index(folder: Path) -> dict[str, dict]:
    """The index's entries (file name -> size and checksum); empty if there is none or it is unreadable."""
    try:
        entries = json.loads((folder / INDEX_NAME).read_text(encoding="utf-8"))["libraries"]
    except (OSError, ValueError, KeyError, TypeError, UnicodeDecodeError):
        return {}
    return entries if isinstance(entries, dict) else {}


@contextlib.contextmanager
def _index_locked(folder: Path):
    """Hold the index's lock (exclusive ``flock``; nothing where ``fcntl`` is missing)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        yield
        return
    fd = os.open(folder / _INDEX_LOCK, os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0), 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)


def _damage(library: Path, entry) -> str | None:
    """What is wrong with ``library`` against its index ``entry``, or None if it is whole."""
    if not isinstance(entry, dict):
        return "is not recorded in the cache's index"
    try:
        size = library.stat().st_size
        if size != entry.get("size"):
            return f"has {size} bytes where the cache's index recorded {entry.get('size')} (cut short?)"
        if file_sha256(library) != entry.get("sha256"):
            return "does not match the checksum recorded in the cache's index"
    except OSError as exc:
        return f"cannot be read ({exc.strerror})"
    return None


#: Libraries found whole in this process (path -> (size, mtime)): not hashed again.
_verified: dict[Path, tuple[int, int]] = {}


def _whole(library: Path) -> bool:
    """Whether ``library`` exists and matches its index entry; a damaged one (not one merely
    missing from the index, as those of older versions are) is named in one warning, and
    removed where the cache can be written."""
    try:
        stat = library.stat()
    except OSError:
        return False
    if _verified.get(library) == (stat.st_size, stat.st_mtime_ns):
        return True
    entry = _read_index(library.parent).get(library.name)
    damage = _damage(library, entry)
    if damage is None:
        _verified[library] = (stat.st_size, stat.st_mtime_ns)
        return True
    if entry is not None:
        warnings.warn(f"{library}: the compiled library {damage}; building it again", DipfitWarning, stacklevel=4)
    with contextlib.suppress(OSError):
        library.unlink()  # a read-only cache keeps it: the new one goes into the temporary cache
    return False


#: The files this module writes into the cache: ``<name>_<20 hex digits>.so`` and their partial
#: ``.<pid>.tmp`` builds (and the index). Nothing else in the folder is touched by ``clear_cache``.
_LIBRARY = re.compile(r"^[A-Za-z0-9_]+_[0-9a-f]{20}(\.so|\.\d+\.tmp)$")


def _compiler() -> list[str] | None:
    """The compiler command (a wrapper such as ``ccache gcc`` split into its words), or None."""
    if os.environ.get("DIPFIT_NO_COMPILE"):
        return None
    for name in (os.environ.get("CC"), "cc", "gcc", "clang"):
        words = shlex.split(name) if name else []
        if words and shutil.which(words[0]):
            return words
    return None


_identities: dict[tuple, str] = {}


def _compiler_identity(compiler: list[str]) -> str:
    """What the library depends on besides its source: compiler, its version, CasADi, machine."""
    key = tuple(compiler)
    if key not in _identities:
        try:
            version = subprocess.run([*compiler, "--version"], capture_output=True, text=True, timeout=30).stdout
        except (OSError, subprocess.SubprocessError):
            version = ""
        path = shutil.which(compiler[0]) or compiler[0]
        _identities[key] = "\n".join([path, *compiler[1:], version.strip().splitlines()[0] if version.strip() else "",
                                      ca.__version__, platform.system(), platform.machine()])
    return _identities[key]


def _no_compiler_warning() -> None:
    global _warned
    if not _warned and _compiler() is None and not os.environ.get("DIPFIT_NO_COMPILE"):
        warnings.warn("no C compiler found: simulations run in CasADi's virtual machine, several times "
                      "slower; install gcc to speed them up", stacklevel=3)
    _warned = True


def _with_cse(fun: ca.Function) -> ca.Function:
    inputs = fun.sx_in()
    return ca.Function(fun.name(), inputs, fun.call(inputs), fun.name_in(), fun.name_out(), {"cse": True})


def _library_name(funs: list[ca.Function], name: str, extra_source: str, flags: tuple,
                  compiler: list[str]) -> str:
    digest = hashlib.sha256()
    for part in (*[f.serialize() for f in funs], extra_source, " ".join(flags), _compiler_identity(compiler)):
        digest.update(part.encode())
        digest.update(b"\0")
    return f"{name}_{digest.hexdigest()[:20]}.so"


def _build(funs: list[ca.Function], name: str, extra_source: str, flags: tuple, compiler: list[str],
           library: Path) -> Path | None:
    """Generate the C source of ``funs`` in a private folder and compile it into ``library``,
    recording its size and checksum in the index of its folder as it is renamed into place."""
    generator = ca.CodeGenerator(f"{name}.c", {"with_header": False})
    for fun in funs:
        generator.add(_with_cse(fun))
    with tempfile.TemporaryDirectory() as tmp:
        source = Path(generator.generate(str(tmp) + os.sep))  # no chdir: safe with threads
        source.write_text(source.read_text() + extra_source.replace("NAME", funs[0].name()))
        partial = library.with_suffix(f".{os.getpid()}.tmp")
        try:
            subprocess.run([*compiler, *flags, "-shared", "-fPIC", str(source), "-o", str(partial)],
                           check=True, capture_output=True, text=True)
            entry = {"size": partial.stat().st_size, "sha256": file_sha256(partial)}
            with _index_locked(library.parent):  # the index and the library change together
                index = _read_index(library.parent)
                index[library.name] = entry
                write_atomic(library.parent / INDEX_NAME, json.dumps({"libraries": index}, indent=1, sort_keys=True))
                commit([(partial, library)])  # fsynced, then renamed into place
        except (OSError, subprocess.CalledProcessError) as exc:
            partial.unlink(missing_ok=True)
            detail = (getattr(exc, "stderr", "") or str(exc)).strip()[:200]
            warnings.warn(f"compiling {name} failed ({detail}); running it in CasADi's virtual machine",
                          DipfitWarning, stacklevel=4)
            return None
    return library


def _load(funs: list[ca.Function], name: str, extra_source: str, flags: tuple, opener: Callable[[Path], object]):
    """``opener(library)`` of the cached library of ``funs``, checked against the index and built
    if missing or damaged, rebuilt once if it does not load; None without a compiler or when
    compiling fails."""
    compiler = _compiler()
    if compiler is None:
        return None
    file = _library_name(funs, name, extra_source, flags, compiler)
    for attempt in (0, 1):
        library = next((folder / file for folder in dict.fromkeys([cache_dir(), _build_folders.get(cache_dir())])
                        if folder is not None and _whole(folder / file)), None)
        if library is None:
            library = _build(funs, name, extra_source, flags, compiler, _build_folder() / file)
            if library is None:
                return None
        try:
            return opener(library)
        except (OSError, RuntimeError, AttributeError) as exc:
            if attempt:
                warnings.warn(f"the compiled {name} does not load ({str(exc).strip()[:200]}); running it in "
                              "CasADi's virtual machine", DipfitWarning, stacklevel=3)
                return None
            _verified.pop(library, None)
            library.unlink(missing_ok=True)  # foreign (another machine's, say): build it again
    return None


def cache_info() -> dict:
    """The cache's folder, number of libraries, their size in bytes, and the damaged ones.

    ``"damaged"`` maps each library that does not match its index entry (cut short, changed) to
    what is wrong; each is built again when next used. ``"problem"`` says why the folder cannot
    be used (a file in the way), or is None.
    """
    folder = cache_dir()
    problem = "is a file, not a folder" if folder.exists() and not folder.is_dir() else None
    files = [f for f in folder.iterdir() if _LIBRARY.match(f.name)] if folder.is_dir() else []
    index = _read_index(folder) if files else {}
    damaged = {}
    for f in files:
        if f.suffix == ".so" and f.name in index:
            damage = _damage(f, index[f.name])
            if damage is not None:
                damaged[f.name] = damage
    return {"folder": str(folder), "libraries": sum(f.suffix == ".so" for f in files),
            "bytes": sum(f.stat().st_size for f in files), "damaged": damaged, "problem": problem}


def clear_cache() -> int:
    """Delete the cache's libraries and index (only the files dipfit wrote there); returns how
    many libraries."""
    folder = cache_dir()
    removed = 0
    if folder.is_dir():
        for f in folder.iterdir():
            if _LIBRARY.match(f.name) and f.is_file():
                f.unlink(missing_ok=True)
                removed += 1
        (folder / INDEX_NAME).unlink(missing_ok=True)
    _verified.clear()
    return removed


def compiled_all(funs: list[ca.Function], name: str, *, flags: tuple = ("-O2",)) -> list[ca.Function]:
    """Several functions compiled into one library (cached), or themselves without a compiler.

    ``flags``: compiler options; ``-O1`` compiles large derivative blocks several times faster
    than ``-O2`` for about the same speed.
    """
    loaded = _load(funs, name, "", flags, lambda library: [ca.external(f.name(), str(library)) for f in funs])
    if loaded is None:
        _no_compiler_warning()
        return [_with_cse(f) for f in funs]
    return loaded


def compiled(fun: ca.Function) -> ca.Function:
    """``fun`` as compiled C (cached on disk), or ``fun`` itself where no compiler is available."""
    return compiled_all([fun], fun.name())[0]


def rollout(step: ca.Function, *, keep: int | None = None
            ) -> Callable[[np.ndarray, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """A function ``run(x0, stages, p) -> (states, outputs)`` applying ``step`` sample after sample.

    ``step(x, r_k, p) -> (x_next, y_k)`` with dense column inputs; ``stages`` has one row per
    sample (N, n_r); ``states`` (N, n_x) are the states after each sample and ``outputs`` (N, n_y)
    the step's second output at each sample. Compiled as one C loop where a compiler exists.
    ``keep``: only the first ``keep`` rows of each state are returned (N, keep), the whole state
    still carried from sample to sample (a delayed step's history buffer); None keeps all.
    """
    nx, ny = step.size1_out(0), step.size1_out(1)
    source = _ROLLOUT_C
    if keep is not None:
        if not 0 < keep <= nx:
            raise ValueError(f"keep = {keep}: must lie in 1..{nx}")
        source = _ROLLOUT_KEEP_C.replace("KEEP", str(int(keep)))
    kept = nx if keep is None else int(keep)
    pointer = ctypes.POINTER(ctypes.c_double)

    def open_rollout(library: Path):
        native = ctypes.CDLL(str(library))
        native.dipfit_rollout.argtypes = [pointer, pointer, pointer, pointer, pointer, ctypes.c_longlong]
        native.dipfit_rollout.restype = ctypes.c_int
        return native

    native = _load([step], step.name(), source, ("-O2",), open_rollout)
    if native is None:
        _no_compiler_warning()
        cache: dict[int, ca.Function] = {}

        def run_in_vm(x0, stages, p):
            n = stages.shape[0]
            if n not in cache:
                cache[n] = step.mapaccum(n)
            states, outputs = cache[n](x0, stages.T, p)
            return np.array(states).T[:, :kept], np.array(outputs).T

        return run_in_vm

    def run(x0, stages, p):
        x0 = np.ascontiguousarray(x0, dtype=float)
        stages = np.ascontiguousarray(stages, dtype=float)
        p = np.ascontiguousarray(p, dtype=float)
        n = stages.shape[0]
        states, outputs = np.empty((n, kept)), np.empty((n, ny))
        status = native.dipfit_rollout(*(a.ctypes.data_as(pointer) for a in (x0, stages, p, states, outputs)), n)
        if status:
            raise RuntimeError(f"the compiled {step.name()} failed at some sample (status {status})")
        return states, outputs

    return run


def evaluate(fun: ca.Function, *args) -> tuple[np.ndarray, ...]:
    """``fun``'s outputs for NumPy inputs, each a dense array of the output's shape.

    The call goes through CasADi's ``FunctionBuffer``: the inputs are read and the outputs
    written in place, with no DM on either side. Converting a DM to NumPy goes element by element
    through Python: a 4 x 3,200 output takes 1.9 ms by ``np.array(fun(x))`` against 0.01 ms here
    (measured), the difference that dominated the profile check's runs. A function with a sparse
    input or output, an input of another size, or a CasADi without the buffer (older than 3.7)
    is called the ordinary way.
    """
    global _buffer_works
    flat = _buffer_inputs(fun, args) if _buffer_works else None
    if flat is not None:
        outs = [np.empty(fun.nnz_out(i)) for i in range(fun.n_out())]
        try:
            buffer, trigger = fun.buffer()
            for i, f in enumerate(flat):
                buffer.set_arg(i, memoryview(f))
            for i, out in enumerate(outs):
                buffer.set_res(i, memoryview(out))
        except (AttributeError, TypeError, NotImplementedError):
            _buffer_works = False  # this CasADi binds buffers otherwise (or not at all)
        else:
            trigger()
            if buffer.ret():
                raise RuntimeError(f"the evaluation of {fun.name()} failed (status {buffer.ret()})")
            return tuple(out.reshape(fun.size1_out(i), fun.size2_out(i), order="F") for i, out in enumerate(outs))
    result = fun(*args)
    return tuple(np.array(out) for out in (result if isinstance(result, (tuple, list)) else (result,)))


def _buffer_inputs(fun: ca.Function, args: tuple) -> list[np.ndarray] | None:
    """Each input's values as the buffer reads them, or None where the ordinary call must do:
    a sparse input or output, another number of inputs, an input of another shape."""
    if len(args) != fun.n_in() or not all(fun.sparsity_in(i).is_dense() for i in range(fun.n_in())) \
            or not all(fun.sparsity_out(i).is_dense() for i in range(fun.n_out())):
        return None
    flat = [_column_major(np.asarray(a, dtype=float), fun.size1_in(i), fun.size2_in(i)) for i, a in enumerate(args)]
    return None if any(f is None for f in flat) else flat


def _column_major(a: np.ndarray, rows: int, cols: int) -> np.ndarray | None:
    """``a``'s values in the column-major order of a dense (rows, cols) input, repeated side by
    side where it has a divisor of ``cols`` columns (as CasADi repeats a mapped input), or None."""
    if a.ndim < 2:
        a = a.reshape(-1, 1) if a.size == rows else a.reshape(1, -1)
    if a.ndim != 2 or a.shape[0] != rows or a.shape[1] == 0 or cols % a.shape[1]:
        return None
    if a.shape[1] != cols:
        a = np.tile(a, (1, cols // a.shape[1]))
    return np.ascontiguousarray(a.ravel(order="F"))


_buffer_works = True


@lru_cache(maxsize=64)
def mapped(fun: ca.Function, n: int, parallelization: str = "serial", threads: int = 1) -> ca.Function:
    """``fun.map(n, parallelization, threads)``, kept: building a map takes about 10 ms, and a fit
    maps the same block over the same step's intervals several times (its fit, the whole trial's
    assessment, the profile check)."""
    return fun.map(n, parallelization, threads) if parallelization == "thread" else fun.map(n, parallelization)
