"""Compiled CasADi functions: the same values as CasADi's own evaluation, cached by content, and a
cache nobody else can plant. A planted, symlinked, truncated or mis-recorded library, and one in a
directory others may write, is refused or compiled again, never loaded; every fallback is
recorded in the run's summary and Table I, and is an error under ``CCMPC_CODEGEN=strict``."""

from __future__ import annotations

import hashlib
import json
import os
import stat
import subprocess
import sys
import textwrap
import time
import warnings
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from ccmpc import codegen


def _function(scale: float) -> ca.Function:
    x = ca.SX.sym("x", 2)
    f = ca.vertcat(ca.sin(x[0]) * x[1] ** 2, scale * ca.exp(-x[0] * x[1]))
    return ca.Function("ccmpc_test_fun", [x], [f, ca.jacobian(f, x)])


def _scale(k: float) -> ca.Function:
    """``x -> k x``: the 2x library and a planted 3x one share the function's name."""
    x = ca.SX.sym("x")
    return ca.Function("ccmpc_test_scale", [x], [k * x])


def _fresh_process(monkeypatch) -> None:
    """Forget what this process loaded, refused and recorded (as a new job would)."""
    for attr, value in (("_loaded", {}), ("_failed", {}), ("_fallbacks", {}),
                        ("_recorders", []), ("_warned", False)):
        monkeypatch.setattr(codegen, attr, value)


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """A cache of this test (two missing levels above it), nothing loaded in this process."""
    where = tmp_path / "home" / "cache" / "codegen"
    monkeypatch.setenv("CCMPC_CACHE_DIR", str(where))
    monkeypatch.delenv("CCMPC_CODEGEN", raising=False)
    _fresh_process(monkeypatch)
    if not codegen.enabled():
        pytest.skip("no C compiler (install cc or set CC)")
    return where


def _libraries(where: Path) -> list[Path]:
    return sorted(where.glob("*.so"))


def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _library_bytes(fun: ca.Function, where: Path, monkeypatch) -> bytes:
    """The library ``fun`` compiles to, in another cache ``where`` (left as it was)."""
    with monkeypatch.context() as m:
        m.setenv("CCMPC_CACHE_DIR", str(where))
        codegen.compiled(fun)
    (lib,) = _libraries(where)
    return lib.read_bytes()


def _value(fun: ca.Function) -> float:
    return float(fun(1.0))


def test_compiled_function_agrees_with_casadi_and_is_cached_by_content(cache):
    fun = _function(3.0)
    fast = codegen.compiled(fun)
    assert fast is not fun
    rng = np.random.default_rng(0)
    for x in rng.uniform(-2, 2, size=(5, 2)):
        for got, want in zip(fast(x), fun(x), strict=True):
            # the same expression graph in C and in CasADi's VM: a few ulps of |f| <= 4e3
            np.testing.assert_allclose(np.array(got), np.array(want), rtol=1e-13, atol=1e-14)
    (lib,) = _libraries(cache)
    assert lib.name.startswith("ccmpc_test_fun-")
    side = json.loads(Path(f"{lib}.json").read_text())
    assert side["sha256"] == _sha(lib.read_bytes()) and side["library"] == lib.name
    assert side["machine"] and side["platform"] == sys.platform and side["compiler"]
    for level in (cache, cache.parent, cache.parent.parent):  # every level it created: 0700
        assert stat.S_IMODE(level.stat().st_mode) == 0o700, level
    assert not stat.S_IMODE(lib.stat().st_mode) & 0o077
    codegen.compiled(_function(3.0))  # same function: the same library, nothing compiled
    assert _libraries(cache) == [lib]
    codegen.compiled(_function(4.0))  # another constant: another library
    assert len(_libraries(cache)) == 2 and not list(cache.glob(".*.part"))


def test_the_key_holds_the_platform_the_architecture_and_the_compiler(monkeypatch):
    code, cc = b"int f(void) { return 0; }", ("cc",)
    monkeypatch.setitem(codegen._versions, cc, "cc (Debian 12.2.0-14) 12.2.0")
    base, made = codegen._key(code, cc)
    assert made["compiler_version"] == "cc (Debian 12.2.0-14) 12.2.0"
    assert codegen._key(code, cc)[0] == base  # a function of its inputs only
    monkeypatch.setattr(codegen.platform, "machine", lambda: "riscv64")
    arch = codegen._key(code, cc)[0]
    monkeypatch.setattr(codegen.sys, "platform", "darwin")
    plat = codegen._key(code, cc)[0]
    monkeypatch.setitem(codegen._versions, cc, "cc (Debian 14.2.0-1) 14.2.0")
    version = codegen._key(code, cc)[0]
    monkeypatch.setitem(codegen._versions, ("clang",), "cc (Debian 14.2.0-1) 14.2.0")
    compiler = codegen._key(code, ("clang",))[0]
    assert len({base, arch, plat, version, compiler}) == 5


