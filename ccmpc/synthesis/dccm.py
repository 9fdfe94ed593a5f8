"""Stage 1: SOS synthesis of a discrete-time control contraction metric per timescale ``tau``.

Corollary (cc_tractable): ``M = W^-1`` and ``K = L W^-1`` make the differential closed loop
contract at rate ``beta`` if, on the contraction region,

    Omega(x) = [[W(x+), A W + B L], [(A W + B L)^T, (1 - beta) W]] > 0      (tractable_con)

with ``x+`` the model's next state. :func:`synthesise` certifies (tractable_con) by a
sum-of-squares programme in the spirit of (min:sos), for any process, from its polynomial route
(:meth:`ccmpc.processes.base.Process.sos_route`, Euler model), and the result is the artifact
that :mod:`ccmpc.synthesis.metric` loads. The programme:

* ``W = W(w)`` of the states ``w`` that ``u`` does not move in one step, so ``W(x+)`` is free of
  ``u`` and the programme has no ``u`` (no such states: ``W`` constant, its bounds plain LMIs,
  ``W_degree`` immaterial); ``L`` polynomial of degree ``L_degree``, or
  ``Lt(z) / (a b)`` (``L_form: rational``).
* The congruence ``T = diag(a I, b I)`` of the route makes ``T (Omega - r I) T`` polynomial; it is
  imposed matrix-SOS on the box by Putinar multipliers, so ``Omega >= r I`` with margin ``r``.
  ``w_lo I <= W <= w_hi I`` on the region bounds ``M``; every variable is scaled to ``[-1, 1]``.
* Objectives (``synthesis.objective``): ``condition_number`` minimises ``w_hi`` (``cond W <=
  w_hi / w_lo``); ``L_norm`` minimises ``t`` with ``K W K^T <= t``. The optimum is followed by a
  feasibility solve with the objective relaxed (``polish``) for an interior point;
  ``fallback_degrees`` retries larger degrees when no certificate is found.
* Before the programme, the route is checked against the process's own Euler step and
  Jacobian at sampled points (:func:`ccmpc.synthesis.route_check.check_route`): a route that
  disagrees beyond its declared error stops synthesis (``ValueError``), and the check's worst
  deviations are in the artifact (``route_check``).
* The certificate's numerical error (:meth:`ccmpc.synthesis.sos.SOSProgram.solve`, ``slack``) is
  subtracted: ``margin.certified = r - slack / min(a, b)^2`` must stay positive. A route that
  approximates the model certifies the polynomial model; its error is in the artifact.

A failure (infeasible, inaccurate, solver exception) is a status in the artifact, never an
exception; only invalid inputs (config, a non-Euler model, a route that disagrees with its
process) raise ``ValueError``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np
from scipy.optimize import minimize_scalar

from ccmpc import __version__
from ccmpc.polynomial import BoxScaling, Poly, PolyMat, monomials
from ccmpc.processes.base import SOSRoute
from ccmpc.status import ArtifactStatus
from ccmpc.synthesis.metric import SCHEMA_VERSION, Metric, load, write
from ccmpc.synthesis.route_check import check_route
from ccmpc.synthesis.sos import SOSProgram, SOSResult

__all__ = ["MAX_CHECK_POINTS", "SCHEMA_VERSION", "Metric", "SynthesisSettings",
           "check_grid_size", "load", "omega_min_eig", "synthesise", "write"]

OBJECTIVES = ("condition_number", "L_norm")
L_FORMS = ("polynomial", "rational")
BASES = ("newton", "full")
POLISH = ("needed", "always", "never")
_INFEASIBLE = ("infeasible", "infeasible_inaccurate", "unbounded", "unbounded_inaccurate")
# --------------------------------------------------------------------------------------------
# settings
# --------------------------------------------------------------------------------------------
MAX_CHECK_POINTS = 2_000_000
"""The most points of the artifact's sampled LMI check (``check_grid^n``)."""


def check_grid_size(check_grid: int, n: int) -> int:
    """``check_grid^n``, the sampled check's points; a one-line ``ValueError`` naming
    ``synthesis.check_grid`` above :data:`MAX_CHECK_POINTS` (the total, not per axis)."""
    total = int(check_grid) ** n
    if total > MAX_CHECK_POINTS:
        mant, exp = f"{total:.1e}".split("e")
        raise ValueError(f"synthesis.check_grid: {check_grid}^{n} = "
                         f"{mant.removesuffix('.0')}e{int(exp)} points; at most 2e6")
    return total


