"""Config files: a whole study stands alone, any other file is an overlay (ccmpc.study.overlay)."""

import re
import shutil
from pathlib import Path

import pytest
import yaml
from study_copy import QUICK, copy_workflow, run_snakemake

from ccmpc.study import config as cc
from ccmpc.study import overlay

ROOT = Path(__file__).resolve().parent.parent
DEFAULT = ROOT / "config" / "config.yaml"


def _write(path: Path, doc) -> Path:
    path.write_text(yaml.safe_dump(doc))
    return path


def test_merge_mappings_key_by_key_and_replace_lists():
    base = {"mpc": {"beta": 0.3, "segments": [{"tau": 1.0, "N": 1}, {"tau": 10.0, "N": 2}]},
            "sweep": {"beta": [0.3], "N2": [1, 2]}}
    over = {"mpc": {"beta": 0.4, "segments": [{"tau": 2.0}]}, "audit": {"pairs": 3}}
    merged = overlay.merge(base, over)
    assert merged == {"mpc": {"beta": 0.4, "segments": [{"tau": 2.0}]},
                      "sweep": {"beta": [0.3], "N2": [1, 2]}, "audit": {"pairs": 3}}
    assert base["mpc"]["beta"] == 0.3 and len(base["mpc"]["segments"]) == 2  # not modified
    merged["sweep"]["N2"].append(3)
    assert base["sweep"]["N2"] == [1, 2]  # a copy, not a view


def test_a_file_naming_its_process_is_a_whole_study():
    assert overlay.is_study({"plant": {"model": "cstr"}})
    assert not overlay.is_study({"plant": {"params": {"alpha1": 160.0}}})
    assert not overlay.is_study({"mpc": {"beta": 0.4}})
    assert not overlay.is_study({})


def test_an_overlay_is_laid_over_the_default_study(tmp_path):
    my = _write(tmp_path / "my.yaml", {"mpc": {"beta": 0.4}})
    merged, used = overlay.compose(DEFAULT, [my])
    expected = yaml.safe_load(DEFAULT.read_text())
    expected["mpc"]["beta"] = 0.4
    assert merged == expected and used == [DEFAULT, my]
    cfg = cc.validate(merged)
    assert cfg["mpc"]["beta"] == 0.4 and cfg["plant"]["model"] == "coupled_tanks"


def test_overlays_apply_in_order_and_the_command_line_last(tmp_path):
    a = _write(tmp_path / "a.yaml", {"mpc": {"beta": 0.4, "penalty": 1.0e4}})
    b = _write(tmp_path / "b.yaml", {"mpc": {"beta": 0.5}})
    merged, _ = overlay.compose(DEFAULT, [a, b], {"workdir": "studies/mine"})
    assert merged["mpc"]["beta"] == 0.5 and merged["mpc"]["penalty"] == 1.0e4
    assert merged["workdir"] == "studies/mine"


@pytest.mark.parametrize("name", sorted(p.name for p in (ROOT / "config").glob("*.yaml")
                                         if p.name != "config.yaml"))
def test_a_whole_study_stands_alone(name):
    study = ROOT / "config" / name
    merged, used = overlay.compose(DEFAULT, [study])
    # the file as written, a relative plant.module anchored at the file's directory
    expected = yaml.safe_load(study.read_text())
    if "module" in expected["plant"]:
        expected["plant"]["module"] = str(study.parent / expected["plant"]["module"])
    assert merged == expected and used == [study]


def test_a_cstr_study_is_never_mixed_with_tank_parameters(tmp_path):
    tanks = yaml.safe_load(DEFAULT.read_text())
    my = _write(tmp_path / "my.yaml", {"mpc": {"penalty": 1.0e4}})
    merged, _ = overlay.compose(DEFAULT, [ROOT / "config" / "cstr.yaml", my])
    cfg = cc.validate(merged)
    assert cfg["plant"]["model"] == "cstr" and cfg["mpc"]["penalty"] == 1.0e4
    assert not set(tanks["plant"]["params"]) & set(cfg["plant"]["params"])
    assert cfg["scenario"] != tanks["scenario"] and cfg["bounds"] != tanks["bounds"]


def test_an_overlay_of_plant_params_keeps_the_default_process(tmp_path):
    my = _write(tmp_path / "my.yaml", {"plant": {"params": {"alpha1": 160.0}}})
    cfg = cc.validate(overlay.compose(DEFAULT, [my])[0])
    assert cfg["plant"]["model"] == "coupled_tanks" and cfg["plant"]["params"]["alpha1"] == 160.0
    assert cfg["plant"]["params"]["alpha2"] == 15.5


