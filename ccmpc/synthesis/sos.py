"""Sum-of-squares programming on cvxpy: the certificate layer behind the paper's (min:sos).

A small, sympy-free SOS toolbox:

* :class:`Poly`, a polynomial whose coefficients are *affine* in one parameter vector ``theta``
  (``p(x) = sum_k (C[k] @ theta + c0[k]) x^alpha_k``), stored as an exponent array and a sparse
  coefficient matrix, with sums, products (at most one factor parametric), powers and
  substitution of polynomials for variables (:meth:`Poly.compose`);
* :class:`PolyMat`, matrices of such polynomials;
* :class:`BoxScaling`, the affine map ``z = c + h s`` of a box onto ``[-1, 1]^n``, applied to a
  polynomial before the programme is built so that Clarabel sees well-scaled data;
* :class:`SOSProgram`: monomial bases, Gram matrices, matrix SOS through ``y^T P(x) y`` (i.e.
  ``P = (I (x) m)^T Q (I (x) m)``, ``Q >= 0``; optionally block-wise Newton-polytope bases),
  Putinar multipliers for semialgebraic sets such as boxes, and coefficient matching as *one*
  sparse cvxpy equality per polynomial identity,
  ``sum_k A_k @ vec(Q_k) == C @ theta + c0``.

Solved with Clarabel through cvxpy; the solver status is returned as a value (never raised),
with a bound on the certificate's numerical error (``SOSResult.slack``).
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

CERTIFIED_STATUS = "optimal"
"""The only cvxpy status accepted as a certificate (``optimal_inaccurate`` is not)."""


# --------------------------------------------------------------------------------------------
# monomials
# --------------------------------------------------------------------------------------------
def monomials(nvars: int, degree: int, min_degree: int = 0) -> np.ndarray:
    """Exponents of the monomials in ``nvars`` variables of degree ``min_degree..degree``.

    Returns an integer array of shape ``(N, nvars)`` in graded order (by total degree, then
    lexicographically decreasing), e.g. ``monomials(2, 1) = [[0, 0], [1, 0], [0, 1]]``.
    """
    if nvars < 1 or degree < 0:
        raise ValueError(f"monomials: need nvars >= 1 and degree >= 0, got {nvars}, {degree}")
    out: list[tuple[int, ...]] = []

    def rec(prefix: tuple[int, ...], left: int, k: int) -> None:
        if k == nvars - 1:
            out.append(prefix + (left,))
            return
        for e in range(left, -1, -1):
            rec(prefix + (e,), left - e, k + 1)

    for d in range(max(min_degree, 0), degree + 1):
        rec((), d, 0)
    return np.array(out, dtype=np.int64).reshape(-1, nvars)


def _monomial_values(exps: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``x^alpha`` for points ``x`` of shape ``(npts, n)``: array ``(npts, N)``."""
    return np.prod(x[:, None, :] ** exps[None, :, :], axis=2)


def _encode(exps: np.ndarray, radix: int) -> np.ndarray:
    """Injective integer code of exponent rows (mixed radix), used for fast monomial lookup."""
    weights = radix ** np.arange(exps.shape[1], dtype=np.int64)
    return exps.astype(np.int64) @ weights


# --------------------------------------------------------------------------------------------
# polynomials with affine parametric coefficients
# --------------------------------------------------------------------------------------------
def _widen(C: sp.csr_matrix, width: int) -> sp.csr_matrix:
    if C.shape[1] == width:
        return C
    return sp.csr_matrix((C.data, C.indices, C.indptr), shape=(C.shape[0], width))


