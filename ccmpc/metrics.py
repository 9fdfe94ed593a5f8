"""Stage 1: SOS synthesis of a discrete-time control contraction metric per timescale ``tau``.

Corollary (cc_tractable): ``M = W^-1`` and ``K = L W^-1`` make the differential closed loop
contract at rate ``beta`` if, on the contraction region,

    Omega(x) = [[W(x+), A W + B L], [(A W + B L)^T, (1 - beta) W]] > 0      (tractable_con)

with ``x+`` the model's next state. This module certifies (tractable_con) by a sum-of-squares
programme in the spirit of (min:sos), for the coupled tanks (coupledTanks) with the Euler model,
and loads the resulting artifacts (:func:`load`, :class:`Metric`).

Exact polynomial route (no Taylor or grid stand-in):

* ``z_i = sqrt(x_i)`` on the region box (``x >= lo > 0``): ``x1+ = z1^2 - tau c1 z1 + tau b u``,
  ``x2+ = z2^2 + tau c2 (z1 - z2)``; ``A = [[1 - tau c1/(2 z1), 0], [tau c2/(2 z1),
  1 - tau c2/(2 z2)]]``, ``B = [tau b, 0]^T``.
* ``W = W(x2)``, a symmetric polynomial of degree ``W_degree`` in ``x2``: ``u`` moves only ``x1``
  in one step, so ``W(x+) = W(x2+(z))`` is free of ``u`` and polynomial in ``z``; the whole LMI
  is then independent of ``u`` and the SOS programme has no ``u`` variable.
* ``L`` polynomial in ``z`` of degree ``L_degree`` (``L_form: polynomial``), or
  ``L = Lt(z) / (z1 z2)`` with ``Lt`` of degree ``L_degree`` (``L_form: rational``; it
  contains the ``1/sqrt(x)`` structure of ``A`` and certifies more at the same SOS degree).
* Congruence with ``T = diag(z1 I, z2 I)`` (non-singular, ``z > 0`` on the region)::

      T (Omega - r I) T = [[z1^2 (W(x2+) - r I), z1 z2 (A W + B L)],
                           [sym,                 z2^2 ((1 - beta) W - r I)]]

  is polynomial (``z1 z2 A`` is) and is imposed matrix-SOS on the box via Putinar
  (``y^T (.) y = sigma_0 + sum_i g_i sigma_i``, ``g_i = (z_i - lo_i)(hi_i - z_i)``). Since
  ``T (Omega - r I) T >= 0`` iff ``Omega >= r I``, the margin ``r`` holds for ``Omega`` itself.
* ``W(x2) >= w_lo I`` and ``W(x2) <= w_hi I`` (SOS on the region's ``x2`` interval) give
  ``M``'s bounds; ``W(x+) > 0`` where ``x+`` leaves the region is implied by the LMI's first
  block. The LMI is homogeneous in ``(W, L)``, so ``w_lo`` normalises the scale.
* Every variable is scaled to ``[-1, 1]`` before the programme is built (``z = c + h s``; ``W``'s
  variable over the hull of the region and of the ``x2+`` range), else Clarabel is inaccurate.

Objectives (``synthesis.objective``): ``condition_number`` minimises ``w_hi`` (so
``cond W <= w_hi / w_lo`` on the region); ``L_norm`` minimises ``t`` with
``[[t, L], [L^T, W]] >= 0`` on the region, i.e. ``L W^-1 L^T = K W K^T <= t``: the differential
feedback effort obeys ``|K dx|^2 <= t dx^T M dx`` and ``|K| <= sqrt(t / w_lo)``. The
optimum (on the boundary: ``min eig Omega = r``, ``min eig W = w_lo`` to solver accuracy) is
followed (``polish``) by a feasibility solve with the objective relaxed by ``objective_slack``,
which returns an interior point (strictly positive definite Gram matrices, ``Omega > r I`` with
room to spare); it also rescues ``optimal_inaccurate`` optima. If the optimisation failed
numerically, a plain feasibility solve follows (the objective is then not optimised, and the
artifact says so). ``fallback_degrees`` retries with
larger degrees when no certificate is found.

The certificate's numerical error is bounded (:meth:`ccmpc.sos.SOSProgram.solve`, ``slack``)
and subtracted: ``margin.certified = r - slack / min(z)^2`` must stay positive for ``optimal``.

A failure (infeasible, inaccurate, solver exception) is a status in the artifact, never an
exception; only invalid inputs (config, a non-Euler model) raise ``ValueError``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
from scipy.optimize import minimize_scalar

from ccmpc import __version__
from ccmpc.sos import BoxScaling, Poly, PolyMat, SOSProgram, SOSResult, monomials

SCHEMA_VERSION = 1
OBJECTIVES = ("condition_number", "L_norm")
L_FORMS = ("polynomial", "rational")
BASES = ("newton", "full")
POLISH = ("needed", "always", "never")
_INFEASIBLE = ("infeasible", "infeasible_inaccurate", "unbounded", "unbounded_inaccurate")
SQRT_FLOOR = 1e-12
"""``z = sqrt(max(x, SQRT_FLOOR))`` when ``L`` is evaluated (NumPy and CasADi alike)."""


# --------------------------------------------------------------------------------------------
# settings
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SynthesisSettings:
    """The ``synthesis`` config slice with defaults (keys beyond the first four are optional).

    * ``W_degree``, ``L_degree``: degrees of ``W`` in ``x2`` and of ``L`` (or ``Lt``) in ``z``.
    * ``objective``: ``condition_number`` | ``L_norm``; ``margin``: ``r`` in ``Omega >= r I``.
    * ``L_form``: ``polynomial`` | ``rational`` (``L = Lt(z) / (z1 z2)``).
    * ``basis``: Gram basis of the LMI certificate, ``newton`` (block-wise Newton polytope:
      small and fast) | ``full``.
    * ``w_lo``: the normalisation ``W >= w_lo I``.
    * ``polish``: ``always`` (default; the optimum sits on the boundary, ``min eig Omega = r``
      to solver accuracy, so an interior point is re-solved for) | ``needed`` (only when the
      optimisation is not certified) | ``never`` (no re-solve); ``objective_slack``: that
      re-solve's relaxation of the objective.
    * ``fallback_degrees``: ``[[W_degree, L_degree], ...]`` tried in turn when the previous
      degrees give no certificate (default: none).
    * ``bounds_grid``: ``x2`` points for ``m_lo``/``m_hi``; ``check_grid``: points per axis of
      the sampled LMI check; ``solver``: Clarabel settings.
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
# the SOS programme for the coupled tanks
# --------------------------------------------------------------------------------------------
@dataclass
class _Programme:
    prog: SOSProgram
    Wq: PolyMat  # W in the scaled variable q of x2
    L: PolyMat  # L (or Lt) in the scaled variables s of z
    xscale: BoxScaling  # x2 = c + h q
    zscale: BoxScaling  # z = c + h s
    w_hi: Poly
    t: Poly | None
    lmi_degree: int
    x2_next_range: tuple[float, float]


