"""The equilibria of a process with a polynomial drift: targets completed, equilibria sampled.

``x`` is an equilibrium iff ``f_c(x) + B_c u = 0`` for some ``u``, i.e. iff ``G(x) = N^T f_c(x)
= 0`` with ``N`` an orthonormal basis of the left null space of ``B_c`` (``e = n - rank B_c``
polynomial equations; ``u*`` is then the least-squares input,
:meth:`~ccmpc.processes.base.Process.equilibrium_input`). Solving for the ``null`` components of a
target and ``u`` (``n`` unknowns when ``n - m`` components are null) is solving ``G = 0`` for
those components. One unknown: every real root of the univariate polynomial (companion
eigenvalues, polished by Newton), a complete search. More unknowns: damped Newton from a grid of
starts in the region, which finds every root whose basin meets the grid (no proof of
uniqueness). The equilibrium set is sampled by choosing ``rank B_c`` free coordinates (those
along which the set is a graph of the others with the smallest slope on the region box),
drawing them uniformly and solving for the rest (:meth:`Equilibria.sample`).
"""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np

from ccmpc.polynomial import Poly, monomial_values

__all__ = ["Equilibria"]

RESIDUAL_RTOL = 1e-10
"""A root is accepted when ``|G_k(x)| <= RESIDUAL_RTOL`` times the sum of the magnitudes of
``G_k``'s terms at ``x`` (the scale of the rounding errors of evaluating it; Newton ends near
``eps`` times it)."""


def _fmt(x: np.ndarray) -> str:
    return "[" + ", ".join(f"{v:.6g}" for v in x) + "]"


