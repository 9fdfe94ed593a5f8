"""The SOS route of a process derived from its equations, when its drift is polynomial.

A process's :meth:`~ccmpc.processes.base.Process.rhs_drift`, written with
:func:`~ccmpc.processes.base.vec`, is evaluated on the variables of :class:`ccmpc.polynomial.Poly`
(a NumPy object array): a polynomial drift comes out as ``n`` exact polynomials ``f_c(x)``; any
other operation (``exp``, ``sqrt``, a division by a state, a comparison) raises, and the drift is
reported as not polynomial (:class:`NotPolynomialError`). From ``f_c`` and the constant ``B_c``
(:func:`derived_route`), for (tractable_con):

* the Euler model ``x+ = x + tau f_c(x)`` and its Jacobian ``A = I + tau df_c/dx`` by exact
  polynomial differentiation (:meth:`Poly.diff`), ``B(tau) = tau B_c``;
* ``W`` of the states ``B_c`` does not move (``Process.u_free_states``), and their range at ``x+``
  over the region by a rigorous Bernstein enclosure (:func:`ccmpc.interval.bernstein_enclosure`);
* the coordinates ``z_i = (x_i - center_i) / half_i`` (``identity`` maps scaling the region box
  onto ``[-1, 1]^n``) and congruence factors ``a = b = 1``: the route is exact.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ccmpc.interval import bernstein_enclosure
from ccmpc.polynomial import Poly, PolyMat
from ccmpc.processes.route import RoutePolys, SOSRoute

__all__ = ["NotPolynomialError", "derived_route", "drift_polys", "euler_polys"]

_NOT_POLYNOMIAL = (TypeError, AttributeError, ValueError, NotImplementedError, ArithmeticError)
"""What a non-polynomial operation on :class:`Poly` raises (NumPy ufuncs, CasADi, ``float``)."""


class NotPolynomialError(ValueError):
    """The drift of a process is not a polynomial in its states."""


def drift_polys(process: Any) -> list[Poly]:
    """``f_c`` as ``n`` polynomials in the states, from ``rhs_drift`` on :class:`Poly` variables.

    Raises :class:`NotPolynomialError` (one line naming the process and what failed) when
    ``rhs_drift`` does not compute on polynomials or returns something else than ``n`` of them.
    """
    n = int(process.n)
    x = np.empty(n, dtype=object)
    x[:] = [Poly.variable(n, i) for i in range(n)]
    name = getattr(process, "name", type(process).__name__)
    try:
        out = process.rhs_drift(x)
    except _NOT_POLYNOMIAL as exc:
        reason = str(exc).splitlines()[0] if str(exc) else ""
        raise NotPolynomialError(f"{name}: rhs_drift is not polynomial in the states (on "
                                 f"polynomials: {type(exc).__name__}: {reason})") from None
    parts = list(out) if isinstance(out, (list, tuple, np.ndarray)) else None
    if parts is None or len(parts) != n or not all(
            isinstance(p, Poly) or np.isscalar(p) and np.isreal(p) for p in parts):
        raise NotPolynomialError(f"{name}: rhs_drift on polynomials returned "
                                 f"{type(out).__name__}, not {n} polynomials")
    return [p if isinstance(p, Poly) else Poly.constant(n, float(p)) for p in parts]


def euler_polys(f: list[Poly], tau: float) -> tuple[list[Poly], list[list[Poly]]]:
    """The Euler step's drift ``x + tau f_c(x)`` and its Jacobian ``I + tau df_c/dx``,
    (sys_nom_taus), as polynomials in the states."""
    n = len(f)
    F = [Poly.variable(n, i) + f[i] * float(tau) for i in range(n)]
    A = [[f[i].diff(j) * float(tau) + (1.0 if i == j else 0.0) for j in range(n)]
         for i in range(n)]
    return F, A


def _check_region(region: Any, n: int) -> np.ndarray:
    try:
        box = np.asarray(region, float)
    except (TypeError, ValueError):
        raise ValueError(f"region.x: not a box of numbers: {region!r}") from None
    if box.shape != (n, 2) or not np.all(box[:, 0] < box[:, 1]):
        raise ValueError(f"region.x: need {n} intervals [lo, hi] with lo < hi")
    return box


def derived_route(process: Any, f: list[Poly], tau: float, region: Any) -> SOSRoute:
    """The exact SOS route of the polynomial drift ``f`` at ``tau`` on ``region``.

    See the module docstring. ``w_next_range``: the Bernstein enclosure of each W-state's
    ``x+`` over the region, which contains the exact range and exceeds it by at most the
    recorded ``model.w_next_enclosure.excess_bound`` (the values at the pieces' corners lie in
    the range).
    """
    n, tau = int(process.n), float(tau)
    box = _check_region(region, n)
    center, half = box.mean(axis=1), 0.5 * (box[:, 1] - box[:, 0])
    ws = tuple(process.u_free_states)
    F, A = euler_polys(f, tau)
    enc = [bernstein_enclosure(F[i], box[:, 0], box[:, 1]) for i in ws]
    B = tau * np.asarray(process.B_c, float)

    def build(z: list) -> RoutePolys:
        nv = z[0].nvars
        xz = [z[i] * float(half[i]) + float(center[i]) for i in range(n)]
        one = Poly.constant(nv, 1.0)
        abA = PolyMat([[A[i][j].compose(xz, nv) for j in range(n)] for i in range(n)])
        return RoutePolys(w_now=[xz[i] for i in ws], w_next=[F[i].compose(xz, nv) for i in ws],
                          a=one, b=one, abA=abA, B=B)

    names = [v.name for v in getattr(process, "states", ())] or [f"x{i + 1}" for i in range(n)]
    schema = getattr(process, "PARAMS_SCHEMA", {}).get("properties", {})
    model = {
        "name": process.name,
        "discretisation": "euler",
        "route": "derived from rhs_drift by exact polynomial algebra (ccmpc.processes.derive)",
        "params": {k: getattr(process, k) for k in schema if hasattr(process, k)},
        "equations": "; ".join(f"{names[i]}' = {f[i].format(names)}" for i in range(n))
        + f"; plus B_c u, B_c = {np.asarray(process.B_c, float).tolist()}",
        "w_next_enclosure": {
            "method": "Bernstein coefficients of x+ on the region box",
            "pieces_per_axis": [e.pieces for e in enc],
            "excess_bound": [e.excess for e in enc],
        },
    }
    return SOSRoute(
        z_lo=-np.ones(n), z_hi=np.ones(n),
        coordinates=[{"state": i, "map": "identity", "center": float(center[i]),
                      "scale": float(half[i])} for i in range(n)],
        w_states=ws,
        w_next_range=np.array([[e.lo, e.hi] for e in enc]).reshape(len(ws), 2),
        build=build, congruence_min_sq=1.0, model=model, approximation=None,
    )