def _x2_next_range(zlo: np.ndarray, zhi: np.ndarray, k: float) -> tuple[float, float]:
    """Exact range of ``x2+ = z2^2 - k z2 + k z1`` over the box (``k = tau c2 > 0``)."""

    def g(z2: float) -> float:
        return z2 * z2 - k * z2

    z2_star = min(max(k / 2, zlo[1]), zhi[1])
    return g(z2_star) + k * zlo[0], max(g(zlo[1]), g(zhi[1])) + k * zhi[0]


def _build(
    process: Any, tau: float, beta: float, lo: np.ndarray, hi: np.ndarray, s: SynthesisSettings
) -> _Programme:
    """Assemble the SOS programme (min:sos) for (tractable_con); see the module docstring."""
    c1, c2, b = float(process.c1), float(process.c2), float(process.b)
    zlo, zhi = np.sqrt(lo), np.sqrt(hi)
    zscale = BoxScaling(tuple(zlo), tuple(zhi))
    x2n_lo, x2n_hi = _x2_next_range(zlo, zhi, tau * c2)
    xscale = BoxScaling((min(lo[1], x2n_lo),), (max(hi[1], x2n_hi),))
    cx, hx = float(xscale.center[0]), float(xscale.half[0])

    prog = SOSProgram()
    Wq = prog.new_symmetric(2, monomials(1, s.W_degree))
    L = PolyMat([[prog.new_poly(monomials(2, s.L_degree)) for _ in range(2)]])
    z1, z2 = zscale.z_of_s()
    q_of_s = (z2**2 - cx) * (1.0 / hx)
    qn_of_s = (z2**2 + tau * c2 * (z1 - z2) - cx) * (1.0 / hx)
    W = Wq.compose([q_of_s])  # W(x2(z)) in s
    Wn = Wq.compose([qn_of_s])  # W(x2+(z)) in s
    zero = Poly.constant(2, 0.0)
    z1z2A = PolyMat(
        [
            [z1 * z2 - (tau * c1 / 2) * z2, zero],
            [(tau * c2 / 2) * z2, z1 * z2 - (tau * c2 / 2) * z1],
        ]
    )
    BL = PolyMat.constant(2, [[tau * b], [0.0]]) @ L
    off = z1z2A @ W + (BL if s.L_form == "rational" else BL * (z1 * z2))
    eye = PolyMat.constant(2, np.eye(2))
    r = float(s.margin)
    top = (Wn - eye * r) * (z1**2)
    bottom = (W * (1.0 - beta) - eye * r) * (z2**2)
    lmi = PolyMat.block([[top, off], [off.T, bottom]])
    lmi_degree = max(e.degree for row in lmi.entries for e in row)
    prog.add_sos(lmi, zscale.scaled_box(), name="lmi", basis=s.basis)

    # W bounds on the region's x2 interval, in q: g(q) = (q - ql)(qh - q) >= 0
    qv = Poly.variable(1, 0)
    ql, qh = (lo[1] - cx) / hx, (hi[1] - cx) / hx
    gq = (qv - ql) * (qh - qv)
    prog.add_sos(Wq - PolyMat.constant(1, s.w_lo * np.eye(2)), [gq], name="W_lower")
    w_hi = prog.new_scalar(1)
    zq = Poly.constant(1, 0.0)
    prog.add_sos(PolyMat([[w_hi, zq], [zq, w_hi]]) - Wq, [gq], name="W_upper")
    t = None
    if s.objective == "condition_number":
        prog.minimize(w_hi)
    else:
        t = prog.new_scalar(2)
        tt = t * (z1**2 * z2**2) if s.L_form == "rational" else t
        prog.add_sos(
            PolyMat.block([[PolyMat([[tt]]), L], [L.T, W]]),
            zscale.scaled_box(),
            name="L_norm",
            basis="full",
        )
        prog.minimize(t)
    return _Programme(prog, Wq, L, xscale, zscale, w_hi, t, lmi_degree, (x2n_lo, x2n_hi))


