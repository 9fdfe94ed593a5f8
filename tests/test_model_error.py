"""The certified one-step model-error bound (ccmpc.synthesis.model_error) and the margin it gives
the MPC's first constraint: against a closed form (a linear process, whose exact flow is the
matrix exponential), against fresh random samples of the true plant, and in closed loop."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import casadi as ca
import numpy as np
import pytest
from scipy.linalg import expm

from ccmpc import processes
from ccmpc.control.mpc import ImplicitContractionMPC
from ccmpc.control.result import Segment
from ccmpc.control.settings import MarginSettings, MPCSettings
from ccmpc.geodesic import MultiStartDistance
from ccmpc.processes.base import Process, Variable
from ccmpc.simulation.loop import MPCPolicy, Scenario, simulate
from ccmpc.synthesis.model_error import ModelErrorBound, model_error_bound
from ccmpc.verify.model_error import recheck

A_LIN = np.array([[-0.4, 0.0], [0.3, -0.6]])
B_LIN = np.array([[0.5], [0.0]])
REGION = np.array([[-2.0, 2.0], [-2.0, 2.0]])
U_BOX = np.array([[-3.0, 3.0]])


@dataclass
class Linear(Process):
    """``x' = A x + B u``: the exact flow over ``tau`` is ``e^(A tau) x + int e^(A s) ds B u``."""

    name: ClassVar[str] = "linear_test"
    n: ClassVar[int] = 2
    m: ClassVar[int] = 1
    states: ClassVar[tuple] = (Variable("x1", "x1", "-"), Variable("x2", "x2", "-"))
    inputs: ClassVar[tuple] = (Variable("u", "u", "-"),)

    def rhs_drift(self, x):
        if isinstance(x, (ca.SX, ca.MX, ca.DM)):
            return ca.mtimes(ca.DM(A_LIN), x)
        return A_LIN @ np.asarray(x, float)

    @property
    def B_c(self) -> np.ndarray:
        return B_LIN

    def rhs_batch(self, X):
        X = np.atleast_2d(X)
        return X @ A_LIN.T, np.broadcast_to(A_LIN, (len(X), 2, 2)).copy()

    def sample_equilibria(self, region, n, rng):
        # x' = 0: x2 = (0.3 / 0.6) x1 with u = 0.8 x1
        x1 = rng.uniform(-1.5, 1.5, n)
        return np.column_stack([x1, 0.5 * x1])


class ConstantMetric:
    """``M = P`` constant (the distance is ``|x - y|_P``, geodesics straight lines)."""

    def __init__(self, P: np.ndarray, tau: float, beta: float) -> None:
        self.P, self.tau, self.beta, self.n, self.m = np.asarray(P, float), tau, beta, 2, 1
        self.w_states: tuple = ()
        self.region = REGION.tolist()
        self.doc: dict = {}
        self.source = "<constant metric>"

    def M(self, x):
        x = np.asarray(x, float)
        return np.broadcast_to(self.P, (*x.shape[:-1], 2, 2)).copy()

    def M_casadi(self, x):
        return ca.DM(self.P)

    def W(self, x):
        return np.linalg.inv(self.M(x))


def _exact_jacobians(tau: float) -> tuple[np.ndarray, np.ndarray]:
    big = np.zeros((3, 3))
    big[:2, :2], big[:2, 2:] = A_LIN, B_LIN
    E = expm(big * tau)
    return E[:2, :2], E[:2, 2:]


@pytest.mark.parametrize("tau", [0.5, 1.0])
def test_bound_equals_the_closed_form_for_a_linear_process(tau):
    """Linear dynamics, constant metric: ``J_x = e^(A tau) - I - tau A`` and
    ``J_u = int e^(A s) ds B - tau B`` are constant, the covering correction vanishes, and the
    bound is ``||P^1/2 J_x P^-1/2||_2`` and ``|P^1/2 J_u|`` exactly (the RK4 plant to 1e-9)."""
    P = np.array([[2.0, 0.3], [0.3, 1.0]])
    met = ConstantMetric(P, tau, 0.2)
    model, plant = Linear(discretisation="euler"), Linear(discretisation="exact")
    doc = model_error_bound(met, model, plant, REGION, U_BOX, cells=4)
    Ax, Bu = _exact_jacobians(tau)
    Jx, Ju = Ax - np.eye(2) - tau * A_LIN, Bu - tau * B_LIN
    lam, V = np.linalg.eigh(P)
    half, inv = V @ np.diag(np.sqrt(lam)) @ V.T, V @ np.diag(1 / np.sqrt(lam)) @ V.T
    gx = np.linalg.norm(half @ Jx @ inv, 2)
    gu = np.linalg.norm(half @ Ju)
    assert np.allclose(doc["gamma_x"], gx, rtol=1e-7, atol=1e-12)
    assert np.allclose(np.asarray(doc["gamma_u"]).ravel(), gu, rtol=1e-7, atol=1e-12)
    assert doc["unbounded_cells"] == 0 and np.allclose(doc["kappa"], 1.0)


