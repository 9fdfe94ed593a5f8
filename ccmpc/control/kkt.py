"""Warm-started Newton solve of an NLP's KKT system with the active set held fixed.

Receding-horizon MPC solves a sequence of NLPs whose parameters (the measured state) change a
little from one sampling instant to the next. Near the previous solution the active set usually
does not change, and then the new solution is the root of the KKT equations of the
equality-constrained problem with that active set::

    grad f(w) + J_A(w)^T lam_A = 0   (free variables),     g_A(w) = b_A,

where ``A`` holds the equality constraints, the inequalities active at the previous solution
(at the bound their multiplier points to) and ``w`` fixes the variables whose bound was active.
Newton's method on this square system converges quadratically from the previous primal-dual
solution, in a few iterations with no barrier parameter to drive to zero (an interior-point
method such as IPOPT needs several more, each with its own overhead).

The result is accepted only if it is a strict local minimiser of the *original* NLP with that
active set, checked at the end:

- the KKT residual is below ``tol``;
- every constraint and bound holds within ``feas_tol``;
- the multiplier of each active inequality and bound has the sign of its side
  (CasADi's convention: ``grad f + J^T lam_g + lam_x = 0``, ``lam > 0`` at an upper bound,
  ``lam < 0`` at a lower one);
- second-order sufficiency: the Hessian of the Lagrangian is positive definite on the null space
  of the active constraints' Jacobian (LICQ is checked on the way: that Jacobian has full rank).

Otherwise (the active set changed, Newton did not converge) it reports failure and the caller
solves the NLP with a general solver. Variables that appear in neither the Lagrangian's Hessian
nor an active constraint (e.g. a path whose constraint is inactive) are not determined by the
problem; they keep their warm-start values.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from types import SimpleNamespace

import casadi as ca
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.linalg.lapack import dgesv

from ccmpc.codegen import Evaluator

__all__ = ["DENSE_MAX", "ActiveSetNewton", "NewtonResult"]

DENSE_MAX = 300
"""NLPs with up to this many variables plus constraints use dense linear algebra (LAPACK), larger
ones SciPy sparse matrices and sparse LU (SuperLU)."""


@dataclass
class NewtonResult:
    """Outcome of :meth:`ActiveSetNewton.solve`."""

    success: bool
    w: np.ndarray
    lam_x: np.ndarray
    lam_g: np.ndarray
    f: float
    iterations: int
    reason: str  # "converged" or why the result was rejected


class ActiveSetNewton:
    """Newton's method on the KKT equations of ``min f(w, p)`` s.t. ``lbg <= g(w, p) <= ubg``,
    ``lbw <= w <= ubw``, with the active set taken from a previous primal-dual solution.

    Parameters
    ----------
    nlp : dict
        CasADi SX NLP ``{"x": w, "p": p, "f": f, "g": g}``.
    lbw, ubw, lbg, ubg : arrays
        Bounds, as for ``nlpsol``.
    tol : float
        Tolerance of the gradient of the Lagrangian in the free variables (infinity norm),
        relative to ``max(1, max |lam| / 100)`` as IPOPT scales its dual infeasibility.
    primal_tol : float
        Tolerance of the active constraints' violation (infinity norm).
    feas_tol : float
        Tolerance of the final feasibility check of all constraints and bounds.
    max_iter : int
        Newton iterations in all before giving up.
    max_rounds : int
        Active-set updates allowed after a converged Newton solve whose active set proved
        wrong (violated constraints are added, wrong-signed multipliers dropped: a
        primal-dual active-set step), each followed by Newton again.
    compile : bool
        Compile the KKT functions to C (:func:`ccmpc.codegen.compiled`, cached).
    refresh : callable, optional
        ``refresh(w, p)``, called before every evaluation at ``w``; may rewrite the parameters
        ``p`` in place (the implicit MPC re-expands its distance models at ``w`` there).
    clock : ccmpc.control.clock.StepClock, optional
        Counts the KKT solves and the second-order check as linear algebra.
    """

    def __init__(self, nlp: dict, lbw, ubw, lbg, ubg, *, tol: float = 1e-6,
                 primal_tol: float = 1e-9, feas_tol: float = 1e-8, max_iter: int = 10,
                 max_rounds: int = 2, compile: bool = False,
                 refresh: Callable[[np.ndarray, np.ndarray], None] | None = None,
                 clock=None) -> None:
        w, p, f, g = nlp["x"], nlp["p"], nlp["f"], nlp["g"]
        self.nw, self.ng, self.np = w.numel(), g.numel(), p.numel()
        self.lbw, self.ubw = np.asarray(lbw, float).ravel(), np.asarray(ubw, float).ravel()
        self.lbg, self.ubg = np.asarray(lbg, float).ravel(), np.asarray(ubg, float).ravel()
        self.eq = self.lbg == self.ubg
        self.tol, self.primal_tol = float(tol), float(primal_tol)
        self.feas_tol, self.max_iter = float(feas_tol), int(max_iter)
        self.max_rounds = int(max_rounds)
        lam = ca.SX.sym("lam", self.ng)
        H = ca.hessian(f + ca.dot(lam, g), w)[0]
        Jg = ca.jacobian(g, w)
        fun = ca.Function("ccmpc_kkt", [w, p, lam], [H, Jg, g, ca.densify(ca.gradient(f, w)), f])
        fun_g = ca.Function("ccmpc_kkt_g", [w, p], [g])
        if compile:
            from ccmpc.codegen import compiled

            fun, fun_g = compiled(fun), compiled(fun_g)
        self.refresh = refresh
        self.clock = clock
        self._w, self._p, self._lam = np.zeros(self.nw), np.zeros(self.np), np.zeros(self.ng)
        self._Hdata, self._Jdata = np.zeros(H.nnz()), np.zeros(Jg.nnz())
        self._g, self._gf, self._f = np.zeros(self.ng), np.zeros(self.nw), np.zeros(1)
        self._eval = Evaluator(fun, [self._w, self._p, self._lam],
                                [self._Hdata, self._Jdata, self._g, self._gf, self._f])
        hs, js = H.sparsity(), Jg.sparsity()
        # CasADi's compressed column storage is SciPy's CSC: (data, row indices, column pointers)
        self._Hidx = (np.array(hs.row(), int), np.array(hs.colind(), int))
        self._Jidx = (np.array(js.row(), int), np.array(js.colind(), int))
        self.dense = self.nw + self.ng <= DENSE_MAX
        if self.dense:  # flat positions of the nonzeros in row-major dense arrays
            hc = np.repeat(np.arange(self.nw), np.diff(self._Hidx[1]))
            jc = np.repeat(np.arange(self.nw), np.diff(self._Jidx[1]))
            self._Hflat = self._Hidx[0] * self.nw + hc
            self._Jflat = self._Jidx[0] * self.nw + jc
            self._Hd, self._Jd = np.zeros((self.nw, self.nw)), np.zeros((self.ng, self.nw))
        self._g0 = np.zeros(self.ng)
        self._eval_g = Evaluator(fun_g, [self._w, self._p], [self._g0])
        self.H = self.J = self._JA = None
        self._free = np.zeros(self.nw, bool)

    def _evaluate(self, w: np.ndarray, lam: np.ndarray) -> None:
        """Evaluate at ``(w, lam)``: ``self.H`` (Hessian of the Lagrangian) and ``self.J``
        (constraint Jacobian), dense arrays for small problems, SciPy sparse otherwise."""
        self._w[:] = w
        self._lam[:] = lam
        if self.refresh is not None:
            self.refresh(self._w, self._p)
        self._eval()
        if self.dense:
            self._Hd.flat[self._Hflat] = self._Hdata
            self._Jd.flat[self._Jflat] = self._Jdata
            self.H, self.J = self._Hd, self._Jd
        else:
            self.H = sp.csc_matrix((self._Hdata.copy(), *self._Hidx), shape=(self.nw, self.nw))
            self.J = sp.csc_matrix((self._Jdata.copy(), *self._Jidx),
                                   shape=(self.ng, self.nw)).tocsr()

    def _sub(self, M, rows, cols):
        return M.take(rows, 0).take(cols, 1) if self.dense else M[rows][:, cols]

    def solve(self, w0, lam_x0, lam_g0, p, active=None) -> NewtonResult:
        """Newton's method from the primal-dual point ``(w0, lam_x0, lam_g0)`` for parameters
        ``p``; the active set is read from that point by complementarity (a constraint is active
        when its multiplier exceeds its distance to the bound). ``active``: indices of
        inequality rows also taken as active at their upper bound (their multipliers start at
        0; a wrongly signed one is dropped by the active-set update as any other)."""
        w = np.array(w0, float).ravel()  # a copy
        lam_x0 = np.asarray(lam_x0, float).ravel()
        lam_g0 = np.asarray(lam_g0, float).ravel()
        self._p[:] = np.asarray(p, float).ravel()
        lbg, ubg, lbw, ubw = self.lbg, self.ubg, self.lbw, self.ubw
        act, b, fixed, w_bound = self._active_set(w, lam_x0, lam_g0, active)
        lam = np.where(act, lam_g0, 0.0)
        it = 0
        for rnd in range(self.max_rounds + 1):
            w[fixed] = w_bound[fixed]
            w, lam, it, reason = self._newton(w, lam, act, fixed, b, it)
            if reason:
                return self._fail(w, lam, it, reason)
            v = self._violations(w, lam, act, fixed, b, w_bound)
            if not (v.above.any() or v.below.any() or v.out_up.any() or v.out_lo.any()
                    or v.wrong.any() or v.wrong_x.any()):
                t0 = time.perf_counter()
                reason = self._second_order()
                self._linalg_since(t0)
                if reason:
                    return self._fail(w, lam, it, reason)
                return NewtonResult(True, w, v.lam_x, lam, float(self._f[0]), it, "converged")
            if rnd == self.max_rounds:
                why = ("an inactive constraint is violated" if (v.above | v.below).any() else
                       "a bound is violated" if (v.out_up | v.out_lo).any() else
                       "an active constraint's multiplier has the wrong sign")
                return self._fail(w, lam, it, f"{why} after {rnd} active-set updates")
            # primal-dual active-set update: add violated constraints and bounds, drop those
            # whose multiplier points the wrong way
            act = (act & ~v.wrong) | v.above | v.below
            b = np.where(v.above, ubg, np.where(v.below, lbg, b))
            lam = np.where(act, lam, 0.0)
            fixed = (fixed & ~v.wrong_x) | v.out_up | v.out_lo
            w_bound = np.where(v.out_up, ubw, np.where(v.out_lo, lbw, w_bound))
        raise AssertionError("unreachable")  # pragma: no cover

    def _active_set(self, w, lam_x0, lam_g0, active) -> tuple:
        """The active set at ``(w, lam_x0, lam_g0)`` by complementarity (the constraints are
        evaluated at ``w``, the parameters refreshed first): ``(active rows, their bounds,
        fixed variables, their bounds)``, the rows ``active`` added at their upper bounds."""
        lbg, ubg, lbw, ubw = self.lbg, self.ubg, self.lbw, self.ubw
        self._w[:] = w
        if self.refresh is not None:
            self.refresh(self._w, self._p)
        self._eval_g()
        b = np.where(lam_g0 > 0, ubg, lbg)
        b[self.eq] = lbg[self.eq]
        with np.errstate(invalid="ignore"):
            act = self.eq | (np.isfinite(b) & (np.abs(lam_g0) > np.abs(self._g0 - b)))
        w_bound = np.where(lam_x0 > 0, ubw, lbw)
        # a variable with equal bounds (e.g. an input held at a value) is fixed, and its
        # multiplier may have either sign: an equality, not an active inequality
        eq_w = lbw == ubw
        with np.errstate(invalid="ignore"):
            fixed = eq_w | (np.isfinite(w_bound) & (np.abs(lam_x0) > np.abs(w - w_bound)))
        if active is not None:
            rows = np.asarray(active, int)
            rows = rows[np.isfinite(ubg[rows]) & ~self.eq[rows]]
            act[rows] = True
            b[rows] = ubg[rows]
        return act, b, fixed, w_bound

    def _violations(self, w, lam, act, fixed, b, w_bound) -> SimpleNamespace:
        """At Newton's solution for an active set: the bounds' multipliers ``lam_x``, the
        inactive rows violated ``above``/``below``, the free variables ``out_up``/``out_lo`` of
        their bounds, and the active rows and fixed variables whose multipliers have the wrong
        sign (``wrong``, ``wrong_x``)."""
        lbg, ubg, lbw, ubw = self.lbg, self.ubg, self.lbw, self.ubw
        eq_w = lbw == ubw
        lam_x = np.zeros(self.nw)
        lam_x[fixed] = -(self._gf + self.J.T @ lam)[fixed]
        g, ft = self._g, self.feas_tol
        scale_g = np.maximum(1.0, np.abs(np.where(np.isfinite(b), b, 0.0)))
        above, below = g > ubg + ft * scale_g, g < lbg - ft * scale_g
        out_up, out_lo = w > ubw + ft, w < lbw - ft
        ineq = act & ~self.eq
        upper = b == ubg
        wrong = ineq & ((upper & (lam < 0)) | (~upper & (lam > 0)))
        at_upper = w_bound == ubw
        wrong_x = fixed & ~eq_w & ((at_upper & (lam_x < 0)) | (~at_upper & (lam_x > 0)))
        return SimpleNamespace(lam_x=lam_x, above=above, below=below, out_up=out_up,
                               out_lo=out_lo, wrong=wrong, wrong_x=wrong_x)

    def _newton(self, w, lam, act, fixed, b, it):
        """Newton iterations on the KKT equations of the equality-constrained problem with the
        active set ``act``/``fixed``; returns ``(w, lam, iterations, failure reason or "")``."""
        self._evaluate(w, lam)
        # undetermined variables: absent from the Hessian and from every active constraint
        in_h = np.asarray(abs(self.H).sum(axis=0)).ravel() > 0
        in_j = np.asarray(abs(self.J[act]).sum(axis=0)).ravel() > 0
        free = ~fixed & (in_h | in_j)
        self._free = free
        fi, ai = np.flatnonzero(free), np.flatnonzero(act)
        nf, na = fi.size, ai.size
        if na > nf:
            return w, lam, it, "more active constraints than free variables"
        rhs = np.empty(nf + na)
        prev_err, start = np.inf, it
        while True:
            JA = self._sub(self.J, ai, fi)  # (na, nf)
            grad_l = self._gf[fi] + JA.T @ lam[ai]
            r_c = self._g[ai] - b[ai]
            dual = np.abs(grad_l).max(initial=0.0)
            primal = np.abs(r_c).max(initial=0.0)
            err = max(dual, primal)
            if not np.isfinite(err):
                return w, lam, it, "non-finite KKT residual"
            scale = max(1.0, np.abs(lam).max(initial=0.0) / 100.0)
            if dual <= self.tol * scale and primal <= self.primal_tol:
                self._JA = JA
                return w, lam, it, ""
            if it >= self.max_iter or (it - start >= 3 and err > prev_err):
                return w, lam, it, f"KKT residual {err:.1e} after {it} iterations"
            prev_err = err
            rhs[:nf] = -self._gf[fi]
            rhs[nf:] = -r_c
            Hff = self._sub(self.H, fi, fi)
            t0 = time.perf_counter()
            try:
                if self.dense:
                    K = np.zeros((nf + na, nf + na))
                    K[:nf, :nf] = Hff
                    K[:nf, nf:] = JA.T
                    K[nf:, :nf] = JA
                    _, _, step, info = dgesv(K, rhs)
                    if info != 0:
                        raise np.linalg.LinAlgError("singular")
                else:
                    K = sp.bmat([[Hff, JA.T], [JA, None]], format="csc")
                    step = spla.splu(K).solve(rhs)
            except (np.linalg.LinAlgError, RuntimeError):
                return w, lam, it, "singular KKT matrix"
            finally:
                self._linalg_since(t0)
            if not np.all(np.isfinite(step)):
                return w, lam, it, "singular KKT matrix"
            w[fi] += step[:nf]
            lam = np.zeros(self.ng)
            lam[ai] = step[nf:]
            it += 1
            self._evaluate(w, lam)

    def _linalg_since(self, t0: float) -> None:
        if self.clock is not None:
            self.clock.linalg += time.perf_counter() - t0

    def _second_order(self) -> str:
        """Second-order sufficiency: the Hessian of the Lagrangian is positive definite on the
        null space of the active Jacobian ``A``. Certified by a Cholesky factorisation of
        ``H + rho A^T A`` (positive definite for some ``rho`` implies ``z^T H z > 0`` for every
        ``z != 0`` with ``A z = 0``); "" when it holds. (LICQ: the KKT matrix was nonsingular.)"""
        free = np.flatnonzero(self._free)
        Hf = self._sub(self.H, free, free)
        JA = self._JA
        if not self.dense:
            Hf, JA = Hf.toarray(), JA.toarray()
        hn = max(1.0, np.abs(Hf).max(initial=0.0))
        rows = np.linalg.norm(JA, axis=1)
        A = JA / np.where(rows > 0, rows, 1.0)[:, None]  # unit rows: the penalty weighs all alike
        AtA = A.T @ A
        for rho in (1e2, 1e4, 1e6, 1e8):
            try:
                np.linalg.cholesky(Hf + (rho * hn) * AtA)
                return ""
            except np.linalg.LinAlgError:
                continue
        return "reduced Hessian not positive definite"

    def _fail(self, w, lam, it, reason: str) -> NewtonResult:
        return NewtonResult(False, w, np.zeros(self.nw), lam, float("nan"), it, reason)
