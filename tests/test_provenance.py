"""Results follow the code: the ccmpc modules of each stage script, their hash, and the reruns a
change of one module triggers (ccmpc.study.provenance, the rules' ``params.code``)."""

import json
import os
import re
import shutil
from pathlib import Path

import pytest
from study_copy import QUICK, copy_workflow, dry_run_jobs, run_snakemake

from ccmpc.study import provenance

ROOT = Path(__file__).resolve().parent.parent
SCRIPTS = ROOT / "workflow" / "scripts"


def _modules(script: str) -> set[str]:
    return set(provenance.modules_of(SCRIPTS / f"{script}.py"))


def test_synthesis_uses_neither_the_mpc_nor_the_tables():
    mods = _modules("synthesise_metric")
    assert {"ccmpc", "ccmpc.synthesis", "ccmpc.synthesis.dccm", "ccmpc.synthesis.sos",
            "ccmpc.processes", "ccmpc.processes.base", "ccmpc.io"} <= mods
    assert not {m for m in mods if m.startswith(("ccmpc.control", "ccmpc.report",
                                                  "ccmpc.simulation", "ccmpc.study"))}


def test_the_simulation_uses_the_mpc():
    mods = _modules("simulate_closed_loop")
    # ccmpc.control.mpc only through a lazy import inside simulation.case: followed too
    assert {"ccmpc.control.mpc", "ccmpc.control.kkt", "ccmpc.simulation.loop",
            "ccmpc.geodesic.implicit", "ccmpc.synthesis.metric"} <= mods


def test_the_simulation_does_not_use_the_tables():
    mods = _modules("simulate_closed_loop")
    assert "ccmpc.report.tables" not in mods and "ccmpc.report.figures" not in mods


def test_verification_uses_neither_the_mpc_nor_the_tables():
    """A change in the MPC or the table code does not rerun verification: its figure's canvas
    is a module of its own, and the verification checks the contraction controller only."""
    mods = provenance.modules_of(SCRIPTS / "verify_metric.py")
    assert "ccmpc.verify.feasibility" in mods and "ccmpc.report.canvas" in mods
    assert not {"ccmpc.control.mpc", "ccmpc.report.tables", "ccmpc.report.figures",
                "ccmpc.simulation"} & set(mods)


def test_every_stage_script_has_a_closure_and_a_hash():
    for script in sorted(SCRIPTS.glob("*.py")):
        mods = provenance.modules_of(script)
        assert mods and mods == sorted(mods) and "ccmpc" in mods, script.name
        assert all(provenance.module_file(m) is not None for m in mods)
        assert re.fullmatch(r"[0-9a-f]{64}", provenance.script_hash(script))


