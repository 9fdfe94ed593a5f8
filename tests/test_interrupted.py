"""Interrupted runs: config/quick.yaml killed part-way twice and resumed with the README's
commands ends with the tables of an uninterrupted run (tests/conftest.py's ``quick_study``).

1. Ctrl-C: SIGINT to the whole process group (what a terminal sends), part-way. Snakemake
   stops its jobs and releases its lock.
2. The same command again resumes (profiles/default sets ``rerun-incomplete``); killed part-way
   with SIGKILL of the whole process group (a lost login session, the OOM killer): no clean-up
   at all, the lock stays and the running jobs die mid-way.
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
from study_copy import QUICK, SNAKEMAKE, assert_same_tables, copy_workflow, run_snakemake

pytestmark = pytest.mark.e2e

COMMAND = [SNAKEMAKE, "--cores", "2", *QUICK]  # the README's run and resume command


def _start(work: Path, log: Path) -> subprocess.Popen:
    with log.open("w") as out:
        return subprocess.Popen(COMMAND, cwd=work, stdout=out, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, start_new_session=True)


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


def _kill_part_way(proc: subprocess.Popen, log: Path, sig: signal.Signals,
                   timeout: float = 600) -> int:
    """Wait (bounded) until a job of this run has finished and another is running, send
    ``sig`` to the whole process group, wait for the exit; the number of finished jobs."""
    deadline = time.monotonic() + timeout
    try:
        while True:
            finished = len(re.findall(r"^Finished jobid: ", log.read_text(), re.M))
            if finished >= 1 and _running_jobs(proc):
                break
            assert proc.poll() is None, f"the run ended before it was interrupted:\n" \
                                        f"{log.read_text()[-3000:]}"
            assert time.monotonic() < deadline, "no job finished and another running in time"
            time.sleep(0.1)
        os.killpg(proc.pid, sig)
        proc.wait(timeout=120)
    finally:
        if proc.poll() is None:  # whatever happened above, nothing of this run survives
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=60)
    return finished


def test_killed_twice_and_resumed_equals_an_uninterrupted_run(quick_study, tmp_path):
    work = copy_workflow(tmp_path / "study")

    first = _start(work, tmp_path / "run1.log")
    done1 = _kill_part_way(first, tmp_path / "run1.log", signal.SIGINT)
    assert first.returncode != 0 and done1 >= 1
    assert not _locks(work)  # Ctrl-C: Snakemake released its lock

    second = _start(work, tmp_path / "run2.log")  # resumes (rerun-incomplete in the profile)
    done2 = _kill_part_way(second, tmp_path / "run2.log", signal.SIGKILL)
    assert second.returncode == -signal.SIGKILL and done2 >= 1
    assert _locks(work)  # SIGKILL: the lock is left behind

    refused = run_snakemake(work, "--cores", "2", *QUICK, timeout=300)
    assert refused.returncode != 0 and "--unlock" in refused.stdout + refused.stderr
    unlock = run_snakemake(work, "--unlock", *QUICK, timeout=300)
    assert unlock.returncode == 0, unlock.stderr[-2000:]
    resumed = run_snakemake(work, "--cores", "2", *QUICK)
    assert resumed.returncode == 0, resumed.stderr[-4000:]
    # the three runs together ran each job of the study once to its end: what finished before
    # a kill was not redone (the reference's own log: its first, the quick run)
    finished = len(re.findall(r"^Finished jobid: ", resumed.stdout + resumed.stderr, re.M))
    reference_log = sorted((quick_study / ".snakemake/log").glob("*.snakemake.log"))[0]
    reference_jobs = len(re.findall(r"^Finished jobid: ", reference_log.read_text(), re.M))
    assert done1 + done2 < reference_jobs and done1 + done2 + finished == reference_jobs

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
