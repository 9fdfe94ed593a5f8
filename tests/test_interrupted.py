"""Interrupted runs: config/quick.yaml killed part-way twice and resumed with the README's
commands ends with the tables of an uninterrupted run (tests/conftest.py's ``quick_study``).
The run starts from a copy of that study less one metric and its verification, three closed
loops, the tables and figures (tests/study_copy.py ``seeded_copy``): it synthesises and verifies
that metric, runs four closed loops (three dropped, one using the new metric) and every table
and figure, so that each kill can land in every stage.

1. Ctrl-C: SIGINT to the whole process group (what a terminal sends), part-way. Snakemake
   stops its jobs and releases its lock.
2. The same command again resumes (profiles/default sets ``rerun-incomplete``); killed part-way
   with SIGKILL of the whole process group (a lost login session, the OOM killer): no clean-up
   at all, the lock stays and the running jobs die mid-way. The kill aims at a moment when a
   closed-loop job has written its trajectory but not yet its summary (outputs on disk that
   Snakemake marks incomplete: without ``rerun-incomplete`` the next run stops with
   IncompleteFilesException); the test prints whether it hit one.
3. The same command is refused (the stale lock) and names ``--unlock``; ``snakemake --unlock``
   and the same command again complete the study.

"Part-way": at least one job of that run has finished (its outputs exist) and at least one job
is running (a child process running a job script) when the signal is sent; every wait is
bounded.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import time
from pathlib import Path

import pandas as pd
import psutil
import pytest
from study_copy import (
    QUICK,
    SNAKEMAKE,
    assert_same_tables,
    planned_jobs,
    run_snakemake,
    seeded_copy,
)

pytestmark = pytest.mark.e2e

COMMAND = [SNAKEMAKE, "--cores", "2", *QUICK]  # the README's run and resume command
# closed loops run again besides the one of the redone metric: jobs to interrupt in stage 3
DROPPED = ("main", "baseline-single_timescale", "baseline-short_horizon")


def _default_sigint() -> None:
    """In the child: SIGINT back to its default. A job started in the background of a
    non-interactive shell (``make test &``, some CI runners) inherits SIGINT *ignored*, and
    Python then never raises KeyboardInterrupt: Ctrl-C would not reach Snakemake at all."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _start(work: Path, log: Path) -> subprocess.Popen:
    with log.open("w") as out:
        return subprocess.Popen(COMMAND, cwd=work, stdout=out, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, start_new_session=True,
                                preexec_fn=_default_sigint)


def _locks(work: Path) -> list[Path]:
    folder = work / ".snakemake/locks"
    return list(folder.iterdir()) if folder.is_dir() else []


def _running_jobs(proc: subprocess.Popen) -> list[str]:
    """The job scripts Snakemake is running (its children run .snakemake/scripts/*.py)."""
    try:
        children = psutil.Process(proc.pid).children(recursive=True)
    except psutil.NoSuchProcess:
        return []
    jobs = []
    for child in children:
        try:
            jobs += [a for a in child.cmdline() if ".snakemake/scripts/" in a]
        except (psutil.NoSuchProcess, psutil.AccessDenied, psutil.ZombieProcess):
            pass
    return jobs


def _half_written_simulation(work: Path) -> bool:
    """A closed-loop job has written some of its outputs (its trajectory) but not its summary,
    the last: killed now, it leaves outputs Snakemake must not trust (rerun-incomplete)."""
    return any(not (p.parent / "summary.json").exists()
               for p in (work / "results/sims").rglob("trajectory.parquet"))


