"""Path discretisation: CGL nodes, spectral differentiation, Clenshaw-Curtis quadrature, energy.

A path ``c`` is the polynomial of degree ``D`` through its values at the ``D + 1``
Chebyshev-Gauss-Lobatto nodes; its energy ``E(c) = int_0^1 c'^T M(c) c' ds`` of equation
(Riemannian distance and energy) is Clenshaw-Curtis quadrature of degree ``K`` (default
``2 D - 2``). Works on CasADi ``SX``/``MX``/``DM`` as well as numbers.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import casadi as ca
import numpy as np

__all__ = [
    "DEFAULT_DEGREE", "DEFAULT_TOL", "MetricFn", "assemble_path", "cgl_nodes", "check_degree",
    "clenshaw_curtis_weights", "default_quadrature_degree", "differentiation_matrix", "energy",
    "interpolation_matrix", "quadrature_rule", "regrid_matrix", "uniform_matrix",
]


MetricFn = Callable[[Any], Any]
"""A metric: maps a CasADi ``n x 1`` column to an ``n x n`` CasADi matrix ``M(x)`` (SPD)."""

DEFAULT_DEGREE = 8
"""Default path degree ``D`` (``D + 1`` nodes, ``K = 14``): relative distance error <= 1e-8 on the
closed-form test metrics over the tank box (``D = 6`` reaches 1e-6 with no margin); its cost
per call: ``bench/bench_geodesic.py``."""

DEFAULT_TOL = 1e-10
"""Default gradient tolerance, ``|grad E|_inf <= tol * max(1, sqrt(E))``."""



# --------------------------------------------------------------------------------------------
# Spectral helpers
# --------------------------------------------------------------------------------------------
def check_degree(D: int, minimum: int = 1) -> int:
    if isinstance(D, bool) or not isinstance(D, (int, np.integer)) or D < minimum:
        raise ValueError(f"degree must be an integer >= {minimum}, got {D!r}")
    return int(D)


def cgl_nodes(D: int) -> np.ndarray:
    """Chebyshev-Gauss-Lobatto nodes on ``[0, 1]``.

    Parameters
    ----------
    D : int
        Polynomial degree (>= 1); there are ``D + 1`` nodes.

    Returns
    -------
    numpy.ndarray
        ``s_k = (1 - cos(k pi / D)) / 2 = sin^2(k pi / (2 D))``, increasing, ``s_0 = 0``,
        ``s_D = 1`` exactly.
    """
    D = check_degree(D)
    return np.sin(np.pi * np.arange(D + 1) / (2 * D)) ** 2


def differentiation_matrix(D: int) -> np.ndarray:
    """Chebyshev differentiation matrix with respect to ``s`` on ``[0, 1]`` at :func:`cgl_nodes`.

    ``(Dm @ c)[k] = p'(s_k)`` for the degree-``D`` interpolant ``p`` of the node values ``c``;
    exact for polynomials of degree ``<= D``. Built from the barycentric weights of the CGL nodes
    (Trefethen, *Spectral Methods in MATLAB*, ``cheb``) with node differences from trigonometric
    identities and the negative-sum trick on the diagonal.

    Parameters
    ----------
    D : int
        Polynomial degree (>= 1).

    Returns
    -------
    numpy.ndarray
        ``(D + 1, D + 1)`` matrix.
    """
    D = check_degree(D)
    k = np.arange(D + 1)
    c = np.ones(D + 1)
    c[0] = c[-1] = 2.0
    c *= (-1.0) ** k
    i, j = np.meshgrid(k, k, indexing="ij")
    # s_i - s_j = (cos(j pi/D) - cos(i pi/D)) / 2 = sin((i + j) pi/(2D)) sin((i - j) pi/(2D)).
    ds = np.sin((i + j) * np.pi / (2 * D)) * np.sin((i - j) * np.pi / (2 * D))
    off = i != j
    Dm = np.zeros((D + 1, D + 1))
    Dm[off] = (c[i[off]] / c[j[off]]) / ds[off]
    Dm[k, k] = -Dm.sum(axis=1)
    return Dm


def clenshaw_curtis_weights(D: int) -> np.ndarray:
    """Clenshaw-Curtis quadrature weights on ``[0, 1]`` at :func:`cgl_nodes`.

    ``sum_k w_k p(s_k) = int_0^1 p(s) ds`` exactly for polynomials of degree ``<= D`` (``D + 1``
    for even ``D``). Trefethen's ``clencurt``, halved to map ``[-1, 1]`` onto ``[0, 1]``.

    Parameters
    ----------
    D : int
        Polynomial degree (>= 1).

    Returns
    -------
    numpy.ndarray
        ``(D + 1,)`` positive weights summing to 1.
    """
    D = check_degree(D)
    theta = np.pi * np.arange(D + 1) / D
    w = np.zeros(D + 1)
    inner = theta[1:-1]
    v = np.ones(D - 1)
    if D % 2 == 0:
        w[0] = w[-1] = 1.0 / (D**2 - 1)
        for q in range(1, D // 2):
            v -= 2.0 * np.cos(2 * q * inner) / (4 * q**2 - 1)
        v -= np.cos(D * inner) / (D**2 - 1)
    else:
        w[0] = w[-1] = 1.0 / D**2
        for q in range(1, (D - 1) // 2 + 1):
            v -= 2.0 * np.cos(2 * q * inner) / (4 * q**2 - 1)
    w[1:-1] = 2.0 * v / D
    return 0.5 * w


def interpolation_matrix(D: int, t: Any) -> np.ndarray:
    """Matrix mapping values at the ``D + 1`` :func:`cgl_nodes` to the interpolant at points ``t``.

    Barycentric Lagrange interpolation (weights ``(-1)^k``, halved at the endpoints); exact for
    polynomials of degree ``<= D``.

    Parameters
    ----------
    D : int
        Degree of the interpolant (>= 1).
    t : array-like
        Evaluation points in ``[0, 1]``.

    Returns
    -------
    numpy.ndarray
        ``(len(t), D + 1)`` matrix ``P`` with ``p(t_i) = (P @ c)[i]``.
    """
    D = check_degree(D)
    s = cgl_nodes(D)
    t = np.atleast_1d(np.asarray(t, dtype=float))
    bw = (-1.0) ** np.arange(D + 1)
    bw[0] *= 0.5
    bw[-1] *= 0.5
    P = np.zeros((t.size, D + 1))
    for i, ti in enumerate(t):
        d = ti - s
        hit = np.flatnonzero(np.abs(d) <= 1e-15)
        if hit.size:
            P[i, hit[0]] = 1.0
        else:
            q = bw / d
            P[i] = q / q.sum()
    return P


@functools.lru_cache(maxsize=64)
def regrid_matrix(D: int, to_degree: int) -> np.ndarray:
    """:func:`interpolation_matrix` from degree ``D`` to the ``to_degree + 1`` CGL nodes (a
    path re-interpolated to another degree); cached, read-only."""
    P = interpolation_matrix(D, cgl_nodes(to_degree))
    P.setflags(write=False)
    return P


@functools.lru_cache(maxsize=64)
def uniform_matrix(D: int, points: int) -> np.ndarray:
    """:func:`interpolation_matrix` from degree ``D`` to ``points`` points uniform in ``[0, 1]``
    (a path sampled for a bound along it); cached, read-only."""
    P = interpolation_matrix(D, np.linspace(0.0, 1.0, points))
    P.setflags(write=False)
    return P


def default_quadrature_degree(D: int) -> int:
    """Default Clenshaw-Curtis degree ``K = 2 D - 2`` for a path of degree ``D``.

    With ``K = D`` (quadrature at the path's own nodes) the minimiser exploits aliasing: the
    discrete energy undershoots ``d^2`` and converges only algebraically in ``D``. ``K = 2 D - 2``
    integrates ``c'^T M c'`` exactly for constant ``M`` and restores spectral convergence (see
    ``bench/bench_geodesic.py``).
    """
    D = check_degree(D)
    return max(D, 2 * D - 2)


def assemble_path(x: Any, interior: Any, y: Any) -> Any:
    """Stack the node values ``C = [x^T; interior; y^T]`` (row ``k`` is ``c(s_k)``).

    Parameters
    ----------
    x, y : CasADi or array-like, ``n x 1`` or ``(n,)``
        Endpoints ``c(0)`` and ``c(1)``.
    interior : CasADi or array-like, ``(D - 1) x n``
        Interior node values.

    Returns
    -------
    casadi.SX | casadi.MX | casadi.DM
        ``(D + 1) x n`` matrix of node values.
    """
    x = x if isinstance(x, (ca.SX, ca.MX, ca.DM)) else ca.DM(np.asarray(x, dtype=float))
    y = y if isinstance(y, (ca.SX, ca.MX, ca.DM)) else ca.DM(np.asarray(y, dtype=float))
    if x.shape[1] != 1:
        x = x.T
    if y.shape[1] != 1:
        y = y.T
    return ca.vertcat(x.T, interior, y.T)


def quadrature_rule(D: int, quadrature_degree: int | None = None) -> tuple[np.ndarray, ...]:
    """Quadrature data for a degree-``D`` path: ``(t, w, P, PD)``.

    ``t``, ``w`` are the ``K + 1`` Clenshaw-Curtis nodes and weights on ``[0, 1]``
    (``K = quadrature_degree``, default :func:`default_quadrature_degree`), ``P`` interpolates the
    path's node values to ``t`` and ``PD = P @ differentiation_matrix(D)`` gives ``c'(t)``. So
    ``int_0^1 f(c(s), c'(s)) ds ~ sum_j w_j f((P C)_j, (PD C)_j)``.
    """
    D = check_degree(D)
    K = default_quadrature_degree(D) if quadrature_degree is None else quadrature_degree
    K = check_degree(K)
    if K < D:
        raise ValueError(f"quadrature_degree must be >= degree ({D}), got {K}")
    Dm = differentiation_matrix(D)
    if K == D:
        return cgl_nodes(D), clenshaw_curtis_weights(D), np.eye(D + 1), Dm
    t = cgl_nodes(K)
    P = interpolation_matrix(D, t)
    return t, clenshaw_curtis_weights(K), P, P @ Dm


def energy(M: MetricFn, C: Any, quadrature_degree: int | None = None) -> Any:
    """Discrete path energy ``E(c) = int_0^1 c'(s)^T M(c(s)) c'(s) ds``.

    Energy form of equation (Riemannian distance and energy): the squared speed is integrated
    instead of the speed; the minimiser is the geodesic of equation (geodesic), where
    ``E = d^2``. ``c`` is the degree-``D`` interpolant of the node values ``C`` at
    :func:`cgl_nodes`; ``c'`` is from :func:`differentiation_matrix`; the integral is
    Clenshaw-Curtis quadrature of degree ``K`` (:func:`quadrature_rule`; ``K = D`` is quadrature
    at the path's own nodes).

    Parameters
    ----------
    M : callable
        Maps a CasADi ``n x 1`` column to the ``n x n`` CasADi metric matrix.
    C : casadi.SX | casadi.MX | casadi.DM | array-like
        ``(D + 1) x n`` node values (row ``k`` is ``c(s_k)``), ``D >= 1``.
    quadrature_degree : int, optional
        ``K >= D``; default :func:`default_quadrature_degree` (as :class:`GeodesicSolver`).

    Returns
    -------
    casadi.SX | casadi.MX | float
        Scalar energy expression of the same CasADi type as ``C``; a float for numeric ``C``.
    """
    numeric = not isinstance(C, (ca.SX, ca.MX, ca.DM))
    if numeric:
        C = ca.DM(np.atleast_2d(np.asarray(C, dtype=float)))
    D = C.shape[0] - 1
    _, w, P, PD = quadrature_rule(D, quadrature_degree)
    Cq = C if P.shape[0] == D + 1 and np.array_equal(P, np.eye(D + 1)) else ca.mtimes(ca.DM(P), C)
    dCq = ca.mtimes(ca.DM(PD), C)
    total = 0
    for k in range(w.size):
        v = dCq[k, :].T
        Mk = M(Cq[k, :].T)
        if not isinstance(Mk, (ca.SX, ca.MX, ca.DM)):
            Mk = ca.DM(np.asarray(Mk, dtype=float))
        total = total + w[k] * ca.bilin(Mk, v, v)
    if numeric:
        return float(total)
    return total