def test_the_compiler_version_is_asked_once_per_process(monkeypatch):
    calls = []
    real = subprocess.run

    def run(cmd, *args, **kwargs):
        calls.append(cmd)
        return real([sys.executable, "-c", "print('fakecc 1.0\\nsecond line')"], *args,
                     **kwargs)

    monkeypatch.setattr(codegen.subprocess, "run", run)
    monkeypatch.setattr(codegen, "_versions", {})
    assert codegen._compiler_version(("fakecc",)) == "fakecc 1.0"
    assert codegen._compiler_version(("fakecc",)) == "fakecc 1.0"
    assert calls == [["fakecc", "--version"]]


def test_another_users_file_is_not_trusted(tmp_path):
    mine = os.stat(tmp_path)
    assert codegen._untrusted(mine) is None
    fields = list(mine)
    fields[stat.ST_UID] = mine.st_uid + 1
    assert "not to this user" in codegen._untrusted(os.stat_result(fields))
    fields = list(mine)
    fields[stat.ST_MODE] = mine.st_mode | stat.S_IWGRP
    assert "group- or world-writable" in codegen._untrusted(os.stat_result(fields))


def _forge_sidecar(lib: Path, data: bytes) -> None:
    """The sidecar of ``lib`` rewritten to record ``data``'s hash (what a planter would do)."""
    side = Path(f"{lib}.json")
    doc = json.loads(side.read_text())
    side.write_text(json.dumps({**doc, "sha256": _sha(data)}))


