"""Check 3 of stage 2: feasibility of the contraction constraint (shrinking_Rdist) with u in U.

For sampled pairs ``(x, x*)``, ``x*`` an equilibrium in the region with ``u*`` in ``U``
(:meth:`~ccmpc.processes.base.Process.sample_equilibria`): is
``min_{u in U} d(F(x, u), x*) <= sqrt(1 - beta) d(x, x*)``? Also with ``u`` restricted to
inputs keeping ``x+`` in ``X``, and for the saturated and unsaturated contraction controller
(ctl int taus).

``d`` is the distance the MPC constrains: the shortest path inside the contraction region
(widened to an endpoint outside it), by :class:`ccmpc.geodesic.BoxGeodesicSolver` from several
starting paths (:class:`ccmpc.geodesic.MultiStartDistance`); ``Settings.geodesic_box = "none"``
gives the free distance. A sample of margins is recomputed at a higher degree (``geodesic_check``).

The search over a scalar ``u``: ``phi(u) = d(F(x, u), x*)^2`` is minimised over ``U`` by a
safeguarded projected Newton iteration with the exact derivative from the envelope theorem,
``dphi/du = (dE/dx)(z*, x+, x*) dF/du``, a secant curvature, a bracket shrunk by the sign of
``phi'`` and bisection for steps that leave it, stopped at a KKT point. For ``m >= 2`` inputs the
same ``phi`` and gradient feed a projected quasi-Newton method over the box ``U`` and, for the
state-bounded search, over the polytope ``{u in U : F(x, u) in X}``
(:mod:`ccmpc.verify.input_search`). Unimodality is not assumed blindly: the pairs with the
smallest margins and as many random ones are re-searched by brute force over ``u_grid`` inputs
(a tensor grid of ``k^m >= u_grid`` inputs for ``m >= 2``, visited in snake order), and the
largest improvement the grid found is reported (``grid_check.max_improvement``).
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any

import casadi as ca
import numpy as np

from ccmpc.geodesic import DEFAULT_DEGREE, GeodesicResult, MultiStartDistance
from ccmpc.processes.base import Process
from ccmpc.verify.common import as_box, batch_dynamics, inside, nanmean
from ccmpc.verify.input_search import (
    admissible_polytope,
    grid_per_axis,
    minimise_over_box,
    minimise_over_polytope,
    tensor_grid,
)

__all__ = [
    "BOOLEAN_COLUMNS", "FeasibilityResult", "NextDistance", "PAIR_COLUMNS", "admissible_inputs",
    "check_feasibility", "default_controller", "input_names", "minimise_next_distance",
    "pair_columns",
    "pairs_frame", "sample_pairs", "visiting_order",
]


if TYPE_CHECKING:
    import pandas as pd

    from ccmpc.verify import Settings

BOOLEAN_COLUMNS = ("feasible", "next_in_bounds", "next_in_region", "saturated", "ctrl_feasible",
                   "unsat_feasible", "converged", "grid_checked", "admissible", "feasible_in_X",
                   "ctrl_geodesic_leaves_region")
"""Per-pair columns holding 0/1 (NaN where not computed)."""


def input_names(prefix: str, m: int) -> list[str]:
    """``prefix`` for one input, else ``prefix1 .. prefixm`` (as the trajectory's ``u``,
    ``u1 .. um``, :func:`ccmpc.simulation.columns.input_columns`)."""
    return [prefix] if m == 1 else [f"{prefix}{j + 1}" for j in range(m)]


def pair_columns(n: int, m: int = 1) -> list[str]:
    """Columns of the per-pair table (``feasibility.pairs``) for ``n`` states, ``m`` inputs.

    ``x1..xn`` (the state), ``xs1..xsn`` (the target ``x*``), ``x_next1..x_nextn`` (``x+`` at the
    minimising ``u``), the inputs ``u_star``, ``u_min``, ``u_ctrl``, ``u_ctrl_unsat``,
    ``u_grid_best`` (``u_star1..u_starm`` etc. for ``m >= 2``), then scalars; booleans as 0/1
    (:data:`BOOLEAN_COLUMNS`).
    """
    def vec(prefix: str) -> list[str]:
        return [f"{prefix}{i + 1}" for i in range(n)]

    def inp(prefix: str) -> list[str]:
        return input_names(prefix, m)

    return [
        *vec("x"), *vec("xs"), *inp("u_star"), "d", *inp("u_min"), "d_next_min", "ratio_min",
        "margin", "feasible", *vec("x_next"), "next_in_bounds", "next_in_region",
        *inp("u_ctrl"), *inp("u_ctrl_unsat"), "saturated", "d_controller",
        "ctrl_geodesic_leaves_region", "d_next_ctrl", "ratio_ctrl", "ctrl_feasible",
        "d_next_unsat", "unsat_feasible", "n_solves", "converged", "grid_checked",
        *inp("u_grid_best"), "d_next_grid", "admissible", "d_next_min_in_X", "margin_in_X",
        "feasible_in_X",
    ]


PAIR_COLUMNS = pair_columns(2)
"""The per-pair columns of a two-state, one-input process (:func:`pair_columns` for any
``n``, ``m``)."""


def _count(n: int) -> str:
    words = ("no", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine")
    return words[n] if 0 <= n < len(words) else str(n)


def _stack(cols: dict, prefix: str, n: int) -> np.ndarray:
    return np.column_stack([cols[f"{prefix}{i + 1}"] for i in range(n)])


# --------------------------------------------------------------------------------------------
# pairs and the distance after one step
# --------------------------------------------------------------------------------------------
def sample_pairs(process: Process, region: Any, u_bounds: Any, n_pairs: int,
                 rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pairs ``(x, x*)``: ``x`` uniform in the region, ``x*`` an equilibrium in it with ``u*`` in U.

    ``X`` is drawn first; then batches of ``n_pairs`` equilibria
    (:meth:`~ccmpc.processes.base.Process.sample_equilibria`) until ``n_pairs`` of them have their
    input ``u*`` (:meth:`~ccmpc.processes.base.Process.equilibrium_input`) in ``U``.

    Returns ``(X (P, n), X_star (P, n), U_star (P, m))``.
    """
    region, u_bounds = as_box(region, "region"), as_box(u_bounds, "u_bounds")
    X = rng.uniform(region[:, 0], region[:, 1], size=(n_pairs, process.n))
    Xs = np.empty_like(X)
    Us = np.empty((n_pairs, process.m))
    k = 0
    for _ in range(1000):
        for xs in process.sample_equilibria(region, n_pairs, rng):
            us = process.equilibrium_input(xs)
            if inside(us[None], u_bounds)[0]:
                Xs[k], Us[k] = xs, us
                k += 1
                if k == n_pairs:
                    return X, Xs, Us
    raise ValueError(f"no equilibrium of {process.name} in the region has its input u* in U")