def test_the_path_form_equals_the_closed_form_for_a_linear_process():
    """Linear dynamics, constant metric: ``G = P^1/2 J_x P^-1/2`` is constant and does not move
    with ``u``, so the path form is ``|G v|`` for the straight path's unit direction ``v`` (no
    covering correction, no input term) and the input term is ``|P^1/2 J_u|`` exactly."""
    tau = 1.0
    P = np.array([[2.0, 0.3], [0.3, 1.0]])
    met = ConstantMetric(P, tau, 0.2)
    model, plant = Linear(discretisation="euler"), Linear(discretisation="exact")
    doc = model_error_bound(met, model, plant, REGION, U_BOX, cells=4)
    assert np.allclose(doc["G_u_lo"], 0.0, atol=1e-9) and np.allclose(doc["G_u_hi"], 0.0,
                                                                       atol=1e-9)
    bound = ModelErrorBound(doc, model=model, plant=plant)
    assert bound.path_form and not ModelErrorBound(doc).path_form
    Ax, Bu = _exact_jacobians(tau)
    lam, V = np.linalg.eigh(P)
    half, inv = V @ np.diag(np.sqrt(lam)) @ V.T, V @ np.diag(1 / np.sqrt(lam)) @ V.T
    G = half @ (Ax - np.eye(2) - tau * A_LIN) @ inv
    gu_exact = np.linalg.norm(half @ (Bu - tau * B_LIN))
    x_star, x = np.array([0.4, 0.2]), np.array([-1.0, 1.3])
    path = x_star + np.linspace(0.0, 1.0, 33)[:, None] * (x - x_star)
    v = half @ (x - x_star)
    length = float(np.linalg.norm(v))
    gx, gu = bound.gammas(path, met.M, None, u_star=[0.32], length=length)
    assert gx == pytest.approx(np.linalg.norm(G @ v) / length, rel=1e-7)
    assert gu[0] == pytest.approx(gu_exact, rel=1e-7)
    gx_cells, _ = bound.gammas(path, met.M, None)
    assert gx <= gx_cells * (1 + 1e-9)  # the direction's norm, not the operator norm
    # and the bound itself: the plant's and the model's next states, exactly
    u = np.array([1.7])
    e = Ax @ x + Bu @ u - (x + tau * (A_LIN @ x + B_LIN @ u))
    b = bound.bound(path, length, u - 0.32, met.M, None, u_star=[0.32])
    assert np.linalg.norm(half @ e) <= b * (1 + 1e-9)


def test_the_linear_bound_is_never_exceeded_and_nearly_attained():
    """Fresh random samples of the exact (RK4) plant: observed / bound never above 1, and the
    worst close to 1 (the bound of a linear error map is its operator norm)."""
    P = np.array([[2.0, 0.3], [0.3, 1.0]])
    met = ConstantMetric(P, 1.0, 0.2)
    model, plant = Linear(discretisation="euler"), Linear(discretisation="exact")
    bound = ModelErrorBound(model_error_bound(met, model, plant, REGION, U_BOX, cells=4))
    out = recheck(bound, met, model, plant, REGION, U_BOX, 300, np.random.default_rng(3),
                  MultiStartDistance(met, 2, 8, REGION))
    assert out["checked"] > 200 and out["exceeded"] == 0
    assert 0.3 < out["worst_ratio"] <= 1.0


def test_the_padded_cells_are_each_segments_cells_in_order():
    """The path form's cells, counted per segment in a mixed radix (``_padded_cells``), against
    :meth:`ModelErrorBound.segment_cells` (itertools' product of each state's range): the same
    cells in the same order, each list padded with its first cell, on random paths."""
    P = np.array([[2.0, 0.3], [0.3, 1.0]])
    met = ConstantMetric(P, 1.0, 0.2)
    model, plant = Linear(discretisation="euler"), Linear(discretisation="exact")
    bound = ModelErrorBound(model_error_bound(met, model, plant, REGION, U_BOX, cells=4))
    rng = np.random.default_rng(21)
    lo, hi = np.asarray(REGION, float).T
    for _ in range(100):
        S = int(rng.integers(1, 60))
        path = np.clip(lo + (hi - lo) * rng.random(2)
                       + np.cumsum(rng.normal(0, 0.2 * (hi - lo), (S, 2)), axis=0), lo, hi)
        cells, padded = bound.segment_cells(path), bound._padded_cells(path)
        assert padded.shape == (len(cells), max(len(c) for c in cells), 2)
        for c, row in zip(cells, padded, strict=True):
            assert np.array_equal(row[:len(c)], c) and (row[len(c):] == c[0]).all()


