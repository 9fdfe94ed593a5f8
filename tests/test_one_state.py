"""One state (``n = 1``) in the presentation layer: the fixes the heated body's study needed.

The process is config/processes/heated_body.py (``T`` in K, ``P`` in W, time in s), imported as
``plant.module`` names it; the two-state outputs these fixes touch stay as they were.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from rerun_browser import blueprint_layout, outline
from test_record import _read, _static, _temporal

from ccmpc.processes import make_process
from ccmpc.report import html
from ccmpc.report import recording as record

ROOT = Path(__file__).resolve().parent.parent
MODULE = str(ROOT / "config/processes/heated_body.py")
PLAN_T = np.array([0.0, 1.0, 2.0, 12.0])  # tau_1 = 1 s x 2, tau_2 = 10 s x 1


@pytest.fixture(scope="module")
def body():
    return make_process("heated_body", {}, "euler", MODULE)


def _one_state_run(body, steps: int = 12) -> tuple[pd.DataFrame, dict, dict]:
    """A heated-body run laid out like a simulation's: T approaches 500 K from 420 K, then the
    final state (no input, no plan)."""
    t = np.arange(steps + 1, dtype=float)
    ref = np.full(steps + 1, 500.0)
    T = ref - 80.0 * 0.9 ** t
    P = 60.0 + 40.0 * 0.9 ** t
    P[-1] = np.nan
    d = np.abs(T - ref)
    traj = pd.DataFrame({
        "t": t, "x1": T, "ref_x1": ref, "u": P, "status": ["solved"] * steps + ["n/a"],
        "solve_time_s": np.full(steps + 1, 2e-3), "iterations": np.full(steps + 1, 5),
        "distance": d, "envelope": d[0] * np.sqrt(0.96) ** t, "slack": np.zeros(steps + 1),
        "fallback": np.zeros(steps + 1, bool)})
    plan_x = np.stack([(T[k] + (ref[k] - T[k]) * (1 - 0.9 ** PLAN_T))[:, None]
                       for k in range(steps)])  # (steps, 4, 1)
    plans = {"plan_t": PLAN_T, "plan_x": plan_x, "plan_u": np.repeat(P[:steps, None], 3, 1)}
    meta = {"run_id": "main", "controller": "mpc", "beta": 0.04, "x_bounds": [[300.0, 800.0]],
            "u_bounds": [[0.0, 200.0]], "config": {}, "process": body.describe()}
    return traj, plans, meta


def test_recording_of_one_state_titles_its_view_by_the_state(body, tmp_path):
    """The one state's view is "Body temperature T vs targets [K]" (its label and name, as a
    process with states of different units has per state), not "States T"; its plan view and
    axes are the state's own, in K from the state bounds."""
    traj, plans, meta = _one_state_run(body)
    path = tmp_path / "one.rrd"
    record.write_recording(path, traj, plans, meta)
    left, right = (column[2] for column in outline(blueprint_layout(path))[2])
    assert left[:2] == ["Body temperature T vs targets [K]", "Heating power P [W]"]
    assert right[:2] == ["Plan: T (time ahead [s], K)", "Plan: P (time ahead [s], W)"]
    _, chunks = _read(path)
    (labels,) = _static(chunks, "plan/guides_x1", "LineStrips2D:labels")
    assert labels == ["300 K", "800 K", "now", "+1 s", "+2 s", "+12 s"]
    assert "plan/guides" not in chunks
    assert _static(chunks, "states/x1", "SeriesLines:names") == [["T [K]"]]
    t, values = _temporal(chunks, "states/x1", "Scalars:scalars")
    np.testing.assert_array_equal(t, traj["t"])  # seconds: the duration timeline is exact
    np.testing.assert_array_equal(np.ravel(values), traj["x1"])  # the values as given


def test_process_introduction_counts_one_state_in_the_singular(body):
    """The report's process paragraph says "1 state: T (...)", and still "2 states" for two."""
    one = html.process_html({"process": body.describe()})
    assert "<p>1 state: T (body temperature, K); 1 input: P (heating power, W); time in s.</p>" \
        in one
    two = {**body.describe(), "n": 2, "states": [{"name": "x1", "label": "upper tank level",
                                                  "unit": "cm"},
                                                 {"name": "x2", "label": "lower tank level",
                                                  "unit": "cm"}]}
    assert "<p>2 states: x1 (upper tank level, cm), x2 (lower tank level, cm); 1 input" \
        in html.process_html({"process": two})