def visiting_order(X: np.ndarray, Xs: np.ndarray, region: np.ndarray) -> np.ndarray:
    """An order of the pairs in which consecutive problems are close (for warm starts).

    Sorted by the target's first state, then the state's last .. second states, each rounded to
    a bucket of the leading decimal digit of the region's width (``10^floor(log10 width)``),
    then the state's first component.
    """
    unit = 10.0 ** np.floor(np.log10(region[:, 1] - region[:, 0]))
    keys = [X[:, 0]] + [np.round(X[:, i] / unit[i]) for i in range(1, X.shape[1])]
    return np.lexsort((*keys, np.round(Xs[:, 0] / unit[0])))


class NextDistance:
    """``phi(u) = d(F(x, u), x*)^2`` and ``dphi/du`` through
    :class:`~ccmpc.geodesic.MultiStartDistance` (the envelope theorem, see the module
    docstring)."""

    def __init__(self, metric: Any, process: Process, tau: float, degree: int,
                 box: Any | None = None):
        self.process, self.tau, self.metric = process, tau, metric
        self.geo = MultiStartDistance(metric, process.n, degree, box, compile=True)
        z = ca.SX.sym("z", (self.geo.degree - 1) * process.n)
        x = ca.SX.sym("x", process.n)
        y = ca.SX.sym("y", process.n)
        E = self.geo.energy_function(z, x, y)
        self._grad = ca.Function("dE_dx", [z, x, y], [ca.gradient(E, x)])

    @property
    def n_solves(self) -> int:
        """Newton runs of the geodesic solvers so far."""
        return self.geo.n_solves

    def __call__(self, x: np.ndarray, u: float | np.ndarray, x_star: np.ndarray,
                 fresh: bool = False, hint: GeodesicResult | None = None
                 ) -> tuple[float, float | np.ndarray, dict]:
        """``(phi, dphi/du, info)`` at ``u`` (a float for ``m = 1``, else ``(m,)``, the
        gradient likewise); ``fresh`` starts a new continuation (``hint``: see
        :meth:`~ccmpc.geodesic.MultiStartDistance.fresh`)."""
        m = self.process.m
        U = np.array([[u]]) if m == 1 else np.asarray(u, float).reshape(1, m)
        xn, _, B = batch_dynamics(self.process, x[None], U, self.tau)
        xn, B = xn[0], (B[0, :, 0] if m == 1 else B[0])
        res = self.geo.fresh(xn, x_star, hint) if fresh else self.geo.follow(xn, x_star)
        g: float | np.ndarray = 0.0 if m == 1 else np.zeros(m)
        if res.distance > 0:
            dEdx = np.array(self._grad(res.path[1:-1].ravel(), xn, x_star)).ravel()
            g = float(dEdx @ B) if m == 1 else dEdx @ B
        return float(res.energy), g, {"x_next": xn, "B": B, "converged": bool(res.converged)}

    def curvature(self, x_next: np.ndarray, B: np.ndarray) -> float | np.ndarray:
        """``2 B^T M(x+) B``: ``phi''`` for a constant metric (``x+`` affine in ``u``); a float
        for ``m = 1``, else the Gauss-Newton ``(m, m)`` Hessian."""
        M = np.asarray(self.metric.M(x_next), float)
        if B.ndim == 1:
            return float(2.0 * B @ M @ B)
        return 2.0 * B.T @ M @ B


