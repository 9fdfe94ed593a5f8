"""The status of one controller step: one enum for the MPCs, the loop, the audit and the report.

A step solved with its first contraction constraint relaxed to the least violation (phase 1
found no input in ``U`` meeting it) is ``relaxed`` (the trajectory's boolean ``relaxed`` column
says the same); ``acceptable`` is IPOPT's looser convergence, never a relaxation.
"""

from __future__ import annotations

from enum import StrEnum

__all__ = ["FAILED_STATUSES", "NO_NLP", "SUCCESS", "Status", "from_ipopt"]


class Status(StrEnum):
    """Outcome of a controller step; a ``str`` subclass, so its value is the column's string.

    Attributes
    ----------
    SOLVED
        Converged (IPOPT ``Solve_Succeeded``, or a verified Newton step, or at the target).
    RELAXED
        Solved with the first step's contraction constraint relaxed to the least violation
        achievable with ``u`` in ``U`` (phase 1 of the implicit MPC).
    ACCEPTABLE
        A looser convergence: IPOPT's acceptable tolerances, or (implicit MPC) IPOPT's point
        feasible on the true problem but not verified by the Newton check.
    INFEASIBLE
        Locally infeasible (e.g. a state bound).
    MAX_ITER
        IPOPT's iteration limit.
    SOLVER_FAILED
        Anything else: restoration failure, NaN, exception, an infeasible final point.
    GEODESIC_FAILED
        A distance of the step did not converge or was not finite: no constraint is trusted.
    NO_NLP
        The step solved no NLP (the contraction controller alone); not a failure.
    """

    SOLVED = "solved"
    RELAXED = "relaxed"
    ACCEPTABLE = "acceptable"
    INFEASIBLE = "infeasible"
    MAX_ITER = "max_iter"
    SOLVER_FAILED = "solver_failed"
    GEODESIC_FAILED = "geodesic_failed"
    NO_NLP = "n/a"


NO_NLP = Status.NO_NLP.value
"""The status string of a step that solves no NLP (the contraction controller alone)."""

SUCCESS = (Status.SOLVED.value, Status.RELAXED.value, Status.ACCEPTABLE.value)
"""The status strings of a step whose NLP gave a usable plan."""

FAILED_STATUSES = (Status.INFEASIBLE.value, Status.MAX_ITER.value, Status.SOLVER_FAILED.value,
                   Status.GEODESIC_FAILED.value)
"""The status strings of a failed step: no usable plan, the fallback acted."""

_IPOPT = {
    "Solve_Succeeded": Status.SOLVED,
    "Solved_To_Acceptable_Level": Status.ACCEPTABLE,
    "Infeasible_Problem_Detected": Status.INFEASIBLE,
    "Maximum_Iterations_Exceeded": Status.MAX_ITER,
}


def from_ipopt(stats: dict) -> Status:
    """The :class:`Status` of an IPOPT solve from CasADi's ``solver.stats()``."""
    return _IPOPT.get(stats.get("return_status", ""), Status.SOLVER_FAILED)