def _kill_part_way(proc: subprocess.Popen, work: Path, log: Path, sig: signal.Signals,
                   half_written: bool = False, timeout: float = 600) -> tuple[int, bool]:
    """Wait (bounded) until a job of this run has finished and another is running, send
    ``sig`` to the whole process group, wait for the exit; the number of finished jobs.

    With ``half_written``, wait for a moment when a simulation job has written part of its
    outputs (polled every few ms) while any simulation is still to finish; if every one
    finishes unseen, fall back to the plain condition. Returns (finished jobs, whether it hit
    a half-written simulation)."""
    deadline = time.monotonic() + timeout
    hit = False
    try:
        while True:
            text = log.read_text()
            finished = len(re.findall(r"^Finished jobid: ", text, re.M))
            if half_written and finished >= 1 and _half_written_simulation(work):
                hit = True
                break
            wanted = not half_written or not _simulations_pending(text)
            if wanted and finished >= 1 and _running_jobs(proc):
                break
            assert proc.poll() is None, f"the run ended before it was interrupted:\n" \
                                        f"{text[-3000:]}"
            assert time.monotonic() < deadline, "no job finished and another running in time"
            time.sleep(0.005 if half_written else 0.1)
        os.killpg(proc.pid, sig)
        # after SIGINT Snakemake lets its running jobs end: a closed loop of the quick study
        # takes up to a few minutes on a loaded 2-core machine
        proc.wait(timeout=600)
    finally:
        if proc.poll() is None:  # whatever happened above, nothing of this run survives
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=60)
    # the jobs that ended after the signal (SIGINT lets running jobs finish) count too
    finished = len(re.findall(r"^Finished jobid: ", log.read_text(), re.M))
    return finished, hit


def _simulations_pending(log_text: str) -> bool:
    """Some simulate_closed_loop job of this run has not finished (or not started) yet."""
    planned = re.search(r"^simulate_closed_loop\s+(\d+)$", log_text, re.M)
    done = len(re.findall(r"^Finished jobid: \d+ \(Rule: simulate_closed_loop\)", log_text,
                          re.M))
    return planned is None or done < int(planned.group(1))


def test_killed_twice_and_resumed_equals_an_uninterrupted_run(quick_study, tmp_path):
    work = seeded_copy(quick_study, tmp_path / "study", drop=DROPPED)
    total = sum(planned_jobs(work, *QUICK).values())  # what an uninterrupted run would run

    first = _start(work, tmp_path / "run1.log")
    done1, _ = _kill_part_way(first, work, tmp_path / "run1.log", signal.SIGINT)
    assert first.returncode != 0 and done1 >= 1
    assert not _locks(work)  # Ctrl-C: Snakemake released its lock

    second = _start(work, tmp_path / "run2.log")  # resumes (rerun-incomplete in the profile)
    done2, half = _kill_part_way(second, work, tmp_path / "run2.log", signal.SIGKILL,
                                 half_written=True)
    assert second.returncode == -signal.SIGKILL and done2 >= 1
    assert _locks(work)  # SIGKILL: the lock is left behind
    print(f"SIGKILL after {done2} finished jobs, "
          f"{'with' if half else 'without'} a half-written simulation")

    refused = run_snakemake(work, "--cores", "2", *QUICK, timeout=300)
    assert refused.returncode != 0 and "--unlock" in refused.stdout + refused.stderr
    unlock = run_snakemake(work, "--unlock", *QUICK, timeout=300)
    assert unlock.returncode == 0, unlock.stderr[-2000:]
    plan = run_snakemake(work, "-n", "--cores", "2", *QUICK, timeout=300)
    planned = re.search(r"^total\s+(\d+)\s*$", plan.stdout + plan.stderr, re.M)
    assert plan.returncode == 0 and planned, (plan.stdout + plan.stderr)[-3000:]
    resumed = run_snakemake(work, "--cores", "2", *QUICK)
    assert resumed.returncode == 0, resumed.stderr[-4000:]
    # the resumed run ran what was left and nothing that had finished before a kill: a job
    # logged as finished in either run is not run again (one whose end the kill cut from the
    # log, its outputs complete, is neither: a loaded machine makes that race likelier)
    finished = len(re.findall(r"^Finished jobid: ", resumed.stdout + resumed.stderr, re.M))
    assert finished == int(planned.group(1)) >= 1
    assert done1 + done2 < total and done1 + done2 + finished <= total
    assert done1 + done2 + finished >= total - 2  # at most the two kills' races

    # no partial artifact survived: no temporary file of the atomic writers, the same files
    # as the uninterrupted run, every one readable, and the same tables
    assert not [p for p in (work / "results").rglob(".*")]
    files = sorted(str(p.relative_to(work)) for p in (work / "results").rglob("*")
                   if p.is_file())
    assert files == sorted(str(p.relative_to(quick_study))
                           for p in (quick_study / "results").rglob("*") if p.is_file())
    for path in (work / "results").rglob("*.parquet"):
        pd.read_parquet(path)
    assert_same_tables(work, quick_study)
    again = run_snakemake(work, "-n", "--cores", "2", *QUICK, timeout=300)
    assert again.returncode == 0 and "Nothing to be done" in again.stdout + again.stderr
