"""The squared distance ``D(x) = d(x, y)^2`` as an implicit function of the start point, batched.

Gradient by the first variation, Hessian by the implicit-function theorem on the path's
optimality conditions; what the MPC's contraction constraints (shrinking_Rdist) evaluate.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from ccmpc.codegen import Evaluator, map_shared
from ccmpc.geodesic.discretisation import (
    DEFAULT_TOL,
    MetricFn,
    assemble_path,
    cgl_nodes,
    check_degree,
    energy,
    quadrature_rule,
)
from ccmpc.geodesic.solvers import check_box

__all__ = [
    "DistanceBatch", "SquaredDistance",
]

POLISH = 1e-3
"""A member the fast call settled with a projected gradient above ``POLISH tol`` (scaled as
the stopping test) takes the batch's further Newton steps when others need them: the implicit
MPC's Newton iteration converges on derivatives of ``D`` that agree to that level (with
``k_hat = 101`` near the target, members left at ``tol`` stalled it at a residual of 1e-4)."""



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
        The metric, ``M(x) -> n x n`` CasADi matrix (``M(x, c)`` with ``coefficients``).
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
    coefficients : (shape, numbers), optional
        The metric's numbers ``c`` as an input of the compiled functions instead of built into
        them (``Metric.W_coefficients``): every metric of one ``shape`` shares one compiled
        library, and one set of CasADi functions per process.
    """

    def __init__(self, M: MetricFn, n: int, degree: int, box: Any | None,
                 tol: float = DEFAULT_TOL, max_iter: int = 50, compile: bool = True,
                 unroll: int = 3, coefficients: tuple[Any, np.ndarray] | None = None) -> None:
        self.n = n = int(n)
        self.degree = D = check_degree(degree, minimum=2)
        self.N = (D - 1) * n
        self.tol, self.max_iter = float(tol), int(max_iter)
        self.box = None if box is None else check_box(box, n)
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
        # (shape, numbers): the metric's numbers are an input of the functions, which every
        # metric of that shape shares (one compile; the same operations as numbers built in)
        self._coef = None if coefficients is None else np.array(coefficients[1], float)
        self._run, self._value, self._point = _distance_functions(
            M, n, D, self.box is not None, compile,
            None if coefficients is None else (coefficients[0], self._coef.size))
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
        # the run's settings, an input of its (shared) compiled code: the box per node, tol
        self._settings = np.concatenate([self._blo, self._bhi, [self.tol]]
                                        if self.box is not None else [[self.tol]])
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
            self._run_maps[key] = (args, res, self._mapped(self._run, B, args, res,
                                                           [self._settings]))
        return self._run_maps[key]

    def _mapped(self, f: Any, B: int, args: list, res: list,
                shared: list[np.ndarray] | None = None) -> Evaluator:
        """``f`` mapped over ``B`` members; the metric's numbers (if an input) and ``shared``,
        its last inputs, the same for all."""
        common = ([] if self._coef is None else [self._coef]) + list(shared or [])
        return Evaluator(map_shared(f, B, len(args), f"{f.name()}_{B}"), [*args, *common], res)

    def _val_buffers(self, B: int) -> tuple:
        if B not in self._val_maps:
            n, N = self.n, self.N
            args = [np.zeros((B, n)), np.zeros((B, N)), np.zeros((B, n))]
            res = [np.zeros(B)]
            self._val_maps[B] = (args, res, self._mapped(self._value, B, args, res))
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
            return self._continued(X, y, warm, warm_fixed)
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
        return self._least_of_starts(X, y, cands, (lo, hi), starts,
                                     warm_fixed if warm is not None else None)

    def _continued(self, X: np.ndarray, y: np.ndarray, warm: np.ndarray,
                   warm_fixed: np.ndarray | None) -> DistanceBatch:
        """Continuation from the warm paths (shift and bounds in the compiled call); with
        ``check_starts``, a line or L-shaped path whose initial energy is already below the
        continued path's converged one is solved from too, and the shorter kept."""
        B, N = X.shape[0], self.N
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

    def _least_of_starts(self, X: np.ndarray, y: np.ndarray, cands: np.ndarray,
                         bounds: tuple[np.ndarray, np.ndarray], starts: int,
                         warm_fixed: np.ndarray | None) -> DistanceBatch:
        """Newton from the ``starts`` starting paths ``cands`` ``(B, S, N)`` of least initial
        energy (the warm one first in ``cands``, with its fixed nodes ``warm_fixed``), the
        least converged energy kept per point."""
        lo, hi = bounds
        B, N = X.shape[0], self.N
        S = cands.shape[1]
        cands = np.minimum(np.maximum(cands, lo[:, None]), hi[:, None])
        k = max(1, min(int(starts), S))
        E0 = self.path_energies(np.repeat(X, S, axis=0), cands.reshape(B * S, N),
                                y).reshape(B, S)
        order = np.argsort(E0, axis=1)[:, :k]  # (B, k)
        Z = np.take_along_axis(cands, order[:, :, None], axis=1).reshape(B * k, N)
        if warm_fixed is not None:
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
        zk, E, g, piv, rise, gx, hx, good = self._run_call(
            X, z, y, fixed, (X, y) if shift_from is None else shift_from)
        C = np.empty((B, D + 1, n))
        C[:, 0], C[:, -1] = X, y
        C[:, 1:-1] = zk.reshape(B, D - 1, n)
        value, grad, hess = np.maximum(E, 0.0), gx.copy(), hx.copy()
        ok = good > 0.5
        calls = self._settle(X, y, fixed, C, (value, grad, hess, ok), (piv, E, g))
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

    def _run_call(self, X, z, y, fixed, prev: tuple) -> list[np.ndarray]:
        """One fast compiled call for the batch ``X`` (its buffers for that size): paths ``z``
        with their ``fixed`` nodes, moved from the endpoints ``prev = (x_prev, y_prev)`` to
        ``(X, y)``; the run's outputs (views of its buffers, valid until the next call of that
        size)."""
        args, res, ev = self._run_buffers(X.shape[0])
        for buf, value in zip(args, (X, z, y, fixed, *prev), strict=True):
            buf[...] = value
        ev()
        return res

    def _settle(self, X, y, fixed, C, out: tuple, first: tuple) -> int:
        """Further fast calls (at most ``unroll`` in all) while members are not settled by the
        first and on their way (no negative pivot, finite energy): each call for them and the
        members settled only within ``tol`` (a projected gradient above ``POLISH tol``, as
        the stopping test scales it), which it polishes; a member settled to that level keeps
        its accepted path. ``first = (pivots, energies, gradients)`` of the first call.
        Updates the paths ``C`` and ``out = (value, grad, hess, ok)`` in place; returns the
        number of calls."""
        value, grad, hess, ok = out
        n, D = self.n, self.degree
        todo = np.flatnonzero(~ok)
        if todo.size:
            pg = np.abs(first[2] * (1.0 - np.asarray(fixed, float))).max(axis=1)
            scale = np.maximum(1.0, np.sqrt(np.maximum(first[1], 0.0)))
            todo = np.flatnonzero(~ok | (pg > POLISH * self.tol * scale))
        piv, E = first[0][todo], first[1][todo]
        calls = 1
        while todo.size and calls < self.unroll and (piv > 0).all() and np.isfinite(E).all():
            Xt = X[todo]
            zk, E, _, piv, _, gx, hx, good = self._run_call(
                Xt, C[todo, 1:-1].reshape(todo.size, -1), y, fixed[todo], (Xt, y))
            calls += 1
            C[todo, 1:-1] = zk.reshape(todo.size, D - 1, n)
            value[todo], grad[todo], hess[todo] = np.maximum(E, 0.0), gx, hx
            settled = good > 0.5
            ok[todo] = settled
            todo, piv, E = todo[~settled], piv[~settled], E[~settled]
        return calls

    def _buffers(self, B: int) -> tuple:
        """Mapped pointwise evaluators for ``B`` paths (the careful method)."""
        if B not in self._maps:
            n, K1 = self.n, self.K1
            cq, vq = np.zeros((B * K1, n)), np.zeros((B * K1, n))
            res = [np.zeros(B * K1), np.zeros((B * K1, 2 * n)), np.zeros((B * K1, 2 * n, 2 * n))]
            self._maps[B] = (cq, vq, self._mapped(self._point, B * K1, [cq, vq], res))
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
            stuck |= self._batched_search(C, (z, step), (E, g), (lo, hi), active)
        return self._implicit(E, G, H, C, bound, done, it)

    def _batched_search(self, C: np.ndarray, z_step: tuple, E_g: tuple, bounds: tuple,
                        active: np.ndarray) -> np.ndarray:
        """Projected Armijo backtracking of every active member along its step (at most 40
        halvings); writes the accepted nodes into ``C`` and returns the members that found no
        decrease."""
        (z, step), (E, g), (lo, hi) = z_step, E_g, bounds
        B, n, D = C.shape[0], self.n, self.degree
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
        C[:, 1:-1] = z_new.reshape(B, D - 1, n)
        return pending

    def _implicit(self, E: np.ndarray, G: np.ndarray, H: np.ndarray, C: np.ndarray,
                  bound: np.ndarray, done: np.ndarray, it: int) -> DistanceBatch:
        """The implicit function at the solved paths: ``grad D = E_x``,
        ``hess D = E_xx - E_xF E_FF^{-1} E_Fx`` over the free nodes ``F`` (converged only where
        ``E_FF`` is positive definite)."""
        n, N = self.n, self.N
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