@dataclass(frozen=True)
class SynthesisSettings:
    """The ``synthesis`` config slice with defaults (keys beyond the first four are optional).

    * ``W_degree``, ``L_degree``: degrees of ``W`` in its states and of ``L`` (or ``Lt``) in
      ``z``.
    * ``objective``: ``condition_number`` | ``L_norm``; ``margin``: ``r`` in ``Omega >= r I``.
    * ``L_form``: ``polynomial`` | ``rational`` (``L = Lt(z) / (a b)``).
    * ``basis``: Gram basis of the LMI certificate, ``newton`` (block-wise Newton polytope:
      small and fast) | ``full``.
    * ``w_lo``: the normalisation ``W >= w_lo I``.
    * ``polish``: ``always`` (default; the optimum sits on the boundary, ``min eig Omega = r``
      to solver accuracy, so an interior point is re-solved for) | ``needed`` (only when the
      optimisation is not certified) | ``never`` (no re-solve); ``objective_slack``: that
      re-solve's relaxation of the objective.
    * ``fallback_degrees``: ``[[W_degree, L_degree], ...]`` tried in turn when the previous
      degrees give no certificate (default: none).
    * ``bounds_grid``: points of ``W``'s variable for ``m_lo``/``m_hi``; ``check_grid``: points
      per axis of the sampled LMI check; ``solver``: Clarabel settings.
    """

    W_degree: int = 2
    L_degree: int = 4
    objective: str = "condition_number"
    margin: float = 1.0e-3
    L_form: str = "polynomial"
    basis: str = "newton"
    w_lo: float = 1.0
    polish: str = "always"
    fallback_degrees: list = field(default_factory=list)
    objective_slack: float = 0.01
    bounds_grid: int = 2001
    check_grid: int = 101
    solver: dict = field(default_factory=dict)

    @classmethod
    def from_config(cls, cfg: Mapping | None) -> SynthesisSettings:
        """Read the slice, filling defaults; a bad value raises a one-line ``ValueError``."""
        cfg = dict(cfg or {})
        known = {f.name for f in cls.__dataclass_fields__.values()}
        for key in cfg:
            if key not in known:
                raise ValueError(f"synthesis.{key}: unknown key; known: {sorted(known)}")
        out = cls(**cfg)
        ints = {
            "W_degree": (0, 8),
            "L_degree": (0, 10),
            "bounds_grid": (3, 10**6),
            "check_grid": (2, 2000),
        }
        for key, (lo, hi) in ints.items():
            v = getattr(out, key)
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
                raise ValueError(f"synthesis.{key}: must be an integer in [{lo}, {hi}], got {v!r}")
        for key in ("margin", "w_lo"):
            v = getattr(out, key)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 < v < math.inf:
                raise ValueError(f"synthesis.{key}: must be a positive number, got {v!r}")
        v = out.objective_slack
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 <= v < 1:
            raise ValueError(f"synthesis.objective_slack: must be in [0, 1), got {v!r}")
        for key, allowed in (("objective", OBJECTIVES), ("L_form", L_FORMS), ("basis", BASES)):
            if getattr(out, key) not in allowed:
                raise ValueError(f"synthesis.{key}: {getattr(out, key)!r} is not one of {allowed}")
        if out.polish not in POLISH:
            raise ValueError(f"synthesis.polish: {out.polish!r} is not one of {POLISH}")
        fb = out.fallback_degrees
        if not isinstance(fb, (list, tuple)) or not all(
            isinstance(p, (list, tuple))
            and len(p) == 2
            and all(isinstance(v, int) and not isinstance(v, bool) and 0 <= v <= 10 for v in p)
            for p in fb
        ):
            raise ValueError(
                f"synthesis.fallback_degrees: must be a list of [W_degree, L_degree] pairs of "
                f"integers in [0, 10], got {fb!r}"
            )
        if not isinstance(out.solver, Mapping):
            raise ValueError("synthesis.solver: must be a mapping of Clarabel settings")
        return out


# --------------------------------------------------------------------------------------------
# the SOS programme from a process's polynomial route
# --------------------------------------------------------------------------------------------
@dataclass
class _Programme:
    prog: SOSProgram
    Wq: PolyMat  # W in the scaled variables q of the W-states
    L: PolyMat  # L (or Lt) in the scaled variables s of z
    xscale: BoxScaling  # w = c + h q
    zscale: BoxScaling  # z = c + h s
    w_hi: Poly
    t: Poly | None
    lmi_degree: int
    route: SOSRoute
    ab: Poly  # a b in s (the rational L's denominator)


def _scaled(W: PolyMat, scale: Any) -> PolyMat:
    """``S W S`` with ``S = diag(scale)``, entry by entry (``s_i s_j W_ij``: exactly symmetric)."""
    sc = np.asarray(scale, float)
    n = W.shape[0]
    return PolyMat([[W[i, j] * float(sc[i] * sc[j]) for j in range(n)] for i in range(n)])


