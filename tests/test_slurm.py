"""The quick study on a real one-node SLURM cluster (tests/slurm_cluster.py) through
snakemake-executor-plugin-slurm and profiles/slurm, unchanged but for a 1 s polling interval:
every job of a non-local rule is a SLURM job (its id in Snakemake's log, and ``squeue -t all``
lists it as COMPLETED), the local rules' jobs ran beside Snakemake, not through ``sbatch``
(children of its job server), and the tables equal the local run's (tests/conftest.py's
``quick_study``), timing columns excepted. The run starts from
a copy of that study less one metric and its verification, its tables and figures
(tests/study_copy.py ``seeded_copy``): one job of each non-local rule's kind (the synthesis and
verification of that metric, the closed loop that uses it with the model-error margin, the
sweep-runs figure) runs on the cluster, every local rule's in Snakemake's process. Every
closed loop of the study through SLURM would repeat the same submission path many times over.

Needs root and apt-get (the packages are installed when missing); otherwise skipped, and with
``CI=true`` failed (tests/prerequisites.py).
"""

from __future__ import annotations

import os
import re
import shutil
import sys
from pathlib import Path

import pytest
from prerequisites import require
from study_copy import QUICK, assert_same_tables, run_snakemake, seeded_copy

pytestmark = [pytest.mark.slurm, pytest.mark.e2e]

LOCAL_RULES = {"all", "tabulate", "plot_simulation", "plot_distance", "plot_sweep",
               "plot_solve_time_scaling", "plot_scenario", "plot_equal_effort",
               "plot_scenario_sweep"}
CLUSTER_RULES = {"synthesise_metric", "verify_metric", "simulate_closed_loop", "plot_sweep_runs"}


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    import slurm_cluster

    require(os.geteuid() == 0 and (shutil.which("apt-get") is not None
                                   or all(shutil.which(p) for p in slurm_cluster.PROGRAMS)),
            "root with apt-get", "the SLURM test starts a one-node cluster as root, installing "
            f"Debian's {' '.join(slurm_cluster.PACKAGES)} with apt-get when missing")
    try:
        started = slurm_cluster.one_node_cluster(tmp_path_factory.mktemp("slurm"))
        cluster = started.__enter__()
    except slurm_cluster.ClusterUnavailable as err:
        require(False, "a one-node SLURM cluster", str(err))
    try:
        yield cluster
    finally:
        started.__exit__(None, None, None)


def test_quick_study_on_slurm(cluster, quick_study, tmp_path):
    work = seeded_copy(quick_study, tmp_path / "study")
    env = {**cluster.env, "PATH": f"{Path(sys.executable).parent}{os.pathsep}"
                                  f"{cluster.env.get('PATH', '')}"}
    # the profile unchanged; only its polling interval shortened on the command line (5 s
    # between squeue calls is for a real cluster; on this one-node cluster, whose jobs take
    # seconds, the waits were a third of the test's time)
    proc = run_snakemake(work, "--executor", "slurm", "--profile", "profiles/slurm", *QUICK,
                         "--seconds-between-status-checks", "1",
                         "--slurm-init-seconds-before-status-checks", "1",
                         env=env, timeout=1200)
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, f"{log[-4000:]}\n{cluster.log_tail()}"

    # every job: its rule, and for the non-local ones the SLURM job id it was submitted as
    jobs = {int(j): rule for rule, j in
            re.findall(r"^(?:local)?rule (\w+):\n(?:    .*\n)*?    jobid: (\d+)$", log, re.M)}
    local = {int(j) for j in re.findall(r"^localrule \w+:\n(?:    .*\n)*?    jobid: (\d+)$",
                                        log, re.M)}
    submitted = {int(j): s for j, s in
                 re.findall(r"^Job (\d+) has been submitted with SLURM jobid (\d+)", log, re.M)}
    assert jobs and {jobs[j] for j in local} == LOCAL_RULES
    assert set(submitted) == set(jobs) - local  # every other job went through sbatch
    assert sorted(jobs[j] for j in submitted) == sorted(CLUSTER_RULES)  # one of each
    assert len(set(submitted.values())) == len(submitted)
    # slurmctld knows each of them as finished (squeue: no accounting database needed)
    states = dict(line.split("|")[::2] for line in cluster.squeue_all().splitlines())
    assert {states.get(s) for s in submitted.values()} == {"COMPLETED"}, states
    finished = {int(j) for j in re.findall(r"^Finished jobid: (\d+)", log, re.M)}
    assert finished == set(jobs)

    assert_same_tables(work, quick_study)
    print(f"{len(submitted)} SLURM jobs, {len(local)} local jobs")