class Poly:
    """Polynomial ``p(x) = sum_k (C[k] @ theta + c0[k]) x^exps[k]`` in ``nvars`` variables.

    ``theta`` is the parameter vector of an :class:`SOSProgram` (or absent: a constant
    polynomial has ``C`` with no non-zeros). Instances are immutable; duplicate monomials are
    merged on construction.
    """

    __slots__ = ("exps", "C", "c0")

    def __init__(self, exps: np.ndarray, C: sp.spmatrix | None, c0: np.ndarray) -> None:
        exps = np.asarray(exps, dtype=np.int64)
        if exps.ndim != 2:
            raise ValueError(f"Poly: exponents must be 2-D, got shape {exps.shape}")
        if np.any(exps < 0):
            raise ValueError("Poly: exponents must be non-negative")
        c0 = np.asarray(c0, dtype=float).reshape(-1)
        C = sp.csr_matrix((exps.shape[0], 0)) if C is None else sp.csr_matrix(C)
        if C.shape[0] != exps.shape[0] or c0.shape[0] != exps.shape[0]:
            raise ValueError("Poly: exponents, C and c0 must have the same number of rows")
        if exps.shape[0] > 1:
            uniq, inv = np.unique(exps, axis=0, return_inverse=True)
            if uniq.shape[0] < exps.shape[0]:
                inv = inv.reshape(-1)
                S = sp.csr_matrix(
                    (np.ones(inv.size), (inv, np.arange(inv.size))),
                    shape=(uniq.shape[0], inv.size),
                )
                exps, C, c0 = uniq, sp.csr_matrix(S @ C), S @ c0
        self.exps = exps
        self.C = C
        self.c0 = c0

    # --- constructors ----------------------------------------------------------------------
    @classmethod
    def constant(cls, nvars: int, value: float) -> Poly:
        """The constant polynomial ``value``."""
        return cls(np.zeros((1, nvars), np.int64), None, [float(value)])

    @classmethod
    def variable(cls, nvars: int, i: int) -> Poly:
        """The polynomial ``x_i``."""
        e = np.zeros((1, nvars), np.int64)
        e[0, i] = 1
        return cls(e, None, [1.0])

    @classmethod
    def from_terms(cls, exps: Any, coefs: Any) -> Poly:
        """A constant (non-parametric) polynomial ``sum_k coefs[k] x^exps[k]``."""
        exps = np.atleast_2d(np.asarray(exps, dtype=np.int64))
        return cls(exps, None, np.asarray(coefs, dtype=float).reshape(-1))

    # --- properties ------------------------------------------------------------------------
    @property
    def nvars(self) -> int:
        return self.exps.shape[1]

    @property
    def nparams(self) -> int:
        return self.C.shape[1]

    @property
    def is_parametric(self) -> bool:
        """True if some coefficient depends on ``theta``."""
        return self.C.nnz > 0

    @property
    def degree(self) -> int:
        """Total degree of the monomials with a (possibly) non-zero coefficient; -1 for zero."""
        live = (self.c0 != 0) | (np.diff(self.C.indptr) > 0)
        return int(self.exps[live].sum(axis=1).max()) if live.any() else -1

    def live_exps(self) -> np.ndarray:
        """Exponents whose coefficient is (possibly) non-zero."""
        live = (self.c0 != 0) | (np.diff(self.C.indptr) > 0)
        return self.exps[live]

    # --- arithmetic ------------------------------------------------------------------------
    def _coerce(self, other: Any) -> Poly:
        if isinstance(other, Poly):
            if other.nvars != self.nvars:
                raise ValueError(f"Poly: {self.nvars} vs {other.nvars} variables")
            return other
        return Poly.constant(self.nvars, float(other))

    def __add__(self, other: Any) -> Poly:
        other = self._coerce(other)
        width = max(self.nparams, other.nparams)
        return Poly(
            np.vstack([self.exps, other.exps]),
            sp.vstack([_widen(self.C, width), _widen(other.C, width)]),
            np.concatenate([self.c0, other.c0]),
        )

    __radd__ = __add__

    def __neg__(self) -> Poly:
        return Poly(self.exps, -self.C, -self.c0)

    def __sub__(self, other: Any) -> Poly:
        return self + (-self._coerce(other))

    def __rsub__(self, other: Any) -> Poly:
        return self._coerce(other) - self

    def __mul__(self, other: Any) -> Poly:
        if not isinstance(other, Poly):
            return Poly(self.exps, self.C * float(other), self.c0 * float(other))
        other = self._coerce(other)
        if self.is_parametric and other.is_parametric:
            raise ValueError("Poly: product of two parametric polynomials is not affine")
        p, q = (self, other) if not other.is_parametric else (other, self)
        # p may be parametric; q is constant: (p * q)_{ij} = q.c0[j] * p_i at exps_i + exps_j
        i = np.repeat(np.arange(p.exps.shape[0]), q.exps.shape[0])
        j = np.tile(np.arange(q.exps.shape[0]), p.exps.shape[0])
        S = sp.csr_matrix((q.c0[j], (np.arange(i.size), i)), shape=(i.size, p.exps.shape[0]))
        return Poly(p.exps[i] + q.exps[j], S @ p.C, S @ p.c0)

    __rmul__ = __mul__

    def __pow__(self, k: int) -> Poly:
        if self.is_parametric and k > 1:
            raise ValueError("Poly: a power of a parametric polynomial is not affine")
        out = Poly.constant(self.nvars, 1.0)
        for _ in range(int(k)):
            out = out * self
        return out

    def compose(self, subs: Sequence[Poly]) -> Poly:
        """Substitute the constant polynomial ``subs[i]`` for variable ``x_i``.

        ``subs`` all live in the same (new) variables; the result has their number of variables
        and the same parameter dependence as ``self``. Used for the scaling ``z = c + h s`` and
        for ``W(x+)``.
        """
        if len(subs) != self.nvars:
            raise ValueError(f"compose: need {self.nvars} substitutions, got {len(subs)}")
        if any(s.is_parametric for s in subs):
            raise ValueError("compose: substitutions must be constant polynomials")
        nnew = subs[0].nvars
        powers: list[list[Poly]] = []
        for i, s in enumerate(subs):
            pw = [Poly.constant(nnew, 1.0)]
            for _ in range(int(self.exps[:, i].max(initial=0))):
                pw.append(pw[-1] * s)
            powers.append(pw)
        rows_e, rows_c, cols = [], [], []
        for k, e in enumerate(self.exps):
            m = Poly.constant(nnew, 1.0)
            for i, ei in enumerate(e):
                if ei:
                    m = m * powers[i][ei]
            rows_e.append(m.exps)
            rows_c.append(m.c0)
            cols.append(np.full(m.c0.size, k))
        exps = np.vstack(rows_e)
        vals = np.concatenate(rows_c)
        S = sp.csr_matrix(
            (vals, (np.arange(vals.size), np.concatenate(cols))), shape=(vals.size, len(self.c0))
        )
        return Poly(exps, S @ self.C, S @ self.c0)

    # --- evaluation ------------------------------------------------------------------------
    def coefficients(self, theta: np.ndarray | None = None) -> np.ndarray:
        """Numeric coefficients (one per row of :attr:`exps`) for parameter value ``theta``."""
        if theta is None:
            if self.is_parametric:
                raise ValueError("Poly: parametric polynomial needs theta")
            return self.c0.copy()
        theta = np.asarray(theta, float).reshape(-1)
        return _widen(self.C, theta.size) @ theta + self.c0

    def value(self, theta: np.ndarray | None = None) -> Poly:
        """The constant polynomial obtained by fixing the parameters at ``theta``."""
        return Poly(self.exps, None, self.coefficients(theta))

    def __call__(self, x: Any, theta: np.ndarray | None = None) -> np.ndarray:
        """Evaluate at ``x``: shape ``(nvars,)`` gives a scalar, ``(npts, nvars)`` ``(npts,)``."""
        x = np.asarray(x, float)
        single = x.ndim == 1
        vals = _monomial_values(self.exps, np.atleast_2d(x)) @ self.coefficients(theta)
        return vals[0] if single else vals

    def __repr__(self) -> str:
        return (
            f"Poly(nvars={self.nvars}, terms={len(self.c0)}, degree={self.degree}, "
            f"parametric={self.is_parametric})"
        )


