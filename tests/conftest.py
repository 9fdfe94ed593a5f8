"""Shared fixtures: the paper's config and its stage-1 metrics, synthesised once per session;
the quick study run once per session (the reference of the end-to-end tests)."""

from pathlib import Path

import pytest
from study_copy import QUICK, copy_workflow, run_snakemake

from ccmpc import processes
from ccmpc.study import config as cc
from ccmpc.study import runs as cr
from ccmpc.synthesis import dccm as cm

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="session")
def paper_config() -> dict:
    return cc.load(ROOT / "config" / "config.yaml")


@pytest.fixture(scope="session")
def paper_metrics(paper_config, tmp_path_factory) -> dict:
    """Certified metrics ``{(tau, beta): Metric}`` for the main MPC's segments (SOS, Clarabel)."""
    out = tmp_path_factory.mktemp("metrics")
    process = processes.process_from(paper_config, "mpc")
    metrics = {}
    for tau, beta in [(1.0, 0.3), (10.0, 0.3)]:
        doc = cm.synthesise(process, tau, beta, paper_config["region"],
                            paper_config["synthesis"], bounds=paper_config["bounds"],
                            plant=paper_config["plant"])
        path = out / Path(cr.metric_file(tau, beta)).name
        cm.write(path, doc)
        metrics[(tau, beta)] = cm.load(path)
        assert metrics[(tau, beta)].certified, doc["status"]
    return metrics


@pytest.fixture(scope="session")
def quick_study(tmp_path_factory) -> Path:
    """config/quick.yaml run once, uninterrupted, with `snakemake --cores 2` in a scratch copy
    of the workflow: the artifacts test_e2e.py checks and the tables the cluster run
    (test_slurm.py) and the interrupted runs (test_interrupted.py) must reproduce."""
    work = copy_workflow(tmp_path_factory.mktemp("study"))
    proc = run_snakemake(work, "--cores", "2", *QUICK)
    assert proc.returncode == 0, proc.stderr[-4000:]
    return work
