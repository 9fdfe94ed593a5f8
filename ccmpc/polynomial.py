"""Polynomials with coefficients affine in a parameter vector, and their matrices.

The algebra in which a process writes its polynomial model for the SOS programme of
(min:sos) (:meth:`ccmpc.processes.base.Process.sos_route`) and in which
:mod:`ccmpc.synthesis.sos` builds its constraints: :class:`Poly`
(``p(x) = sum_k (C[k] @ theta + c0[k]) x^alpha_k``: sums, products with at most one parametric
factor, powers, substitution by :meth:`Poly.compose`), :class:`PolyMat`, :func:`monomials` and
:class:`BoxScaling`, the affine map of a box onto ``[-1, 1]^n``.
"""

from __future__ import annotations

import numbers
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp

__all__ = [
    "BoxScaling", "Poly", "PolyMat", "encode", "monomial_values", "monomials", "widen",
]



# --------------------------------------------------------------------------------------------
# monomials
# --------------------------------------------------------------------------------------------
def monomials(nvars: int, degree: int, min_degree: int = 0) -> np.ndarray:
    """Exponents of the monomials in ``nvars`` variables of degree ``min_degree..degree``.

    Returns an integer array of shape ``(N, nvars)`` in graded order (by total degree, then
    lexicographically decreasing), e.g. ``monomials(2, 1) = [[0, 0], [1, 0], [0, 1]]``. With no
    variables the only monomial is the constant: ``monomials(0, d)`` has shape ``(1, 0)``.
    """
    if nvars < 0 or degree < 0:
        raise ValueError(f"monomials: need nvars >= 0 and degree >= 0, got {nvars}, {degree}")
    if nvars == 0:
        return np.zeros((1 if min_degree <= 0 else 0, 0), np.int64)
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