class PolyMat:
    """A matrix of :class:`Poly` entries (all in the same variables)."""

    def __init__(self, entries: Sequence[Sequence[Poly]]) -> None:
        rows = [list(r) for r in entries]
        if not rows or any(len(r) != len(rows[0]) for r in rows):
            raise ValueError("PolyMat: entries must form a non-empty rectangle")
        self.entries = rows

    @classmethod
    def constant(cls, nvars: int, values: Any) -> PolyMat:
        """A constant matrix as a polynomial matrix."""
        values = np.atleast_2d(np.asarray(values, float))
        return cls([[Poly.constant(nvars, v) for v in row] for row in values])

    @classmethod
    def block(cls, blocks: Sequence[Sequence[PolyMat]]) -> PolyMat:
        """Assemble ``[[A, B], [C, D]]``-style block matrices."""
        rows: list[list[Poly]] = []
        for brow in blocks:
            for r in range(brow[0].shape[0]):
                rows.append([e for b in brow for e in b.entries[r]])
        return cls(rows)

    @property
    def shape(self) -> tuple[int, int]:
        return len(self.entries), len(self.entries[0])

    @property
    def nvars(self) -> int:
        return self.entries[0][0].nvars

    @property
    def T(self) -> PolyMat:
        return PolyMat([list(col) for col in zip(*self.entries, strict=True)])

    def __getitem__(self, ij: tuple[int, int]) -> Poly:
        return self.entries[ij[0]][ij[1]]

    def _zip(self, other: PolyMat, op) -> PolyMat:
        if self.shape != other.shape:
            raise ValueError(f"PolyMat: shapes {self.shape} and {other.shape} differ")
        return PolyMat(
            [
                [op(a, b) for a, b in zip(ra, rb, strict=True)]
                for ra, rb in zip(self.entries, other.entries, strict=True)
            ]
        )

    def __add__(self, other: PolyMat) -> PolyMat:
        return self._zip(other, lambda a, b: a + b)

    def __sub__(self, other: PolyMat) -> PolyMat:
        return self._zip(other, lambda a, b: a - b)

    def __mul__(self, scalar: Poly | float) -> PolyMat:
        return PolyMat([[e * scalar for e in row] for row in self.entries])

    __rmul__ = __mul__

    def __matmul__(self, other: PolyMat) -> PolyMat:
        n, k = self.shape
        k2, m = other.shape
        if k != k2:
            raise ValueError(f"PolyMat: cannot multiply {self.shape} by {other.shape}")
        out = []
        for i in range(n):
            row = []
            for j in range(m):
                acc = self.entries[i][0] * other.entries[0][j]
                for t in range(1, k):
                    acc = acc + self.entries[i][t] * other.entries[t][j]
                row.append(acc)
            out.append(row)
        return PolyMat(out)

    def compose(self, subs: Sequence[Poly]) -> PolyMat:
        """Entry-wise :meth:`Poly.compose`."""
        return PolyMat([[e.compose(subs) for e in row] for row in self.entries])

    def value(self, theta: np.ndarray | None) -> PolyMat:
        """Entry-wise :meth:`Poly.value`."""
        return PolyMat([[e.value(theta) for e in row] for row in self.entries])

    def __call__(self, x: Any, theta: np.ndarray | None = None) -> np.ndarray:
        """Evaluate: ``(nvars,)`` -> ``(n, m)``; ``(npts, nvars)`` -> ``(npts, n, m)``."""
        vals = np.array([[np.atleast_1d(e(x, theta)) for e in row] for row in self.entries])
        vals = np.moveaxis(vals, -1, 0)
        return vals[0] if np.asarray(x).ndim == 1 else vals