def _build(route: SOSRoute, n: int, m: int, beta: float, lo: np.ndarray, hi: np.ndarray,
           s: SynthesisSettings) -> _Programme:
    """Assemble the SOS programme (min:sos) for (tractable_con); see the module docstring."""
    ws = list(route.w_states)
    zscale = BoxScaling(tuple(route.z_lo), tuple(route.z_hi))
    wnr = np.asarray(route.w_next_range, float).reshape(len(ws), 2)
    xscale = BoxScaling(tuple(np.minimum(lo[ws], wnr[:, 0])), tuple(np.maximum(hi[ws], wnr[:, 1])))
    cx, hx = xscale.center, xscale.half
    nz = len(route.z_lo)

    prog = SOSProgram()
    Wq = prog.new_symmetric(n, monomials(len(ws), s.W_degree))
    L = PolyMat([[prog.new_poly(monomials(nz, s.L_degree)) for _ in range(n)] for _ in range(m)])
    z = zscale.z_of_s()
    rp = route.build(z)
    q_of_s = [(w - float(c)) * (1.0 / float(h)) for w, c, h in zip(rp.w_now, cx, hx, strict=True)]
    qn_of_s = [(w - float(c)) * (1.0 / float(h)) for w, c, h in zip(rp.w_next, cx, hx,
                                                                     strict=True)]
    W = Wq.compose(q_of_s, nz)  # W(w(z)) in s
    Wn = Wq.compose(qn_of_s, nz)  # W(w+(z)) in s
    if route.state_scale is not None:  # W = S Wt S
        W, Wn = _scaled(W, route.state_scale), _scaled(Wn, route.state_scale)
    ab = rp.a * rp.b
    BL = PolyMat.constant(nz, np.asarray(rp.B, float)) @ L
    off = rp.abA @ W + (BL if s.L_form == "rational" else BL * ab)
    eye = PolyMat.constant(nz, np.eye(n))
    r = float(s.margin)
    top = (Wn - eye * r) * (rp.a**2)
    bottom = (W * (1.0 - beta) - eye * r) * (rp.b**2)
    lmi = PolyMat.block([[top, off], [off.T, bottom]])
    lmi_degree = max(e.degree for row in lmi.entries for e in row)
    prog.add_sos(lmi, zscale.scaled_box(), name="lmi", basis=s.basis)

    w_hi = _add_W_bounds(prog, Wq, ws, xscale, (lo, hi), s)
    t = None
    if s.objective == "condition_number":
        prog.minimize(w_hi)
    else:
        t = prog.new_scalar(nz)
        T = PolyMat([[t if a == b else Poly.constant(nz, 0.0) for b in range(m)]
                     for a in range(m)])
        tt = T * (ab**2) if s.L_form == "rational" else T
        prog.add_sos(
            PolyMat.block([[tt, L], [L.T, W]]),
            zscale.scaled_box(),
            name="L_norm",
            basis="full",
        )
        prog.minimize(t)
    return _Programme(prog, Wq, L, xscale, zscale, w_hi, t, lmi_degree, route, ab)


def _add_W_bounds(prog: SOSProgram, Wq: PolyMat, ws: list[int], xscale: BoxScaling,
                  box: tuple[np.ndarray, np.ndarray], s: SynthesisSettings) -> Poly:
    """``w_lo I <= W <= w_hi I`` on the region's box of the W-states, in ``q``, with
    ``g_j(q) = (q_j - ql_j)(qh_j - q_j) >= 0``; returns ``w_hi``."""
    lo, hi = box
    cx, hx = xscale.center, xscale.half
    n, k = Wq.shape[0], len(ws)
    gq = []
    for j, i in enumerate(ws):
        qv = Poly.variable(k, j)
        ql, qh = (lo[i] - cx[j]) / hx[j], (hi[i] - cx[j]) / hx[j]
        gq.append((qv - float(ql)) * (float(qh) - qv))
    prog.add_sos(Wq - PolyMat.constant(k, s.w_lo * np.eye(n)), gq, name="W_lower")
    w_hi = prog.new_scalar(k)
    zq = Poly.constant(k, 0.0)
    prog.add_sos(PolyMat([[w_hi if a == b else zq for b in range(n)] for a in range(n)]) - Wq,
                 gq, name="W_upper")
    return w_hi


def _terms(p: Poly, exps: np.ndarray) -> np.ndarray:
    """Coefficients of the constant polynomial ``p`` on the monomials ``exps`` (others zero)."""
    lookup = {tuple(int(v) for v in e): c for e, c in zip(p.exps, p.c0, strict=True)}
    extra = set(lookup) - {tuple(int(v) for v in e) for e in exps}
    if any(abs(lookup[k]) > 1e-12 * (1 + max(abs(v) for v in lookup.values())) for k in extra):
        raise RuntimeError("internal: polynomial has monomials outside its basis")
    return np.array([lookup.get(tuple(int(v) for v in e), 0.0) for e in exps])


def _matrix_terms(P: PolyMat, exps: np.ndarray) -> list[dict]:
    """``[{exponent, coefficient}]`` of a constant polynomial matrix on the monomials ``exps``."""
    rows, cols = P.shape
    c = [[_terms(P[i, j], exps) for j in range(cols)] for i in range(rows)]
    return [
        {"exponent": [int(v) for v in e],
         "coefficient": [[c[i][j][k] for j in range(cols)] for i in range(rows)]}
        for k, e in enumerate(exps)
    ]


