"""The input search of (shrinking_Rdist) for ``m >= 2`` inputs: over the box ``U`` or a polytope.

``phi(u) = d(F(x, u), x*)^2`` is minimised by a projected quasi-Newton method with the exact
envelope gradient ``dphi/du = (dE/dx+)(x+) dF/du`` (an ``m``-vector, from
:class:`~ccmpc.verify.feasibility.NextDistance`). Over the box (:func:`minimise_over_box`):
Bertsekas' projected Newton with an epsilon-active set, a BFGS model of the Hessian (started from
the Gauss-Newton ``2 B^T M(x+) B``) on the free inputs, a diagonally scaled gradient step on the
active ones and an Armijo search along the projected path, stopped at a KKT point of the box.
Over the polytope ``{u in U : f + B u in X}`` of a control-affine model
(:func:`minimise_over_polytope`): the Newton point projected onto the polytope in the model's
metric (a small QP, :func:`active_set_qp`) and an Armijo search along the feasible segment.
The brute-force cross-check visits a tensor grid in snake order (:func:`snake_order`).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = [
    "InputPolytope", "active_set_qp", "admissible_polytope", "grid_per_axis",
    "minimise_over_box", "minimise_over_polytope", "snake_order", "tensor_grid",
]

ARMIJO = 1e-4  # sufficient decrease of the line searches
HALVINGS = 10  # step halvings per line search
EPS_ACTIVE = 1e-2  # largest epsilon of the epsilon-active set, a fraction of each input's range
FEAS_TOL = 1e-10  # slack of the polytope's rows, in units of the inputs' ranges


# --------------------------------------------------------------------------------------------
# the grid of the brute-force cross-check
# --------------------------------------------------------------------------------------------
def grid_per_axis(u_grid: int, m: int) -> int:
    """The least ``k >= 2`` with ``k^m >= u_grid``: inputs per axis of the cross-check's grid."""
    k = max(2, int(math.floor(u_grid ** (1.0 / m))))
    while k**m < u_grid:
        k += 1
    while k > 2 and (k - 1) ** m >= u_grid:
        k -= 1
    return k


def snake_order(k: int, m: int) -> np.ndarray:
    """Indices ``(k^m, m)`` of a ``k^m`` tensor grid in boustrophedon order.

    Consecutive rows differ by one step along one axis (the last axis runs fastest and turns
    back at each end), so continuation from one grid input to the next moves ``x+`` a little.
    """
    idx = np.zeros((1, 0), dtype=int)
    for _ in range(m):
        rows = []
        for r, prefix in enumerate(idx):
            for a in (range(k) if r % 2 == 0 else range(k - 1, -1, -1)):
                rows.append([*prefix, a])
        idx = np.array(rows, dtype=int)
    return idx


def tensor_grid(lo: np.ndarray, hi: np.ndarray, k: int) -> np.ndarray:
    """The ``k^m`` inputs of the box ``[lo, hi]`` (``k`` per axis, bounds included) in
    :func:`snake_order`, shape ``(k^m, m)``."""
    axes = np.stack([np.linspace(a, b, k) for a, b in zip(lo, hi, strict=True)])
    idx = snake_order(k, len(lo))
    return axes[np.arange(len(lo)), idx]


# --------------------------------------------------------------------------------------------
# the admissible polytope and its small QPs
# --------------------------------------------------------------------------------------------
def active_set_qp(H: np.ndarray, c: np.ndarray, A: np.ndarray, b: np.ndarray, x0: np.ndarray,
                  tol: float = 1e-12, max_iter: int | None = None) -> tuple[np.ndarray, bool]:
    """``min 1/2 x^T H x + c^T x`` s.t. ``A x <= b`` (``H`` positive definite), primal active set.

    Nocedal and Wright, Algorithm 16.3, from the feasible ``x0``; the working set holds
    linearly independent rows. Returns ``(x, converged)``.
    """
    x = np.array(x0, dtype=float)
    K = A.shape[0]
    work: list[int] = []
    for i in np.argsort(b - A @ x):  # the tight rows, tightest first, if independent
        if b[i] - A[i] @ x > tol:
            break
        if np.linalg.matrix_rank(A[[*work, i]], tol=1e-9) == len(work) + 1:
            work.append(int(i))
    for _ in range(max_iter or 20 * (K + x.size) + 20):
        grad = H @ x + c
        Aw = A[work]
        kkt = np.block([[H, Aw.T], [Aw, np.zeros((len(work), len(work)))]])
        sol = np.linalg.lstsq(kkt, np.concatenate([-grad, np.zeros(len(work))]), rcond=None)[0]
        p, lam = sol[:x.size], sol[x.size:]
        if np.max(np.abs(p)) <= tol * (1.0 + np.max(np.abs(x))):
            if not work or lam.min() >= -tol * (1.0 + np.max(np.abs(grad))):
                return x, True
            work.pop(int(np.argmin(lam)))
            continue
        Ap = A @ p
        alpha, block = 1.0, None
        for i in range(K):
            if i not in work and Ap[i] > 0:
                a = max((b[i] - A[i] @ x) / Ap[i], 0.0)
                if a < alpha:
                    alpha, block = a, i
        x = x + alpha * p
        if block is not None:
            work.append(block)
    return x, False