def _tamper(case: str, lib: Path, planted: bytes, foreign: Path, other: bytes = b"") -> None:
    """Damage the cached 2x library ``lib`` the way ``case`` says (``planted``: a 3x library of
    the same name; ``other``: a library without this function)."""
    side = Path(f"{lib}.json")
    good = lib.read_bytes()
    if case == "planted 3x":
        lib.write_bytes(planted)
    elif case == "planted 3x, sidecar forged, world-writable":
        lib.write_bytes(planted)
        _forge_sidecar(lib, planted)
        lib.chmod(0o666)
    elif case == "symlink to a foreign 3x":
        _forge_sidecar(lib, planted)
        lib.unlink()
        lib.symlink_to(foreign)
    elif case == "planted 3x, sidecar a symlink to a forged one":
        lib.write_bytes(planted)
        forged = foreign.with_name("forged.json")
        forged.write_text(json.dumps({**json.loads(side.read_text()), "sha256": _sha(planted)}))
        side.unlink()
        side.symlink_to(forged)
    elif case == "truncated":
        lib.write_bytes(good[: len(good) // 2])
    elif case == "another function's library, sidecar rehashed":  # only the load can tell
        lib.write_bytes(other)
        _forge_sidecar(lib, other)
    elif case == "sidecar hash mismatch":
        side.write_text(json.dumps({**json.loads(side.read_text()), "sha256": "0" * 64}))
    elif case == "sidecar missing":
        side.unlink()
    elif case == "sidecar not JSON":
        side.write_bytes(b'{"sha256": ')
    else:
        raise AssertionError(case)


TAMPERED = ("planted 3x", "planted 3x, sidecar forged, world-writable", "symlink to a foreign 3x",
            "planted 3x, sidecar a symlink to a forged one", "truncated",
            "another function's library, sidecar rehashed", "sidecar hash mismatch",
            "sidecar missing", "sidecar not JSON")


@pytest.mark.parametrize("case", TAMPERED)
def test_a_tampered_library_is_refused_deleted_and_compiled_again(cache, tmp_path, monkeypatch,
                                                                   case):
    planted = _library_bytes(_scale(3.0), tmp_path / "elsewhere", monkeypatch)
    other = (_library_bytes(_function(1.0), tmp_path / "other", monkeypatch)
             if "another function" in case else b"")
    foreign = tmp_path / "foreign" / "libthree.so"
    foreign.parent.mkdir()
    foreign.write_bytes(planted)
    assert _value(ca.external("ccmpc_test_scale", str(foreign))) == 3.0  # the plant is real
    assert _value(codegen.compiled(_scale(2.0))) == 2.0
    (lib,) = _libraries(cache)
    _tamper(case, lib, planted, foreign, other)
    _fresh_process(monkeypatch)  # the next job
    fun = _scale(2.0)
    with pytest.warns(RuntimeWarning, match="refused"):
        out = codegen.compiled(fun)
    assert out is not fun and _value(out) == 2.0
    assert not lib.is_symlink() and not Path(f"{lib}.json").is_symlink()
    data = lib.read_bytes()
    assert data != planted and _sha(data) == json.loads(Path(f"{lib}.json").read_text())["sha256"]
    assert foreign.read_bytes() == planted  # a symlink's target is left alone
    assert codegen.fallbacks() == [] and not list(cache.glob(".*.part"))
    _fresh_process(monkeypatch)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the recompiled library is trusted as it is
        assert _value(codegen.compiled(_scale(2.0))) == 2.0


@pytest.mark.parametrize("mode", [0o770, 0o702])
def test_a_directory_others_may_write_is_refused_and_nothing_in_it_loaded(cache, tmp_path,
                                                                         monkeypatch, mode):
    planted = _library_bytes(_scale(3.0), tmp_path / "elsewhere", monkeypatch)
    codegen.compiled(_scale(2.0))
    (lib,) = _libraries(cache)
    lib.write_bytes(planted)
    _forge_sidecar(lib, planted)  # a consistent plant: only the directory's mode tells
    cache.chmod(mode)
    _fresh_process(monkeypatch)
    fun = _scale(2.0)
    with pytest.warns(RuntimeWarning, match="group- or world-writable"):
        out = codegen.compiled(fun)
    assert out is fun and _value(out) == 2.0
    (fallback,) = codegen.fallbacks()
    assert fallback["function"] == "ccmpc_test_scale" and str(cache) in fallback["reason"]
    assert lib.read_bytes() == planted  # an untrusted directory is not written either
    monkeypatch.setenv("CCMPC_CODEGEN", "strict")
    _fresh_process(monkeypatch)
    with pytest.raises(codegen.CodegenError) as err:
        codegen.compiled(fun)
    line = str(err.value)
    assert "\n" not in line and "ccmpc_test_scale" in line and "group- or world-writable" in line


FAKE_CC = """
import json, os, subprocess, sys
args = sys.argv[1:]
if args == ["--version"]:
    print("fakecc 1.0")
    sys.exit(0)
with open(os.environ["FAKE_CC_COUNT"], "a") as fh:
    fh.write("x")
if os.path.exists(os.environ["FAKE_CC_BROKEN"]):  # a compiler that writes a broken library
    with open(args[args.index("-o") + 1], "wb") as fh:
        fh.write(b"\\x7fELF" + bytes(64))
    sys.exit(0)
sys.exit(subprocess.run([*json.loads(os.environ["FAKE_CC_REAL"]), *args]).returncode)
"""


def test_a_refused_library_is_compiled_once_more_then_falls_back(cache, tmp_path,
                                                                            monkeypatch):
    script, count, broken = tmp_path / "fakecc.py", tmp_path / "count", tmp_path / "broken"
    script.write_text(FAKE_CC)
    monkeypatch.setenv("FAKE_CC_REAL", json.dumps(codegen._compiler()))
    monkeypatch.setenv("FAKE_CC_COUNT", str(count))
    monkeypatch.setenv("FAKE_CC_BROKEN", str(broken))
    monkeypatch.setenv("CC", f"{sys.executable} {script}")
    assert _value(codegen.compiled(_scale(2.0))) == 2.0 and count.read_text() == "x"
    (lib,) = _libraries(cache)
    _tamper("truncated", lib, b"", tmp_path)
    broken.write_text("")
    _fresh_process(monkeypatch)
    fun = _scale(2.0)
    with pytest.warns(RuntimeWarning) as caught:
        out = codegen.compiled(fun)
    assert out is fun and count.read_text() == "xx"  # compiled again once, then the SX function
    assert any("refused" in str(w.message) for w in caught)
    (fallback,) = codegen.fallbacks()
    assert "does not load in a trial process" in fallback["reason"]
    assert not _libraries(cache) and not list(cache.glob(".*.part"))  # nothing broken published
    assert codegen.compiled(fun) is fun and count.read_text() == "xx"  # not tried again


def test_half_written_files_are_removed_by_age_only(cache):
    fun = _function(5.0)
    fast = codegen.compiled(fun)  # learn the library's name
    (lib,) = _libraries(cache)
    lib.unlink()
    old = time.time() - codegen.TIMEOUT - 60
    stale = cache / f".{lib.name}.0123456789abcdef.part"  # a job killed while it wrote
    legacy = cache / f".{lib.name}.otherhost.12345.part"  # an old name, as old
    young = cache / f".{lib.name}.fedcba9876543210.part"  # maybe a live job's, any host
    for part in (stale, legacy, young):
        part.write_bytes(b"half an .so")
    for part in (stale, legacy):
        os.utime(part, (old, old))
    codegen._loaded.clear()
    again = codegen.compiled(fun)
    assert lib.exists() and not stale.exists() and not legacy.exists() and young.exists()
    np.testing.assert_array_equal(np.array(again([0.3, 0.7])[0]),
                                  np.array(fast([0.3, 0.7])[0]))  # the same C code


def test_a_failing_compiler_falls_back_with_one_warning_recorded_and_no_file(cache,
                                                                           monkeypatch):
    monkeypatch.setenv("CC", "false")  # a "compiler" that always fails
    fun = _function(6.0)
    with codegen.recording() as record:
        with pytest.warns(RuntimeWarning, match="compiling ccmpc_test_fun failed"):
            out = codegen.compiled(fun)
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # one warning per process
            same = _function(6.0)
            assert codegen.compiled(same) is same  # the recorded failure: not compiled again
    assert out is fun
    assert not [p for p in cache.iterdir() if not p.name.endswith(".lock")]
    summary = codegen.record_summary(record)
    assert summary["compiled"] is False
    assert [r["function"] for r in summary["compiled_reason"]] == ["ccmpc_test_fun"]
    monkeypatch.setenv("CCMPC_CODEGEN", "strict")
    _fresh_process(monkeypatch)
    with pytest.raises(codegen.CodegenError, match=r"ccmpc_test_fun not compiled: compiling "
                                                   r"ccmpc_test_fun failed \(exit status 1\)"):
        codegen.compiled(fun)


def test_disabled_compilation_is_recorded_and_a_bad_mode_named(cache, monkeypatch):
    monkeypatch.setenv("CCMPC_CODEGEN", "0")
    fun = _function(7.0)
    with codegen.recording() as record, warnings.catch_warnings():
        warnings.simplefilter("error")  # asked for: no warning
        assert codegen.compiled(fun) is fun
    assert codegen.record_summary(record) == {"compiled": False, "compiled_reason": [
        {"function": "ccmpc_test_fun", "reason": "compilation disabled (CCMPC_CODEGEN=0)"}]}
    assert codegen.fallbacks() == codegen.record_summary(record)["compiled_reason"]
    assert not cache.exists()
    monkeypatch.setenv("CCMPC_CODEGEN", "yes")
    with pytest.raises(ValueError, match="^CCMPC_CODEGEN: 'yes' is not one of 0, 1, strict$"):
        codegen.compiled(fun)
    monkeypatch.delenv("CCMPC_CODEGEN")
    with codegen.recording() as record:
        codegen.compiled(fun)
    assert codegen.record_summary(record) == {"compiled": True, "compiled_reason": []}
    assert codegen.record_summary([]) == {"compiled": False, "compiled_reason": []}


def test_a_cache_path_that_is_not_a_directory_falls_back_naming_it(cache, monkeypatch):
    cache.parent.mkdir(parents=True)
    cache.write_text("not a directory")
    monkeypatch.setenv("CCMPC_CODEGEN", "strict")
    with pytest.raises(codegen.CodegenError, match=f"cache directory {cache}: Not a directory"):
        codegen.compiled(_function(8.0))


def test_ctrl_c_during_a_compile_leaves_no_part_file(tmp_path):
    """KeyboardInterrupt in the compiler's wait (Ctrl-C): nothing but the lock is left."""
    if not codegen.enabled():
        pytest.skip("no C compiler (install cc or set CC)")
    code = textwrap.dedent("""
        import subprocess, casadi as ca
        from ccmpc import codegen
        real = subprocess.run
        def interrupted(cmd, *args, **kwargs):
            if cmd[-1] == "--version":
                return real(cmd, *args, **kwargs)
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
    assert [p.suffix for p in tmp_path.iterdir()] == [".lock"]


def test_the_run_summary_says_compiled_false_with_the_reason(paper_config, paper_metrics,
                                                              monkeypatch):
    """A three-step closed loop of the MPC with no C compiler (CC=/nonexistent, 2-3 s); under
    CCMPC_CODEGEN=strict the same run stops, and a stage script says so in one line."""
    from ccmpc import io
    from ccmpc.simulation.case import run_case

    monkeypatch.setenv("CC", "/nonexistent")
    _fresh_process(monkeypatch)
    cfg = {**paper_config, "scenario": {"x0": [1.0, 1.0], "t_end": 3.0,
                                        "targets": [{"t": 0.0, "x": [2.5, 2.5]}]}}
    spec = {"id": "main", "controller": "main", "segments": [{"tau": 1.0, "N": 3, "beta": 0.3}]}
    with pytest.warns(RuntimeWarning, match="not compiled: compiling .* failed"):
        _, summary = run_case(spec, cfg, [paper_metrics[(1.0, 0.3)]])
    assert summary["compiled"] is False and summary["steps"] == 3
    reasons = summary["compiled_reason"]
    assert all("/nonexistent" in r["reason"] for r in reasons), reasons
    assert {"ccmpc_kkt", "ccmpc_geodesic_run"} <= {r["function"] for r in reasons}
    json.dumps(summary["compiled_reason"])  # JSON as it is
    monkeypatch.setenv("CCMPC_CODEGEN", "strict")
    _fresh_process(monkeypatch)
    with pytest.raises(SystemExit) as stop, io.one_line_errors("simulate_closed_loop"):
        run_case(spec, cfg, [paper_metrics[(1.0, 0.3)]])
    line = str(stop.value.code)
    assert line.startswith("simulate_closed_loop: ccmpc.codegen: ") and "\n" not in line
    assert "not compiled: compiling" in line and "(CCMPC_CODEGEN=strict)" in line


def test_the_summary_knows_mpc_compile_false_and_a_controller_without_compiled_code():
    from ccmpc.simulation.case import compile_summary

    class Off:
        class mpc:  # noqa: N801 - the policy's attribute
            class settings:  # noqa: N801
                compile = False

    done = [{"function": "f", "compiled": True, "reason": None}]
    assert compile_summary(done, object()) == {"compiled": True, "compiled_reason": []}
    off = compile_summary(done, Off())
    assert off["compiled"] is False
    assert "mpc.compile is false" in off["compiled_reason"][0]["reason"]
    none = compile_summary([], object())
    assert none["compiled"] is False and "compiles no CasADi function" in str(none)


def test_table_one_shows_which_run_was_not_compiled_and_why(tmp_path):
    from report_browser import build_synthetic_tables

    from ccmpc.report import tables

    _, ctx, built, paths = build_synthetic_tables(tmp_path / "study")
    assert built["computation_time"]["compiled"].isna().all()  # summaries without a record
    summ = {s["run_id"]: s for s in (json.loads(Path(p).read_text())
                                     for p in paths["summaries"])}
    single = ctx["single_timescale_run"]
    summ["main"] = {**summ["main"], "compiled": True, "compiled_reason": []}
    summ[single] = {**summ[single], "compiled": False, "compiled_reason": [
        {"function": "ccmpc_kkt", "reason": "no C compiler found"},
        {"function": "ccmpc_kkt_g", "reason": "no C compiler found"}]}
    df = tables.computation_time_table(ctx, summ)
    assert df["compiled"].tolist() == [True, False]
    assert df["compiled_reason"].tolist() == ["", "ccmpc_kkt, ccmpc_kkt_g: no C compiler found"]
    csv, page = tmp_path / "computation_time.csv", tmp_path / "computation_time.html"
    tables.write_table(df, csv, name="computation_time", context=ctx, html_path=page)
    meta = tables.read_meta(csv)
    assert meta["columns"]["compiled"] and meta["columns"]["compiled_reason"]
    text = page.read_text()
    assert "Not compiled to C" in text and "MPC(1): ccmpc_kkt, ccmpc_kkt_g: no C compiler" in text
    assert ">compiled</th>" in text and ">no</td>" in text
    assert "ran compiled to C" in tables.compiled_html(df.iloc[:1])