def _extract(pg: _Programme, theta: np.ndarray, s: SynthesisSettings) -> tuple[list, list]:
    """``W`` terms in the W-states and ``L`` terms in ``z`` (unscaled) from the parameter values."""
    W_w = pg.xscale.to_unscaled(pg.Wq.value(theta))
    if pg.route.state_scale is not None:
        W_w = _scaled(W_w, pg.route.state_scale)
    L_z = pg.zscale.to_unscaled(pg.L.value(theta))
    wexp = monomials(len(pg.route.w_states), s.W_degree)
    lexp = monomials(len(pg.route.z_lo), s.L_degree)
    return _matrix_terms(W_w, wexp), _matrix_terms(L_z, lexp)


def _denominator(pg: _Programme, s: SynthesisSettings) -> list | None:
    """The rational ``L``'s denominator ``a b`` as terms in ``z`` (None: polynomial ``L``)."""
    if s.L_form != "rational":
        return None
    ab = pg.zscale.to_unscaled(pg.ab)
    lookup = {tuple(int(v) for v in e): float(c) for e, c in zip(ab.exps, ab.c0, strict=True)
              if c != 0.0}
    return [{"exponent": list(e), "coefficient": [[c]]} for e, c in sorted(lookup.items())]


def _phase(res: SOSResult, label: str) -> dict:
    return {
        "phase": label,
        "status": res.status,
        "raw_status": res.raw_status,
        "message": res.message,
        "objective": res.objective,
        "solve_time_s": res.solve_time,
        "setup_time_s": res.setup_time,
        "wall_time_s": res.wall_time,
        "iterations": res.iterations,
    }


def _w_points(metric: Metric, w: np.ndarray) -> np.ndarray:
    """States ``x`` (ones elsewhere) whose W-states are the rows of ``w``."""
    X = np.ones((w.shape[0], metric.n))
    X[:, list(metric.w_states)] = w
    return X


def _lambda_extremes(metric: Metric, box: np.ndarray, n: int) -> tuple[float, float]:
    """Extreme eigenvalues of ``W`` on the box of its states: a grid (``n`` points along one
    state; ``n^(1/k)`` per axis for ``k`` states), refined by bounded search when ``k = 1``;
    exact for a constant ``W`` (``k = 0``)."""
    box = np.asarray(box, float).reshape(-1, 2)
    k = box.shape[0]
    if k == 0:
        ev = np.linalg.eigvalsh(metric.W(np.ones(metric.n)))
        return float(ev[0]), float(ev[-1])
    if k > 1:
        per = max(3, int(round(n ** (1.0 / k))))
        axes = [np.linspace(a, b, per) for a, b in box]
        w = np.stack([g.ravel() for g in np.meshgrid(*axes, indexing="ij")], axis=1)
        ev = np.linalg.eigvalsh(metric.W(_w_points(metric, w)))
        return float(ev[:, 0].min()), float(ev[:, -1].max())
    lo2, hi2 = float(box[0, 0]), float(box[0, 1])
    grid = np.linspace(lo2, hi2, n)
    ev = np.linalg.eigvalsh(metric.W(_w_points(metric, grid[:, None])))

    def lam(x2: float, which: int) -> float:
        return float(np.linalg.eigvalsh(metric.W(_w_points(metric, np.array([[x2]])))[0])[which])

    out = []
    for which, sign in ((0, 1.0), (-1, -1.0)):
        j = int(np.argmin(sign * ev[:, which]))
        a, b = grid[max(j - 1, 0)], grid[min(j + 1, n - 1)]
        best = sign * ev[j, which]
        if b > a:
            res = minimize_scalar(
                lambda v, w=which, sg=sign: sg * lam(v, w),
                bounds=(a, b),
                method="bounded",
                options={"xatol": 1e-12 * (1 + abs(b))},
            )
            best = min(best, float(res.fun))
        best = min(best, sign * lam(lo2, which), sign * lam(hi2, which))
        out.append(float(sign * best))
    return out[0], out[1]


def omega_min_eig(
    metric: Metric, process: Any, X: np.ndarray, tau: float, beta: float
) -> np.ndarray:
    """``min eig Omega`` of (tractable_con) on the process's Euler model at the rows of ``X``.

    ``u``-free: ``W(x+)`` depends only on states ``u`` does not move, and ``A``, ``B`` of the
    Euler model do not depend on ``u`` (evaluated at ``u = 0``; :meth:`Process.batch_step`).
    """
    X = np.atleast_2d(np.asarray(X, float))
    Xn, A, B = process.batch_step(X, np.zeros((X.shape[0], process.m)), tau)
    W, Wn, L = metric.W(X), metric.W(Xn), metric.L(X)
    G = A @ W + B @ L
    Om = np.block([[Wn, G], [np.swapaxes(G, 1, 2), (1 - beta) * W]])
    return np.linalg.eigvalsh(Om)[:, 0]


