"""Stage 2: sampling-based verification of a stage-1 metric on the *true* model, any process.

Synthesis (:mod:`ccmpc.synthesis.dccm`) certifies a metric on a polynomial model of the process.
Stage 2 checks the certificate where it is used: on the process model itself
(:class:`ccmpc.processes.base.Process`, its Euler or RK4 discretisation), at many sampled points,
and checks the property the MPC relies on, the feasibility of the contraction constraint
(shrinking_Rdist) with ``u`` in ``U``. A sample that passes is evidence, one that fails a
counterexample.

* :mod:`ccmpc.verify.lmi`: the LMI (tractable_con) and the metric bounds ``m_lo <= M <= m_hi``
  at grid and random points of ``region x U`` (:func:`check_lmi`);
* :mod:`ccmpc.verify.feasibility`: ``min_{u in U} d(F(x, u), x*)`` on pairs ``(x, x*)``, and the
  contraction controller (ctl int taus) (:func:`check_feasibility`); the search over ``m >= 2``
  inputs is :mod:`ccmpc.verify.input_search`;
* this module: :class:`Settings`, :func:`verify` (both checks, the verdict and the findings).
  The figure is :mod:`ccmpc.report.verification_figure`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from ccmpc import codegen
from ccmpc.geodesic import (
    DEFAULT_DEGREE,
    BoxGeodesicSolver,
    MultiStartDistance,
    make_geodesic_solver,
    multistart_solve,
)
from ccmpc.processes.base import Process
from ccmpc.verify.common import as_box, batch_dynamics
from ccmpc.verify.feasibility import (
    BOOLEAN_COLUMNS,
    PAIR_COLUMNS,
    FeasibilityResult,
    NextDistance,
    admissible_inputs,
    check_feasibility,
    default_controller,
    input_names,
    minimise_next_distance,
    pair_columns,
    pairs_frame,
    sample_pairs,
)
from ccmpc.verify.input_search import (
    InputPolytope,
    admissible_polytope,
    minimise_over_box,
    minimise_over_polytope,
)
from ccmpc.verify.lmi import (
    LMIResult,
    MetricBatch,
    check_grid_size,
    check_lmi,
    grid_axes,
    lmi_min_eigenvalues,
    numpy_casadi_discrepancy,
    omega,
    sample_lmi_points,
)

__all__ = [
    "BOOLEAN_COLUMNS", "MARGIN_RTOL", "PAIR_COLUMNS", "BoxGeodesicSolver", "FeasibilityResult",
    "InputPolytope", "LMIResult", "MetricBatch", "MultiStartDistance", "NextDistance",
    "Settings", "admissible_inputs", "admissible_polytope", "as_box", "batch_dynamics",
    "check_dimensions", "check_feasibility", "check_grid_size", "check_lmi",
    "default_controller", "findings", "grid_axes", "input_names", "lmi_min_eigenvalues",
    "make_geodesic_solver", "minimise_next_distance", "minimise_over_box",
    "minimise_over_polytope", "multistart_solve", "numpy_casadi_discrepancy", "omega",
    "pair_columns", "pairs_frame", "sample_lmi_points", "sample_pairs", "verdict", "verify",
]

MARGIN_RTOL = 1e-3
"""``Omega >= r I`` is judged up to this relative accuracy of the SOS certificate."""


@dataclass(frozen=True)
class Settings:
    """Sample sizes and tolerances of a verification run.

    ``grid``, ``random``, ``pairs``, ``u_grid``, ``seed`` come from the config's
    ``verification`` section; the rest are fixed defaults of stage 2.
    """

    grid: int = 80
    random: int = 4000
    pairs: int = 2000
    u_grid: int = 401
    seed: int = 0
    lmi_inputs: int = 5  # inputs per grid state in the LMI check (uniform over U, bounds incl.)
    geodesic_degree: int = DEFAULT_DEGREE
    check_pairs: int = 3  # worst-margin pairs (and as many random) re-searched on the u grid
    check_degree: int = 16  # geodesic degree of the geodesic check
    check_geodesic_pairs: int = 40  # random pairs (plus the worst) of the geodesic check
    geodesic_box: str = "region"  # "region": paths in the region (as the MPC); "none": free
    confirm: bool = False  # re-solve fresh (multi-start) at each pair's minimiser
    max_iter: int = 20  # Newton iterations of the u search per pair
    feasibility_tol: float = 1e-9  # relative slack in deciding d+ <= sqrt(1 - beta) d

    @classmethod
    def from_config(cls, verification: dict | None, **overrides: Any) -> Settings:
        """Settings from the config's ``verification`` mapping (missing keys: defaults)."""
        keys = ("grid", "random", "pairs", "u_grid", "seed")
        values = {k: int(v) for k, v in (verification or {}).items() if k in keys}
        return cls(**{**values, **overrides})


def check_dimensions(metric: Any, process: Process) -> None:
    """One-line ``ValueError`` (naming the artifact) if the metric's ``n``, ``m`` are not the
    process's."""
    for key in ("n", "m"):
        have = getattr(metric, key, None)
        if have is not None and have != getattr(process, key):
            src = getattr(metric, "source", "metric")
            raise ValueError(f"{src}: the metric has {key} = {have}, the process "
                             f"{process.name} has {key} = {getattr(process, key)}")


