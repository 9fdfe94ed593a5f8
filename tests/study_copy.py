"""Scratch copies of the workflow and the comparison of their tables, for the end-to-end tests
(tests/conftest.py's session run of config/quick.yaml is the reference of the others)."""

from __future__ import annotations

import collections
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pandas as pd
import snakemake_server

ROOT = Path(__file__).resolve().parent.parent
SNAKEMAKE = str(Path(sys.executable).parent / "snakemake")
QUICK = ["--configfile", "config/quick.yaml"]

# The columns of results/tables/*.csv that are wall-clock solve times or ratios of them (see
# each table's .meta.json): they differ from run to run; every other column must not.
TIMING_COLUMNS = frozenset({"mean_s", "median_s", "p95_s", "max_s", "median_s_vs_main",
                            "mean_ratio"})


def copy_workflow(work: Path) -> Path:
    """The workflow as a user's checkout has it (Snakefile, workflow/, config/, profiles/)."""
    work.mkdir(parents=True, exist_ok=True)
    shutil.copy(ROOT / "Snakefile", work / "Snakefile")
    for folder in ("workflow", "config", "profiles"):
        shutil.copytree(ROOT / folder, work / folder,
                        ignore=shutil.ignore_patterns("__pycache__"))
    (work / "reports").mkdir(exist_ok=True)
    return work


REDONE_METRIC = "tau1_beta0.35"
"""The quick study's metric a :func:`seeded_copy` synthesises and verifies again: the margin
metric of ``robust-exact_margin``, the one closed loop that uses it (a certified metric, a
closed loop with the model-error margin)."""


def seeded_copy(study: Path, work: Path, redo: str = REDONE_METRIC,
                drop: tuple[str, ...] = ()) -> Path:
    """A copy of a finished study (``quick_study``) with Snakemake's records of it, less the
    metric ``redo`` and its verification, the closed-loop runs ``drop`` (their
    ``results/sims/`` folders), every table, figure and the report. Snakemake run in the copy
    synthesises and verifies ``redo``, runs the closed loops that use it (their input is new)
    and those dropped, and every table and figure: one job of each rule's kind, without
    repeating the whole study's SOS, sampling and closed-loop work."""
    shutil.copytree(study, work, symlinks=True)
    runs = [work / "results/sims" / run for run in drop]
    assert all((run / "summary.json").is_file() for run in runs), drop
    for folder in (work / "results/tables", work / "results/figures", work / "reports", *runs):
        shutil.rmtree(folder, ignore_errors=True)
    (work / "reports").mkdir()
    removed = [work / f"results/metrics/{redo}.json",
               *sorted((work / "results/verification").glob(f"{redo}[._]*"))]
    assert len(removed) == 4 and all(p.is_file() for p in removed), removed
    for path in removed:
        path.unlink()
    return work


def planned_jobs(work: Path, *args: str) -> dict[str, int]:
    """``{rule: jobs}`` that ``snakemake -n`` plans in ``work`` (the ``all`` job included)."""
    proc = run_snakemake(work, "-n", "--cores", "2", *args, timeout=300)
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-3000:]
    return job_counts(dry_run_jobs(proc.stdout))


def job_counts(jobs: list[tuple[str, str, str]]) -> dict[str, int]:
    """``{rule: jobs}`` of a :func:`dry_run_jobs` list."""
    return dict(collections.Counter(rule for rule, _, _ in jobs))


def dry_run_jobs(stdout: str) -> list[tuple[str, str, str]]:
    """``(rule, first output, reason)`` of each job a ``snakemake -n`` printed, in its order."""
    jobs = []
    for block in re.split(r"^(?:local)?rule ", stdout, flags=re.M)[1:]:
        rule = block.split(":", 1)[0]
        output = re.search(r"^    output: ([^,\n]+)", block, flags=re.M)
        reason = re.search(r"^    reason: (.*)$", block, flags=re.M)
        jobs.append((rule, output[1] if output else "", reason[1] if reason else ""))
    return jobs


def run_snakemake(work: Path, *args: str, timeout: float = 1500,
                  env: dict | None = None) -> subprocess.CompletedProcess:
    """``snakemake *args`` in ``work``: Snakemake's entry point forked from a process that has
    imported it already (:mod:`snakemake_server`), or a ``snakemake`` process of its own where
    a fork could differ from one (another ``PYTHONPATH``, an edited ``ccmpc``)."""
    proc = snakemake_server.run(work, list(args), env, timeout)
    if proc is not None:
        return proc
    return subprocess.run([SNAKEMAKE, *args], cwd=work, capture_output=True, text=True,
                          timeout=timeout, env=env, stdin=subprocess.DEVNULL)


def tables(study: Path) -> dict[str, pd.DataFrame]:
    """Every results/tables/*.csv of a study without its timing columns."""
    out = {}
    for path in sorted((study / "results/tables").glob("*.csv")):
        frame = pd.read_csv(path)
        out[path.stem] = frame.drop(columns=[c for c in frame if c in TIMING_COLUMNS])
    return out


def assert_same_tables(got: Path, reference: Path) -> None:
    """The tables of ``got`` equal the reference's exactly, timing columns excepted."""
    mine, ref = tables(got), tables(reference)
    assert ref and sorted(mine) == sorted(ref)
    for name, frame in ref.items():
        pd.testing.assert_frame_equal(mine[name], frame, check_exact=True, obj=name)


def assert_captions_are_the_studys(checkout: Path, configfile: str) -> None:
    """The check ``make study`` runs after a report (``python -m ccmpc.report.captions``):
    every number of every caption's prose is a value of the study's config, tables or
    summaries."""
    check = subprocess.run([sys.executable, "-m", "ccmpc.report.captions", "--configfile",
                            configfile], cwd=checkout, capture_output=True, text=True,
                           timeout=300)
    assert check.returncode == 0 and "is the study's" in check.stdout, check.stderr


def assert_report_and_captions(checkout: Path, configfile: str, study: Path) -> None:
    """``snakemake --report`` of the study (workdir ``study``), then its captions' check."""
    proc = run_snakemake(checkout, "--cores", "2", "--configfile", configfile,
                         "--report", "reports/report.html")
    assert proc.returncode == 0, proc.stderr[-4000:]
    assert (study / "reports/report.html").stat().st_size > 100_000
    assert_captions_are_the_studys(checkout, configfile)


def assert_jobs_served(study: Path) -> None:
    """The study's last run started a job server (ccmpc.jobserver) that served its jobs:
    none refused (each job's environment the server's); only jobs started before it was ready
    ran as fresh processes (tests/test_jobserver.py: a served job is the fresh process it
    replaces)."""
    log = (study / ".snakemake/ccmpc/jobserver.log").read_text().splitlines()
    jobs = len(list((study / "benchmarks").rglob("*.tsv")))  # every job has a benchmark
    served = [line for line in log if ".py in " in line]
    assert "ready" in log[0] and not [line for line in log if line.startswith("refused")], log
    assert jobs // 2 <= len(served) <= jobs, (len(served), jobs)