def minimise_next_distance(phi: NextDistance, x: np.ndarray, x_star: np.ndarray, lo: float,
                           hi: float, u0: float, u_tol: float, max_iter: int = 20,
                           confirm: bool = False, hint: GeodesicResult | None = None) -> dict:
    """Minimise ``d(F(x, u), x*)`` over ``u in [lo, hi]`` (safeguarded projected Newton).

    See the module docstring. The first solve is a fresh multi-start one (with ``hint``, e.g.
    the geodesic of ``d(x, x*)``), the others continue from it; ``confirm`` re-solves fresh at
    the minimiser. Returns ``{u, energy, distance, x_next, converged, n_evaluations, cache}``
    with ``cache`` every evaluated ``u -> (energy, derivative)``.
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
        u_new = _safeguarded_step(phi, info_of[u], (u, g), prev, (a, b), (lo, hi), cache)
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


def _safeguarded_step(phi: NextDistance, info: dict, ug: tuple[float, float],
                      prev: tuple[float, float] | None, bracket: tuple[float, float],
                      box: tuple[float, float], cache: dict) -> float:
    """The next ``u`` of :func:`minimise_next_distance`: a Newton step with the secant
    curvature (the Gauss-Newton one of ``phi`` where the secant is not positive), bisected
    towards the bracket's edge when it leaves the bracket, or an unvisited bound of ``U``."""
    u, g = ug
    a, b = bracket
    h = None
    if prev is not None and prev[0] != u:
        s = (g - prev[1]) / (u - prev[0])
        if s > 0:
            h = s
    if h is None:
        h = phi.curvature(info["x_next"], info["B"])
    u_new = u - g / h if h > 0 else (b if g < 0 else a)
    if not a < u_new < b:
        edge = b if g < 0 else a
        if edge in box and edge not in cache:
            u_new = edge  # an unvisited bound of U: the minimiser may sit on it
        else:
            u_new = 0.5 * (u + edge)
    return u_new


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


# --------------------------------------------------------------------------------------------
# the check
# --------------------------------------------------------------------------------------------
@dataclass
class FeasibilityResult:
    """Outcome of the feasibility check of (shrinking_Rdist); ``pairs`` holds one row per pair
    (columns :func:`pair_columns`)."""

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
        """The JSON-ready fields (no per-pair table)."""
        out = asdict(self)
        out.pop("pairs")
        return out


def pairs_frame(feas: FeasibilityResult, n: int, m: int = 1) -> pd.DataFrame:
    """The per-pair table as a DataFrame (booleans and counts as nullable ``Int64``), columns
    :func:`pair_columns` ``(n, m)``."""
    import pandas as pd

    frame = pd.DataFrame(feas.pairs, columns=pair_columns(n, m))
    for col in (*BOOLEAN_COLUMNS, "n_solves"):
        frame[col] = frame[col].astype("Int64")
    return frame


