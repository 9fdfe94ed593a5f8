"""Compiled CasADi functions: the same values as CasADi's own evaluation, cached by content, and
no half-compiled file left behind by a killed or failed compile."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import casadi as ca
import numpy as np
import pytest

from ccmpc import codegen


def _function(scale: float) -> ca.Function:
    x = ca.SX.sym("x", 2)
    f = ca.vertcat(ca.sin(x[0]) * x[1] ** 2, scale * ca.exp(-x[0] * x[1]))
    return ca.Function("ccmpc_test_fun", [x], [f, ca.jacobian(f, x)])


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("CCMPC_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(codegen, "_loaded", {})
    monkeypatch.setattr(codegen, "_warned", False)
    if not codegen.enabled():
        pytest.skip("no C compiler")
    return tmp_path


def test_compiled_function_agrees_with_casadi_and_is_cached_by_content(cache):
    fun = _function(3.0)
    fast = codegen.compiled(fun)
    assert fast is not fun
    rng = np.random.default_rng(0)
    for x in rng.uniform(-2, 2, size=(5, 2)):
        for got, want in zip(fast(x), fun(x), strict=True):
            np.testing.assert_allclose(np.array(got), np.array(want), rtol=1e-13, atol=1e-14)
    libs = sorted(p.name for p in cache.iterdir())
    assert len(libs) == 1 and libs[0].startswith("ccmpc_test_fun-") and libs[0].endswith(".so")
    codegen.compiled(_function(3.0))  # same function: the same library, nothing compiled
    assert sorted(p.name for p in cache.iterdir()) == libs
    codegen.compiled(_function(4.0))  # another constant: another library
    assert len(list(cache.glob("*.so"))) == 2 and not list(cache.glob(".*"))


def test_half_compiled_files_of_dead_compilers_are_removed(cache):
    fun = _function(5.0)
    fast = codegen.compiled(fun)  # learn the library's name
    lib = next(cache.glob("*.so"))
    lib.unlink()
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True).stdout.strip()
    host = codegen._HOST
    stale = cache / f".{lib.name}.{host}.{dead}.part"
    live = cache / f".{lib.name}.{host}.{os.getppid()}.part"  # a live process compiling
    foreign = cache / f".{lib.name}.otherhost.{dead}.part"  # another node of a shared cache
    for part in (stale, live, foreign):
        part.write_bytes(b"half an .so")
    codegen._loaded.clear()
    again = codegen.compiled(fun)
    assert lib.exists() and not stale.exists() and live.exists() and foreign.exists()
    np.testing.assert_allclose(np.array(again([0.3, 0.7])[0]), np.array(fast([0.3, 0.7])[0]))


def test_a_failing_compiler_falls_back_to_casadi_with_one_warning_and_no_part_file(cache,
                                                                                 monkeypatch):
    monkeypatch.setenv("CC", "false")  # a "compiler" that always fails
    fun = _function(6.0)
    with pytest.warns(RuntimeWarning, match="compiling ccmpc_test_fun failed"):
        out = codegen.compiled(fun)
    assert out is fun and not list(cache.iterdir())


def test_ctrl_c_during_a_compile_leaves_no_part_file(tmp_path):
    """KeyboardInterrupt in the compiler's wait (Ctrl-C): the partial file is removed."""
    if not codegen.enabled():
        pytest.skip("no C compiler")
    code = textwrap.dedent("""
        import subprocess, casadi as ca
        from ccmpc import codegen
        def interrupted(*args, **kwargs):
            open(args[0][args[0].index("-o") + 1], "wb").write(b"half")
            raise KeyboardInterrupt
        subprocess.run = interrupted
        x = ca.SX.sym("x")
        try:
            codegen.compiled(ca.Function("ccmpc_test_int", [x], [ca.sin(x)]))
        except KeyboardInterrupt:
            print("interrupted")
    """)
    env = {**os.environ, "CCMPC_CACHE_DIR": str(tmp_path)}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert proc.stdout.strip() == "interrupted", proc.stderr
    assert not list(tmp_path.iterdir())
