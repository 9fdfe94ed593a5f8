"""The trajectory table of a closed loop: its columns (the step statuses it records are
:mod:`ccmpc.status`'s)."""

from __future__ import annotations

import pandas as pd

from ccmpc.control.clock import PARTS
from ccmpc.status import FAILED_STATUSES, NO_NLP, SUCCESS

__all__ = [  # the step statuses are ccmpc.status's, named here for the loop and audit
    "COLUMNS", "FAILED_STATUSES", "NO_NLP", "NO_SLACK", "PLAN_EXCESS_TOL", "SOLVER_COLUMNS",
    "SUCCESS", "input_columns", "input_names", "state_columns", "state_names",
    "trajectory_columns",
]

NO_SLACK = 1e-8
"""A step counts as solved without slack (its plan is checked) when every relative slack of the
planned constraints is at most this (IPOPT leaves ~1e-9 on an inactive bound; Newton 0)."""

PLAN_EXCESS_TOL = 1e-4
"""A step whose plan's right-hand-side distances exceed the independent minimal ones by more
than this (relative, ``plan_excess``) is solved again (``resolved``)."""

SOLVER_COLUMNS = [
    "status",
    "solve_time_s",
    "iterations",
    "distance",
    "envelope",
    "slack",
    "relaxed",
    "plan_slack",
    "plan_excess",
    "plan_violations",
    "plan_ratio",
    "newton",
    "resolved",
    "fallback",
    "target_index",
    "cold",
    *[f"time_{part}_s" for part in PARTS],
]
"""Each step's solver fields; ``cold`` is why a step was cold (``""`` when warm) and
``time_<part>_s`` its solve time's parts (:data:`ccmpc.control.clock.PARTS`; NaN where the
controller counts none), the rest of ``solve_time_s`` being model evaluations and Python."""


def state_columns(n: int) -> list[str]:
    """``x1 .. xn``: the state columns of a trajectory table."""
    return [f"x{i + 1}" for i in range(n)]


def input_columns(m: int) -> list[str]:
    """``u`` for one input, else ``u1 .. um``."""
    return ["u"] if m == 1 else [f"u{i + 1}" for i in range(m)]


def trajectory_columns(n: int = 2, m: int = 1) -> list[str]:
    """Columns of a trajectory: ``t, x1..xn, ref_x1..ref_xn, u (or u1..um)``, solver fields."""
    xs = state_columns(n)
    return ["t", *xs, *[f"ref_{c}" for c in xs], *input_columns(m), *SOLVER_COLUMNS]


def state_names(trajectory: pd.DataFrame) -> list[str]:
    n = 0
    while f"x{n + 1}" in trajectory.columns:
        n += 1
    return state_columns(n)


def input_names(trajectory: pd.DataFrame) -> list[str]:
    if "u" in trajectory.columns:
        return ["u"]
    m = 0
    while f"u{m + 1}" in trajectory.columns:
        m += 1
    return input_columns(m) if m else []


COLUMNS = trajectory_columns(2, 1)
"""The columns of a two-state, one-input process (the coupled tanks, the CSTR)."""
