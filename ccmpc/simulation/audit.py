"""The audit of a closed loop, with an independent distance: ``d_{k+1} <= sqrt(1 - beta) d_k``
on the steps where the guarantee of (shrinking_Rdist) applies; the run's summary."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pandas as pd

from ccmpc.control.clock import PARTS
from ccmpc.simulation.columns import (
    NO_NLP,
    NO_SLACK,
    PLAN_EXCESS_TOL,
    SUCCESS,
    input_names,
    state_names,
)

__all__ = [
    "ZERO_TARGET", "audit", "summarise", "target_scale",
]



def audit(
    trajectory: pd.DataFrame, solver: Any, beta: float, rtol: float = 1e-6,
    u_bounds: Any = None, ball_radius: float = 0.0, at_target: float = 1e-5,
) -> dict:
    """Certificate audit of a run with an independent geodesic solver (higher degree).

    Counts the steps ``k`` whose target is unchanged at ``k + 1``, whose solve succeeded with
    the hard constraint (not relaxed, zero slack), and checks
    ``d_{k+1} <= sqrt(1 - beta) d_k (1 + rtol)`` on them.

    A run with no hard constraint, the contraction controller (ctl int taus) alone (status
    ``n/a``), is audited on its steps whose input lies strictly inside ``U`` (``u_bounds``,
    ``m`` pairs): there the closed loop maps the geodesic onto a curve from ``x*_{k+1}`` to
    ``x_{k+1}`` whose length the LMI bounds by ``sqrt(1 - beta) d_k``; a saturated input voids
    that bound, so those steps are counted as ``saturated_steps`` and not audited.
    ``basis`` says which rule was applied.

    With a declared disturbance bound the guarantee is an invariant ball of radius
    ``ball_radius``: steps starting inside it are not eligible; instead ``ball_steps`` counts
    them and ``ball_held_steps`` those whose next distance stays within the radius;
    ``ball_exits`` counts the steps of any status that left the ball (target unchanged).

    ``moving_steps`` counts the steps with the target unchanged that are not already at it
    (``d_k > at_target``, the MPC's at-target distance ``sqrt(energy_floor)``), and
    ``eligible_fraction`` is ``eligible_steps / moving_steps``: the share of the steps that
    matter on which the guarantee was demanded and audited.
    """
    solver.reset()
    names = state_names(trajectory)
    xs = trajectory[names].to_numpy()
    refs = trajectory[[f"ref_{c}" for c in names]].to_numpy()
    d = np.array([solver.distance(a, b) for a, b in zip(xs, refs, strict=True)])
    rate = math.sqrt(1.0 - beta)
    r = float(ball_radius)
    c = _audit_steps(trajectory, d, _interior(trajectory, u_bounds), rate, r, rtol, at_target)
    eligible, moving = c["eligible"], c["moving"]
    return {
        "audit_distance": d.tolist(),
        "eligible_steps": eligible,
        "held_steps": c["held"],
        "audit_fraction": c["held"] / eligible if eligible else float("nan"),
        "relaxed_steps": c["relaxed"],
        "saturated_steps": c["saturated"],
        "basis": "unsaturated steps" if c["unconstrained"] else "hard constraint",
        "worst_ratio": float(c["worst"]) if eligible else float("nan"),
        "required_ratio": rate,
        "ball_radius": r,
        "ball_steps": c["ball"],
        "ball_held_steps": c["ball_held"],
        "ball_exits": _ball_exits(trajectory, d, r, rtol),
        "moving_steps": moving,
        "eligible_fraction": eligible / moving if moving else float("nan"),
        "audit_degree": solver.degree,
        "rtol": rtol,
    }


def _interior(trajectory: pd.DataFrame, u_bounds: Any) -> np.ndarray:
    """Per row, whether its input lies strictly inside ``U`` (all False without bounds)."""
    if u_bounds is None:
        return np.zeros(len(trajectory), bool)
    ub = np.asarray(u_bounds, float)
    margin = 1e-9 * (ub[:, 1] - ub[:, 0])
    U = trajectory[input_names(trajectory)].to_numpy(float)
    return np.all((U > ub[:, 0] + margin) & (U < ub[:, 1] - margin), axis=1)


def _ball_exits(trajectory: pd.DataFrame, d: np.ndarray, r: float, rtol: float) -> int:
    """Steps of any status, the target unchanged, that left the invariant ball of radius
    ``r`` (once inside, the distance stays inside whatever the step's status)."""
    return sum(1 for k in range(len(trajectory) - 1)
               if r > 0 and d[k] < r and d[k + 1] > r * (1 + rtol)
               and trajectory.iloc[k]["target_index"] == trajectory.iloc[k + 1]["target_index"])


def _audit_steps(trajectory: pd.DataFrame, d: np.ndarray, interior: np.ndarray, rate: float,
                 r: float, rtol: float, at_target: float) -> dict:
    """:func:`audit`'s counts over the steps with the target unchanged: moving, eligible and
    held (``d_{k+1} <= sqrt(1 - beta) d_k (1 + rtol)``), relaxed, saturated, in the ball, and
    the worst ratio ``d_{k+1} / d_k``."""
    c = dict.fromkeys(("eligible", "held", "relaxed", "saturated", "unconstrained", "ball",
                       "ball_held", "moving"), 0)
    c["worst"] = -np.inf
    for k in range(len(trajectory) - 1):
        row = trajectory.iloc[k]
        if row["target_index"] != trajectory.iloc[k + 1]["target_index"]:
            continue
        c["moving"] += int(d[k] > at_target)
        if row["status"] == NO_NLP:  # the contraction controller alone: no hard constraint
            c["unconstrained"] += 1
            if not interior[k]:
                c["saturated"] += 1
                continue
        elif row["status"] not in SUCCESS or bool(row["fallback"]):
            continue
        elif bool(row["relaxed"]) or not row["slack"] == 0.0:
            c["relaxed"] += 1
            continue
        if r > 0 and d[k] < r:  # inside the invariant ball: it must stay inside
            c["ball"] += 1
            c["ball_held"] += int(d[k + 1] <= r * (1 + rtol))
            continue
        c["eligible"] += 1
        c["held"] += int(d[k + 1] <= rate * d[k] * (1 + rtol) + 1e-12)
        if d[k] > 0:
            c["worst"] = max(c["worst"], d[k + 1] / d[k])
    return c


ZERO_TARGET = 1e-9
"""A target component counts as zero when ``|x*_i| <= ZERO_TARGET`` times the region's width in
state ``i``; its within-1 % test is then measured against that width (:func:`target_scale`)."""


def target_scale(targets: np.ndarray, region: Any = None) -> np.ndarray:
    """The scale of the within-1 % test, per row and state: ``|x*_i|``, or, for a zero
    component (:data:`ZERO_TARGET`), the region's width ``hi_i - lo_i`` in that state.

    ``targets`` is ``(rows, n)``; ``region`` the ``n`` intervals ``[lo, hi]`` (None: every
    component must be nonzero). Never zero: a zero target without a region is a ``ValueError``.
    """
    size = np.abs(np.asarray(targets, float))
    if region is None:
        zero = size == 0.0
        if np.any(zero):
            i = int(np.argwhere(zero)[0][1])
            raise ValueError(f"summarise: target component x{i + 1} is 0; the within-1 % test "
                             "needs the region's width as its scale (region=)")
        return size
    width = np.diff(np.asarray(region, float), axis=1).ravel()
    return np.where(size <= ZERO_TARGET * width, width, size)


def _intervals(trajectory: pd.DataFrame, err: np.ndarray, scale: np.ndarray,
               dt: float) -> list[dict]:
    """Per target interval: its IAE over its applied steps (left Riemann sum), the final
    error relative to :func:`target_scale`, whether it ends within 1 % and when it settles."""
    names = state_names(trajectory)
    last = len(trajectory) - 1  # the final row: a state, no input applied
    out = []
    for j, grp in trajectory.groupby("target_index"):
        rows = grp.index.to_numpy()
        rel = np.abs(err[rows]) / scale[rows]
        inside = np.all(rel <= 0.01, axis=1)
        # first time after which the states stay within 1 % until the interval ends
        settle = None
        if inside[-1]:
            last_out = np.where(~inside)[0]
            first_in = 0 if last_out.size == 0 else int(last_out[-1]) + 1
            settle = float(grp["t"].iloc[first_in] - grp["t"].iloc[0])
        out.append({
            "target_index": int(j),
            "t_start": float(grp["t"].iloc[0]),
            "target": grp[[f"ref_{c}" for c in names]].iloc[0].tolist(),
            "iae": float(np.abs(err[rows[rows < last]]).sum() * dt),
            "final_rel_error": float(rel[-1].max()),
            "within_1pct_at_end": bool(inside[-1]),
            "settling_time_s": settle,
        })
    return out


def summarise(trajectory: pd.DataFrame, dt: float, cost: Any = None,
              price: Any = None, region: Any = None) -> dict:
    """Statistics of a run: solve times, solved fraction, IAE per target interval, energy.

    ``iae`` is ``sum_i int |x_i - x_i*| dt`` over the states (and ``iae_per_state`` each term),
    the left Riemann sum over the ``T`` applied steps (the final row, where no input is
    applied, is not counted); ``control_energy`` is ``sum |u|^2 dt``; ``economic_cost`` is
    ``sum l(x, u, dt) dt`` with ``cost`` the MPC's economic cost (equal to ``control_energy``
    for the paper's ``||u||^2``). With a ``price``
    (:class:`ccmpc.control.economics.PriceProfile`) each step's term is weighted by its mean
    price ``pbar_k`` over ``[t_k, t_k + dt]``: ``energy_cost = sum pbar_k |u_k|^2 dt``
    (without a price ``energy_cost = control_energy``).
    "Within 1 %" is ``|x_i - x_i*| <= 0.01 s_i`` with the scale ``s`` of :func:`target_scale`
    (``region``: the contraction region's intervals, the scale of a zero target component).
    """
    applied = trajectory.iloc[:-1]
    names = state_names(trajectory)
    refs = trajectory[[f"ref_{c}" for c in names]].to_numpy(float)
    err = trajectory[names].to_numpy(float) - refs
    intervals = _intervals(trajectory, err, target_scale(refs, region), dt)
    st = applied["solve_time_s"].to_numpy(float)
    U = applied[input_names(trajectory)].to_numpy(float)
    X = applied[names].to_numpy(float)
    tk = applied["t"].to_numpy(float)
    pbar = (np.ones(len(tk)) if price is None
            else np.array([price.mean(a, a + dt) for a in tk]))
    energy_cost = float((pbar * (U**2).sum(axis=1)).sum() * dt)
    economic = energy_cost if cost is None else float(
        sum(w * float(cost(x, u, dt)) for w, x, u in zip(pbar, X, U, strict=True)) * dt)
    return {
        "steps": int(len(applied)),
        "solve_time_s": {"mean": float(np.mean(st)), "median": float(np.median(st)),
                         "p95": float(np.percentile(st, 95)), "max": float(np.max(st))},
        "solved_fraction": float(applied["status"].isin(SUCCESS).mean()),
        "fallback_steps": int(applied["fallback"].sum()),
        "relaxed_steps": int(applied["relaxed"].astype(bool).sum()),
        "plan_relaxed_steps": int((applied["plan_slack"].fillna(0) > NO_SLACK).sum()),
        "plan_excess_max": float(np.nanmax(applied["plan_excess"].to_numpy(float), initial=0.0)),
        "plan_check": _plan_check_summary(applied),
        "newton_steps": int(applied["newton"].astype(bool).sum()),
        "resolved_steps": (int(applied["resolved"].astype(bool).sum())
                           if "resolved" in applied else 0),
        "plan_excess_steps": int((applied["plan_excess"].fillna(0) > PLAN_EXCESS_TOL).sum()),
        "status_counts": {str(k): int(v) for k, v in applied["status"].value_counts().items()},
        **_failure_counts(applied),
        **_time_parts(applied),
        "iae": float(sum(i["iae"] for i in intervals)),
        "iae_per_state": [float(v) for v in np.abs(err[:-1]).sum(axis=0) * dt],
        "iae_per_target": intervals,
        "control_energy": float((U**2).sum() * dt),
        "energy_cost": energy_cost,
        "economic_cost": economic,
        "all_targets_within_1pct": bool(all(i["within_1pct_at_end"] for i in intervals)),
    }


def _failure_counts(applied: pd.DataFrame) -> dict:
    """``failed_steps``: steps whose NLP failed (any status but ``solved``, ``acceptable`` and
    ``n/a``), answered by the fallback; ``failures``: those steps by status;
    ``failed_at``: each of them as ``[t, status]``, in time order."""
    failed = ~applied["status"].isin((*SUCCESS, NO_NLP))
    counts = applied.loc[failed, "status"].value_counts()
    rows = applied.loc[failed, ["t", "status"]]
    return {"failed_steps": int(failed.sum()),
            "failures": {str(k): int(counts[k]) for k in sorted(counts.index)},
            "failed_at": [[float(t), str(s)] for t, s in zip(rows["t"], rows["status"],
                                                             strict=True)]}


def _time_parts(applied: pd.DataFrame) -> dict:
    """``time_parts_s``: the mean seconds per step of the solve time and of each of its parts
    (:data:`ccmpc.control.clock.PARTS`, and ``rest``, the time less them) over all steps, the
    warm and the cold ones (with ``steps`` of each); None for a controller that counts none.
    ``cold_steps``: each cold step as ``[t, reason]`` (:class:`ccmpc.control.result.ColdReason`),
    in time order."""
    cols = [f"time_{part}_s" for part in PARTS]
    cold = (applied["cold"].map(lambda v: isinstance(v, str) and v != "").astype(bool)
            if "cold" in applied else pd.Series(False, index=applied.index))
    parts = None
    if set(cols) <= set(applied) and np.isfinite(applied[cols].to_numpy(float)).all():
        def means(rows: pd.DataFrame) -> dict:
            out = {"steps": int(len(rows)), "total": float(rows["solve_time_s"].mean())
                   if len(rows) else 0.0}
            for part, col in zip(PARTS, cols, strict=True):
                out[part] = float(rows[col].mean()) if len(rows) else 0.0
            out["rest"] = out["total"] - sum(out[part] for part in PARTS)
            return out

        parts = {"all": means(applied), "warm": means(applied[~cold]),
                 "cold": means(applied[cold])}
    rows = applied.loc[cold]
    return {"time_parts_s": parts,
            "cold_steps": [[float(t), str(r)] for t, r in zip(rows["t"], rows.get("cold", ()),
                                                              strict=True)]}


def _plan_check_summary(applied: pd.DataFrame) -> dict:
    """Counts of the independent plan check: steps checked (solved, no slack), steps with a
    planned pair violating (shrinking_Rdist), those pairs, the worst planned ratio."""
    v = applied.get("plan_violations", pd.Series(dtype=float)).to_numpy(float)
    r = applied.get("plan_ratio", pd.Series(dtype=float)).to_numpy(float)
    ok = np.isfinite(v)
    return {"checked_steps": int(ok.sum()), "violating_steps": int((v[ok] > 0).sum()),
            "violating_pairs": int(v[ok].sum()),
            "worst_ratio": float(np.nanmax(r)) if np.isfinite(r).any() else None,
            "criterion": "d_i(x_{j+1}) <= sqrt(1 - beta_i) d_i(x_j) (1 + 1e-3) + 1e-4 d_0, "
                         "region-boxed multi-start distance"}
