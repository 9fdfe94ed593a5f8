"""The exothermic CSTR's quick study (config/cstr_quick.yaml) end to end, in a checkout of its
own (tests/test_e2e.py runs the quadruple tank's beside the tank study's, in one checkout): the
second process through every stage, writing only under its workdir ``studies/cstr_quick/``. Its
own file, so that it runs while the other worker builds the tank study."""

import json
import subprocess
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from study_copy import (
    SNAKEMAKE,
    assert_jobs_served,
    assert_report_and_captions,
    copy_workflow,
    run_snakemake,
)

pytestmark = pytest.mark.e2e


def _json(path: Path) -> dict:
    return json.loads(path.read_text())


@pytest.fixture(scope="module")
def cstr_study(tmp_path_factory) -> Path:
    """config/cstr_quick.yaml run with ``snakemake --cores 2`` in a scratch checkout: it writes
    under studies/cstr_quick/ and nothing else of the checkout changes."""
    work = copy_workflow(tmp_path_factory.mktemp("cstr") / "work")
    before = sorted(p.name for p in work.iterdir())
    proc = subprocess.run([SNAKEMAKE, "--cores", "2", "--configfile", "config/cstr_quick.yaml"],
                          cwd=work, capture_output=True, text=True, timeout=1500)
    assert proc.returncode == 0, proc.stderr[-4000:]
    assert sorted({*(p.name for p in work.iterdir())} - {".snakemake"}) == sorted(
        {*before, "studies"})
    assert [p.name for p in (work / "studies").iterdir()] == ["cstr_quick"]
    return work / "studies" / "cstr_quick"


def test_cstr_study_end_to_end(cstr_study):
    res = cstr_study / "results"
    for name in ("tau0.025_beta0.05", "tau0.25_beta0.3"):
        metric = _json(res / f"metrics/{name}.json")
        assert metric["status"] == "optimal" and metric["model"]["name"] == "cstr"
        assert metric["approximation"]["max_rel_error"] < 1e-3  # the Arrhenius model's error
        ver = _json(res / f"verification/{name}.json")
        assert ver["status"] == "completed" and ver["verdict"]["lmi_holds"]  # true model
    main = _json(res / "sims/main/summary.json")
    assert main["solved_fraction"] == 1.0 and main["audit_fraction"] == 1.0
    assert main["config"]["plant"]["model"] == "cstr"
    traj = pd.read_parquet(res / "sims/main/trajectory.parquet")
    assert {"t", "x1", "x2", "ref_x1", "ref_x2", "u"} <= set(traj)
    u = traj["u"].iloc[:-1].to_numpy()
    assert np.all((u >= 280) & (u <= 320))
    assert traj["ref_x2"].iloc[-1] == pytest.approx(350.0, abs=2e-3)  # T completed from c_A
    table = pd.read_csv(res / "tables/computation_time.csv")
    assert len(table) == 2 and set(table["predicted_steps"]) == {22}
    assert len(pd.read_csv(res / "tables/sweep.csv")) == 1
    for name in ("simulation", "distance", "sweep_heatmaps", "solve_time_scaling"):
        assert (res / f"figures/{name}.png").read_bytes()[:4] == b"\x89PNG"
    # the model-error margin on the exact plant: every eligible step contracts on the plant
    # (the bound's path form); the quick scenario's one-minute windows are mostly the
    # saturated approach after a target change, where steps are relaxed (the full study:
    # 99 % of its moving steps eligible), so at least 80 % here
    on = _json(res / "sims/robust-exact_margin/main/summary.json")
    a = on["audit"]
    assert on["margin"]["enabled"] and a["held_steps"] == a["eligible_steps"] >= 50
    assert a["eligible_fraction"] >= 0.8
    ver = _json(res / "verification/tau0.025_beta0.05.json")["model_error"]
    assert ver["form"] == "path" and ver["exceeded"] == 0 and ver["cells_exceeded"] == 0
    proc = run_snakemake(cstr_study.parent.parent, "-n", "--cores", "2", "--configfile",
                         "config/cstr_quick.yaml", timeout=300)
    assert proc.returncode == 0 and "Nothing to be done" in proc.stdout + proc.stderr


def test_the_report_and_every_number_of_its_captions(cstr_study):
    assert_report_and_captions(cstr_study.parent.parent, "config/cstr_quick.yaml", cstr_study)


def test_its_jobs_ran_in_children_of_the_job_server(cstr_study):
    """A study whose workdir is not the checkout (``studies/cstr_quick``): its job server
    imports the checkout's ``ccmpc`` as its jobs do, and serves them."""
    assert_jobs_served(cstr_study)