def verdict(lmi: LMIResult, feas: FeasibilityResult) -> dict:
    """Pass/fail of each claim; ``paper_claim_holds``: (tractable_con) holds at every sample
    and (shrinking_Rdist) is feasible at every pair."""
    ctrl, sb = feas.controller, feas.state_bounds
    out = {
        "lmi_holds": lmi.fraction_pd == 1.0,
        "lmi_margin_holds": lmi.min_eig >= (1 - MARGIN_RTOL) * lmi.margin,
        "lmi_margin_rtol": MARGIN_RTOL,
        "bounds_hold": lmi.bounds["fraction_ok"] == 1.0,
        "constraint_always_feasible": feas.fraction_feasible == 1.0,
        "constraint_always_feasible_in_X": (sb["fraction_feasible_in_X"] == 1.0
                                            if sb["computed"] else None),
        "controller_always_feasible": (ctrl["fraction_feasible"] == 1.0
                                       if ctrl["available"] else None),
        "unsaturated_controller_always_feasible": (
            ctrl["fraction_unsaturated_law_feasible"] == 1.0 if ctrl["available"] else None),
    }
    out["paper_claim_holds"] = bool(out["lmi_holds"] and out["constraint_always_feasible"])
    return out


def _with_unit(value: float, unit: str) -> str:
    return f"{value:.3g} {unit}" if unit else f"{value:.3g}"


def _nearest_text(feas: FeasibilityResult, process: Process) -> str:
    """How close to its target the nearest infeasible pair is, in the states' units."""
    near = feas.infeasible_nearest
    if not near["n_infeasible"]:
        return ""
    units = [s.unit for s in process.states]
    text = f"; the nearest infeasible pair is at d = {near['min_d']:.3g} "
    if len(set(units)) == 1:
        return text + f"(|x - x*| = {_with_unit(near['min_euclidean'], units[0])})"
    P = feas.pairs
    bad = P["feasible"] == 0
    parts = [_with_unit(np.abs(P[f"x{i + 1}"] - P[f"xs{i + 1}"])[bad].min(), unit)
             for i, unit in enumerate(units)]
    return text + f"(least |x_i - x*_i|: {', '.join(parts)})"


def findings(lmi: LMIResult, feas: FeasibilityResult, process: Process) -> list[str]:
    """The verification's results in sentences (the JSON's ``findings``)."""
    out = [
        f"LMI (tractable_con) on the true {process.discretisation} model: Omega > 0 at "
        f"{100 * lmi.fraction_pd:.2f}% of {lmi.n_points} points of region x U, min eig "
        f"{lmi.min_eig:.3g} (imposed margin {lmi.margin:.3g}); x+ leaves the region at "
        f"{100 * lmi.fraction_next_outside_region:.1f}% of them",
        f"metric bounds: eig M in [{lmi.bounds['min_eig_M']:.4g}, "
        f"{lmi.bounds['max_eig_M']:.4g}] against the claimed [{lmi.bounds['m_lo_claimed']}, "
        f"{lmi.bounds['m_hi_claimed']}]",
        f"(shrinking_Rdist) feasible with u in U at {100 * feas.fraction_feasible:.1f}% of "
        f"{feas.n_pairs} pairs (x, x*); worst margin {feas.worst_margin:.3g}"
        + _nearest_text(feas, process),
    ]
    sb, ctrl = feas.state_bounds, feas.controller
    if sb["computed"]:
        out.append(
            f"with x+ also kept in X: feasible at {100 * sb['fraction_feasible_in_X']:.1f}%; at "
            f"{100 * (1 - sb['fraction_admissible']):.1f}% of pairs x+ leaves X for every u in U")
    if ctrl["available"]:
        leaves = ctrl["fraction_geodesic_leaves_region"] or 0.0
        out.append(
            f"saturated contraction controller (ctl int taus) satisfies the constraint at "
            f"{100 * ctrl['fraction_feasible']:.1f}% (saturated at "
            f"{100 * ctrl['fraction_saturated']:.1f}%); unsaturated law at "
            f"{100 * ctrl['fraction_unsaturated_law_feasible']:.1f}%; its geodesic (region-"
            f"boxed unless geodesic_box is none) leaves the region at {100 * leaves:.1f}%")
    return out


def verify(metric: Any, process: Process, region: Any, x_bounds: Any, u_bounds: Any,
           settings: Settings, controller: Any = "auto") -> dict:
    """Run :func:`check_lmi` and :func:`check_feasibility` on ``process``.

    Returns ``{lmi: LMIResult, feasibility: FeasibilityResult, verdict: dict, findings: list,
    time_s: {lmi, feasibility, total}, compiled: {compiled, compiled_reason}}``, the last
    whether the distances' CasADi functions ran compiled to C, and why not
    (:func:`ccmpc.codegen.record_summary`: the same numbers in CasADi's virtual machine, only
    slower). Raises ``ValueError`` (one line) when the metric's dimensions are not the
    process's.
    """
    check_dimensions(metric, process)
    t0 = time.perf_counter()
    with codegen.recording() as record:
        lmi = check_lmi(metric, process, region, u_bounds, settings)
        t1 = time.perf_counter()
        feas = check_feasibility(metric, process, region, u_bounds, settings,
                                 x_bounds=x_bounds, controller=controller)
    t2 = time.perf_counter()
    return {"lmi": lmi, "feasibility": feas, "verdict": verdict(lmi, feas),
            "findings": findings(lmi, feas, process),
            "time_s": {"lmi": t1 - t0, "feasibility": t2 - t1, "total": t2 - t0},
            "compiled": codegen.record_summary(record)}

