"""Many box-bounded geodesics at once, equation (geodesic): the independent distance, batched.

:class:`BoxGeodesicSolver` minimises one path's discrete energy by projected Newton. The checks
of a study (the plan check of every planned constraint, the plan's excess, the audit of a whole
trajectory) need thousands of such solves from several starting paths each; one at a time,
their Python overhead is most of a run's time. :class:`BatchBoxGeodesic` runs the same method
on a batch of problems ``(x_b, y_b, z0_b)``: the pointwise integrand, its gradient and Hessian
compiled and evaluated for every quadrature node of every path in one call, the Newton steps
batched (eigenvalue-modified, which equals the Cholesky step where the Hessian is positive
definite), the projected Armijo search per problem. Each problem's iterates are those of
:meth:`BoxGeodesicSolver.solve` from the same start up to rounding.

:func:`batch_distances` is the multi-start of :func:`ccmpc.geodesic.multistart_solve` for many
pairs at once: the straight line, the ``n`` L-shaped paths and optional hints per pair, the least
energy kept, then (``neighbours``) a second round from the neighbouring pairs' minimisers
shifted to each pair's endpoints (what a sequence of warm-started solves offers).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from scipy.linalg.lapack import dpotrf, dpotrs

from ccmpc.codegen import Evaluator, compiled
from ccmpc.geodesic.solvers import BoxGeodesicSolver

__all__ = ["BatchBoxGeodesic", "BatchResult", "batch_distances"]


@dataclass(frozen=True)
class BatchResult:
    """Minimisers of a batch: ``energy (B,)``, ``paths (B, D + 1, n)``, ``converged (B,)``,
    ``iterations (B,)``."""

    energy: np.ndarray
    paths: np.ndarray
    converged: np.ndarray
    iterations: np.ndarray

    @property
    def distance(self) -> np.ndarray:
        return np.sqrt(np.maximum(self.energy, 0.0))


class BatchBoxGeodesic:
    """:meth:`BoxGeodesicSolver.solve` for a batch of problems (same metric, degree, box).

    Parameters
    ----------
    solver : BoxGeodesicSolver
        Gives the metric, the discretisation, the box, the tolerance and ``max_iter``.
    """

    def __init__(self, solver: BoxGeodesicSolver) -> None:
        self.solver = solver
        n, self.n = solver.n, solver.n
        self.D = solver.degree
        self.K = solver.quadrature_degree
        c, v = ca.SX.sym("c", n), ca.SX.sym("v", n)
        f = ca.bilin(ca.SX(solver.M(c)), v, v)
        Hf, gf = ca.hessian(f, ca.vertcat(v, c))
        self._point = compiled(ca.Function("geodesic_batch_point", [c, v],
                                           [f, ca.densify(gf), ca.densify(Hf)]))
        self._point_e = compiled(ca.Function("geodesic_batch_energy", [c, v], [f]))
        self._evals: dict[tuple[int, bool], Evaluator] = {}
        self._PQ = solver._PQ                    # (2 (K + 1), D + 1): [c_q; v_q] from nodes
        self._w = solver.quad_weights
        self._L = solver._L                      # (K + 1, 2n, N)
        self._WLt = solver._WLt                  # (N, (K + 1) 2n)
        self.N = solver._nz

    def _evaluator(self, P: int, energy_only: bool) -> Evaluator:
        """The compiled integrand mapped over ``P`` quadrature nodes, through buffers: the
        arguments ``c, v (P, n)``, the results ``f (P,)`` and (unless ``energy_only``)
        ``grad f (P, 2n)``, ``hess f (P, 2n, 2n)``."""
        key = (P, energy_only)
        if key not in self._evals:
            n = self.n
            args = [np.zeros((P, n)), np.zeros((P, n))]
            if energy_only:
                res = [np.zeros(P)]
                fun = self._point_e.map(P)
            else:
                res = [np.zeros(P), np.zeros((P, 2 * n)), np.zeros((P, 2 * n, 2 * n))]
                fun = self._point.map(P)
            self._evals[key] = Evaluator(fun, args, res)
        return self._evals[key]

    def _call(self, X: np.ndarray, Y: np.ndarray, Z: np.ndarray,
              energy_only: bool) -> list[np.ndarray]:
        B, D, n, K = len(X), self.D, self.n, self.K
        C = np.empty((B, D + 1, n))
        C[:, 0], C[:, -1], C[:, 1:-1] = X, Y, Z.reshape(B, D - 1, n)
        cv = np.matmul(self._PQ, C)             # (B, 2 (K + 1), n)
        cap = 1 << max(0, (B - 1).bit_length())  # a few map sizes: powers of two, padded
        ev = self._evaluator(cap * (K + 1), energy_only)
        P = B * (K + 1)
        ev.args[0][:P] = cv[:, :K + 1].reshape(-1, n)
        ev.args[1][:P] = cv[:, K + 1:].reshape(-1, n)
        return [r[:P] for r in ev()]

    def energies(self, X: np.ndarray, Y: np.ndarray, Z: np.ndarray) -> np.ndarray:
        """Discrete energies ``(B,)`` of the paths with interior nodes ``Z (B, (D - 1) n)``."""
        (f,) = self._call(X, Y, Z, True)
        return f.reshape(len(X), self.K + 1) @ self._w

    def evaluate(self, X: np.ndarray, Y: np.ndarray,
                 Z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Energies ``(B,)``, gradients ``(B, N)`` and Hessians ``(B, N, N)`` in ``Z``."""
        B, K, n, N = len(X), self.K, self.n, self.N
        f, gf, Hf = self._call(X, Y, Z, False)
        g = gf.reshape(B, (K + 1) * 2 * n) @ self._WLt.T
        HL = np.matmul(Hf.reshape(B, K + 1, 2 * n, 2 * n), self._L).reshape(B, -1, N)
        H = np.matmul(self._WLt, HL)
        return f.reshape(B, K + 1) @ self._w, g, 0.5 * (H + np.swapaxes(H, 1, 2))

    @staticmethod
    def _newton_steps(H: np.ndarray, g: np.ndarray) -> np.ndarray:
        """``-H^-1 g`` per problem: Cholesky where ``H`` is positive definite, else the
        eigenvalue-modified (absolute value) Hessian, as :meth:`GeodesicSolver._newton_step`."""
        try:
            c = np.linalg.cholesky(H)
            y = np.linalg.solve(c, g[..., None])
            return -np.linalg.solve(np.swapaxes(c, 1, 2), y)[..., 0]
        except np.linalg.LinAlgError:
            pass
        out = np.empty_like(g)
        bad = []
        for b in range(len(g)):
            c, info = dpotrf(H[b])
            if info == 0:
                out[b] = -dpotrs(c, g[b])[0]
            else:
                bad.append(b)
        if bad:
            lam, V = np.linalg.eigh(H[bad])
            lam = np.abs(lam)
            lam = np.maximum(lam, 1e-12 * np.maximum(lam.max(axis=1, keepdims=True), 1e-300))
            out[bad] = -np.matmul(V, (np.matmul(np.swapaxes(V, 1, 2), g[bad][..., None])[..., 0]
                                      / lam)[..., None])[..., 0]
        return out

    def solve(self, X, Y, Z0) -> BatchResult:
        """Projected Newton from the interior nodes ``Z0 (B, D - 1, n)`` for the endpoints
        ``X, Y (B, n)``, each problem in the box widened to its endpoints."""
        s = self.solver
        X, Y = np.asarray(X, float), np.asarray(Y, float)
        B, D, n, N = len(X), self.D, self.n, self.N
        lo = np.tile(np.minimum(s.box[:, 0], np.minimum(X, Y)), D - 1)
        hi = np.tile(np.maximum(s.box[:, 1], np.maximum(X, Y)), D - 1)
        z = np.clip(np.asarray(Z0, float).reshape(B, N), lo, hi)
        eps = 1e-12 * (hi - lo)
        lo_e, hi_e = lo + eps, hi - eps
        converged = np.zeros(B, bool)
        done = np.zeros(B, bool)
        iters = np.zeros(B, int)
        E = np.full(B, np.nan)
        while not done.all():
            a = np.flatnonzero(~done)
            Ea, g, H = self.evaluate(X[a], Y[a], z[a])
            E[a] = Ea
            za = z[a]
            bound = ((za <= lo_e[a]) & (g > 0)) | ((za >= hi_e[a]) & (g < 0))
            pgn = np.where(bound, 0.0, np.abs(g)).max(axis=1)
            ok = pgn <= s.tol * np.maximum(1.0, np.sqrt(np.maximum(Ea, 0.0)))
            converged[a[ok]] = True
            stop = ok | (iters[a] >= s.max_iter) | ~np.isfinite(Ea)
            done[a[stop]] = True
            keep = ~stop
            if not keep.any():
                break
            a, g, H, bound, za = a[keep], g[keep], H[keep], bound[keep], za[keep]
            Ea, pgn = Ea[keep], pgn[keep]
            iters[a] += 1
            free = ~bound
            Hr = np.where(free[:, :, None] & free[:, None, :], H, 0.0)
            Hr[:, np.arange(N), np.arange(N)] = np.where(free, np.diagonal(H, 0, 1, 2), 1.0)
            gr = np.where(free, g, 0.0)
            step = np.where(free, self._newton_steps(Hr, gr), 0.0)
            t = np.ones(len(a))
            searching = np.ones(len(a), bool)
            z_new = za.copy()
            for _ in range(40):
                j = np.flatnonzero(searching)
                zt = np.clip(za[j] + t[j, None] * step[j], lo[a[j]], hi[a[j]])
                Et = self.energies(X[a[j]], Y[a[j]], zt)
                acc = np.isfinite(Et) & (Et <= Ea[j] + 1e-4 * np.einsum("bi,bi->b", g[j],
                                                                         zt - za[j])
                                         + 1e-14 * np.abs(Ea[j]))
                z_new[j[acc]] = zt[acc]
                searching[j[acc]] = False
                t[j[~acc]] *= 0.5
                if not searching.any():
                    break
            failed = np.flatnonzero(searching)  # no decrease: converged at rounding level?
            if failed.size:
                f_ok = pgn[failed] <= 1e-6 * np.maximum(1.0, np.sqrt(np.maximum(Ea[failed],
                                                                               0.0)))
                converged[a[failed]] = f_ok
                done[a[failed]] = True
            z[a] = z_new
        paths = np.empty((B, D + 1, n))
        paths[:, 0], paths[:, -1], paths[:, 1:-1] = X, Y, z.reshape(B, D - 1, n)
        return BatchResult(E, paths, converged, iters)


