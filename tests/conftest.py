"""Shared fixtures: the paper's config and its stage-1 metrics, synthesised once per session;
the quick study run once per test run (the reference of the end-to-end tests), shared by the
pytest-xdist workers (``make test`` runs two); the slowest test files first, so the two
workers finish together."""

import fcntl
import os
from contextlib import contextmanager
from pathlib import Path

import pytest
from study_copy import QUICK, copy_workflow, run_snakemake

from ccmpc import processes
from ccmpc.study import config as cc
from ccmpc.study import runs as cr
from ccmpc.synthesis import dccm as cm

ROOT = Path(__file__).resolve().parent.parent

SLOWEST_FIRST = ("test_slurm.py", "test_e2e.py", "test_interrupted.py", "test_config_fuzz.py",
                 "test_provenance.py", "test_overlay.py", "test_recording_browser.py",
                 "test_report_browser.py", "test_package.py", "test_model_error.py")
"""Test files in the order of their run time (docs/testing.md), slowest first: with
``--dist loadfile`` each worker takes the next file when it is done, so the long ones start at
once and the short ones fill the gaps."""


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(SLOWEST_FIRST)}
    items.sort(key=lambda item: rank.get(Path(str(item.fspath)).name, len(rank)))


@contextmanager
def _exclusive(path: Path):
    """An exclusive lock on ``path`` (flock), held by one pytest-xdist worker at a time."""
    with open(path, "a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def shared_dir(tmp_path_factory) -> Path:
    """A directory of this test run that every pytest-xdist worker sees (the workers' base
    temporary directories are its children); the run's own base directory without xdist."""
    base = tmp_path_factory.getbasetemp()
    return base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base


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
    (test_slurm.py) and the interrupted runs (test_interrupted.py) must reproduce. The first
    worker to ask runs it; the others wait for it and use the same directory (a failed run is
    reported to each of them, not run again)."""
    root = shared_dir(tmp_path_factory)
    work, done, failed = (root / "quick_study", root / "quick_study.done",
                         root / "quick_study.failed")
    with _exclusive(root / "quick_study.lock"):
        if failed.exists():
            pytest.fail(f"the quick study failed (in another worker):\n{failed.read_text()}")
        if not done.exists():
            copy_workflow(work)
            proc = run_snakemake(work, "--cores", "2", *QUICK)
            if proc.returncode != 0:
                failed.write_text(proc.stderr[-4000:])
                pytest.fail(f"the quick study failed:\n{proc.stderr[-4000:]}")
            done.write_text("")
    return work
