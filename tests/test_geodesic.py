"""Tests of ccmpc.geodesic against independent truth (closed forms, quadrature, bounds)."""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.polynomial import polynomial as npoly
from scipy.integrate import quad
from shear_metric import jac_phi, metric_shear, phi

from ccmpc.geodesic import (
    DEFAULT_DEGREE,
    BoxGeodesicSolver,
    GeodesicResult,
    GeodesicSolver,
    MultiStartDistance,
    assemble_path,
    cgl_nodes,
    clenshaw_curtis_weights,
    differentiation_matrix,
    energy,
    interpolation_matrix,
    make_geodesic_solver,
    quadrature_rule,
)

LOW, HIGH = 0.5, 10.0  # tank-level box (cm)

# --- test metrics ----------------------------------------------------------------------------
P = np.array([[2.0, 0.6], [0.6, 1.0]])


def metric_const(x):
    return ca.DM(P)


def W_rational(x2: float) -> np.ndarray:
    return np.array([[1.0 + 0.5 * x2, 0.3], [0.3, 1.0 + 0.1 * x2**2]])


def metric_rational(x):
    """M = W(x2)^{-1}, W an SPD polynomial matrix (the shape of an SOS metric)."""
    w11 = 1.0 + 0.5 * x[1]
    w22 = 1.0 + 0.1 * x[1] ** 2
    return ca.vertcat(ca.horzcat(w22, -0.3), ca.horzcat(-0.3, w11)) / (w11 * w22 - 0.09)


def rational_numpy(x: np.ndarray) -> np.ndarray:
    return np.linalg.inv(W_rational(x[1]))


def segment_length(x: np.ndarray, y: np.ndarray) -> float:
    """Length of the straight segment in the rational metric, by adaptive quadrature."""
    dx = y - x
    value, _ = quad(
        lambda s: math.sqrt(dx @ rational_numpy(x + s * dx) @ dx), 0, 1, epsabs=1e-12, epsrel=1e-12
    )
    return value


@pytest.fixture(scope="module")
def shear_solver() -> GeodesicSolver:
    return GeodesicSolver(metric_shear, 2)


@pytest.fixture(scope="module")
def rational_solver() -> GeodesicSolver:
    return GeodesicSolver(metric_rational, 2)


def box_points(count: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).uniform(LOW, HIGH, size=(count, 2))


# --- spectral helpers ------------------------------------------------------------------------
@pytest.mark.parametrize("D", [1, 2, 3, 4, 7, 8, 12, 16])
def test_cgl_nodes(D: int) -> None:
    s = cgl_nodes(D)
    assert s.shape == (D + 1,)
    assert s[0] == 0.0 and s[-1] == 1.0
    assert np.all(np.diff(s) > 0)
    np.testing.assert_allclose(s + s[::-1], 1.0, atol=1e-15)
    np.testing.assert_allclose(s, (1 - np.cos(np.pi * np.arange(D + 1) / D)) / 2, atol=1e-15)


@pytest.mark.parametrize("D", [1, 2, 3, 4, 5, 8, 11, 16])
def test_clenshaw_curtis_exact_to_degree_D(D: int) -> None:
    s, w = cgl_nodes(D), clenshaw_curtis_weights(D)
    assert np.all(w > 0)
    assert math.isclose(w.sum(), 1.0, rel_tol=1e-14)
    for p in range(D + 1):
        assert w @ s**p == pytest.approx(1.0 / (p + 1), rel=1e-13, abs=1e-15)
    # A random polynomial of degree D against its exact antiderivative.
    coef = np.random.default_rng(D).normal(size=D + 1)
    exact = npoly.polyval(1.0, npoly.polyint(coef)) - npoly.polyval(0.0, npoly.polyint(coef))
    assert w @ npoly.polyval(s, coef) == pytest.approx(exact, rel=1e-12, abs=1e-13)


def test_clenshaw_curtis_not_exact_beyond_degree() -> None:
    """Guards the exactness test: degree D + 2 (D even) is not integrated exactly."""
    D = 6
    s, w = cgl_nodes(D), clenshaw_curtis_weights(D)
    assert abs(w @ s ** (D + 2) - 1.0 / (D + 3)) > 1e-6


@pytest.mark.parametrize("D", [1, 2, 3, 6, 9, 16])
def test_differentiation_matrix_exact_for_degree_D(D: int) -> None:
    s, Dm = cgl_nodes(D), differentiation_matrix(D)
    rng = np.random.default_rng(100 + D)
    for deg in range(D + 1):
        coef = rng.normal(size=deg + 1)
        np.testing.assert_allclose(
            Dm @ npoly.polyval(s, coef),
            npoly.polyval(s, npoly.polyder(coef)),
            rtol=1e-10,
            atol=1e-10 * D**2,
        )
    # rows of |Dm| sum to 2 D^2 (512 at D = 16) and cancel to 0 (the negative-sum diagonal):
    # a dot product's rounding bound (D + 1) eps 2 D^2, whatever BLAS's summation order
    bound = (D + 1) * np.finfo(float).eps * 2 * D**2
    np.testing.assert_allclose(Dm @ np.ones(D + 1), 0.0, atol=bound)