def batch_distances(batch: BatchBoxGeodesic, X, Y, hints=None,
                    neighbours: bool = False) -> BatchResult:
    """Multi-start minimisers for the pairs ``(X[b], Y[b])``: starts the straight line, the
    ``n`` L-shaped paths and ``hints[b]`` (interior nodes ``(D - 1, n)`` or None), the least
    energy kept (a converged result preferred within ``1e-9`` relative); with ``neighbours``
    a second round from pairs ``b - 1`` and ``b + 1``'s minimisers shifted to ``b``'s ends."""
    s = batch.solver
    X, Y = np.atleast_2d(np.asarray(X, float)), np.atleast_2d(np.asarray(Y, float))
    B, n = X.shape
    si = s.interior_s[None]                                      # (1, D - 1, 1)
    starts = [(1.0 - si) * X[:, None] + si * Y[:, None]]
    for ax in range(n):
        corner = X.copy()
        corner[:, ax] = Y[:, ax]
        starts.append(np.where(si <= 0.5, X[:, None] + 2 * si * (corner - X)[:, None],
                               corner[:, None] + (2 * si - 1) * (Y - corner)[:, None]))
    rows = [np.arange(B)] * len(starts)
    if hints is not None:
        have = np.array([h is not None for h in hints], bool)
        if have.any():
            starts.append(np.stack([np.asarray(hints[b], float) for b in np.flatnonzero(have)]))
            rows.append(np.flatnonzero(have))
    best = _best_of(batch, X, Y, starts, rows)
    if neighbours and B > 1:
        shifted, rws = [], []
        for off in (-1, 1):
            src = np.arange(B) + off
            ok = (src >= 0) & (src < B) & best.converged[np.clip(src, 0, B - 1)]
            b = np.flatnonzero(ok)
            if b.size:
                p = best.paths[src[b]]
                shifted.append(p[:, 1:-1] + (1.0 - si) * (X[b] - p[:, 0])[:, None]
                               + si * (Y[b] - p[:, -1])[:, None])
                rws.append(b)
        if shifted:
            best = _best_of(batch, X, Y, shifted, rws, best)
    return best


def _best_of(batch: BatchBoxGeodesic, X, Y, starts, rows, best: BatchResult | None = None):
    """Solve every start (``starts[i]`` for the pairs ``rows[i]``) in one batch; per pair the
    least energy, in start order as :func:`multistart_solve` (``best``: earlier results)."""
    idx = np.concatenate(rows)
    r = batch.solve(X[idx], Y[idx], np.concatenate(starts))
    B = len(X)
    if best is None:
        E = np.full(B, np.inf)
        P = np.zeros((B, batch.D + 1, batch.n))
        C = np.zeros(B, bool)
        I = np.zeros(B, int)
    else:
        E, P, C, I = (best.energy.copy(), best.paths.copy(), best.converged.copy(),
                      best.iterations.copy())
    for j, b in enumerate(idx):
        e = r.energy[j]
        if (not np.isfinite(E[b]) and np.isfinite(e)) or e < E[b] or (
                r.converged[j] and not C[b] and e <= E[b] * (1 + 1e-9)):
            E[b], P[b], C[b] = e, r.paths[j], r.converged[j]
        I[b] += r.iterations[j]
    return BatchResult(E, P, C, I)