class Equilibria:
    """``G(x) = N^T f_c(x) = 0``, the equilibria of ``x' = f_c(x) + B_c u``; see the module
    docstring. ``f``: ``f_c`` as polynomials in the states; ``name``: for error messages."""

    def __init__(self, f: list[Poly], B_c: np.ndarray, name: str) -> None:
        B_c = np.atleast_2d(np.asarray(B_c, float))
        self.n, self.name = len(f), name
        U, s, _ = np.linalg.svd(B_c)
        rank = int(np.sum(s > max(B_c.shape) * np.finfo(float).eps * (s[0] if s.size else 0)))
        N = U[:, rank:]
        N[np.abs(N) < 1e-14] = 0.0  # exact zeros for unit input directions
        self.G = []
        for k in range(N.shape[1]):
            g = Poly.constant(self.n, 0.0)
            for j in np.flatnonzero(N[:, k]):
                g = g + f[j] * float(N[j, k])
            self.G.append(g)
        self.dG = [g.gradient() for g in self.G]
        self.absG = [Poly.from_terms(g.exps, np.abs(g.coefficients())) for g in self.G]

    @property
    def e(self) -> int:
        """The number of equilibrium equations, ``n - rank B_c``."""
        return len(self.G)

    # --- evaluation ------------------------------------------------------------------------
    def residual(self, X: np.ndarray) -> np.ndarray:
        """``G`` at the rows of ``X``: ``(N, e)``."""
        return np.column_stack([g(X) for g in self.G]) if self.G else np.zeros((len(X), 0))

    def jacobian(self, X: np.ndarray) -> np.ndarray:
        """``dG/dx`` at the rows of ``X``: ``(N, e, n)``."""
        return np.stack([np.column_stack([d(X) for d in row]) for row in self.dG], axis=1)

    def accepted(self, X: np.ndarray) -> np.ndarray:
        """Rows of ``X`` that are equilibria to rounding (:data:`RESIDUAL_RTOL`)."""
        with np.errstate(all="ignore"):
            r = np.abs(self.residual(X))
            scale = np.column_stack([a(np.abs(X)) for a in self.absG]) if self.G else r
            return np.all(np.isfinite(X), axis=1) & np.all(r <= RESIDUAL_RTOL * scale + 1e-300,
                                                           axis=1)

    # --- one unknown: every real root ------------------------------------------------------
    def _univariate(self, g: Poly, X: np.ndarray, d: int, c: float, h: float) -> np.ndarray:
        """Coefficients ``(N, deg + 1)`` of ``g`` in ``t`` at ``x_d = c + h t``, the other
        states at the rows of ``X``."""
        subs = [Poly.variable(self.n, j) for j in range(self.n)]
        subs[d] = Poly.constant(self.n, c) + Poly.variable(self.n, d) * h
        q = g.compose(subs, self.n)
        other = q.exps.copy()
        other[:, d] = 0
        vals = monomial_values(other, X) * q.coefficients()[None, :]
        S = np.zeros((q.exps.shape[0], int(q.exps[:, d].max()) + 1))
        S[np.arange(q.exps.shape[0]), q.exps[:, d]] = 1.0
        return vals @ S

    @staticmethod
    def real_roots(coef: np.ndarray) -> list[np.ndarray | None]:
        """Real roots of each row's ``sum_k coef[:, k] t^k`` (companion eigenvalues polished by
        three Newton steps, double roots merged); None for an identically zero row."""
        out: list[np.ndarray | None] = [np.zeros(0)] * coef.shape[0]
        live = np.abs(coef) > 1e-13 * np.abs(coef).max(axis=1, initial=0.0)[:, None]
        deg = np.where(live.any(axis=1), coef.shape[1] - 1 - np.argmax(live[:, ::-1], axis=1), -1)
        for d in np.unique(deg):
            rows = np.flatnonzero(deg == d)
            if d <= 0:
                for r in rows:
                    out[r] = None if d < 0 else np.zeros(0)
                continue
            C = np.zeros((rows.size, d, d))
            C[:, np.arange(1, d), np.arange(d - 1)] = 1.0
            C[:, :, -1] = -coef[rows, :d] / coef[rows, d][:, None]
            ev = np.linalg.eigvals(C)
            t = np.where(np.abs(ev.imag) <= 1e-6 * (1.0 + np.abs(ev.real)), ev.real, np.nan)
            p = coef[rows, : d + 1]
            for _ in range(3):
                val, der = np.zeros_like(t), np.zeros_like(t)
                for k in range(d, -1, -1):  # Horner for p and p'
                    der = der * t + val
                    val = val * t + p[:, k][:, None]
                with np.errstate(all="ignore"):
                    t = np.where(der != 0, t - val / der, t)
            for i, r in enumerate(rows):
                ti = np.sort(t[i][np.isfinite(t[i])])
                keep = np.concatenate([[True], np.diff(ti) > 1e-7 * (1.0 + np.abs(ti[1:]))])
                out[r] = ti[keep]
        return out

    def _roots_one(self, X: np.ndarray, d: int, c: float, h: float) -> list[np.ndarray | None]:
        """Per row of ``X``, the values of ``x_d`` (the other states fixed) at which ``G = 0``:
        the union of each equation's real roots that satisfy every equation; None where no
        equation depends on ``x_d`` and all hold (a continuum)."""
        per_eq = [self.real_roots(self._univariate(g, X, d, c, h)) for g in self.G]
        rows, vals, continuum = [], [], []
        for r in range(X.shape[0]):
            roots = [rt for rt in (eq[r] for eq in per_eq) if rt is not None]
            continuum.append(not roots)
            t = np.concatenate(roots) if roots else np.zeros(0)
            rows.append(np.full(t.size, r))
            vals.append(c + h * t)
        rows, vals = np.concatenate(rows).astype(int), np.concatenate(vals)
        Y = X[rows].copy()
        Y[:, d] = vals
        ok = self.accepted(Y)
        return [None if continuum[r] else np.unique(vals[ok & (rows == r)])
                for r in range(X.shape[0])]

    # --- several unknowns: damped Newton -----------------------------------------------------
    def newton(self, X: np.ndarray, D: list[int], steps: int = 60) -> np.ndarray:
        """Damped Newton (least-squares steps, step halving) on ``G = 0`` in the columns ``D``
        of the rows of ``X``, the other columns fixed; rows that diverge end non-finite."""
        X = np.array(X, float)
        with np.errstate(all="ignore"):
            for _ in range(steps):
                r = self.residual(X)
                J = self.jacobian(X)[:, :, D]
                alive = np.isfinite(r).all(axis=1) & np.isfinite(J).all(axis=(1, 2))
                X[~alive] = np.nan
                r[~alive], J[~alive] = 0.0, 0.0
                step = -(np.linalg.pinv(J) @ r[:, :, None])[:, :, 0]
                nr = np.linalg.norm(r, axis=1)
                lam = np.ones(len(X))
                for _ in range(10):
                    Xt = X.copy()
                    Xt[:, D] += lam[:, None] * step
                    worse = alive & ~(np.linalg.norm(self.residual(Xt), axis=1) <= nr)
                    if not worse.any():
                        break
                    lam[worse] *= 0.5
                X = Xt
                if np.all(np.abs(lam[:, None] * step)[alive]
                          <= 1e-14 * (1.0 + np.abs(X[alive][:, D]))):
                    break
        return X

    def _roots_newton(self, x: np.ndarray, D: list[int], box: np.ndarray) -> np.ndarray:
        """Distinct roots in the columns ``D`` (the others as in ``x``) from a grid of starts
        in ``box`` (``(len(D), 2)``): 5 points per axis, at most 625 starts."""
        per = max(2, min(5, int(625 ** (1.0 / len(D)))))
        axes = [np.linspace(a, b, per) for a, b in box]
        starts = np.stack([g.ravel() for g in np.meshgrid(*axes, indexing="ij")], axis=1)
        X = np.repeat(x[None, :], len(starts), axis=0)
        X[:, D] = starts
        X = self.newton(X, D)
        X = X[self.accepted(X)]
        out: list[np.ndarray] = []
        width = box[:, 1] - box[:, 0]
        for row in X:
            if all(np.max(np.abs(row[D] - o[D]) / width) > 1e-7 for o in out):
                out.append(row)
        return np.array(out).reshape(-1, self.n)

    def isolated(self, x: np.ndarray, D: list[int], half: np.ndarray) -> bool:
        """Whether ``G``'s Jacobian in the columns ``D`` (scaled by the half-widths) has full
        column rank at ``x``: the root is isolated, not on a continuum."""
        J = self.jacobian(x[None, :])[0] * half[None, :]
        s = np.linalg.svd(J[:, D], compute_uv=False)
        return s.size == len(D) and s[-1] > 1e-8 * max(np.linalg.norm(J), 1e-300)

    # --- targets ---------------------------------------------------------------------------
    def complete(self, x: list, region: Any = None) -> np.ndarray:
        """The equilibrium matching the target ``x`` (``None`` for the components to solve
        for), in ``region`` (``(n, 2)``) if given, else anywhere; one ``ValueError`` line when
        there is none or it is not unique. A complete target is returned as given."""
        n, name = self.n, self.name
        if len(x) != n:
            raise ValueError(f"a target of {name} needs {n} components, got {len(x)}")
        null = [i for i, v in enumerate(x) if v is None]
        if not null:
            return np.asarray(x, float)
        shown = "[" + ", ".join("null" if v is None else f"{v:g}" for v in x) + "]"
        if self.e == 0:
            raise ValueError(f"{name}: every state is an equilibrium (B_c has rank n): a target "
                             f"must give every component, got {shown}")
        x0 = np.array([0.0 if v is None else float(v) for v in x])
        if region is None:
            reach = 10.0 * max(1.0, float(np.max(np.abs(x0))))
            box = np.array([[-reach, reach]] * n)
        else:
            box = np.asarray(region, float)
        c, h = box.mean(axis=1), 0.5 * (box[:, 1] - box[:, 0])
        if len(null) == 1:
            d = null[0]
            vals = self._roots_one(x0[None, :], d, float(c[d]), float(h[d]))[0]
            if vals is None:
                roots = None
            else:
                roots = np.repeat(x0[None, :], vals.size, axis=0)
                roots[:, d] = vals
        else:
            roots = self._roots_newton(x0, null, box[null])
            if any(not self.isolated(r, null, h) for r in roots):
                roots = None
        if roots is None:
            raise ValueError(f"the equilibria of {name} matching {shown} are not unique: they "
                             f"form a continuum (give more components)")
        tol = 1e-9 * h
        inside = np.all((roots >= box[:, 0] - tol) & (roots <= box[:, 1] + tol), axis=1)
        where = "in the region" if region is not None else "(searched without a region)"
        if not inside.any():
            outside = "; outside the region: " + ", ".join(_fmt(r) for r in roots[:3]) \
                if len(roots) else ""
            raise ValueError(f"{name} has no equilibrium matching {shown} {where}{outside}")
        if inside.sum() > 1:
            raise ValueError(f"the equilibrium of {name} matching {shown} is not unique {where}: "
                             + ", ".join(_fmt(r) for r in roots[inside][:4]))
        return roots[inside][0]

    # --- sampling --------------------------------------------------------------------------
    def dependent(self, box: np.ndarray) -> list[int]:
        """The ``e`` coordinates solved for when sampling: those whose block of ``dG/dx``
        (scaled by the box's half-widths, rows normalised) has the largest median ``|det|`` at
        64 fixed points of the box, so that the set is a graph of the others with the
        smallest slope."""
        lo, hi = box[:, 0], box[:, 1]
        P = np.vstack([(lo + hi) / 2, np.random.default_rng(0).uniform(lo, hi, (63, self.n))])
        J = self.jacobian(P) * (0.5 * (hi - lo))[None, None, :]
        J = J / np.maximum(np.linalg.norm(J, axis=2, keepdims=True), 1e-300)
        best, score = None, -1.0
        for D in itertools.combinations(range(self.n), self.e):
            s = float(np.median(np.abs(np.linalg.det(J[:, :, list(D)]))))
            if s > score + 1e-12:
                best, score = list(D), s
        return best

    def _solve_rows(self, X: np.ndarray, D: list[int], box: np.ndarray,
                    rng: np.random.Generator) -> np.ndarray:
        """The rows of ``X`` completed in the columns ``D`` by a root in ``box`` (one drawn at
        random where there are several); rows without one are dropped."""
        c, h = box.mean(axis=1), 0.5 * (box[:, 1] - box[:, 0])
        inside = np.zeros(len(X), bool)
        if len(D) == 1 and self.e == 1:
            d = D[0]
            for i, vals in enumerate(self._roots_one(X, d, float(c[d]), float(h[d]))):
                ok = np.array([]) if vals is None else vals[np.abs(vals - c[d]) <= h[d]]
                if ok.size:
                    X[i, d], inside[i] = ok[rng.integers(ok.size)], True
            return X[inside]
        starts = rng.uniform(box[D, 0], box[D, 1], size=(len(X), 4, len(D)))
        Y = np.repeat(X[:, None, :], 4, axis=1)
        Y[:, :, D] = starts
        Y = self.newton(Y.reshape(-1, self.n), D).reshape(len(X), 4, self.n)
        good = self.accepted(Y.reshape(-1, self.n)).reshape(len(X), 4) & np.all(
            np.abs(Y - c) <= h, axis=2)
        for i in np.flatnonzero(good.any(axis=1)):
            X[i], inside[i] = Y[i, rng.choice(np.flatnonzero(good[i]))], True
        return X[inside]

    def sample(self, region: Any, count: int, rng: np.random.Generator) -> np.ndarray:
        """``count`` equilibria in ``region``: the free coordinates (all but
        :meth:`dependent`) uniform in the box, the others solved for; rows whose solution
        leaves the box are drawn again (at most 50 rounds). One ``ValueError`` line if the
        region holds none (or too few to sample)."""
        box = np.asarray(region, float)
        lo, hi = box[:, 0], box[:, 1]
        if self.e == 0:
            return rng.uniform(lo, hi, size=(count, self.n))
        D = self.dependent(box)
        F = [i for i in range(self.n) if i not in D]
        found, total, draws = [], 0, max(2 * count, 64)
        for _ in range(50):
            X = np.empty((draws, self.n))
            X[:, F] = rng.uniform(lo[F], hi[F], size=(draws, len(F)))
            X[:, D] = (lo[D] + hi[D]) / 2
            found.append(self._solve_rows(X, D, box, rng))
            total += len(found[-1])
            if total >= count:
                return np.concatenate(found)[:count]
        if total == 0:
            raise ValueError(f"the region contains no equilibrium of {self.name}")
        raise ValueError(f"the region holds too small a part of the equilibria of {self.name} "
                         f"to sample {count} ({total} in {50 * draws} draws)")