def _check_inputs(process: Any, tau: float, beta: float, region: Any) -> np.ndarray:
    if getattr(process, "discretisation", None) != "euler":
        raise ValueError(
            f"plant.discretisation: the SOS synthesis route needs the Euler model (the paper's "
            f"(sys_nom_taus)); got {getattr(process, 'discretisation', None)!r}"
        )
    if not callable(getattr(process, "sos_route", None)):
        raise ValueError(f"plant.model: {type(process).__name__} has no sos_route")
    if not (isinstance(tau, (int, float)) and tau > 0 and math.isfinite(tau)):
        raise ValueError(f"tau: must be a positive number, got {tau!r}")
    if not (isinstance(beta, (int, float)) and 0 < beta <= 1):
        raise ValueError(f"beta: must be in (0, 1], got {beta!r}")
    box = region.get("x") if isinstance(region, Mapping) else region
    try:
        box = np.asarray(box, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"region.x: not a box of numbers: {box!r}") from None
    if box.shape != (process.n, 2) or not np.all(box[:, 0] < box[:, 1]):
        raise ValueError(f"region.x: need {process.n} intervals [lo, hi] with lo < hi, "
                         f"got {box.tolist()}")
    return box


@dataclass
class _Attempt:
    settings: SynthesisSettings
    pg: _Programme
    final: SOSResult
    optimised: bool
    phases: list
    status: str
    reason: str
    build_time: float
    wall_time: float


def _attempt(route: SOSRoute, n: int, m: int, beta: float, lo: np.ndarray, hi: np.ndarray,
             s: SynthesisSettings) -> _Attempt:
    """Optimise; polish (interior re-solve) if asked; fall back to plain feasibility if the
    optimisation failed numerically. Every outcome is a status."""
    t0 = time.perf_counter()
    pg = _build(route, n, m, beta, lo, hi, s)
    build_time = time.perf_counter() - t0
    res = pg.prog.solve(s.solver)
    phases = [_phase(res, "optimise")]
    final, final_pg, optimised = res, pg, True
    want_polish = s.polish == "always" or (s.polish == "needed" and not res.certified)
    if want_polish and res.theta is not None and res.objective is not None:
        obj = pg.w_hi if pg.t is None else pg.t
        bound = res.objective * (1 + s.objective_slack) + 1e-9 * abs(res.objective)
        pg.prog.minimize(None)
        pg.prog.add_nonneg(Poly.constant(obj.nvars, bound) - obj)
        if pg.t is not None:
            w_hi1 = float(pg.w_hi.coefficients(res.theta)[0])
            pg.prog.add_nonneg(Poly.constant(pg.w_hi.nvars, w_hi1 * (1 + s.objective_slack))
                               - pg.w_hi)
        res2 = pg.prog.solve(s.solver)
        phases.append(_phase(res2, "polish"))
        if res2.certified or (not res.certified and res2.theta is not None):
            final = res2
    if not final.certified and res.status not in _INFEASIBLE and s.polish != "never":
        # the optimisation failed numerically (or stayed inaccurate): a plain feasibility solve
        pg_f = _build(route, n, m, beta, lo, hi, s)
        pg_f.prog.minimize(None)
        res3 = pg_f.prog.solve(s.solver)
        phases.append(_phase(res3, "feasibility_fallback"))
        if res3.certified:
            final, final_pg, optimised = res3, pg_f, False
    status, reason = final.status, final.message
    if status == ArtifactStatus.OPTIMAL and res.status != ArtifactStatus.OPTIMAL:
        how = "polished" if optimised else "objective NOT optimised, feasibility fallback"
        reason = f"optimise: {res.message}; {how}: {final.message}"
    if final.theta is not None:
        certified_margin = (s.margin - final.slack.get("lmi", math.inf)
                            / float(route.congruence_min_sq))
        if status == ArtifactStatus.OPTIMAL and not certified_margin > 0:
            status = "optimal_inaccurate"
            reason = (
                f"{final.message}, but the certificate's numerical slack "
                f"{final.slack.get('lmi')} exceeds the margin: not certified"
            )
            final.status = status
    return _Attempt(
        s, final_pg, final, optimised, phases, status, reason, build_time, time.perf_counter() - t0
    )