def _nearest_infeasible(cols: dict, n: int) -> dict:
    """How close to its target an infeasible pair can be: the least ``d(x, x*)`` and the least
    ``|x - x*|`` over the infeasible pairs (None if there are none)."""
    bad = cols["feasible"] == 0
    if not bad.any():
        return {"n_infeasible": 0, "min_d": None, "min_euclidean": None}
    eu = functools.reduce(np.hypot, [cols[f"x{i + 1}"] - cols[f"xs{i + 1}"] for i in range(n)])
    return {"n_infeasible": int(bad.sum()), "min_d": float(cols["d"][bad].min()),
            "min_euclidean": float(np.abs(eu)[bad].min())}


def default_controller(metric: Any, process: Process, u_bounds: Any,
                       degree: int | None = None, box: Any = None) -> Any | None:
    """The contraction controller (ctl int taus) of :mod:`ccmpc.control.contraction` (its
    geodesic boxed to ``box``, the region, as in the closed loop; free if None), or None if
    absent."""
    try:
        from ccmpc.control.contraction import ContractionController
    except ImportError:
        return None
    return ContractionController(metric, process.equilibrium_input, np.asarray(u_bounds, float),
                                 n=process.n, degree=degree or DEFAULT_DEGREE, box=box)


def _input(v: Any, m: int) -> float | np.ndarray:
    """An input as the searches take it: a float for ``m = 1``, else an ``(m,)`` array."""
    a = np.asarray(v, float)
    return float(a.ravel()[0]) if m == 1 else a.reshape(m).copy()


def _clip(v: Any, lo: Any, hi: Any, m: int) -> float | np.ndarray:
    """``v`` clipped to ``U`` (a float for ``m = 1``)."""
    return float(np.clip(v, lo, hi)) if m == 1 else np.clip(np.asarray(v, float), lo, hi)


def _put(cols: dict, prefix: str, i: int, v: Any, m: int) -> None:
    """Write input ``v`` to row ``i`` of the columns :func:`input_names` ``(prefix, m)``."""
    if m == 1:
        cols[prefix][i] = v
    else:
        for j, name in enumerate(input_names(prefix, m)):
            cols[name][i] = v[j]


def _search(phi: NextDistance, x: np.ndarray, xs: np.ndarray, lo: Any, hi: Any, u0: Any,
            u_tol: Any, settings: Settings, hint: GeodesicResult) -> dict:
    """``min_{u in U} d(F(x, u), x*)``: :func:`minimise_next_distance` for ``m = 1``,
    :func:`~ccmpc.verify.input_search.minimise_over_box` otherwise."""
    if np.ndim(lo) == 0:
        return minimise_next_distance(phi, x, xs, lo, hi, u0, u_tol, settings.max_iter,
                                      confirm=settings.confirm, hint=hint)
    return minimise_over_box(phi, x, xs, lo, hi, u0, u_tol, settings.max_iter,
                             confirm=settings.confirm, hint=hint)


def _search_in_X(phi: NextDistance, x: np.ndarray, xs: np.ndarray, lo: Any, hi: Any,
                 x_box: np.ndarray, res: dict, u_tol: Any, settings: Settings,
                 hint: GeodesicResult) -> tuple[float, float]:
    """``(admissible, min d+)`` with ``u`` restricted to ``{u in U : F(x, u) in X}`` (the MPC's
    state bounds), NaN if not computed, ``inf`` if empty; the search starts from the
    unrestricted minimiser ``res["u"]`` and is skipped when that one is admissible."""
    process, tau = phi.process, phi.tau
    if np.ndim(lo) == 0:  # an interval (admissible_inputs)
        adm = admissible_inputs(process, x, tau, lo, hi, x_box)
        if adm is None:
            return np.nan, np.nan
        if adm[0] > adm[1]:
            return 0.0, np.inf
        if adm[0] <= res["u"] <= adm[1]:
            return 1.0, res["distance"]
        res_x = minimise_next_distance(phi, x, xs, adm[0], adm[1],
                                       float(np.clip(res["u"], *adm)), u_tol,
                                       settings.max_iter, confirm=settings.confirm, hint=hint)
        return 1.0, res_x["distance"]
    poly = admissible_polytope(process, x, tau, lo, hi, x_box)
    if poly is None:
        return np.nan, np.nan
    if not poly.nonempty():
        return 0.0, np.inf
    if poly.contains(res["u"]):
        return 1.0, res["distance"]
    res_x = minimise_over_polytope(phi, x, xs, poly, res["u"], u_tol, settings.max_iter,
                                   confirm=settings.confirm, hint=hint)
    return 1.0, res_x["distance"]


