"""The MPCs' data types: a segment of the non-uniform horizon and the result of one solve."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

import numpy as np

from ccmpc.status import SUCCESS, Status

__all__ = ["ColdReason", "MPCResult", "Segment"]


class ColdReason(StrEnum):
    """Why a step of the implicit MPC is cold: not the verified Newton step from the last
    solution but phase 1 and the NLP solver (``MPCResult.cold``; a warm step has ``""``)."""

    NO_SOLUTION = "no last solution"  # the first step, or after a failed one
    SLACK = "the last plan used slack"  # solved with a planned constraint's slack: no warm start
    AT_TARGET = "after a step at the target"  # no plan was solved there
    NEW_TARGET = "new target"
    AFTER_RELAXED = "after a relaxed step"  # phase 1 first: the next is most often relaxed too
    NOT_VERIFIED = "warm Newton step not verified"
    RESOLVE = "solved again: a longer geodesic in the plan"  # the closed loop's re-solve


@dataclass(frozen=True)
class Segment:
    """One segment of the non-uniform horizon (multi_stage_state): ``N`` steps of ``tau``.

    Attributes
    ----------
    tau : float
        The segment's sampling interval ``tau_i``.
    N : int
        Its number of steps ``N_i``.
    beta : float
        Its contraction rate ``beta_i``.
    metric : object or None
        Its metric (``M_casadi(x)`` -> ``n x n`` CasADi matrix); None without constraints.
    """

    tau: float
    N: int
    beta: float
    metric: Any = None


@dataclass
class MPCResult:
    """Outcome of one MPC solve at a sampling instant.

    Attributes
    ----------
    u : numpy.ndarray
        ``(m,)`` first input, clipped to ``U``; NaN-free only when :attr:`success`.
    status : str
        A :class:`~ccmpc.status.Status` value (stored as its plain string).
    solve_time_s : float
        Wall time of the solve.
    iterations : int
        Solver iterations in all (IPOPT and Newton).
    cost : float
        The NLP's optimal cost (NaN without a solution).
    slack : numpy.ndarray
        Relative slacks of the constraints after the first step.
    distance0 : float
        ``d_1(x_k, x*)`` at the measured state (NaN without constraints).
    distance1 : float
        The predicted ``d_1`` after the first step (NaN without constraints).
    plan_t, plan_x, plan_u : numpy.ndarray
        Times of the predicted states relative to now ``(N + 1,)``, the predicted states
        ``(N + 1, n)`` and inputs ``(N, m)``.
    relaxed : bool
        The first-step constraint was relaxed to the least violation (phase 1 found none in
        ``U`` meeting it).
    newton : bool
        Solved by the verified Newton step (:mod:`ccmpc.control.kkt`), not by IPOPT.
    margin : dict or None
        With the model-error margin: ``gamma_x``, ``gamma_u`` of the step, the bound ``a`` of
        the tightened constraint and the input's term ``Gamma_u |u - u*|``.
    time_parts : dict or None
        Seconds of the solve by part (:data:`ccmpc.control.clock.PARTS`: distance
        evaluations, linear algebra, the NLP solver); None where the controller counts none.
    cold : str
        A :class:`ColdReason` value for a cold step, ``""`` for a warm one.
    """

    u: np.ndarray
    status: str
    solve_time_s: float
    iterations: int
    cost: float
    slack: np.ndarray
    distance0: float
    distance1: float
    plan_t: np.ndarray
    plan_x: np.ndarray
    plan_u: np.ndarray
    relaxed: bool = False
    newton: bool = False
    margin: dict | None = None
    time_parts: dict | None = None
    cold: str = ""
    _rhs0: float = field(default=0.0, repr=False)

    def __post_init__(self) -> None:
        self.status = Status(self.status).value  # a plain string in the trajectory

    @property
    def success(self) -> bool:
        """Whether the solve gave a usable plan (``solved`` or ``acceptable``)."""
        return self.status in SUCCESS

    @property
    def first_slack(self) -> float:
        """Violation of the first step's contraction constraint in distance units (values
        below ``1e-7 d_0``, within the solver's relative constraint tolerance, count as 0)."""
        if not np.isfinite(self.distance1):
            return 0.0
        v = self.distance1 - float(np.sqrt(max(0.0, self._rhs0)))
        return v if v > 1e-7 * self.distance0 + 1e-12 else 0.0