def synthesise(
    process: Any,
    tau: float,
    beta: float,
    region: Any,
    synthesis: Mapping | None = None,
    bounds: Mapping | None = None,
    plant: Mapping | None = None,
    threads: int | None = None,
) -> dict:
    """Synthesise ``(W, L)`` for (tractable_con) at ``(tau, beta)`` by (min:sos); the artifact.

    Parameters
    ----------
    process : a :class:`ccmpc.processes.base.Process` with ``discretisation="euler"`` (else
        ``ValueError``); its :meth:`~ccmpc.processes.base.Process.sos_route` gives the
        polynomial model.
    tau, beta : the time interval and contraction rate.
    region : ``{"x": [[lo1, hi1], ...]}`` (or the box itself).
    synthesis : the ``synthesis`` config slice (see :class:`SynthesisSettings`).
    bounds, plant : recorded in the artifact's ``config`` (the LMI does not depend on ``u``).
    threads : Clarabel's ``max_threads`` unless ``synthesis.solver`` sets it.

    Returns
    -------
    dict
        The JSON-ready artifact; ``status`` ``optimal`` iff certified. Infeasibility and solver
        failures are statuses (``W``/``L`` null), never exceptions.
    """
    s = SynthesisSettings.from_config(synthesis)
    if threads is not None and "max_threads" not in s.solver:
        s = replace(s, solver={**s.solver, "max_threads": int(threads)})
    box = _check_inputs(process, tau, beta, region)
    check_grid_size(s.check_grid, int(process.n))
    tau, beta = float(tau), float(beta)
    route = process.sos_route(tau, box)
    route_check = check_route(process, route, tau, box)  # one ValueError line if it disagrees
    t0 = time.perf_counter()
    attempts = _degree_attempts(route, int(process.n), int(process.m), beta, box, s)
    wall = time.perf_counter() - t0
    config = {
        "plant": dict(plant) if plant is not None else None,
        "region": {"x": box.tolist()},
        "bounds": dict(bounds) if bounds is not None else None,
        "synthesis": dict(synthesis or {}),
        "synthesis_effective": asdict(s),
    }
    doc = _artifact(process, route, route_check, (tau, beta), box, s, attempts, wall, config)
    if attempts[-1].final.theta is not None:
        _add_bounds_and_samples(doc, process, route, attempts[-1], box, s, bounds)
    return doc


def _degree_attempts(route: SOSRoute, n: int, m: int, beta: float, box: np.ndarray,
                     s: SynthesisSettings) -> list[_Attempt]:
    """One :func:`_attempt` per ``(W_degree, L_degree)``, the configured ones first, then
    ``fallback_degrees`` in order, until one certifies; every attempt made."""
    attempts = []
    for wd, ld in [(s.W_degree, s.L_degree), *map(tuple, s.fallback_degrees)]:
        sk = replace(s, W_degree=int(wd), L_degree=int(ld))
        att = _attempt(route, n, m, beta, box[:, 0], box[:, 1], sk)
        attempts.append(att)
        if att.final.certified:
            break
    return attempts


def _state_names(process: Any, n: int) -> list[str]:
    return [v.name for v in getattr(process, "states", ())] or [f"x{i + 1}" for i in range(n)]


def _artifact(process: Any, route: SOSRoute, route_check: dict, rate: tuple[float, float],
              box: np.ndarray, s: SynthesisSettings, attempts: list[_Attempt], wall: float,
              config: dict) -> dict:
    """The metric artifact of the last attempt, before its bounds of ``M`` and its sampled
    checks (:func:`_add_bounds_and_samples`)."""
    att = attempts[-1]
    s_used, final, pg = att.settings, att.final, att.pg
    n, m = int(process.n), int(process.m)
    tau, beta = rate
    names = _state_names(process, n)
    ws = list(route.w_states)
    w_names = ", ".join(names[i] for i in ws)
    W_terms, L_terms = (None, None) if final.theta is None else _extract(pg, final.theta, s_used)
    return {
        "schema_version": SCHEMA_VERSION,
        "kind": "ccmpc.metric",
        "tau": tau,
        "beta": beta,
        "status": att.status,
        "certified": att.status == ArtifactStatus.OPTIMAL,
        "reason": _reason(attempts),
        "dimensions": {"n": n, "m": m},
        "model": route.model,
        "approximation": route.approximation,
        "route_check": route_check,
        "region": {"x": box.tolist()},
        "coordinates": _coordinates(w_names),
        "degrees": {
            "W": s_used.W_degree,
            "L": s_used.L_degree,
            "L_form": s.L_form,
            "lmi_polynomial_in_z": pg.lmi_degree,
        },
        "W": None if W_terms is None else {"variables": ws, "names": [names[i] for i in ws],
                                           "terms": W_terms},
        "L": None
        if L_terms is None
        else {
            "coordinates": route.coordinates,
            "denominator": _denominator(pg, s),
            "terms": L_terms,
        },
        "formulation": _formulation(pg, route, s, w_names),
        "objective": {"name": s.objective, "value": None, "optimised": att.optimised},
        "margin": _margin_record(s, n, final, route),
        "m_lo": None,
        "m_hi": None,
        "m_bounds": {},
        "solver": _solver_record(attempts, wall),
        "certificate": {
            "gram_min_eig": final.gram_min_eig,
            "equality_residual": final.equality_residual,
            "slack": final.slack,
        },
        "problem_size": final.size,
        "config": config,
        "created_by": f"ccmpc.synthesis.dccm.synthesise (ccmpc {__version__})",
    }


def _reason(attempts: list[_Attempt]) -> str:
    """The last attempt's reason; after a degree retry, every attempt's degrees and status."""
    reason = attempts[-1].reason
    if len(attempts) > 1:
        tried = "; ".join(
            f"W_degree {a.settings.W_degree}, L_degree {a.settings.L_degree}: {a.status}"
            for a in attempts
        )
        reason = f"{reason} [degrees tried: {tried}]"
    return reason


