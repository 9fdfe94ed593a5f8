"""Geodesic solvers: free, box-bounded (the certified region) and multi-start, equation (geodesic).

Each minimises the discrete energy of :mod:`ccmpc.geodesic.discretisation` over the interior
nodes by damped (projected) Newton; at a minimiser ``E = d^2``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
from scipy.linalg.lapack import dpotrf, dpotrs

from ccmpc.codegen import Evaluator, map_shared
from ccmpc.geodesic.discretisation import (
    DEFAULT_DEGREE,
    DEFAULT_TOL,
    MetricFn,
    assemble_path,
    cgl_nodes,
    check_degree,
    energy,
    quadrature_rule,
)
from ccmpc.synthesis.metric import shared_coefficients

__all__ = [
    "BoxGeodesicSolver", "GeodesicResult", "GeodesicSolver", "MultiStartDistance", "check_box",
    "make_geodesic_solver", "multistart_solve",
]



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
    compile : bool
        Compile the pointwise integrand, mapped over the quadrature nodes, to C
        (:func:`ccmpc.codegen.compiled`; the same operations as CasADi's virtual machine).
    coefficients : (shape, numbers), optional
        ``M(x, c)`` takes the metric's numbers ``c`` (``Metric.W_coefficients``), an input of
        the pointwise functions instead of built into them: every metric of one shape shares
        one compiled library.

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
        compile: bool = False,
        coefficients: tuple[Any, np.ndarray] | None = None,
    ) -> None:
        if not _is_posint(n):
            raise ValueError(f"n must be a positive integer, got {n!r}")
        D = check_degree(degree, minimum=2)
        if not (isinstance(tol, (int, float)) and np.isfinite(tol) and tol > 0):
            raise ValueError(f"tol must be a positive finite number, got {tol!r}")
        if not _is_posint(max_iter):
            raise ValueError(f"max_iter must be a positive integer, got {max_iter!r}")
        self.n = n = int(n)
        self.degree = D
        self.tol = float(tol)
        self.max_iter = int(max_iter)
        self.s = cgl_nodes(D)
        self.quad_s, self.quad_weights, self.quad_interp, self.quad_diff = quadrature_rule(
            D, quadrature_degree
        )
        self.quadrature_degree = self.quad_s.size - 1
        self._point_evaluators(M, compile, coefficients)
        if coefficients is not None:  # the energy below with the numbers built in
            numbers = ca.DM(np.asarray(coefficients[1], float))
            M = (lambda x, f=M: f(x, numbers))  # noqa: E731
        self.M = M
        self._chain_rule()
        z = ca.SX.sym("z", (D - 1) * n)
        x = ca.SX.sym("x", n)
        y = ca.SX.sym("y", n)
        # Column j of reshape(z, n, D - 1) is interior node j + 1; rows of C are nodes.
        E = energy(M, assemble_path(x, ca.reshape(z, n, D - 1).T, y), self.quadrature_degree)
        self.energy_function = ca.Function(
            "geodesic_energy", [z, x, y], [E], ["z", "x", "y"], ["E"]
        )
        self._s_int = self.s[1:-1, None]
        self._prev: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def _point_evaluators(self, M: MetricFn, compile: bool = False,
                          coefficients: tuple[Any, np.ndarray] | None = None) -> None:
        """The pointwise integrand ``f(c, v) = v^T M(c) v`` with its gradient and Hessian in
        ``w = (v, c)``, mapped over the quadrature nodes (evaluators; compiled to C when
        ``compile``, with the metric's numbers an input when ``coefficients`` are given)."""
        n, K = self.n, self.quadrature_degree
        c = ca.SX.sym("c", n)
        v = ca.SX.sym("v", n)
        extra = [] if coefficients is None else [ca.SX.sym("metric",
                                                           np.asarray(coefficients[1]).size)]
        try:
            Mc = ca.SX(M(c, *extra))
        except Exception as exc:  # re-raised with context
            raise ValueError(f"metric M failed on a CasADi SX column of size {n}: {exc}") from exc
        if Mc.shape != (n, n):
            raise ValueError(f"metric M must return an {n} x {n} matrix, got shape {Mc.shape}")
        f = ca.bilin(Mc, v, v)
        Hf, gf = ca.hessian(f, ca.vertcat(v, c))
        point = ca.Function("geodesic_point", [c, v, *extra], [f, ca.densify(gf),
                                                                ca.densify(Hf)])
        point_e = ca.Function("geodesic_point_energy", [c, v, *extra], [f])
        # Inputs (n, K+1) column-major are the (K+1, n) row-major arrays c_q, v_q; outputs
        # likewise f (K+1,), grad f (K+1, 2n), hess f (K+1, 2n, 2n) (transposed: symmetric).
        self._PQ = np.vstack([self.quad_interp, self.quad_diff])
        self._cv = np.zeros((2 * (K + 1), n))  # [c_q; v_q], filled by one matmul
        args = [self._cv[: K + 1], self._cv[K + 1 :]]
        if extra:
            args.append(np.array(coefficients[1], float))
        res = [np.zeros(K + 1), np.zeros((K + 1, 2 * n)), np.zeros((K + 1, 2 * n, 2 * n))]

        def mapped(fun: Any) -> Any:
            # over the K + 1 nodes, the metric's numbers (if an input) the same for all
            out = map_shared(fun, K + 1, 2, f"ccmpc_{fun.name()}_{K + 1}")
            if compile:
                from ccmpc.codegen import compiled

                out = compiled(out)
            return out

        self._eval_full = Evaluator(mapped(point), args, res)
        self._eval_e = Evaluator(mapped(point_e), args, [np.zeros(K + 1)])

    def _chain_rule(self) -> None:
        """``(v_j, c_j) = L_j z + (endpoint terms)``, affine in ``z`` (rows ``a`` of ``L_j``:
        ``v``, rows ``n + a``: ``c``), so ``E = sum_j w_j f_j``, ``grad E = sum_j w_j L_j^T
        grad f_j`` and ``hess E = sum_j w_j L_j^T hess f_j L_j``."""
        n, D, K = self.n, self.degree, self.quadrature_degree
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
        z, E, it, converged, gnorm = self._newton(z)
        path = np.empty((D + 1, n))
        path[0] = x
        path[-1] = y
        path[1:-1] = z.reshape(D - 1, n)
        self._prev = (x, y, path[1:-1].copy()) if converged else None
        dist = math.sqrt(E) if E > 0 else 0.0
        return GeodesicResult(dist, float(E), self.s.copy(), path, it, converged, gnorm)

    def _newton(self, z: np.ndarray) -> tuple[np.ndarray, float, int, bool, float]:
        """Newton's method with Armijo backtracking on the energy from the interior nodes
        ``z``, until ``|g|_inf <= tol max(1, sqrt(E))``. Returns ``(z, E, iterations,
        converged, |g|_inf)``."""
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
        return z, E, it, converged, gnorm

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
def check_box(box: Any, n: int) -> np.ndarray:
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
                 max_iter: int = 60, compile: bool = False,
                 coefficients: tuple[Any, np.ndarray] | None = None) -> None:
        super().__init__(M, n, degree=degree, tol=tol, max_iter=max_iter, compile=compile,
                         coefficients=coefficients)
        self.box = check_box(box, self.n)
        self._rep = np.tile(np.arange(self.n), self.degree - 1)  # a state per interior entry
        self.lo = self.box[self._rep, 0]
        self.hi = self.box[self._rep, 1]

    def corner_start(self, x: np.ndarray, y: np.ndarray, axis: int) -> np.ndarray:
        """Interior nodes of the L-shaped path ``x -> corner -> y`` moving ``axis`` first."""
        corner = np.array(x, dtype=float)
        corner[axis] = y[axis]
        s = self._s_int
        return np.where(s <= 0.5, x + 2 * s * (corner - x), corner + (2 * s - 1) * (y - corner))

    def _set_box(self, x: np.ndarray, y: np.ndarray) -> None:
        # the region, widened to the endpoints if they lie outside it
        self._C[0], self._C[-1] = x, y
        self.lo = np.minimum(self.box[:, 0], np.minimum(x, y))[self._rep]
        self.hi = np.maximum(self.box[:, 1], np.maximum(x, y))[self._rep]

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
        z = self._box_start(x, y, warm_start, init)
        z, E, it, converged, pgn = self._projected_newton(z)
        path = np.empty((D + 1, n))
        path[0], path[-1] = x, y
        path[1:-1] = z.reshape(D - 1, n)
        self._prev = (x.copy(), y.copy(), path[1:-1].copy()) if converged else None
        return GeodesicResult(math.sqrt(max(E, 0.0)), E, self.s.copy(), path, it, converged,
                              pgn)

    def _box_start(self, x: np.ndarray, y: np.ndarray, warm_start: bool,
                   init: np.ndarray | None) -> np.ndarray:
        """The starting interior nodes, projected onto the box: ``init``, else the straight
        line or (``warm_start``) the last converged path shifted, whichever has less energy."""
        if init is not None:
            warm_start = False
            line = np.asarray(init, dtype=float).ravel()
        else:
            line = self.line_interior(x, y).ravel()
        lo, hi = self.lo, self.hi
        mini, maxi = np.minimum, np.maximum
        z = mini(maxi(line, lo), hi)
        if warm_start and self._prev is not None:  # (the loop evaluates the start itself)
            zw = mini(maxi(self.warm_interior(x, y).ravel(), lo), hi)
            if self._energy(zw) < self._energy(z):
                z = zw
        return z

    def _projected_newton(self, z: np.ndarray) -> tuple[np.ndarray, float, int, bool, float]:
        """The projected Newton method from ``z``: variables at a bound with the gradient
        pushing outwards fixed, a Newton step on the others, a projected Armijo search
        (:meth:`_projected_search`). Returns ``(z, E, iterations, converged, |g_free|_inf)``."""
        lo, hi = self.lo, self.hi
        converged, it, pgn = False, 0, np.inf
        eps = 1e-12 * (hi - lo)
        lo_e, hi_e = lo + eps, hi - eps
        tol, max_iter = self.tol, self.max_iter
        evaluate, newton_step, search = self._evaluate, self._newton_step, self._projected_search
        while True:
            E, g, H = evaluate(z)
            scale = max(1.0, math.sqrt(max(E, 0.0)))
            at_lo, at_hi = z <= lo_e, z >= hi_e
            # a variable is bound when it sits at a bound with the gradient pushing outwards
            # (tested only where some variable sits at a bound: most paths are inside)
            bound = ((at_lo & (g > 0)) | (at_hi & (g < 0))) if (at_lo | at_hi).any() else None
            all_free = bound is None or not bound.any()
            if all_free:
                pgn = float(np.abs(g).max())
            else:
                fi = np.flatnonzero(~bound)
                pgn = float(np.abs(g[fi]).max()) if fi.size else 0.0
            if pgn <= tol * scale:
                converged = True
                break
            if it >= max_iter or not math.isfinite(E):
                break
            it += 1
            Hf = H if all_free else H.take(fi, 0).take(fi, 1)
            gf = g if all_free else g[fi]
            step_f = newton_step(Hf, gf)
            if -float(gf @ step_f) <= 1e-14 * max(abs(E), 1e-300) and pgn <= 1e-6 * scale:
                # the Newton decrement is at rounding level: the energy is minimal to working
                # precision (a stiff metric's gradient can stall just above ``tol``)
                converged = True
                break
            if all_free:
                step = step_f
            else:
                step = np.zeros_like(z)
                step[fi] = step_f
            z_t = search(z, step, E, g)
            if z_t is None:
                converged = pgn <= 1e-6 * scale
                break
            z = z_t
        return z, E, it, converged, pgn

    def _projected_search(self, z: np.ndarray, step: np.ndarray, E: float,
                          g: np.ndarray) -> np.ndarray | None:
        """Projected Armijo backtracking along ``step`` from ``z`` (at most 40 halvings): the
        accepted point, or None."""
        lo, hi = self.lo, self.hi
        minimum, maximum, energy = np.minimum, np.maximum, self._energy
        slack = 1e-14 * abs(E)
        t = 1.0
        for _ in range(40):
            z_t = minimum(maximum(z + t * step, lo), hi)
            E_t = energy(z_t)
            if math.isfinite(E_t) and E_t <= E + 1e-4 * float(g @ (z_t - z)) + slack:
                return z_t
            t *= 0.5
        return None


