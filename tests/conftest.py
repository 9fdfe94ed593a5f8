"""Shared fixtures: the paper's config and its stage-1 metrics, synthesised once per session;
the quick study run once per test run (the reference of the end-to-end tests), shared by the
pytest-xdist workers (``make test`` runs two); the slowest test files first, so the two
workers finish together.

Also: the suite's own compiled-code cache (``CCMPC_CACHE_DIR``, unless set, is
``.cache/test-codegen`` under the repository, mode 0700, shared by the workers and the Snakemake
runs they start), and with ``CI=true`` every skip is a failure (tests/prerequisites.py).
"""

import fcntl
import os
from contextlib import contextmanager
from pathlib import Path

import pytest
from prerequisites import in_ci
from study_copy import QUICK, copy_workflow, run_snakemake

ROOT = Path(__file__).resolve().parent.parent


def _private_dir(path: Path) -> Path:
    """``path`` and each missing parent under the repository created with mode 0700, and
    ``path`` itself made 0700 if it existed (ccmpc.codegen refuses a group-writable cache)."""
    missing = [p for p in (path, *path.parents) if not p.exists() and ROOT in p.parents]
    for p in reversed(missing):
        p.mkdir(mode=0o700, exist_ok=True)
    path.chmod(0o700)  # whatever the umask
    for p in missing:
        p.chmod(0o700)
    return path


# One BLAS thread per process, before NumPy is imported (the workers and the Snakemake runs
# inherit it): two workers, each starting Snakemake jobs two at a time on two cores, would
# otherwise each spawn a BLAS thread per core and contend for the same cores.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

# before anything imports ccmpc.codegen; the workers and the Snakemake runs inherit it
if not os.environ.get("CCMPC_CACHE_DIR"):
    os.environ["CCMPC_CACHE_DIR"] = str(_private_dir(ROOT / ".cache" / "test-codegen"))


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item, call):
    """With ``CI=true`` a skipped test is a failed one: CI provides every prerequisite (Chromium
    and SLURM as root with apt, a C compiler, the test dependencies)."""
    report = yield
    if report.skipped and in_ci() and not hasattr(report, "wasxfail"):
        reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else report.longrepr
        reason = str(reason).removeprefix("Skipped: ")
        report.outcome = "failed"
        report.longrepr = f"CI=true: skipped, which CI counts as a failure: {reason}"
    return report


@pytest.hookimpl(wrapper=True)
def pytest_runtest_protocol(item, nextitem):
    """With ``CCMPC_TEST_CPU=<file>``, one JSON line per test: its worker, start (seconds since
    the epoch), wall time and the CPU time of this process and its waited-for children
    (Snakemake runs, forked or not, their jobs; SLURM jobs run under slurmd and are not
    counted), set-up and tear-down included: what the suite spends where, and when."""
    log = os.environ.get("CCMPC_TEST_CPU")
    if not log:
        return (yield)
    import json
    import resource
    import time

    def cpu() -> float:  # the forked Snakemake runs (tests/snakemake_server.py) included
        import snakemake_server

        return snakemake_server.cpu_seconds + sum(r.ru_utime + r.ru_stime for r in (
            resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)))

    t0, c0, start = time.monotonic(), cpu(), time.time()
    try:
        return (yield)
    finally:
        with open(log, "a") as out:
            out.write(json.dumps({"test": item.nodeid,
                                  "worker": os.environ.get("PYTEST_XDIST_WORKER", ""),
                                  "start": start, "wall": time.monotonic() - t0,
                                  "cpu": cpu() - c0}) + "\n")


QUICK_REPORT = "reports/report.html"
"""The quick study's report, relative to its directory (built by :func:`quick_study`)."""

SLOWEST_FIRST = ("test_e2e.py", "test_e2e_cstr.py", "test_slurm.py", "test_config_fuzz.py",
                 "test_interrupted.py", "test_own_process.py", "test_tutorial.py",
                 "test_provenance.py", "test_report_browser.py", "test_artifact_fuzz.py",
                 "test_recording_browser.py", "test_overlay.py", "test_package.py",
                 "test_model_error.py")
"""Test files in the order the two workers start them, the long ones first (docs/testing.md):
with ``--dist loadfile`` the first worker takes the 1st and 3rd file, the second the 2nd and
4th, then each the next when it is done. The first builds the quick tank study (``test_e2e``)
while the second runs the CSTR's, which needs none; the SLURM, interrupted and provenance runs,
which start from the tank study, come after it."""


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
    from ccmpc.study import config as cc

    return cc.load(ROOT / "config" / "config.yaml")


@pytest.fixture(scope="session")
def paper_metrics(paper_config, tmp_path_factory) -> dict:
    """Certified metrics ``{(tau, beta): Metric}`` for the main MPC's segments (SOS, Clarabel)."""
    from ccmpc import processes
    from ccmpc.study import runs as cr
    from ccmpc.synthesis import dccm as cm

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
    of the workflow, and its report (``reports/report.html``): the artifacts test_e2e.py checks,
    the report test_report_browser.py opens, and the tables the cluster run (test_slurm.py) and
    the interrupted runs (test_interrupted.py) must reproduce. The first worker to ask runs it;
    the others wait for it and use the same directory (a failed run is reported to each of
    them, not run again)."""
    root = shared_dir(tmp_path_factory)
    work, done, failed = (root / "quick_study", root / "quick_study.done",
                         root / "quick_study.failed")
    with _exclusive(root / "quick_study.lock"):
        if failed.exists():
            pytest.fail(f"the quick study failed (in another worker):\n{failed.read_text()}")
        if not done.exists():
            copy_workflow(work)
            proc = run_snakemake(work, "--cores", "2", *QUICK)
            if proc.returncode == 0:
                proc = run_snakemake(work, "--cores", "2", *QUICK, "--report",
                                     str(work / QUICK_REPORT))
            if proc.returncode != 0:
                failed.write_text(proc.stderr[-4000:])
                pytest.fail(f"the quick study failed:\n{proc.stderr[-4000:]}")
            done.write_text("")
    return work