# --------------------------------------------------------------------------------------------
# scaling of a box onto [-1, 1]^n
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class BoxScaling:
    """The affine map ``z = c + h s`` of ``s in [-1, 1]^n`` onto the box ``[lo, hi]``.

    Building an SOS programme in ``s`` rather than ``z`` keeps monomial values in ``[-1, 1]``
    and the coefficient-matching data well conditioned.
    """

    lo: tuple[float, ...]
    hi: tuple[float, ...]

    def __post_init__(self) -> None:
        if len(self.lo) != len(self.hi) or not all(
            a < b for a, b in zip(self.lo, self.hi, strict=True)
        ):
            raise ValueError(f"BoxScaling: need lo < hi componentwise, got {self.lo}, {self.hi}")

    @property
    def n(self) -> int:
        return len(self.lo)

    @property
    def center(self) -> np.ndarray:
        return (np.asarray(self.lo) + np.asarray(self.hi)) / 2

    @property
    def half(self) -> np.ndarray:
        return (np.asarray(self.hi) - np.asarray(self.lo)) / 2

    def z_of_s(self) -> list[Poly]:
        """``z_i = c_i + h_i s_i`` as polynomials in ``s``."""
        return [
            Poly.constant(self.n, c) + h * Poly.variable(self.n, i)
            for i, (c, h) in enumerate(zip(self.center, self.half, strict=True))
        ]

    def s_of_z(self) -> list[Poly]:
        """``s_i = (z_i - c_i) / h_i`` as polynomials in ``z``."""
        return [
            (Poly.variable(self.n, i) - c) * (1.0 / h)
            for i, (c, h) in enumerate(zip(self.center, self.half, strict=True))
        ]

    def to_scaled(self, p: Poly | PolyMat) -> Poly | PolyMat:
        """``p(z)`` rewritten as a polynomial in ``s``: ``p(c + h s)``."""
        return p.compose(self.z_of_s())

    def to_unscaled(self, p: Poly | PolyMat) -> Poly | PolyMat:
        """``q(s)`` rewritten as a polynomial in ``z``: ``q((z - c) / h)``."""
        return p.compose(self.s_of_z())

    def scaled_box(self) -> list[Poly]:
        """Putinar description of the box in ``s``: ``g_i(s) = 1 - s_i^2 >= 0``.

        ``g_i = (z_i - lo_i)(hi_i - z_i) / h_i^2``, so it describes the same set.
        """
        return [1.0 - Poly.variable(self.n, i) ** 2 for i in range(self.n)]


