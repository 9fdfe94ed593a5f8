"""Sum-of-squares programming on cvxpy: the certificate layer behind the paper's (min:sos).

:class:`SOSProgram` states programmes over the polynomials of :mod:`ccmpc.polynomial`, whose
coefficients are affine in one parameter vector ``theta``: monomial bases, Gram matrices, matrix
SOS through ``y^T P(x) y`` (``P = (I (x) m)^T Q (I (x) m)``, ``Q >= 0``; optionally block-wise
Newton-polytope bases), Putinar multipliers for semialgebraic sets such as boxes, and coefficient
matching as one sparse cvxpy equality per polynomial identity,
``sum_k A_k @ vec(Q_k) == C @ theta + c0``. Solved with Clarabel through cvxpy; the status is a
value (:class:`SOSResult`, never raised), with a bound on the certificate's numerical error
(``SOSResult.slack``).
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import cvxpy as cp
import numpy as np
import scipy.sparse as sp
from scipy.optimize import linprog

from ccmpc.polynomial import Poly, PolyMat, encode, monomials, widen
from ccmpc.status import ArtifactStatus

__all__ = ["GramBlock", "SOSCertificate", "SOSProgram", "SOSResult"]


# --------------------------------------------------------------------------------------------
# SOS programme
# --------------------------------------------------------------------------------------------
class _NewtonPolytope:
    """Convex hull of exponent points, with an exact LP membership test (cached)."""

    def __init__(self, points: np.ndarray) -> None:
        pts = np.asarray(points, np.int64)
        pts = pts if pts.ndim == 2 else pts.reshape(-1, pts.shape[-1])  # (k, 0): no variables
        self.points = np.unique(pts, axis=0)
        self._cache: dict[tuple[int, ...], bool] = {}

    def contains(self, q: np.ndarray) -> bool:
        key = tuple(int(v) for v in q)
        if key in self._cache:
            return self._cache[key]
        pts = self.points
        if pts.shape[0] == 0:
            ok = False
        elif np.any(q < pts.min(axis=0)) or np.any(q > pts.max(axis=0)):
            ok = False
        elif any((q == p).all() for p in pts):
            ok = True
        else:
            res = linprog(
                np.zeros(pts.shape[0]),
                A_eq=np.vstack([pts.T, np.ones(pts.shape[0])]),
                b_eq=np.append(q, 1.0).astype(float),
                bounds=(0, None),
                method="highs",
            )
            ok = bool(res.status == 0)
        self._cache[key] = ok
        return ok


@dataclass
class _SOSConstraint:
    name: str
    shape: int
    grams: list[tuple[str, int, int, float]]  # (label, size, largest block, bound of |g| on box)
    Avecs: list[sp.csr_matrix]
    C: sp.csr_matrix
    c0: np.ndarray
    row_pair: np.ndarray  # pair index (i <= j) of each equality row
    pairs: list[tuple[int, int]]
    P: PolyMat  # the certified matrix, as given to add_sos
    bases: list[tuple[Poly | None, np.ndarray, np.ndarray]]  # (g_k, block, exps) per Gram


@dataclass(frozen=True)
class GramBlock:
    """One term ``g(x) (Phi y)^T Q (Phi y)`` of a certificate: ``multiplier`` is ``g``
    (``None`` for ``sigma_0``, ``g = 1``), entry ``a`` of ``Phi y`` is
    ``y[block[a]] * x**exps[a]``, ``Q`` the solver's Gram matrix (``len(block)`` square)."""

    label: str
    multiplier: Poly | None
    block: np.ndarray
    exps: np.ndarray
    Q: np.ndarray


@dataclass(frozen=True)
class SOSCertificate:
    """What a solved SOS constraint claims, for an independent re-check:
    ``y^T P(x; theta) y = sum_k g_k(x) (Phi_k y)^T Q_k (Phi_k y)`` coefficient-wise with every
    ``Q_k`` positive semidefinite (:meth:`SOSProgram.certificate`)."""

    name: str
    P: PolyMat
    theta: np.ndarray
    grams: list[GramBlock]


