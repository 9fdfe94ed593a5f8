"""Every SOS route checked against its own process before the programme of (min:sos) is built.

A route's polynomials certify the polynomial model they are: a hand-written route that disagrees
with the process's ``rhs_drift`` certifies another model. :func:`check_route` evaluates, at
sampled points of the region (its corners, its centre and uniform points), the route's ``w_now``,
``w_next``, ``abA / (a b)`` and ``B``, with ``z`` from the states through the route's
coordinates (:data:`ccmpc.synthesis.metric.COORDINATE_MAPS`), and compares them with the
process's own Euler step and Jacobian (:meth:`ccmpc.processes.base.Process.batch_step`, at
``u = 0``: ``A`` and the W-states at ``x+`` do not depend on ``u``). A deviation beyond the
route's declared error (``SOSRoute.w_next_error``, ``SOSRoute.A_error``; zero for an exact route)
plus a rounding tolerance (:data:`ROUNDING_RTOL`) stops synthesis with one line.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ccmpc.polynomial import Poly
from ccmpc.processes.route import SOSRoute
from ccmpc.synthesis.metric import COORDINATE_MAPS

__all__ = ["CHECK_POINTS", "ROUNDING_RTOL", "check_points", "check_route"]

CHECK_POINTS = 256
"""Uniform points of the region in the check (besides its corners and its centre)."""

ROUNDING_RTOL = 1e-9
"""The rounding tolerance, relative to each entry's scale on the region (its largest magnitude
at the points plus ``half_i / half_j``, the unit-consistent size of ``dx_i+ / dx_j``). Both
sides evaluate one function in double precision, the route's polynomials in coordinates scaled
to the region and the hand routes' ``abA / (a b)`` with ``a b >= congruence_min_sq > 0``: they
differ by a few hundred ``eps`` of that scale, so ``1e-9`` is orders above rounding and below
any modelling error worth stopping for."""


def check_points(region: np.ndarray, count: int = CHECK_POINTS, seed: int = 0) -> np.ndarray:
    """The region's corners (up to 4096), its centre and ``count`` uniform points (fixed
    seed): ``(N, n)``."""
    lo, hi = region[:, 0], region[:, 1]
    n = region.shape[0]
    parts = [((lo + hi) / 2)[None, :], np.random.default_rng(seed).uniform(lo, hi, (count, n))]
    if n <= 12:
        bits = (np.arange(2**n)[:, None] >> np.arange(n)[None, :]) & 1
        parts.insert(0, np.where(bits == 1, hi, lo))
    return np.vstack(parts)


def _route_values(route: SOSRoute, X: np.ndarray, n: int) -> dict[str, np.ndarray]:
    """``w_now``, ``w_next`` ``(N, k)``, ``A = abA / (a b)`` ``(N, n, n)`` and ``B`` of the
    route at the states ``X``."""
    nz = len(route.z_lo)
    Z = np.empty((X.shape[0], nz))
    for j, c in enumerate(route.coordinates):
        g = COORDINATE_MAPS[c["map"]][0]
        Z[:, j] = (g(X[:, int(c["state"])]) - float(c["center"])) / float(c["scale"])
    rp = route.build([Poly.variable(nz, j) for j in range(nz)])

    def at(p: Any) -> np.ndarray:
        return np.broadcast_to(p(Z) if isinstance(p, Poly) else float(p), (X.shape[0],))

    k = len(route.w_states)
    w_now = np.column_stack([at(p) for p in rp.w_now]) if k else np.zeros((len(X), 0))
    w_next = np.column_stack([at(p) for p in rp.w_next]) if k else np.zeros((len(X), 0))
    abA = np.array([[at(rp.abA[i, j]) for j in range(n)] for i in range(n)]).transpose(2, 0, 1)
    return {"w_now": w_now, "w_next": w_next, "A": abA / (at(rp.a) * at(rp.b))[:, None, None],
            "B": np.asarray(rp.B, float)}


def _worst(name: str, got: np.ndarray, ref: np.ndarray, declared: np.ndarray,
           unit: np.ndarray, X: np.ndarray) -> dict:
    """The entry of ``got`` farthest beyond its allowance from ``ref`` (``(N, ...)``)."""
    dev = np.abs(got - ref)
    if dev.size == 0:  # no W-states
        return {"quantity": name, "entry": None}
    allowed = declared + ROUNDING_RTOL * (np.max(np.abs(ref), axis=0) + unit)
    ratio = np.where(np.isfinite(dev), dev / np.maximum(allowed, 1e-300), np.inf)
    flat = int(np.argmax(ratio))
    p, *entry = np.unravel_index(flat, ratio.shape)
    idx = tuple(int(v) for v in entry)
    return {"quantity": name, "entry": list(idx), "deviation": float(dev[(p, *idx)]),
            "allowed": float(allowed[idx]), "ratio": float(ratio[(p, *idx)]),
            "x": [float(v) for v in X[p]]}


def check_route(process: Any, route: SOSRoute, tau: float, region: Any) -> dict:
    """Compare ``route`` with ``process``'s own Euler model at :func:`check_points` of
    ``region``; a summary for the artifact, or one ``ValueError`` line naming the process,
    ``tau`` and the worst entry when a deviation exceeds the declared error plus rounding.

    Checked: ``w_now`` against the W-states, ``w_next`` against them at ``x+`` (and inside
    ``w_next_range``), ``abA / (a b)`` against ``A = dF/dx`` and ``B`` against ``dF/du``.
    """
    box = np.asarray(region, float)
    n, tau = int(process.n), float(tau)
    name = getattr(process, "name", type(process).__name__)
    ws = list(route.w_states)
    if route.approximation is not None and (route.w_next_error is None or route.A_error is None):
        raise ValueError(f"{name}: the SOS route approximates the model but declares no error "
                         f"bounds (SOSRoute.w_next_error, SOSRoute.A_error) to check it against")
    e_w = np.zeros(len(ws)) if route.w_next_error is None else np.asarray(route.w_next_error,
                                                                            float)
    e_A = np.zeros((n, n)) if route.A_error is None else np.asarray(route.A_error, float)
    X = check_points(box)
    xn, A, B = process.batch_step(X, np.zeros((X.shape[0], process.m)), tau)
    with np.errstate(all="ignore"):
        got = _route_values(route, X, n)
    half = 0.5 * (box[:, 1] - box[:, 0])
    wnr = np.asarray(route.w_next_range, float).reshape(len(ws), 2)
    outside = np.maximum(wnr[:, 0] - xn[:, ws], xn[:, ws] - wnr[:, 1]).clip(min=0.0)
    checks = [
        _worst("w_now", got["w_now"], X[:, ws], np.zeros(len(ws)), half[ws], X),
        _worst("w_next", got["w_next"], xn[:, ws], e_w, half[ws], X),
        _worst("w_next_range", outside, np.zeros_like(outside), e_w, half[ws], X),
        _worst("A", got["A"], A, e_A, half[:, None] / half[None, :], X),
        _worst("B", got["B"][None], B[:1], np.zeros_like(got["B"]), np.zeros_like(got["B"]), X),
    ]
    checks = [c for c in checks if c["entry"] is not None]
    worst = max(checks, key=lambda c: c["ratio"])
    if not worst["ratio"] <= 1.0:
        entry = f"[{', '.join(str(v) for v in worst['entry'])}]" if worst["entry"] else ""
        raise ValueError(
            f"{name}: the SOS route disagrees with the process's own Euler model at tau = "
            f"{tau:g}: {worst['quantity']}{entry} is off by {worst['deviation']:.3g} (allowed "
            f"{worst['allowed']:.3g}) at x = [{', '.join(f'{v:.6g}' for v in worst['x'])}]")
    return {"points": int(X.shape[0]), "rounding_rtol": ROUNDING_RTOL,
            "declared_error": route.approximation is not None,
            "worst": {c["quantity"]: {k: c[k] for k in ("entry", "deviation", "allowed")}
                      for c in checks}}