def _terms(p: Poly, exps: np.ndarray) -> np.ndarray:
    """Coefficients of the constant polynomial ``p`` on the monomials ``exps`` (others zero)."""
    lookup = {tuple(int(v) for v in e): c for e, c in zip(p.exps, p.c0, strict=True)}
    extra = set(lookup) - {tuple(int(v) for v in e) for e in exps}
    if any(abs(lookup[k]) > 1e-12 * (1 + max(abs(v) for v in lookup.values())) for k in extra):
        raise RuntimeError("internal: polynomial has monomials outside its basis")
    return np.array([lookup.get(tuple(int(v) for v in e), 0.0) for e in exps])


def _extract(pg: _Programme, theta: np.ndarray, s: SynthesisSettings) -> tuple[list, list]:
    """``W`` terms in ``x2`` and ``L`` terms in ``z`` (unscaled) from the parameter values."""
    W_x2 = pg.Wq.value(theta).compose(pg.xscale.s_of_z())
    L_z = pg.L.value(theta).compose(pg.zscale.s_of_z())
    wexp = monomials(1, s.W_degree)
    lexp = monomials(2, s.L_degree)
    w = {(i, j): _terms(W_x2[i, j], wexp) for i in range(2) for j in range(2)}
    l_ = [_terms(L_z[0, j], lexp) for j in range(2)]
    W_terms = [
        {
            "exponent": [int(e[0])],
            "coefficient": [[w[0, 0][k], w[0, 1][k]], [w[1, 0][k], w[1, 1][k]]],
        }
        for k, e in enumerate(wexp)
    ]
    L_terms = [
        {"exponent": [int(e[0]), int(e[1])], "coefficient": [[l_[0][k], l_[1][k]]]}
        for k, e in enumerate(lexp)
    ]
    return W_terms, L_terms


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


def _lambda_extremes(metric: Metric, lo2: float, hi2: float, n: int) -> tuple[float, float]:
    """Extreme eigenvalues of ``W(x2)`` on ``[lo2, hi2]``: a grid refined by bounded search."""
    grid = np.linspace(lo2, hi2, n)
    X = np.column_stack([np.ones(n), grid])
    ev = np.linalg.eigvalsh(metric.W(X))

    def lam(x2: float, which: int) -> float:
        return float(np.linalg.eigvalsh(metric.W(np.array([1.0, x2])))[which])

    out = []
    for which, sign in ((0, 1.0), (-1, -1.0)):
        k = int(np.argmin(sign * ev[:, which]))
        a, b = grid[max(k - 1, 0)], grid[min(k + 1, n - 1)]
        best = sign * ev[k, which]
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
    """``min eig Omega`` of (tractable_con) on the Euler model at the rows of ``X`` (``u``-free).

    Uses the closed-form Jacobian of :meth:`CoupledTanks.A_euler` (vectorised) and
    ``W(x+)`` at ``x2+``; ``x1+`` does not enter since ``W = W(x2)``.
    """
    X = np.atleast_2d(np.asarray(X, float))
    c1, c2, b = float(process.c1), float(process.c2), float(process.b)
    q1, q2 = np.sqrt(X[:, 0]), np.sqrt(X[:, 1])
    N = X.shape[0]
    A = np.zeros((N, 2, 2))
    A[:, 0, 0] = 1 - tau * c1 / (2 * q1)
    A[:, 1, 0] = tau * c2 / (2 * q1)
    A[:, 1, 1] = 1 - tau * c2 / (2 * q2)
    Xn = np.column_stack([np.ones(N), X[:, 1] + tau * c2 * (q1 - q2)])
    W, Wn, L = metric.W(X), metric.W(Xn), metric.L(X)
    B = np.array([[tau * b], [0.0]])
    G = A @ W + B[None] @ L
    Om = np.block([[Wn, G], [np.swapaxes(G, 1, 2), (1 - beta) * W]])
    return np.linalg.eigvalsh(Om)[:, 0]