@dataclass
class _Check:
    """One feasibility check's problem: the sets, the rate, the search's input tolerance."""

    process: Process
    settings: Settings
    tau: float
    rate: float
    region: np.ndarray
    x_box: np.ndarray
    u_box: np.ndarray
    box: np.ndarray | None  # the geodesics' box (settings.geodesic_box)
    lo: Any
    hi: Any
    u_tol: Any

    @property
    def n(self) -> int:
        return self.process.n

    @property
    def m(self) -> int:
        return self.process.m


def _check_of(process: Process, region: Any, u_bounds: Any, settings: Settings,
              x_bounds: Any, tau: float, beta: float) -> _Check:
    """The sets as boxes, ``U``'s bounds as the searches take them, ``sqrt(1 - beta)``."""
    if settings.geodesic_box not in ("region", "none"):
        raise ValueError(f"geodesic_box must be 'region' or 'none', got {settings.geodesic_box!r}")
    region_a, u_box = as_box(region, "region"), as_box(u_bounds, "u_bounds")
    x_box = as_box(x_bounds, "x_bounds") if x_bounds is not None else region_a
    if process.m == 1:
        lo, hi = float(u_box[0, 0]), float(u_box[0, 1])
    else:
        lo, hi = u_box[:, 0].copy(), u_box[:, 1].copy()
    u_tol = 1e-4 * (hi - lo) / (settings.u_grid - 1)  # per input for m >= 2
    box = region_a if settings.geodesic_box == "region" else None
    return _Check(process, settings, tau, math.sqrt(1.0 - beta), region_a, x_box, u_box, box,
                  lo, hi, u_tol)


def check_feasibility(metric: Any, process: Process, region: Any, u_bounds: Any,
                      settings: Settings, x_bounds: Any | None = None, controller: Any = "auto",
                      tau: float | None = None, beta: float | None = None) -> FeasibilityResult:
    """Is (shrinking_Rdist) feasible with ``u`` in ``U`` at sampled pairs ``(x, x*)``?

    For each pair: ``d = d(x, x*)``; ``min_u d(F(x, u), x*)`` (:func:`minimise_next_distance`
    for ``m = 1``, :func:`~ccmpc.verify.input_search.minimise_over_box` for ``m >= 2``), also
    with ``x+`` kept in ``X``; the controller's saturated ``u`` and unsaturated ``u`` and the
    distances they reach. ``margin = sqrt(1 - beta) d - min_u d+`` (negative: infeasible).
    ``controller`` is an object with ``.control(x, x_star)`` returning ``.u, .u_unsat,
    .saturated``; ``"auto"`` builds the contraction controller (:mod:`ccmpc.control.contraction`);
    ``None`` skips it.
    """
    tau = float(metric.tau if tau is None else tau)
    beta = float(metric.beta if beta is None else beta)
    ck = _check_of(process, region, u_bounds, settings, x_bounds, tau, beta)
    if isinstance(controller, str) and controller == "auto":
        controller = default_controller(metric, process, ck.u_box, settings.geodesic_degree,
                                        ck.box)
    rng = np.random.default_rng(settings.seed + 1)
    X, Xs, Us = sample_pairs(process, ck.region, ck.u_box, settings.pairs, rng)
    cols = _sampled_columns(X, Xs, Us, ck.m)
    dist = MultiStartDistance(metric, ck.n, settings.geodesic_degree, ck.box, compile=True)
    phi = NextDistance(metric, process, tau, settings.geodesic_degree, ck.box)
    search, t_ctrl = _search_pairs(ck, controller, phi, dist, (X, Xs, Us), cols)
    tol = _judge(cols, ck, controller is not None)
    worst_idx, grid_check = _grid_check(ck, phi, X, Xs, cols, rng)
    geodesic_check = _geodesic_check(ck, metric, X, Xs, cols, rng, worst_idx, tol)
    k = int(np.argmin(cols["margin"]))
    n, m = ck.n, ck.m
    worst_keys = ([f"x{j + 1}" for j in range(n)] + [f"xs{j + 1}" for j in range(n)]
                  + ["d", *input_names("u_min", m), "d_next_min", "ratio_min", "margin"])
    return FeasibilityResult(
        n_pairs=X.shape[0],
        beta=beta,
        rate=ck.rate,
        fraction_feasible=float(np.mean(cols["feasible"])),
        worst_margin=float(cols["margin"][k]),
        worst_pair={c: cols[c][k] for c in worst_keys},
        infeasible_nearest=_nearest_infeasible(cols, n),
        best_ratio=float(np.min(cols["ratio_min"])),
        worst_ratio=float(np.max(cols["ratio_min"])),
        median_ratio=float(np.median(cols["ratio_min"])),
        fraction_next_in_bounds=float(np.mean(cols["next_in_bounds"])),
        state_bounds=_state_bounds_summary(cols, m),
        controller=_controller_summary(cols, controller is not None, t_ctrl),
        grid_check=grid_check,
        geodesic_check=geodesic_check,
        search=search,
        pairs=cols,
    )


