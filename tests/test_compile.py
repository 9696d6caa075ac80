"""The cache of compiled CasADi code (dipfit._compile): keyed right, safe, self-repairing."""

import errno
import os
import shutil
import subprocess
import sys
import tempfile
import textwrap
import warnings
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from dipfit import _compile

needs_compiler = pytest.mark.skipif(shutil.which("gcc") is None and shutil.which("cc") is None,
                                    reason="no C compiler")


def small_step(scale: float) -> ca.Function:
    """x_next = x + scale * (r - x) (a first-order lag), y = 2 x: a function whose result we know."""
    x, r, p = ca.SX.sym("x", 2), ca.SX.sym("r", 2), ca.SX.sym("p", 1)
    x_next = x + scale * p * (r - x)
    return ca.Function(f"lag{int(scale * 1000)}", [x, r, p], [x_next, 2 * x])


def expected(scale, x0, stages, p):
    x, states, outputs = np.asarray(x0, float), [], []
    for r in stages:
        outputs.append(2 * x)
        x = x + scale * p[0] * (r - x)
        states.append(x)
    return np.array(states), np.array(outputs)


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("DIPFIT_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.delenv("DIPFIT_NO_COMPILE", raising=False)
    monkeypatch.delenv("CC", raising=False)
    monkeypatch.setattr(_compile, "_build_folders", {})
    monkeypatch.setattr(_compile, "_verified", {})
    return tmp_path / "cache"


@needs_compiler
def test_rollout_is_compiled_cached_and_right(cache):
    stages = np.random.default_rng(3).normal(size=(50, 2))
    run = _compile.rollout(small_step(0.1))
    states, outputs = run(np.array([1.0, -1.0]), stages, np.array([2.0]))
    want_states, want_outputs = expected(0.1, [1.0, -1.0], stages, [2.0])
    np.testing.assert_allclose(states, want_states, rtol=1e-13)
    np.testing.assert_allclose(outputs, want_outputs, rtol=1e-13)
    assert len(list(cache.glob("*.so"))) == 1


@needs_compiler
def test_no_working_folder_change_and_no_code_generation_on_a_hit(cache, monkeypatch):
    # Building must not chdir (unsafe with threads); a cache hit must not generate code at all.
    def refuse(*args):
        raise AssertionError("os.chdir called")

    monkeypatch.setattr(os, "chdir", refuse)
    _compile.compiled(small_step(0.2))
    built = sorted(cache.glob("*.so"))

    class NoGenerator:
        def __init__(self, *args, **kwargs):
            raise AssertionError("code generated on a cache hit")

    monkeypatch.setattr(_compile.ca, "CodeGenerator", NoGenerator)
    fun = _compile.compiled(small_step(0.2))
    assert sorted(cache.glob("*.so")) == built
    x_next, _ = fun([1.0, 1.0], [0.0, 2.0], 1.0)
    np.testing.assert_allclose(np.array(x_next).ravel(), [0.8, 1.2])


@needs_compiler
def test_the_key_includes_compiler_flags_casadi_and_machine(cache, monkeypatch):
    fun = small_step(0.3)
    compiler = _compile._compiler()
    base = _compile._library_name([fun], "f", "", ("-O2",), compiler)
    assert _compile._library_name([fun], "f", "", ("-O1",), compiler) != base
    assert _compile._library_name([small_step(0.31)], "f", "", ("-O2",), compiler) != base
    identity = _compile._compiler_identity(compiler)
    for what in (ca.__version__, os.uname().machine):
        assert what in identity
        monkeypatch.setitem(_compile._identities, tuple(compiler), identity.replace(what, "other"))
        assert _compile._library_name([fun], "f", "", ("-O2",), compiler) != base
        monkeypatch.setitem(_compile._identities, tuple(compiler), identity)


@needs_compiler
def test_a_corrupt_library_is_rebuilt(cache, tmp_path):
    # In fresh processes (a library once loaded stays loaded): build, truncate, run again.
    script = tmp_path / "run.py"
    script.write_text(textwrap.dedent("""
        import numpy as np, casadi as ca
        from dipfit import _compile
        x, r, p = ca.SX.sym("x", 2), ca.SX.sym("r", 2), ca.SX.sym("p", 1)
        step = ca.Function("lagc", [x, r, p], [x + 0.5 * p * (r - x), 2 * x])
        states, _ = _compile.rollout(step)(np.zeros(2), np.ones((3, 2)), np.array([1.0]))
        print(states[-1, 0])
    """))
    env = {**os.environ, "DIPFIT_CACHE_DIR": str(cache)}
    first = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, env=env, check=True)
    assert float(first.stdout) == pytest.approx(0.875)
    (library,) = cache.glob("*.so")
    library.write_bytes(library.read_bytes()[:100])  # a disk that filled up while writing
    again = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, env=env)
    assert again.returncode == 0, again.stderr
    assert float(again.stdout) == pytest.approx(0.875)
    assert library.stat().st_size > 1000 and "virtual machine" not in again.stderr


