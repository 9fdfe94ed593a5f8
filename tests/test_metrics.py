"""Stage-1 metric synthesis (ccmpc.synthesis.dccm) and its artifact loader; each test can fail."""

from __future__ import annotations

import copy
import json

import casadi as ca
import numpy as np
import pytest

from ccmpc.processes import CoupledTanks
from ccmpc.synthesis import dccm as metrics

REGION = {"x": [[0.5, 10.0], [0.5, 10.0]]}
SYNTH = {"W_degree": 2, "L_degree": 4, "objective": "condition_number", "margin": 1.0e-3}


@pytest.fixture(scope="module")
def process() -> CoupledTanks:
    return CoupledTanks(discretisation="euler")


@pytest.fixture(scope="module")
def doc(process) -> dict:
    """tau = 1, beta = 0.3, condition-number objective (synthesised once for the module)."""
    return metrics.synthesise(process, 1.0, 0.3, REGION, SYNTH)


@pytest.fixture(scope="module")
def doc_lnorm(process) -> dict:
    return metrics.synthesise(process, 1.0, 0.3, REGION, {**SYNTH, "objective": "L_norm"})


@pytest.fixture(scope="module")
def doc_constant_W(process) -> dict:
    return metrics.synthesise(process, 10.0, 0.3, REGION, {**SYNTH, "W_degree": 0})


@pytest.fixture(scope="module")
def metric(doc) -> metrics.Metric:
    return metrics.Metric.from_dict(doc)


def region_points(n: int = 13, seed: int = 0) -> np.ndarray:
    g = np.linspace(0.5, 10.0, n)
    grid = np.array([[a, b] for a in g for b in g])
    rnd = np.random.default_rng(seed).uniform(0.5, 10.0, size=(40, 2))
    return np.vstack([grid, rnd])


def test_tau1_beta03_is_certified(doc):
    assert doc["status"] == "optimal" and doc["certified"] is True
    assert doc["W"] is not None and doc["L"] is not None
    assert 0 < doc["margin"]["certified"] <= doc["margin"]["imposed"] == 1.0e-3
    assert doc["solver"]["name"] == "CLARABEL"
    assert doc["problem_size"]["gram_sizes"]["lmi"]["sigma0"] > 0
    assert 0 < doc["m_lo"] <= doc["m_hi"]


def test_true_model_lmi_holds_with_margin(metric, process):
    """Omega of (tractable_con) from CoupledTanks.A (CasADi Jacobian of the Euler step)."""
    tau, beta, r = 1.0, 0.3, metric.margin
    B = process.B(tau)
    worst = np.inf
    for x in region_points():
        A = process.A(x, tau)
        x_next = process.step(x, np.array([3.0]), tau)
        x_next_other_u = process.step(x, np.array([7.0]), tau)
        Wn = metric.W(x_next)
        assert np.array_equal(Wn, metric.W(x_next_other_u))  # W(x+) is u-free
        W = metric.W(x)
        G = A @ W + B @ metric.L(x)
        Om = np.block([[Wn, G], [G.T, (1 - beta) * W]])
        worst = min(worst, float(np.linalg.eigvalsh(Om)[0]))
    assert worst >= r * (1 - 1e-6)
    assert worst < 100 * r  # the margin is what the certificate pushes against


def test_sampled_margin_in_artifact_matches(doc, metric, process):
    eig = metrics.omega_min_eig(metric, process, region_points(), 1.0, 0.3)
    assert eig.min() >= doc["margin"]["sampled_min_eig_Omega"] - 1e-9


def test_metric_bounds_hold_on_samples(metric):
    ev = np.linalg.eigvalsh(metric.M(region_points(25, seed=1)))
    assert ev[:, 0].min() >= metric.m_lo * (1 - 1e-9)
    assert ev[:, -1].max() <= metric.m_hi * (1 + 1e-9)
    assert ev[:, -1].max() >= metric.m_hi * (1 - 1e-2)  # and they are tight


def test_constant_W_at_tau10_is_infeasible(doc_constant_W, tmp_path):
    d = doc_constant_W
    assert d["status"] in ("infeasible", "infeasible_inaccurate")
    assert d["certified"] is False and d["W"] is None and d["L"] is None
    assert d["reason"]
    path = tmp_path / "tau10_beta0.3.json"
    metrics.write(path, d)
    m = metrics.load(path)
    assert not m.certified and m.status == d["status"]
    with pytest.raises(ValueError, match="no W/L"):
        m.W(np.array([1.0, 1.0]))
    with pytest.raises(ValueError, match="no W/L"):
        m.K_casadi(ca.SX.sym("x", 2))