@pytest.mark.parametrize("D", [2, 5, 8])
def test_interpolation_matrix_exact_for_degree_D(D: int) -> None:
    coef = np.random.default_rng(D).normal(size=D + 1)
    t = np.linspace(0.0, 1.0, 23)
    P_int = interpolation_matrix(D, t)
    np.testing.assert_allclose(
        P_int @ npoly.polyval(cgl_nodes(D), coef), npoly.polyval(t, coef), atol=1e-12
    )
    np.testing.assert_allclose(interpolation_matrix(D, cgl_nodes(D)), np.eye(D + 1), atol=1e-14)


def test_quadrature_rule_shapes_and_validation() -> None:
    t, w, Pq, PD = quadrature_rule(6)
    assert t.shape == (11,) and w.shape == (11,) and Pq.shape == (11, 7) and PD.shape == (11, 7)
    t, w, Pq, PD = quadrature_rule(6, 6)
    np.testing.assert_array_equal(Pq, np.eye(7))
    with pytest.raises(ValueError, match="quadrature_degree"):
        quadrature_rule(6, 5)
    with pytest.raises(ValueError, match="degree"):
        cgl_nodes(0)


def test_energy_helper_on_sx_mx_and_numbers() -> None:
    """energy() gives the same value for numeric, SX and MX node values."""
    D = 5
    C = np.column_stack([np.linspace(1, 4, D + 1) ** 1.5, np.linspace(2, 9, D + 1)])
    value = energy(metric_rational, C)
    Csx = ca.SX.sym("C", D + 1, 2)
    Cmx = ca.MX.sym("C", D + 1, 2)
    f_sx = ca.Function("f", [Csx], [energy(metric_rational, Csx)])
    f_mx = ca.Function("f", [Cmx], [energy(metric_rational, Cmx)])
    assert isinstance(value, float)
    assert float(f_sx(C)) == pytest.approx(value, rel=1e-13)
    assert float(f_mx(C)) == pytest.approx(value, rel=1e-13)
    # Constant metric, straight line: E = |x - y|_P^2 exactly (any quadrature degree).
    s = cgl_nodes(D)[:, None]
    x, y = np.array([1.0, 2.0]), np.array([4.0, -1.0])
    line = (1 - s) * x + s * y
    for K in (D, 2 * D):
        # gamma' = Dm @ line cancels rows of |Dm| summing to 2 D^2 = 50 against |x| <= 4 to
        # |y - x| = 4.2: condition ~ 50, so 1e-12 (~ 100 cond eps), not a BLAS's last bits
        assert energy(metric_const, line, K) == pytest.approx((x - y) @ P @ (x - y), rel=1e-12)
    assemble = assemble_path(ca.SX.sym("x", 2), ca.SX.sym("Z", D - 1, 2), ca.SX.sym("y", 2))
    assert assemble.shape == (D + 1, 2)


# --- distances against closed forms ----------------------------------------------------------
def test_constant_metric_closed_form() -> None:
    solver = GeodesicSolver(metric_const, 2)
    pts = box_points(40, seed=1)
    for x, y in zip(pts[::2], pts[1::2], strict=True):
        exact = math.sqrt((x - y) @ P @ (x - y))
        r = solver.solve(x, y)
        assert r.converged
        assert r.distance == pytest.approx(exact, rel=1e-12)
        # The geodesic of a constant metric is the straight line.
        np.testing.assert_allclose(r.path, (1 - r.s[:, None]) * x + r.s[:, None] * y, atol=1e-10)


def test_shear_metric_closed_form_default_degree(shear_solver: GeodesicSolver) -> None:
    assert shear_solver.degree == DEFAULT_DEGREE
    pts = box_points(60, seed=2)
    errors = []
    for x, y in zip(pts[::2], pts[1::2], strict=True):
        r = shear_solver.solve(x, y)
        exact = float(np.linalg.norm(phi(x) - phi(y)))
        assert r.converged
        errors.append(abs(r.distance - exact) / exact)
        # The nodes lie on the true (constant-speed) geodesic phi^{-1}(straight line).
        image = np.array([phi(p) for p in r.path])
        line = (1 - r.s[:, None]) * phi(x) + r.s[:, None] * phi(y)
        assert np.abs(image - line).max() <= 1e-5 * exact
    assert max(errors) <= 1e-6


def test_shear_metric_low_degree_is_inaccurate() -> None:
    """Guards the accuracy test: the metric is curved enough that D = 3 is visibly wrong."""
    solver = GeodesicSolver(metric_shear, 2, degree=3)
    x, y = np.array([1.0, 9.5]), np.array([9.0, 0.7])
    exact = float(np.linalg.norm(phi(x) - phi(y)))
    assert abs(solver.distance(x, y) - exact) / exact > 1e-5


