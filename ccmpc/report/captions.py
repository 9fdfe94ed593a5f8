"""Every number of a report's captions from its run: a check of a built report.

A caption (``workflow/report/*.rst``) states what a table or figure is and how to read it; the
numbers in its prose come through Jinja from the study's config, tables and run summaries.
:func:`unexplained_numbers` reads a report built by ``snakemake --report``, takes each
caption's prose (its embedded tables and the notes computed from the data left out) and returns
every number that is none of those values, none of :data:`ALLOWED` and not a small integer
(a count or an exponent of a formula). ``python -m ccmpc.report.captions --configfile CFG``
prints one line per such number and exits 1 (``make study`` runs it after the report).
"""

from __future__ import annotations

import argparse
import csv
import html
import json
import re
import sys
from collections.abc import Iterable, Mapping
from pathlib import Path

from ccmpc.study import runs as cr
from ccmpc.study.config import ConfigError, validate, workdir_path
from ccmpc.study.overlay import compose

__all__ = ["ALLOWED", "caption_numbers", "rendered_captions", "study_values",
           "unexplained_numbers"]

ALLOWED = frozenset({
    # the paper's Table I (McCloy, Wei & Bao), quoted as the paper's
    "0.425", "3.106", "7.3", "31",
    # constants of formulas and definitions: the 95th percentile, "0.01 is 1 % more"
    "95", "0.01",
    # an address in a command line
    "127.0.0.1",
    # the code's own constants (tests/test_captions.py checks them against it): the pinned
    # viewer, the plan check's re-solve threshold
    "0.41.0", "1e-4",
})
"""Numbers a caption may write itself: none of them is a measurement of a run."""

SMALL_INTEGER = 20
"""Integers up to this are counts and exponents of formulas (``|u|^2``, ``x1``, "1 %")."""

JINJA = re.compile(r"\{\{.*?\}\}|\{%.*?%\}|\{#.*?#\}", re.S)
_NUMBER = re.compile(r"(?<![\w.^])(?:\d+\.\d+(?:\.\d+)*|\d+(?:e-?\d+)?)(?![\w.])")


def caption_numbers(text: str) -> set[str]:
    """Decimals, and integers above :data:`SMALL_INTEGER`, in a caption source's own text
    (its Jinja expressions removed)."""
    prose = JINJA.sub(" ", text)
    return {tok for tok in (m.group(0) for m in _NUMBER.finditer(prose))
            if "." in tok or "e" in tok or int(tok) > SMALL_INTEGER}


def _leaves(obj, out: set[float]) -> set[float]:
    if isinstance(obj, dict):
        for value in obj.values():
            _leaves(value, out)
    elif isinstance(obj, list):
        for value in obj:
            _leaves(value, out)
    elif isinstance(obj, (int, float)) and not isinstance(obj, bool):
        out.add(float(obj))
    return out


def study_values(config: Mapping, study: str | Path) -> set[float]:
    """Every number of a study's validated config (schema defaults included), its
    ``results/tables/*.csv`` and its runs' ``summary.json``."""
    values = _leaves(dict(config), set())
    values |= _control_period_seconds(config)
    study = Path(study)
    for path in sorted(study.glob(cr.table_file("*"))):
        with path.open(newline="", encoding="utf-8") as handle:
            for row in csv.reader(handle):
                for cell in row:
                    try:
                        values.add(float(cell))
                    except ValueError:
                        pass
    for path in sorted(study.glob(cr.sim_file("**"))):  # every run, ids with slashes too
        _leaves(json.loads(path.read_text(encoding="utf-8")), values)
    return values


def _control_period_seconds(config: Mapping) -> set[float]:
    """The control period ``plant.dt`` in seconds when the process's time unit is another
    (the captions write both: ``0.025 min = 1.5 s``)."""
    from ccmpc.report import specs, units

    ctx = specs.study_context(dict(config))
    per = units.seconds_per_time_unit(units.process_of(ctx))
    return {float(ctx["dt"]) * per} if per is not None else set()


def rendered_captions(report: str | Path) -> dict[str, str]:
    """``{caption prose: first result it describes}`` of a ``snakemake --report`` HTML file
    (its ``results`` object), tables and ``ccmpc-*`` data notes removed."""
    text = Path(report).read_text(encoding="utf-8")
    marker = "var results = {"
    if marker not in text:
        raise ValueError(f"{report}: no results of a Snakemake report in it")
    start = text.index(marker) + len("var results = ")
    results, _ = json.JSONDecoder().raw_decode(text[start:])
    out: dict[str, str] = {}
    for path, record in sorted(results.items()):
        caption = record.get("caption") or ""
        caption = re.sub(r"<table.*?</table>", " ", caption, flags=re.S)
        caption = re.sub(r'<div class="ccmpc-[^"]*".*?</div>', " ", caption, flags=re.S)
        out.setdefault(html.unescape(re.sub(r"<[^>]+>", " ", caption)), path)
    return out


def unexplained_numbers(captions: dict[str, str], values: Iterable[float]) -> dict[str, str]:
    """``{number: result whose caption writes it}`` for each number of the captions' prose
    that is not a study value, not in :data:`ALLOWED` and not a small integer."""
    values = set(values)
    out: dict[str, str] = {}
    for prose, where in captions.items():
        for match in _NUMBER.finditer(prose):
            tok = match.group(0)
            if tok in ALLOWED:
                continue
            if tok.count(".") <= 1:  # a number (a version such as 1.2.3 is none)
                number = float(tok)
                if number in values or (number == int(number)
                                        and abs(number) <= SMALL_INTEGER):
                    continue
            out.setdefault(tok, where)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m ccmpc.report.captions",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--configfile", nargs="*", default=[],
                        help="the study's config files, as given to snakemake")
    parser.add_argument("--report", default="reports/report.html",
                        help="the report, relative to the study's workdir")
    parser.add_argument("--checkout", default=".", help="the workflow's checkout (default: .)")
    args = parser.parse_args(argv)
    checkout = Path(args.checkout)
    try:
        composed, _ = compose(checkout / "config/config.yaml", args.configfile)
        cfg = validate(composed)
        study = Path(workdir_path(cfg, checkout))
        report = study / args.report
        captions = rendered_captions(report)
        found = unexplained_numbers(captions, study_values(cfg, study))
    except (OSError, ValueError, ConfigError) as err:
        print(f"captions: {err}", file=sys.stderr)
        return 2
    for tok, where in sorted(found.items()):
        print(f"captions: {report}: the caption of {where} writes {tok}, a number of none of "
              f"the study's config, tables or run summaries", file=sys.stderr)
    if not found:
        print(f"captions: every number of the {len(captions)} captions of {report} is the "
              f"study's")
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main())
