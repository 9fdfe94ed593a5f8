"""The quadruple-tank process (Johansson 2000): equations, Jacobians, equilibria, the SOS route."""

import math

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import eig

from ccmpc.polynomial import BoxScaling
from ccmpc.processes import MODELS, QuadTank, make_process, params_with_defaults
from ccmpc.processes.quadtank import MINIMUM_PHASE, NON_MINIMUM_PHASE, PARAMS_SCHEMA

REGION = np.array([[5.0, 20.0], [5.0, 20.0], [0.5, 12.0], [0.5, 12.0]])
SETTINGS = {"P-": MINIMUM_PHASE, "P+": NON_MINIMUM_PHASE}
# the paper's operating points: levels [cm] and voltages [V]
OPERATING = {"P-": ([12.4, 12.7, 1.8, 1.4], [3.00, 3.00]),
             "P+": ([12.6, 13.0, 4.8, 4.9], [3.15, 3.15])}


def _points(rng: np.random.Generator, k: int) -> np.ndarray:
    return rng.uniform(REGION[:, 0], REGION[:, 1], size=(k, 4))


def test_params_schema_defaults_are_johanssons_minimum_phase_setting():
    full = params_with_defaults("quadtank", {})
    assert full == {"A1": 28.0, "A2": 32.0, "A3": 28.0, "A4": 32.0, "a1": 0.071, "a2": 0.057,
                    "a3": 0.071, "a4": 0.057, "g": 981.0, "kc": 0.50, **MINIMUM_PHASE}
    for key, sub in PARAMS_SCHEMA["properties"].items():
        assert sub["exclusiveMinimum"] == 0 and "[" in sub["description"], key
    p = make_process("quadtank", {})
    assert isinstance(p, QuadTank) and MODELS["quadtank"] is QuadTank and p.minimum_phase
    assert not make_process("quadtank", NON_MINIMUM_PHASE).minimum_phase
    assert (p.n, p.m, p.time_unit) == (4, 2, "s")
    assert [v.name for v in p.states] == ["h1", "h2", "h3", "h4"]
    assert [(v.name, v.unit) for v in p.inputs] == [("v1", "V"), ("v2", "V")]
    with pytest.raises(ValueError, match=r"^plant.params.gamma1: "):
        make_process("quadtank", {"gamma1": 1.0})
    with pytest.raises(ValueError, match=r"^plant.params.a3: "):
        make_process("quadtank", {"a3": 0.0})
    with pytest.raises(ValueError, match=r"^plant.params: unknown key"):
        make_process("quadtank", {"alpha1": 1.0})
    with pytest.raises(ValueError, match=r"^plant.params.gamma2: must be in \(0, 1\)"):
        QuadTank(gamma2=1.5)


def test_drift_and_input_matrix_are_the_papers_equations():
    p = make_process("quadtank", {})
    h, v = np.array([12.0, 9.0, 2.0, 3.0]), np.array([2.5, 4.0])
    r = np.sqrt(2 * 981.0 * h)
    g1, g2, k1, k2 = 0.70, 0.60, 3.33, 3.35
    expected = [(-0.071 * r[0] + 0.071 * r[2] + g1 * k1 * v[0]) / 28,
                (-0.057 * r[1] + 0.057 * r[3] + g2 * k2 * v[1]) / 32,
                (-0.071 * r[2] + (1 - g2) * k2 * v[1]) / 28,
                (-0.057 * r[3] + (1 - g1) * k1 * v[0]) / 32]
    np.testing.assert_allclose(p.rhs(h, v), expected, rtol=1e-13)
    np.testing.assert_allclose(np.array(p.rhs(ca.DM(h), ca.DM(v))).ravel(), expected, rtol=1e-13)
    assert p.B_c.shape == (4, 2) and p.u_free_states == ()  # both pumps fill two tanks
    # an empty tank: the numeric sqrt is floored at 0, the CasADi one at SQRT_FLOOR
    assert np.all(np.isfinite(p.rhs_drift(np.zeros(4))))
    x = ca.SX.sym("x", 4)
    jac = ca.Function("j", [x], [ca.jacobian(p.rhs_drift(x), x)])
    assert np.all(np.isfinite(np.array(jac(np.zeros(4)))))