def test_energy_is_distance_squared_and_fields(shear_solver: GeodesicSolver) -> None:
    x, y = np.array([2.0, 3.0]), np.array([8.0, 9.0])
    r = shear_solver.solve(x, y)
    assert isinstance(r, GeodesicResult)
    assert r.energy == pytest.approx(r.distance**2, rel=1e-14)
    assert r.path.shape == (DEFAULT_DEGREE + 1, 2) and r.s.shape == (DEFAULT_DEGREE + 1,)
    np.testing.assert_array_equal(r.path[0], x)
    np.testing.assert_array_equal(r.path[-1], y)
    assert r.gradient_norm <= 1e-8 and r.iterations >= 1
    assert shear_solver.distance(x, y) == pytest.approx(r.distance, rel=1e-12)
    # The solver's path is a stationary point of the public energy() expression (KKT).
    D = shear_solver.degree
    Z = ca.SX.sym("Z", D - 1, 2)
    E = energy(metric_shear, assemble_path(x, Z, y))
    grad = ca.Function("g", [Z], [ca.gradient(E, Z)])(r.path[1:-1])
    assert np.abs(np.asarray(grad)).max() <= 1e-8
    assert float(ca.Function("E", [Z], [E])(r.path[1:-1])) == pytest.approx(r.energy, rel=1e-12)


# --- a rational (SOS-shaped) metric: metric-space axioms and bounds --------------------------
def test_rational_symmetry_triangle_and_bounds(rational_solver: GeodesicSolver) -> None:
    x2_grid = np.linspace(0.0, 12.0, 241)
    lam_min = min(1.0 / np.linalg.eigvalsh(W_rational(v)).max() for v in x2_grid)
    pts = box_points(36, seed=3)
    for x, y, z in zip(pts[0::3], pts[1::3], pts[2::3], strict=True):
        r_xy = rational_solver.solve(x, y)
        d_xy = r_xy.distance
        d_yx = rational_solver.distance(y, x)
        d_xz = rational_solver.distance(x, z)
        d_yz = rational_solver.distance(y, z)
        assert r_xy.converged
        assert d_xy == pytest.approx(d_yx, rel=1e-9)
        assert d_xz <= d_xy + d_yz + 1e-9 * d_xz
        # Lower bound: the (densely sampled) geodesic stays in x2 in [0, 12].
        dense = interpolation_matrix(rational_solver.degree, np.linspace(0, 1, 101)) @ r_xy.path
        assert dense[:, 1].min() >= 0.0 and dense[:, 1].max() <= 12.0
        assert d_xy >= math.sqrt(lam_min) * np.linalg.norm(x - y) * (1 - 1e-12)
        # Upper bound: length of the straight segment, by adaptive quadrature (independent).
        seg = segment_length(x, y)
        assert d_xy <= seg * (1 + 1e-9)


@settings(max_examples=25, deadline=None, derandomize=True)
@given(st.lists(st.floats(LOW, HIGH), min_size=6, max_size=6))
def test_rational_triangle_inequality_property(
    rational_solver: GeodesicSolver, coords: list[float]
) -> None:
    x, y, z = np.reshape(coords, (3, 2))
    d = rational_solver.distance
    assert d(x, z) <= d(x, y) + d(y, z) + 1e-9 * (1 + d(x, z))
    assert d(x, y) == pytest.approx(d(y, x), rel=1e-9, abs=1e-12)


# --- warm start, degenerate and invalid input ------------------------------------------------
def test_warm_start_equals_cold_start() -> None:
    warm = GeodesicSolver(metric_shear, 2)
    cold = GeodesicSolver(metric_shear, 2)
    rng = np.random.default_rng(4)
    x, y = np.array([2.0, 8.0]), np.array([9.0, 1.0])
    for _ in range(15):  # a slowly moving pair, as in closed loop, plus some jumps
        x = np.clip(x + rng.normal(scale=0.3, size=2), LOW, HIGH)
        y = np.clip(y + rng.normal(scale=0.3, size=2), LOW, HIGH)
        rw = warm.solve(x, y)
        rc = cold.solve(x, y, warm_start=False)
        assert rw.converged and rc.converged
        assert rw.distance == pytest.approx(rc.distance, rel=1e-11)
        np.testing.assert_allclose(rw.path, rc.path, atol=1e-7)
    far = warm.solve(np.array([9.5, 0.6]), np.array([0.6, 9.5]))
    assert far.distance == pytest.approx(
        cold.distance(np.array([9.5, 0.6]), np.array([0.6, 9.5]), warm_start=False), rel=1e-11
    )


def test_equal_and_nearly_equal_endpoints(shear_solver: GeodesicSolver) -> None:
    x = np.array([3.0, 4.0])
    r = shear_solver.solve(x, x.copy())
    assert r.distance == 0.0 and r.energy == 0.0 and r.converged
    assert np.all(np.isfinite(r.path))
    np.testing.assert_array_equal(r.path, np.tile(x, (DEFAULT_DEGREE + 1, 1)))
    y = x + np.array([1e-9, -2e-9])
    d = shear_solver.distance(x, y)
    c = ca.SX.sym("c", 2)
    Mx = np.array(ca.Function("M", [c], [metric_shear(c)])(x))
    assert d == pytest.approx(math.sqrt((y - x) @ Mx @ (y - x)), rel=1e-6)
    assert shear_solver.distance(np.array([[3.0], [4.0]]), x) == 0.0  # (n, 1) accepted