def test_replace_workflow_config_drops_the_default(tmp_path):
    my = _write(tmp_path / "my.yaml", {"mpc": {"beta": 0.4}})
    merged, used = overlay.compose(DEFAULT, [my], replace=True)
    assert merged == {"mpc": {"beta": 0.4}} and used == [my]


@pytest.mark.parametrize("content, message", [
    ("[1, 2]", "a config file is a mapping of sections, not a list"),
    ("mpc: {beta: [", "not valid YAML"),
])
def test_a_bad_file_is_named_in_one_line(tmp_path, content, message):
    path = tmp_path / "bad.yaml"
    path.write_text(content)
    with pytest.raises(cc.ConfigError) as info:
        overlay.compose(DEFAULT, [path])
    assert info.value.field == str(path) and message in str(info.value)
    assert "\n" not in str(info.value)
    with pytest.raises(cc.ConfigError, match="file not found"):
        overlay.compose(DEFAULT, [tmp_path / "missing.yaml"])


def test_a_whole_study_after_another_file_is_rejected(tmp_path):
    my = _write(tmp_path / "my.yaml", {"mpc": {"beta": 0.4}})
    cstr = ROOT / "config" / "cstr.yaml"
    with pytest.raises(cc.ConfigError) as info:
        overlay.compose(DEFAULT, [my, cstr])
    assert info.value.field == str(cstr) and str(my) in str(info.value)
    with pytest.raises(cc.ConfigError, match="a whole study"):
        overlay.compose(DEFAULT, [ROOT / "config" / "quick.yaml", cstr])


def test_an_empty_file_is_an_empty_overlay(tmp_path):
    empty = tmp_path / "empty.yaml"
    empty.write_text("")
    assert overlay.compose(DEFAULT, [empty])[0] == yaml.safe_load(DEFAULT.read_text())


# ------------------------------------------------------------------------- through Snakemake
def _jobs(proc) -> dict[str, int]:
    """``{rule: count}`` from the job stats of a `snakemake -n`."""
    assert proc.returncode == 0, proc.stderr[-3000:]
    text = proc.stdout + proc.stderr
    if "Nothing to be done" in text:
        return {}
    stats = text.split("Job stats:")[1].split("total")[0]
    return {m[1]: int(m[2]) for m in re.finditer(r"^(\w+)\s+(\d+)$", stats, flags=re.M)}


def test_snakemake_lays_an_overlay_over_the_default_study(tmp_path):
    work = copy_workflow(tmp_path / "work")
    my = _write(tmp_path / "my.yaml", {"mpc": {"beta": 0.4}})
    proc = run_snakemake(work, "-n", "--cores", "1", "--configfile", str(my), timeout=300)
    default = run_snakemake(work, "-n", "--cores", "1", timeout=300)
    jobs, default_jobs = _jobs(proc), _jobs(default)
    # the tank study with the main MPC's beta 0.4: its own metrics, the same rules
    assert "results/metrics/tau1_beta0.4.json" in proc.stdout
    assert "results/metrics/tau1_beta0.4.json" not in default.stdout
    assert set(jobs) == set(default_jobs) and jobs["plot_sweep"] == 1
    # an overlay naming an unknown key fails in one line naming it
    bad = _write(tmp_path / "bad.yaml", {"mpc": {"betta": 0.4}})
    proc = run_snakemake(work, "-n", "--cores", "1", "--configfile", str(bad), timeout=300)
    assert proc.returncode != 0
    lines = [ln for ln in (proc.stdout + proc.stderr).splitlines() if "config error" in ln]
    assert len(lines) == 1 and "mpc" in lines[0] and "betta" in lines[0], lines


@pytest.mark.e2e
def test_an_overlay_reruns_exactly_the_jobs_it_changes(quick_study, tmp_path):
    """Over the finished quick study, an overlay changing the falling scenario's end reruns
    that scenario's run and stage 4 (whose context is the study's config), nothing else."""
    work = tmp_path / "work"
    shutil.copytree(quick_study, work, symlinks=True)
    assert _jobs(run_snakemake(work, "-n", "--cores", "1", *QUICK)) == {}
    my = _write(tmp_path / "my.yaml", {"scenarios": {"falling": {"t_end": 30.0}}})
    proc = run_snakemake(work, "-n", "--cores", "1", *QUICK, str(my))
    jobs = _jobs(proc)
    assert jobs.pop("simulate_closed_loop") == 1 and jobs.pop("all") == 1
    assert re.findall(r"wildcards: run=(\S+)", proc.stdout) == ["scenario-falling/main"]
    rules = (ROOT / "workflow/rules/figures.smk").read_text()
    stage4 = re.findall(r"^(?:use rule \w+ as |rule )(\w+)", rules, flags=re.M)
    assert jobs and set(jobs) <= set(stage4) and jobs["tabulate"] == 1
