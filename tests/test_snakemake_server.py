"""The tests' forked Snakemake command lines (tests/snakemake_server.py) behave as a fresh
``snakemake`` process: the same output and exit status, a timeout that kills the run, and a
fresh process wherever a fork could differ."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest
import snakemake_server
from study_copy import SNAKEMAKE, copy_workflow

ROOT = Path(__file__).resolve().parent.parent


def _reason(line: str) -> str:
    """A job's ``reason:`` line with each list of files sorted (Snakemake prints sets: their
    order differs between any two processes)."""
    head, _, rest = line.partition("reason: ")
    parts = [p.partition(": ") for p in rest.split("; ")]
    return head + _ + "; ".join(f"{k}{sep}{', '.join(sorted(v.split(', ')))}"
                                for k, sep, v in parts)


def _same(text: str) -> list[str]:
    """The output's lines, sorted, without what differs between any two processes: dates, the
    workflow's id, job ids and the order of jobs and of the files in a reason (Snakemake
    iterates over sets, whose order follows each process's hash seed)."""
    text = re.sub(r"\d{4}-\d\d-\d\d[ T][\d:.]+", "<date>", text)
    text = re.sub(r"\[\w{3} \w{3} +\d+ [\d:]+ \d{4}\]", "<date>", text)
    text = re.sub(r"Workflow ID: \S+", "Workflow ID: <id>", text)
    return sorted(_reason(ln) if "reason: " in ln else ln for ln in text.splitlines()
                  if not ln.strip().startswith("jobid: "))


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    return copy_workflow(tmp_path_factory.mktemp("server") / "work")


@pytest.mark.parametrize("args", [
    ["-n", "--cores", "1", "--configfile", "config/quick.yaml"],
    ["-n", "--configfile", "config/quick.yaml", "--config", "mpc={beta: 2.0}"],
    ["-n", "--cores", "1", "--configfile", "config/no_such_file.yaml"],
], ids=["dry_run", "config_error", "missing_configfile"])
def test_a_fork_prints_and_exits_as_a_fresh_process(work, args):
    fork = snakemake_server.run(work, args, None, timeout=300)
    fresh = subprocess.run([SNAKEMAKE, *args], cwd=work, capture_output=True, text=True,
                           timeout=300, stdin=subprocess.DEVNULL)
    assert fork is not None
    assert fork.returncode == fresh.returncode
    assert _same(fork.stdout) == _same(fresh.stdout)
    assert _same(fork.stderr) == _same(fresh.stderr)


def test_a_timeout_kills_the_run(work):
    with pytest.raises(subprocess.TimeoutExpired):
        snakemake_server.run(work, ["--cores", "1", "--configfile", "config/quick.yaml",
                                    "--forceall", "-n", "--debug-dag"], None, timeout=0.01)
    # the server serves the next request
    assert snakemake_server.run(work, ["--version"], None, timeout=60).returncode == 0


def test_another_pythonpath_has_a_server_of_its_own(work, tmp_path):
    """A ``PYTHONPATH`` with a copy of ccmpc is served by a server that imported that copy:
    an edit of the copy makes that server refuse (the caller starts a fresh process), the
    default server still serves, and the restored copy is served again."""
    shutil.copytree(ROOT / "ccmpc", tmp_path / "ccmpc",
                    ignore=shutil.ignore_patterns("__pycache__"))
    env = {**os.environ, "PYTHONPATH": str(tmp_path)}
    assert snakemake_server.run(work, ["--version"], None, timeout=60).returncode == 0
    assert snakemake_server.run(work, ["--version"], env, timeout=60).returncode == 0
    ours = snakemake_server.server_for(env)
    assert ours is not snakemake_server.server_for(dict(os.environ))
    assert ours.proc.poll() is None and ours.env["PYTHONPATH"] == str(tmp_path)
    runs = tmp_path / "ccmpc/study/runs.py"
    original = runs.read_text()
    runs.write_text(original + "\n# edited\n")
    assert snakemake_server.run(work, ["--version"], env, timeout=60) is None
    assert snakemake_server.run(work, ["--version"], None, timeout=60).returncode == 0
    runs.write_text(original)
    assert snakemake_server.run(work, ["--version"], env, timeout=60).returncode == 0
    assert snakemake_server.server_for(env) is ours


def test_an_edited_package_is_refused(work, tmp_path):
    """A server importing a copy of ccmpc refuses once a file it imported has changed."""
    shutil.copytree(ROOT / "ccmpc", tmp_path / "ccmpc",
                    ignore=shutil.ignore_patterns("__pycache__"))
    server = snakemake_server.Server({**os.environ, "PYTHONPATH": str(tmp_path)})
    try:
        reply = server.request(work, ["--version"], server.env, timeout=60)
        assert reply is not None and reply["returncode"] == 0
        runs = tmp_path / "ccmpc/study/runs.py"
        runs.write_text(runs.read_text() + "\n# edited\n")
        assert server.request(work, ["--version"], server.env, timeout=60) is None
    finally:
        server.close()