@pytest.mark.parametrize(
    "bad",
    [
        np.array([1.0, 2.0, 3.0]),
        np.array([[1.0, 2.0]]),
        np.array([1.0, np.nan]),
        np.array([np.inf, 1.0]),
        "ab",
        [1.0],
    ],
)
def test_invalid_points_raise(shear_solver: GeodesicSolver, bad) -> None:
    with pytest.raises(ValueError):
        shear_solver.solve(bad, np.array([1.0, 1.0]))
    with pytest.raises(ValueError):
        shear_solver.distance(np.array([1.0, 1.0]), bad)


def test_invalid_construction_raises() -> None:
    with pytest.raises(ValueError, match="degree"):
        GeodesicSolver(metric_const, 2, degree=1)
    with pytest.raises(ValueError, match="n must"):
        GeodesicSolver(metric_const, 0)
    with pytest.raises(ValueError, match="tol"):
        GeodesicSolver(metric_const, 2, tol=-1.0)
    with pytest.raises(ValueError, match="3 x 3"):
        GeodesicSolver(metric_const, 3)


def test_non_convergence_is_reported_not_raised() -> None:
    solver = GeodesicSolver(metric_shear, 2, max_iter=1, tol=1e-14)
    r = solver.solve(np.array([1.0, 9.5]), np.array([9.0, 0.7]))
    assert not r.converged and r.iterations == 1
    assert np.isfinite(r.distance) and r.gradient_norm > 0


# --- the box solver and multi-start ----------------------------------------------------------
REGION = [[LOW, HIGH], [LOW, HIGH]]


def metric_bowl(x):
    """M = I / (1 + x2^2): travel is cheap at large x2, so free geodesics bulge upwards."""
    return ca.DM.eye(2) / (1 + x[1] ** 2)


def test_box_geodesic_equals_free_one_inside_and_stays_in_the_region() -> None:
    box = BoxGeodesicSolver(metric_rational, 2, 8, REGION)
    free = GeodesicSolver(metric_rational, 2, degree=8)
    rng = np.random.default_rng(2)
    for _ in range(5):
        x, y = rng.uniform(LOW, HIGH, 2), rng.uniform(LOW, HIGH, 2)
        rf, rb = free.solve(x, y, warm_start=False), box.solve(x, y, warm_start=False)
        assert rb.converged
        if np.all((rf.path >= LOW) & (rf.path <= HIGH)):
            assert rb.distance == pytest.approx(rf.distance, rel=1e-9)
        assert rb.distance >= rf.distance * (1 - 1e-12)
    # a metric whose free geodesics leave the region: the box keeps the path inside (close to
    # the hyperbolic half plane, whose geodesics are semicircles about x2 = 0: here of radius
    # ~10.6 through the two points)
    x, y = np.array([0.5, 9.5]), np.array([10.0, 9.5])
    rf = GeodesicSolver(metric_bowl, 2, degree=8).solve(x, y)
    rb = BoxGeodesicSolver(metric_bowl, 2, 8, REGION).solve(x, y)
    assert rf.path[:, 1].max() > 10.3  # the free path bulges out of the region
    assert rb.converged and rb.path[:, 1].max() <= HIGH + 1e-12
    assert rb.distance > rf.distance
    assert rb.distance <= 9.5 / math.sqrt(1 + 9.5**2)  # no longer than the segment x2 = 9.5
    # an endpoint outside the region widens the box to it
    rb2 = BoxGeodesicSolver(metric_bowl, 2, 8, REGION).solve(np.array([5.0, 12.0]), y)
    assert rb2.converged and rb2.path[:, 1].max() <= 12.0 + 1e-12
    with pytest.raises(ValueError, match="box must be 2 intervals"):
        BoxGeodesicSolver(metric_bowl, 2, 8, [[1.0, 0.0], [0.0, 1.0]])


def test_warm_start_api_shifts_the_last_path() -> None:
    solver = GeodesicSolver(metric_rational, 2, degree=6)
    x, y = np.array([1.0, 2.0]), np.array([8.0, 7.0])
    assert solver.warm_interior(x, y) is None
    # (1 - s) x + s y against x + s (y - x): elementwise, each within 2 ulps of the line
    np.testing.assert_allclose(solver.line_interior(x, y)[0],
                               x + solver.interior_s[0, 0] * (y - x), rtol=1e-15)
    r = solver.solve(x, y)
    np.testing.assert_array_equal(solver.warm_interior(x, y), r.path[1:-1])
    x2, y2 = x + 0.5, y - 0.25
    np.testing.assert_array_equal(solver.warm_interior(x2, y2),
                                  solver.shifted_interior(r.path, x2, y2))
    solver.reset()
    solver.set_warm(r)
    np.testing.assert_array_equal(solver.warm_interior(x, y), r.path[1:-1])