@dataclass
class SOSResult:
    """Outcome of :meth:`SOSProgram.solve`; a failure is a status, never an exception.

    ``status`` is the cvxpy status (``optimal`` is the only certified one; ``solver_failed``
    when the solver raised), ``raw_status`` Clarabel's own, ``theta`` the parameter values
    (``None`` without a solution). ``slack[name]`` bounds the numerical error of constraint
    ``name``'s certificate (see :meth:`SOSProgram.solve`); ``grams[name]`` its Gram matrices'
    values (read them with :meth:`SOSProgram.certificate`).
    """

    status: str
    raw_status: str
    message: str
    theta: np.ndarray | None
    objective: float | None
    solver: str
    solve_time: float
    setup_time: float
    wall_time: float
    iterations: int | None
    size: dict
    gram_min_eig: dict[str, float] = field(default_factory=dict)
    equality_residual: float | None = None
    slack: dict[str, float] = field(default_factory=dict)
    grams: dict[str, list[np.ndarray]] = field(default_factory=dict, repr=False)

    @property
    def certified(self) -> bool:
        return self.status == ArtifactStatus.OPTIMAL


_MESSAGES = {
    ArtifactStatus.OPTIMAL: "solved: SOS certificate found",
    "optimal_inaccurate": "solved to reduced accuracy: NOT a certificate",
    "infeasible": "primal infeasible: no SOS certificate with these degrees exists",
    "infeasible_inaccurate": "almost primal infeasible (reduced accuracy)",
    "unbounded": "dual infeasible: objective unbounded below",
    "unbounded_inaccurate": "almost dual infeasible (reduced accuracy)",
    "user_limit": "iteration or time limit reached",
}


def _gram_bases(P: PolyMat, domain: Sequence[Poly], label: str,
                multiplier_degree: int | None, basis: str) -> list[tuple]:
    """The Gram blocks of :meth:`SOSProgram.add_sos`: ``(label, g, block, exponents)`` for
    ``sigma_0`` (``g`` None) and each domain polynomial ``g_k`` with a non-empty basis."""
    k, nv = P.shape[0], P.nvars
    deg = max(max(e.degree for row in P.entries for e in row), 0)
    half = math.ceil(deg / 2)
    hulls = [_NewtonPolytope(P.entries[i][i].live_exps()) for i in range(k)]

    def gram_basis(g: Poly | None, hk: int) -> tuple[np.ndarray, np.ndarray]:
        cand = monomials(nv, hk)
        shifts = np.zeros((1, nv), np.int64) if g is None else g.exps
        blk, exps = [], []
        for i in range(k):
            for b in cand:
                if basis == "full" or all(hulls[i].contains(2 * b + e) for e in shifts):
                    blk.append(i)
                    exps.append(b)
        return np.array(blk, np.int64), np.array(exps, np.int64).reshape(len(exps), nv)

    grams: list[tuple[str, Poly | None, np.ndarray, np.ndarray]] = []
    blk0, exps0 = gram_basis(None, half)
    grams.append(("sigma0", None, blk0, exps0))
    for idx, g in enumerate(domain):
        if g.is_parametric or g.nvars != nv:
            raise ValueError(
                f"add_sos {label}: domain polynomials must be constant, in {nv} variables"
            )
        dg = math.ceil(max(g.degree, 0) / 2)
        hk = (half - dg) if multiplier_degree is None else multiplier_degree // 2
        if hk >= 0:
            blk, exps = gram_basis(g, hk)
            if blk.size:
                grams.append((f"sigma{idx + 1}", g, blk, exps))
    return grams