_SHARED: dict[tuple, tuple] = {}
"""The functions of every metric shape met in this process (:func:`_distance_functions`)."""


def _distance_functions(M: Any, n: int, D: int, boxed: bool, compile: bool,
                        shape: tuple[Any, int] | None) -> tuple:
    """``(run, value, point)`` of :class:`SquaredDistance` (:func:`_newton_functions`, and the
    pointwise integrand with derivatives for the careful method), compiled if asked. With
    ``shape = (key, k)``, ``M(x, c)`` takes the metric's ``k`` numbers ``c``, each function
    takes them as its last input (before the run's settings), and the functions of one
    ``key`` are built once per process (and compiled once: the same C for every metric of that
    shape, whatever its box and tolerance)."""
    from ccmpc.codegen import compiled

    memo = None if shape is None else (getattr(M, "__func__", M), shape, n, D, boxed)
    if memo in _SHARED:
        funs = _SHARED[memo]
    else:
        if shape is None:
            metric, extra = M, []
        else:
            coef = ca.SX.sym("metric", shape[1])
            metric, extra = (lambda x: M(x, coef)), [coef]
        run, value = _newton_functions(metric, n, D, boxed, extra)
        c, v = ca.SX.sym("c", n), ca.SX.sym("v", n)
        f = ca.bilin(ca.SX(metric(c)), v, v)
        Hf, gf = ca.hessian(f, ca.vertcat(v, c))
        point = ca.Function("ccmpc_energy_point", [c, v, *extra],
                            [f, ca.densify(gf), ca.densify(Hf)])
        funs = (run, value, point)
        if memo is not None:
            _SHARED[memo] = funs
    return tuple(compiled(f) for f in funs) if compile else funs


