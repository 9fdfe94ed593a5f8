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
