"""A user's process from its equations, through real Snakemake.

config/processes/oscillator.py (rhs_drift and B_c only) named by ``plant.module`` in
config/oscillator_quick.yaml, in a scratch copy of the workflow: the whole pipeline and its
report run once; the rest are dry runs over that study (of the tables' target): edits of the
module rerun exactly the jobs that build the process (and what follows), bad ``plant.module``
values stop with one config-error line, and a process offered by an installed distribution's
entry point (group ``ccmpc.processes``) is found.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from study_copy import copy_workflow, dry_run_jobs, job_counts, run_snakemake

from ccmpc.study import provenance

ROOT = Path(__file__).resolve().parent.parent
CONFIG = "config/oscillator_quick.yaml"
MODULE = "config/processes/oscillator.py"
STUDY = "studies/oscillator_quick"
TARGET = "results/tables/process.html"
"""tabulate's output, the dry runs' target: stages 1-3 and the tables."""

PROCESS_JOBS = {"synthesise_metric": 2, "verify_metric": 2, "simulate_closed_loop": 2}
"""The jobs that build the process for TARGET: two metrics (tau 0.05, 0.25), main and the sweep
point (the main MPC's own)."""

pytestmark = pytest.mark.e2e


def _dry_run(work: Path, *args: str, env: dict | None = None) -> list[tuple[str, str, str]]:
    """``(rule, first output, reason)`` of each job ``snakemake -n`` lists for TARGET."""
    proc = run_snakemake(work, "-n", "--cores", "1", TARGET, "--configfile", CONFIG, *args,
                         env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return dry_run_jobs(proc.stdout)


PROCESS_OUTPUTS = ("results/metrics/", "results/verification/", "results/sims/")
"""Where the process jobs write (and nothing else depends on the module's bytes)."""


def _params_changed(work: Path) -> set[str]:
    """The files ``snakemake --list-changes params`` lists: their jobs' params changed."""
    proc = run_snakemake(work, "--list-changes", "params", "--configfile", CONFIG, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    prefix = f"{STUDY}/"
    return {line.strip().removeprefix(prefix) for line in proc.stdout.splitlines()
            if line.strip() and not line.startswith(("Building", "Assuming", "Using"))}


@pytest.fixture(scope="module")
def study(tmp_path_factory) -> Path:
    """The scratch checkout after ``snakemake --cores 2 --configfile CONFIG`` and its report."""
    work = copy_workflow(tmp_path_factory.mktemp("own") / "work")
    for extra in ((), ("--report", "reports/report.html")):
        proc = run_snakemake(work, "--cores", "2", "--configfile", CONFIG, *extra, timeout=900)
        assert proc.returncode == 0, proc.stderr[-4000:]
    return work


def test_the_oscillator_runs_from_its_equations(study):
    """Certified on the derived route (checked against the process), verified, run, its
    targets at rest completed to v = 0 and reached within 1 % (a zero target's scale is the
    region's width)."""
    cfg = yaml.safe_load((study / CONFIG).read_text())
    res = study / STUDY / "results"
    script = provenance.script_hash(ROOT / "workflow/scripts/synthesise_metric.py")
    for tau in ("0.05", "0.25"):
        doc = json.loads((res / f"metrics/tau{tau}_beta0.2.json").read_text())
        assert doc["certified"] and doc["status"] == "optimal"
        assert doc["model"]["route"].startswith("derived from rhs_drift")
        check = doc["route_check"]
        assert check["points"] > 0 and not check["declared_error"]
        for what, worst in check["worst"].items():  # the job stops beyond `allowed`
            assert worst["deviation"] <= worst["allowed"], what
        # the module's bytes are in the code hash (ccmpc.study.provenance.with_sources)
        assert doc["code"] == provenance.with_sources(script, [study / MODULE])
        ver = json.loads((res / f"verification/tau{tau}_beta0.2.json").read_text())
        assert ver["status"] == "completed" and ver["verdict"]["lmi_holds"]
        assert ver["lmi"]["fraction_pd"] == 1.0
    summary = json.loads((res / "sims/main/summary.json").read_text())
    assert summary["status"] == "completed" and summary["solved_fraction"] == 1.0
    traj = pd.read_parquet(res / "sims/main/trajectory.parquet")
    targets = cfg["scenario"]["targets"]
    for j, target in enumerate(targets):
        rows = traj[traj["target_index"] == j]
        assert (rows["t"] >= target["t"] - 1e-12).all()
        assert np.all(rows["ref_x1"] == target["x"][0])  # given: copied, not computed
        # completed from x' = v = 0: the root of a linear polynomial, exact up to rounding
        assert np.abs(rows["ref_x2"]).max() <= 1e-12
        assert target["x"][1] is None
    # within 1 % at the end of each target's interval, by hand: |x - x*| <= 0.01 |x*| for the
    # position, <= 0.01 (region width 3 m/s) for the zero velocity
    width = np.diff(np.asarray(cfg["region"]["x"], float), axis=1).ravel()
    ends = traj.groupby("target_index").tail(1)
    x, ref = ends[["x1", "x2"]].to_numpy(), ends[["ref_x1", "ref_x2"]].to_numpy()
    scale = np.where(ref == 0.0, width, np.abs(ref))
    by_hand = bool(np.all(np.abs(x - ref) <= 0.01 * scale))
    assert by_hand and summary["all_targets_within_1pct"] is True
    assert [i["within_1pct_at_end"] for i in summary["iae_per_target"]] == [True, True]
    # and the rest of the pipeline: the figures, the recording, the report
    for fig in ("simulation", "distance", "sweep_heatmaps"):
        assert (res / f"figures/{fig}.png").read_bytes()[:4] == b"\x89PNG", fig
    assert (res / "sims/main/trajectory.rrd").stat().st_size > 0
    report = (study / STUDY / "reports/report.html").read_text(errors="replace")
    assert "a lightly damped oscillator with a hardening spring" in report
    # every number of its captions is the study's: the check `make study` runs, in a process
    # of its own (it imports the scratch copy's module, as the jobs do)
    check = subprocess.run([sys.executable, "-m", "ccmpc.report.captions", "--configfile",
                            CONFIG], cwd=study, capture_output=True, text=True, timeout=120)
    assert check.returncode == 0 and "is the study's" in check.stdout, check.stderr


def _edited(path: Path, old: str, new: str) -> str:
    text = path.read_text()
    assert text.count(old) == 1, old
    path.write_text(text.replace(old, new))
    return text


def test_editing_the_module_reruns_exactly_the_jobs_that_use_it(study):
    """The module's bytes are hashed into synthesis, verification and simulation
    (``params.code``): an edit of ``rhs_drift`` reruns exactly those jobs for their params,
    and the table after them; so does a docstring-only edit (every byte counts, by design); an
    edit of another process's module reruns nothing."""
    assert _dry_run(study) == []
    before = _params_changed(study)  # listed already (no metadata of their own): not the edit's
    module = study / MODULE
    for old, new in [("self.k3 * pos**3", "1.5 * self.k3 * pos**3"),  # the model itself
                     ("hardening spring (a Duffing", "hardening spring (Duffing's")]:
        original = _edited(module, old, new)
        try:
            jobs = _dry_run(study)
            changed = _params_changed(study) - before
        finally:
            module.write_text(original)
        assert job_counts(jobs) == {**PROCESS_JOBS, "tabulate": 1}, old
        # Snakemake gives one reason per job (an updated input hides changed params): the
        # params are also asked for by themselves; each process job's changed by one or the other
        assert all(f.startswith(PROCESS_OUTPUTS) for f in changed), (
            old, sorted(f for f in changed if not f.startswith(PROCESS_OUTPUTS)))
        for rule, output, reason in jobs:
            if rule in PROCESS_JOBS:
                assert "Params have changed" in reason or output in changed, (rule, reason)
            else:
                assert "Params" not in reason and "updated by another job" in reason
    other = study / "config/processes/heated_body.py"
    original = other.read_text()
    other.write_text(original + "\n# an edit\n")
    try:
        assert _dry_run(study) == []  # and the restored module is the recorded one again
    finally:
        other.write_text(original)


def _error_line(work: Path, config: str, env: dict | None = None) -> str:
    """The one line ``snakemake -n`` prints for a bad config (no traceback)."""
    proc = run_snakemake(work, "-n", "--configfile", config, env=env, timeout=300)
    assert proc.returncode != 0
    assert "Traceback" not in proc.stderr + proc.stdout
    lines = [line for line in proc.stderr.splitlines() if line.startswith("config error")]
    assert len(lines) == 1, proc.stderr[-2000:]
    return lines[0]


def _variant(work: Path, name: str, **plant) -> str:
    """config/<name>.yaml: the quick study with ``plant`` keys replaced (None: removed)."""
    cfg = yaml.safe_load((work / CONFIG).read_text())
    cfg["workdir"] = f"studies/{name}"
    for key, value in plant.items():
        if value is None:
            cfg["plant"].pop(key)
        else:
            cfg["plant"][key] = value
    (work / "config" / f"{name}.yaml").write_text(yaml.safe_dump(cfg))
    return f"config/{name}.yaml"


@pytest.mark.parametrize("case", ["missing", "import_error", "no_process", "no_package"])
def test_a_bad_module_is_one_config_error_line(study, case):
    """A missing file, an import error, a module without a process of that name and an
    unimportable module name: one ``plant.module`` line, from ``snakemake -n``."""
    procs = (study / "config/processes").resolve()
    if case == "import_error":
        (procs / "broken.py").write_text("import no_such_package_ccmpc\n")
    if case == "no_process":
        shutil.copy(study / MODULE, procs / "renamed.py")
    module, model, expected = {
        "missing": ("processes/nowhere.py", "oscillator",
                    f"file not found: {procs / 'nowhere.py'}"),
        "import_error": ("processes/broken.py", "oscillator",
                         f"cannot import {procs / 'broken.py'} (ModuleNotFoundError: No module "
                         "named 'no_such_package_ccmpc')"),
        "no_process": ("processes/renamed.py", "pendulum",
                       f"{procs / 'renamed.py'} defines no Process named 'pendulum' (it "
                       "defines oscillator)"),
        "no_package": ("no_such_package_ccmpc.processes", "oscillator",
                       "cannot import no_such_package_ccmpc.processes (ModuleNotFoundError: "),
    }[case]
    line = _error_line(study, _variant(study, f"bad_{case}", module=module, model=model))
    assert line.startswith(f"config error: plant.module: {expected}"), line


def test_an_entry_point_provides_the_process(study, tmp_path):
    """Without ``plant.module``, the model is found through an installed distribution's entry
    point (a dist-info on the jobs' ``PYTHONPATH``); without that distribution it is unknown."""
    site = tmp_path / "site"
    (site / "ccmpc_oscillator-1.0.dist-info").mkdir(parents=True)
    (site / "ccmpc_oscillator-1.0.dist-info/METADATA").write_text(
        "Metadata-Version: 2.1\nName: ccmpc-oscillator\nVersion: 1.0\n")
    (site / "ccmpc_oscillator-1.0.dist-info/entry_points.txt").write_text(
        "[ccmpc.processes]\noscillator = ccmpc_oscillator:Oscillator\n")
    shutil.copy(study / MODULE, site / "ccmpc_oscillator.py")
    config = _variant(study, "from_entry_point", module=None)
    line = _error_line(study, config)
    assert line.startswith("config error: plant.model: unknown model 'oscillator'; known:"), line
    path = os.pathsep.join(p for p in (str(site), os.environ.get("PYTHONPATH")) if p)
    proc = run_snakemake(study, "-n", "--configfile", config,
                         env={**os.environ, "PYTHONPATH": path}, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    for rule, count in PROCESS_JOBS.items():
        assert len(re.findall(rf"^rule {rule}:", proc.stdout, flags=re.M)) == count, rule