def monomial_values(exps: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``x^alpha`` for points ``x`` of shape ``(npts, n)``: array ``(npts, N)``."""
    return np.prod(x[:, None, :] ** exps[None, :, :], axis=2)


def encode(exps: np.ndarray, radix: int) -> np.ndarray:
    """Injective integer code of exponent rows (mixed radix), used for fast monomial lookup."""
    weights = radix ** np.arange(exps.shape[1], dtype=np.int64)
    return exps.astype(np.int64) @ weights


# --------------------------------------------------------------------------------------------
# polynomials with affine parametric coefficients
# --------------------------------------------------------------------------------------------
def widen(C: sp.csr_matrix, width: int) -> sp.csr_matrix:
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
    # With a real number on either side (``2.0 * p``, ``p - 1``, ``np.float64(3) * p``) and
    # with another Poly; anything else is NotImplemented, so NumPy object arrays of Polys
    # broadcast element by element and a non-polynomial operation (``np.sqrt(p)``, ``p / q``,
    # ``p ** 0.5``, ``p > 0``) raises ``TypeError``: how a drift is recognised as polynomial.
    def _coerce(self, other: Any) -> Poly:
        if isinstance(other, Poly):
            if other.nvars != self.nvars:
                raise ValueError(f"Poly: {self.nvars} vs {other.nvars} variables")
            return other
        return Poly.constant(self.nvars, float(other))

    def __add__(self, other: Any) -> Poly:
        if not isinstance(other, (Poly, numbers.Real)):
            return NotImplemented
        other = self._coerce(other)
        width = max(self.nparams, other.nparams)
        return Poly(
            np.vstack([self.exps, other.exps]),
            sp.vstack([widen(self.C, width), widen(other.C, width)]),
            np.concatenate([self.c0, other.c0]),
        )

    __radd__ = __add__

    def __neg__(self) -> Poly:
        return Poly(self.exps, -self.C, -self.c0)

    def __pos__(self) -> Poly:
        return self

    def __sub__(self, other: Any) -> Poly:
        if not isinstance(other, (Poly, numbers.Real)):
            return NotImplemented
        return self + (-self._coerce(other))

    def __rsub__(self, other: Any) -> Poly:
        if not isinstance(other, numbers.Real):
            return NotImplemented
        return self._coerce(other) - self

    def __mul__(self, other: Any) -> Poly:
        if not isinstance(other, Poly):
            if not isinstance(other, numbers.Real):
                return NotImplemented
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

    def __truediv__(self, other: Any) -> Poly:
        """Division by a non-zero real number only (``p / q`` is not a polynomial)."""
        if isinstance(other, Poly) or not isinstance(other, numbers.Real):
            raise TypeError("Poly: division by a polynomial is not a polynomial")
        if other == 0:
            raise ZeroDivisionError("Poly: division by zero")
        return self * (1.0 / float(other))

    def __pow__(self, k: Any) -> Poly:
        """``p ** k`` for a non-negative integer ``k`` (an integral float too); else TypeError."""
        if not isinstance(k, numbers.Real) or k < 0 or k != int(k):
            raise TypeError(f"Poly: the power {k!r} is not a non-negative integer")
        if self.is_parametric and k > 1:
            raise ValueError("Poly: a power of a parametric polynomial is not affine")
        out = Poly.constant(self.nvars, 1.0)
        for _ in range(int(k)):
            out = out * self
        return out

    def diff(self, i: int) -> Poly:
        """The exact partial derivative ``dp/dx_i`` (parametric coefficients too)."""
        if not 0 <= i < self.nvars:
            raise ValueError(f"Poly.diff: variable {i} of {self.nvars}")
        e = self.exps[:, i]
        keep = np.flatnonzero(e > 0)
        if keep.size == 0:
            return Poly(np.zeros((1, self.nvars), np.int64),
                        sp.csr_matrix((1, self.nparams)), [0.0])
        exps = self.exps[keep].copy()
        exps[:, i] -= 1
        f = e[keep].astype(float)
        return Poly(exps, sp.diags(f) @ self.C[keep], f * self.c0[keep])

    def gradient(self) -> list[Poly]:
        """``[dp/dx_0, ..., dp/dx_{n-1}]``."""
        return [self.diff(i) for i in range(self.nvars)]

    def format(self, names: Sequence[str], digits: int = 12) -> str:
        """The constant polynomial as text, e.g. ``-1 x1 + 0.5 x2^2`` (for artifacts)."""
        terms = []
        for e, c in sorted(zip(self.exps.tolist(), self.coefficients(), strict=True),
                           key=lambda t: (sum(t[0]), [-v for v in t[0]])):
            if c == 0:
                continue
            mono = " ".join(n if k == 1 else f"{n}^{k}" for n, k in zip(names, e, strict=True)
                            if k)
            terms.append(f"{c:.{digits}g}" + (f" {mono}" if mono else ""))
        return " + ".join(terms).replace("+ -", "- ") if terms else "0"

    def compose(self, subs: Sequence[Poly], nvars: int | None = None) -> Poly:
        """Substitute the constant polynomial ``subs[i]`` for variable ``x_i``.

        ``subs`` all live in the same (new) variables, ``nvars`` of them (default: those of
        ``subs[0]``; needed when ``subs`` is empty, i.e. ``self`` has no variables); the result
        has the same parameter dependence as ``self``. Used for the scaling ``z = c + h s`` and
        for ``W(x+)``.
        """
        if len(subs) != self.nvars:
            raise ValueError(f"compose: need {self.nvars} substitutions, got {len(subs)}")
        if any(s.is_parametric for s in subs):
            raise ValueError("compose: substitutions must be constant polynomials")
        if nvars is None and not subs:
            raise ValueError("compose: no substitutions: give nvars")
        nnew = subs[0].nvars if nvars is None else int(nvars)
        if any(s.nvars != nnew for s in subs):
            raise ValueError(f"compose: substitutions must all be in {nnew} variables")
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
        return widen(self.C, theta.size) @ theta + self.c0

    def value(self, theta: np.ndarray | None = None) -> Poly:
        """The constant polynomial obtained by fixing the parameters at ``theta``."""
        return Poly(self.exps, None, self.coefficients(theta))

    def __call__(self, x: Any, theta: np.ndarray | None = None) -> np.ndarray:
        """Evaluate at ``x``: shape ``(nvars,)`` gives a scalar, ``(npts, nvars)`` ``(npts,)``."""
        x = np.asarray(x, float)
        single = x.ndim == 1
        vals = monomial_values(self.exps, np.atleast_2d(x)) @ self.coefficients(theta)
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

    def compose(self, subs: Sequence[Poly], nvars: int | None = None) -> PolyMat:
        """Entry-wise :meth:`Poly.compose`."""
        return PolyMat([[e.compose(subs, nvars) for e in row] for row in self.entries])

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
        return p.compose(self.z_of_s(), self.n)

    def to_unscaled(self, p: Poly | PolyMat) -> Poly | PolyMat:
        """``q(s)`` rewritten as a polynomial in ``z``: ``q((z - c) / h)``."""
        return p.compose(self.s_of_z(), self.n)

    def scaled_box(self) -> list[Poly]:
        """Putinar description of the box in ``s``: ``g_i(s) = 1 - s_i^2 >= 0``.

        ``g_i = (z_i - lo_i)(hi_i - z_i) / h_i^2``, so it describes the same set.
        """
        return [1.0 - Poly.variable(self.n, i) ** 2 for i in range(self.n)]