def test_the_tanks_bound_holds_on_fresh_plant_samples(paper_config, paper_metrics):
    """The tank metric (tau = 1 s, beta = 0.3): the bound against 200 fresh samples of the
    exact plant (the ODE by RK4), with an independent distance of another degree."""
    met = paper_metrics[(1.0, 0.3)]
    cfg = paper_config
    model = processes.process_from(cfg, "mpc")
    plant = processes.make_process(cfg["plant"]["model"], cfg["plant"]["params"], "exact")
    doc = model_error_bound(met, model, plant, cfg["region"]["x"], cfg["bounds"]["u"], cells=12)
    assert doc["unbounded_cells"] == 0 and 0 < doc["gamma_x_max"] < 1.0
    bound = ModelErrorBound(doc)
    out = recheck(bound, met, model, plant, cfg["region"]["x"], cfg["bounds"]["u"], 200,
                  np.random.default_rng(11),
                  MultiStartDistance(met, 2, 10, np.asarray(cfg["region"]["x"], float)))
    assert out["form"] == "path" and out["checked"] >= 150
    assert out["exceeded"] == 0 and out["worst_ratio"] < 1.0
    assert out["cells_exceeded"] == 0 and out["cells_worst_ratio"] <= out["worst_ratio"]


def test_the_cstr_path_bound_holds_on_fresh_plant_samples():
    """The CSTR (Arrhenius kinetics; its flow's derivative moves with the coolant temperature):
    a metric certified at tau = 1.5 s, the path form against 400 fresh samples of the exact
    plant with an independent distance, never exceeded; tighter than the cells in median."""
    from ccmpc.study import config as cc
    from ccmpc.synthesis import dccm
    from ccmpc.synthesis.metric import Metric

    cfg = cc.load(Path(__file__).resolve().parent.parent / "config" / "cstr.yaml")
    model = processes.process_from(cfg, "mpc")
    plant = processes.make_process("cstr", cfg["plant"]["params"], "exact")
    doc = dccm.synthesise(model, 0.025, 0.05, cfg["region"], cfg["synthesis"],
                          bounds=cfg["bounds"], plant=cfg["plant"])
    assert doc["status"] == "optimal"
    met = Metric(doc, "<cstr>")
    region = np.asarray(cfg["region"]["x"], float)
    me = model_error_bound(met, model, plant, region, cfg["bounds"]["u"], cells=12)
    out = recheck(ModelErrorBound(me), met, model, plant, region, cfg["bounds"]["u"], 400,
                  np.random.default_rng(5), MultiStartDistance(met, 2, 10, region))
    assert out["form"] == "path" and out["checked"] >= 250
    assert out["exceeded"] == 0 and out["cells_exceeded"] == 0
    assert out["median_ratio"] > 0.02  # not vacuous


def test_a_malformed_bound_names_its_source():
    with pytest.raises(ValueError, match=r"m\.json: model_error"):
        ModelErrorBound({"region": [[0, 1]]}, "m.json")


@pytest.mark.parametrize("form", ["cells", "path"])
def test_the_margin_makes_the_exact_plant_contract(form):
    """The linear process with the MPC on its Euler model and the plant its exact flow: with
    the margin every step solved without relaxation contracts at sqrt(1 - beta) on the plant
    (distance in the constant metric: closed form), without it the model's active constraint
    is violated on the plant."""
    beta, tau = 0.3, 1.0
    P = np.eye(2)
    met = ConstantMetric(P, tau, beta)
    model, plant = Linear(discretisation="euler"), Linear(discretisation="exact")
    met.doc = {"model_error": model_error_bound(met, model, plant, REGION, U_BOX, cells=8)}
    rate = math.sqrt(1 - beta)
    scen = Scenario.from_config({"x0": [-1.5, -0.75], "t_end": 12.0,
                                 "targets": [{"t": 0.0, "x": [1.0, 0.5]}]})
    ratios = {}
    for on in (False, True):
        settings = MPCSettings(margin=MarginSettings(enabled=on))
        segs = [Segment(tau, 1, beta, met), Segment(tau, 2, beta, met)]
        mpc = ImplicitContractionMPC(model, segs,
                                     REGION, U_BOX, path_bounds=REGION, settings=settings,
                                     model_error=ModelErrorBound(
                                         met.doc["model_error"],
                                         **({"model": model, "plant": plant}
                                            if form == "path" else {})))
        res = simulate(plant, MPCPolicy(mpc, name="mpc"), scen, 1.0, U_BOX)
        tr = res.trajectory
        x = tr[["x1", "x2"]].to_numpy()
        d = np.linalg.norm(x - np.array([1.0, 0.5]), axis=1)  # |.|_P with P = I
        ok = (~tr["relaxed"].to_numpy()[:-1]) & (d[:-1] > 1e-6)
        ratios[on] = (d[1:] / np.maximum(d[:-1], 1e-300))[ok]
    assert len(ratios[True]) >= 5
    assert ratios[True].max() <= rate * (1 + 1e-6)
    assert ratios[False].max() > rate  # the paper's formulation: the model contracts, not the plant