@needs_compiler
def test_a_compiler_wrapper_in_CC_is_accepted(cache, monkeypatch):
    compiler = shutil.which("gcc") or shutil.which("cc")
    monkeypatch.setenv("CC", f"env {compiler}")  # a wrapper in front of the compiler, like ccache
    assert _compile._compiler() == ["env", compiler]
    with_wrapper = _compile.compiled(small_step(0.4))
    assert len(list(cache.glob("*.so"))) == 1
    x_next, _ = with_wrapper([1.0, 1.0], [0.0, 0.0], 1.0)
    np.testing.assert_allclose(np.array(x_next).ravel(), [0.6, 0.6])


def test_clear_removes_only_dipfit_libraries(cache):
    cache.mkdir(parents=True)
    ours = [cache / "sample_step_0123456789abcdef0123.so", cache / "blocks_0123456789abcdef0123.77.tmp"]
    theirs = [cache / "notes.txt", cache / "mylib.so", cache / "sample_step_xyz.so"]
    for f in ours + theirs:
        f.write_bytes(b"x" * 10)
    assert _compile.cache_info() == {"folder": str(cache), "libraries": 1, "bytes": 20, "damaged": {},
                                     "problem": None}
    assert _compile.clear_cache() == 2
    assert sorted(cache.iterdir()) == sorted(theirs)
    from dipfit.cli import main

    assert main(["cache", "info"]) == 0


def test_without_a_compiler_everything_runs_in_the_virtual_machine(cache, monkeypatch):
    monkeypatch.setenv("DIPFIT_NO_COMPILE", "1")
    stages = np.ones((4, 2))
    states, _ = _compile.rollout(small_step(0.5))(np.zeros(2), stages, np.array([1.0]))
    np.testing.assert_allclose(states, expected(0.5, [0, 0], stages, [1.0])[0])
    assert not cache.exists()


def test_evaluate_gives_the_ordinary_calls_outputs_and_falls_back_where_it_must():
    # evaluate writes the outputs in place through CasADi's FunctionBuffer: the same numbers as
    # the ordinary call, with a mapped input given once (repeated as CasADi repeats it), a
    # single-output function, and the ordinary call for a sparse output or a scalar input.
    step = small_step(0.1)
    mapped = step.map(7)
    rng = np.random.default_rng(0)
    x, r, p = rng.normal(size=(2, 7)), rng.normal(size=(2, 7)), rng.normal(size=(1, 1))
    for ours, theirs in zip(_compile.evaluate(mapped, x, r, p), mapped(x, r, p), strict=True):
        assert ours.shape == theirs.shape and np.array_equal(ours, np.array(theirs))
    states = _compile.evaluate(step.mapaccum(7), x[:, 0], r, p)[0]  # a 1-D initial state
    np.testing.assert_array_equal(states, np.array(step.mapaccum(7)(x[:, 0], r, p)[0]))
    y = ca.MX.sym("y", 3)
    sparse = ca.Function("sparse", [y], [ca.diag(y)])  # one output
    assert not sparse.sparsity_out(0).is_dense()
    np.testing.assert_array_equal(_compile.evaluate(sparse, [1.0, 2.0, 3.0])[0], np.diag([1.0, 2.0, 3.0]))
    np.testing.assert_array_equal(_compile.evaluate(step, 1.0, r[:, 0], p)[0], np.array(step(1.0, r[:, 0], p)[0]))


SIMULATE = ["-m", "dipfit.cli", "simulate", "--protocol", "stepped", "--periods", "2", "--frequencies", "0.5"]