@dataclass(frozen=True)
class InputPolytope:
    """The inputs ``{u in [lo, hi] : xl <= f + B u <= xh}`` of a control-affine model.

    Stored in the scaled inputs ``s = (u - lo) / (hi - lo)`` as ``A s <= b`` with unit rows
    (slacks are distances in units of the inputs' ranges); the box's rows are included.
    ``void`` marks a state that no input moves and that is outside its bounds.
    """

    lo: np.ndarray
    hi: np.ndarray
    A: np.ndarray
    b: np.ndarray
    void: bool = False

    @property
    def width(self) -> np.ndarray:
        return self.hi - self.lo

    def scaled(self, u: np.ndarray) -> np.ndarray:
        return (np.asarray(u, float) - self.lo) / self.width

    def unscaled(self, s: np.ndarray) -> np.ndarray:
        return self.lo + self.width * np.asarray(s, float)

    def contains(self, u: np.ndarray, tol: float = FEAS_TOL) -> bool:
        """``u`` in the polytope up to ``tol`` (in units of the inputs' ranges)."""
        return (not self.void) and bool(np.all(self.A @ self.scaled(u) - self.b <= tol))

    def centre(self) -> tuple[np.ndarray, float]:
        """The Chebyshev centre ``u_c`` and the radius ``t`` (scaled units; ``t < 0``: empty)
        by a tiny LP, ``max t`` s.t. ``A s + t <= b`` (HiGHS); solved once."""
        return self._chebyshev

    @functools.cached_property
    def _chebyshev(self) -> tuple[np.ndarray, float]:
        from scipy.optimize import linprog

        m = self.lo.size
        if self.void:
            return 0.5 * (self.lo + self.hi), -math.inf
        res = linprog(np.r_[np.zeros(m), -1.0], A_ub=np.c_[self.A, np.ones(len(self.b))],
                      b_ub=self.b, bounds=[(None, None)] * m + [(None, 1.0)], method="highs")
        if res.status != 0:  # infeasible cannot happen (t is free); a solver failure
            raise RuntimeError(f"the admissible-input LP failed: {res.message}")
        return self.unscaled(res.x[:m]), float(res.x[m])

    def nonempty(self) -> bool:
        """Has the polytope a point (the Chebyshev radius is ``>= -FEAS_TOL``)?"""
        return self.centre()[1] >= -FEAS_TOL

    def project(self, v: np.ndarray) -> np.ndarray:
        """The point of the (non-empty) polytope nearest to ``v`` in the scaled inputs."""
        if self.contains(v, 0.0):
            return np.asarray(v, float).copy()
        uc, _ = self.centre()
        s0, sv = self.scaled(uc), self.scaled(v)
        m = s0.size
        d, _ = active_set_qp(np.eye(m), s0 - sv, self.A, self.b - self.A @ s0, np.zeros(m))
        return self.unscaled(s0 + d)

    def newton_step(self, u: np.ndarray, g: np.ndarray, H: np.ndarray) -> np.ndarray:
        """``argmin_d g^T d + 1/2 d^T H d`` s.t. ``u + d`` in the polytope: the Newton point
        ``u - H^-1 g`` projected onto it in the metric ``H`` (``u`` feasible)."""
        w = self.width
        s = self.scaled(u)
        ds, _ = active_set_qp(H * np.outer(w, w), g * w, self.A, self.b - self.A @ s,
                              np.zeros(s.size))
        return ds * w


def admissible_polytope(process: Any, x: np.ndarray, tau: float, lo: np.ndarray, hi: np.ndarray,
                        x_box: np.ndarray) -> InputPolytope | None:
    """``{u in [lo, hi] : F(x, u) in X}`` for a control-affine model (``x+ = f + B u``, a
    polytope, :class:`InputPolytope`); None for any other model."""
    if not getattr(process, "control_affine", False):
        return None
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    w = hi - lo
    m = lo.size
    f = np.asarray(process.f(x, tau), float)
    B = np.asarray(process.B(tau), float).reshape(f.size, m)
    rows, rhs, void = [-np.eye(m), np.eye(m)], [np.zeros(m), np.ones(m)], False
    for fi, Bi, (xl, xh) in zip(f, B, x_box, strict=True):
        a = Bi * w
        norm = float(np.linalg.norm(a))
        c = fi + Bi @ lo  # x+_i at s = 0
        if norm == 0.0:
            void |= not xl <= fi <= xh
            continue
        rows += [a[None] / norm, -a[None] / norm]
        rhs += [np.array([(xh - c) / norm]), np.array([(c - xl) / norm])]
    return InputPolytope(lo, hi, np.vstack(rows), np.concatenate(rhs), void)