# ---- the stored bound's loader: one line naming the file and the field -----------------------
@pytest.fixture(scope="module")
def linear_bound_doc() -> dict:
    """A real stored bound (the linear process, constant metric, 2 x 2 cells)."""
    met = ConstantMetric(np.array([[2.0, 0.3], [0.3, 1.0]]), 1.0, 0.2)
    return model_error_bound(met, Linear(discretisation="euler"),
                             Linear(discretisation="exact"), REGION, U_BOX, cells=2)


def _cells(value, k=0):
    """Set cell ``k`` of a per-cell list to ``value``."""
    def edit(doc, key):
        doc[key][k] = value(doc[key][k]) if callable(value) else value
    return edit


BAD_BOUNDS = [  # (key, edit(doc, key), field named in the message)
    ("gamma_x", _cells(math.nan), "gamma_x: NaN"),
    ("gamma_x", _cells(-0.1), "gamma_x: negative"),
    ("gamma_u", lambda d, k: d.__setitem__(k, [None] * len(d[k])), "gamma_u: null in every"),
    ("gamma_u", _cells(lambda r: [-1.0] * len(r)), "gamma_u: negative"),
    ("gamma_u", _cells(lambda r: [math.nan] * len(r)), "gamma_u: NaN"),
    ("h_x", _cells(-1.0), "h_x: negative"),
    ("kappa", lambda d, k: d.__setitem__(k, [[math.nan]]), "kappa: NaN"),
    ("G_hi", lambda d, k: d.__setitem__(k, [[v - 10.0 for v in r] for r in d["G_lo"]]),
     "G_lo/G_hi: hi below lo"),
    ("tau", lambda d, k: d.__setitem__(k, 0.0), "tau: must be a positive"),
    ("tau", lambda d, k: d.__setitem__(k, "one"), "model_error.tau: could not convert"),
    ("region", lambda d, k: d.__setitem__(k, [[1.0, -1.0], [0.0, 1.0]]), "region: must be"),
    ("cells", lambda d, k: d.__setitem__(k, [0, 2]), "model_error.gamma_x: cannot reshape"),
    ("disturbance_gain", lambda d, k: d.__setitem__(k, math.inf), "disturbance_gain"),
    ("disturbance_scale", lambda d, k: d.__setitem__(k, [1.0, 0.0]), "disturbance_scale"),
    ("w_states", lambda d, k: d.__setitem__(k, [5]), "w_states: must be distinct"),
    ("h_u", lambda d, k: d.pop(k), "model_error.h_u: missing"),
    ("gamma_x", lambda d, k: d.__setitem__(k, 3), "model_error.gamma_x: "),
    ("G_u_hi", lambda d, k: d.__setitem__(k, d[k][:1]), "model_error.G_u_hi: cannot reshape"),
]


@pytest.mark.parametrize(("key", "edit", "what"), BAD_BOUNDS,
                         ids=[f"{k}-{i}" for i, (k, _, _) in enumerate(BAD_BOUNDS)])
def test_a_bad_stored_bound_is_one_line_naming_the_file_and_field(linear_bound_doc, key, edit,
                                                                   what):
    import copy

    doc = copy.deepcopy(linear_bound_doc)
    ModelErrorBound(doc, "m.json")  # the real bound loads
    edit(doc, key)
    with pytest.raises(ValueError) as err:
        ModelErrorBound(doc, "m.json")
    text = str(err.value)
    assert text.startswith("m.json: model_error") and what in text and "\n" not in text, text


def test_bound_of_checks_the_bound_against_its_metric(linear_bound_doc):
    from types import SimpleNamespace

    from ccmpc.synthesis.model_error import bound_of

    def metric(n=2, m=1, tau=1.0, doc=linear_bound_doc):
        return SimpleNamespace(n=n, m=m, tau=tau, source="t.json",
                               doc={} if doc is None else {"model_error": doc})

    assert bound_of(metric(doc=None)) is None
    assert bound_of(metric()).gamma_u.shape == (2, 2, 1)
    for kwargs, what in (({"n": 3}, "model_error.cells: a bound of 2 states"),
                         ({"m": 2}, "model_error.gamma_u: a bound of 1 inputs"),
                         ({"tau": 0.5}, "model_error.tau: 1, the metric's tau is 0.5"),
                         ({"doc": [1, 2]}, "model_error: must be an object")):
        with pytest.raises(ValueError, match=f"^t.json: {what}"):
            bound_of(metric(**kwargs))
