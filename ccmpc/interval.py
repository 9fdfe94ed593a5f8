"""Rigorous range enclosures of polynomials on boxes, from their Bernstein coefficients.

On the box ``[lo, hi]``, mapped onto ``t in [0, 1]^n``, a polynomial of degree ``d_i`` in ``x_i``
is ``p = sum_I b_I B_I(t)`` in the tensor Bernstein basis, which is non-negative and sums to one:
every value is a convex combination of the ``b_I``, so ``[min b, max b]`` contains the range.
The corner coefficients are the values at the box's corners, so the enclosure is exact when the
extremes lie at corners with the coefficients monotone (affine and separable monotone maps).
Otherwise its excess over the range shrinks quadratically with the width of the pieces; the box
is cut into ``pieces`` equal parts per axis (de Casteljau-equivalent change of basis per piece),
and the values at the pieces' corners, which lie in the range, bound the excess a posteriori.
Used for the range of ``W``'s states at ``x+`` in (tractable_con).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ccmpc.polynomial import Poly

__all__ = ["Enclosure", "bernstein_enclosure", "default_pieces"]

MAX_COEFFICIENTS = 200_000
"""The most Bernstein coefficients (pieces times coefficients per piece) of one enclosure."""


@dataclass(frozen=True)
class Enclosure:
    """``[lo, hi]`` contains ``p`` on the box; ``[inner_lo, inner_hi]`` (values of ``p`` at the
    pieces' corners) is contained in its range, so the excess of the enclosure over the exact
    range is at most ``inner_lo - lo`` below and ``hi - inner_hi`` above."""

    lo: float
    hi: float
    inner_lo: float
    inner_hi: float
    pieces: int

    @property
    def excess(self) -> float:
        """The a-posteriori bound of the overestimate, ``(inner_lo - lo) + (hi - inner_hi)``."""
        return (self.inner_lo - self.lo) + (self.hi - self.inner_hi)


def default_pieces(degrees: Sequence[int], cap: int = 32) -> int:
    """The most pieces per axis (at most ``cap``) whose Bernstein coefficients number at most
    :data:`MAX_COEFFICIENTS`."""
    per = math.prod(d + 1 for d in degrees)
    k = int((MAX_COEFFICIENTS / per) ** (1.0 / max(len(degrees), 1)))
    return max(1, min(cap, k))


def _power_tensor(p: Poly, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, float]:
    """Coefficients of ``p(lo + (hi - lo) t)`` as a tensor indexed by the powers of ``t``, and
    the sum of ``p``'s terms' magnitudes on the box (the scale of the rounding errors)."""
    n = p.nvars
    c = p.coefficients()
    reach = np.maximum(np.abs(lo), np.abs(hi))
    magnitude = float(np.sum(np.abs(c) * np.prod(reach[None, :] ** p.exps, axis=1)))
    subs = [Poly.constant(n, float(a)) + Poly.variable(n, i) * float(b - a)
            for i, (a, b) in enumerate(zip(lo, hi, strict=True))]
    q = p.compose(subs, n)
    qc = q.coefficients()
    keep = qc != 0
    exps, qc = q.exps[keep], qc[keep]
    shape = tuple(int(v) + 1 for v in (exps.max(axis=0) if exps.size else np.zeros(n, int)))
    T = np.zeros(shape)
    np.add.at(T, tuple(exps.T), qc)
    return T, magnitude


def _piece_matrices(d: int, k: int) -> np.ndarray:
    """``(k, d + 1, d + 1)``: power coefficients on ``[0, 1]`` to Bernstein coefficients on the
    piece ``[j / k, (j + 1) / k]``, for each piece ``j``."""
    binom = np.array([[math.comb(i, j) for j in range(d + 1)] for i in range(d + 1)], float)
    to_bern = binom / binom[d][None, :]  # b_I = sum_{l <= I} C(I, l) / C(d, l) c_l
    out = np.empty((k, d + 1, d + 1))
    w = 1.0 / k
    for j in range(k):
        a = j * w
        # t = a + w t': c'_l = sum_{i >= l} C(i, l) a^(i - l) w^l c_i
        shift = np.array([[binom[i, l] * a ** (i - l) * w**l if i >= l else 0.0
                           for i in range(d + 1)] for l in range(d + 1)])
        out[j] = to_bern @ shift
    return out


def bernstein_enclosure(p: Poly, lo: Sequence[float], hi: Sequence[float],
                        pieces: int | None = None) -> Enclosure:
    """An interval containing the range of the constant polynomial ``p`` on ``[lo, hi]``.

    ``pieces`` equal parts per axis (default :func:`default_pieces`). The enclosure is
    widened by ``64 (n + deg) eps`` times the sum of ``p``'s terms' magnitudes on the box, a
    bound of the rounding errors of the changes of basis, so that it is rigorous in floating
    point too.
    """
    if p.is_parametric:
        raise ValueError("bernstein_enclosure: the polynomial must not be parametric")
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    if lo.shape != (p.nvars,) or hi.shape != (p.nvars,) or not np.all(lo <= hi):
        raise ValueError(f"bernstein_enclosure: need lo <= hi with {p.nvars} components")
    T, magnitude = _power_tensor(p, lo, hi)
    degrees = [s - 1 for s in T.shape]
    k = default_pieces(degrees) if pieces is None else int(pieces)
    R = T
    for d in degrees:  # contract the leading power axis; the piece and Bernstein axes go last
        R = np.tensordot(R, _piece_matrices(d, k), axes=([0], [2]))
    corners = R
    for axis, d in enumerate(degrees):
        corners = np.take(corners, [0, d] if d else [0], axis=2 * axis + 1)
    pad = 64 * (p.nvars + max(p.degree, 0)) * np.finfo(float).eps * magnitude
    return Enclosure(lo=float(R.min() - pad), hi=float(R.max() + pad),
                     inner_lo=float(corners.min()), inner_hi=float(corners.max()), pieces=k)