def make_geodesic_solver(metric: Any, n: int, degree: int, box: Any | None,
                         compile: bool = False) -> GeodesicSolver:
    """:class:`BoxGeodesicSolver` of ``metric.M_casadi`` on ``box``, or the free
    :class:`GeodesicSolver` if ``box`` is None; ``compile``: see :class:`GeodesicSolver`, with
    the metric's numbers an input where it offers them
    (:func:`ccmpc.synthesis.metric.shared_coefficients`)."""
    coefficients = shared_coefficients(metric)
    if box is None:
        return GeodesicSolver(metric.M_casadi, n, degree=degree, compile=compile,
                              coefficients=coefficients)
    return BoxGeodesicSolver(metric.M_casadi, n, degree, box, compile=compile,
                             coefficients=coefficients)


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
    the straight line, one solver each, whose roles swap when the line wins. ``compile``: the
    solvers' (:func:`make_geodesic_solver`).

    Attributes
    ----------
    n_solves : int
        Newton runs so far (one per starting path).
    """

    def __init__(self, metric: Any, n: int, degree: int, box: Any | None,
                 compile: bool = False):
        self.box = box
        self._follow = make_geodesic_solver(metric, n, degree, box, compile)
        self._spare = make_geodesic_solver(metric, n, degree, box, compile) if box is None else None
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