def _check_inputs(process: Any, tau: float, beta: float, region: Any) -> np.ndarray:
    if getattr(process, "discretisation", None) != "euler":
        raise ValueError(
            f"plant.discretisation: the SOS synthesis route needs the Euler model (the paper's "
            f"(coupledTanks)); got {getattr(process, 'discretisation', None)!r}"
        )
    for attr in ("c1", "c2", "b"):
        if not hasattr(process, attr):
            raise ValueError(
                f"plant.model: synthesis supports the coupled tanks only "
                f"({type(process).__name__} has no {attr!r})"
            )
    if not (isinstance(tau, (int, float)) and tau > 0 and math.isfinite(tau)):
        raise ValueError(f"tau: must be a positive number, got {tau!r}")
    if not (isinstance(beta, (int, float)) and 0 < beta <= 1):
        raise ValueError(f"beta: must be in (0, 1], got {beta!r}")
    box = region.get("x") if isinstance(region, Mapping) else region
    try:
        box = np.asarray(box, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"region.x: not a box of numbers: {box!r}") from None
    if box.shape != (2, 2) or not np.all(box[:, 0] < box[:, 1]):
        raise ValueError(f"region.x: need two intervals [lo, hi] with lo < hi, got {box.tolist()}")
    if not np.all(box[:, 0] > 0):
        raise ValueError(
            "region.x: the lower bounds must be positive (z = sqrt(x) > 0 makes "
            "the congruence T = diag(z1 I, z2 I) non-singular)"
        )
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


