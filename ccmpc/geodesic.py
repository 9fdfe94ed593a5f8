"""Pseudospectral Riemannian geodesics: equations (Riemannian distance and energy), (geodesic).

The paper defines the Riemannian distance as the length of the shortest path,
``d(x, x*) = min_c int_0^1 sqrt(c'(s)^T M(c(s)) c'(s)) ds``, equation (Riemannian distance and
energy), and the geodesic ``gamma`` as its minimiser, equation (geodesic). As in Leung & Manchester
(2017) we minimise the *energy* ``E(c) = int_0^1 c'^T M(c) c' ds`` instead: its minimisers are the
constant-speed geodesics, for which ``E = d^2`` (Cauchy-Schwarz), and it is smooth in ``c``.

Discretisation: ``c`` is the polynomial of degree ``D`` interpolating its values at the ``D + 1``
Chebyshev-Gauss-Lobatto (CGL) nodes ``s_0 = 0 < ... < s_D = 1``; ``c'`` is the Chebyshev
differentiation matrix times the node values, and the integral is Clenshaw-Curtis quadrature of
degree ``K`` (``K + 1`` CGL nodes; ``K = D`` is quadrature at the path's own nodes). The default is
``K = 2 D - 2`` (:func:`default_quadrature_degree`): with ``K = D`` the minimiser exploits
aliasing, the discrete energy undershoots ``d^2`` and the error decays only algebraically in ``D``
(``bench/bench_geodesic.py``). The endpoints are fixed, ``c(0) = x``, ``c(1) = y``; the interior
node values minimise the discrete energy by a damped Newton method in NumPy around CasADi SX
functions.

The one distance module of the project. :class:`GeodesicSolver` is the free solver (warm
started from its last path); :class:`BoxGeodesicSolver` keeps the path nodes in a box (the
contraction region, where the metric is certified) by a projected Newton method;
:func:`multistart_solve` and :class:`MultiStartDistance` solve from several starting paths
(straight line, L-shaped paths, the shifted last path) against the local minima of the discrete
energy, and then continue (warm start) along a family of nearby problems.

The helpers :func:`cgl_nodes`, :func:`differentiation_matrix`, :func:`clenshaw_curtis_weights`,
:func:`interpolation_matrix`, :func:`quadrature_rule`, :func:`assemble_path` and :func:`energy`
work on CasADi ``SX``/``MX``/``DM`` as well as numbers, so an NLP (the MPC) can build the same
discrete energy from its own decision variables.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
from scipy.linalg.lapack import dpotrf, dpotrs

MetricFn = Callable[[Any], Any]
"""A metric: maps a CasADi ``n x 1`` column to an ``n x n`` CasADi matrix ``M(x)`` (SPD)."""

DEFAULT_DEGREE = 8
"""Default path degree ``D`` (``D + 1`` nodes, ``K = 14``): relative distance error <= 1e-8 on the
closed-form test metrics over the tank box (``D = 6`` reaches 1e-6 with no margin), about 0.3 ms
per warm-started call for ``n = 2``; see ``bench/bench_geodesic.py``."""

DEFAULT_TOL = 1e-10
"""Default gradient tolerance, ``|grad E|_inf <= tol * max(1, sqrt(E))``."""


# --------------------------------------------------------------------------------------------
# Spectral helpers
# --------------------------------------------------------------------------------------------
def _check_degree(D: int, minimum: int = 1) -> int:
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
    D = _check_degree(D)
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
    D = _check_degree(D)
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
    D = _check_degree(D)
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
    D = _check_degree(D)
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


def default_quadrature_degree(D: int) -> int:
    """Default Clenshaw-Curtis degree ``K = 2 D - 2`` for a path of degree ``D``.

    With ``K = D`` (quadrature at the path's own nodes) the minimiser exploits aliasing: the
    discrete energy undershoots ``d^2`` and converges only algebraically in ``D``. ``K = 2 D - 2``
    integrates ``c'^T M c'`` exactly for constant ``M`` and restores spectral convergence (see
    ``bench/bench_geodesic.py``).
    """
    D = _check_degree(D)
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
    D = _check_degree(D)
    K = default_quadrature_degree(D) if quadrature_degree is None else quadrature_degree
    K = _check_degree(K)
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


# --------------------------------------------------------------------------------------------
# Solver
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class GeodesicResult:
    """A (discrete) minimising geodesic from ``x`` to ``y``.

    Attributes
    ----------
    distance : float
        Riemannian distance ``d(x, y) = sqrt(E)`` at the minimiser.
    energy : float
        Discrete energy ``E`` of the returned path.
    s : numpy.ndarray
        ``(D + 1,)`` CGL nodes on ``[0, 1]``.
    path : numpy.ndarray
        ``(D + 1, n)`` node values, ``path[0] = x``, ``path[-1] = y``.
    iterations : int
        Newton iterations taken.
    converged : bool
        Whether the gradient tolerance was met.
    gradient_norm : float
        Final ``|grad E|_inf`` over the interior nodes.
    """

    distance: float
    energy: float
    s: np.ndarray
    path: np.ndarray
    iterations: int
    converged: bool
    gradient_norm: float


class _Evaluator:
    """Low-overhead evaluation of a CasADi Function through preallocated NumPy buffers.

    Uses ``Function.buffer`` (CasADi >= 3.6): each C-order array holds CasADi's column-major
    memory, e.g. a ``(K + 1, n)`` array is the ``n x (K + 1)`` CasADi argument.
    """

    def __init__(self, f: ca.Function, args: list[np.ndarray], res: list[np.ndarray]):
        self.name = f.name()
        self.args = args
        self.res = res
        self._buf, self._trigger = f.buffer()
        for i, a in enumerate(self.args):
            self._buf.set_arg(i, memoryview(a))
        for i, r in enumerate(self.res):
            self._buf.set_res(i, memoryview(r))

    def __call__(self) -> list[np.ndarray]:
        self._trigger()
        return self.res


def _is_posint(v: Any) -> bool:
    return not isinstance(v, bool) and isinstance(v, (int, np.integer)) and v >= 1


class GeodesicSolver:
    """Pseudospectral minimum-energy geodesic solver, equations (geodesic) and (Riemannian
    distance and energy).

    Parameters
    ----------
    M : callable
        Metric: maps a CasADi ``n x 1`` column (SX) to the ``n x n`` SPD CasADi matrix ``M(x)``.
    n : int
        State dimension.
    degree : int
        Polynomial degree ``D >= 2`` of the path (``D - 1`` free interior nodes).
    tol : float
        Stop when ``|grad E|_inf <= tol * max(1, sqrt(E))``.
    max_iter : int
        Maximum number of Newton iterations.
    quadrature_degree : int, optional
        Clenshaw-Curtis degree ``K >= D``; default :func:`default_quadrature_degree`.

    Notes
    -----
    The energy is ``E = sum_j w_j f(c_j, v_j)`` with ``f(c, v) = v^T M(c) v`` and ``c_j``, ``v_j``
    linear in the node values. One CasADi SX function, mapped over the ``K + 1`` quadrature
    nodes, returns ``f``, its gradient and its ``2n x 2n`` Hessian in ``(v, c)``; the gradient and
    Hessian of ``E`` in the interior nodes are assembled from them with constant matrices (chain
    rule), far cheaper than a Hessian of the whole SX energy. The minimisation is a damped Newton
    method in NumPy: Cholesky step, or an eigenvalue-modified (absolute value) Hessian when it is
    not positive definite, Armijo backtracking on ``E``. :attr:`energy_function` is the same
    energy as a CasADi Function of ``(z, x, y)``, ``z = path[1:-1].ravel()``. The instance keeps
    the last converged path to warm-start the next :meth:`solve`; it is therefore not thread
    safe.
    """

    def __init__(
        self,
        M: MetricFn,
        n: int,
        degree: int = DEFAULT_DEGREE,
        tol: float = DEFAULT_TOL,
        max_iter: int = 50,
        quadrature_degree: int | None = None,
    ) -> None:
        if not _is_posint(n):
            raise ValueError(f"n must be a positive integer, got {n!r}")
        D = _check_degree(degree, minimum=2)
        if not (isinstance(tol, (int, float)) and np.isfinite(tol) and tol > 0):
            raise ValueError(f"tol must be a positive finite number, got {tol!r}")
        if not _is_posint(max_iter):
            raise ValueError(f"max_iter must be a positive integer, got {max_iter!r}")
        self.M = M
        self.n = n = int(n)
        self.degree = D
        self.tol = float(tol)
        self.max_iter = int(max_iter)
        self.s = cgl_nodes(D)
        self.quad_s, self.quad_weights, self.quad_interp, self.quad_diff = quadrature_rule(
            D, quadrature_degree
        )
        self.quadrature_degree = K = self.quad_s.size - 1

        # Pointwise integrand f(c, v) = v^T M(c) v with gradient and Hessian in w = (v, c).
        c = ca.SX.sym("c", n)
        v = ca.SX.sym("v", n)
        try:
            Mc = ca.SX(M(c))
        except Exception as exc:  # re-raised with context
            raise ValueError(f"metric M failed on a CasADi SX column of size {n}: {exc}") from exc
        if Mc.shape != (n, n):
            raise ValueError(f"metric M must return an {n} x {n} matrix, got shape {Mc.shape}")
        f = ca.bilin(Mc, v, v)
        Hf, gf = ca.hessian(f, ca.vertcat(v, c))
        point = ca.Function("geodesic_point", [c, v], [f, ca.densify(gf), ca.densify(Hf)])
        point_e = ca.Function("geodesic_point_energy", [c, v], [f])
        # Inputs (n, K+1) column-major are the (K+1, n) row-major arrays c_q, v_q; outputs
        # likewise f (K+1,), grad f (K+1, 2n), hess f (K+1, 2n, 2n) (transposed: symmetric).
        self._PQ = np.vstack([self.quad_interp, self.quad_diff])
        self._cv = np.zeros((2 * (K + 1), n))  # [c_q; v_q], filled by one matmul
        args = [self._cv[: K + 1], self._cv[K + 1 :]]
        res = [np.zeros(K + 1), np.zeros((K + 1, 2 * n)), np.zeros((K + 1, 2 * n, 2 * n))]
        self._eval_full = _Evaluator(point.map(K + 1), args, res)
        self._eval_e = _Evaluator(point_e.map(K + 1), args, [np.zeros(K + 1)])

        # Chain rule: (v_j, c_j) = L_j z + (endpoint terms), affine in z (rows a of L_j: v,
        # rows n + a: c), so E = sum_j w_j f_j, grad E = sum_j w_j L_j^T grad f_j and
        # hess E = sum_j w_j L_j^T hess f_j L_j.
        N = (D - 1) * n
        eye = np.eye(n)
        L = np.stack(
            [
                np.vstack(
                    [np.kron(self.quad_diff[j, 1:-1], eye), np.kron(self.quad_interp[j, 1:-1], eye)]
                )
                for j in range(K + 1)
            ]
        )
        wL = self.quad_weights[:, None, None] * L
        self._L = L  # (K+1, 2n, N)
        self._WLt = wL.reshape(-1, N).T.copy()
        self._nz = N
        self._C = np.zeros((D + 1, n))

        z = ca.SX.sym("z", (D - 1) * n)
        x = ca.SX.sym("x", n)
        y = ca.SX.sym("y", n)
        # Column j of reshape(z, n, D - 1) is interior node j + 1; rows of C are nodes.
        E = energy(M, assemble_path(x, ca.reshape(z, n, D - 1).T, y), K)
        self.energy_function = ca.Function(
            "geodesic_energy", [z, x, y], [E], ["z", "x", "y"], ["E"]
        )
        self._s_int = self.s[1:-1, None]
        self._prev: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    # ----------------------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the warm-start path."""
        self._prev = None

    @property
    def interior_s(self) -> np.ndarray:
        """The interior CGL nodes ``s_1 .. s_{D-1}`` as a column ``(D - 1, 1)``."""
        return self._s_int

    def line_interior(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Interior node values ``(D - 1, n)`` of the straight line from ``x`` to ``y``."""
        return (1.0 - self._s_int) * x + self._s_int * y

    def shifted_interior(self, path: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Interior nodes of ``path`` (``(D + 1, n)``) shifted to the endpoints ``x``, ``y``.

        The linear interpolation of the endpoint changes is added, as in the warm start.
        """
        return self._shift(path[1:-1], path[0], path[-1], x, y)

    def warm_interior(self, x: np.ndarray, y: np.ndarray) -> np.ndarray | None:
        """The last converged path shifted to the endpoints ``x``, ``y`` (None if none)."""
        if self._prev is None:
            return None
        px, py, pz = self._prev
        return self._shift(pz, px, py, x, y)

    def set_warm(self, result: GeodesicResult) -> None:
        """Make ``result`` (a converged path) the next warm start."""
        if result.converged:
            path = result.path
            self._prev = (path[0].copy(), path[-1].copy(), path[1:-1].copy())

    def _shift(self, pz: np.ndarray, px: np.ndarray, py: np.ndarray, x: np.ndarray,
               y: np.ndarray) -> np.ndarray:
        return pz + (1.0 - self._s_int) * (x - px) + self._s_int * (y - py)

    def _validate(self, v: Any, name: str) -> np.ndarray:
        try:
            a = np.array(v, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{name} must be a numeric array of size {self.n}: {exc}") from exc
        if a.shape != (self.n,):
            if a.shape != (self.n, 1):
                raise ValueError(
                    f"{name} must have shape ({self.n},) or ({self.n}, 1), got {a.shape}"
                )
            a = a.reshape(self.n)
        if not np.isfinite(a).all():
            raise ValueError(f"{name} must be finite (no NaN or inf), got {a}")
        return a

    def _set_path(self, z: np.ndarray) -> None:
        self._C[1:-1] = z.reshape(self.degree - 1, self.n)
        np.matmul(self._PQ, self._C, out=self._cv)

    def _energy(self, z: np.ndarray) -> float:
        self._set_path(z)
        return float(self.quad_weights @ self._eval_e()[0])

    def _evaluate(self, z: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        """Energy, gradient and Hessian in the interior node values ``z``."""
        self._set_path(z)
        f, gf, Hf = self._eval_full()
        N = self._nz
        E = float(self.quad_weights @ f)
        g = self._WLt @ gf.reshape(-1)
        H = self._WLt @ np.matmul(Hf, self._L).reshape(-1, N)
        return E, g, H

    @staticmethod
    def _newton_step(H: np.ndarray, g: np.ndarray) -> np.ndarray:
        c, info = dpotrf(H)
        if info == 0:
            step, _ = dpotrs(c, g)
            return -step
        lam, V = np.linalg.eigh(H)
        lam = np.abs(lam)
        lam = np.maximum(lam, 1e-12 * max(float(lam.max()), 1e-300))
        return -V @ ((V.T @ g) / lam)

    def solve(self, x: Any, y: Any, warm_start: bool = True) -> GeodesicResult:
        """Minimum-energy geodesic from ``x`` to ``y``, equation (geodesic).

        Parameters
        ----------
        x, y : array-like, shape ``(n,)`` or ``(n, 1)``
            Endpoints ``gamma(0) = x``, ``gamma(1) = y``.
        warm_start : bool
            Start from the previous converged path shifted to the new endpoints (by adding the
            linear interpolation of the endpoint changes) if its energy is below the straight
            line's; otherwise from the straight line.

        Returns
        -------
        GeodesicResult
            Non-convergence is reported by ``converged=False``, never raised.

        Raises
        ------
        ValueError
            If ``x`` or ``y`` has the wrong shape or is not finite.
        """
        x = self._validate(x, "x")
        y = self._validate(y, "y")
        n, D = self.n, self.degree
        if np.array_equal(x, y):
            path = np.tile(x, (D + 1, 1))
            self._prev = (x, y, path[1:-1].copy())
            return GeodesicResult(0.0, 0.0, self.s.copy(), path, 0, True, 0.0)

        self._C[0] = x
        self._C[-1] = y
        z = self.line_interior(x, y).ravel()
        if warm_start and self._prev is not None:
            zw = self.warm_interior(x, y).ravel()
            if self._energy(zw) < self._energy(z):
                z = zw
        E, g, H = self._evaluate(z)
        gnorm = float(np.abs(g).max())
        converged = False
        it = 0
        while True:
            if gnorm <= self.tol * max(1.0, math.sqrt(max(E, 0.0))):
                converged = True
                break
            if it >= self.max_iter or not math.isfinite(E):
                break
            it += 1
            step = self._newton_step(H, g)
            slope = float(g @ step)  # < 0: descent direction
            t = 1.0
            for _ in range(40):
                z_t = z + t * step
                E_t, g_t, H_t = self._evaluate(z_t)
                # Armijo, with a rounding slack so the last quadratic steps are not rejected.
                if E_t <= E + 1e-4 * t * slope + 1e-14 * abs(E):  # False for NaN
                    break
                t *= 0.5
            else:
                # No decrease possible: converged if the predicted decrease is at rounding level.
                converged = -slope <= 1e-13 * max(abs(E), 1e-300)
                break
            z, E, g, H = z_t, E_t, g_t, H_t
            gnorm = float(np.abs(g).max())

        path = np.empty((D + 1, n))
        path[0] = x
        path[-1] = y
        path[1:-1] = z.reshape(D - 1, n)
        self._prev = (x, y, path[1:-1].copy()) if converged else None
        dist = math.sqrt(E) if E > 0 else 0.0
        return GeodesicResult(dist, float(E), self.s.copy(), path, it, converged, gnorm)

    def distance(self, x: Any, y: Any, warm_start: bool = True) -> float:
        """Riemannian distance ``d(x, y)``, equation (Riemannian distance and energy).

        See :meth:`solve` for the parameters; the geodesic itself is discarded.
        """
        return self.solve(x, y, warm_start=warm_start).distance

    def quadrature(self, path: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Path values, derivatives and weights at the quadrature nodes.

        Parameters
        ----------
        path : numpy.ndarray
            ``(D + 1, n)`` node values, e.g. :attr:`GeodesicResult.path`.

        Returns
        -------
        (c, dc, w) : tuple of numpy.ndarray
            ``c``, ``dc`` of shape ``(K + 1, n)`` and ``w`` of shape ``(K + 1,)`` with
            ``int_0^1 f(c(s), c'(s)) ds ~ sum_j w[j] f(c[j], dc[j])``.
        """
        path = np.asarray(path, dtype=float)
        if path.shape != (self.degree + 1, self.n):
            raise ValueError(f"path must have shape {(self.degree + 1, self.n)}, got {path.shape}")
        # The derivative annihilates constants: subtracting path[0] makes it exactly 0 for x == y.
        dc = self.quad_diff @ (path - path[0])
        return self.quad_interp @ path, dc, self.quad_weights.copy()


# --------------------------------------------------------------------------------------------
# Geodesics in a box, and multi-start
# --------------------------------------------------------------------------------------------
def _check_box(box: Any, n: int) -> np.ndarray:
    try:
        arr = np.asarray(box, dtype=float)
    except (TypeError, ValueError):
        arr = np.zeros(0)
    if arr.shape != (n, 2) or not np.all(arr[:, 0] < arr[:, 1]):
        raise ValueError(f"box must be {n} intervals [lo, hi] with lo < hi, got {box!r}")
    return arr


class BoxGeodesicSolver(GeodesicSolver):
    """Minimum-energy geodesics whose interior nodes stay in a box (the contraction region).

    The discretisation of :class:`GeodesicSolver` (CGL nodes, Clenshaw-Curtis quadrature, the
    same energy, gradient and Hessian), minimised by a projected Newton method (Bertsekas 1982)
    over the box: variables at a bound with the gradient pushing outwards are fixed, a Newton
    step (eigenvalue-modified Hessian if not positive definite) on the others, a projected
    Armijo backtracking. Without active bounds it is the unconstrained solver.

    Why a box: outside the contraction region the metric is an extrapolated polynomial,
    certified nowhere, and unconstrained geodesics can exploit it (for the coupled tanks'
    tau = 10 metric one went to ``x2 = 27``, where ``W`` is large and ``M`` small, halving the
    length). The certified distance of (Riemannian distance and energy) is therefore the one
    over paths in the region; the MPC imposes the same box on its path nodes. An endpoint
    outside the region (``x+`` may leave it) widens the box to it: the smallest box holding
    the region and both endpoints (else the path would have to jump into the region between
    two nodes, an artefact of the degree). Warm starts as in :class:`GeodesicSolver` (the last
    converged path shifted to the new endpoints, projected, kept only if its energy beats the
    projected straight line's).

    Parameters
    ----------
    M, n, degree : as :class:`GeodesicSolver`.
    box : array-like ``(n, 2)``
        ``[lo, hi]`` per state.
    tol, max_iter : float, int
        Stop when the projected gradient ``|g_free|_inf <= tol * max(1, sqrt(E))``; at most
        ``max_iter`` Newton iterations.
    """

    def __init__(self, M: MetricFn, n: int, degree: int, box: Any, tol: float = DEFAULT_TOL,
                 max_iter: int = 60) -> None:
        super().__init__(M, n, degree=degree, tol=tol, max_iter=max_iter)
        self.box = _check_box(box, self.n)
        self.lo = np.tile(self.box[:, 0], self.degree - 1)
        self.hi = np.tile(self.box[:, 1], self.degree - 1)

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
        return self._energy(np.clip(np.asarray(init, float).ravel(), self.lo, self.hi))

    def solve(self, x: Any, y: Any, warm_start: bool = True,
              init: np.ndarray | None = None) -> GeodesicResult:
        """The box-constrained minimum-energy path from ``x`` to ``y``, (geodesic) in the box.

        ``init``: interior node values ``(D - 1, n)`` to start from instead of the straight
        line (and the warm start). Non-convergence is reported by ``converged=False``.
        """
        x = np.asarray(x, dtype=float).reshape(self.n)
        y = np.asarray(y, dtype=float).reshape(self.n)
        D, n = self.degree, self.n
        self._set_box(x, y)
        if init is not None:
            warm_start = False
            line = np.asarray(init, dtype=float).ravel()
        else:
            line = self.line_interior(x, y).ravel()
        lo, hi = self.lo, self.hi
        mini, maxi = np.minimum, np.maximum
        z = mini(maxi(line, lo), hi)
        E = self._energy(z)
        if warm_start and self._prev is not None:
            zw = mini(maxi(self.warm_interior(x, y).ravel(), lo), hi)
            Ew = self._energy(zw)
            if Ew < E:
                z, E = zw, Ew
        converged, it, pgn = False, 0, np.inf
        eps = 1e-12 * (hi - lo)
        lo_e, hi_e = lo + eps, hi - eps
        while True:
            E, g, H = self._evaluate(z)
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
            step_f = self._newton_step(Hf, gf)
            if all_free:
                step = step_f
            else:
                step = np.zeros_like(z)
                step[free] = step_f
            t = 1.0
            for _ in range(40):
                z_t = mini(maxi(z + t * step, lo), hi)
                E_t = self._energy(z_t)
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


def make_geodesic_solver(metric: Any, n: int, degree: int, box: Any | None) -> GeodesicSolver:
    """:class:`BoxGeodesicSolver` of ``metric.M_casadi`` on ``box``, or the free
    :class:`GeodesicSolver` if ``box`` is None."""
    if box is None:
        return GeodesicSolver(metric.M_casadi, n, degree=degree)
    return BoxGeodesicSolver(metric.M_casadi, n, degree, box)


def multistart_solve(solver: BoxGeodesicSolver, x: np.ndarray, y: np.ndarray,
                     k: int | None = None, warm: np.ndarray | None = None) -> GeodesicResult:
    """The best geodesic from several starting paths, equation (geodesic).

    The starts are the straight line, the L-shaped paths (one per axis) and ``warm`` (interior
    nodes) if given; Newton runs from the ``k`` of lowest initial energy (all if None); the
    result of least energy is returned and becomes the solver's warm start.
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    starts = [solver.line_interior(x, y)] + [solver.corner_start(x, y, a)
                                             for a in range(solver.n)]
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

    The energy can have several local minima over paths: for the coupled tanks' tau = 10
    metric (condition number ~1e3, ``W`` growing with ``x2``) a solve from one starting path
    was up to 14% too long at a quarter of 300 sampled pairs. A *fresh* solve therefore runs
    Newton from several starting paths and keeps the least energy; it becomes the warm start of
    the next solves, which *follow* it (continuation: small moves of an endpoint, e.g.
    ``x+(u)`` as ``u`` moves). With a box (:class:`BoxGeodesicSolver`) the starts are the last
    path shifted to the new endpoints, the straight line and the ``n`` L-shaped paths
    (:func:`multistart_solve`); on 300 pairs of that metric no other combination tried found a
    shorter path. Without a box (the free :class:`GeodesicSolver`) they are the warm start and
    the straight line, one solver each, whose roles swap when the line wins.

    Attributes
    ----------
    n_solves : int
        Newton runs so far (one per starting path).
    """

    def __init__(self, metric: Any, n: int, degree: int, box: Any | None):
        self.box = box
        self._follow = make_geodesic_solver(metric, n, degree, box)
        self._spare = make_geodesic_solver(metric, n, degree, box) if box is None else None
        self.degree = self._follow.degree
        self.energy_function = self._follow.energy_function
        self.n_solves = 0

    def fresh(self, x: np.ndarray, y: np.ndarray, hint: GeodesicResult | None = None,
              k: int | None = None) -> GeodesicResult:
        """The best of several starting paths (see the class docstring); ``hint``, a
        geodesic of a nearby problem, replaces the last path as the shifted start; ``k``
        limits Newton to the ``k`` starts of least initial energy."""
        if self.box is not None:
            if hint is not None and hint.converged:
                warm = self._follow.shifted_interior(hint.path, x, y)
            else:
                warm = self._follow.warm_interior(x, y)
            n_starts = 1 + self._follow.n + (warm is not None)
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

    def follow(self, x: np.ndarray, y: np.ndarray) -> GeodesicResult:
        """One solve warm-started from the last (continuation)."""
        self.n_solves += 1
        return self._follow.solve(x, y)

    def distance(self, x: Any, y: Any, k: int | None = None) -> float:
        """``d(x, y)`` from a fresh multi-start solve (``k``: see :meth:`fresh`)."""
        return self.fresh(np.asarray(x, float), np.asarray(y, float), k=k).distance

    def reset(self) -> None:
        """Forget the warm start."""
        self._follow.reset()
        if self._spare is not None:
            self._spare.reset()


# --------------------------------------------------------------------------------------------
# The squared distance as an implicit function of the start point, for batches of points
# --------------------------------------------------------------------------------------------
@dataclass
class DistanceBatch:
    """``D(x_b) = d(x_b, y)^2`` with its gradient and Hessian in ``x_b``, for a batch ``b``.

    Attributes
    ----------
    value : (B,) squared distances (the discrete energy of the minimising box-bounded path).
    grad, hess : (B, n), (B, n, n) first and second derivatives in the start point.
    paths : (B, D + 1, n) the geodesics.
    converged : (B,) bool, the projected gradient met the tolerance at a strict local minimum.
    iterations : int, Newton iterations of the batch.
    fixed : (B, N) 1.0 where an interior node sits at a bound (the next warm start's).
    """

    value: np.ndarray
    grad: np.ndarray
    hess: np.ndarray
    paths: np.ndarray
    converged: np.ndarray
    iterations: int
    fixed: np.ndarray | None = None  # (B, N) 1.0 where an interior node is fixed at a bound


class SquaredDistance:
    """``D(x) = d(x, y)^2`` over paths in the box, as a smooth function of ``x``, batched.

    The distance of (Riemannian distance and energy) is the least discrete energy over paths
    with interior nodes in the box (the certified region, widened to the endpoints as in
    :class:`BoxGeodesicSolver`; same CGL nodes, quadrature and energy). For a batch of start
    points ``x_b`` and one end point ``y`` (the target) every path is minimised at once.

    At the minimiser ``z*(x)`` (free interior nodes ``F``; nodes at a bound, with the gradient
    pushing outwards, fixed), ``D`` is an implicit function of ``x``. First variation (envelope
    theorem, ``grad_F E = 0``): ``grad D = E_x``. Implicit-function theorem on
    ``E_F(x, z*(x)) = 0``: ``hess D = E_xx - E_xF E_FF^{-1} E_Fx``. ``E_FF`` positive definite is
    what makes the path a strict local minimiser: a critical path that is no minimum (a saddle)
    is never returned as converged.

    Solving: from each point's starting path (below), ``unroll`` Newton steps on the free
    nodes in one compiled call for the whole batch (no line search: warm starts are close),
    accepted for a member when its projected gradient meets ``tol``, every pivot of ``E_FF``
    was positive, the energy never rose, the nodes stayed in the box and the fixed nodes'
    gradients point outwards. The other members (far starts, a changed set of fixed nodes) go
    to the careful method: projected Newton (Bertsekas 1982) with eigenvalue-modified steps and
    Armijo backtracking, batched as well.

    Starting paths: the straight line, the ``n`` L-shaped paths and, when given, the warm
    start (geodesics of nearby problems shifted to the new endpoints). ``starts=1`` runs from
    the least initial energy among them; ``starts=k`` from the ``k`` least and keeps the least
    converged energy (as :func:`multistart_solve`).

    Parameters
    ----------
    M : callable
        The metric, ``M(x) -> n x n`` CasADi matrix.
    n, degree : int
        State dimension and path degree ``D``.
    box : (n, 2) array or None
        The region; None for free paths.
    tol, max_iter : float, int
        Stop when ``|g_free|_inf <= tol max(1, sqrt(E))``; the careful method takes at most
        ``max_iter`` iterations.
    compile : bool
        Compile the Newton iteration to C (:func:`ccmpc.codegen.compiled`, cached).
    unroll : int
        Newton steps of the fast call.
    """

    def __init__(self, M: MetricFn, n: int, degree: int, box: Any | None,
                 tol: float = DEFAULT_TOL, max_iter: int = 50, compile: bool = True,
                 unroll: int = 3) -> None:
        from ccmpc.codegen import compiled

        self.n = n = int(n)
        self.degree = D = _check_degree(degree, minimum=2)
        self.N = (D - 1) * n
        self.tol, self.max_iter = float(tol), int(max_iter)
        self.box = None if box is None else _check_box(box, n)
        self.s = cgl_nodes(D)
        self._s_int = self.s[1:-1, None]
        self._s_flat = np.repeat(self.s[1:-1], n)  # node s of each entry of z
        self._Lmask = self._s_flat <= 0.5
        _, w, P, PD = quadrature_rule(D)
        self.quad_weights = w
        self._P, self._PD = P, PD
        self.K1 = K1 = w.size
        self.unroll = int(unroll)
        self.check_starts = True  # starts=1 with a warm start: compare with the line, L-paths
        self._run, self._value = _newton_functions(M, n, D, compiled if compile else None,
                                                   self.box, self.tol)
        # pointwise integrand with derivatives, for the careful method
        c, v = ca.SX.sym("c", n), ca.SX.sym("v", n)
        f = ca.bilin(ca.SX(M(c)), v, v)
        Hf, gf = ca.hessian(f, ca.vertcat(v, c))
        point = ca.Function("ccmpc_energy_point", [c, v], [f, ca.densify(gf), ca.densify(Hf)])
        self._point = compiled(point) if compile else point
        self._maps: dict[int, tuple] = {}
        self._run_maps: dict[int, tuple] = {}
        self._val_maps: dict[int, tuple] = {}
        Dn = D * n
        eye = np.eye(n)
        L = np.stack([np.vstack([np.kron(PD[q, :-1], eye), np.kron(P[q, :-1], eye)])
                      for q in range(K1)])  # (K1, 2n, D n): (v_q, c_q) from vec(C[:-1])
        self._L = L
        self._WLt = (w[:, None, None] * L).reshape(-1, Dn).T.copy()  # (D n, K1 2n)
        self._Dn = Dn
        if self.box is not None:
            self._blo = np.tile(self.box[:, 0], D - 1)
            self._bhi = np.tile(self.box[:, 1], D - 1)
        # the starting paths are linear in (x, y): cands = x @ Ax + y @ Ay, (B, (n + 1) N)
        eye_n = np.eye(n)
        self._Ax = np.stack([self._starts_loop(eye_n[i:i + 1], np.zeros(n)).reshape(-1)
                             for i in range(n)])
        self._Ay = np.stack([self._starts_loop(np.zeros((1, n)), eye_n[i]).reshape(-1)
                             for i in range(n)])
        self._T = np.tile(eye_n, D - 1)  # (n, N): x -> x repeated per interior node

    # ---------------------------------------------------------------------------------------
    def _zeros(self, B: int) -> np.ndarray:
        return np.zeros((B, self.N))

    def _run_buffers(self, B: int) -> tuple:
        key = B
        if key not in self._run_maps:
            n, N = self.n, self.N
            args = [np.zeros((B, n)), np.zeros((B, N)), np.zeros((B, n)), np.zeros((B, N)),
                    np.zeros((B, n)), np.zeros((B, n))]
            res = [np.zeros((B, N)), np.zeros(B), np.zeros((B, N)), np.zeros(B), np.zeros(B),
                   np.zeros((B, n)), np.zeros((B, n, n)), np.zeros(B)]
            self._run_maps[key] = (args, res, _Evaluator(self._run.map(B), args, res))
        return self._run_maps[key]

    def _val_buffers(self, B: int) -> tuple:
        if B not in self._val_maps:
            n, N = self.n, self.N
            args = [np.zeros((B, n)), np.zeros((B, N)), np.zeros((B, n))]
            res = [np.zeros(B)]
            self._val_maps[B] = (args, res, _Evaluator(self._value.map(B), args, res))
        return self._val_maps[B]

    def path_energies(self, X: np.ndarray, Z: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Energies of the paths with start points ``X`` ``(B, n)``, interior nodes ``Z``
        ``(B, N)`` and end point ``y``."""
        args, res, ev = self._val_buffers(X.shape[0])
        args[0][...] = X
        args[1][...] = Z
        args[2][...] = y
        ev()
        return res[0].copy()

    def energies(self, C: np.ndarray) -> np.ndarray:
        """Discrete energies of the paths ``C`` ``(B, D + 1, n)`` (one end point)."""
        B = C.shape[0]
        return self.path_energies(C[:, 0], C[:, 1:-1].reshape(B, -1), C[0, -1])

    def bounds(self, X: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bounds ``(B, N)`` of the interior nodes: the box widened to the endpoints."""
        if self.box is None:
            inf = np.full((X.shape[0], self.N), np.inf)
            return -inf, inf
        return (np.minimum(np.minimum(X, y) @ self._T, self._blo),
                np.maximum(np.maximum(X, y) @ self._T, self._bhi))

    def starts(self, X: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Starting interior nodes ``(B, n + 1, N)``: the line and the L-shaped paths."""
        return (X @ self._Ax + y @ self._Ay).reshape(X.shape[0], self.n + 1, self.N)

    def _starts_loop(self, X: np.ndarray, y: np.ndarray) -> np.ndarray:
        s = self._s_flat
        Xr = np.tile(X, self.degree - 1)  # (B, N): x repeated per node
        yr = np.tile(y, self.degree - 1)
        out = np.empty((self.n + 1, X.shape[0], self.N))
        out[0] = Xr + s * (yr - Xr)
        for a in range(self.n):
            corner = Xr.copy()
            corner[:, a::self.n] = yr[a::self.n]
            out[a + 1] = np.where(self._Lmask, Xr + 2 * s * (corner - Xr),
                                  corner + (2 * s - 1) * (yr - corner))
        return np.swapaxes(out, 0, 1)

    def shifted(self, paths: np.ndarray, X: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Interior nodes ``(B, N)`` of ``paths`` ``(B, D + 1, n)`` shifted to ``X``, ``y``."""
        B = X.shape[0]
        return (paths[:, 1:-1].reshape(B, -1) + (X - paths[:, 0]) @ self._Ax[:, :self.N]
                + (y - paths[:, -1]) @ self._Ay[:, :self.N])

    # ---------------------------------------------------------------------------------------
    def solve(self, X: Any, y: Any, warm: np.ndarray | None = None,
              warm_fixed: np.ndarray | None = None, starts: int = 1) -> DistanceBatch:
        """``D``, ``grad D`` and ``hess D`` at the start points ``X`` ``(B, n)`` for the end
        point ``y``.

        ``warm``: geodesics ``(B, D + 1, n)`` of nearby problems, with ``warm_fixed`` their
        fixed nodes (``DistanceBatch.fixed``), shifted to the new endpoints: one starting path.
        ``starts``: Newton from the ``starts`` least-energy starting paths of each point.
        """
        X = np.atleast_2d(np.asarray(X, float))
        y = np.asarray(y, float).reshape(self.n)
        B, N = X.shape[0], self.N
        if warm is not None and starts == 1 and self.box is not None:
            # continuation: shift and bounds in the compiled call
            fixed0 = self._zeros(B) if warm_fixed is None else warm_fixed
            r = self._newton(X, y, warm[:, 1:-1].reshape(B, N), None, None, fixed0,
                             shift_from=(warm[:, 0], warm[:, -1]))
            if not self.check_starts:
                return r
            # a line or L-shaped path whose *initial* energy is already below the continued
            # path's converged one descends to a shorter path: solve from it there
            lo, hi = self.bounds(X, y)
            cands = np.minimum(np.maximum(self.starts(X, y), lo[:, None]), hi[:, None])
            S = cands.shape[1]
            E0 = self.path_energies(np.repeat(X, S, axis=0), cands.reshape(B * S, N),
                                    y).reshape(B, S)
            better = (E0.min(axis=1) < r.value * (1 - 1e-9)) | ~r.converged
            if not better.any():
                return r
            idx = np.flatnonzero(better)
            Z = cands[idx, np.argmin(E0[idx], axis=1)]
            alt = self._newton(X[idx], y, Z, lo[idx], hi[idx], self._zeros(idx.size))
            take = alt.converged & ((alt.value < r.value[idx]) | ~r.converged[idx])
            for field in ("value", "grad", "hess", "paths", "converged", "fixed"):
                getattr(r, field)[idx[take]] = getattr(alt, field)[take]
            return r
        lo, hi = self.bounds(X, y)
        if warm is not None:
            zw = self.shifted(np.asarray(warm, float), X, y)
            if warm_fixed is not None:  # a fixed node stays on its bound
                fw = np.asarray(warm_fixed) > 0.5
                zw = np.where(fw, np.where(np.abs(zw - lo) < np.abs(zw - hi), lo, hi), zw)
            if starts == 1 and not self.check_starts:
                zw = np.minimum(np.maximum(zw, lo), hi)
                fixed0 = np.zeros((B, N)) if warm_fixed is None else np.asarray(warm_fixed, float)
                return self._newton(X, y, zw, lo, hi, fixed0)
            cands = np.concatenate([zw[:, None], self.starts(X, y)], axis=1)
        else:
            cands = self.starts(X, y)
        S = cands.shape[1]
        cands = np.minimum(np.maximum(cands, lo[:, None]), hi[:, None])
        k = max(1, min(int(starts), S))
        E0 = self.path_energies(np.repeat(X, S, axis=0), cands.reshape(B * S, N),
                                y).reshape(B, S)
        order = np.argsort(E0, axis=1)[:, :k]  # (B, k)
        Z = np.take_along_axis(cands, order[:, :, None], axis=1).reshape(B * k, N)
        if warm is not None and warm_fixed is not None:
            from_warm = (order == 0).reshape(B * k)
            fixed0 = np.where(from_warm[:, None], np.repeat(warm_fixed, k, axis=0), 0.0)
        else:
            fixed0 = np.zeros((B * k, N))
        if k == 1:
            return self._newton(X, y, Z, lo, hi, fixed0)
        res = self._newton(np.repeat(X, k, axis=0), y, Z, np.repeat(lo, k, axis=0),
                           np.repeat(hi, k, axis=0), fixed0)
        E = np.where(res.converged, res.value, np.inf).reshape(B, k)
        E = np.where(np.isfinite(E).any(axis=1, keepdims=True), E, res.value.reshape(B, k))
        best = np.arange(B) * k + np.argmin(E, axis=1)
        return DistanceBatch(res.value[best], res.grad[best], res.hess[best], res.paths[best],
                             res.converged[best], res.iterations, res.fixed[best])

    def _newton(self, X, y, z, lo, hi, fixed, shift_from=None) -> DistanceBatch:
        """The fast compiled Newton call for the whole batch (``shift_from``: the endpoints of
        the warm paths ``z``, shifted, snapped and clipped inside the call), the careful method
        (:meth:`_projected`) for the members it does not settle."""
        B, n, D = X.shape[0], self.n, self.degree
        args, res, ev = self._run_buffers(B)
        args[0][...] = X
        args[1][...] = z
        args[2][...] = y
        args[3][...] = fixed
        if shift_from is None:
            args[4][...] = X
            args[5][...] = y
        else:
            args[4][...] = shift_from[0]
            args[5][...] = shift_from[1]
        ev()
        zk, E, g, piv, rise, gx, hx, good = res
        C = np.empty((B, D + 1, n))
        C[:, 0], C[:, -1] = X, y
        C[:, 1:-1] = zk.reshape(B, D - 1, n)
        value, grad, hess = np.maximum(E, 0.0), gx.copy(), hx.copy()
        ok = good > 0.5
        calls = 1
        while not ok.all() and calls < self.unroll and (piv > 0).all() and np.isfinite(E).all():
            # not settled but on its way (no negative pivot): one more Newton step
            args[1][...] = zk
            args[4][...] = X
            args[5][...] = y
            ev()
            calls += 1
            zk, E, g, piv, rise, gx, hx, good = res
            C[:, 1:-1] = zk.reshape(B, D - 1, n)
            value, grad, hess = np.maximum(E, 0.0), gx.copy(), hx.copy()
            ok = good > 0.5
        if ok.all():
            return DistanceBatch(value, grad, hess, C, ok, calls, fixed.copy())
        if lo is None:
            lo, hi = self.bounds(X, y)
            z = self.shifted(np.concatenate([X[:, None], z.reshape(B, D - 1, n), y[None].repeat(
                B, 0)[:, None]], axis=1) if shift_from is None else np.concatenate(
                [shift_from[0][:, None], z.reshape(B, D - 1, n), shift_from[1][:, None]],
                axis=1), X, y)
            z = np.minimum(np.maximum(z, lo), hi)
        fixed_out = np.asarray(fixed, float).copy()
        conv = ok.copy()
        redo = ~ok
        r = self._projected(X[redo], y, np.asarray(z)[redo], lo[redo], hi[redo])
        value[redo], grad[redo], hess[redo] = r.value, r.grad, r.hess
        C[redo] = r.paths
        conv[redo] = r.converged
        fixed_out[redo] = r.fixed
        return DistanceBatch(value, grad, hess, C, conv, calls + r.iterations, fixed_out)

    def _buffers(self, B: int) -> tuple:
        """Mapped pointwise evaluators for ``B`` paths (the careful method)."""
        if B not in self._maps:
            n, K1 = self.n, self.K1
            cq, vq = np.zeros((B * K1, n)), np.zeros((B * K1, n))
            res = [np.zeros(B * K1), np.zeros((B * K1, 2 * n)), np.zeros((B * K1, 2 * n, 2 * n))]
            self._maps[B] = (cq, vq, _Evaluator(self._point.map(B * K1), [cq, vq], res))
        return self._maps[B]

    def _derivatives(self, C: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Energies, gradients ``(B, D n)`` and Hessians ``(B, D n, D n)`` in the start point and
        the interior nodes (``vec(C[:, :-1])``), by the chain rule over the quadrature nodes."""
        B = C.shape[0]
        cq, vq, full = self._buffers(B)
        K1, n2, Dn = self.K1, 2 * self.n, self._Dn
        np.matmul(self._P, C, out=cq.reshape(B, K1, self.n))
        np.matmul(self._PD, C, out=vq.reshape(B, K1, self.n))
        f, gf, Hf = full()
        E = f.reshape(B, K1) @ self.quad_weights
        G = gf.reshape(B, K1 * n2) @ self._WLt.T
        HL = np.matmul(Hf.reshape(B, K1, n2, n2), self._L).reshape(B, K1 * n2, Dn)
        return E, G, np.matmul(self._WLt, HL)

    def _projected(self, X, y, z, lo, hi) -> DistanceBatch:
        """Projected Newton (bounds, eigenvalue-modified steps, Armijo) for every member."""
        B, n, D = X.shape[0], self.n, self.degree
        N = (D - 1) * n
        C = np.empty((B, D + 1, n))
        C[:, 0], C[:, -1] = X, y
        C[:, 1:-1] = z.reshape(B, D - 1, n)
        eps = 1e-12 * np.maximum(hi - lo, 1.0)
        eps = np.where(np.isfinite(eps), eps, 0.0)
        it = 0
        stuck = np.zeros(B, bool)  # no decrease along the last step: stop moving
        while True:
            E, G, H = self._derivatives(C)
            z = C[:, 1:-1].reshape(B, N).copy()  # not a view: C changes in the line search
            g = G[:, n:]
            bound = ((z <= lo + eps) & (g > 0)) | ((z >= hi - eps) & (g < 0))
            gfree = np.where(bound, 0.0, g)
            pgn = np.abs(gfree).max(axis=1)
            scale = np.maximum(1.0, np.sqrt(np.maximum(E, 0.0)))
            # a stuck member counts as converged when its gradient is at the rounding level
            done = (pgn <= self.tol * scale) | (stuck & (pgn <= 1e-6 * scale))
            active = ~done & ~stuck & np.isfinite(E)
            if not active.any() or it >= self.max_iter:
                break
            it += 1
            Hz = H[:, n:, n:].copy()
            fb = bound.astype(float)
            Hz *= (1.0 - fb)[:, :, None] * (1.0 - fb)[:, None, :]
            Hz[:, np.arange(N), np.arange(N)] += fb
            step = _batched_newton_step(Hz, gfree)
            step[~active] = 0.0
            t = np.ones(B)
            pending = active.copy()
            z_new = z.copy()
            for _ in range(40):
                zt = np.minimum(np.maximum(z + t[:, None] * step, lo), hi)
                C[:, 1:-1] = zt.reshape(B, D - 1, n)
                Et = self.energies(C)
                ok = pending & np.isfinite(Et) & (
                    Et <= E + 1e-4 * np.einsum("bi,bi->b", g, zt - z) + 1e-14 * np.abs(E))
                z_new[ok] = zt[ok]
                pending &= ~ok
                if not pending.any():
                    break
                t = np.where(pending, 0.5 * t, t)
            stuck |= pending
            C[:, 1:-1] = z_new.reshape(B, D - 1, n)
        # implicit function: grad D = E_x, hess D = E_xx - E_xF E_FF^{-1} E_Fx
        fb = bound.astype(float)
        keep = 1.0 - fb
        Hzz = H[:, n:, n:] * keep[:, :, None] * keep[:, None, :]
        Hzz[:, np.arange(N), np.arange(N)] += fb
        Hzx = H[:, n:, :n] * keep[:, :, None]
        finite = np.isfinite(Hzz).all(axis=(1, 2)) & np.isfinite(E)
        Hzz = np.where(finite[:, None, None], Hzz, np.eye(N))
        try:
            L = np.linalg.cholesky(Hzz)
            pd = finite.copy()
        except np.linalg.LinAlgError:
            lam = np.linalg.eigvalsh(Hzz)
            pd = finite & (lam[:, 0] > 1e-12 * np.maximum(np.abs(lam[:, -1]), 1e-300))
            Hzz = np.where(pd[:, None, None], Hzz, np.eye(N))
            L = np.linalg.cholesky(Hzz)
        Y = _chol_solve(L, Hzx)  # (B, N, n)
        hess = H[:, :n, :n] - np.matmul(np.swapaxes(Hzx, 1, 2), Y)
        hess = 0.5 * (hess + np.swapaxes(hess, 1, 2))
        return DistanceBatch(np.maximum(E, 0.0), G[:, :n].copy(), hess, C.copy(), done & pd, it,
                             fb)


def _chol_solve(L: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Solve ``(L L^T) Y = R`` for a batch of Cholesky factors ``L`` ``(B, N, N)``."""
    return np.linalg.solve(np.swapaxes(L, 1, 2), np.linalg.solve(L, R))


def _batched_newton_step(H: np.ndarray, g: np.ndarray) -> np.ndarray:
    """``-H^{-1} g`` per batch member; eigenvalue-modified (absolute values) where ``H`` is not
    positive definite, so the step is a descent direction."""
    try:
        L = np.linalg.cholesky(H)
        return -_chol_solve(L, g[:, :, None])[:, :, 0]
    except np.linalg.LinAlgError:
        ok = np.isfinite(H).all(axis=(1, 2)) & np.isfinite(g).all(axis=1)
        H = np.where(ok[:, None, None], H, np.eye(H.shape[1]))
        lam, V = np.linalg.eigh(H)
        lam = np.abs(lam)
        lam = np.maximum(lam, 1e-12 * np.maximum(lam.max(axis=1, keepdims=True), 1e-300))
        step = -np.einsum("bij,bj->bi", V, np.einsum("bji,bj->bi", V, np.where(
            ok[:, None], g, 0.0)) / lam)
        return np.where(ok[:, None], step, 0.0)


def _ldl(A: Any) -> tuple[list, list]:
    """Symbolic ``A = L diag(d) L^T`` without pivoting (pivots ``d > 0`` iff ``A`` is SPD)."""
    N = A.shape[0]
    L = [[None] * N for _ in range(N)]
    d: list = [None] * N
    for j in range(N):
        s = A[j, j]
        for k in range(j):
            s = s - L[j][k] * L[j][k] * d[k]
        d[j] = s
        for i in range(j + 1, N):
            t = A[i, j]
            for k in range(j):
                t = t - L[i][k] * L[j][k] * d[k]
            L[i][j] = t / d[j]
    return L, d


def _ldl_solve(L: list, d: list, b: list) -> Any:
    N = len(d)
    yv: list = [None] * N
    for i in range(N):
        s = b[i]
        for k in range(i):
            s = s - L[i][k] * yv[k]
        yv[i] = s
    xv: list = [None] * N
    for i in reversed(range(N)):
        s = yv[i] / d[i]
        for k in range(i + 1, N):
            s = s - L[k][i] * xv[k]
        xv[i] = s
    return ca.vertcat(*xv)


def _newton_functions(M: MetricFn, n: int, D: int, compile_fn: Any,
                      box: np.ndarray | None, tol: float) -> tuple:
    """Compiled CasADi functions of one path ``(x, z, y)``, nodes ``fixed`` (1) or free (0).

    ``run``: ``(x, z, y, fixed, x_prev, y_prev)`` shifts the path ``z`` from the endpoints
    ``(x_prev, y_prev)`` to ``(x, y)``, puts the fixed nodes on their bound and clips to the box
    (widened to the endpoints), takes one full Newton step on the free nodes ``F``
    (``-E_FF^{-1} grad_F E`` by a symbolic LDL factorisation) and returns ``(z_1, E, grad_z E,
    least LDL pivot of E_FF, energy rise, E_x, E_xx - E_xF E_FF^{-1} E_Fx, good)`` at the new
    path ``z_1``, with ``good`` the acceptance test of :class:`SquaredDistance` (1 or 0):
    projected gradient within ``tol``, positive pivots at both paths, no energy rise, inside
    the box, fixed nodes' gradients pointing outwards and no free node that should be fixed.
    ``value``: ``(x, z, y) -> E``. One SX expression each (the step inlined), compiled by
    ``compile_fn`` if given.
    """
    N = (D - 1) * n
    x, z, y = ca.SX.sym("x", n), ca.SX.sym("z", N), ca.SX.sym("y", n)
    fixed = ca.SX.sym("fixed", N)
    keep = 1 - fixed
    E = energy(M, assemble_path(x, ca.reshape(z, n, D - 1).T, y))
    H, g = ca.hessian(E, ca.vertcat(x, z))
    Hzz = H[n:, n:] * ca.mtimes(keep, keep.T) + ca.diag(fixed)
    Hzx = H[n:, :n] * ca.repmat(keep, 1, n)
    gz = g[n:] * keep
    L, d = _ldl(Hzz)
    step = -_ldl_solve(L, d, [gz[i] for i in range(N)])
    Y = ca.horzcat(*[_ldl_solve(L, d, [Hzx[i, a] for i in range(N)]) for a in range(n)])
    hD = H[:n, :n] - ca.mtimes(Hzx.T, Y)
    piv = d[0]
    for k in range(1, N):
        piv = ca.fmin(piv, d[k])
    it = ca.Function("it", [x, z, y, fixed], [E, g[n:], step, piv, g[:n], 0.5 * (hD + hD.T)])
    fe = ca.Function("ccmpc_geodesic_energy", [x, z, y], [E])
    xm, zm, ym, fm = ca.SX.sym("x", n), ca.SX.sym("z", N), ca.SX.sym("y", n), ca.SX.sym("f", N)
    xp, yp = ca.SX.sym("x_prev", n), ca.SX.sym("y_prev", n)
    s_int = np.repeat(cgl_nodes(D)[1:-1], n)
    rep = np.tile(np.eye(n), (D - 1, 1))  # (N, n): x -> x repeated per node
    zi = zm + ca.mtimes(ca.DM(rep * (1 - s_int)[:, None]), xm - xp) + ca.mtimes(
        ca.DM(rep * s_int[:, None]), ym - yp)
    if box is not None:
        lo = ca.fmin(ca.mtimes(ca.DM(rep), ca.fmin(xm, ym)), ca.DM(np.tile(box[:, 0], D - 1)))
        hi = ca.fmax(ca.mtimes(ca.DM(rep), ca.fmax(xm, ym)), ca.DM(np.tile(box[:, 1], D - 1)))
        near_lo = ca.fabs(zi - lo) < ca.fabs(zi - hi)
        zi = fm * (near_lo * lo + (1 - near_lo) * hi) + (1 - fm) * zi
        zi = ca.fmin(ca.fmax(zi, lo), hi)
    first = it(xm, zi, ym, fm)
    zi = zi + first[2]
    out = it(xm, zi, ym, fm)
    least = ca.fmin(first[3], out[3])
    rise = out[0] - first[0]
    Ek, gk = out[0], out[1]
    free = 1 - fm
    pg = ca.mmax(ca.fabs(gk * free))
    good = (pg <= tol * ca.fmax(1, ca.sqrt(ca.fmax(Ek, 0)))) * (least > 0) * (
        rise <= 1e-12 * ca.fabs(Ek) + 1e-300)
    if box is not None:
        eps_lo, eps_hi = 1e-12 * ca.fabs(lo), 1e-12 * ca.fabs(hi)
        at_lo, at_hi = zi <= lo + eps_lo, zi >= hi - eps_hi
        inside = ca.mmin((zi >= lo - eps_lo) * (zi <= hi + eps_hi))
        out_ok = ca.mmin(free + fm * (at_lo * (gk >= 0) + at_hi * (gk <= 0) > 0))
        free_ok = ca.mmin(fm + free * (1 - (at_lo * (gk > 0) + at_hi * (gk < 0) > 0)))
        good = good * inside * out_ok * free_ok
    run = ca.Function("ccmpc_geodesic_run", [xm, zm, ym, fm, xp, yp],
                      [zi, Ek, gk, least, rise, out[4], out[5], good])
    if compile_fn is not None:
        run, fe = compile_fn(run), compile_fn(fe)
    return run, fe