def test_multistart_distance_never_worse_than_one_start() -> None:
    metric = SimpleNamespace(M_casadi=metric_rational)
    assert isinstance(make_geodesic_solver(metric, 2, 8, REGION), BoxGeodesicSolver)
    assert type(make_geodesic_solver(metric, 2, 8, None)) is GeodesicSolver
    pts = box_points(12, seed=7)
    for box in (REGION, None):
        multi = MultiStartDistance(metric, 2, 8, box)
        single = make_geodesic_solver(metric, 2, 8, box)
        for x, y in zip(pts[::2], pts[1::2], strict=True):
            rm = multi.fresh(x, y)
            assert rm.converged
            assert rm.energy <= single.solve(x, y, warm_start=False).energy * (1 + 1e-12)
            rf = multi.follow(x + 0.01, y)  # continuation from the fresh path
            assert rf.converged
        # with a box: line + 2 L-shaped starts, + the shifted last path once there is one
        assert multi.n_solves == (3 + 5 * 4 if box is not None else 6 * 2) + 6


# --- the squared distance as an implicit function ----------------------------------------
def _shear_D_derivatives(x: np.ndarray, y: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Closed form ``D = |phi(x) - phi(y)|^2``, ``grad D = 2 J^T r`` and, with the second
    derivatives of ``phi`` by central differences of its Jacobian, ``hess D``."""
    r = phi(x) - phi(y)
    J = jac_phi(x)
    h = 1e-6
    d2 = np.zeros((2, 2, 2))  # d2[k] = hess phi_k
    for a in range(2):
        e = np.zeros(2)
        e[a] = h
        d2[:, :, a] = (jac_phi(x + e) - jac_phi(x - e)) / (2 * h)
    H = 2 * J.T @ J + 2 * np.einsum("k,kij->ij", r, d2)
    return float(r @ r), 2 * J.T @ r, H


def test_squared_distance_closed_form_value_gradient_hessian() -> None:
    """Free paths under the shear metric: D, its first variation and its implicit-function
    Hessian against the closed form, for a batch of start points."""
    from ccmpc.geodesic import SquaredDistance

    sd = SquaredDistance(metric_shear, 2, 8, None)
    pts = box_points(24, seed=7)
    X, y = pts[:12], pts[12]
    r = sd.solve(X, y, starts=3)
    assert r.converged.all()
    for b, x in enumerate(X):
        D, g, H = _shear_D_derivatives(x, y)
        assert r.value[b] == pytest.approx(D, rel=1e-6)
        np.testing.assert_allclose(r.grad[b], g, rtol=1e-5, atol=1e-6 * max(1.0, D))
        np.testing.assert_allclose(r.hess[b], H, rtol=1e-4, atol=1e-4)
    # warm-started solves (continuation) give the same values
    r2 = sd.solve(X + 1e-3, y, warm=r.paths, warm_fixed=r.fixed)
    for b, x in enumerate(X + 1e-3):
        assert r2.value[b] == pytest.approx(_shear_D_derivatives(x, y)[0], rel=1e-6)


def test_squared_distance_in_a_box_against_projected_newton_and_differences() -> None:
    """Region-boxed paths (some geodesics run along the box): D equals the independent
    projected-Newton multi-start (BoxGeodesicSolver), and the gradient and Hessian equal
    central differences of D itself."""
    from ccmpc.geodesic import MultiStartDistance, SquaredDistance

    # the free geodesics to y dip to x2 = -0.09 and -0.11: the box cuts them (and the third
    # start point lies outside it: the box widens to it)
    box = np.array([[-3.5, 3.5], [-0.06, 0.35]])
    sd = SquaredDistance(metric_shear, 2, 6, box)
    ref = MultiStartDistance(SimpleNamespace(M_casadi=metric_shear), 2, 6, box)
    X = np.array([[-3.0, 0.0], [-2.5, 0.3], [-3.0, -0.3], [2.8, 0.1], [-1.0, 0.0], [0.5, 0.2]])
    y = np.array([3.0, 0.0])
    r = sd.solve(X, y, starts=3)
    assert r.converged.all()
    assert (r.fixed > 0).any()  # the box is active somewhere
    for b in range(len(X)):
        assert r.value[b] == pytest.approx(ref.fresh(X[b], y).energy, rel=1e-9, abs=1e-12)
    h = 1e-5
    for b in range(len(X)):
        for a in range(2):
            e = np.zeros(2)
            e[a] = h
            p = sd.solve(X[b:b + 1] + e, y, warm=r.paths[b:b + 1], warm_fixed=r.fixed[b:b + 1])
            m = sd.solve(X[b:b + 1] - e, y, warm=r.paths[b:b + 1], warm_fixed=r.fixed[b:b + 1])
            assert r.grad[b, a] == pytest.approx((p.value[0] - m.value[0]) / (2 * h), abs=1e-6)
            np.testing.assert_allclose(r.hess[b, :, a], (p.grad[0] - m.grad[0]) / (2 * h),
                                       atol=1e-4)


def test_squared_distance_compiled_equals_virtual_machine() -> None:
    from ccmpc.geodesic import SquaredDistance

    pts = box_points(10, seed=9)
    a = SquaredDistance(metric_shear, 2, 5, None, compile=True).solve(pts[:5], pts[5], starts=2)
    b = SquaredDistance(metric_shear, 2, 5, None, compile=False).solve(pts[:5], pts[5], starts=2)
    np.testing.assert_allclose(a.value, b.value, rtol=1e-12)
    np.testing.assert_allclose(a.hess, b.hess, rtol=1e-8, atol=1e-10)


def test_box_solver_stops_at_rounding_level_on_a_stiff_metric():
    """The CSTR's metric (cond M up to 4400, T in kelvin beside c_A in mol/L): the gradient of
    the discrete energy can stall just above the tolerance; the box solver stops once its
    Newton decrement is at rounding level. Every start of the multi-start converges in a few
    iterations (before, some ran all 60 with 40 halvings each), and the distance is the one of
    an independent solve at a higher degree to its discretisation error."""
    from pathlib import Path

    from ccmpc import processes
    from ccmpc.geodesic import BoxGeodesicSolver, MultiStartDistance, multistart_solve
    from ccmpc.study import config as cc
    from ccmpc.synthesis import dccm
    from ccmpc.synthesis.metric import Metric

    cfg = cc.load(Path(__file__).resolve().parent.parent / "config" / "cstr.yaml")
    model = processes.process_from(cfg, "mpc")
    doc = dccm.synthesise(model, 0.025, 0.05, cfg["region"], cfg["synthesis"],
                          bounds=cfg["bounds"], plant=cfg["plant"])
    met = Metric(doc, "<cstr>")
    region = np.asarray(cfg["region"]["x"], float)
    solver = BoxGeodesicSolver(met.M_casadi, 2, 8, region)
    fine = MultiStartDistance(met, 2, 14, region)
    rng = np.random.default_rng(4)
    x_star = np.array([0.75, 335.26774206])
    iters = []
    for _ in range(25):
        x = np.clip(x_star + rng.normal(size=2) * [0.02, 0.6], region[:, 0], region[:, 1])
        for z0 in [solver.line_interior(x, x_star)] + [solver.corner_start(x, x_star, a)
                                                        for a in range(2)]:
            r = solver.solve(x, x_star, init=z0)
            assert r.converged
            iters.append(r.iterations)
        best = multistart_solve(solver, x, x_star)
        assert best.distance == pytest.approx(fine.distance(x, x_star), rel=1e-5)
    assert max(iters) <= 20 and np.mean(iters) <= 6


@pytest.mark.parametrize("boxed", [False, True])
def test_the_compiled_newton_run_calls_its_iteration_with_the_inlined_results(boxed):
    """The batched Newton run calls the Newton iteration twice as a function (the generated C
    holds it once) and takes the box and ``tol`` as an input (one library for every box);
    inlined into one SX expression with the box and ``tol`` built in as numbers (as the run
    was built before) it gives the same outputs, bit for bit, on random warm starts, fixed
    nodes and endpoints."""
    from ccmpc.geodesic import implicit as im
    from ccmpc.geodesic.discretisation import cgl_nodes

    n, D, tol = 2, 6, 1e-10
    box = np.array([[-2.0, 3.0], [-1.0, 2.5]])
    it, _ = im._newton_iteration(metric_shear, n, D)
    run = im._newton_run(it, n, D, boxed)
    N = (D - 1) * n
    X = [ca.SX.sym(f"a{i}", k) for i, k in enumerate((n, N, n, N, n, n))]
    lo, hi = np.tile(box[:, 0], D - 1), np.tile(box[:, 1], D - 1)
    start = im._run_start(n, D, boxed).call([*X, *([ca.SX(lo), ca.SX(hi)] if boxed else [])])
    first = it.call([X[0], start[0], X[2], X[3]])
    z1 = start[0] + first[2]
    out = it.call([X[0], z1, X[2], X[3]])
    test = im._run_test(N, boxed).call(
        [z1, first[0], first[3], out[0], out[1], out[3], X[3], ca.SX(tol), *start[1:]])
    inlined = ca.Function("inlined", X, [z1, out[0], out[1], *test[:2], out[4], out[5],
                                         test[2]])
    settings = np.concatenate([lo, hi, [tol]] if boxed else [[tol]])
    rng = np.random.default_rng(3)
    s = np.repeat(cgl_nodes(D)[1:-1], n)
    for _ in range(50):
        x, y = rng.uniform(-1.5, 2.0, n), rng.uniform(-0.5, 2.0, n)
        z = np.tile(x, D - 1) * (1 - s) + np.tile(y, D - 1) * s + rng.normal(0, 0.3, N)
        args = [x, z, y, (rng.uniform(size=N) < 0.2).astype(float),
                x + rng.normal(0, 0.1, n), y + rng.normal(0, 0.1, n)]
        for a, b in zip(run.call([*args, settings]), inlined.call(args), strict=True):
            assert np.array_equal(np.array(a), np.array(b), equal_nan=True)


def test_one_compiled_newton_run_for_every_box_and_tolerance(tmp_path, monkeypatch):
    """Distances of one metric in two boxes with two tolerances load one compiled Newton run
    (the box and ``tol`` are its inputs), and each gives the distance of CasADi's virtual
    machine in its own box (the tolerances of the compiled-versus-VM tests)."""
    from ccmpc.geodesic import SquaredDistance

    monkeypatch.setenv("CCMPC_CACHE_DIR", str(tmp_path / "cache"))
    boxes = [np.array([[-2.0, 3.0], [-1.0, 2.5]]), np.array([[-0.5, 1.5], [0.2, 1.0]])]
    X, y = np.array([[0.4, 0.9], [1.2, 0.25], [-0.3, 0.6]]), np.array([1.1, 0.3])
    for box, tol in zip(boxes, (1e-10, 1e-8), strict=True):
        fast = SquaredDistance(metric_shear, 2, 6, box, tol=tol, compile=True)
        vm = SquaredDistance(metric_shear, 2, 6, box, tol=tol, compile=False)
        r, ref = fast.solve(X, y, starts=2), vm.solve(X, y, starts=2)
        assert r.converged.all() and ref.converged.all()
        np.testing.assert_allclose(r.value, ref.value, rtol=1e-12)
        np.testing.assert_allclose(r.paths, ref.paths, rtol=1e-9, atol=1e-12)
    runs = list((tmp_path / "cache").glob("ccmpc_geodesic_run*.so"))
    assert len(runs) == 1, runs


def test_metrics_of_one_shape_share_one_compiled_distance(paper_metrics, tmp_path,
                                                          monkeypatch) -> None:
    """The tanks' tau = 1 and tau = 10 metrics (one shape of ``W``, other numbers): with their
    numbers an input (``Metric.W_coefficients``), both distances load the same three compiled
    libraries, and each gives the distance of CasADi's virtual machine with the numbers built
    in (the same operations; the tolerances of the compiled-versus-VM test above)."""
    from ccmpc import codegen
    from ccmpc.geodesic import SquaredDistance

    monkeypatch.setenv("CCMPC_CACHE_DIR", str(tmp_path / "cache"))
    a, b = paper_metrics[(1.0, 0.3)], paper_metrics[(10.0, 0.3)]
    (shape_a, ca_), (shape_b, cb) = a.W_coefficients(), b.W_coefficients()
    assert shape_a == shape_b and not np.array_equal(ca_, cb)
    # the vector is W's numbers: W(x) from it (CasADi) is the artifact's W(x) (NumPy)
    x = ca.SX.sym("x", 2)
    for met, coef in ((a, ca_), (b, cb)):
        W = ca.Function("W", [x], [met.W_casadi(x, ca.DM(coef))])
        for pt in ([12.0, 9.0], [3.0, 17.0]):
            np.testing.assert_allclose(np.array(W(pt)), met.W(np.array(pt)), rtol=1e-15)
    box = np.array([[0.5, 25.0], [0.5, 25.0]])
    rng = np.random.default_rng(11)
    X, y = rng.uniform(2.0, 20.0, (4, 2)), np.array([7.5, 7.5])
    with codegen.recording() as record:
        shared = [SquaredDistance(m.M_casadi, 2, 4, box, coefficients=m.W_coefficients())
                  for m in (a, b)]
    assert sorted(p.name.split("-")[0] for p in (tmp_path / "cache").glob("*.so")) == [
        "ccmpc_energy_point", "ccmpc_geodesic_energy", "ccmpc_geodesic_run"]
    assert len(record) == 6 and all(r["compiled"] for r in record)  # recorded for each metric
    for met, sd in zip((a, b), shared, strict=True):
        vm = SquaredDistance(met.M_casadi, 2, 4, box, compile=False)
        r, ref = sd.solve(X, y, starts=2), vm.solve(X, y, starts=2)
        assert r.converged.all() and ref.converged.all()
        np.testing.assert_allclose(r.value, ref.value, rtol=1e-12)
        np.testing.assert_allclose(r.grad, ref.grad, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(r.hess, ref.hess, rtol=1e-8, atol=1e-10)


def test_the_independent_distance_compiled_with_the_metrics_numbers_an_input(
        paper_metrics, tmp_path, monkeypatch) -> None:
    """The plan check's multi-start distance (``MultiStartDistance``, the box solver's
    pointwise integrand mapped over the quadrature nodes) compiled with the metric's numbers an
    input: the tanks' tau = 1 and tau = 10 metrics load the same two libraries, and each gives
    the virtual machine's distance with the numbers built in (the same operations: to rounding,
    the tolerance of the compiled-versus-VM tests) and the same path."""
    from ccmpc.geodesic import MultiStartDistance

    monkeypatch.setenv("CCMPC_CACHE_DIR", str(tmp_path / "cache"))
    box = np.array([[0.5, 25.0], [0.5, 25.0]])
    rng = np.random.default_rng(12)
    pairs = [(rng.uniform(2.0, 20.0, 2), rng.uniform(2.0, 20.0, 2)) for _ in range(6)]
    for met in (paper_metrics[(1.0, 0.3)], paper_metrics[(10.0, 0.3)]):
        fast = MultiStartDistance(met, 2, 10, box, compile=True)
        vm = MultiStartDistance(met, 2, 10, box)
        for x, y in pairs:
            a, b = fast.fresh(x, y), vm.fresh(x, y)
            assert a.converged and b.converged
            assert a.distance == pytest.approx(b.distance, rel=1e-12)
            np.testing.assert_allclose(a.path, b.path, rtol=1e-9, atol=1e-12)
    K1 = fast._follow.quadrature_degree + 1
    libs = sorted(p.name.split("-")[0] for p in (tmp_path / "cache").glob("*.so"))
    assert libs == [f"ccmpc_geodesic_point_{K1}", f"ccmpc_geodesic_point_energy_{K1}"], libs


def test_a_constant_metric_keeps_its_numbers_built_in(paper_metrics) -> None:
    """``W`` without a state (as the quadruple tank's): no shape to share, its numbers folded
    into the compiled code (an inverse computed once, not at every quadrature node)."""
    import json

    from ccmpc.synthesis.metric import Metric

    doc = json.loads(Path(paper_metrics[(1.0, 0.3)].source).read_text())
    doc["W"] = {"variables": [], "terms": [{"exponent": [],
                                            "coefficient": [[2.0, 0.5], [0.5, 1.0]]}]}
    assert Metric.from_dict(doc).W_coefficients() is None


def test_only_a_plain_metric_shares_its_compiled_distance(paper_metrics) -> None:
    """A wrapper that forwards ``W_coefficients`` to the metric it wraps (tests/broken_metric:
    ``M' = S^-T M S^-1``) must not be given the wrapped metric's shared functions: the MPC and the
    verification ask only a :class:`Metric` whose ``M`` is ``W^-1`` for its numbers
    (``shared_coefficients``), and the functions of one
    shape are kept per metric function, so another ``M`` of the same shape gets its own."""
    from broken_metric import ScaledMetric

    from ccmpc.geodesic import SquaredDistance
    from ccmpc.synthesis.metric import shared_coefficients

    met = paper_metrics[(1.0, 0.3)]
    wrapped = ScaledMetric(met, np.diag([1.0, 2.0]))
    assert shared_coefficients(met) is not None and shared_coefficients(wrapped) is None
    shape = met.W_coefficients()
    box = np.array([[0.5, 25.0], [0.5, 25.0]])
    X, y = np.array([[3.0, 4.0], [12.0, 9.0]]), np.array([7.5, 7.5])
    a = SquaredDistance(met.M_casadi, 2, 4, box, coefficients=shape).solve(X, y, starts=2)
    b = SquaredDistance(lambda x, c: 2 * met.M_casadi(x, c), 2, 4, box,
                        coefficients=shape).solve(X, y, starts=2)
    np.testing.assert_allclose(b.value, 2 * a.value, rtol=1e-12)  # twice M: twice the energy


def test_a_batch_member_settled_first_keeps_its_path_while_others_go_on() -> None:
    """The fast call's further Newton steps are for the members not yet settled: a member
    settled to the rounding level (a tiny move from its warm path) gets exactly the result it
    gets solved on its own (further steps for all had moved it by 8e-16), while one settled
    only within ``tol`` is polished along (closer to the converged path than alone), and the
    far member needed more than one step."""
    from ccmpc.geodesic import SquaredDistance

    box = np.array([[-3.5, 3.5], [-0.06, 0.35]])
    sd = SquaredDistance(metric_shear, 2, 6, box)
    y = np.array([3.0, 0.0])
    X = np.array([[-1.0, 0.0], [0.5, 0.2], [-2.0, 0.1]])
    r = sd.solve(X, y, starts=3)
    assert r.converged.all()
    sd.check_starts = False
    for eps in (1e-7, 1e-4):
        X1 = X + np.array([[eps, 0.0], [0.6, 0.1], [2 * eps, -eps]])
        both = sd.solve(X1, y, warm=r.paths, warm_fixed=r.fixed)
        assert both.converged.all() and both.iterations > 1
        for b in (0, 2):
            one = sd.solve(X1[b:b + 1], y, warm=r.paths[b:b + 1], warm_fixed=r.fixed[b:b + 1])
            assert one.iterations == 1
            if eps < 1e-6:
                for field in ("value", "grad", "hess", "paths", "fixed"):
                    np.testing.assert_array_equal(getattr(both, field)[b], getattr(one, field)[0])
            else:
                ref = one  # Newton polished further from its own path: the converged one
                for _ in range(2):
                    ref = sd.solve(X1[b:b + 1], y, warm=ref.paths, warm_fixed=ref.fixed)
                ref = ref.paths[0]
                err_both = np.abs(both.paths[b] - ref).max()
                assert err_both < np.abs(one.paths[0] - ref).max()