def _sampled_columns(X: np.ndarray, Xs: np.ndarray, Us: np.ndarray, m: int) -> dict:
    """The per-pair columns (:func:`pair_columns`), NaN but for the sampled ``x``, ``x*``,
    ``u*``."""
    n = X.shape[1]
    cols: dict[str, np.ndarray] = {c: np.full(X.shape[0], np.nan) for c in pair_columns(n, m)}
    for j in range(n):
        cols[f"x{j + 1}"], cols[f"xs{j + 1}"] = X[:, j], Xs[:, j]
    for j, name in enumerate(input_names("u_star", m)):
        cols[name] = Us[:, j]
    return cols


def _search_pairs(ck: _Check, controller: Any, phi: NextDistance, dist: MultiStartDistance,
                  sample: tuple, cols: dict) -> tuple[dict, float]:
    """Every pair's ``d``, ``min_u d+`` (in ``U``, and with ``x+`` in ``X``) and the
    controller's inputs and distances, in :func:`visiting_order`. Returns the ``search``
    summary and the controller's time."""
    X, Xs, Us = sample
    n, m, s = ck.n, ck.m, ck.settings
    t0 = time.perf_counter()
    t_ctrl = 0.0
    n_unconv = n_not_kkt = 0
    for i in visiting_order(X, Xs, ck.region):
        x, xs = X[i], Xs[i]
        n0 = phi.n_solves + dist.n_solves
        r0 = dist.fresh(x, xs)
        d0, conv = r0.distance, bool(r0.converged)
        u0 = _clip(Us[i, 0] if m == 1 else Us[i], ck.lo, ck.hi, m)
        if controller is not None:
            tc = time.perf_counter()
            c = controller.control(x, xs)
            t_ctrl += time.perf_counter() - tc
            u0, u_un = _controller_columns(ck, c, cols, i)
        res = _search(phi, x, xs, ck.lo, ck.hi, u0, ck.u_tol, s, r0)
        conv &= res["converged"]
        n_not_kkt += not res.get("kkt", True)
        cols["admissible"][i], cols["d_next_min_in_X"][i] = _search_in_X(
            phi, x, xs, ck.lo, ck.hi, ck.x_box, res, ck.u_tol, s, r0)
        if controller is not None:
            _controller_next(ck, phi, x, xs, (u0, u_un), res, cols, i)
        cols["d"][i] = d0
        _put(cols, "u_min", i, res["u"], m)
        cols["d_next_min"][i] = res["distance"]
        for j in range(n):
            cols[f"x_next{j + 1}"][i] = res["x_next"][j]
        cols["next_in_bounds"][i] = float(inside(res["x_next"][None], ck.x_box)[0])
        cols["next_in_region"][i] = float(inside(res["x_next"][None], ck.region)[0])
        cols["n_solves"][i] = phi.n_solves + dist.n_solves - n0
        cols["converged"][i] = float(conv)
        n_unconv += not conv
    return _search_summary(ck, cols, n_unconv, n_not_kkt, time.perf_counter() - t0), t_ctrl


def _controller_columns(ck: _Check, c: Any, cols: dict, i: int) -> tuple[Any, Any]:
    """Row ``i``'s controller columns from its output ``c`` (its distance, whether its
    geodesic leaves the region, its inputs); returns its input in ``U`` and unsaturated."""
    m = ck.m
    d_c = getattr(c, "distance", None)
    if d_c is not None:  # the controller's own geodesic x* -> x
        cols["d_controller"][i] = float(d_c)
    geo = getattr(c, "geodesic", None)
    if geo is not None:
        cols["ctrl_geodesic_leaves_region"][i] = float(
            not np.all(inside(np.asarray(geo.path), ck.region, tol=1e-9)))
    u_c, u_un = _input(c.u, m), _input(c.u_unsat, m)
    _put(cols, "u_ctrl", i, u_c, m)
    _put(cols, "u_ctrl_unsat", i, u_un, m)
    cols["saturated"][i] = float(bool(c.saturated))
    return _clip(u_c, ck.lo, ck.hi, m), u_un


