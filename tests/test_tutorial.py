"""docs/own_process.md runs as written.

Its ``<!-- file: ... -->`` code blocks are the shipped module and config, byte for byte; in a
scratch copy of the workflow without those two files, the blocks are written out and the
page's ``<!-- run -->`` commands run through Snakemake: a process of one state (``n = 1``) from
its equations through every stage (metrics, verification with its pairs, runs with their
recordings, tables, figures) and the report.
"""

from __future__ import annotations

import json
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
import yaml
from study_copy import SNAKEMAKE, copy_workflow, run_snakemake

ROOT = Path(__file__).resolve().parent.parent
PAGE = ROOT / "docs/own_process.md"

pytestmark = pytest.mark.e2e


def _files() -> dict[str, str]:
    text = PAGE.read_text()
    return dict(re.findall(r"<!-- file: (\S+) -->\n```\w+\n(.*?)```\n", text, flags=re.S))


def _commands() -> list[list[str]]:
    text = PAGE.read_text()
    blocks = re.findall(r"<!-- run -->\n```bash\n(.*?)```\n", text, flags=re.S)
    assert len(blocks) == 1
    return [shlex.split(line) for line in blocks[0].splitlines() if line.strip()]


def test_the_page_shows_the_shipped_files():
    """Each file block is the file in the checkout (the page cannot drift from what ships)."""
    files = _files()
    assert sorted(files) == ["config/heated_body_quick.yaml", "config/processes/heated_body.py"]
    for path, body in files.items():
        assert (ROOT / path).read_text() == body, path


@pytest.fixture(scope="module")
def tutorial(tmp_path_factory) -> tuple[Path, dict]:
    """The scratch checkout after the page's commands, from the page's files only."""
    work = copy_workflow(tmp_path_factory.mktemp("tutorial") / "work")
    files = _files()
    for path in files:
        (work / path).unlink()  # the shipped copies: the page's blocks must be enough
    for path, body in files.items():
        (work / path).write_text(body)
    for cmd in _commands():
        assert cmd[0] == "snakemake"
        proc = run_snakemake(work, *cmd[1:], timeout=600)
        assert proc.returncode == 0, (cmd, proc.stderr[-4000:])
        assert "Traceback" not in proc.stderr
    cfg = yaml.safe_load(files["config/heated_body_quick.yaml"])
    return work / cfg["workdir"], cfg


def test_the_commands_are_snakemake_runs():
    assert [c[:2] for c in _commands()] == [["snakemake", "--cores"]] * 2
    assert Path(SNAKEMAKE).name == "snakemake"


def test_one_state_through_every_stage(tutorial):
    """Certified constant-W metrics on the derived route (checked against the process), a
    verification whose every pair is feasible (the page says ``beta = 0.04`` leaves none), runs
    with recordings, tables, figures and the report."""
    study, cfg = tutorial
    res = study / "results"
    for seg in cfg["mpc"]["segments"]:
        name = f"tau{seg['tau']:g}_beta{seg['beta']:g}"
        doc = json.loads((res / f"metrics/{name}.json").read_text())
        assert doc["certified"] and doc["model"]["route"].startswith("derived from rhs_drift")
        assert all(w["deviation"] <= w["allowed"] for w in doc["route_check"]["worst"].values())
        ver = json.loads((res / f"verification/{name}.json").read_text())
        assert ver["status"] == "completed" and ver["verdict"]["lmi_holds"]
        assert ver["feasibility"]["fraction_feasible"] == 1.0
        pairs = pd.read_csv(res / f"verification/{name}_pairs.csv")
        assert len(pairs) == cfg["verification"]["pairs"] and pairs["feasible"].all()
        assert (res / f"verification/{name}.png").stat().st_size > 0
    summary = json.loads((res / "sims/main/summary.json").read_text())
    assert summary["status"] == "completed" and summary["solved_fraction"] == 1.0
    assert summary["all_targets_within_1pct"] is True
    for run in (res / "sims").glob("**/summary.json"):
        assert (run.parent / "trajectory.rrd").stat().st_size > 0
    traj = pd.read_parquet(res / "sims/main/trajectory.parquet")
    assert [c for c in traj if re.fullmatch(r"x\d+", c)] == ["x1"] and "u" in traj  # m = 1: u
    for fig in ("simulation", "distance", "sweep_heatmaps"):
        assert (res / f"figures/{fig}.png").stat().st_size > 0, fig
    report = (study / "reports/report.html").read_text(errors="replace")
    assert "a radiatively cooled heated body" in report
    # every number of its captions is the study's: the check `make study` runs, in a process
    # of its own (it imports the page's module, as the jobs do)
    check = subprocess.run([sys.executable, "-m", "ccmpc.report.captions", "--configfile",
                            "config/heated_body_quick.yaml"], cwd=study.parent.parent,
                           capture_output=True, text=True, timeout=120)
    assert check.returncode == 0 and "is the study's" in check.stdout, check.stderr
