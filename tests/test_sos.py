"""The SOS layer (ccmpc.synthesis.sos) and its polynomial algebra (ccmpc.polynomial) against known
mathematics; each test can fail."""

from __future__ import annotations

import numpy as np
import pytest

from ccmpc.polynomial import BoxScaling, Poly, PolyMat, monomials
from ccmpc.synthesis.sos import SOSProgram

INFEASIBLE = ("infeasible", "infeasible_inaccurate")


def xy() -> tuple[Poly, Poly]:
    return Poly.variable(2, 0), Poly.variable(2, 1)


def certify(p: Poly | PolyMat, domain=(), basis: str = "full"):
    prog = SOSProgram()
    prog.add_sos(p, domain, name="p", basis=basis)
    return prog.solve()


def motzkin() -> Poly:
    x, y = xy()
    return x**4 * y**2 + x**2 * y**4 - 3 * x**2 * y**2 + 1


def test_monomials_count_and_order():
    e = monomials(2, 3)
    assert e.shape == (10, 2)
    assert e[:3].tolist() == [[0, 0], [1, 0], [0, 1]]
    assert len({tuple(r) for r in e}) == 10
    assert monomials(3, 2, min_degree=2).shape == (6, 3)


def test_sos_polynomial_is_certified():
    # Parrilo's example: 2x^4 + 2x^3y - x^2y^2 + 5y^4 is SOS
    x, y = xy()
    res = certify(2 * x**4 + 2 * x**3 * y - x**2 * y**2 + 5 * y**4)
    assert res.status == "optimal" and res.certified
    assert res.equality_residual < 1e-7
    assert res.slack["p"] < 1e-6


def test_motzkin_is_not_sos():
    res = certify(motzkin())
    assert res.status in INFEASIBLE
    assert not res.certified and res.theta is None


def test_motzkin_times_sum_of_squares_is_sos():
    x, y = xy()
    for basis in ("full", "newton"):
        res = certify((x**2 + y**2 + 1) * motzkin(), basis=basis)
        assert res.status == "optimal", basis


def test_quartic_global_minimum_by_sos():
    t = Poly.variable(1, 0)
    p = t**4 - 3 * t**2 + t + 2
    prog = SOSProgram()
    gamma = prog.new_scalar(1)
    prog.add_sos(p - gamma)
    prog.minimize(-1.0 * gamma)
    res = prog.solve()
    assert res.certified
    crit = np.roots([4.0, 0.0, -6.0, 1.0])
    crit = crit[np.abs(crit.imag) < 1e-9].real
    true_min = float(np.min(crit**4 - 3 * crit**2 + crit + 2))
    assert gamma.coefficients(res.theta)[0] == pytest.approx(true_min, abs=1e-5)


def test_putinar_interval_certificates():
    t = Poly.variable(1, 0)
    box = [1.0 - t**2]
    assert certify(1.0 - t**2, box).status == "optimal"
    res = certify(0.5 - t**2, box)  # negative at t = +-1
    assert res.status in INFEASIBLE


def test_matrix_sos_psd_and_not_psd():
    t = Poly.variable(1, 0)
    one = Poly.constant(1, 1.0)
    psd = PolyMat([[t**2 + 1, t], [t, one]])  # det = 1
    assert certify(psd).status == "optimal"
    indefinite = PolyMat([[one, t], [t, one]])  # det = 1 - t^2 < 0 for |t| > 1
    assert certify(indefinite).status in INFEASIBLE
    assert certify(indefinite, [0.25 - t**2]).status == "optimal"  # PSD on [-0.5, 0.5]
    assert certify(indefinite, [4.0 - t**2]).status in INFEASIBLE  # not PSD on [-2, 2]


def test_scaling_maps_polynomials_in_closed_form():
    box = BoxScaling((1.0,), (3.0,))  # z = 2 + s
    z = Poly.variable(1, 0)
    q = box.to_scaled(z**2)
    coef = {int(e[0]): c for e, c in zip(q.exps, q.c0, strict=True)}
    assert coef == pytest.approx({0: 4.0, 1: 4.0, 2: 1.0})
    back = box.to_unscaled(q)
    coef = {int(e[0]): c for e, c in zip(back.exps, back.c0, strict=True) if abs(c) > 1e-14}
    assert coef == pytest.approx({2: 1.0})
    g = box.scaled_box()[0]  # 1 - s^2 = (z - 1)(3 - z) / 1
    zs = np.linspace(1, 3, 7)
    assert g(((zs - 2.0) / 1.0)[:, None]) == pytest.approx((zs - 1) * (3 - zs))


def test_scaling_two_variables_evaluates_identically():
    rng = np.random.default_rng(0)
    box = BoxScaling((0.5, 2.0), (3.0, 7.0))
    p = Poly.from_terms(monomials(2, 4), rng.normal(size=15))
    q = box.to_scaled(p)
    S = rng.uniform(-1, 1, size=(50, 2))
    Z = box.center + box.half * S
    assert q(S) == pytest.approx(p(Z), rel=1e-10, abs=1e-10)


def test_parametric_arithmetic():
    prog = SOSProgram()
    a = prog.new_poly(monomials(1, 1))  # a0 + a1 t
    t = Poly.variable(1, 0)
    p = (a * (t + 1.0)).compose([2.0 * t])  # (a0 + 2 a1 t)(2 t + 1)
    theta = np.array([3.0, 5.0])
    ts = np.linspace(-1, 1, 5)
    assert p(ts[:, None], theta) == pytest.approx((3 + 10 * ts) * (2 * ts + 1))
    with pytest.raises(ValueError, match="not affine"):
        _ = a * a


