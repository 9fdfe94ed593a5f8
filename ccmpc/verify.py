"""Sampling-based verification of a stage-1 metric on the *true* model.

Synthesis (``ccmpc.metrics``) certifies a metric on a polynomial stand-in of the process with a
sum-of-squares programme. This module checks the certificate where it is used: on the plant
model itself (:mod:`ccmpc.models`, Euler or RK4 discretisation), at many sampled points, and
checks the property the MPC relies on, the feasibility of the contraction constraint
(shrinking_Rdist) with ``u`` in ``U``. Nothing here proves anything: a sample that passes is
evidence, a sample that fails is a counterexample.

Checks
------
1. **LMI** (tractable_con): ``Omega(x, u) = [[W(x+), A W + B L], [(A W + B L)^T, (1 - beta) W]]``
   with ``A = dF/dx``, ``B = dF/du`` at ``(x, u)``, ``x+ = F(x, u, tau)``, ``W``, ``L = K W`` at
   ``x``, on ``grid^2`` states times ``lmi_inputs`` inputs plus ``random`` random ``(x, u)``
   points of ``region x U``. Reported: ``min eig Omega``, the fraction with ``Omega > 0`` and
   with ``Omega >= r I`` (``r`` the synthesis margin), the worst point.
2. **Metric bounds**: ``m_lo I <= M(x) <= m_hi I`` at the same states.
3. **Constraint feasibility** (shrinking_Rdist): for sampled pairs ``(x, x*)``, ``x*`` an
   equilibrium with ``u* in U``, ``min_{u in U} d(F(x, u), x*) <= sqrt(1 - beta) d(x, x*)``?
   Also with ``u`` restricted to inputs keeping ``x+`` in ``X`` (the MPC's state bounds), and
   for the saturated and the unsaturated contraction controller (ctl int taus).
4. **Mutation support**: :func:`broken_metric` builds ``W' = S W S`` to show the checks bite.

Which distance
--------------
``d`` is the length of the shortest path *inside the contraction region* (widened to an endpoint
outside it, e.g. ``x+``), the distance the MPC constrains (its path nodes are bounded by
``region.x``), computed by :class:`BoxGeodesicSolver`. Outside the region the metric is an
uncertified polynomial extrapolation, and free geodesics use it: for the tau = 10 metric one
went to ``x2 = 27`` and was half as long as any path in the region; a quarter of the contraction
controller's (free) geodesics leave the region there (reported). ``Settings.geodesic_box =
"none"`` gives the free distance instead. The energy has local minima over paths (strongly for
the tau = 10 metric, condition number ~1e3), so each new problem is solved from several
starting paths (:class:`MultiStartDistance`), and the margins of a sample of pairs are
recomputed at a higher degree (``geodesic_check``).

The search over ``u`` (scalar input)
------------------------------------
Sampling ``u_grid`` inputs per pair costs ``pairs x u_grid`` geodesics (8e5 for the defaults).
Instead, per pair, ``phi(u) = d(F(x, u), x*)^2`` (the geodesic energy) is minimised over
``U = [lo, hi]`` by a *safeguarded projected Newton* iteration that uses, from every geodesic
solve, both ``phi`` and its exact derivative: by the envelope theorem ``dphi/du =
(dE/dx)(z*, x+, x*) dF/du`` with ``E`` the discrete energy at the converged interior nodes
``z*`` (``grad_z E = 0``). The curvature is the secant of ``phi'`` once two points are known,
and first the constant-metric value ``2 B^T M(x+) B`` (exact when ``M`` is constant, where
``phi`` is a quadratic in ``u`` because ``x+`` is affine in ``u``). A bracket ``[a, b]`` is
shrunk with the sign of ``phi'``; steps leaving it are replaced by bisection (or by a not yet
visited bound of ``U``); the iteration stops at a KKT point (``phi' = 0`` inside, or ``phi'``
pointing out of ``U`` at a bound) to ``u_tol = 1e-4 (hi - lo) / (u_grid - 1)``. Started at the
controller's saturated input, it takes 2-4 geodesic solves per pair after a multi-start first
one; the later solves continue (warm start) from the previous ``u``.

Why this is exact enough: it returns a KKT point over the *continuous* interval, at least as good
as the best of ``u_grid`` sampled values whenever ``phi`` is unimodal on ``U`` (the sampled
reachable set ``{F(x, u)}`` is a segment, and ``d(., x*)`` is convex along it for a constant
metric). Unimodality is not assumed blindly: the ``check_pairs`` pairs with the smallest margin
(the infeasibility claims) and as many random ones are re-searched by brute force over all
``u_grid`` inputs (continuation in both directions), and the largest amount by which the grid
beat the Newton search is reported (``grid_check.max_improvement``; ``<= 0`` up to the geodesic
tolerance means the search was exact).

``m > 1`` inputs are not supported (``NotImplementedError``): the coupled tanks have one pump.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from ccmpc.geodesic import DEFAULT_DEGREE, GeodesicResult, GeodesicSolver
from ccmpc.models import CoupledTanks, Process

PAIR_COLUMNS = [
    "x1", "x2", "xs1", "xs2", "u_star", "d", "u_min", "d_next_min", "ratio_min", "margin",
    "feasible", "x_next1", "x_next2", "next_in_bounds", "next_in_region", "u_ctrl",
    "u_ctrl_unsat", "saturated", "d_controller", "ctrl_geodesic_leaves_region", "d_next_ctrl",
    "ratio_ctrl", "ctrl_feasible",
    "d_next_unsat", "unsat_feasible", "n_solves", "converged", "grid_checked", "u_grid_best",
    "d_next_grid", "admissible", "d_next_min_in_X", "margin_in_X", "feasible_in_X",
]
"""Columns of the per-pair table (``feasibility.pairs``); booleans as 0/1 in CSV."""


# --------------------------------------------------------------------------------------------
# settings
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Settings:
    """Sample sizes and tolerances of a verification run.

    ``grid``, ``random``, ``pairs``, ``u_grid``, ``seed`` come from the config's
    ``verification`` section; the rest are fixed defaults of this module.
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


