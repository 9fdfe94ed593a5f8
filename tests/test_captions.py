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

import csv
import html
import json
import re
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parent.parent
QUICK_REPORT = "reports/report.html"  # the quick study's report (tests/conftest.py)
CAPTIONS = sorted((ROOT / "workflow/report").glob("*.rst"))

ALLOWED = {
    # the paper's Table I (McCloy, Wei & Bao), quoted as the paper's
    "0.425", "3.106", "7.3", "31",
    # constants of formulas and definitions: the 95th percentile, "0.01 is 1 % more", 1e-3 ...
    "95", "0.01",
    # an address in a command line
    "127.0.0.1",
    # the code's own constants, checked against it below: the pinned viewer, the plan check's
    # re-solve threshold
    "0.41.0", "1e-4",
}
"""Numbers a caption may write itself: none of them is a measurement of a run."""

_JINJA = re.compile(r"\{\{.*?\}\}|\{%.*?%\}|\{#.*?#\}", re.S)
_NUMBER = re.compile(r"(?<![\w.^])(?:\d+\.\d+(?:\.\d+)*|\d+(?:e-?\d+)?)(?![\w.])")


def _numbers(text: str) -> set[str]:
    """Decimals, and integers above 20, written in the caption's own text (Jinja removed;
    small integers are counts and exponents of formulas: ``|u|^2``, ``x1``, "1 %")."""
    prose = _JINJA.sub(" ", text)
    found = set()
    for m in _NUMBER.finditer(prose):
        tok = m.group(0)
        if "." in tok or "e" in tok or int(tok) > 20:
            found.add(tok)
    return found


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
    jinja = " ".join(_JINJA.findall(text))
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


def _leaves(obj, out: set[float]) -> set[float]:
    if isinstance(obj, dict):
        for v in obj.values():
            _leaves(v, out)
    elif isinstance(obj, list):
        for v in obj:
            _leaves(v, out)
    elif isinstance(obj, (int, float)) and not isinstance(obj, bool):
        out.add(float(obj))
    return out


def _rendered_captions(report: Path) -> dict[str, str]:
    """``{caption prose: first file it describes}`` from a Snakemake report's ``results``."""
    text = report.read_text(encoding="utf-8")
    start = text.index("var results = {") + len("var results = ")
    results, _ = json.JSONDecoder().raw_decode(text[start:])
    out: dict[str, str] = {}
    for path, rec in sorted(results.items()):
        cap = rec.get("caption") or ""
        cap = re.sub(r"<table.*?</table>", " ", cap, flags=re.S)  # the tables: data
        cap = re.sub(r'<div class="ccmpc-[^"]*".*?</div>', " ", cap, flags=re.S)  # data notes
        out.setdefault(html.unescape(re.sub(r"<[^>]+>", " ", cap)), path)
    return out


@pytest.mark.e2e
def test_every_number_of_the_rendered_captions_is_the_studys(quick_study):
    """The quick study's report: each number in a caption's prose is in its config, tables or
    summaries (or :data:`ALLOWED`; integers up to 20 are counts of the formulas)."""
    values = _leaves(yaml.safe_load((quick_study / "config/quick.yaml").read_text()), set())
    for path in (quick_study / "results/tables").glob("*.csv"):
        with path.open(newline="") as handle:
            for row in csv.reader(handle):
                for cell in row:
                    try:
                        values.add(float(cell))
                    except ValueError:
                        pass
    for path in (quick_study / "results/sims").rglob("summary.json"):
        _leaves(json.loads(path.read_text()), values)
    captions = _rendered_captions(quick_study / QUICK_REPORT)
    assert len(captions) >= 15
    unexplained = {}
    for prose, where in captions.items():
        for m in _NUMBER.finditer(prose):
            tok = m.group(0)
            if tok in ALLOWED or float(tok) in values or (
                    float(tok) == int(float(tok)) and abs(float(tok)) <= 20):
                continue
            unexplained.setdefault(tok, where)
    assert not unexplained, unexplained