def _controller_next(ck: _Check, phi: NextDistance, x: np.ndarray, xs: np.ndarray,
                     inputs: tuple, res: dict, cols: dict, i: int) -> None:
    """Row ``i``'s ``d+`` under the controller's input in ``U`` and unsaturated (from the
    search's cache where it evaluated that input)."""
    u0, u_un = inputs
    m = ck.m
    key = u0 if m == 1 else tuple(float(v) for v in u0)
    E_c = res["cache"][key][0] if key in res["cache"] else phi(x, u0, xs, fresh=True)[0]
    cols["d_next_ctrl"][i] = math.sqrt(max(E_c, 0.0))
    if np.array_equal(u_un, u0):
        cols["d_next_unsat"][i] = cols["d_next_ctrl"][i]
    else:
        xn_un = batch_dynamics(ck.process, x[None], np.reshape(u_un, (1, m)), ck.tau)[0][0]
        cols["d_next_unsat"][i] = phi.geo.follow(xn_un, xs).distance


def _search_summary(ck: _Check, cols: dict, n_unconv: int, n_not_kkt: int,
                    t_search: float) -> dict:
    """The result's ``search``: the method, its tolerance and solves per pair."""
    s = ck.settings
    search = {"method": "safeguarded projected Newton on d(F(x,u),x*)^2 over U",
              "u_tol": ck.u_tol, "mean_solves_per_pair": float(np.mean(cols["n_solves"])),
              "max_solves_per_pair": int(np.max(cols["n_solves"])),
              "pairs_with_unconverged_geodesic": int(n_unconv),
              "geodesic_degree": s.geodesic_degree,
              "geodesic_box": s.geodesic_box, "time_s": t_search}
    if ck.m > 1:
        search.update(method=("projected quasi-Newton (BFGS on the free inputs, Armijo along "
                              "the projected path) on d(F(x,u),x*)^2 over the box U"),
                      u_tol=ck.u_tol.tolist(), pairs_not_at_kkt=int(n_not_kkt))
    return search


def _judge(cols: dict, ck: _Check, with_controller: bool) -> np.ndarray:
    """The margins ``sqrt(1 - beta) d - d+`` and verdicts of every pair (in ``U``, in ``X``,
    the controller's); returns the feasibility tolerance per pair."""
    d, rate = cols["d"], ck.rate
    tol = ck.settings.feasibility_tol * np.maximum(1.0, d)
    with np.errstate(divide="ignore", invalid="ignore"):
        cols["ratio_min"] = np.where(d > 0, cols["d_next_min"] / d, 0.0)
        cols["margin"] = rate * d - cols["d_next_min"]
        cols["feasible"] = (cols["margin"] >= -tol).astype(float)
        cols["margin_in_X"] = rate * d - cols["d_next_min_in_X"]
        cols["feasible_in_X"] = np.where(np.isnan(cols["admissible"]), np.nan,
                                         (cols["margin_in_X"] >= -tol).astype(float))
        if with_controller:
            cols["ratio_ctrl"] = np.where(d > 0, cols["d_next_ctrl"] / d, 0.0)
            cols["ctrl_feasible"] = (cols["d_next_ctrl"] <= rate * d + tol).astype(float)
            cols["unsat_feasible"] = (cols["d_next_unsat"] <= rate * d + tol).astype(float)
    return tol