def _newton_functions(M: MetricFn, n: int, D: int, boxed: bool, extra: list) -> tuple:
    """CasADi functions of one path ``(x, z, y)``, nodes ``fixed`` (1) or free (0), each
    with the inputs ``extra`` (SX symbols ``M`` uses) after these.

    ``run``: ``(x, z, y, fixed, x_prev, y_prev, *extra, settings)``, ``settings`` the box's
    bounds per interior node (``(lo, hi)``, ``2 N`` numbers, when ``boxed``) and ``tol``
    (inputs, not constants: one compiled library for every box and tolerance). It shifts the
    path ``z`` from the endpoints ``(x_prev, y_prev)`` to ``(x, y)``, puts the fixed nodes on
    their bound and clips to the box (widened to the endpoints), takes one full Newton step on
    the free nodes ``F`` (``-E_FF^{-1} grad_F E`` by a symbolic LDL factorisation) and returns
    ``(z_1, E, grad_z E, least LDL pivot of E_FF, energy rise, E_x, E_xx - E_xF E_FF^{-1}
    E_Fx, good)`` at the new path ``z_1``, with ``good`` the acceptance test of
    :class:`SquaredDistance` (1 or 0): projected gradient within ``tol``, positive pivots at
    both paths, no energy rise, inside the box, fixed nodes' gradients pointing outwards and no
    free node that should be fixed.
    ``value``: ``(x, z, y) -> E``. One SX expression each (the step inlined).
    """
    it, fe = _newton_iteration(M, n, D, extra)
    run = _newton_run(it, n, D, boxed, [ca.MX.sym("metric", a.numel()) for a in extra])
    return run, fe


def _newton_iteration(M: MetricFn, n: int, D: int, extra: tuple = ()) -> tuple:
    """``it``: ``(x, z, y, fixed) -> (E, grad_z E, Newton step on the free nodes, least LDL
    pivot of E_FF, E_x, E_xx - E_xF E_FF^{-1} E_Fx)``, and ``(x, z, y) -> E``."""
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
    it = ca.Function("it", [x, z, y, fixed, *extra],
                     [E, g[n:], step, piv, g[:n], 0.5 * (hD + hD.T)])
    fe = ca.Function("ccmpc_geodesic_energy", [x, z, y, *extra], [E])
    return it, fe