def _gram_entries(g: Poly | None, blk: np.ndarray, exps: np.ndarray, pair_index: dict,
                  nv: int) -> tuple:
    """The terms of one Gram matrix: entry ``(a, b)`` to pair ``(blk[a], blk[b])`` (upper
    block triangle), monomial and coefficient, times the multiplier ``g``'s terms."""
    nb = blk.size
    a, b = np.meshgrid(np.arange(nb), np.arange(nb), indexing="ij")
    a, b = a.ravel(), b.ravel()
    upper = blk[a] <= blk[b]  # P_ij for i <= j collects entries of block row i, col j
    a, b = a[upper], b[upper]
    prod = exps[a] + exps[b]
    if g is None:
        e_all, c_all, src = prod, np.ones(a.size), np.arange(a.size)
    else:
        ng = g.exps.shape[0]
        e_all = (prod[:, None, :] + g.exps[None, :, :]).reshape(-1, nv)
        c_all = np.tile(g.c0, a.size)
        src = np.repeat(np.arange(a.size), ng)
    pid = np.array(
        [pair_index[(int(i), int(j))] for i, j in zip(blk[a], blk[b], strict=True)],
        np.int64,
    ).reshape(-1)
    return nb, a[src], b[src], pid[src], e_all, c_all


def _coefficient_rows(P: PolyMat, grams: list[tuple], pair_index: dict,
                      width: int) -> tuple[list, sp.csr_matrix, np.ndarray, int]:
    """The coefficient-matching equalities of :meth:`SOSProgram.add_sos`, one row per entry
    pair and monomial: each Gram matrix's map ``A vec(Q)``, the map ``C theta + c0`` of ``P``,
    and the number of monomials."""
    nv = P.nvars
    # terms of each Gram matrix: entry (a, b) -> pair (blk[a], blk[b]), monomial, value
    terms_e: list[np.ndarray] = [e.exps for row in P.entries for e in row]
    gram_terms = []
    for _, g, blk, exps in grams:
        gram_terms.append(_gram_entries(g, blk, exps, pair_index, nv))
        terms_e.append(gram_terms[-1][4])
    all_e = np.vstack(terms_e)
    radix = int(all_e.max(initial=0)) + 1
    codes = np.unique(encode(all_e, radix))
    nmon = codes.size

    def mon_id(e: np.ndarray) -> np.ndarray:
        return np.searchsorted(codes, encode(e, radix))

    nrows = len(pair_index) * nmon
    Avecs = [
        sp.csr_matrix(
            (c_all, (pid * nmon + mon_id(e_all), a + b * nb)),  # vec(Q), col-major
            shape=(nrows, nb * nb),
        )
        for nb, a, b, pid, e_all, c_all in gram_terms
    ]
    rows_i, rows_j, rows_v, c0 = [], [], [], np.zeros(nrows)
    for (i, j), p in pair_index.items():
        e = P.entries[i][j]
        r = p * nmon + mon_id(e.exps)
        blk_c = widen(e.C, width).tocoo()
        rows_i.append(r[blk_c.row])
        rows_j.append(blk_c.col)
        rows_v.append(blk_c.data)
        np.add.at(c0, r, e.c0)
    C = sp.csr_matrix(
        (np.concatenate(rows_v), (np.concatenate(rows_i), np.concatenate(rows_j))),
        shape=(nrows, width),
    )
    return Avecs, C, c0, nmon