def test_artifact_round_trip(doc, metric, tmp_path):
    path = tmp_path / "tau1_beta0.3.json"
    metrics.write(path, doc)
    loaded = metrics.load(path)
    assert (loaded.tau, loaded.beta, loaded.status, loaded.certified) == (1.0, 0.3, "optimal", True)
    assert loaded.region == REGION["x"] and loaded.margin == 1.0e-3
    assert (loaded.m_lo, loaded.m_hi) == (metric.m_lo, metric.m_hi)
    X = region_points()
    for name in ("W", "M", "L", "K"):
        assert np.array_equal(getattr(loaded, name)(X), getattr(metric, name)(X)), name


def test_M_is_inverse_of_W_and_K_is_L_W_inv(metric):
    X = region_points()
    W, M, L, K = metric.W(X), metric.M(X), metric.L(X), metric.K(X)
    assert np.allclose(M @ W, np.eye(2), atol=1e-9)
    assert np.allclose(K @ W, L, rtol=1e-9, atol=1e-9)
    x = X[7]
    assert metric.W(x).shape == (2, 2) and metric.K(x).shape == (1, 2)
    assert np.allclose(metric.K(x), metric.L(x) @ np.linalg.inv(metric.W(x)))


@pytest.mark.parametrize("kind", [ca.SX, ca.MX])
def test_casadi_equals_numpy(metric, kind):
    xs = kind.sym("x", 2)
    f = ca.Function(
        "f",
        [xs],
        [metric.W_casadi(xs), metric.M_casadi(xs), metric.K_casadi(xs), metric.L_casadi(xs)],
    )
    for x in region_points(5):
        for a, b in zip(f(x), (metric.W(x), metric.M(x), metric.K(x), metric.L(x)), strict=True):
            assert np.allclose(np.array(a), b, rtol=1e-12, atol=1e-12)


def test_L_norm_objective_certified_and_bound_holds(doc_lnorm):
    d = doc_lnorm
    assert d["status"] == "optimal" and d["objective"]["name"] == "L_norm"
    t = d["objective"]["value"]
    m = metrics.Metric.from_dict(d)
    X = region_points(25)
    K, W = m.K(X), m.W(X)
    kwk = (K @ W @ np.swapaxes(K, 1, 2))[:, 0, 0]
    assert kwk.max() <= t * (1 + 1e-6)  # L W^-1 L^T = K W K^T <= t on the region
    assert np.linalg.norm(K[:, 0], axis=1).max() <= d["objective"]["gain_bound_K"] * (1 + 1e-6)


def test_condition_number_objective_bounds_cond(doc, metric):
    X = region_points(25)
    ev = np.linalg.eigvalsh(metric.W(X))
    cond = ev[:, -1].max() / ev[:, 0].min()
    assert cond <= doc["m_bounds"]["certified_cond_W"] * (1 + 1e-6)
    assert doc["objective"]["value"] == pytest.approx(doc["m_bounds"]["max_eig_W"], rel=0.05)


def test_exact_discretisation_is_rejected():
    with pytest.raises(ValueError, match="Euler"):
        metrics.synthesise(CoupledTanks(discretisation="exact"), 1.0, 0.3, REGION, SYNTH)


def test_bad_synthesis_config_is_rejected(process):
    with pytest.raises(ValueError, match="synthesis.objective"):
        metrics.synthesise(process, 1.0, 0.3, REGION, {**SYNTH, "objective": "fastest"})
    with pytest.raises(ValueError, match="synthesis.W_degre"):
        metrics.synthesise(process, 1.0, 0.3, REGION, {**SYNTH, "W_degre": 2})
    with pytest.raises(ValueError, match="region.x"):
        metrics.synthesise(process, 1.0, 0.3, {"x": [[0.0, 10.0], [0.5, 10.0]]}, SYNTH)


def _broken(doc: dict, edit) -> dict:
    d = copy.deepcopy(doc)
    edit(d)
    return d


@pytest.mark.parametrize(
    ("edit", "field"),
    [
        (lambda d: d.pop("tau"), "tau"),
        (lambda d: d.update(beta="0.3"), "beta"),
        (lambda d: d.update(schema_version=99), "schema_version"),
        (lambda d: d.update(status="infeasible"), "certified"),
        (lambda d: d["margin"].pop("imposed"), "imposed"),
        (lambda d: d["W"]["terms"][0].update(coefficient=[[1.0, 2.0], [3.0, 4.0]]), "W.terms"),
        (lambda d: d["L"]["terms"][1].update(exponent=[1]), "L.terms[1].exponent"),
        (lambda d: d.update(W=None), "W"),
        (lambda d: d.update(region={"x": [[1.0, 0.5], [0.5, 10.0]]}), "region.x"),
    ],
)
def test_malformed_artifact_raises_clear_error(doc, tmp_path, edit, field):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(_broken(doc, edit)))
    with pytest.raises(ValueError) as err:
        metrics.load(path)
    msg = str(err.value)
    assert "bad.json" in msg and field in msg and "\n" not in msg


