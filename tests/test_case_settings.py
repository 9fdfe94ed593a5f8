"""The case config is typed at the boundary: :meth:`CaseSettings.from_config` parses it once
when a run is built, and every constructor of the run takes its typed pieces, never the config.

The parser gives the schema's defaults (the settings dataclasses') and every piece of a case
(processes, sets, scenario, cost, price, margin, perturbations); a walk of a run from its config
to the controllers parses each piece once and hands no constructor the config or a part of it.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Mapping
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from ccmpc.control import contraction, economic, mpc
from ccmpc.control.economics import CostSettings, PriceProfile
from ccmpc.control.settings import EconomicMPCSettings, MarginSettings, MPCSettings
from ccmpc.simulation import case as sc
from ccmpc.simulation.loop import ContractionPolicy, MPCPolicy, Scenario
from ccmpc.study import config as cc
from ccmpc.study import runs as cr
from ccmpc.synthesis import model_error

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def quick() -> dict:
    return cc.load(ROOT / "config" / "quick.yaml")


def _parts(obj, out: set | None = None) -> set:
    """``id`` of every dict and list of a config, itself included."""
    out = set() if out is None else out
    if isinstance(obj, (dict, list)):
        out.add(id(obj))
        for v in obj.values() if isinstance(obj, dict) else obj:
            _parts(v, out)
    return out


def test_the_parser_gives_the_schema_defaults(quick):
    """quick.yaml sets no option of the MPC: its main run's settings are the dataclasses'
    defaults (the schema's), its cost the paper's, no price, margin or perturbation."""
    s = sc.CaseSettings.from_config(cr.case_config(quick, "main"))
    assert s.mpc == MPCSettings() and s.economic == EconomicMPCSettings()
    assert s.margin == MarginSettings() and s.exact is None
    assert s.cost == CostSettings() and s.price is None
    assert (s.disturbance, s.noise) == (None, None)
    audit = cc.load_schema()["properties"]["audit"]["properties"]["geodesic_degree"]
    assert s.audit_degree == audit["default"]
    assert (s.plant.name, s.plant.discretisation) == ("coupled_tanks", "euler")
    assert (s.model.name, s.model.discretisation) == ("coupled_tanks", "euler")
    assert s.plant is not s.model and s.dt == 1.0
    np.testing.assert_array_equal(s.x_bounds, quick["bounds"]["x"])
    np.testing.assert_array_equal(s.u_bounds, quick["bounds"]["u"])
    np.testing.assert_array_equal(s.region, quick["region"]["x"])
    assert not any(a.flags.writeable for a in (s.x_bounds, s.u_bounds, s.region))
    np.testing.assert_array_equal(s.scenario.x0, quick["scenario"]["x0"])
    assert s.scenario.t_end == quick["scenario"]["t_end"]


def test_the_parser_reads_every_piece_of_a_case(quick):
    """A named scenario's price, a robustness case's plant, disturbance, noise and margin, the
    CSTR's scaled cost and options, each as its typed piece."""
    priced = sc.CaseSettings.from_config(cr.case_config(quick, "scenario-priced/main"))
    assert priced.price == PriceProfile((0.0, 25.0, 35.0), (1.0, 5.0, 1.0))
    perturbed = sc.CaseSettings.from_config(cr.case_config(quick, "robust-all/main"))
    assert perturbed.plant.discretisation == "exact" and perturbed.model.discretisation == "euler"
    assert perturbed.disturbance.t == 25.0
    np.testing.assert_array_equal(perturbed.disturbance.rate, [0.0, -0.05])
    np.testing.assert_array_equal(perturbed.noise.std, [0.05, 0.05])
    assert perturbed.noise.seed == 1 and not perturbed.margin.enabled
    margin = sc.CaseSettings.from_config(cr.case_config(quick, "robust-exact_margin/main"))
    assert margin.margin == MarginSettings(enabled=True, metric_beta=0.35)
    assert margin.exact.discretisation == "exact" and margin.exact is not margin.plant
    cstr = cc.load(ROOT / "config" / "cstr_quick.yaml")
    s = sc.CaseSettings.from_config(cr.case_config(cstr, "main"))
    assert s.cost == CostSettings("input_energy", (300.0,), (10.0,))
    assert s.mpc == MPCSettings.from_config(cstr["mpc"])
    assert s.economic == EconomicMPCSettings.from_config(cstr["mpc"])


def test_build_policy_takes_the_parsed_settings_only(quick):
    with pytest.raises(TypeError, match="CaseSettings.from_config"):
        sc.build_policy(cr.run_spec(quick, "main").as_dict(), quick, [None])


class _Recorder:
    """Stands in for a constructor: records its arguments (``calls``)."""

    def __init__(self, calls: list, name: str):
        self.calls, self.name = calls, name

    def __call__(self, *args, **kwargs):
        self.calls.append((self.name, args, kwargs))
        return SimpleNamespace(name=self.name, margin=True)


@pytest.mark.parametrize(("run_id", "built"), [
    ("main", {"ContractionController", "ImplicitContractionMPC"}),
    ("robust-exact_margin/main", {"ContractionController", "ImplicitContractionMPC",
                                  "ModelErrorBound"}),
    ("baseline-unconstrained", {"ContractionController", "EconomicMPC"}),
    ("baseline-contraction_controller", {"ContractionController"}),
])
def test_no_constructor_of_a_policy_is_handed_the_config(quick, monkeypatch, run_id, built):
    """build_policy hands the controllers (and the margin's bound) typed pieces: no argument is
    a mapping (but the metric artifact's own bound) and none is the config or a part of it."""
    calls: list = []
    for module, name in ((mpc, "ImplicitContractionMPC"), (economic, "EconomicMPC"),
                         (contraction, "ContractionController"),
                         (model_error, "ModelErrorBound")):
        monkeypatch.setattr(module, name, _Recorder(calls, name))
    cfg = cr.case_config(quick, run_id)
    parts = _parts(cfg)
    settings = sc.CaseSettings.from_config(cfg)
    spec = cfg["run"]
    bound = {"gamma_x": []}
    metric = SimpleNamespace(doc={"model_error": bound}, source="m.json")
    policy = sc.build_policy(spec, settings, [metric] * len(spec["segments"]))
    assert isinstance(policy, ContractionPolicy if len(built) == 1 else MPCPolicy)
    assert {name for name, _, _ in calls} == built
    for name, args, kwargs in calls:
        for value in (*args, *kwargs.values()):
            assert id(value) not in parts, (name, value)
            assert not isinstance(value, Mapping) or value is bound, (name, value)
            if isinstance(value, np.ndarray):
                assert not value.flags.writeable, name


def test_a_run_parses_its_config_once(paper_config, paper_metrics, monkeypatch):
    """run_case parses each piece of the config once (the settings, cost, price, scenario, the
    plant and the prediction model); the closed loop, its summary and audit see no part of
    the config."""
    counts: dict[str, int] = {}

    def counted(owner, name, label):
        real = getattr(owner, name)

        def wrapper(*args, **kwargs):
            counts[label] = counts.get(label, 0) + 1
            return real(*args, **kwargs)

        monkeypatch.setattr(owner, name, wrapper)

    parsers = {"CaseSettings": sc.CaseSettings, "MPCSettings": MPCSettings,
               "EconomicMPCSettings": EconomicMPCSettings, "CostSettings": CostSettings,
               "PriceProfile": PriceProfile, "Scenario": Scenario}
    for label, owner in parsers.items():
        counted(owner, "from_config", label)
    counted(sc, "make_process", "make_process")
    cfg = copy.deepcopy(cr.case_config(paper_config, "main"))
    cfg["scenario"]["t_end"] = 2.0
    cfg["mpc"]["compile"] = False
    parts, seen = _parts(cfg), []
    for name in ("simulate", "summarise", "audit", "margin_summary"):
        real = getattr(sc, name)

        def spy(*args, _real=real, _name=name, **kwargs):
            seen.append((_name, [*args, *kwargs.values()]))
            return _real(*args, **kwargs)

        monkeypatch.setattr(sc, name, spy)
    spec = cfg["run"]
    metrics = [paper_metrics[(s["tau"], 0.3)] for s in spec["segments"]]
    result, summary = sc.run_case(spec, cfg, metrics)
    assert counts == {**dict.fromkeys(parsers, 1), "make_process": 2}  # plant and model
    assert summary["solved_fraction"] == 1.0
    assert len(result.trajectory) == 3
    assert {name for name, _ in seen} == {"simulate", "summarise", "audit", "margin_summary"}
    for name, values in seen:
        assert not any(id(v) in parts or isinstance(v, Mapping) for v in values), name


def test_the_case_settings_are_frozen(quick):
    s = sc.CaseSettings.from_config(cr.case_config(quick, "main"))
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.dt = 2.0
