"""The independent plan check: every planned contraction constraint (shrinking_Rdist) of an
MPC's solution, tested with distances of its own.

The distances are fresh multi-start solves (:class:`ccmpc.geodesic.MultiStartDistance`, the
region-boxed distance at the accurate degree), not the NLP's: a plan the solver reports as
meeting its constraints is checked against what the metric says. The closed loop checks every
solved step without slack (:mod:`ccmpc.simulation.loop`, summary ``plan_check``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from types import SimpleNamespace

import numpy as np

from ccmpc.control.result import MPCResult, Segment
from ccmpc.geodesic import MultiStartDistance, regrid_matrix

__all__ = ["check_plan"]


def check_plan(segments: Sequence[Segment], distances: Sequence[MultiStartDistance],
               res: MPCResult, x_star: np.ndarray, *, energy_floor: float, rtol: float = 1e-3,
               atol_rel: float = 1e-4, starts: int | None = None,
               hints: dict | None = None) -> tuple[int, int, float]:
    """Independent check of every planned contraction constraint (shrinking_Rdist).

    For each planned pair ``(x_j, x_{j+1})`` of segment ``i`` (its first state included),
    with the region-boxed distance ``d_i`` from a fresh multi-start solve of ``distances[i]``
    (``starts`` limits it to the starts of least initial energy), tests
    ``d_i(x_{j+1}) <= sqrt(1 - beta_i) d_i(x_j) (1 + rtol) + atol_rel d_0``.

    ``hints``: ``{(i, k): path}``, paths (any degree) from ``plan_x[k]`` to ``x*`` added,
    re-interpolated, to the starts of segment ``i``'s solve at ``plan_x[k]`` (the multi-start
    alone can miss a minimal path that runs along the region's boundary, and then report a
    violation that is not there). No added start can make a distance smaller than the minimum
    over paths. A plan with ``d_0^2 <= energy_floor`` (at the target) is not checked.

    Returns
    -------
    tuple
        ``(pairs checked, pairs violated, worst d_i(x_{j+1}) / (sqrt(1 - beta_i) d_i(x_j)))``.
    """
    if not res.distance0 > math.sqrt(energy_floor):
        return 0, 0, float("nan")  # no plan to check (or at the target: it stays there)
    d0 = res.distance0
    xs = res.plan_x
    checked = violated = 0
    worst = 0.0
    k = 0
    hints = hints or {}

    def dist_at(i: int, k: int) -> float:
        d = distances[i]
        if (i, k) not in hints:
            return d.distance(xs[k], x_star, k=starts)
        path = np.asarray(hints[(i, k)], float)
        P = regrid_matrix(path.shape[0] - 1, d.degree)
        hint = SimpleNamespace(converged=True, path=P @ path)
        return d.fresh(xs[k], x_star, hint=hint, k=starts).distance

    for i, seg in enumerate(segments):
        rate = float(np.sqrt(1.0 - seg.beta))
        d_prev = dist_at(i, k)
        for _ in range(seg.N):
            d_next = dist_at(i, k + 1)
            checked += 1
            violated += int(d_next > rate * d_prev * (1 + rtol) + atol_rel * d0)
            if d_prev > 0:
                worst = max(worst, d_next / (rate * d_prev))
            d_prev = d_next
            k += 1
    return checked, violated, worst