@pytest.mark.parametrize("setting", SETTINGS)
def test_closed_form_jacobian_agrees_with_casadi(setting):
    p = make_process("quadtank", SETTINGS[setting])
    x = ca.SX.sym("x", 4)
    f = p.rhs_drift(x)
    fn = ca.Function("f", [x], [f, ca.jacobian(f, x)])
    X = _points(np.random.default_rng(3), 20)
    fb, Jb = p.rhs_batch(X)
    for k, xk in enumerate(X):
        fc, Jc = (np.array(v) for v in fn(xk))
        np.testing.assert_allclose(fb[k], fc.ravel(), rtol=1e-13)
        np.testing.assert_allclose(Jb[k], Jc, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(fb[k], p.rhs_drift(xk), rtol=1e-14)


@pytest.mark.parametrize("disc", ["euler", "exact"])
def test_batch_step_jacobians_against_finite_differences(disc):
    p = make_process("quadtank", {}, disc)
    tau = 10.0
    rng = np.random.default_rng(5)
    X, U = _points(rng, 4), rng.uniform(0.5, 6.0, size=(4, 2))
    xn, A, B = p.batch_step(X, U, tau)
    for k in range(4):
        np.testing.assert_allclose(xn[k], p.step(X[k], U[k], tau), rtol=1e-13)
        eps = 1e-6
        Afd = np.column_stack([(p.step(X[k] + eps * e, U[k], tau)
                                - p.step(X[k] - eps * e, U[k], tau)) / (2 * eps)
                               for e in np.eye(4)])
        Bfd = np.column_stack([(p.step(X[k], U[k] + eps * e, tau)
                                - p.step(X[k], U[k] - eps * e, tau)) / (2 * eps)
                               for e in np.eye(2)])
        np.testing.assert_allclose(A[k], Afd, rtol=1e-6, atol=1e-8)
        np.testing.assert_allclose(B[k], Bfd, rtol=1e-6, atol=1e-8)
        xc, Ac, Bc = (np.array(v) for v in p.casadi_jacobians(tau)(X[k], U[k]))
        np.testing.assert_allclose(A[k], Ac, rtol=1e-10, atol=1e-14)
        np.testing.assert_allclose(B[k], Bc, rtol=1e-10, atol=1e-14)
    if disc == "euler":
        np.testing.assert_allclose(B, np.broadcast_to(tau * p.B_c, B.shape), rtol=0)


def test_exact_discretisation_converges_to_the_ode():
    p = make_process("quadtank", {}, "exact")
    x0, u = np.array([14.0, 8.0, 1.0, 4.0]), np.array([2.0, 5.0])
    ref = solve_ivp(lambda t, x: p.rhs(x, u), (0, 10.0), x0, method="DOP853", rtol=1e-12,
                    atol=1e-12).y[:, -1]
    np.testing.assert_allclose(p.step(x0, u, 10.0), ref, rtol=1e-7)


@pytest.mark.parametrize("setting", SETTINGS)
def test_papers_operating_points_time_constants_and_zeros(setting):
    p = make_process("quadtank", SETTINGS[setting])
    h0, v0 = OPERATING[setting]
    # the model's equilibrium at the paper's voltages is its (measured) operating point
    np.testing.assert_allclose(p.equilibrium_levels(v0), h0, atol=0.2)
    # linearised at the paper's levels: T_i = (A_i / a_i) sqrt(2 h_i / g), as in the paper
    _, J = p.rhs_batch(np.array(h0)[None])
    T = -1.0 / np.diag(J[0])
    np.testing.assert_allclose(T, {"P-": [62, 90, 23, 30], "P+": [63, 91, 39, 56]}[setting],
                               atol=1.0)  # the paper rounds down
    # transmission zeros of (A, B, kc [I 0]): roots of (1 + s T3)(1 + s T4) - (1-g1)(1-g2)/(g1 g2)
    C = p.kc * np.eye(2, 4)
    pencil = np.block([[J[0], p.B_c], [C, np.zeros((2, 2))]])
    E = np.block([[np.eye(4), np.zeros((4, 2))], [np.zeros((2, 6))]])
    z = eig(pencil, E, right=False)
    z = np.sort(z[np.isfinite(z)].real)
    g1, g2 = p.gamma1, p.gamma2
    ref = np.sort(np.roots([T[2] * T[3], T[2] + T[3], 1 - (1 - g1) * (1 - g2) / (g1 * g2)]))
    np.testing.assert_allclose(z, ref, rtol=1e-8)
    assert (z.max() < 0) == p.minimum_phase
    # the paper's zeros, computed there from its rounded T_i
    np.testing.assert_allclose(z, {"P-": [-0.060, -0.018], "P+": [-0.057, 0.013]}[setting],
                               atol=3e-3)


@pytest.mark.parametrize("setting", SETTINGS)
def test_complete_target_fills_the_upper_levels_on_the_equilibrium_manifold(setting):
    p = make_process("quadtank", SETTINGS[setting])
    for h1, h2 in [(12.4, 12.7), (8.0, 9.0), (15.0, 13.0)]:
        x = p.complete_target([h1, h2, None, None])
        assert x[:2].tolist() == [h1, h2]
        assert p.equilibrium_residual(x) < 1e-9
        v = p.equilibrium_input(x)
        assert np.all(v > 0)
        np.testing.assert_allclose(p.equilibrium_levels(v), x, rtol=1e-12)  # round trip
        # the closed form of the docstring
        q1, q2 = 0.071 * math.sqrt(2 * 981 * h1), 0.057 * math.sqrt(2 * 981 * h2)
        g1, g2, D = p.gamma1, p.gamma2, p.gamma1 + p.gamma2 - 1
        p1, p2 = (g2 * q1 - (1 - g2) * q2) / D, (g1 * q2 - (1 - g1) * q1) / D
        np.testing.assert_allclose(v, [p1 / p.k1, p2 / p.k2], rtol=1e-12)
        np.testing.assert_allclose(x[2:], [((1 - g2) * p2 / 0.071) ** 2 / (2 * 981),
                                           ((1 - g1) * p1 / 0.057) ** 2 / (2 * 981)], rtol=1e-12)
        # any other pair of given levels completes to the same equilibrium
        for keep in [(2, 3), (0, 3), (1, 2)]:
            part = [float(x[i]) if i in keep else None for i in range(4)]
            np.testing.assert_allclose(p.complete_target(part), x, rtol=1e-10)
        np.testing.assert_array_equal(p.complete_target(list(x)), x)


def test_complete_target_rejects_infeasible_targets_in_one_line():
    p = make_process("quadtank", {})
    cases = [([5.0, 20.0, None, None], r"^h1 = 5, h2 = 20 needs v1 = -0\.\d+ V < 0"),
             ([20.0, 1.0, None, None], r"needs v2 = -\d\.\d+ V < 0"),
             ([-1.0, 2.0, None, None], r"^h1 = -1: a level must be a non-negative number"),
             ([10.0, None, None, None], r"gives two levels and null for the other two"),
             ([10.0, 10.0, None], r"needs 4 components")]
    for target, msg in cases:
        with pytest.raises(ValueError, match=msg) as info:
            p.complete_target(target)
        assert "\n" not in str(info.value)
    q = make_process("quadtank", {"gamma1": 0.5, "gamma2": 0.5})
    with pytest.raises(ValueError, match=r"^gamma1 \+ gamma2 = 1: h1, h2 do not determine"):
        q.complete_target([10.0, 10.0, None, None])
    x = q.complete_target([None, None, 2.0, 3.0])  # the upper levels still do
    assert q.equilibrium_residual(x) < 1e-9


@pytest.mark.parametrize("setting", SETTINGS)
def test_sample_equilibria_inside_the_region(setting):
    p = make_process("quadtank", SETTINGS[setting])
    X = p.sample_equilibria(REGION, 300, np.random.default_rng(0))
    assert X.shape == (300, 4)
    assert np.all((X >= REGION[:, 0]) & (X <= REGION[:, 1]))
    assert max(p.equilibrium_residual(x) for x in X) < 1e-9
    assert min(p.equilibrium_input(x).min() for x in X) >= 0
    np.testing.assert_array_equal(X, p.sample_equilibria(REGION, 300, np.random.default_rng(0)))
    assert np.ptp(X[:, 0]) > 10 and np.ptp(X[:, 1]) > 10  # spread over the lower levels
    with pytest.raises(ValueError, match="no equilibrium"):  # h1 >> h2 needs v2 < 0
        p.sample_equilibria(np.array([[18.0, 20], [1, 2], [0.5, 12], [0.5, 12]]), 5,
                            np.random.default_rng(0))
    q = make_process("quadtank", {"gamma1": 0.5, "gamma2": 0.5})  # the singular setting
    Y = q.sample_equilibria(REGION, 20, np.random.default_rng(1))
    assert max(q.equilibrium_residual(x) for x in Y) < 1e-9


def test_sos_route_is_the_euler_model_exactly():
    p = make_process("quadtank", {})
    tau = 10.0
    route = p.sos_route(tau, REGION)
    assert route.w_states == () and route.approximation is None
    assert [c["map"] for c in route.coordinates] == ["sqrt"] * 4
    np.testing.assert_allclose(route.z_lo**2, REGION[:, 0])
    zs = BoxScaling(tuple(route.z_lo), tuple(route.z_hi))
    pieces = route.build(zs.z_of_s())
    assert pieces.w_now == [] and pieces.w_next == []
    np.testing.assert_allclose(pieces.B, tau * p.B_c, rtol=0)
    S = np.random.default_rng(2).uniform(-1, 1, size=(50, 4))
    X = (zs.center + zs.half * S) ** 2
    _, A, _ = p.batch_step(X, np.zeros((50, 2)), tau)
    a, b = pieces.a(S), pieces.b(S)
    assert np.all(np.minimum(a, b) ** 2 >= route.congruence_min_sq)
    np.testing.assert_allclose(a * b, np.sqrt(X.prod(axis=1)), rtol=1e-12)
    abA = pieces.abA(S)
    np.testing.assert_allclose(abA / (a * b)[:, None, None], A, rtol=1e-11, atol=1e-14)
    assert max(e.degree for row in pieces.abA.entries for e in row) == 4
    with pytest.raises(ValueError, match="must be positive"):
        p.sos_route(tau, np.array([[0.0, 20], [5, 20], [0.5, 12], [0.5, 12]]))


U_BOX = np.array([[0.0, 10.0], [0.0, 10.0]])
SYNTHESIS = {"W_degree": 0, "L_degree": 2, "objective": "condition_number", "margin": 1.0e-3,
             "check_grid": 11}  # 11^4 points for the artifact's sampled check


@pytest.fixture(scope="module")
def constant_w_metric(tmp_path_factory):
    """The constant-W metric at tau = 10 s, beta = 0.1 (P-), written and loaded back."""
    from ccmpc.synthesis import dccm
    from ccmpc.synthesis.metric import load

    p = make_process("quadtank", {}, "euler")
    doc = dccm.synthesise(p, 10.0, 0.1, {"x": REGION.tolist()}, SYNTHESIS,
                          bounds={"x": REGION.tolist(), "u": U_BOX.tolist()})
    path = tmp_path_factory.mktemp("quadtank") / "tau10_beta0.1.json"
    dccm.write(path, doc)
    return doc, load(path)


def test_constant_w_synthesis_certifies_and_loads(constant_w_metric):
    doc, met = constant_w_metric
    assert doc["status"] == "optimal" and met.certified, doc["reason"]
    assert doc["W"]["variables"] == [] and met.w_states == ()
    assert doc["degrees"]["W"] == 0 and doc["margin"]["certified"] > 0
    assert set(doc["problem_size"]["gram_sizes"]["W_lower"]) == {"sigma0"}  # a plain LMI
    X = _points(np.random.default_rng(3), 50)
    M = met.M(X)
    np.testing.assert_allclose(M, np.broadcast_to(M[0], M.shape), rtol=0, atol=0)
    np.testing.assert_array_equal(met.W(X[0]), met.W(X[0]).T)
    np.testing.assert_allclose(M[0], M[0].T, rtol=0, atol=1e-15)
    ev = np.linalg.eigvalsh(M[0])
    assert ev[0] > 0 and math.isclose(1 / ev[-1], 1 / met.m_hi, rel_tol=1e-9)
    assert math.isclose(1 / ev[0], 1 / met.m_lo, rel_tol=1e-9)
    np.testing.assert_allclose(np.array(met.W_casadi(ca.DM(X[0]))), met.W(X[0]), rtol=1e-15)


def test_constant_w_metric_contracts_the_euler_model_on_region_times_u(constant_w_metric):
    """(tractable_con) at 2000 random (x, u), in NumPy from the paper's equations (1)."""
    _, met = constant_w_metric
    tau, beta = 10.0, 0.1
    P = params_with_defaults("quadtank", {})
    s2g = math.sqrt(2 * P["g"])
    g1, g2, k1, k2 = P["gamma1"], P["gamma2"], P["k1"], P["k2"]
    Bc = np.array([[g1 * k1 / P["A1"], 0], [0, g2 * k2 / P["A2"]],
                   [0, (1 - g2) * k2 / P["A3"]], [(1 - g1) * k1 / P["A4"], 0]])
    rng = np.random.default_rng(11)
    X = _points(rng, 2000)
    U = rng.uniform(U_BOX[:, 0], U_BOX[:, 1], size=(2000, 2))
    r = s2g * np.sqrt(X)
    f = np.stack([(-P["a1"] * r[:, 0] + P["a3"] * r[:, 2]) / P["A1"],
                  (-P["a2"] * r[:, 1] + P["a4"] * r[:, 3]) / P["A2"],
                  -P["a3"] * r[:, 2] / P["A3"], -P["a4"] * r[:, 3] / P["A4"]], axis=1)
    Xn = X + tau * (f + U @ Bc.T)
    J = np.zeros((2000, 4, 4))  # d/dh of c sqrt(h) is c sqrt(2 g) / (2 sqrt(2 g h))
    for i, (a, A) in enumerate([("a1", "A1"), ("a2", "A2"), ("a3", "A3"), ("a4", "A4")]):
        J[:, i, i] = -P[a] * s2g**2 / (2 * r[:, i] * P[A])
    J[:, 0, 2] = P["a3"] * s2g**2 / (2 * r[:, 2] * P["A1"])
    J[:, 1, 3] = P["a4"] * s2g**2 / (2 * r[:, 3] * P["A2"])
    A = np.eye(4) + tau * J
    W, Wn, L = met.W(X), met.W(Xn), met.L(X)
    G = A @ W + (tau * Bc) @ L
    Om = np.block([[Wn, G], [np.swapaxes(G, 1, 2), (1 - beta) * W]])
    assert np.linalg.eigvalsh(Om)[:, 0].min() > 0


def test_too_large_check_grid_is_one_line_before_the_sos_solve():
    """``synthesis.check_grid`` is per axis: 101^4 points (24 GB) are refused, not computed."""
    from ccmpc.synthesis import dccm

    p = make_process("quadtank", {}, "euler")
    with pytest.raises(ValueError, match=r"^synthesis\.check_grid: 101\^4 = 1e8 points; "
                                         r"at most 2e6$"):
        dccm.synthesise(p, 10.0, 0.1, {"x": REGION.tolist()}, {**SYNTHESIS, "check_grid": 101})
    assert dccm.check_grid_size(101, 2) == 101**2 and dccm.check_grid_size(11, 4) == 11**4


def test_batch_step_in_blocks_gives_the_same_numbers(monkeypatch):
    """The exact step's blocks (BATCH_CHUNK rows) change nothing, bit for bit."""
    from ccmpc.processes import base

    p = QuadTank(discretisation="exact")
    rng = np.random.default_rng(3)
    X = rng.uniform([5, 5, 0.5, 0.5], [20, 20, 12, 12], size=(2500, 4))
    U = rng.uniform(0.0, 10.0, size=(2500, 2))
    monkeypatch.setattr(base, "BATCH_CHUNK", 10**9)
    whole = p.batch_step(X, U, 20.0)
    monkeypatch.setattr(base, "BATCH_CHUNK", 1000)  # blocks of 1000, 1000 and 500
    blocks = p.batch_step(X, U, 20.0)
    for a, b in zip(whole, blocks, strict=True):
        assert a.shape == b.shape and np.array_equal(a, b)


def test_batch_step_multiplies_only_the_jacobians_structural_nonzeros():
    """The exact step's variational equations use the entries of ``df_c/dx`` that CasADi finds
    in ``rhs_drift`` (6 of the quadruple tank's 16): the same numbers, bit for bit, as every
    entry; and a ``rhs_batch`` with a nonzero outside that pattern (a module whose closed form
    disagrees with its ``rhs_drift``) gets every entry, not a silently dropped one."""

    class Leaky(QuadTank):
        def rhs_batch(self, X):
            f, J = super().rhs_batch(X)
            J = J.copy()
            J[:, 3, 0] = 1e-3  # structurally zero in rhs_drift
            return f, J

    def every_entry(p):
        p._fn_cache[("jacobian_entries", False)] = p._jacobian_entries(dense=True)
        return p

    rng = np.random.default_rng(8)
    X = rng.uniform([5, 5, 0.5, 0.5], [20, 20, 12, 12], size=(300, 4))
    U = rng.uniform(0.0, 10.0, size=(300, 2))
    p = QuadTank(discretisation="exact")
    assert len(p._jacobian_entries()[0]) == 6
    for a, b in zip(p.batch_step(X, U, 20.0),
                    every_entry(QuadTank(discretisation="exact")).batch_step(X, U, 20.0),
                    strict=True):
        assert np.array_equal(a, b)
    leaky, ref = Leaky(discretisation="exact"), every_entry(Leaky(discretisation="exact"))
    for a, b in zip(leaky.batch_step(X, U, 20.0), ref.batch_step(X, U, 20.0), strict=True):
        assert np.array_equal(a, b)
    assert not np.array_equal(leaky.batch_step(X, U, 20.0)[1], p.batch_step(X, U, 20.0)[1])


def _ode_step(p, x: np.ndarray, u: np.ndarray, tau: float) -> np.ndarray:
    """The plant's step by scipy's DOP853 (independent of the process's own RK4)."""
    sol = solve_ivp(lambda t, h: np.asarray(p.rhs(h, u), float).ravel(), (0.0, tau), x,
                    method="DOP853", rtol=1e-11, atol=1e-11)
    return sol.y[:, -1]


def test_model_error_bound_holds_on_fresh_plant_samples(constant_w_metric):
    """The certified one-step model-error bound of the constant-W metric (tau = 10 s) against
    fresh samples ``(x, x*, u)`` of the ODE's flow by an independent integrator: with constant
    ``M`` the region-bounded distance of the two next states is ``|e|_M`` and the geodesic from
    ``x*`` to ``x`` the segment, both closed forms, so no geodesic solver is involved. Both the
    path form (what the MPC uses) and the stored cells bound every sample, not vacuously."""
    from ccmpc.synthesis.model_error import ModelErrorBound, model_error_bound

    _, met = constant_w_metric
    tau = 10.0
    model, plant = make_process("quadtank", {}, "euler"), make_process("quadtank", {}, "exact")
    doc = model_error_bound(met, model, plant, REGION, U_BOX, cells=3)
    assert doc["unbounded_cells"] == 0 and 0.0 < doc["gamma_x_max"] < math.inf
    cells = ModelErrorBound(doc)
    on_path = cells.attached(model, plant)
    assert on_path.path_form
    M = met.M(REGION.mean(axis=1))  # constant W: one M everywhere
    rng = np.random.default_rng(2027)
    X = _points(rng, 300)
    XS = model.sample_equilibria(REGION, 300, rng)
    Us = rng.uniform(U_BOX[:, 0], U_BOX[:, 1], size=(300, 2))
    s = np.linspace(0.0, 1.0, 64)[:, None]
    ratios, cell_ratios = [], []
    for x, xs, u in zip(X, XS, Us, strict=True):
        us = model.equilibrium_input(xs)
        assert np.abs(model.rhs(xs, us)).max() <= 1e-9  # x* is an equilibrium
        xp, xm = _ode_step(plant, x, u, tau), np.asarray(model.step(x, u, tau), float).ravel()
        if not (np.all((xp >= REGION[:, 0]) & (xp <= REGION[:, 1]))
                and np.all((xm >= REGION[:, 0]) & (xm <= REGION[:, 1]))):
            continue  # outside the bound's scope (next states in the region)
        e = xp - xm
        observed = math.sqrt(e @ M @ e)
        path, length = xs + s * (x - xs), math.sqrt((x - xs) @ M @ (x - xs))
        w_box = cells.next_box(x, model, tau, U_BOX)
        b_path = on_path.bound(path, length, u - us, met.M, w_box, u_star=us)
        b_cells = cells.bound(path, length, u - us, met.M, w_box)
        # DOP853 at rtol = atol = 1e-11 on levels up to 30 cm: |e| known to ~1e-9
        slack = 1e-8 * math.sqrt(np.linalg.eigvalsh(M)[-1])
        assert observed <= b_path + slack and observed <= b_cells + slack, (x, xs, u)
        ratios.append(observed / b_path)
        cell_ratios.append(observed / b_cells)
    # measured: 212 of 300 in scope, path-form ratios median 0.084, largest 0.51
    assert len(ratios) >= 150, len(ratios)  # enough samples stay in the region
    assert np.median(ratios) > 0.02 and max(ratios) > 0.2  # the bound is not vacuous
    assert np.median(cell_ratios) <= np.median(ratios)  # the path form is the tighter one