# --------------------------------------------------------------------------------------------
# the searches
# --------------------------------------------------------------------------------------------
class _Evaluations:
    """``phi`` at inputs ``u (m,)``, cached by ``tuple(u)`` as ``(energy, gradient)``; the
    first solve is a fresh multi-start one (with ``hint``), the others continue."""

    def __init__(self, phi: Any, x: np.ndarray, x_star: np.ndarray, hint: Any):
        self.phi, self.x, self.x_star, self.hint = phi, x, x_star, hint
        self.cache: dict[tuple, tuple[float, np.ndarray]] = {}
        self.info: dict[tuple, dict] = {}

    def __call__(self, u: np.ndarray, fresh: bool = False) -> tuple[float, np.ndarray]:
        key = tuple(float(v) for v in u)
        if key not in self.cache or fresh:
            E, g, info = self.phi(self.x, np.array(key), self.x_star,
                                  fresh=fresh or not self.cache, hint=self.hint)
            if key not in self.cache or E < self.cache[key][0]:
                self.cache[key], self.info[key] = (float(E), np.asarray(g, float)), info
        return self.cache[key]

    def hessian(self, u: np.ndarray) -> np.ndarray:
        """The Gauss-Newton ``2 B^T M(x+) B`` at an evaluated ``u``, made positive definite."""
        info = self.info[tuple(float(v) for v in u)]
        H = np.atleast_2d(np.asarray(self.phi.curvature(info["x_next"], info["B"]), float))
        H = 0.5 * (H + H.T)
        floor = 1e-12 * max(float(np.trace(H)), 1e-300)
        ev = np.linalg.eigvalsh(H)
        return H + max(floor - ev[0], 0.0) * np.eye(H.shape[0])

    def result(self, confirm: bool, kkt: bool, iterations: int) -> dict:
        best = min(self.cache, key=lambda k: self.cache[k][0])
        if confirm:  # a fresh multi-start solve at the minimiser, in case the continuation drifted
            self(np.array(best), fresh=True)
            best = min(self.cache, key=lambda k: self.cache[k][0])
        E = self.cache[best][0]
        return {"u": np.array(best), "energy": E, "distance": math.sqrt(max(E, 0.0)),
                "x_next": self.info[best]["x_next"], "n_evaluations": len(self.cache),
                "cache": self.cache, "kkt": bool(kkt), "iterations": iterations,
                "converged": all(self.info[k]["converged"] for k in self.cache)}


def _solve_pd(H: np.ndarray, g: np.ndarray) -> np.ndarray:
    """``H^-1 g`` for a symmetric ``H``, shifted to positive definite if Cholesky fails."""
    shift = 0.0
    scale = max(float(np.trace(H)) / H.shape[0], 1e-300)
    for _ in range(30):
        try:
            L = np.linalg.cholesky(H + shift * np.eye(H.shape[0]))
            return np.linalg.solve(L.T, np.linalg.solve(L, g))
        except np.linalg.LinAlgError:
            shift = max(10.0 * shift, 1e-12 * scale)
    return g / scale