def _margin_record(s: SynthesisSettings, n: int, final: SOSResult, route: SOSRoute) -> dict:
    """The artifact's ``margin``: ``r`` imposed, certified (the certificate's slack
    subtracted); the sampled ``min eig Omega`` is filled in by :func:`_sampled_checks`."""
    margin = {
        "imposed": s.margin,
        "certified": None,
        "sampled_min_eig_Omega": None,
        "sampled_argmin_x": None,
        "sampled_on": f"{s.check_grid}^{n} grid of the region (Euler model)",
        "note": "Omega >= r I imposed exactly on the region through T (Omega - r I) T; "
        "certified = r - slack(lmi) / min(a, b)^2 from the certificate's numerical error",
    }
    if final.theta is not None:
        margin["certified"] = (s.margin - final.slack.get("lmi", math.inf)
                               / float(route.congruence_min_sq))
    return margin


def _coordinates(w_names: str) -> dict:
    """The artifact's ``coordinates``: how ``W``, ``L``, ``M`` and ``K`` are evaluated."""
    return {
        "W": f"W(x) = sum_k C_k prod_j w_j^k_j, w = ({w_names}) in plant coordinates",
        "L": "z_i = (g_i(x_state) - center_i) / scale_i (L.coordinates): "
        "L(x) = sum_a C_a z^a / den(z), den = L.denominator (1 if null)",
        "M": "M(x) = W(x)^-1",
        "K": "K(x) = L(x) W(x)^-1",
    }


def _formulation(pg: _Programme, route: SOSRoute, s: SynthesisSettings, w_names: str) -> dict:
    """The artifact's ``formulation``: the programme's LMI, bounds and scalings (min:sos)."""
    wnr = np.asarray(route.w_next_range, float).reshape(len(route.w_states), 2)
    return {
        "lmi": "(tractable_con) with T = diag(a I, b I): T (Omega - r I) T SOS on the box "
        "(Putinar, g_i = (z_i - lo_i)(hi_i - z_i)), matrix SOS via y^T P(z) y",
        "W_bounds": f"W - w_lo I and w_hi I - W SOS on the region's box of ({w_names})",
        "scaling": {
            "z": {"center": pg.zscale.center.tolist(), "half_width": pg.zscale.half.tolist()},
            "w_for_W": {
                "center": pg.xscale.center.tolist(),
                "half_width": pg.xscale.half.tolist(),
            },
        },
        "w_next_range_over_region": wnr.tolist(),
        "congruence_min_sq": float(route.congruence_min_sq),
        "state_scale": (None if route.state_scale is None
                        else [float(v) for v in route.state_scale]),
        "w_lo": s.w_lo,
        "basis": s.basis,
        "u_free": f"W = W({w_names}) and these do not depend on u at x+, so (tractable_con) "
        "is u-free",
    }


def _solver_record(attempts: list[_Attempt], wall: float) -> dict:
    """The artifact's ``solver``: the last attempt's solver outcome, its phases, every
    attempt's degrees and status."""
    att = attempts[-1]
    final, phases = att.final, att.phases
    return {
        "name": final.solver,
        "status": final.status,
        "raw_status": final.raw_status,
        "message": final.message,
        "solve_time_s": float(sum(p["solve_time_s"] for p in phases)),
        "solve_time_all_attempts_s": float(
            sum(p["solve_time_s"] for a in attempts for p in a.phases)
        ),
        "build_time_s": att.build_time,
        "wall_time_s": wall,
        "iterations": int(sum(p["iterations"] or 0 for p in phases)),
        "phases": phases,
        "attempts": [
            {
                "W_degree": a.settings.W_degree,
                "L_degree": a.settings.L_degree,
                "status": a.status,
                "wall_time_s": a.wall_time,
            }
            for a in attempts
        ],
    }


def _add_bounds_and_samples(doc: dict, process: Any, route: SOSRoute, att: _Attempt,
                            box: np.ndarray, s: SynthesisSettings,
                            bounds: Mapping | None) -> None:
    """Complete the artifact of a certificate: the bounds ``m_lo``, ``m_hi`` of ``M`` and
    their certified counterparts, the objective's value and meaning, and (``W`` regular on
    the region) the sampled ``min eig Omega`` and gain of ``K``."""
    pg, th = att.pg, att.final.theta
    metric = Metric.from_dict({**doc, "m_lo": 1.0, "m_hi": 1.0})  # evaluator for checks
    ws = list(route.w_states)
    lam_lo, lam_hi = _lambda_extremes(metric, box[ws], s.bounds_grid)
    if lam_lo > 0:
        doc["m_lo"], doc["m_hi"] = 1.0 / lam_hi, 1.0 / lam_lo
    m_info = doc["m_bounds"]
    names = _state_names(process, int(process.n))
    m_info.update(_certified_bounds(att, route, s, (lam_lo, lam_hi),
                                    ", ".join(names[i] for i in ws)))
    wnr = np.asarray(route.w_next_range, float).reshape(len(ws), 2)
    lo, hi = box[:, 0], box[:, 1]
    spans = {"w_next_range_and_region": np.column_stack(
        [np.minimum(lo[ws], wnr[:, 0]), np.maximum(hi[ws], wnr[:, 1])])}
    if isinstance(bounds, Mapping) and "x" in bounds:
        spans["bounds"] = np.asarray(bounds["x"], float)[ws]
    for key, span in spans.items():
        e_lo, e_hi = _lambda_extremes(metric, span, s.bounds_grid)
        m_info[f"W_eig_on_{key}"] = {"interval": span.tolist(), "min": e_lo, "max": e_hi}
    objective = doc["objective"]
    objective["value"] = float((pg.w_hi if pg.t is None else pg.t).coefficients(th)[0])
    _objective_meaning(objective, route, s)
    if lam_lo <= 0:  # an inaccurate W that is singular on the region: no diagnostics
        return
    _sampled_checks(doc, metric, process, box, s.check_grid)