def _newton_run(it: Any, n: int, D: int, boxed: bool, extra: tuple = ()) -> Any:
    """``run`` of :func:`_newton_functions`: the warm path shifted, snapped and clipped
    (:func:`_run_start`), one Newton step of ``it``, and the acceptance test at the new path
    (:func:`_run_test`). ``it`` is called twice, not inlined: the generated C holds the Newton
    iteration once (half the code to compile), with the same operations and results."""
    N = (D - 1) * n
    X = [ca.MX.sym(name, k) for name, k in (("x", n), ("z", N), ("y", n), ("f", N),
                                            ("x_prev", n), ("y_prev", n))]
    settings = ca.MX.sym("settings", 2 * N + 1 if boxed else 1)
    xm, ym, fm = X[0], X[2], X[3]
    bounds = [settings[:N], settings[N:2 * N]] if boxed else []
    start = _run_start(n, D, boxed).call([*X, *bounds])  # [z_0] or [z_0, lo, hi]
    zi = start[0]
    first = it(xm, zi, ym, fm, *extra)
    zi = zi + first[2]
    out = it(xm, zi, ym, fm, *extra)
    least, rise, good = _run_test(N, boxed).call(
        [zi, first[0], first[3], out[0], out[1], out[3], fm, settings[-1], *start[1:]])
    return ca.Function("ccmpc_geodesic_run", [*X, *extra, settings],
                       [zi, out[0], out[1], least, rise, out[4], out[5], good])


def _run_start(n: int, D: int, boxed: bool) -> Any:
    """``(x, z, y, fixed, x_prev, y_prev[, box_lo, box_hi]) -> (z_0[, lo, hi])``: the path ``z``
    moved from the endpoints ``(x_prev, y_prev)`` to ``(x, y)``, its fixed nodes on their bound
    and every node in the box (``box_lo``, ``box_hi`` per interior node) widened to the
    endpoints (``lo``, ``hi``)."""
    N = (D - 1) * n
    xm, zm, ym, fm = ca.SX.sym("x", n), ca.SX.sym("z", N), ca.SX.sym("y", n), ca.SX.sym("f", N)
    xp, yp = ca.SX.sym("x_prev", n), ca.SX.sym("y_prev", n)
    s_int = np.repeat(cgl_nodes(D)[1:-1], n)
    rep = np.tile(np.eye(n), (D - 1, 1))  # (N, n): x -> x repeated per node
    zi = zm + ca.mtimes(ca.DM(rep * (1 - s_int)[:, None]), xm - xp) + ca.mtimes(
        ca.DM(rep * s_int[:, None]), ym - yp)
    out, args = [zi], [xm, zm, ym, fm, xp, yp]
    if boxed:
        blo, bhi = ca.SX.sym("box_lo", N), ca.SX.sym("box_hi", N)
        lo = ca.fmin(ca.mtimes(ca.DM(rep), ca.fmin(xm, ym)), blo)
        hi = ca.fmax(ca.mtimes(ca.DM(rep), ca.fmax(xm, ym)), bhi)
        near_lo = ca.fabs(zi - lo) < ca.fabs(zi - hi)
        zi = fm * (near_lo * lo + (1 - near_lo) * hi) + (1 - fm) * zi
        out, args = [ca.fmin(ca.fmax(zi, lo), hi), lo, hi], [*args, blo, bhi]
    return ca.Function("ccmpc_geodesic_start", args, out)


def _run_test(N: int, boxed: bool) -> Any:
    """``(z_1, E_0, pivot_0, E_1, grad E_1, pivot_1, fixed, tol[, lo, hi]) -> (least pivot,
    energy rise, good)``: the acceptance test of :class:`SquaredDistance` at the new path ``z_1``
    (projected gradient within ``tol``, positive pivots, no energy rise; with a box: inside it,
    fixed nodes' gradients pointing outwards, no free node that should be fixed)."""
    z1, gk, fm = ca.SX.sym("z1", N), ca.SX.sym("g1", N), ca.SX.sym("f", N)
    E0, p0, Ek, p1, tol = (ca.SX.sym(name) for name in ("E0", "p0", "E1", "p1", "tol"))
    least = ca.fmin(p0, p1)
    rise = Ek - E0
    free = 1 - fm
    pg = ca.mmax(ca.fabs(gk * free))
    good = (pg <= tol * ca.fmax(1, ca.sqrt(ca.fmax(Ek, 0)))) * (least > 0) * (
        rise <= 1e-12 * ca.fabs(Ek) + 1e-300)
    args = [z1, E0, p0, Ek, gk, p1, fm, tol]
    if boxed:
        lo, hi = ca.SX.sym("lo", N), ca.SX.sym("hi", N)
        eps_lo, eps_hi = 1e-12 * ca.fabs(lo), 1e-12 * ca.fabs(hi)
        at_lo, at_hi = z1 <= lo + eps_lo, z1 >= hi - eps_hi
        inside = ca.mmin((z1 >= lo - eps_lo) * (z1 <= hi + eps_hi))
        out_ok = ca.mmin(free + fm * (at_lo * (gk >= 0) + at_hi * (gk <= 0) > 0))
        free_ok = ca.mmin(fm + free * (1 - (at_lo * (gk > 0) + at_hi * (gk < 0) > 0)))
        good = good * inside * out_ok * free_ok
        args += [lo, hi]
    return ca.Function("ccmpc_geodesic_test", args, [least, rise, good])