def _box(b: Any, name: str) -> np.ndarray:
    arr = np.asarray(b, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 2 or np.any(arr[:, 0] >= arr[:, 1]):
        raise ValueError(f"{name} must be a list of [lo, hi] intervals with lo < hi, got {b!r}")
    return arr


def _nanmean(v: np.ndarray) -> float | None:
    v = np.asarray(v, float)
    return None if np.all(np.isnan(v)) else float(np.nanmean(v))


def _inside(X: np.ndarray, box: np.ndarray, tol: float = 1e-12) -> np.ndarray:
    return np.all((X >= box[:, 0] - tol) & (X <= box[:, 1] + tol), axis=1)


# --------------------------------------------------------------------------------------------
# batch dynamics and metric evaluation
# --------------------------------------------------------------------------------------------
def _tanks_rhs(p: CoupledTanks, X: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``f_c(x) + B_c u`` and its Jacobian ``df_c/dx`` for points ``X (N, 2)``, ``U (N, 1)``.

    ``sqrt`` is ``sqrt(max(x, 0))`` as in the model; its derivative is taken as 0 for ``x <= 0``
    (where the model's own Jacobian is undefined).
    """
    q = np.sqrt(np.maximum(X, 0.0))
    with np.errstate(divide="ignore"):
        dq = np.where(X > 0, 0.5 / np.where(X > 0, q, 1.0), 0.0)
    f = np.empty_like(X)
    f[:, 0] = -p.c1 * q[:, 0] + p.b * U[:, 0]
    f[:, 1] = p.c2 * (q[:, 0] - q[:, 1])
    J = np.zeros((X.shape[0], 2, 2))
    J[:, 0, 0] = -p.c1 * dq[:, 0]
    J[:, 1, 0] = p.c2 * dq[:, 0]
    J[:, 1, 1] = -p.c2 * dq[:, 1]
    return f, J


def _tanks_batch(p: CoupledTanks, X: np.ndarray, U: np.ndarray, tau: float):
    N = X.shape[0]
    Bc = np.broadcast_to(p.B_c, (N, 2, 1))
    if p.discretisation == "euler":
        f, J = _tanks_rhs(p, X, U)
        return X + tau * f, np.eye(2) + tau * J, tau * np.array(Bc)
    # RK4 on the state and its variational equations (Phi = dx/dx0, Psi = dx/du): for an
    # explicit Runge-Kutta method this *is* the derivative of the discrete map.
    steps = p.substeps(tau)
    h = tau / steps
    x, Phi, Psi = X.copy(), np.broadcast_to(np.eye(2), (N, 2, 2)).copy(), np.zeros((N, 2, 1))
    for _ in range(steps):
        k = []
        xs, Ps, Qs = x, Phi, Psi
        for c in (0.0, 0.5, 0.5, 1.0):
            if k:
                kx, kP, kQ = k[-1]
                xs, Ps, Qs = x + c * h * kx, Phi + c * h * kP, Psi + c * h * kQ
            f, J = _tanks_rhs(p, xs, U)
            k.append((f, J @ Ps, J @ Qs + Bc))
        x = x + (h / 6) * (k[0][0] + 2 * k[1][0] + 2 * k[2][0] + k[3][0])
        Phi = Phi + (h / 6) * (k[0][1] + 2 * k[1][1] + 2 * k[2][1] + k[3][1])
        Psi = Psi + (h / 6) * (k[0][2] + 2 * k[1][2] + 2 * k[2][2] + k[3][2])
    return x, Phi, Psi


_CASADI_CACHE: dict = {}


def _casadi_batch(process: Process, X: np.ndarray, U: np.ndarray, tau: float):
    key = (id(process), float(tau))
    if key not in _CASADI_CACHE:
        x = ca.SX.sym("x", process.n)
        u = ca.SX.sym("u", process.m)
        xn = process.step(x, u, tau)
        _CASADI_CACHE[key] = ca.Function("F_jac", [x, u], [xn, ca.jacobian(xn, x),
                                                         ca.jacobian(xn, u)])
    F = _CASADI_CACHE[key]
    N, n, m = X.shape[0], process.n, process.m
    xn, A, B = F.map(N)(X.T, U.T)
    return (np.array(xn).T, np.array(A).reshape(n, N, n).transpose(1, 0, 2),
            np.array(B).reshape(n, N, m).transpose(1, 0, 2))


def batch_dynamics(process: Process, X: Any, U: Any, tau: float,
                   method: str = "auto") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``x+ = F(x, u, tau)``, ``A = dF/dx`` and ``B = dF/du`` at many points, (sys_dist_nom).

    Parameters
    ----------
    process : Process
    X, U : arrays ``(N, n)``, ``(N, m)``
    tau : float
    method : ``"auto"`` | ``"closed_form"`` | ``"casadi"``
        ``closed_form`` (vectorised NumPy, coupled tanks only; RK4 with its variational
        equations for the ``exact`` discretisation); ``casadi`` maps the model's own CasADi
        Jacobian over the points (any process; slow for ``exact`` with many substeps);
        ``auto`` picks the closed form when available.

    Returns
    -------
    (x_next (N, n), A (N, n, n), B (N, n, m))
    """
    X = np.atleast_2d(np.asarray(X, dtype=float))
    U = np.asarray(U, dtype=float).reshape(X.shape[0], process.m)
    if method == "auto":
        method = "closed_form" if isinstance(process, CoupledTanks) else "casadi"
    if method == "closed_form":
        if not isinstance(process, CoupledTanks):
            raise ValueError(f"no closed-form Jacobian for {type(process).__name__}")
        return _tanks_batch(process, X, U, float(tau))
    if method == "casadi":
        return _casadi_batch(process, X, U, float(tau))
    raise ValueError(f"method must be auto, closed_form or casadi, got {method!r}")


class MetricBatch:
    """``W``, ``L = K W`` and ``M`` of a metric at many points through its CasADi expressions.

    One SX function of ``x`` built from ``metric.W_casadi``, ``metric.K_casadi`` and
    ``metric.M_casadi`` and mapped over the points (the NumPy methods are per point); the two
    are compared by :func:`numpy_casadi_discrepancy`.
    """

    def __init__(self, metric: Any, n: int):
        x = ca.SX.sym("x", n)
        W = ca.SX(metric.W_casadi(x))
        K = ca.SX(metric.K_casadi(x))
        M = ca.SX(metric.M_casadi(x))
        self.n, self.m = n, K.shape[0]
        self._f = ca.Function("metric_batch", [x], [W, ca.mtimes(K, W), M])

    def __call__(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(W (N, n, n), L (N, m, n), M (N, n, n))`` at the rows of ``X``."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        N, n, m = X.shape[0], self.n, self.m
        W, L, M = self._f.map(N)(X.T)
        return (np.array(W).reshape(n, N, n).transpose(1, 0, 2),
                np.array(L).reshape(m, N, n).transpose(1, 0, 2),
                np.array(M).reshape(n, N, n).transpose(1, 0, 2))


def numpy_casadi_discrepancy(metric: Any, X: np.ndarray) -> float:
    """Largest ``|.|`` difference between the NumPy ``W, L, M`` and the CasADi ones at ``X``."""
    W, L, M = MetricBatch(metric, X.shape[1])(X)
    worst = 0.0
    for k, x in enumerate(X):
        for a, b in ((metric.W(x), W[k]), (metric.L(x), L[k]), (metric.M(x), M[k])):
            b = np.asarray(b).reshape(np.shape(a))
            worst = max(worst, float(np.max(np.abs(np.asarray(a, float) - b))))
    return worst


def omega(W: np.ndarray, W_next: np.ndarray, A: np.ndarray, B: np.ndarray, L: np.ndarray,
          beta: float) -> np.ndarray:
    """The matrix of (tractable_con) at a batch of points, shape ``(N, 2n, 2n)``.

    ``[[W(x+), A W + B L], [(A W + B L)^T, (1 - beta) W]]``; ``W, W_next, A: (N, n, n)``,
    ``B: (N, n, m)``, ``L: (N, m, n)``.
    """
    N, n = W.shape[0], W.shape[1]
    G = A @ W + B @ L
    out = np.empty((N, 2 * n, 2 * n))
    out[:, :n, :n] = W_next
    out[:, :n, n:] = G
    out[:, n:, :n] = np.swapaxes(G, 1, 2)
    out[:, n:, n:] = (1.0 - beta) * W
    return 0.5 * (out + np.swapaxes(out, 1, 2))


# --------------------------------------------------------------------------------------------
# 1 + 2: LMI and metric bounds
# --------------------------------------------------------------------------------------------
def grid_axes(region: np.ndarray, grid: int) -> list[np.ndarray]:
    """The ``grid`` values per state axis of the region (bounds included)."""
    return [np.linspace(lo, hi, grid) for lo, hi in region]


def sample_lmi_points(region: Any, u_bounds: Any, settings: Settings,
                      rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, int]:
    """Points of ``region x U``: the state grid times ``lmi_inputs`` inputs, then random points.

    Returns ``(X (N, n), U (N, m), n_grid)`` with the first ``n_grid = grid^n * lmi_inputs``
    rows the grid (state-major: the inputs of one state are consecutive).
    """
    region, u_bounds = _box(region, "region"), _box(u_bounds, "u_bounds")
    axes = grid_axes(region, settings.grid)
    states = np.stack([g.ravel() for g in np.meshgrid(*axes, indexing="ij")], axis=1)
    u_axes = [np.linspace(lo, hi, settings.lmi_inputs) for lo, hi in u_bounds]
    inputs = np.stack([g.ravel() for g in np.meshgrid(*u_axes, indexing="ij")], axis=1)
    Xg = np.repeat(states, inputs.shape[0], axis=0)
    Ug = np.tile(inputs, (states.shape[0], 1))
    Xr = rng.uniform(region[:, 0], region[:, 1], size=(settings.random, region.shape[0]))
    Ur = rng.uniform(u_bounds[:, 0], u_bounds[:, 1], size=(settings.random, u_bounds.shape[0]))
    return np.vstack([Xg, Xr]), np.vstack([Ug, Ur]), Xg.shape[0]


def lmi_min_eigenvalues(metric: Any, process: Process, X: Any, U: Any, tau: float, beta: float,
                        method: str = "auto") -> tuple[np.ndarray, ...]:
    """``min eig Omega(x, u)`` of (tractable_con) at the rows of ``X``, ``U`` on the true model.

    Returns ``(eig (N,), x_next (N, n), W (N, n, n), M (N, n, n))``.
    """
    X = np.atleast_2d(np.asarray(X, dtype=float))
    Xn, A, B = batch_dynamics(process, X, U, tau, method=method)
    mb = MetricBatch(metric, process.n)
    W, L, M = mb(X)
    W_next = mb(Xn)[0]
    eig = np.linalg.eigvalsh(omega(W, W_next, A, B, L, beta))[:, 0]
    return eig, Xn, W, M


@dataclass
class LMIResult:
    """Outcome of the LMI check (tractable_con) and the metric-bound check on the true model."""

    n_points: int
    min_eig: float
    fraction_pd: float
    margin: float
    min_eig_minus_margin: float
    fraction_margin: float
    worst: dict
    fraction_next_outside_region: float
    min_eig_next_in_region: float
    jacobian_method: str
    numpy_casadi_max_diff: float
    bounds: dict
    map_axes: list = field(repr=False, default_factory=list)
    map_min_eig: np.ndarray = field(repr=False, default_factory=lambda: np.zeros((0, 0)))
    eig: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))

    def summary(self) -> dict:
        out = asdict(self)
        for key in ("map_axes", "map_min_eig", "eig"):
            out.pop(key)
        return out


def check_lmi(metric: Any, process: Process, region: Any, u_bounds: Any, settings: Settings,
              tau: float | None = None, beta: float | None = None,
              method: str = "auto") -> LMIResult:
    """Check (tractable_con) and ``m_lo I <= M <= m_hi I`` at sampled points of ``region x U``.

    ``tau``, ``beta`` default to the metric's; the margin ``r`` is ``metric.margin`` (0 if
    absent). The map is ``min_u min eig Omega`` on the state grid, shape ``(grid,) * n``
    (``ij`` indexing: axis ``i`` is ``x_{i+1}``).
    """
    tau = float(metric.tau if tau is None else tau)
    beta = float(metric.beta if beta is None else beta)
    region_a = _box(region, "region")
    rng = np.random.default_rng(settings.seed)
    X, U, n_grid = sample_lmi_points(region_a, u_bounds, settings, rng)
    if method == "auto":
        method = "closed_form" if isinstance(process, CoupledTanks) else "casadi"
    eig, Xn, W, M = lmi_min_eigenvalues(metric, process, X, U, tau, beta, method)
    r = float(getattr(metric, "margin", 0.0) or 0.0)
    k = int(np.argmin(eig))
    next_out = ~_inside(Xn, region_a)
    n_in = int((~next_out).sum())
    grid_shape = (settings.grid,) * process.n
    map_min = eig[:n_grid].reshape(*grid_shape, settings.lmi_inputs ** process.m).min(axis=-1)

    # Metric bounds at the distinct states (the grid states, the random states).
    states = np.vstack([X[:n_grid:settings.lmi_inputs ** process.m], X[n_grid:]])
    Ms = M[np.r_[0:n_grid:settings.lmi_inputs ** process.m, n_grid:X.shape[0]]]
    mev = np.linalg.eigvalsh(0.5 * (Ms + np.swapaxes(Ms, 1, 2)))
    m_lo = getattr(metric, "m_lo", None)
    m_hi = getattr(metric, "m_hi", None)
    rtol = 1e-9
    lo_ok = mev[:, 0] >= (m_lo * (1 - rtol) if m_lo is not None else -np.inf)
    hi_ok = mev[:, -1] <= (m_hi * (1 + rtol) if m_hi is not None else np.inf)
    Wm = W[np.r_[0:n_grid:settings.lmi_inputs ** process.m, n_grid:X.shape[0]]]
    inv_err = float(np.max(np.abs(Ms @ Wm - np.eye(process.n))))
    kb = int(np.argmin(mev[:, 0]))
    kt = int(np.argmax(mev[:, -1]))
    bounds = {
        "n_states": int(states.shape[0]),
        "m_lo_claimed": m_lo, "m_hi_claimed": m_hi,
        "min_eig_M": float(mev[:, 0].min()), "max_eig_M": float(mev[:, -1].max()),
        "argmin_eig_M": states[kb], "argmax_eig_M": states[kt],
        "fraction_lower_ok": float(lo_ok.mean()), "fraction_upper_ok": float(hi_ok.mean()),
        "fraction_ok": float((lo_ok & hi_ok).mean()),
        "max_abs_MW_minus_I": inv_err,
    }
    pick = rng.choice(states.shape[0], size=min(20, states.shape[0]), replace=False)
    return LMIResult(
        n_points=int(X.shape[0]),
        min_eig=float(eig[k]),
        fraction_pd=float((eig > 0).mean()),
        margin=r,
        min_eig_minus_margin=float(eig[k] - r),
        fraction_margin=float((eig >= r).mean()),
        worst={"x": X[k], "u": U[k], "x_next": Xn[k], "min_eig": float(eig[k]),
               "x_next_in_region": bool(not next_out[k])},
        fraction_next_outside_region=float(next_out.mean()),
        min_eig_next_in_region=float(eig[~next_out].min()) if n_in else float("nan"),
        jacobian_method=method,
        numpy_casadi_max_diff=numpy_casadi_discrepancy(metric, states[pick]),
        bounds=bounds,
        map_axes=grid_axes(region_a, settings.grid),
        map_min_eig=map_min,
        eig=eig,
    )


# --------------------------------------------------------------------------------------------
# 3: feasibility of the contraction constraint (shrinking_Rdist)
# --------------------------------------------------------------------------------------------
def sample_pairs(process: Process, region: Any, u_bounds: Any, n_pairs: int,
                 rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pairs ``(x, x*)``: ``x`` uniform in the region, ``x*`` an equilibrium in it with ``u*`` in U.

    For the coupled tanks the equilibria are ``x* = (h, h)``; ``h`` is uniform on the part of
    the diagonal inside the region, rejecting targets whose ``u*`` leaves ``U``.

    Returns ``(X (P, n), X_star (P, n), U_star (P, m))``.
    """
    region, u_bounds = _box(region, "region"), _box(u_bounds, "u_bounds")
    if not isinstance(process, CoupledTanks):
        raise NotImplementedError(f"equilibrium sampling for {type(process).__name__}")
    h_lo, h_hi = float(region[:, 0].max()), float(region[:, 1].min())
    if not h_lo < h_hi:
        raise ValueError("the region contains no equilibrium x* = (h, h)")
    X = rng.uniform(region[:, 0], region[:, 1], size=(n_pairs, process.n))
    Xs = np.empty_like(X)
    Us = np.empty((n_pairs, process.m))
    k = 0
    for _ in range(1000):
        h = rng.uniform(h_lo, h_hi, size=n_pairs)
        for hk in h:
            xs = np.full(process.n, hk)
            us = process.equilibrium_input(xs)
            if _inside(us[None], u_bounds)[0]:
                Xs[k], Us[k] = xs, us
                k += 1
                if k == n_pairs:
                    return X, Xs, Us
    raise ValueError("no equilibrium in the region has its input u* in U")


class BoxGeodesicSolver:
    """Minimum-energy geodesics whose interior nodes stay in a box (the contraction region).

    The same discretisation as :class:`ccmpc.geodesic.GeodesicSolver` (its
    ``energy_function``: CGL nodes, Clenshaw-Curtis quadrature), minimised by a projected
    Newton method (Bertsekas 1982) over the box: variables at a bound with the gradient pushing
    outwards are fixed, a Newton step (eigenvalue-modified Hessian if not positive definite) on
    the others, a projected Armijo backtracking. Without active bounds it is the unconstrained
    solver. Why a box: outside the region the metric is an extrapolated polynomial, certified
    nowhere, and unconstrained geodesics can exploit it (for the tau = 10 metric one went to
    ``x2 = 27`` where ``W`` is large and ``M`` small, halving the length), so the certified
    distance is the one over paths in the region; the MPC imposes the same box on its path
    nodes (``path_bounds = region.x``). An endpoint outside the region (``x+`` may leave it)
    widens the box to it: the smallest box holding the region and both endpoints (else the
    path would have to jump into the region between two nodes, an artefact of the degree).
    Warm starts as in :class:`GeodesicSolver` (the last converged path shifted to the new
    endpoints, projected, kept only if its energy beats the projected straight line's).
    """

    def __init__(self, M: Any, n: int, degree: int, box: Any, tol: float = 1e-10,
                 max_iter: int = 60):
        base = GeodesicSolver(M, n, degree=degree)
        self.n, self.degree, self.tol, self.max_iter = n, base.degree, tol, max_iter
        self.s = base.s
        self.energy_function = base.energy_function
        D = self.degree
        box = _box(box, "box")
        self.box = box
        self.lo = np.tile(box[:, 0], D - 1)
        self.hi = np.tile(box[:, 1], D - 1)
        # the evaluation core (energy, gradient, Hessian in the interior nodes) is the
        # unconstrained solver's; its node array holds this solver's endpoints too
        self._base = base
        self._C = base._C
        self._s_int = base._s_int
        self._E = base._energy
        self._EgH = base._evaluate
        self._prev: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def reset(self) -> None:
        self._prev = None

    def corner_start(self, x: np.ndarray, y: np.ndarray, axis: int) -> np.ndarray:
        """Interior nodes of the L-shaped path ``x -> corner -> y`` moving ``axis`` first."""
        corner = np.array(x, dtype=float)
        corner[axis] = y[axis]
        s = self._s_int
        return np.where(s <= 0.5, x + 2 * s * (corner - x), corner + (2 * s - 1) * (y - corner))

    def _set_box(self, x: np.ndarray, y: np.ndarray) -> None:
        # the region, widened to the endpoints if they lie outside it
        D = self.degree
        self._C[0], self._C[-1] = x, y
        self.lo = np.tile(np.minimum(self.box[:, 0], np.minimum(x, y)), D - 1)
        self.hi = np.tile(np.maximum(self.box[:, 1], np.maximum(x, y)), D - 1)

    def initial_energy(self, x: np.ndarray, y: np.ndarray, init: np.ndarray) -> float:
        """Energy of the starting path ``init`` (interior nodes), projected onto the box."""
        self._set_box(np.asarray(x, float), np.asarray(y, float))
        return self._E(np.clip(np.asarray(init, float).ravel(), self.lo, self.hi))

    def warm_interior(self, x: np.ndarray, y: np.ndarray) -> np.ndarray | None:
        """The last converged path shifted to the endpoints ``x``, ``y`` (None if none)."""
        if self._prev is None:
            return None
        px, py, pz = self._prev
        return pz + (1.0 - self._s_int) * (x - px) + self._s_int * (y - py)

    def set_warm(self, result: GeodesicResult) -> None:
        """Make ``result`` (a converged path) the next warm start."""
        if result.converged:
            path = result.path
            self._prev = (path[0].copy(), path[-1].copy(), path[1:-1].copy())

    def solve(self, x: Any, y: Any, warm_start: bool = True,
              init: np.ndarray | None = None) -> GeodesicResult:
        """The box-constrained minimum-energy path from ``x`` to ``y``.

        ``init``: interior node values ``(D - 1, n)`` to start from instead of the straight
        line (and the warm start).
        """
        x = np.asarray(x, dtype=float).reshape(self.n)
        y = np.asarray(y, dtype=float).reshape(self.n)
        D, n = self.degree, self.n
        self._set_box(x, y)
        if init is not None:
            warm_start = False
            line = np.asarray(init, dtype=float).ravel()
        else:
            line = ((1.0 - self._s_int) * x + self._s_int * y).ravel()
        lo, hi = self.lo, self.hi
        mini, maxi = np.minimum, np.maximum
        z = mini(maxi(line, lo), hi)
        E = self._E(z)
        if warm_start and self._prev is not None:
            zw = mini(maxi(self.warm_interior(x, y).ravel(), lo), hi)
            Ew = self._E(zw)
            if Ew < E:
                z, E = zw, Ew
        converged, it, pgn = False, 0, np.inf
        eps = 1e-12 * (hi - lo)
        lo_e, hi_e = lo + eps, hi - eps
        while True:
            E, g, H = self._EgH(z)
            bound = ((z <= lo_e) & (g > 0)) | ((z >= hi_e) & (g < 0))
            all_free = not bound.any()
            if all_free:
                pgn = float(np.abs(g).max())
            else:
                free = ~bound
                pgn = float(np.abs(g[free]).max()) if free.any() else 0.0
            if pgn <= self.tol * max(1.0, math.sqrt(max(E, 0.0))):
                converged = True
                break
            if it >= self.max_iter or not math.isfinite(E):
                break
            it += 1
            Hf = H if all_free else H[np.ix_(free, free)]
            gf = g if all_free else g[free]
            step_f = GeodesicSolver._newton_step(Hf, gf)
            if all_free:
                step = step_f
            else:
                step = np.zeros_like(z)
                step[free] = step_f
            t = 1.0
            for _ in range(40):
                z_t = mini(maxi(z + t * step, lo), hi)
                E_t = self._E(z_t)
                if math.isfinite(E_t) and E_t <= E + 1e-4 * float(g @ (z_t - z)) + 1e-14 * abs(E):
                    break
                t *= 0.5
            else:
                converged = pgn <= 1e-6 * max(1.0, math.sqrt(max(E, 0.0)))
                break
            z = z_t
        path = np.empty((D + 1, n))
        path[0], path[-1] = x, y
        path[1:-1] = z.reshape(D - 1, n)
        self._prev = (x.copy(), y.copy(), path[1:-1].copy()) if converged else None
        return GeodesicResult(math.sqrt(max(E, 0.0)), E, self.s.copy(), path, it, converged,
                              pgn)

    def distance(self, x: Any, y: Any, warm_start: bool = True) -> float:
        return self.solve(x, y, warm_start).distance


def make_geodesic_solver(metric: Any, n: int, degree: int, box: Any | None) -> Any:
    """:class:`BoxGeodesicSolver` on ``box``, or the free :class:`GeodesicSolver` if None."""
    if box is None:
        return GeodesicSolver(metric.M_casadi, n, degree=degree)
    return BoxGeodesicSolver(metric.M_casadi, n, degree, box)


def multistart_solve(solver: BoxGeodesicSolver, x: np.ndarray, y: np.ndarray,
                     k: int | None = None, warm: np.ndarray | None = None) -> GeodesicResult:
    """The best geodesic from several starting paths: the straight line, the L-shaped paths
    (one per axis), and ``warm`` (interior nodes) if given; Newton runs from the ``k`` of
    lowest initial energy (all if None); the result of least energy is returned."""
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    s = solver._s_int
    starts = [(1.0 - s) * x + s * y] + [solver.corner_start(x, y, a) for a in range(solver.n)]
    if warm is not None:
        starts.append(np.asarray(warm, dtype=float).reshape(solver.degree - 1, solver.n))
    if k is not None and k < len(starts):
        E0 = [solver.initial_energy(x, y, z0) for z0 in starts]
        starts = [starts[j] for j in np.argsort(E0)[:k]]
    best = None
    for z0 in starts:
        r = solver.solve(x, y, init=z0)
        if best is None or r.energy < best.energy or (r.converged and not best.converged and
                                                      r.energy <= best.energy * (1 + 1e-9)):
            best = r
    solver.set_warm(best)
    return best


class MultiStartDistance:
    """Geodesic distances robust to the local minima of the discrete energy.

    The energy can have several local minima over paths. For the tau = 10 metric (condition
    number ~1e3, ``W`` growing with ``x2``) a solve from one starting path was up to 14% too
    long at a quarter of 300 sampled pairs. A *fresh* solve therefore runs Newton from several
    starting paths and keeps the least energy; it becomes the warm start of the next solves,
    which *follow* it (continuation: small moves of an endpoint, e.g. ``x+(u)`` as ``u``
    moves). With the region box (:class:`BoxGeodesicSolver`) the starts are the last path
    shifted to the new endpoints, the straight line and the two L-shaped paths; on 300 pairs
    of the tau = 10 metric no other combination tried found a shorter path. Without a box
    (the free :class:`GeodesicSolver`) they are the warm start and the straight line, one
    solver each, whose roles swap when the line wins.
    """

    def __init__(self, metric: Any, n: int, degree: int, box: Any | None):
        self.box = box
        self._follow = make_geodesic_solver(metric, n, degree, box)
        self._spare = make_geodesic_solver(metric, n, degree, box) if box is None else None
        self.degree = self._follow.degree
        self.energy_function = self._follow.energy_function
        self.n_solves = 0

    def fresh(self, x: np.ndarray, y: np.ndarray, hint: Any = None,
              k: int | None = None) -> Any:
        """The best of several starting paths (see the class docstring); ``hint``, a
        geodesic of a nearby problem, replaces the last path as the shifted start; ``k``
        limits Newton to the ``k`` starts of least initial energy."""
        if self.box is not None:
            if hint is not None and hint.converged:
                s = self._follow._s_int
                warm = hint.path[1:-1] + (1.0 - s) * (x - hint.path[0]) + s * (y - hint.path[-1])
            else:
                warm = self._follow.warm_interior(x, y)
            n_starts = 3 + (warm is not None)
            self.n_solves += n_starts if k is None else min(k, n_starts)
            return multistart_solve(self._follow, x, y, k=k, warm=warm)
        a = self._follow.solve(x, y)
        b = self._spare.solve(x, y, warm_start=False)
        self.n_solves += 2
        if b.energy < a.energy or (b.converged and not a.converged and
                                   b.energy <= a.energy * (1 + 1e-9)):
            self._follow, self._spare = self._spare, self._follow
            return b
        return a

    def follow(self, x: np.ndarray, y: np.ndarray) -> Any:
        """One solve warm-started from the last (continuation)."""
        self.n_solves += 1
        return self._follow.solve(x, y)


class _NextDistance:
    """``phi(u) = d(F(x, u), x*)^2`` and ``dphi/du`` through :class:`MultiStartDistance`."""

    def __init__(self, metric: Any, process: Process, tau: float, degree: int,
                 box: Any | None = None):
        self.process, self.tau, self.metric = process, tau, metric
        self.geo = MultiStartDistance(metric, process.n, degree, box)
        z = ca.SX.sym("z", (self.geo.degree - 1) * process.n)
        x = ca.SX.sym("x", process.n)
        y = ca.SX.sym("y", process.n)
        E = self.geo.energy_function(z, x, y)
        self._grad = ca.Function("dE_dx", [z, x, y], [ca.gradient(E, x)])

    @property
    def n_solves(self) -> int:
        return self.geo.n_solves

    def __call__(self, x: np.ndarray, u: float, x_star: np.ndarray, fresh: bool = False,
                 hint: Any = None) -> tuple[float, float, dict]:
        """``(phi, dphi/du, info)`` at ``u``; ``fresh`` starts a new continuation (``hint``:
        see :meth:`MultiStartDistance.fresh`)."""
        xn, _, B = batch_dynamics(self.process, x[None], np.array([[u]]), self.tau)
        xn, B = xn[0], B[0, :, 0]
        res = self.geo.fresh(xn, x_star, hint) if fresh else self.geo.follow(xn, x_star)
        g = 0.0
        if res.distance > 0:
            dEdx = np.array(self._grad(res.path[1:-1].ravel(), xn, x_star)).ravel()
            g = float(dEdx @ B)
        return float(res.energy), g, {"x_next": xn, "B": B, "converged": bool(res.converged)}

    def curvature(self, x_next: np.ndarray, B: np.ndarray) -> float:
        """``2 B^T M(x+) B``: ``phi''`` for a constant metric (``x+`` affine in ``u``)."""
        return float(2.0 * B @ np.asarray(self.metric.M(x_next), float) @ B)


def minimise_next_distance(phi: _NextDistance, x: np.ndarray, x_star: np.ndarray, lo: float,
                           hi: float, u0: float, u_tol: float, max_iter: int = 20,
                           confirm: bool = False, hint: Any = None) -> dict:
    """Minimise ``d(F(x, u), x*)`` over ``u in [lo, hi]`` (safeguarded projected Newton).

    See the module docstring. The first solve is a fresh multi-start one
    (:class:`MultiStartDistance`, with ``hint``, e.g. the geodesic of ``d(x, x*)``), the others
    continue from it; ``confirm`` re-solves fresh at the minimiser. Returns ``{u, energy,
    distance, x_next, converged, n_evaluations, cache}`` with ``cache`` every evaluated
    ``u -> (energy, derivative)``.
    """
    cache: dict[float, tuple[float, float]] = {}
    info_of: dict[float, dict] = {}

    def ev(u: float, fresh: bool = False) -> tuple[float, float]:
        if u not in cache or fresh:
            E, g, info = phi(x, u, x_star, fresh=fresh or not cache, hint=hint)
            if u not in cache or E < cache[u][0]:
                cache[u], info_of[u] = (E, g), info
        return cache[u]

    a, b = lo, hi
    u = float(np.clip(u0, lo, hi))
    E, g = ev(u)
    prev: tuple[float, float] | None = None
    for _ in range(max_iter):
        if (u <= lo and g >= 0) or (u >= hi and g <= 0) or g == 0:
            break  # KKT point
        if g > 0:
            b = min(b, u)
        else:
            a = max(a, u)
        if b - a <= u_tol:
            break
        h = None
        if prev is not None and prev[0] != u:
            s = (g - prev[1]) / (u - prev[0])
            if s > 0:
                h = s
        if h is None:
            h = phi.curvature(info_of[u]["x_next"], info_of[u]["B"])
        u_new = u - g / h if h > 0 else (b if g < 0 else a)
        if not a < u_new < b:
            edge = b if g < 0 else a
            if edge in (lo, hi) and edge not in cache:
                u_new = edge  # an unvisited bound of U: the minimiser may sit on it
            else:
                u_new = 0.5 * (u + edge)
        if abs(u_new - u) <= u_tol:
            ev(u_new)  # converged: one last evaluation at the Newton point
            break
        prev = (u, g)
        u = u_new
        E, g = ev(u)
    u_best = min(cache, key=lambda k: cache[k][0])
    if confirm:  # a fresh multi-start solve at the minimiser, in case the continuation drifted
        ev(u_best, fresh=True)
        u_best = min(cache, key=lambda k: cache[k][0])
    E_best = cache[u_best][0]
    return {"u": u_best, "energy": E_best, "distance": math.sqrt(max(E_best, 0.0)),
            "x_next": info_of[u_best]["x_next"], "n_evaluations": len(cache), "cache": cache,
            "converged": all(info_of[k]["converged"] for k in cache)}


@dataclass
class FeasibilityResult:
    """Outcome of the feasibility check of (shrinking_Rdist); ``pairs`` holds one row per pair."""

    n_pairs: int
    beta: float
    rate: float
    fraction_feasible: float
    worst_margin: float
    worst_pair: dict
    infeasible_nearest: dict
    best_ratio: float
    worst_ratio: float
    median_ratio: float
    fraction_next_in_bounds: float
    state_bounds: dict
    controller: dict
    grid_check: dict
    geodesic_check: dict
    search: dict
    pairs: dict = field(repr=False, default_factory=dict)

    def summary(self) -> dict:
        out = asdict(self)
        out.pop("pairs")
        return out


def admissible_inputs(process: Process, x: np.ndarray, tau: float, lo: float, hi: float,
                      x_box: np.ndarray) -> tuple[float, float] | None:
    """``{u in [lo, hi] : F(x, u) in X}`` as ``(a, b)`` (empty if ``a > b``), control-affine
    scalar-input models only (``x+ = f + B u``: an interval); None otherwise."""
    if not getattr(process, "control_affine", False) or process.m != 1:
        return None
    f = np.asarray(process.f(x, tau), float)
    B = np.asarray(process.B(tau), float)[:, 0]
    a, b = lo, hi
    for fi, Bi, (xl, xh) in zip(f, B, x_box, strict=True):
        if Bi == 0:
            if not xl <= fi <= xh:
                return (1.0, 0.0)
            continue
        u1, u2 = sorted(((xl - fi) / Bi, (xh - fi) / Bi))
        a, b = max(a, u1), min(b, u2)
    return (a, b) if a <= b else (1.0, 0.0)


def _nearest_infeasible(cols: dict) -> dict:
    """How close to its target an infeasible pair can be: the least ``d(x, x*)`` and the least
    ``|x - x*|`` over the infeasible pairs (None if there are none)."""
    bad = cols["feasible"] == 0
    if not bad.any():
        return {"n_infeasible": 0, "min_d": None, "min_euclidean": None}
    eu = np.hypot(cols["x1"] - cols["xs1"], cols["x2"] - cols["xs2"])
    return {"n_infeasible": int(bad.sum()), "min_d": float(cols["d"][bad].min()),
            "min_euclidean": float(eu[bad].min())}


def default_controller(metric: Any, process: Process, u_bounds: Any,
                       degree: int | None = None) -> Any | None:
    """The contraction controller (ctl int taus) of ``ccmpc.controllers``, or None if absent."""
    try:
        from ccmpc.controllers import ContractionController
    except ImportError:
        return None
    return ContractionController(metric, process.equilibrium_input, np.asarray(u_bounds, float),
                                 n=process.n, degree=degree or DEFAULT_DEGREE)


def check_feasibility(metric: Any, process: Process, region: Any, u_bounds: Any,
                      settings: Settings, x_bounds: Any | None = None, controller: Any = "auto",
                      tau: float | None = None, beta: float | None = None) -> FeasibilityResult:
    """Is (shrinking_Rdist) feasible with ``u`` in ``U`` at sampled pairs ``(x, x*)``?

    For each pair: ``d = d(x, x*)``; ``min_u d(F(x, u), x*)`` (:func:`minimise_next_distance`);
    the controller's saturated ``u`` and unsaturated ``u`` and the distances they reach.
    ``margin = sqrt(1 - beta) d - min_u d+`` (negative: infeasible). ``controller`` is an object
    with ``.control(x, x_star)`` returning ``.u, .u_unsat, .saturated``; ``"auto"`` builds the
    contraction controller if ``ccmpc.controllers`` exists; ``None`` skips it.
    """
    tau = float(metric.tau if tau is None else tau)
    beta = float(metric.beta if beta is None else beta)
    if process.m != 1:
        raise NotImplementedError("the u search handles scalar inputs only (m = 1)")
    region_a, u_box = _box(region, "region"), _box(u_bounds, "u_bounds")
    x_box = _box(x_bounds, "x_bounds") if x_bounds is not None else region_a
    lo, hi = float(u_box[0, 0]), float(u_box[0, 1])
    rate = math.sqrt(1.0 - beta)
    u_tol = 1e-4 * (hi - lo) / (settings.u_grid - 1)
    if isinstance(controller, str) and controller == "auto":
        controller = default_controller(metric, process, u_box, settings.geodesic_degree)
    rng = np.random.default_rng(settings.seed + 1)
    X, Xs, Us = sample_pairs(process, region_a, u_box, settings.pairs, rng)
    P = X.shape[0]
    cols: dict[str, np.ndarray] = {c: np.full(P, np.nan) for c in PAIR_COLUMNS}
    cols.update(x1=X[:, 0], x2=X[:, 1], xs1=Xs[:, 0], xs2=Xs[:, 1], u_star=Us[:, 0])

    if settings.geodesic_box not in ("region", "none"):
        raise ValueError(f"geodesic_box must be 'region' or 'none', got {settings.geodesic_box!r}")
    box = region_a if settings.geodesic_box == "region" else None
    dist = MultiStartDistance(metric, process.n, settings.geodesic_degree, box)
    phi = _NextDistance(metric, process, tau, settings.geodesic_degree, box)
    # Visit the pairs in an order where consecutive problems are close (warm starts).
    order = np.lexsort((X[:, 0], np.round(X[:, 1]), np.round(Xs[:, 0], 0)))
    t0 = time.perf_counter()
    t_ctrl = 0.0
    n_unconv = 0
    for i in order:
        x, xs = X[i], Xs[i]
        n0 = phi.n_solves + dist.n_solves
        r0 = dist.fresh(x, xs)
        d0, conv = r0.distance, bool(r0.converged)
        u0 = float(np.clip(Us[i, 0], lo, hi))
        if controller is not None:
            tc = time.perf_counter()
            c = controller.control(x, xs)
            t_ctrl += time.perf_counter() - tc
            d_c = getattr(c, "distance", None)
            if d_c is not None:  # the controller's own (free) geodesic x* -> x
                cols["d_controller"][i] = float(d_c)
            geo = getattr(c, "geodesic", None)
            if geo is not None:
                cols["ctrl_geodesic_leaves_region"][i] = float(
                    not np.all(_inside(np.asarray(geo.path), region_a, tol=1e-9)))
            u_c = float(np.asarray(c.u, float).ravel()[0])
            u_un = float(np.asarray(c.u_unsat, float).ravel()[0])
            cols["u_ctrl"][i], cols["u_ctrl_unsat"][i] = u_c, u_un
            cols["saturated"][i] = float(bool(c.saturated))
            u0 = float(np.clip(u_c, lo, hi))
        res = minimise_next_distance(phi, x, xs, lo, hi, u0, u_tol, settings.max_iter,
                                     confirm=settings.confirm, hint=r0)
        conv &= res["converged"]
        # the same search restricted to the inputs whose x+ stays in X (the MPC's state bounds)
        adm = admissible_inputs(process, x, tau, lo, hi, x_box)
        if adm is not None:
            cols["admissible"][i] = float(adm[0] <= adm[1])
            if adm[0] > adm[1]:
                cols["d_next_min_in_X"][i] = np.inf
            elif adm[0] <= res["u"] <= adm[1]:
                cols["d_next_min_in_X"][i] = res["distance"]
            else:
                res_x = minimise_next_distance(phi, x, xs, adm[0], adm[1],
                                               float(np.clip(res["u"], *adm)), u_tol,
                                               settings.max_iter, confirm=settings.confirm,
                                               hint=r0)
                cols["d_next_min_in_X"][i] = res_x["distance"]
        if controller is not None:
            E_c = res["cache"][u0][0] if u0 in res["cache"] else phi(x, u0, xs, fresh=True)[0]
            cols["d_next_ctrl"][i] = math.sqrt(max(E_c, 0.0))
            if u_un == u0:
                cols["d_next_unsat"][i] = cols["d_next_ctrl"][i]
            else:
                xn_un = batch_dynamics(process, x[None], np.array([[u_un]]), tau)[0][0]
                cols["d_next_unsat"][i] = phi.geo.follow(xn_un, xs).distance
        cols["d"][i] = d0
        cols["u_min"][i] = res["u"]
        cols["d_next_min"][i] = res["distance"]
        cols["x_next1"][i], cols["x_next2"][i] = res["x_next"]
        cols["next_in_bounds"][i] = float(_inside(res["x_next"][None], x_box)[0])
        cols["next_in_region"][i] = float(_inside(res["x_next"][None], region_a)[0])
        cols["n_solves"][i] = phi.n_solves + dist.n_solves - n0
        cols["converged"][i] = float(conv)
        n_unconv += not conv
    t_search = time.perf_counter() - t0

    d = cols["d"]
    tol = settings.feasibility_tol * np.maximum(1.0, d)
    with np.errstate(divide="ignore", invalid="ignore"):
        cols["ratio_min"] = np.where(d > 0, cols["d_next_min"] / d, 0.0)
        cols["margin"] = rate * d - cols["d_next_min"]
        cols["feasible"] = (cols["margin"] >= -tol).astype(float)
        cols["margin_in_X"] = rate * d - cols["d_next_min_in_X"]
        cols["feasible_in_X"] = np.where(np.isnan(cols["admissible"]), np.nan,
                                         (cols["margin_in_X"] >= -tol).astype(float))
        if controller is not None:
            cols["ratio_ctrl"] = np.where(d > 0, cols["d_next_ctrl"] / d, 0.0)
            cols["ctrl_feasible"] = (cols["d_next_ctrl"] <= rate * d + tol).astype(float)
            cols["unsat_feasible"] = (cols["d_next_unsat"] <= rate * d + tol).astype(float)

    # Brute-force cross-check of the u search on the worst and on random pairs: all u_grid
    # inputs, by continuation in both directions (fresh at each sweep's start), the lower
    # energy per u.
    cols["grid_checked"] = np.zeros(P)
    n_check = min(settings.check_pairs, P)
    worst_idx = list(np.argsort(cols["margin"])[:n_check])
    rest = np.setdiff1d(np.arange(P), worst_idx)
    rand_idx = list(rng.choice(rest, size=min(n_check, rest.size), replace=False))
    u_all = np.linspace(lo, hi, settings.u_grid)
    improvements = []
    t1 = time.perf_counter()
    for i in worst_idx + rand_idx:
        E = np.full(u_all.size, np.inf)
        for sweep in (range(u_all.size), range(u_all.size - 1, -1, -1)):
            for n_u, j in enumerate(sweep):
                E[j] = min(E[j], phi(X[i], float(u_all[j]), Xs[i], fresh=n_u == 0)[0])
        j = int(np.argmin(E))
        cols["grid_checked"][i] = 1.0
        cols["u_grid_best"][i] = u_all[j]
        cols["d_next_grid"][i] = math.sqrt(max(E[j], 0.0))
        improvements.append(cols["d_next_min"][i] - cols["d_next_grid"][i])
    t_check = time.perf_counter() - t1

    # Geodesic check: d and d+ (at u_min) again at a higher degree, from three starting paths
    # (straight line, both L-shaped paths), on the worst pairs and random ones.
    t2 = time.perf_counter()
    n_geo = min(settings.check_geodesic_pairs, P)
    geo_idx = list(dict.fromkeys(worst_idx + list(rng.choice(P, size=n_geo, replace=False))))
    fine = MultiStartDistance(metric, process.n, settings.check_degree, box)

    def fine_d(a: np.ndarray, b: np.ndarray) -> float:
        return fine.fresh(a, b).distance
    margin_diff, flips, d_drop = [], 0, []
    for i in geo_idx:
        xn = np.array([cols["x_next1"][i], cols["x_next2"][i]])
        d_f = fine_d(X[i], Xs[i])
        m_f = rate * d_f - fine_d(xn, Xs[i])
        margin_diff.append(abs(m_f - cols["margin"][i]))
        flips += (m_f >= -tol[i]) != bool(cols["feasible"][i])
        d_drop.append((cols["d"][i] - d_f) / max(cols["d"][i], 1e-300))
    t_geo = time.perf_counter() - t2

    k = int(np.argmin(cols["margin"]))
    ctrl: dict[str, Any] = {"available": controller is not None}
    if controller is not None:
        sat = cols["saturated"] == 1
        ctrl.update(
            fraction_feasible=float(np.mean(cols["ctrl_feasible"])),
            fraction_saturated=float(np.mean(sat)),
            fraction_feasible_when_saturated=(float(np.mean(cols["ctrl_feasible"][sat]))
                                              if sat.any() else None),
            fraction_feasible_when_unsaturated=(float(np.mean(cols["ctrl_feasible"][~sat]))
                                                if (~sat).any() else None),
            fraction_unsaturated_law_feasible=float(np.mean(cols["unsat_feasible"])),
            worst_ratio=float(np.max(cols["ratio_ctrl"])),
            fraction_geodesic_leaves_region=_nanmean(cols["ctrl_geodesic_leaves_region"]),
            time_s=t_ctrl,
        )
    return FeasibilityResult(
        n_pairs=P,
        beta=beta,
        rate=rate,
        fraction_feasible=float(np.mean(cols["feasible"])),
        worst_margin=float(cols["margin"][k]),
        worst_pair={c: cols[c][k] for c in ("x1", "x2", "xs1", "xs2", "d", "u_min",
                                            "d_next_min", "ratio_min", "margin")},
        infeasible_nearest=_nearest_infeasible(cols),
        best_ratio=float(np.min(cols["ratio_min"])),
        worst_ratio=float(np.max(cols["ratio_min"])),
        median_ratio=float(np.median(cols["ratio_min"])),
        fraction_next_in_bounds=float(np.mean(cols["next_in_bounds"])),
        state_bounds={
            "computed": bool(not np.all(np.isnan(cols["admissible"]))),
            "fraction_admissible": _nanmean(cols["admissible"]),
            "fraction_feasible_in_X": _nanmean(cols["feasible_in_X"]),
            "worst_margin_in_X_admissible": (
                float(np.min(cols["margin_in_X"][cols["admissible"] == 1]))
                if np.any(cols["admissible"] == 1) else None),
            "note": "u restricted to {u in U : F(x, u) in X}; not admissible: x+ leaves X for "
                    "every u in U (e.g. the Euler step overshoots x2 < 0), so no input is "
                    "feasible for the MPC whatever the metric",
        },
        controller=ctrl,
        grid_check={"n_pairs": len(improvements), "u_grid": settings.u_grid,
                    "max_improvement": float(max(improvements)) if improvements else None,
                    "time_s": t_check},
        geodesic_check={"n_pairs": len(geo_idx), "degree": settings.check_degree,
                        "starts": ("warm, line, two L-shaped paths" if box is not None
                                   else "warm, line"),
                        "max_margin_change": float(max(margin_diff)) if margin_diff else None,
                        "feasibility_flips": int(flips),
                        "max_relative_d_overestimate": float(max(d_drop)) if d_drop else None,
                        "time_s": t_geo},
        search={"method": "safeguarded projected Newton on d(F(x,u),x*)^2 over U",
                "u_tol": u_tol, "mean_solves_per_pair": float(np.mean(cols["n_solves"])),
                "max_solves_per_pair": int(np.max(cols["n_solves"])),
                "pairs_with_unconverged_geodesic": int(n_unconv),
                "geodesic_degree": settings.geodesic_degree,
                "geodesic_box": settings.geodesic_box, "time_s": t_search},
        pairs=cols,
    )


# --------------------------------------------------------------------------------------------
# everything, and the mutation
# --------------------------------------------------------------------------------------------
def verify(metric: Any, process: Process, region: Any, x_bounds: Any, u_bounds: Any,
           settings: Settings, controller: Any = "auto") -> dict:
    """Run :func:`check_lmi` and :func:`check_feasibility`; returns ``{lmi, feasibility, ...}``."""
    t0 = time.perf_counter()
    lmi = check_lmi(metric, process, region, u_bounds, settings)
    t1 = time.perf_counter()
    feas = check_feasibility(metric, process, region, u_bounds, settings, x_bounds=x_bounds,
                             controller=controller)
    t2 = time.perf_counter()
    return {"lmi": lmi, "feasibility": feas,
            "time_s": {"lmi": t1 - t0, "feasibility": t2 - t1, "total": t2 - t0}}


class ScaledMetric:
    """A deliberately broken metric ``W' = S W S^T`` (``M' = S^-T M S^-1``), same gain ``K``.

    Every other attribute (``tau``, ``beta``, ``m_lo``, ``margin``, ...) is the original's, so
    the claims of the artifact stay while the metric changes: verification should flag it.
    """

    def __init__(self, metric: Any, S: Any):
        self._metric = metric
        self.S = np.asarray(S, dtype=float)
        self.S_inv = np.linalg.inv(self.S)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._metric, name)

    def W(self, x: Any) -> np.ndarray:
        return self.S @ np.asarray(self._metric.W(x), float) @ self.S.T

    def M(self, x: Any) -> np.ndarray:
        return self.S_inv.T @ np.asarray(self._metric.M(x), float) @ self.S_inv

    def K(self, x: Any) -> np.ndarray:
        return np.asarray(self._metric.K(x), float)

    def L(self, x: Any) -> np.ndarray:
        return self.K(x) @ self.W(x)

    def W_casadi(self, x: Any) -> Any:
        S = ca.DM(self.S)
        return ca.mtimes([S, self._metric.W_casadi(x), S.T])

    def M_casadi(self, x: Any) -> Any:
        Si = ca.DM(self.S_inv)
        return ca.mtimes([Si.T, self._metric.M_casadi(x), Si])

    def K_casadi(self, x: Any) -> Any:
        return self._metric.K_casadi(x)


def broken_metric(metric: Any, factor: float = 5.0, axis: int = 1, n: int = 2) -> ScaledMetric:
    """``W`` scaled by ``factor`` along state ``axis``: ``S = diag(1, .., factor, .., 1)``."""
    S = np.eye(n)
    S[axis, axis] = factor
    return ScaledMetric(metric, S)
