"""Compile CasADi functions to C once and keep the shared libraries in a disk cache.

A simulation evaluates the closed loop hundreds of thousands of times. CasADi's virtual
machine does that about ten times slower than compiled C, and even a ``mapaccum`` over a
compiled step spends three quarters of its time in the virtual machine between the calls.
So ``rollout`` compiles the step together with a plain C loop over the samples and calls
that loop once through ``ctypes``; ``compiled`` compiles any function for use inside CasADi.

Libraries are named by a hash of what determines them: the functions (CasADi's serialised
form, so nothing is generated on a cache hit), the extra C source, the compiler (its path and
``--version``), the flags, CasADi's version and the machine (operating system and processor), so
a cache shared by the nodes of a cluster never hands one node another's library. A library that
fails to load (truncated by a full disk, say) is deleted and built again. ``CC`` may name a
compiler wrapper (``CC="ccache gcc"``). Without a C compiler (or with ``DIPFIT_NO_COMPILE=1``)
everything still runs in the virtual machine, after one warning. The cache lives in
``$DIPFIT_CACHE_DIR`` or ``~/.cache/dipfit``; ``dipfit cache info`` and ``dipfit cache clear``
show and empty it.
"""

from __future__ import annotations

import ctypes
import hashlib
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

from dipfit.io._atomic import commit

__all__ = ["cache_dir", "cache_info", "clear_cache", "compiled", "compiled_all", "evaluate", "mapped", "rollout"]

_warned = False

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


def cache_dir() -> Path:
    """The folder of the compiled libraries: ``$DIPFIT_CACHE_DIR`` or ``~/.cache/dipfit``."""
    return Path(os.environ.get("DIPFIT_CACHE_DIR") or Path.home() / ".cache" / "dipfit")


#: The files this module writes into the cache: ``<name>_<20 hex digits>.so`` and their partial
#: ``.<pid>.tmp`` builds. Nothing else in the folder is touched by ``clear_cache``.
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
    if not _warned and not os.environ.get("DIPFIT_NO_COMPILE"):
        warnings.warn("no C compiler found: simulations run in CasADi's virtual machine, several times "
                      "slower; install gcc to speed them up", stacklevel=3)
    _warned = True


def _with_cse(fun: ca.Function) -> ca.Function:
    inputs = fun.sx_in()
    return ca.Function(fun.name(), inputs, fun.call(inputs), fun.name_in(), fun.name_out(), {"cse": True})


def _library_path(funs: list[ca.Function], name: str, extra_source: str, flags: tuple,
                  compiler: list[str]) -> Path:
    digest = hashlib.sha256()
    for part in (*[f.serialize() for f in funs], extra_source, " ".join(flags), _compiler_identity(compiler)):
        digest.update(part.encode())
        digest.update(b"\0")
    return cache_dir() / f"{name}_{digest.hexdigest()[:20]}.so"


def _build(funs: list[ca.Function], name: str, extra_source: str, flags: tuple, compiler: list[str],
           library: Path) -> Path | None:
    """Generate the C source of ``funs`` in a private folder and compile it into ``library``."""
    generator = ca.CodeGenerator(f"{name}.c", {"with_header": False})
    for fun in funs:
        generator.add(_with_cse(fun))
    with tempfile.TemporaryDirectory() as tmp:
        source = Path(generator.generate(str(tmp) + os.sep))  # no chdir: safe with threads
        source.write_text(source.read_text() + extra_source.replace("NAME", funs[0].name()))
        library.parent.mkdir(parents=True, exist_ok=True)
        partial = library.with_suffix(f".{os.getpid()}.tmp")
        try:
            subprocess.run([*compiler, *flags, "-shared", "-fPIC", str(source), "-o", str(partial)],
                           check=True, capture_output=True, text=True)
            commit([(partial, library)])  # fsynced, then renamed into place
        except (OSError, subprocess.CalledProcessError) as exc:
            partial.unlink(missing_ok=True)
            detail = (getattr(exc, "stderr", "") or str(exc)).strip()[:200]
            warnings.warn(f"compiling {name} failed ({detail}); running it in CasADi's virtual machine",
                          stacklevel=4)
            return None
    return library


def _load(funs: list[ca.Function], name: str, extra_source: str, flags: tuple, opener: Callable[[Path], object]):
    """``opener(library)`` of the cached library of ``funs``, built if missing and rebuilt once if it
    does not load; None without a compiler or when compiling fails."""
    compiler = _compiler()
    if compiler is None:
        return None
    library = _library_path(funs, name, extra_source, flags, compiler)
    for attempt in (0, 1):
        if not library.exists() and _build(funs, name, extra_source, flags, compiler, library) is None:
            return None
        try:
            return opener(library)
        except (OSError, RuntimeError, AttributeError) as exc:
            if attempt:
                warnings.warn(f"the compiled {name} does not load ({str(exc).strip()[:200]}); running it in "
                              "CasADi's virtual machine", stacklevel=3)
                return None
            library.unlink(missing_ok=True)  # corrupt or foreign: build it again
    return None


def cache_info() -> dict:
    """The cache's folder, number of libraries and their size in bytes."""
    folder = cache_dir()
    files = [f for f in folder.iterdir() if _LIBRARY.match(f.name)] if folder.is_dir() else []
    return {"folder": str(folder), "libraries": sum(f.suffix == ".so" for f in files),
            "bytes": sum(f.stat().st_size for f in files)}


def clear_cache() -> int:
    """Delete the cache's libraries (only the files dipfit wrote there); returns how many."""
    folder = cache_dir()
    removed = 0
    if folder.is_dir():
        for f in folder.iterdir():
            if _LIBRARY.match(f.name) and f.is_file():
                f.unlink(missing_ok=True)
                removed += 1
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


def rollout(step: ca.Function) -> Callable[[np.ndarray, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """A function ``run(x0, stages, p) -> (states, outputs)`` applying ``step`` sample after sample.

    ``step(x, r_k, p) -> (x_next, y_k)`` with dense column inputs; ``stages`` has one row per
    sample (N, n_r); ``states`` (N, n_x) are the states after each sample and ``outputs`` (N, n_y)
    the step's second output at each sample. Compiled as one C loop where a compiler exists.
    """
    nx, ny = step.size1_out(0), step.size1_out(1)
    pointer = ctypes.POINTER(ctypes.c_double)

    def open_rollout(library: Path):
        native = ctypes.CDLL(str(library))
        native.dipfit_rollout.argtypes = [pointer, pointer, pointer, pointer, pointer, ctypes.c_longlong]
        native.dipfit_rollout.restype = ctypes.c_int
        return native

    native = _load([step], step.name(), _ROLLOUT_C, ("-O2",), open_rollout)
    if native is None:
        _no_compiler_warning()
        cache: dict[int, ca.Function] = {}

        def run_in_vm(x0, stages, p):
            n = stages.shape[0]
            if n not in cache:
                cache[n] = step.mapaccum(n)
            states, outputs = cache[n](x0, stages.T, p)
            return np.array(states).T, np.array(outputs).T

        return run_in_vm

    def run(x0, stages, p):
        x0 = np.ascontiguousarray(x0, dtype=float)
        stages = np.ascontiguousarray(stages, dtype=float)
        p = np.ascontiguousarray(p, dtype=float)
        n = stages.shape[0]
        states, outputs = np.empty((n, nx)), np.empty((n, ny))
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