def _package(root: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return root / "ccmpc"


def test_closure_follows_every_kind_of_import(tmp_path):
    pkg = _package(tmp_path, {
        "ccmpc/__init__.py": "",
        "ccmpc/a/__init__.py": "from .x import f\n",
        "ccmpc/a/x.py": "from . import y\nfrom ..b import z\n\ndef f():\n    import ccmpc.c.lazy\n",
        "ccmpc/a/y.py": "import numpy\n",
        "ccmpc/b/__init__.py": "",
        "ccmpc/b/z.py": "",
        "ccmpc/c/__init__.py": "",
        "ccmpc/c/lazy.py": "from ccmpc.b import z\n",
        "ccmpc/unused.py": "",
        "script.py": "import os\nfrom ccmpc.a import f\n",
    })
    mods = provenance.modules_of(tmp_path / "script.py", root=pkg)
    assert mods == ["ccmpc", "ccmpc.a", "ccmpc.a.x", "ccmpc.a.y", "ccmpc.b", "ccmpc.b.z",
                    "ccmpc.c", "ccmpc.c.lazy"]
    before = provenance.code_hash(mods, root=pkg)
    assert provenance.code_hash(reversed(mods), root=pkg) == before
    (pkg / "unused.py").write_text("x = 1\n")
    assert provenance.code_hash(mods, root=pkg) == before
    (pkg / "c" / "lazy.py").write_text("from ccmpc.b import z  # edited\n")
    assert provenance.code_hash(mods, root=pkg) != before
    with pytest.raises(ValueError, match="no source file for module 'ccmpc.nope'"):
        provenance.code_hash(["ccmpc.nope"], root=pkg)


def _fresh_parse(monkeypatch) -> None:
    """This process's parse results forgotten, so that each block below parses or reads."""
    monkeypatch.setattr(provenance, "_PARSED", {})


def test_a_parse_cache_changes_no_closure_and_follows_edits(tmp_path, monkeypatch):
    """Every script's closure with a cold, a warm and a corrupt cache file equals the one
    parsed without; an edited file is parsed again (its new import followed); the file keeps
    only the entries in use."""
    cache = tmp_path / ".snakemake/ccmpc/imports.json"
    scripts = sorted(SCRIPTS.glob("*.py"))
    _fresh_parse(monkeypatch)
    plain = {s: provenance.modules_of(s) for s in scripts}
    for content in (None, "warm", "{not json", '{"imports": {"x": [1]}}', '[1, 2]'):
        if content not in (None, "warm"):
            cache.write_text(content)
        _fresh_parse(monkeypatch)
        with provenance.parse_cache(cache):
            assert {s: provenance.modules_of(s) for s in scripts} == plain, content
        entries = json.loads(cache.read_text())["imports"]
        assert len(entries) == len({m for mods in plain.values() for m in mods}) + len(scripts)
    # with every entry read from the file, nothing is parsed
    _fresh_parse(monkeypatch)
    monkeypatch.setattr(provenance.ast, "parse", lambda *a, **k: pytest.fail("parsed"))
    with provenance.parse_cache(cache):
        assert {s: provenance.modules_of(s) for s in scripts} == plain
    monkeypatch.undo()

    pkg = _package(tmp_path / "src", {
        "ccmpc/__init__.py": "", "ccmpc/a.py": "", "ccmpc/b.py": "",
        "script.py": "from ccmpc import a\n"})
    small = tmp_path / "small.json"
    with provenance.parse_cache(small):
        assert provenance.modules_of(tmp_path / "src/script.py", root=pkg) == ["ccmpc",
                                                                              "ccmpc.a"]
    (pkg / "a.py").write_text("from ccmpc import b\n")
    with provenance.parse_cache(small):
        assert provenance.modules_of(tmp_path / "src/script.py", root=pkg) == [
            "ccmpc", "ccmpc.a", "ccmpc.b"]
    assert len(json.loads(small.read_text())["imports"]) == 4  # script, ccmpc, a (new), b


# ------------------------------------------------------------------------- through Snakemake
def _scratch(work: Path, tmp_path: Path, study: Path | None = None) -> tuple[Path, dict]:
    """A scratch workflow (``study``'s copy, or a fresh one) importing a copy of ccmpc."""
    if study is None:
        copy_workflow(work)
    else:
        shutil.copytree(study, work, symlinks=True)
    src = tmp_path / "src"
    shutil.copytree(ROOT / "ccmpc", src / "ccmpc", ignore=shutil.ignore_patterns("__pycache__"))
    env = {**os.environ, "PYTHONPATH": str(src)}
    return src / "ccmpc", env


def _edit(pkg: Path, module: str) -> None:
    path = pkg.joinpath(*module.split(".")[1:]).with_suffix(".py")
    path.write_text(path.read_text() + "\n# an edit\n")


def _dry_run(work: Path, env: dict, *args: str) -> list[tuple[str, str, str]]:
    """``(rule, first output, reason)`` of each job a `snakemake -n` lists."""
    proc = run_snakemake(work, "-n", "--cores", "1", *args, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return dry_run_jobs(proc.stdout)


def _code_changed(jobs) -> dict[str, int]:
    """``{rule: jobs}`` of the jobs rerun because their params (their code) changed."""
    out: dict[str, int] = {}
    for rule, _, reason in jobs:
        if "Params have changed" in reason:
            out[rule] = out.get(rule, 0) + 1
    return out


def test_editing_a_module_reruns_exactly_the_metrics_that_use_it(tmp_path):
    """Stage 1 of config/quick.yaml for one metric, then one module edited at a time."""
    work = tmp_path / "work"
    pkg, env = _scratch(work, tmp_path)
    target = "results/metrics/tau1_beta0.3.json"
    proc = run_snakemake(work, target, "--cores", "1", *QUICK, env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    doc = json.loads((work / target).read_text())
    assert doc["code"] == provenance.script_hash(SCRIPTS / "synthesise_metric.py", root=pkg)
    assert _dry_run(work, env, target, *QUICK) == []
    for module in ("ccmpc.report.tables", "ccmpc.control.mpc", "ccmpc.study.provenance"):
        _edit(pkg, module)
        assert _dry_run(work, env, target, *QUICK) == [], module
    _edit(pkg, "ccmpc.synthesis.sos")
    jobs = _dry_run(work, env, target, *QUICK)
    assert [(rule, out) for rule, out, _ in jobs] == [("synthesise_metric", target)]
    assert _code_changed(jobs) == {"synthesise_metric": 1}


def _script_of(rule: str) -> str:
    return rule if rule in {"synthesise_metric", "verify_metric", "simulate_closed_loop",
                            "tabulate"} else "plot_figures"


@pytest.mark.e2e
def test_editing_a_module_reruns_the_jobs_whose_code_uses_it(quick_study, tmp_path):
    """Over the finished quick study, one module edited at a time (and restored): every job
    whose script imports it reruns, and only such jobs for changed params; the MPC reruns
    every simulation, not one synthesis; the SOS program's assembly every synthesis."""
    work = tmp_path / "work"
    pkg, env = _scratch(work, tmp_path, quick_study)
    assert _dry_run(work, env, *QUICK) == []
    summary = json.loads((work / "results/sims/main/summary.json").read_text())
    assert summary["code"] == provenance.script_hash(SCRIPTS / "simulate_closed_loop.py",
                                                     root=pkg)
    rules = {rule for rule, _, _ in _dry_run(work, env, "--forceall", *QUICK)} - {"all"}
    for module in ("ccmpc.control.mpc", "ccmpc.report.tables", "ccmpc.synthesis.dccm"):
        path = pkg.joinpath(*module.split(".")[1:]).with_suffix(".py")
        original = path.read_text()
        _edit(pkg, module)
        try:
            jobs = _dry_run(work, env, *QUICK)
        finally:
            path.write_text(original)  # the recorded code again: nothing to do after it
        listed = {rule for rule, _, _ in jobs} - {"all"}
        changed = _code_changed(jobs)  # the others rerun after their inputs (not for params)
        using = {rule for rule in rules
                 if module in provenance.modules_of(SCRIPTS / f"{_script_of(rule)}.py",
                                                    root=pkg)}
        assert using <= listed and set(changed) <= using and changed, module
        if module == "ccmpc.control.mpc":
            runs = len(list((work / "results/sims").glob("**/summary.json")))
            assert changed["simulate_closed_loop"] == runs
            assert "synthesise_metric" not in listed
        if module == "ccmpc.synthesis.dccm":
            metrics = len(list((work / "results/metrics").glob("*.json")))
            assert changed == {"synthesise_metric": metrics}
    assert _dry_run(work, env, *QUICK) == []
