"""IPOPT's return status as a controller step's :class:`~ccmpc.status.Status` (the step
statuses and their groups live in :mod:`ccmpc.status`)."""

from __future__ import annotations

from ccmpc.status import Status

__all__ = ["from_ipopt"]

_IPOPT = {
    "Solve_Succeeded": Status.SOLVED,
    "Solved_To_Acceptable_Level": Status.ACCEPTABLE,
    "Infeasible_Problem_Detected": Status.INFEASIBLE,
    "Maximum_Iterations_Exceeded": Status.MAX_ITER,
}


def from_ipopt(stats: dict) -> Status:
    """The :class:`~ccmpc.status.Status` of an IPOPT solve from CasADi's ``solver.stats()``."""
    return _IPOPT.get(stats.get("return_status", ""), Status.SOLVER_FAILED)