def _certified_bounds(att: _Attempt, route: SOSRoute, s: SynthesisSettings,
                      lam: tuple[float, float], w_names: str) -> dict:
    """``m_bounds``: the sampled extreme eigenvalues of ``W`` and the bounds of ``M`` that the
    certificate's ``w_lo I <= W <= w_hi I`` proves (its slacks subtracted)."""
    pg, final = att.pg, att.final
    lam_lo, lam_hi = lam
    w_hi = float(pg.w_hi.coefficients(final.theta)[0])
    slack_lo, slack_hi = final.slack.get("W_lower"), final.slack.get("W_upper")
    cert_lo = s.w_lo - slack_lo if slack_lo is not None else None
    if route.state_scale is not None and cert_lo is not None:  # W = S Wt S
        sc = np.asarray(route.state_scale, float) ** 2
        cert_lo = cert_lo * float(sc.min())
        w_hi = w_hi * float(sc.max())
        slack_hi = None if slack_hi is None else slack_hi * float(sc.max())
    return {
        "method": f"extreme eigenvalues of W on the region's box of ({w_names}): grid of "
        f"{s.bounds_grid} points (refined by bounded 1-D search for one variable); "
        f"m_lo = 1 / max eig W, m_hi = 1 / min eig W",
        "min_eig_W": lam_lo,
        "max_eig_W": lam_hi,
        "cond_W": lam_hi / lam_lo if lam_lo > 0 else None,
        "certified_m_hi": 1.0 / cert_lo if cert_lo is not None and cert_lo > 0 else None,
        "certified_m_lo": 1.0 / (w_hi + slack_hi) if slack_hi is not None else None,
        "certified_cond_W": (w_hi + slack_hi) / cert_lo
        if slack_hi is not None and cert_lo is not None and cert_lo > 0
        else None,
    }


def _objective_meaning(objective: dict, route: SOSRoute, s: SynthesisSettings) -> None:
    """What the objective's value bounds (and, for ``L_norm``, the gain bound of ``K``)."""
    if s.objective == "condition_number":
        objective["meaning"] = (
            "w_hi: w_lo I <= W <= w_hi I on the region, cond W <= w_hi/w_lo"
            if route.state_scale is None else
            "w_hi: w_lo I <= S^-1 W S^-1 <= w_hi I on the region (S = state_scale)"
        )
    else:
        objective["meaning"] = (
            "t: L W^-1 L^T <= t on the region, i.e. |K dx|^2 <= t dx^T M dx "
            "and |K| <= sqrt(t / w_lo)"
        )
        objective["gain_bound_K"] = math.sqrt(max(objective["value"], 0.0) / s.w_lo)


def _sampled_checks(doc: dict, metric: Metric, process: Any, box: np.ndarray,
                    check_grid: int) -> None:
    """The sampled ``min eig Omega`` of (tractable_con) on the region's grid (``margin``) and
    the gain of ``K`` there (``objective.sampled``)."""
    g = np.linspace(0.0, 1.0, check_grid)
    axes = [a + g * (b - a) for a, b in box]
    X = np.stack([v.ravel() for v in np.meshgrid(*axes, indexing="ij")], axis=1)
    eig = omega_min_eig(metric, process, X, doc["tau"], doc["beta"])
    k = int(np.argmin(eig))
    margin = doc["margin"]
    margin["sampled_min_eig_Omega"] = float(eig[k])
    margin["sampled_argmin_x"] = X[k].tolist()
    K = metric.K(X)
    KWK = np.linalg.eigvalsh(K @ metric.W(X) @ np.swapaxes(K, 1, 2))[:, -1]
    doc["objective"]["sampled"] = {
        "on": margin["sampled_on"],
        "max_norm_K": float(np.linalg.norm(K, axis=(1, 2)).max()),
        "max_K_W_Kt": float(KWK.max()),
        "cond_W": doc["m_bounds"]["cond_W"],
    }