def _grid_check(ck: _Check, phi: NextDistance, X: np.ndarray, Xs: np.ndarray, cols: dict,
                rng: np.random.Generator) -> tuple[list, dict]:
    """Brute-force cross-check of the ``u`` search on the worst and on random pairs: all
    ``u_grid`` inputs (``m >= 2``: a tensor grid of ``k^m >= u_grid`` inputs in snake order),
    by continuation in both directions (fresh at each sweep's start), the lower energy per
    ``u``. Returns the worst pairs' indices and the ``grid_check`` summary."""
    s, m, P = ck.settings, ck.m, X.shape[0]
    cols["grid_checked"] = np.zeros(P)
    n_check = min(s.check_pairs, P)
    worst_idx = list(np.argsort(cols["margin"])[:n_check])
    rest = np.setdiff1d(np.arange(P), worst_idx)
    rand_idx = list(rng.choice(rest, size=min(n_check, rest.size), replace=False))
    k_axis = grid_per_axis(s.u_grid, m) if m > 1 else s.u_grid
    u_all = np.linspace(ck.lo, ck.hi, s.u_grid) if m == 1 else tensor_grid(ck.lo, ck.hi, k_axis)
    n_all = u_all.shape[0]
    improvements = []
    t1 = time.perf_counter()
    for i in worst_idx + rand_idx:
        E = np.full(n_all, np.inf)
        for sweep in (range(n_all), range(n_all - 1, -1, -1)):
            for n_u, j in enumerate(sweep):
                u_j = float(u_all[j]) if m == 1 else u_all[j]
                E[j] = min(E[j], phi(X[i], u_j, Xs[i], fresh=n_u == 0)[0])
        j = int(np.argmin(E))
        cols["grid_checked"][i] = 1.0
        _put(cols, "u_grid_best", i, u_all[j], m)
        cols["d_next_grid"][i] = math.sqrt(max(E[j], 0.0))
        improvements.append(cols["d_next_min"][i] - cols["d_next_grid"][i])
    grid_check = {"n_pairs": len(improvements), "u_grid": s.u_grid,
                  "max_improvement": float(max(improvements)) if improvements else None,
                  "time_s": time.perf_counter() - t1}
    if m > 1:
        grid_check.update(u_grid_per_axis=k_axis, n_inputs=int(n_all),
                          order="tensor grid over U, snake (boustrophedon) order, both ways")
    return worst_idx, grid_check


def _geodesic_check(ck: _Check, metric: Any, X: np.ndarray, Xs: np.ndarray, cols: dict,
                    rng: np.random.Generator, worst_idx: list, tol: np.ndarray) -> dict:
    """``d`` and ``d+`` (at ``u_min``) again at a higher degree, from the multi-start starting
    paths, on the worst pairs and random ones: the ``geodesic_check`` summary."""
    s, n, P = ck.settings, ck.n, X.shape[0]
    t2 = time.perf_counter()
    n_geo = min(s.check_geodesic_pairs, P)
    geo_idx = list(dict.fromkeys(worst_idx + list(rng.choice(P, size=n_geo, replace=False))))
    fine = MultiStartDistance(metric, n, s.check_degree, ck.box, compile=True)
    X_next = _stack(cols, "x_next", n)
    margin_diff, flips, d_drop = [], 0, []
    for i in geo_idx:
        d_f = fine.fresh(X[i], Xs[i]).distance
        m_f = ck.rate * d_f - fine.fresh(X_next[i], Xs[i]).distance
        margin_diff.append(abs(m_f - cols["margin"][i]))
        flips += (m_f >= -tol[i]) != bool(cols["feasible"][i])
        d_drop.append((cols["d"][i] - d_f) / max(cols["d"][i], 1e-300))
    return {"n_pairs": len(geo_idx), "degree": s.check_degree,
            "starts": (f"warm, line, {_count(n)} L-shaped paths"
                       if ck.box is not None else "warm, line"),
            "max_margin_change": float(max(margin_diff)) if margin_diff else None,
            "feasibility_flips": int(flips),
            "max_relative_d_overestimate": float(max(d_drop)) if d_drop else None,
            "time_s": time.perf_counter() - t2}


def _controller_summary(cols: dict, available: bool, t_ctrl: float) -> dict:
    """The result's ``controller``: how often the contraction controller's input is feasible,
    saturated or not."""
    ctrl: dict[str, Any] = {"available": available}
    if available:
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
            fraction_geodesic_leaves_region=nanmean(cols["ctrl_geodesic_leaves_region"]),
            time_s=t_ctrl,
        )
    return ctrl


def _state_bounds_summary(cols: dict, m: int) -> dict:
    """The result's ``state_bounds``: the search with ``x+`` kept in ``X``."""
    state_bounds = {
        "computed": bool(not np.all(np.isnan(cols["admissible"]))),
        "fraction_admissible": nanmean(cols["admissible"]),
        "fraction_feasible_in_X": nanmean(cols["feasible_in_X"]),
        "worst_margin_in_X_admissible": (
            float(np.min(cols["margin_in_X"][cols["admissible"] == 1]))
            if np.any(cols["admissible"] == 1) else None),
        "note": "u restricted to {u in U : F(x, u) in X}; not admissible: x+ leaves X for "
                "every u in U, so no input is feasible for the MPC whatever the metric",
    }
    if m > 1:
        state_bounds["method"] = ("the polytope {u in U : f + B u in X}: non-empty by an LP "
                                  "(Chebyshev centre); searched by projected quasi-Newton with "
                                  "QP projections onto it")
    return state_bounds