def _attempt(
    process: Any, tau: float, beta: float, lo: np.ndarray, hi: np.ndarray, s: SynthesisSettings
) -> _Attempt:
    """Optimise; polish (interior re-solve) if asked; fall back to plain feasibility if the
    optimisation failed numerically. Every outcome is a status."""
    t0 = time.perf_counter()
    pg = _build(process, tau, beta, lo, hi, s)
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
            pg.prog.add_nonneg(Poly.constant(1, w_hi1 * (1 + s.objective_slack)) - pg.w_hi)
        res2 = pg.prog.solve(s.solver)
        phases.append(_phase(res2, "polish"))
        if res2.certified or (not res.certified and res2.theta is not None):
            final = res2
    if not final.certified and res.status not in _INFEASIBLE and s.polish != "never":
        # the optimisation failed numerically (or stayed inaccurate): a plain feasibility solve
        pg_f = _build(process, tau, beta, lo, hi, s)
        pg_f.prog.minimize(None)
        res3 = pg_f.prog.solve(s.solver)
        phases.append(_phase(res3, "feasibility_fallback"))
        if res3.certified:
            final, final_pg, optimised = res3, pg_f, False
    status, reason = final.status, final.message
    if status == "optimal" and res.status != "optimal":
        how = "polished" if optimised else "objective NOT optimised, feasibility fallback"
        reason = f"optimise: {res.message}; {how}: {final.message}"
    if final.theta is not None:
        certified_margin = s.margin - final.slack.get("lmi", math.inf) / float(lo.min())
        if status == "optimal" and not certified_margin > 0:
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
    process : CoupledTanks with ``discretisation="euler"`` (else ``ValueError``).
    tau, beta : the time interval and contraction rate.
    region : ``{"x": [[lo1, hi1], [lo2, hi2]]}`` (or the box itself), ``lo > 0``.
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
    tau, beta = float(tau), float(beta)
    lo, hi = box[:, 0], box[:, 1]
    t0 = time.perf_counter()
    attempts = []
    for wd, ld in [(s.W_degree, s.L_degree), *map(tuple, s.fallback_degrees)]:
        sk = replace(s, W_degree=int(wd), L_degree=int(ld))
        att = _attempt(process, tau, beta, lo, hi, sk)
        attempts.append(att)
        if att.final.certified:
            break
    att = attempts[-1]
    s_used = att.settings
    final, pg, optimised, phases = att.final, att.pg, att.optimised, att.phases
    build_time = att.build_time
    wall = time.perf_counter() - t0
    status, reason = att.status, att.reason
    if len(attempts) > 1:
        tried = "; ".join(
            f"W_degree {a.settings.W_degree}, L_degree {a.settings.L_degree}: {a.status}"
            for a in attempts
        )
        reason = f"{reason} [degrees tried: {tried}]"

    zmin = float(np.sqrt(lo.min()))
    W_terms = L_terms = None
    margin = {
        "imposed": s.margin,
        "certified": None,
        "sampled_min_eig_Omega": None,
        "sampled_argmin_x": None,
        "sampled_on": f"{s.check_grid} x {s.check_grid} grid of the region (Euler model)",
        "note": "Omega >= r I imposed exactly on the region through T (Omega - r I) T; "
        "certified = r - slack(lmi) / min(z)^2 from the certificate's "
        "numerical error",
    }
    m_info: dict[str, Any] = {}
    objective = {"name": s.objective, "value": None, "optimised": optimised}
    if final.theta is not None:
        th = final.theta
        W_terms, L_terms = _extract(pg, th, s_used)
        margin["certified"] = s.margin - final.slack.get("lmi", math.inf) / zmin**2
    doc = {
        "schema_version": SCHEMA_VERSION,
        "kind": "ccmpc.metric",
        "tau": tau,
        "beta": beta,
        "status": status,
        "certified": status == "optimal",
        "reason": reason,
        "model": {
            "name": "coupled_tanks",
            "discretisation": "euler",
            "c1": float(process.c1),
            "c2": float(process.c2),
            "b": float(process.b),
            "equations": "x1+ = x1 - tau c1 sqrt(x1) + tau b u; "
            "x2+ = x2 + tau c2 (sqrt(x1) - sqrt(x2))",
        },
        "region": {"x": box.tolist()},
        "coordinates": {
            "W": "x2 (plant coordinates, cm): W(x) = sum_k C_k x2^k",
            "L": "z = sqrt(x): L(x) = sum_a C_a z1^a1 z2^a2 / (z1^d1 z2^d2), d = "
            "L.denominator_exponent",
            "M": "M(x) = W(x)^-1",
            "K": "K(x) = L(x) W(x)^-1",
        },
        "degrees": {
            "W": s_used.W_degree,
            "L": s_used.L_degree,
            "L_form": s.L_form,
            "lmi_polynomial_in_z": pg.lmi_degree,
        },
        "W": None if W_terms is None else {"variable": "x2", "terms": W_terms},
        "L": None
        if L_terms is None
        else {
            "variable": "z = sqrt(x)",
            "denominator_exponent": [1, 1] if s.L_form == "rational" else [0, 0],
            "terms": L_terms,
        },
        "formulation": {
            "lmi": "(tractable_con) with T = diag(z1 I, z2 I): T (Omega - r I) T SOS on the box "
            "(Putinar, g_i = (z_i - lo_i)(hi_i - z_i)), matrix SOS via y^T P(z) y",
            "W_bounds": "W - w_lo I and w_hi I - W SOS on the region's x2 interval",
            "scaling": {
                "z": {"center": pg.zscale.center.tolist(), "half_width": pg.zscale.half.tolist()},
                "x2_for_W": {
                    "center": pg.xscale.center.tolist(),
                    "half_width": pg.xscale.half.tolist(),
                },
            },
            "x2_next_range_over_region": list(pg.x2_next_range),
            "w_lo": s.w_lo,
            "basis": s.basis,
            "u_free": "W = W(x2) and x2+ does not depend on u, so (tractable_con) is u-free",
        },
        "objective": objective,
        "margin": margin,
        "m_lo": None,
        "m_hi": None,
        "m_bounds": m_info,
        "solver": {
            "name": final.solver,
            "status": final.status,
            "raw_status": final.raw_status,
            "message": final.message,
            "solve_time_s": float(sum(p["solve_time_s"] for p in phases)),
            "solve_time_all_attempts_s": float(
                sum(p["solve_time_s"] for a in attempts for p in a.phases)
            ),
            "build_time_s": build_time,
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
        },
        "certificate": {
            "gram_min_eig": final.gram_min_eig,
            "equality_residual": final.equality_residual,
            "slack": final.slack,
        },
        "problem_size": final.size,
        "config": {
            "plant": dict(plant) if plant is not None else None,
            "region": {"x": box.tolist()},
            "bounds": dict(bounds) if bounds is not None else None,
            "synthesis": dict(synthesis or {}),
            "synthesis_effective": asdict(s),
        },
        "created_by": f"ccmpc.metrics.synthesise (ccmpc {__version__})",
    }
    if final.theta is not None:
        metric = Metric.from_dict({**doc, "m_lo": 1.0, "m_hi": 1.0})  # evaluator for checks
        th = final.theta
        w_hi = float(pg.w_hi.coefficients(th)[0])
        lam_lo, lam_hi = _lambda_extremes(metric, lo[1], hi[1], s.bounds_grid)
        slack_lo, slack_hi = final.slack.get("W_lower"), final.slack.get("W_upper")
        if lam_lo > 0:
            doc["m_lo"], doc["m_hi"] = 1.0 / lam_hi, 1.0 / lam_lo
        cert_lo = s.w_lo - slack_lo if slack_lo is not None else None
        m_info.update(
            {
                "method": f"extreme eigenvalues of W(x2) on the region's x2 interval: grid of "
                f"{s.bounds_grid} points refined by bounded 1-D search (W depends on x2 "
                f"only); m_lo = 1 / max eig W, m_hi = 1 / min eig W",
                "min_eig_W": lam_lo,
                "max_eig_W": lam_hi,
                "cond_W": lam_hi / lam_lo if lam_lo > 0 else None,
                "certified_m_hi": 1.0 / cert_lo if cert_lo is not None and cert_lo > 0 else None,
                "certified_m_lo": 1.0 / (w_hi + slack_hi) if slack_hi is not None else None,
                "certified_cond_W": (w_hi + slack_hi) / cert_lo
                if slack_hi is not None and cert_lo is not None and cert_lo > 0
                else None,
            }
        )
        spans = {
            "x2_next_range_and_region": (
                min(lo[1], pg.x2_next_range[0]),
                max(hi[1], pg.x2_next_range[1]),
            )
        }
        if isinstance(bounds, Mapping) and "x" in bounds:
            spans["bounds_x2"] = tuple(float(v) for v in bounds["x"][1])
        for key, (a, b_) in spans.items():
            e_lo, e_hi = _lambda_extremes(metric, a, b_, s.bounds_grid)
            m_info[f"W_eig_on_{key}"] = {"interval": [a, b_], "min": e_lo, "max": e_hi}
        objective["value"] = float((pg.w_hi if pg.t is None else pg.t).coefficients(th)[0])
        if s.objective == "condition_number":
            objective["meaning"] = (
                "w_hi: w_lo I <= W(x2) <= w_hi I on the region, cond W <= w_hi/w_lo"
            )
        else:
            objective["meaning"] = (
                "t: L W^-1 L^T <= t on the region, i.e. |K dx|^2 <= t dx^T M dx "
                "and |K| <= sqrt(t / w_lo)"
            )
            objective["gain_bound_K"] = math.sqrt(max(objective["value"], 0.0) / s.w_lo)
        if lam_lo <= 0:  # an inaccurate W that is singular on the region: no diagnostics
            return doc
        g = np.linspace(0.0, 1.0, s.check_grid)
        X = np.array(
            [[lo[0] + a * (hi[0] - lo[0]), lo[1] + c * (hi[1] - lo[1])] for a in g for c in g]
        )
        eig = omega_min_eig(metric, process, X, tau, beta)
        k = int(np.argmin(eig))
        margin["sampled_min_eig_Omega"] = float(eig[k])
        margin["sampled_argmin_x"] = X[k].tolist()
        K = metric.K(X)
        KWK = (K @ metric.W(X) @ np.swapaxes(K, 1, 2))[:, 0, 0]
        objective["sampled"] = {
            "on": margin["sampled_on"],
            "max_norm_K": float(np.linalg.norm(K[:, 0, :], axis=1).max()),
            "max_K_W_Kt": float(KWK.max()),
            "cond_W": m_info["cond_W"],
        }
    return doc


