"""Checks 1 and 2 of stage 2: the LMI (tractable_con) and the metric bounds on the true model.

``Omega(x, u) = [[W(x+), A W + B L], [(A W + B L)^T, (1 - beta) W]]`` with ``A = dF/dx``,
``B = dF/du`` at ``(x, u)``, ``x+ = F(x, u, tau)`` (the process's own discretisation), ``W``,
``L = K W`` at ``x``, on ``grid^n`` states times ``lmi_inputs^m`` inputs plus ``random`` random
``(x, u)`` points of ``region x U``. Reported: ``min eig Omega``, the fractions with ``Omega > 0``
and with ``Omega >= r I`` (``r`` the synthesis margin), the worst point; and
``m_lo I <= M(x) <= m_hi I`` at the same states.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any

import casadi as ca
import numpy as np

from ccmpc.processes.base import Process
from ccmpc.verify.common import as_box, batch_dynamics, inside

__all__ = [
    "MAX_GRID_POINTS", "LMIResult", "MetricBatch", "check_grid_size", "check_lmi", "grid_axes",
    "lmi_min_eigenvalues", "numpy_casadi_discrepancy", "omega", "sample_lmi_points",
]

MAX_GRID_POINTS = 2_000_000
"""The most points of the LMI check's grid (``grid^n`` states times ``lmi_inputs^m`` inputs);
each holds a few ``2n x 2n`` matrices in memory at once."""


if TYPE_CHECKING:
    from ccmpc.verify import Settings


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


def _sci(v: float) -> str:
    """``3.2e7`` for 32000000 (two significant digits, no ``+0`` in the exponent)."""
    mant, exp = f"{v:.1e}".split("e")
    return f"{mant.removesuffix('.0')}e{int(exp)}"


def check_grid_size(grid: int, n: int, lmi_inputs: int, m: int) -> int:
    """The LMI grid's number of points, ``grid^n lmi_inputs^m``; a one-line ``ValueError``
    naming ``verification.grid`` above :data:`MAX_GRID_POINTS` (the total, not per axis)."""
    total = int(grid) ** n * int(lmi_inputs) ** m
    if total > MAX_GRID_POINTS:
        raise ValueError(f"verification.grid: {grid}^{n} states x {lmi_inputs}^{m} inputs = "
                         f"{_sci(total)} points; at most {_sci(MAX_GRID_POINTS)}")
    return total


def grid_axes(region: np.ndarray, grid: int) -> list[np.ndarray]:
    """The ``grid`` values per state axis of the region (bounds included)."""
    return [np.linspace(lo, hi, grid) for lo, hi in region]


def sample_lmi_points(region: Any, u_bounds: Any, settings: Settings,
                      rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, int]:
    """Points of ``region x U``: the state grid times ``lmi_inputs`` inputs, then random points.

    Returns ``(X (N, n), U (N, m), n_grid)`` with the first ``n_grid = grid^n lmi_inputs^m``
    rows the grid (state-major: the inputs of one state are consecutive); a one-line
    ``ValueError`` if that grid is too large (:func:`check_grid_size`).
    """
    region, u_bounds = as_box(region, "region"), as_box(u_bounds, "u_bounds")
    check_grid_size(settings.grid, region.shape[0], settings.lmi_inputs, u_bounds.shape[0])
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
    """Outcome of the LMI check (tractable_con) and the metric-bound check on the true model.

    ``map_min_eig`` is ``min_u min eig Omega`` on the state grid, shape ``(grid,) * n`` (``ij``
    indexing: axis ``i`` is state ``i``), over the axes ``map_axes``; ``eig`` holds every
    sampled point's ``min eig Omega``. These three are left out of :meth:`summary`.
    """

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
        """The JSON-ready fields (no per-point arrays)."""
        out = asdict(self)
        for key in ("map_axes", "map_min_eig", "eig"):
            out.pop(key)
        return out


def check_lmi(metric: Any, process: Process, region: Any, u_bounds: Any, settings: Settings,
              tau: float | None = None, beta: float | None = None,
              method: str = "auto") -> LMIResult:
    """Check (tractable_con) and ``m_lo I <= M <= m_hi I`` at sampled points of ``region x U``.

    ``tau``, ``beta`` default to the metric's; the margin ``r`` is ``metric.margin`` (0 if
    absent); ``method`` is that of :func:`~ccmpc.verify.common.batch_dynamics` (``auto`` is
    reported as ``closed_form``).
    """
    tau = float(metric.tau if tau is None else tau)
    beta = float(metric.beta if beta is None else beta)
    region_a = as_box(region, "region")
    rng = np.random.default_rng(settings.seed)
    X, U, n_grid = sample_lmi_points(region_a, u_bounds, settings, rng)
    if method == "auto":
        method = "closed_form"
    eig, Xn, W, M = lmi_min_eigenvalues(metric, process, X, U, tau, beta, method)
    r = float(getattr(metric, "margin", 0.0) or 0.0)
    k = int(np.argmin(eig))
    next_out = ~inside(Xn, region_a)
    n_in = int((~next_out).sum())
    per_state = settings.lmi_inputs ** process.m
    grid_shape = (settings.grid,) * process.n
    map_min = eig[:n_grid].reshape(*grid_shape, per_state).min(axis=-1)

    # Metric bounds at the distinct states (the grid states, the random states).
    states, bounds = _metric_bounds(metric, X, M, W, n_grid, per_state)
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


def _metric_bounds(metric: Any, X: np.ndarray, M: np.ndarray, W: np.ndarray, n_grid: int,
                   per_state: int) -> tuple[np.ndarray, dict]:
    """``m_lo I <= M <= m_hi I`` and ``M W = I`` at the distinct sampled states (the grid
    states, the random states): the states and the result's ``bounds``."""
    n = X.shape[1]
    idx = np.r_[0:n_grid:per_state, n_grid:X.shape[0]]
    states = np.vstack([X[:n_grid:per_state], X[n_grid:]])
    Ms = M[idx]
    mev = np.linalg.eigvalsh(0.5 * (Ms + np.swapaxes(Ms, 1, 2)))
    m_lo = getattr(metric, "m_lo", None)
    m_hi = getattr(metric, "m_hi", None)
    rtol = 1e-9
    lo_ok = mev[:, 0] >= (m_lo * (1 - rtol) if m_lo is not None else -np.inf)
    hi_ok = mev[:, -1] <= (m_hi * (1 + rtol) if m_hi is not None else np.inf)
    inv_err = float(np.max(np.abs(Ms @ W[idx] - np.eye(n))))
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
    return states, bounds