def test_non_json_and_missing_files(tmp_path):
    path = tmp_path / "garbage.json"
    path.write_text("{not json")
    with pytest.raises(ValueError, match="garbage.json"):
        metrics.load(path)
    with pytest.raises(ValueError, match="missing.json"):
        metrics.load(tmp_path / "missing.json")


def test_fallback_degrees_escalate(process):
    d = metrics.synthesise(
        process, 10.0, 0.3, REGION, {**SYNTH, "W_degree": 0, "fallback_degrees": [[2, 4]]}
    )
    assert d["status"] == "optimal" and d["degrees"]["W"] == 2 and d["degrees"]["L"] == 4
    tried = [(a["W_degree"], a["status"]) for a in d["solver"]["attempts"]]
    assert tried[0][0] == 0 and tried[0][1] != "optimal" and tried[1] == (2, "optimal")
    assert len(d["W"]["terms"]) == 3


def test_solver_failure_is_an_artifact(process, tmp_path):
    d = metrics.synthesise(process, 1.0, 0.3, REGION, {**SYNTH, "solver": {"max_iter": "many"}})
    assert d["status"] == "solver_failed" and d["reason"] and d["W"] is None
    path = tmp_path / "failed.json"
    metrics.write(path, d)
    assert not metrics.load(path).certified


# ---- the CSTR through the same driver (its route approximates the Arrhenius term) ------------
CSTR_REGION = {"x": [[0.2, 0.8], [330.0, 370.0]]}


@pytest.fixture(scope="module")
def cstr_doc() -> dict:
    from ccmpc.processes import make_process

    return metrics.synthesise(make_process("cstr", {}), 0.25, 0.3, CSTR_REGION, SYNTH)


def test_cstr_is_certified_and_states_its_approximation(cstr_doc):
    d = cstr_doc
    assert d["status"] == "optimal" and d["dimensions"] == {"n": 2, "m": 1}
    assert d["W"]["variables"] == [0] and d["W"]["names"] == ["c_A"]  # W(c_A): u-free
    ap = d["approximation"]
    assert ap["max_rel_error"] < 1e-3 and "Chebyshev" in ap["model"]
    assert d["formulation"]["state_scale"] == pytest.approx([0.3, 20.0])
    # the certificate of the polynomial model also holds on the true Euler model (grid)
    assert d["margin"]["sampled_min_eig_Omega"] >= d["margin"]["imposed"]


def test_cstr_metric_numpy_casadi_and_lmi_on_the_true_model(cstr_doc):
    from ccmpc.processes import make_process
    from ccmpc.synthesis.metric import Metric

    m = Metric.from_dict(cstr_doc)
    p = make_process("cstr", {})
    rng = np.random.default_rng(2)
    X = rng.uniform([0.2, 330.0], [0.8, 370.0], size=(30, 2))
    xs = ca.SX.sym("x", 2)
    fM = ca.Function("M", [xs], [m.M_casadi(xs)])
    fK = ca.Function("K", [xs], [m.K_casadi(xs)])
    for x in X:
        np.testing.assert_allclose(np.array(fM(x)), m.M(x), rtol=1e-10)
        np.testing.assert_allclose(np.array(fK(x)), m.K(x), rtol=1e-9, atol=1e-12)
    # an independent LMI assembly on the true model, per point, with the CasADi Jacobians
    for x in X[:10]:
        A = p.A(x, 0.25)
        B = p.B(0.25)
        xn = p.step(x, np.zeros(1), 0.25)
        G = A @ m.W(x) + B @ m.L(x)
        Om = np.block([[m.W(xn), G], [G.T, 0.7 * m.W(x)]])
        assert np.linalg.eigvalsh(Om)[0] >= 1e-3 * 0.99
    assert 0 < m.m_lo <= m.m_hi


def test_loader_rejects_an_unknown_coordinate_map(cstr_doc):
    from ccmpc.synthesis.metric import Metric

    bad = copy.deepcopy(cstr_doc)
    bad["L"]["coordinates"][1]["map"] = "log"
    with pytest.raises(ValueError, match=r"L.coordinates\[1\].map"):
        Metric.from_dict(bad, "x.json")