# --------------------------------------------------------------------------------------------
# artifact and loader
# --------------------------------------------------------------------------------------------
def write(path: str | Path, doc: Mapping) -> None:
    """Write an artifact atomically (``ccmpc.io.write_json_atomic``)."""
    from ccmpc import io

    io.write_json_atomic(path, doc)


def _fail(src: str, fld: str, msg: str) -> ValueError:
    return ValueError(f"{src}: field {fld}: {msg}")


def _number(doc: Mapping, key: str, src: str, allow_none: bool = False) -> float | None:
    if key not in doc:
        raise _fail(src, key, "missing")
    v = doc[key]
    if v is None and allow_none:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise _fail(src, key, f"must be a finite number, got {v!r}")
    return float(v)


def _terms_array(
    doc: Any, src: str, fld: str, nexp: int, shape: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray]:
    if not isinstance(doc, Mapping) or not isinstance(doc.get("terms"), list) or not doc["terms"]:
        raise _fail(src, f"{fld}.terms", "must be a non-empty list of {exponent, coefficient}")
    exps, coefs = [], []
    for k, term in enumerate(doc["terms"]):
        f = f"{fld}.terms[{k}]"
        if not isinstance(term, Mapping):
            raise _fail(src, f, "must be a mapping")
        e = term.get("exponent")
        if (
            not isinstance(e, list)
            or len(e) != nexp
            or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in e)
        ):
            raise _fail(src, f"{f}.exponent", f"must be {nexp} non-negative integers, got {e!r}")
        try:
            c = np.asarray(term.get("coefficient"), dtype=float)
        except (TypeError, ValueError):
            raise _fail(src, f"{f}.coefficient", "must be a matrix of numbers") from None
        if c.shape != shape or not np.all(np.isfinite(c)):
            raise _fail(src, f"{f}.coefficient", f"must be a finite {shape[0]}x{shape[1]} matrix")
        exps.append(e)
        coefs.append(c)
    return np.array(exps, dtype=np.int64), np.array(coefs)