# --------------------------------------------------------------------------------------------
# SOS programme
# --------------------------------------------------------------------------------------------


class _NewtonPolytope:
    """Convex hull of exponent points, with an exact LP membership test (cached)."""

    def __init__(self, points: np.ndarray) -> None:
        self.points = np.unique(np.asarray(points, np.int64).reshape(-1, points.shape[-1]), axis=0)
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


@dataclass
class SOSResult:
    """Outcome of :meth:`SOSProgram.solve`; a failure is a status, never an exception.

    ``status`` is the cvxpy status (``optimal`` is the only certified one; ``solver_failed``
    when the solver raised), ``raw_status`` Clarabel's own, ``theta`` the parameter values
    (``None`` without a solution). ``slack[name]`` bounds the numerical error of constraint
    ``name``'s certificate (see :meth:`SOSProgram.solve`).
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

    @property
    def certified(self) -> bool:
        return self.status == CERTIFIED_STATUS


_MESSAGES = {
    "optimal": "solved: SOS certificate found",
    "optimal_inaccurate": "solved to reduced accuracy: NOT a certificate",
    "infeasible": "primal infeasible: no SOS certificate with these degrees exists",
    "infeasible_inaccurate": "almost primal infeasible (reduced accuracy)",
    "unbounded": "dual infeasible: objective unbounded below",
    "unbounded_inaccurate": "almost dual infeasible (reduced accuracy)",
    "user_limit": "iteration or time limit reached",
}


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
        nv = P.nvars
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
            return np.array(blk, np.int64), np.array(exps, np.int64).reshape(-1, nv)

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
        pair_index = {
            (i, j): p for p, (i, j) in enumerate((i, j) for i in range(k) for j in range(i, k))
        }
        width = max(self.nparams, max(e.nparams for row in P.entries for e in row))
        # terms of each Gram matrix: entry (a, b) -> pair (blk[a], blk[b]), monomial, value
        terms_e: list[np.ndarray] = [e.exps for row in P.entries for e in row]
        gram_terms = []
        for _, g, blk, exps in grams:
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
            gram_terms.append((nb, a[src], b[src], pid[src], e_all, c_all))
            terms_e.append(e_all)
        all_e = np.vstack(terms_e)
        radix = int(all_e.max(initial=0)) + 1
        codes = np.unique(_encode(all_e, radix))
        nmon = codes.size

        def mon_id(e: np.ndarray) -> np.ndarray:
            return np.searchsorted(codes, _encode(e, radix))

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
            blk_c = _widen(e.C, width).tocoo()
            rows_i.append(r[blk_c.row])
            rows_j.append(blk_c.col)
            rows_v.append(blk_c.data)
            np.add.at(c0, r, e.c0)
        C = sp.csr_matrix(
            (np.concatenate(rows_v), (np.concatenate(rows_i), np.concatenate(rows_j))),
            shape=(nrows, width),
        )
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
            )
        )

    # --- size and solution -----------------------------------------------------------------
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
            cons.append(lhs == _widen(c.C, theta.size) @ theta + c.c0)
        for p in self._equal:
            cons.append(_widen(p.C, theta.size) @ theta + p.c0 == 0)
        for p in self._nonneg:
            cons.append(_widen(p.C, theta.size) @ theta + p.c0 >= 0)
        if self._objective is None:
            obj = cp.Minimize(0)
        else:
            o = self._objective
            obj = cp.Minimize(_widen(o.C, theta.size)[[0]] @ theta + float(o.c0[0]))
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
            wall = time.perf_counter() - t0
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
                setup_time=t1 - t0,
                wall_time=wall,
                iterations=None if raw is None else int(raw.iterations),
                size=size,
            )
        status = str(prob.status)
        raw_status = str(raw.status)
        has_sol = status in ("optimal", "optimal_inaccurate") and theta.value is not None
        th = np.asarray(theta.value, float)[: self.nparams] if has_sol else None
        mineig: dict[str, float] = {}
        slack: dict[str, float] = {}
        resid = None
        if has_sol:
            resid = 0.0
            for c, Qs in zip(self._sos, grams, strict=True):
                eps = 0.0
                lhs = np.zeros(c.C.shape[0])
                for (lab, _, nblk, gb), Q in zip(c.grams, Qs, strict=True):
                    Qv = np.asarray(Q.value, float)
                    lam = float(np.linalg.eigvalsh(0.5 * (Qv + Qv.T))[0])
                    mineig[f"{c.name}.{lab}"] = lam
                    eps += max(0.0, -lam) * nblk * gb
                for A, Q in zip(c.Avecs, Qs, strict=True):
                    lhs += A @ np.asarray(Q.value, float).ravel(order="F")
                res = lhs - (_widen(c.C, self.nparams) @ th + c.c0)
                resid = max(resid, float(np.max(np.abs(res), initial=0.0)))
                rho = np.zeros((c.shape, c.shape))
                for p, (i, j) in enumerate(c.pairs):
                    rho[i, j] = rho[j, i] = np.abs(res[c.row_pair == p]).sum()
                slack[c.name] = eps + float(np.linalg.norm(rho, 2))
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
            gram_min_eig=mineig,
            equality_residual=resid,
            slack=slack,
        )
