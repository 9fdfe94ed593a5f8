"""The statuses of the study: one controller step's (:class:`Status`) and each stage artifact's
(:class:`ArtifactStatus`).

Both are ``str`` subclasses: a trajectory column, a table cell or a JSON artifact holds the plain
string, and a string read back compares equal to its member. The step statuses are the MPCs',
the loop's, the audit's and the report's; the artifact statuses are what synthesis, verification
and the closed-loop runs write and what the later stages, the report and the workflow read.
A step solved with its first contraction constraint relaxed to the least violation (phase 1
found no input in ``U`` meeting it) is ``relaxed`` (the trajectory's boolean ``relaxed`` column
says the same); ``acceptable`` is IPOPT's looser convergence, never a relaxation.
"""

from __future__ import annotations

from enum import StrEnum

__all__ = ["FAILED_STATUSES", "NO_NLP", "SUCCESS", "ArtifactStatus", "Status"]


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


class ArtifactStatus(StrEnum):
    """The ``status`` of a stage's artifact; a ``str`` subclass, so the JSON holds its value.

    Attributes
    ----------
    OPTIMAL
        A stage-1 metric certified by sum-of-squares (min:sos): the solver's ``optimal``, the
        only status accepted as a certificate. Any other metric status is the solver's own word
        (``optimal_inaccurate``, ``infeasible``, ``solver_failed``, ...) and is not certified.
    COMPLETED
        A stage-2 verification checked by sampling, or a stage-3 run simulated.
    NOT_VERIFIED
        A stage-2 verification not done: its metric is not certified (``reason`` says why).
    NOT_RUN
        A stage-3 run not simulated: a metric it needs is not certified (``reason`` says why).
    MISSING
        No artifact: the tables' status of a run or metric whose file they were not given.
    """

    OPTIMAL = "optimal"
    COMPLETED = "completed"
    NOT_VERIFIED = "not_verified"
    NOT_RUN = "not_run"
    MISSING = "missing"