class Metric:
    """A stage-1 metric: ``W(x2)``, ``L(z)``, ``M = W^-1``, ``K = L W^-1``, plus its claims.

    Attributes ``tau``, ``beta``, ``region`` (``[[lo, hi], ...]``), ``status``, ``certified``,
    ``reason``, ``margin`` (the imposed ``r``), ``m_lo``, ``m_hi``, ``doc`` (the artifact).
    The NumPy methods take ``x`` of shape ``(2,)`` (or ``(N, 2)``, batched); the CasADi ones a
    column (SX/MX) of size 2. Evaluating a metric without ``W``/``L`` (infeasible, failed)
    raises ``ValueError``; an ``optimal_inaccurate`` metric evaluates but is not certified.
    """

    def __init__(self, doc: Mapping, source: str = "<metric>") -> None:
        src = str(source)
        if not isinstance(doc, Mapping):
            raise ValueError(f"{src}: the artifact must be a JSON object")
        if doc.get("schema_version") != SCHEMA_VERSION:
            raise _fail(
                src,
                "schema_version",
                f"must be {SCHEMA_VERSION}, got {doc.get('schema_version')!r}",
            )
        self.doc = dict(doc)
        self.source = src
        self.tau = _number(doc, "tau", src)
        if not self.tau > 0:
            raise _fail(src, "tau", "must be positive")
        self.beta = _number(doc, "beta", src)
        if not 0 < self.beta <= 1:
            raise _fail(src, "beta", "must be in (0, 1]")
        status = doc.get("status")
        if not isinstance(status, str) or not status:
            raise _fail(src, "status", f"must be a non-empty string, got {status!r}")
        self.status = status
        if "certified" in doc and doc["certified"] != (status == "optimal"):
            raise _fail(src, "certified", f"{doc['certified']!r} contradicts status {status!r}")
        self.certified = status == "optimal"
        self.reason = doc.get("reason")
        self.message = self.reason
        reg = doc.get("region")
        box = reg.get("x") if isinstance(reg, Mapping) else None
        try:
            arr = np.asarray(box, dtype=float)
        except (TypeError, ValueError):
            arr = np.zeros(0)
        if arr.shape != (2, 2) or not np.all(arr[:, 0] < arr[:, 1]):
            raise _fail(src, "region.x", f"must be two intervals [lo, hi], got {box!r}")
        self.region = arr.tolist()
        mg = doc.get("margin")
        if not isinstance(mg, Mapping):
            raise _fail(src, "margin", "must be a mapping with 'imposed'")
        self.margin = _number(mg, "imposed", src)
        self.m_lo = _number(doc, "m_lo", src, allow_none=True)
        self.m_hi = _number(doc, "m_hi", src, allow_none=True)
        W, L = doc.get("W"), doc.get("L")
        self._W = self._L = None
        if (W is None) != (L is None):
            raise _fail(src, "W" if W is None else "L", "W and L must both be present or null")
        if W is not None:
            self._W = _terms_array(W, src, "W", 1, (2, 2))
            if not np.allclose(self._W[1], np.swapaxes(self._W[1], 1, 2), rtol=0, atol=0):
                raise _fail(src, "W.terms", "coefficient matrices must be symmetric")
            self._L = _terms_array(L, src, "L", 2, (1, 2))
            d = L.get("denominator_exponent", [0, 0])
            if (
                not isinstance(d, list)
                or len(d) != 2
                or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in d)
            ):
                raise _fail(src, "L.denominator_exponent", f"must be 2 integers, got {d!r}")
            self._den = np.array(d, dtype=np.int64)
        elif self.certified:
            raise _fail(src, "W", f"status {status!r} needs W and L")
        if self.certified and (self.m_lo is None or self.m_hi is None):
            raise _fail(src, "m_lo" if self.m_lo is None else "m_hi", "needed when certified")
        if self.m_lo is not None and self.m_hi is not None and not 0 < self.m_lo <= self.m_hi:
            raise _fail(src, "m_lo", f"need 0 < m_lo <= m_hi, got {self.m_lo}, {self.m_hi}")

    @classmethod
    def from_dict(cls, doc: Mapping, source: str = "<metric>") -> Metric:
        """A :class:`Metric` from an in-memory artifact."""
        return cls(doc, source)

    # --- evaluation ------------------------------------------------------------------------
    def _need(self) -> None:
        if self._W is None:
            raise ValueError(
                f"{self.source}: metric tau={self.tau:g}, beta={self.beta:g} has "
                f"status {self.status!r}: no W/L to evaluate"
            )

    def W(self, x: Any) -> np.ndarray:
        """``W(x)`` (depends on ``x2`` only); ``(2,) -> (2, 2)``, ``(N, 2) -> (N, 2, 2)``."""
        self._need()
        x = np.asarray(x, dtype=float)
        x2 = x[..., 1]
        exps, coefs = self._W
        pw = x2[..., None] ** exps[:, 0]
        return np.einsum("...k,kij->...ij", pw, coefs)

    def M(self, x: Any) -> np.ndarray:
        """``M(x) = W(x)^-1``."""
        return np.linalg.inv(self.W(x))

    def L(self, x: Any) -> np.ndarray:
        """``L(x)``, shape ``(1, 2)`` (batched ``(N, 1, 2)``), in ``z = sqrt(max(x, 1e-12))``."""
        self._need()
        z = np.sqrt(np.maximum(np.asarray(x, dtype=float), SQRT_FLOOR))
        exps, coefs = self._L
        mon = np.prod(z[..., None, :] ** exps, axis=-1) / np.prod(z**self._den, axis=-1)[..., None]
        return np.einsum("...k,kij->...ij", mon, coefs)

    def K(self, x: Any) -> np.ndarray:
        """``K(x) = L(x) W(x)^-1``, shape ``(1, 2)`` (batched ``(N, 1, 2)``)."""
        W = self.W(x)
        L = self.L(x)
        return np.swapaxes(np.linalg.solve(W, np.swapaxes(L, -1, -2)), -1, -2)  # W symmetric

    def W_casadi(self, x: Any) -> Any:
        """``W`` as a CasADi 2x2 expression of the column ``x`` (SX or MX)."""
        self._need()
        x2 = x[1]
        exps, coefs = self._W
        zero = 0 * x2  # an expression of x's CasADi type
        ent = [[zero, zero], [zero, zero]]
        for e, c in zip(exps[:, 0], coefs, strict=True):
            p = x2 ** int(e) if e else 1
            for i in range(2):
                for j in range(2):
                    ent[i][j] = ent[i][j] + float(c[i, j]) * p
        return ca.vertcat(ca.horzcat(ent[0][0], ent[0][1]), ca.horzcat(ent[1][0], ent[1][1]))

    def M_casadi(self, x: Any) -> Any:
        """``M = W^-1`` by the explicit 2x2 inverse."""
        W = self.W_casadi(x)
        det = W[0, 0] * W[1, 1] - W[0, 1] * W[1, 0]
        return ca.vertcat(ca.horzcat(W[1, 1], -W[0, 1]), ca.horzcat(-W[1, 0], W[0, 0])) / det

    def L_casadi(self, x: Any) -> Any:
        """``L`` as a CasADi 1x2 expression (``z = sqrt(fmax(x, 1e-12))``)."""
        self._need()
        z1 = ca.sqrt(ca.fmax(x[0], SQRT_FLOOR))
        z2 = ca.sqrt(ca.fmax(x[1], SQRT_FLOOR))
        exps, coefs = self._L
        ent = [0 * z1, 0 * z1]
        for e, c in zip(exps, coefs, strict=True):
            mon = (z1 ** int(e[0]) if e[0] else 1) * (z2 ** int(e[1]) if e[1] else 1)
            for j in range(2):
                ent[j] = ent[j] + float(c[0, j]) * mon
        den = (z1 ** int(self._den[0]) if self._den[0] else 1) * (
            z2 ** int(self._den[1]) if self._den[1] else 1
        )
        return ca.horzcat(ent[0], ent[1]) / den

    def K_casadi(self, x: Any) -> Any:
        """``K = L W^-1`` as a CasADi 1x2 expression."""
        return ca.mtimes(self.L_casadi(x), self.M_casadi(x))

    def __repr__(self) -> str:
        return (
            f"Metric(tau={self.tau:g}, beta={self.beta:g}, status={self.status!r}, "
            f"margin={self.margin:g}, m_lo={self.m_lo}, m_hi={self.m_hi})"
        )


def load(path: str | Path) -> Metric:
    """Load and validate a ``results/metrics/tau{tau}_beta{beta}.json`` artifact.

    A missing, non-JSON or malformed file raises a one-line ``ValueError`` naming the file and
    the field.
    """
    from ccmpc import io

    return Metric(io.read_json(path), source=str(path))