def _bfgs(H: np.ndarray, s: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The BFGS update of the Hessian model; kept as is when ``s^T y <= 0`` (no curvature)."""
    Hs = H @ s
    sHs, sy = float(s @ Hs), float(s @ y)
    if sHs <= 0.0 or sy <= 1e-12 * sHs:
        return H
    return H - np.outer(Hs, Hs) / sHs + np.outer(y, y) / sy


def _projected_step(u: np.ndarray, g: np.ndarray, H: np.ndarray, lo: np.ndarray,
                    hi: np.ndarray) -> np.ndarray:
    """``P(u - g / diag H) - u``: zero exactly at a KKT point of the box (the scaled projected
    gradient)."""
    return np.clip(u - g / np.diag(H), lo, hi) - u


def _box_direction(u: np.ndarray, g: np.ndarray, H: np.ndarray, lo: np.ndarray,
                   hi: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Bertsekas' projected Newton direction: Newton on the free inputs, ``-g / H_ii`` on the
    epsilon-active ones (at a bound within ``eps`` with the gradient pushing outward)."""
    w = hi - lo
    eps = np.minimum(EPS_ACTIVE, float(np.max(np.abs(r) / w))) * w
    active = ((u <= lo + eps) & (g > 0)) | ((u >= hi - eps) & (g < 0))
    d = np.where(active, -g / np.diag(H), 0.0)
    free = ~active
    if free.any():
        d[free] = -_solve_pd(H[np.ix_(free, free)], g[free])
    return d


def minimise_over_box(phi: Any, x: np.ndarray, x_star: np.ndarray, lo: Any, hi: Any, u0: Any,
                      u_tol: Any, max_iter: int = 20, confirm: bool = False,
                      hint: Any = None) -> dict:
    """Minimise ``d(F(x, u), x*)`` over the box ``[lo, hi]`` of ``m`` inputs (shrinking_Rdist).

    Projected quasi-Newton (see the module docstring) from ``u0`` (clipped), stopped when the
    scaled projected gradient :func:`_projected_step` or the last step is below ``u_tol`` per
    input, or when the line search finds no decrease. Returns ``{u, energy, distance, x_next,
    converged, kkt, iterations, n_evaluations, cache}`` (``cache``: ``tuple(u) -> (energy,
    gradient)``; ``kkt``: the stopping point passed the projected-gradient test).
    """
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    tol = np.broadcast_to(np.asarray(u_tol, float), lo.shape)
    ev = _Evaluations(phi, x, x_star, hint)
    u = np.clip(np.asarray(u0, float).reshape(lo.shape), lo, hi)
    E, g = ev(u)
    H = ev.hessian(u)
    kkt, it = False, 0
    for _ in range(max_iter):
        it += 1
        r = _projected_step(u, g, H, lo, hi)
        if np.all(np.abs(r) <= tol):
            kkt = True
            break
        step = None
        for d in (_box_direction(u, g, H, lo, hi, r), r):  # Newton, then the scaled gradient
            step = _armijo(ev, u, E, g, lambda a, d=d, u=u: np.clip(u + a * d, lo, hi), tol)
            if step is not None:
                break
        if step is None:
            break
        u_new, E_new, g_new = step
        H = _bfgs(H, u_new - u, g_new - g)
        moved = np.abs(u_new - u)
        u, E, g = u_new, E_new, g_new
        if np.all(moved <= tol):
            kkt = bool(np.all(np.abs(_projected_step(u, g, H, lo, hi)) <= tol))
            break
    return ev.result(confirm, kkt, it)


def minimise_over_polytope(phi: Any, x: np.ndarray, x_star: np.ndarray, poly: InputPolytope,
                           u0: Any, u_tol: Any, max_iter: int = 20, confirm: bool = False,
                           hint: Any = None) -> dict:
    """Minimise ``d(F(x, u), x*)`` over the (non-empty) polytope ``poly`` (shrinking_Rdist).

    From ``u0`` projected onto ``poly``: each step is the Newton point projected onto the
    polytope in the BFGS metric (:meth:`InputPolytope.newton_step`), then an Armijo search along
    the feasible segment; stopped when that step is below ``u_tol`` per input (a KKT point of
    the polytope). Returns as :func:`minimise_over_box`.
    """
    tol = np.broadcast_to(np.asarray(u_tol, float), poly.lo.shape)
    ev = _Evaluations(phi, x, x_star, hint)
    u = poly.project(np.asarray(u0, float).reshape(poly.lo.shape))
    E, g = ev(u)
    H = ev.hessian(u)
    kkt, it = False, 0
    for _ in range(max_iter):
        it += 1
        d = poly.newton_step(u, g, H)
        if np.all(np.abs(d) <= tol) or g @ d >= 0:
            kkt = True
            break
        step = _armijo(ev, u, E, g, lambda a, d=d, u=u: u + a * d, tol)
        if step is None:
            break
        u_new, E_new, g_new = step
        H = _bfgs(H, u_new - u, g_new - g)
        u, E, g = u_new, E_new, g_new
    return ev.result(confirm, kkt, it)


def _armijo(ev: _Evaluations, u: np.ndarray, E: float, g: np.ndarray, path: Any,
            tol: np.ndarray) -> tuple[np.ndarray, float, np.ndarray] | None:
    """Backtracking along ``path(alpha)``, ``alpha = 1, 1/2, ...``: the first point with
    ``phi <= phi(u) + ARMIJO g^T (u_alpha - u)``; None if none (or the step falls below
    ``tol`` or is not a descent step)."""
    alpha = 1.0
    for _ in range(HALVINGS + 1):
        u_a = path(alpha)
        du = u_a - u
        slope = float(g @ du)
        if np.all(np.abs(du) <= tol) or slope >= 0:
            return None
        E_a, g_a = ev(u_a)
        if E_a <= E + ARMIJO * slope:
            return u_a, E_a, g_a
        alpha *= 0.5
    return None