def test_solver_exception_is_a_status():
    x, y = xy()
    prog = SOSProgram()
    prog.add_sos(x**2 + y**2)
    res = prog.solve({"max_iter": "many"})
    assert res.status == "solver_failed" and not res.certified
    assert res.message


def test_no_variables_constant_polynomials_and_an_lmi():
    """Zero variables: one monomial (the constant), substitution into none, an LMI as SOS."""
    assert monomials(0, 3).shape == (1, 0) and monomials(0, 2, min_degree=1).shape == (0, 0)
    c = Poly.constant(0, 2.5)
    p = c.compose([], nvars=2)
    assert p.nvars == 2 and p.degree == 0 and p(np.array([0.3, -0.7])) == 2.5
    with pytest.raises(ValueError, match="give nvars"):
        c.compose([])
    prog = SOSProgram()
    W = prog.new_symmetric(2, monomials(0, 0))
    A = np.array([[2.0, 1.0], [1.0, 2.0]])
    prog.add_sos(W - PolyMat.constant(0, A), name="lower")
    prog.minimize(W[0, 0] + W[1, 1])
    res = prog.solve()
    assert res.certified and res.size["gram_sizes"]["lower"] == {"sigma0": 2}
    np.testing.assert_allclose(W.value(res.theta)(np.zeros(0)), A, atol=1e-6)


# ---- exact differentiation (Poly.diff) and what is not a polynomial --------------------------
def test_diff_matches_closed_forms():
    x, y = Poly.variable(2, 0), Poly.variable(2, 1)
    p = x**3 * y**2 * 2.0 - x * y * 5.0 + y * 7.0 - 4.0
    X = np.random.default_rng(0).uniform(-2, 2, (50, 2))
    xs, ys = X[:, 0], X[:, 1]
    # d/dx = 6 x^2 y^2 - 5 y, d/dy = 4 x^3 y - 5 x + 7, d2/dxdy = 12 x^2 y - 5: one
    # evaluation of each side in double precision, so 1e-12 relative
    np.testing.assert_allclose(p.diff(0)(X), 6 * xs**2 * ys**2 - 5 * ys, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(p.diff(1)(X), 4 * xs**3 * ys - 5 * xs + 7, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(p.diff(0).diff(1)(X), p.diff(1).diff(0)(X), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(p.diff(0).diff(1)(X), 12 * xs**2 * ys - 5, rtol=1e-12, atol=1e-12)
    assert np.all(Poly.constant(2, 3.0).diff(0)(X) == 0.0)
    assert [g(X[:3]).tolist() for g in p.gradient()] == [p.diff(0)(X[:3]).tolist(),
                                                          p.diff(1)(X[:3]).tolist()]
    with pytest.raises(ValueError, match="variable 2 of 2"):
        p.diff(2)


def test_diff_matches_central_differences_of_random_polynomials():
    rng = np.random.default_rng(1)
    xs = [Poly.variable(3, i) for i in range(3)]
    p = Poly.constant(3, 0.5)
    for _ in range(12):
        e = rng.integers(0, 4, 3)
        term = Poly.constant(3, float(rng.normal()))
        for i, k in enumerate(e):
            term = term * xs[i] ** int(k)
        p = p + term
    X, h = rng.uniform(-1, 1, (20, 3)), 1e-5
    for i in range(3):
        step = np.zeros(3)
        step[i] = h
        fd = (p(X + step) - p(X - step)) / (2 * h)
        # central differences: truncation h^2 |p'''| / 6 ~ 1e-9, rounding eps |p| / h ~ 1e-10
        np.testing.assert_allclose(p.diff(i)(X), fd, rtol=1e-6, atol=1e-6)


def test_diff_of_a_parametric_polynomial():
    prog = SOSProgram()
    a = prog.new_poly(monomials(1, 2))  # a0 + a1 t + a2 t^2
    theta = np.array([3.0, 5.0, -2.0])
    ts = np.linspace(-1, 1, 7)[:, None]
    assert a.diff(0)(ts, theta) == pytest.approx(5.0 - 4.0 * ts[:, 0])


def test_non_polynomial_operations_raise_type_errors():
    x = Poly.variable(1, 0)
    for bad in (lambda: x / x, lambda: x**0.5, lambda: x**-1, lambda: np.sqrt(x),
                lambda: np.exp(x), lambda: x > 0, lambda: 1.0 / x):
        with pytest.raises(TypeError):
            bad()
    assert (x / 2.0)(np.array([[3.0]])) == pytest.approx([1.5])
    assert (x**2.0)(np.array([[3.0]])) == pytest.approx([9.0])  # an integral float power
    assert (np.float64(2.0) * x - 1)(np.array([[3.0]])) == pytest.approx([5.0])
    with pytest.raises(ZeroDivisionError):
        _ = x / 0.0


def test_format_writes_the_polynomial():
    x, y = Poly.variable(2, 0), Poly.variable(2, 1)
    assert (x * -1.0 + y**2 * 0.5 + 3.0).format(["x1", "x2"]) == "3 - 1 x1 + 0.5 x2^2"
    assert Poly.constant(2, 0.0).format(["x1", "x2"]) == "0"