class SOSProgram:
    """An SOS programme: parameters ``theta``, SOS constraints, a linear objective.

    Typical use::

        prog = SOSProgram()
        p = prog.new_poly(monomials(2, 4))            # free polynomial coefficients
        prog.add_sos(p - q, domain=box.scaled_box())   # p - q >= 0 on the box (Putinar)
        res = prog.solve()
    """

    def __init__(self) -> None:
        self.nparams = 0
        self._sos: list[_SOSConstraint] = []
        self._nonneg: list[Poly] = []
        self._equal: list[Poly] = []
        self._objective: Poly | None = None

    # --- decision variables ----------------------------------------------------------------
    def new_poly(self, exps: np.ndarray) -> Poly:
        """A polynomial with one fresh free parameter per monomial of ``exps``."""
        exps = np.atleast_2d(np.asarray(exps, np.int64))
        k = exps.shape[0]
        C = sp.csr_matrix(
            (np.ones(k), (np.arange(k), self.nparams + np.arange(k))), shape=(k, self.nparams + k)
        )
        self.nparams += k
        return Poly(exps, C, np.zeros(k))

    def new_scalar(self, nvars: int) -> Poly:
        """A fresh scalar parameter as a constant polynomial in ``nvars`` variables."""
        return self.new_poly(np.zeros((1, nvars), np.int64))

    def new_symmetric(self, size: int, exps: np.ndarray) -> PolyMat:
        """A symmetric ``size x size`` matrix of fresh polynomials on the monomials ``exps``."""
        ent: list[list[Poly | None]] = [[None] * size for _ in range(size)]
        for i in range(size):
            for j in range(i, size):
                ent[i][j] = ent[j][i] = self.new_poly(exps)
        return PolyMat(ent)  # type: ignore[arg-type]

    # --- constraints -----------------------------------------------------------------------
    def add_nonneg(self, p: Poly) -> None:
        """Every coefficient of ``p`` non-negative (for a degree-0 ``p``: ``p >= 0``)."""
        self._nonneg.append(p)

    def add_equal(self, p: Poly) -> None:
        """All coefficients of ``p`` equal to zero."""
        self._equal.append(p)

    def minimize(self, p: Poly | None) -> None:
        """Minimise the degree-0 parametric polynomial ``p`` (``None``: a feasibility problem)."""
        if p is not None and p.degree > 0:
            raise ValueError("minimize: the objective must be a constant polynomial")
        self._objective = p

    def add_sos(
        self,
        P: Poly | PolyMat,
        domain: Sequence[Poly] = (),
        name: str = "",
        multiplier_degree: int | None = None,
        basis: str = "full",
    ) -> None:
        """Impose ``P(x) >= 0`` (matrix ``P``: positive semidefinite) with an SOS certificate.

        ``y^T P(x) y = sigma_0(x, y) + sum_k g_k(x) sigma_k(x, y)`` with each ``sigma`` quadratic
        in ``y``, ``sigma = (Phi y)^T Q (Phi y)``, ``Q >= 0``, whose basis ``Phi y`` holds
        monomials ``y_i x^b`` (Putinar's representation: it certifies ``P >= 0`` on
        ``{g_k >= 0}``; with no ``domain``, globally).

        Monomial degrees: ``sigma_0`` up to ``ceil(deg P / 2)``, ``sigma_k`` up to
        ``multiplier_degree // 2`` (default ``ceil(deg P / 2) - ceil(deg g_k / 2)``). With
        ``basis="newton"`` the monomials ``y_i x^b`` of block ``i`` are those with
        ``2 b + e`` in the Newton polytope of ``P_ii`` for every exponent ``e`` of ``g_k``
        (``e = 0`` for ``sigma_0``): exact for ``sigma_0`` (the diagonal of a Gram matrix cannot
        cancel), a natural degree-balanced restriction for the multipliers; ``"full"`` keeps
        every monomial.
        """
        if isinstance(P, Poly):
            P = PolyMat([[P]])
        k, k2 = P.shape
        label = name or f"sos{len(self._sos)}"
        if k != k2:
            raise ValueError(f"add_sos {label}: P must be square, got {P.shape}")
        if basis not in ("newton", "full"):
            raise ValueError(f"add_sos {label}: basis must be 'newton' or 'full', not {basis!r}")
        grams = _gram_bases(P, domain, label, multiplier_degree, basis)
        pair_index = {
            (i, j): p for p, (i, j) in enumerate((i, j) for i in range(k) for j in range(i, k))
        }
        width = max(self.nparams, max(e.nparams for row in P.entries for e in row))
        Avecs, C, c0, nmon = _coefficient_rows(P, grams, pair_index, width)
        used = (np.diff(C.indptr) > 0) | (c0 != 0)
        for A in Avecs:
            used |= np.diff(A.indptr) > 0
        keep = np.flatnonzero(used)
        gbound = [1.0] + [float(np.abs(g.c0).sum()) for _, g, _, _ in grams[1:]]
        self._sos.append(
            _SOSConstraint(
                name=label,
                shape=k,
                grams=[
                    (lab, int(blk.size), int(np.bincount(blk, minlength=1).max(initial=0)), gb)
                    for (lab, _, blk, _), gb in zip(grams, gbound, strict=True)
                ],
                Avecs=[A[keep] for A in Avecs],
                C=C[keep],
                c0=c0[keep],
                row_pair=keep // nmon,
                pairs=list(pair_index),
                P=P,
                bases=[(g, blk, exps) for _, g, blk, exps in grams],
            )
        )

    # --- size and solution -----------------------------------------------------------------
    def certificate(self, name: str, result: SOSResult) -> SOSCertificate:
        """The certificate of SOS constraint ``name`` in ``result`` (a solve of this programme):
        its ``P``, ``theta`` and each Gram matrix with its basis and multiplier, read-only, so
        that ``P - sum_k g_k z_k^T Q_k z_k`` can be re-checked without the solver. A
        ``ValueError`` for an unknown name or a result without a solution."""
        cons = {c.name: c for c in self._sos}
        if name not in cons:
            raise ValueError(f"certificate: no SOS constraint {name!r} (have {sorted(cons)})")
        if result.theta is None or name not in result.grams:
            raise ValueError(f"certificate {name}: the result has no solution ({result.status})")
        c = cons[name]
        blocks = [GramBlock(lab, g, blk.copy(), exps.copy(), Q.copy())
                  for (lab, *_), (g, blk, exps), Q in zip(c.grams, c.bases, result.grams[name],
                                                           strict=True)]
        return SOSCertificate(name, c.P, result.theta.copy(), blocks)

    def size(self) -> dict:
        """Problem size: Gram matrix sizes per constraint, scalar variables, equalities."""
        grams = {c.name: {g[0]: g[1] for g in c.grams} for c in self._sos}
        nsym = sum(g[1] * (g[1] + 1) // 2 for c in self._sos for g in c.grams)
        neq = sum(c.C.shape[0] for c in self._sos) + sum(len(p.c0) for p in self._equal)
        return {
            "gram_sizes": grams,
            "n_parameters": self.nparams,
            "n_scalar_variables": self.nparams + nsym,
            "n_equalities": neq,
        }

    def _build(self) -> tuple[cp.Problem, cp.Variable, list[list[cp.Variable]]]:
        theta = cp.Variable(max(self.nparams, 1), name="theta")
        cons, grams = [], []
        for c in self._sos:
            Qs = [cp.Variable((g[1], g[1]), PSD=True, name=f"{c.name}_{g[0]}") for g in c.grams]
            grams.append(Qs)
            lhs = sum(A @ cp.vec(Q, order="F") for A, Q in zip(c.Avecs, Qs, strict=True))
            cons.append(lhs == widen(c.C, theta.size) @ theta + c.c0)
        for p in self._equal:
            cons.append(widen(p.C, theta.size) @ theta + p.c0 == 0)
        for p in self._nonneg:
            cons.append(widen(p.C, theta.size) @ theta + p.c0 >= 0)
        if self._objective is None:
            obj = cp.Minimize(0)
        else:
            o = self._objective
            obj = cp.Minimize(widen(o.C, theta.size)[[0]] @ theta + float(o.c0[0]))
        return cp.Problem(obj, cons), theta, grams

    def solve(self, solver_options: dict | None = None, verbose: bool = False) -> SOSResult:
        """Solve with Clarabel through cvxpy; every outcome is returned as an :class:`SOSResult`.

        ``solver_options`` are Clarabel settings (e.g. ``max_iter``, ``tol_gap_rel``). With a
        solution, ``slack[name]`` is a bound ``eps`` such that the computed certificate proves
        ``y^T P(x) y >= -eps |y|^2`` for ``x`` in ``[-1, 1]^n`` (``x`` scaled): it adds the
        coefficient residuals (each monomial is at most 1 in modulus there) and any negative
        Gram eigenvalue times the largest block of its basis and the bound ``sum |coef g_k|``
        of its multiplier. ``eps`` is of the order of the solver tolerance for a certificate.
        """
        t0 = time.perf_counter()
        size = self.size()
        opts = dict(solver_options or {})
        raw = None
        t1 = t0
        try:
            prob, theta, grams = self._build()
            data, chain, inverse = prob.get_problem_data(cp.CLARABEL, solver_opts=opts)
            t1 = time.perf_counter()
            raw = chain.solver.solve_via_data(data, False, verbose, opts)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # the status says it
                prob.unpack_results(raw, chain, inverse)
        except Exception as exc:  # noqa: BLE001 - a solver failure is a value
            return _failed(exc, raw, size, t1 - t0, time.perf_counter() - t0)
        status = str(prob.status)
        raw_status = str(raw.status)
        has_sol = (status in (ArtifactStatus.OPTIMAL, "optimal_inaccurate")
                   and theta.value is not None)
        th = np.asarray(theta.value, float)[: self.nparams] if has_sol else None
        check = self._check_certificates(grams, th) if has_sol else {}
        return SOSResult(
            status=status,
            raw_status=raw_status,
            message=f"Clarabel {raw_status}: {_MESSAGES.get(status, status)}",
            theta=th,
            objective=float(prob.value) if has_sol else None,
            solver="CLARABEL",
            solve_time=float(raw.solve_time),
            setup_time=t1 - t0,
            wall_time=time.perf_counter() - t0,
            iterations=int(raw.iterations),
            size=size,
            gram_min_eig=check.get("gram_min_eig", {}),
            equality_residual=check.get("equality_residual"),
            slack=check.get("slack", {}),
            grams=check.get("grams", {}),
        )

    def _check_certificates(self, grams: list[list[Any]], th: np.ndarray) -> dict:
        """Every SOS constraint's solution checked: each Gram matrix's least eigenvalue, the
        largest coefficient residual, and the bound ``slack`` of :meth:`solve`."""
        mineig: dict[str, float] = {}
        slack: dict[str, float] = {}
        values: dict[str, list[np.ndarray]] = {}
        resid = 0.0
        for c, Qs in zip(self._sos, grams, strict=True):
            eps = 0.0
            lhs = np.zeros(c.C.shape[0])
            values[c.name] = [np.array(Q.value, float) for Q in Qs]
            for (lab, _, nblk, gb), Q in zip(c.grams, Qs, strict=True):
                Qv = np.asarray(Q.value, float)
                lam = float(np.linalg.eigvalsh(0.5 * (Qv + Qv.T))[0])
                mineig[f"{c.name}.{lab}"] = lam
                eps += max(0.0, -lam) * nblk * gb
            for A, Q in zip(c.Avecs, Qs, strict=True):
                lhs += A @ np.asarray(Q.value, float).ravel(order="F")
            res = lhs - (widen(c.C, self.nparams) @ th + c.c0)
            resid = max(resid, float(np.max(np.abs(res), initial=0.0)))
            rho = np.zeros((c.shape, c.shape))
            for p, (i, j) in enumerate(c.pairs):
                rho[i, j] = rho[j, i] = np.abs(res[c.row_pair == p]).sum()
            slack[c.name] = eps + float(np.linalg.norm(rho, 2))
        return {"gram_min_eig": mineig, "equality_residual": resid, "slack": slack,
                "grams": values}


def _failed(exc: Exception, raw: Any, size: dict, setup_time: float,
            wall: float) -> SOSResult:
    """The :class:`SOSResult` of a solve that raised (``solver_failed``, the exception's first
    line and, if Clarabel returned, its status and iterations)."""
    text = str(exc).strip().splitlines()
    msg = f"{type(exc).__name__}: {text[0] if text else ''}"
    raw_status = "exception" if raw is None else str(raw.status)
    if raw is not None:
        msg = f"Clarabel {raw_status} after {raw.iterations} iterations ({msg})"
    return SOSResult(
        status="solver_failed",
        raw_status=raw_status,
        message=msg,
        theta=None,
        objective=None,
        solver="CLARABEL",
        solve_time=0.0 if raw is None else float(raw.solve_time),
        setup_time=setup_time,
        wall_time=wall,
        iterations=None if raw is None else int(raw.iterations),
        size=size,
    )
