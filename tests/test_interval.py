"""Bernstein range enclosures (ccmpc.interval) against dense samples and closed forms.

Each enclosure must contain every sampled value (it is rigorous), its inner interval (values at
the pieces' corners) must lie inside the sampled range's hull with the exact extremes, and its
overestimate must shrink like the square of the piece width where the extremes are interior.
"""

from __future__ import annotations

import numpy as np
import pytest

from ccmpc.interval import MAX_COEFFICIENTS, bernstein_enclosure, default_pieces
from ccmpc.polynomial import Poly


def _grid(lo, hi, k):
    g = np.meshgrid(*[np.linspace(a, b, k) for a, b in zip(lo, hi, strict=True)], indexing="ij")
    return np.stack([v.ravel() for v in g], axis=1)


def _vars(n):
    return [Poly.variable(n, i) for i in range(n)]


def _random_poly(rng, n, deg):
    x = _vars(n)
    p = Poly.constant(n, float(rng.normal()))
    for _ in range(3 * n * deg):
        e = rng.integers(0, deg + 1, n)
        if e.sum() <= deg:
            term = Poly.constant(n, float(rng.normal()))
            for i, k in enumerate(e):
                term = term * x[i] ** int(k)
            p = p + term
    return p


@pytest.mark.parametrize("seed", range(6))
def test_the_enclosure_contains_dense_samples_of_random_polynomials(seed):
    rng = np.random.default_rng(seed)
    n = 1 + seed % 3
    p = _random_poly(rng, n, deg=4)
    lo = rng.uniform(-2.0, 0.0, n)
    hi = lo + rng.uniform(0.5, 3.0, n)
    enc = bernstein_enclosure(p, lo, hi)
    X = np.vstack([_grid(lo, hi, {1: 4001, 2: 201, 3: 31}[n]), rng.uniform(lo, hi, (2000, n))])
    v = p(X)
    assert enc.lo <= v.min() and v.max() <= enc.hi
    # the inner bounds are values of p in the box: inside the range, which contains the samples
    # up to their own spacing (the grid holds the box's corners, where the inner bounds sit)
    assert enc.lo <= enc.inner_lo and enc.inner_hi <= enc.hi
    width = v.max() - v.min()
    assert v.min() - 1e-3 * width <= enc.inner_lo and enc.inner_hi <= v.max() + 1e-3 * width
    assert 0.0 <= enc.excess


def test_monotone_and_affine_polynomials_are_enclosed_exactly():
    x1, x2 = _vars(2)
    # x1 + 0.1 x2 on [-1.5, 1.5] x [-1, 1]: extremes at the corners, -1.6 and 1.6
    enc = bernstein_enclosure(x1 + x2 * 0.1, [-1.5, -1.0], [1.5, 1.0])
    # exact up to the rounding pad, 64 (n + deg) eps sum|terms| ~ 1e-13 here: 1e-10 is ample
    assert enc.lo == pytest.approx(-1.6, abs=1e-10) and enc.hi == pytest.approx(1.6, abs=1e-10)
    assert enc.lo <= -1.6 and 1.6 <= enc.hi
    # x1^3 x2 on [1, 2]^2, monotone increasing: [1, 16]
    enc = bernstein_enclosure(x1**3 * x2, [1.0, 1.0], [2.0, 2.0])
    # the pad is 64 * 6 eps * 16 = 1.4e-12 here
    assert enc.lo == pytest.approx(1.0, abs=1e-10) and enc.hi == pytest.approx(16.0, abs=1e-10)
    assert enc.lo <= 1.0 and 16.0 <= enc.hi and enc.excess < 1e-10


def test_an_interior_minimum_is_overestimated_by_the_square_of_the_piece_width():
    """``(x - 1/3)^2`` on ``[0, 1]``: range ``[0, 4/9]``; on a piece of width ``w`` around the
    minimum the Bernstein minimum is below 0 by at most ``w^2 / 4`` (the chord's sag)."""
    x = Poly.variable(1, 0)
    p = (x - 1.0 / 3.0) ** 2
    excess = []
    for k in (1, 2, 4, 8, 16, 32):
        enc = bernstein_enclosure(p, [0.0], [1.0], pieces=k)
        assert enc.lo <= 0.0 and enc.hi >= 4.0 / 9.0
        assert -enc.lo <= (1.0 / k) ** 2 / 4 + 1e-10  # + the rounding pad (~1e-13)
        assert enc.hi == pytest.approx(4.0 / 9.0, abs=1e-10)  # a maximum at a corner
        excess.append(-enc.lo)
    # quadratic convergence: halving the pieces' width divides the excess by about 4
    ratios = np.array(excess[1:-1]) / np.array(excess[2:])
    assert np.all((ratios > 2.5) & (ratios < 6.5)), excess


def test_the_a_posteriori_excess_bounds_the_true_overestimate():
    x1, x2 = _vars(2)
    p = x2 + (x1 * -1.0 + x2 * (1.0 - x1 * x1)) * 0.2  # a van der Pol Euler step, x2+
    lo, hi = np.array([-2.0, -3.0]), np.array([2.0, 3.0])
    v = p(_grid(lo, hi, 801))
    for k in (1, 4, 32):
        enc = bernstein_enclosure(p, lo, hi, pieces=k)
        over = (v.min() - enc.lo) + (enc.hi - v.max())
        assert 0.0 <= over <= enc.excess + 1e-12
    # with the default pieces the enclosure exceeds the dense range by under 0.1 % of its width
    enc = bernstein_enclosure(p, lo, hi)
    assert (v.min() - enc.lo) + (enc.hi - v.max()) < 1e-3 * (v.max() - v.min())


def test_default_pieces_respect_the_coefficient_budget():
    for degrees in ([4], [4, 4], [3, 3, 3], [2, 2, 2, 2], [6, 6, 6, 6, 6]):
        k = default_pieces(degrees)
        per = int(np.prod([d + 1 for d in degrees]))
        assert 1 <= k <= 32 and (k == 1 or k ** len(degrees) * per <= MAX_COEFFICIENTS)


def test_bad_input_is_one_line():
    x = Poly.variable(2, 0)
    with pytest.raises(ValueError, match="lo <= hi with 2 components"):
        bernstein_enclosure(x, [1.0, 0.0], [0.0, 1.0])
    with pytest.raises(ValueError, match="lo <= hi with 2 components"):
        bernstein_enclosure(x, [0.0], [1.0])
