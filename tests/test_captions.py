"""The report's captions (workflow/report/*.rst) state what a table or figure is and how to read
it: the numbers of a run come from that run (its tables, summaries, config, through Jinja) and
the commentary on a process from its module (``Process.notes``), never from the caption's text.

Checked on the caption sources: every number written outside a Jinja expression is one of the
paper's reported values or a constant of a formula or an address (:data:`ALLOWED`), and no
caption branches on which process it describes. Checked on the rendered report of the session's
quick study (tests/conftest.py ``quick_study``): every number of every caption's prose (the
embedded tables and the notes computed from the data left out) is a value of that study's
config, tables or run summaries.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from study_copy import assert_captions_are_the_studys

from ccmpc.report import captions
from ccmpc.report.captions import ALLOWED
from ccmpc.study import config as cc

ROOT = Path(__file__).resolve().parent.parent
QUICK_REPORT = "reports/report.html"  # the quick study's report (tests/conftest.py)
CAPTIONS = sorted((ROOT / "workflow/report").glob("*.rst"))
_numbers = captions.caption_numbers


def test_the_captions_are_found():
    assert len(CAPTIONS) >= 15
    assert {"baselines.rst", "scenarios.rst", "computation_time.rst"} <= {p.name for p in CAPTIONS}


@pytest.mark.parametrize("caption", CAPTIONS, ids=lambda p: p.name)
def test_a_caption_writes_no_measured_number(caption):
    extra = _numbers(caption.read_text(encoding="utf-8")) - ALLOWED
    assert not extra, f"{caption.name}: numbers a run should produce: {sorted(extra)}"


@pytest.mark.parametrize("caption", CAPTIONS, ids=lambda p: p.name)
def test_a_caption_does_not_branch_on_the_process(caption):
    """No ``lab["model"] == ...`` and no process's registered name in a Jinja expression."""
    text = caption.read_text(encoding="utf-8")
    assert not re.search(r"""\[["']model["']\]\s*(==|!=|in\b)""", text), caption.name
    jinja = " ".join(captions.JINJA.findall(text))
    for name in ("coupled_tanks", "cstr", "quadtank", "oscillator", "heated_body"):
        assert f'"{name}"' not in jinja and f"'{name}'" not in jinja, (caption.name, name)


def test_the_constants_a_caption_quotes_are_the_codes():
    """The rerun-sdk pin in recording.rst is pyproject.toml's; the 1e-4 of scenarios.rst is
    :data:`ccmpc.simulation.columns.PLAN_EXCESS_TOL`."""
    from ccmpc.simulation.columns import PLAN_EXCESS_TOL

    pins = re.findall(r'"rerun-sdk==([\d.]+)"', (ROOT / "pyproject.toml").read_text())
    assert pins and f"rerun-sdk=={pins[0]}" in (ROOT / "workflow/report/recording.rst").read_text()
    assert PLAN_EXCESS_TOL == 1e-4
    assert "steps above 1e-4 are solved again" in (
        ROOT / "workflow/report/scenarios.rst").read_text()


def test_the_check_catches_the_numbers_it_is_for():
    """The old baselines caption's tank failures are flagged; Jinja-made numbers are not."""
    old = ("**The unconstrained MPC's failed steps** (``max_iter``, 4 in the paper's scenario, "
           "at t = 40, 41, 80 and 103 s) ... it needs 213 iterations ... the IAE is 1183.67 cm s")
    assert _numbers(old) - ALLOWED == {"40", "41", "80", "103", "213", "1183.67"}
    assert _numbers("{{ lab['iae_unit'] }} over {{ 1183.67 }} and u^2 of x1 in 1 %") == set()


@pytest.mark.e2e
def test_every_number_of_the_rendered_captions_is_the_studys(quick_study):
    """The quick study's report: each number in a caption's prose is in its validated config,
    tables or summaries (or :data:`ALLOWED`; integers up to 20 are counts of the formulas), by
    the check ``make study`` runs (``python -m ccmpc.report.captions``)."""
    found = captions.rendered_captions(quick_study / QUICK_REPORT)
    assert len(found) >= 15
    cfg = cc.load(quick_study / "config/quick.yaml")
    assert captions.unexplained_numbers(found, captions.study_values(cfg, quick_study)) == {}
    assert_captions_are_the_studys(quick_study, "config/quick.yaml")


def test_the_rendered_check_names_a_number_of_no_run(tmp_path):
    """A caption writing a number that is no value of the study is named, with its result; the
    same number in a table is accepted, as are the allowed constants and small counts."""
    prose = {"failed 3 steps, at t = 80 and 81 s, IAE 1183.56 cm s (0.425 s in the paper)":
             "results/tables/baselines.csv"}
    assert captions.unexplained_numbers(prose, {80.0}) == {
        "81": "results/tables/baselines.csv", "1183.56": "results/tables/baselines.csv"}
    assert captions.unexplained_numbers(prose, {80.0, 81.0, 1183.56}) == {}
    assert captions.unexplained_numbers({"viewer 0.41.0, 1.2.3": "x"}, set()) == {"1.2.3": "x"}


def test_the_control_period_in_seconds_is_a_study_value(tmp_path):
    """A process timed in minutes (the CSTR): the captions write ``plant.dt`` in minutes and in
    seconds, both values of the study; a process timed in seconds adds nothing."""
    cstr = cc.load(ROOT / "config" / "cstr_quick.yaml")
    assert {cstr["plant"]["dt"], cstr["plant"]["dt"] * 60} <= captions.study_values(cstr, tmp_path)
    tanks = cc.load(ROOT / "config" / "quick.yaml")
    assert captions._control_period_seconds(tanks) == {tanks["plant"]["dt"]}