@needs_compiler
def test_a_library_cut_short_is_rebuilt_not_a_bus_error(cache, tmp_path):
    # An intact ELF header over a truncated file: the loader maps it and the first call used to
    # die of SIGBUS (exit 135), leaving the output folder's lock and staging folder behind.
    env = {**os.environ, "DIPFIT_CACHE_DIR": str(cache)}
    subprocess.run([sys.executable, *SIMULATE, "--out", str(tmp_path / "a")], env=env, check=True,
                   capture_output=True)
    library = next(cache.glob("sample_step_*.so"))
    size = library.stat().st_size
    os.truncate(library, size * 2 // 3)
    info = _compile.cache_info()
    assert list(info["damaged"]) == [library.name] and "cut short" in info["damaged"][library.name]
    again = subprocess.run([sys.executable, *SIMULATE, "--out", str(tmp_path / "b")], env=env,
                           capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr
    notes = [line for line in again.stderr.splitlines() if "building it again" in line]
    assert len(notes) == 1 and str(library) in notes[0], again.stderr
    assert library.stat().st_size == size and _compile.cache_info()["damaged"] == {}
    assert sorted(p.name for p in (tmp_path / "b").iterdir() if p.name.startswith(".")) == [
        ".dipfit-manifest.json"]


@needs_compiler
def test_a_changed_library_is_rebuilt_with_one_warning(cache):
    fun = small_step(0.3)
    _compile.compiled(fun)
    (library,) = cache.glob("*.so")
    data = bytearray(library.read_bytes())
    data[-10] ^= 0xFF  # same size, other bytes
    library.write_bytes(bytes(data))
    _compile._verified.clear()
    assert "checksum" in _compile.cache_info()["damaged"][library.name]
    with pytest.warns(_compile.DipfitWarning, match="building it again") as caught:
        x_next, _ = _compile.compiled(fun)([1.0, 1.0], [0.0, 0.0], 1.0)
    assert len(caught) == 1
    np.testing.assert_allclose(np.array(x_next).ravel(), [0.7, 0.7])
    assert _compile.cache_info()["damaged"] == {}


@needs_compiler
def test_a_cache_folder_that_is_a_file_is_named_and_a_temporary_cache_used(cache, tmp_path, monkeypatch, capsys):
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("x")
    monkeypatch.setenv("DIPFIT_CACHE_DIR", str(blocker))
    with pytest.warns(_compile.DipfitWarning) as caught:
        fun = _compile.compiled(small_step(0.2))
    (warning,) = caught
    text = str(warning.message)
    assert text.startswith(f"{blocker}: ") and "is a file" in text and "DIPFIT_CACHE_DIR" in text
    assert "temporary cache" in text and "no C compiler" not in text
    assert fun.class_name() != "SXFunction"  # compiled, from the temporary cache
    from dipfit.cli import main

    assert main(["cache", "info"]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and str(blocker) in err and "DIPFIT_CACHE_DIR" in err


@needs_compiler
def test_a_read_only_cache_is_one_line_and_its_libraries_still_used(cache, monkeypatch):
    built = _compile.compiled(small_step(0.6))
    assert built.class_name() != "SXFunction"
    (library,) = cache.glob("*.so")
    real = tempfile.mkstemp

    def read_only(*args, dir=None, **kwargs):
        if dir is not None and Path(dir) == cache:
            raise PermissionError(errno.EACCES, "Permission denied", str(cache))
        return real(*args, dir=dir, **kwargs)

    monkeypatch.setattr(tempfile, "mkstemp", read_only)
    monkeypatch.setattr(_compile, "_build_folders", {})
    monkeypatch.setattr(_compile, "_verified", {})
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        again = _compile.compiled(small_step(0.6))  # in the read-only cache: used, no warning
        assert not caught
        other = _compile.compiled(small_step(0.7))  # new: into a temporary cache, one warning
        _compile.compiled(small_step(0.8))
    (warning,) = caught
    text = str(warning.message)
    assert text.startswith(f"{cache}: ") and "permission denied" in text and "temporary cache" in text
    assert "no C compiler" not in text and "DIPFIT_CACHE_DIR" in text
    assert again.class_name() != "SXFunction" and other.class_name() != "SXFunction"
    assert list(cache.glob("*.so")) == [library]


def test_the_cache_follows_xdg_cache_home(monkeypatch, tmp_path):
    monkeypatch.delenv("DIPFIT_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    if sys.platform.startswith("linux"):
        assert _compile.cache_dir() == tmp_path / "xdg" / "dipfit"
    monkeypatch.setenv("DIPFIT_CACHE_DIR", str(tmp_path / "mine"))
    assert _compile.cache_dir() == tmp_path / "mine"
