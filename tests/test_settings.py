"""The settings dataclasses are the one source of defaults: the config schema's ``mpc:`` defaults
equal them, and a config's ``mpc:`` section gives the settings the pipeline's runs use."""

import dataclasses

import pytest

from ccmpc.control.settings import (
    PROBLEM_KEYS,
    ContractionControllerSettings,
    EconomicMPCSettings,
    MarginSettings,
    MPCSettings,
)
from ccmpc.geodesic import DEFAULT_DEGREE
from ccmpc.study import config as cc


def _mpc_schema() -> dict:
    return cc.load_schema()["properties"]["mpc"]["properties"]


def _defaults(cls) -> dict:
    return {f.name: f.default for f in dataclasses.fields(cls)
            if f.default is not dataclasses.MISSING}


def test_every_schema_default_of_mpc_is_the_dataclass_default():
    schema, ours = _mpc_schema(), _defaults(MPCSettings)
    with_default = {k: v["default"] for k, v in schema.items() if "default" in v}
    assert with_default, "the schema's mpc section has no defaults"
    for key, value in with_default.items():
        if key == "margin":  # a nested section: its own defaults, below
            continue
        assert key in ours, f"mpc.{key}: a schema default that MPCSettings does not have"
        assert ours[key] == value and type(ours[key]) is type(value), key


def test_every_schema_default_of_the_margin_is_the_dataclass_default():
    schema = cc.load_schema()["$defs"]["margin"]["properties"]
    ours = _defaults(MarginSettings)
    assert set(schema) == set(ours)
    for key, sub in schema.items():
        assert ours[key] == sub["default"], key
    assert MPCSettings().margin == MarginSettings()


def test_every_schema_key_of_mpc_is_a_setting_or_problem_data():
    fields = {f.name for f in dataclasses.fields(MPCSettings)}
    assert set(_mpc_schema()) <= fields | set(PROBLEM_KEYS)


def test_the_shared_options_have_one_default():
    mpc, eco = _defaults(MPCSettings), _defaults(EconomicMPCSettings)
    for key in set(mpc) & set(eco):
        assert mpc[key] == eco[key], key
    assert ContractionControllerSettings().degree == DEFAULT_DEGREE


@pytest.mark.parametrize("name", ["config.yaml", "quick.yaml", "cstr.yaml"])
def test_from_config_gives_the_validated_values(name):
    cfg = cc.load(cc.SCHEMA_PATH.parents[2] / "config" / name)
    s = MPCSettings.from_config(cfg["mpc"])
    for key, value in cfg["mpc"].items():
        if key == "margin":
            assert s.margin == MarginSettings.from_config(value)
            assert dataclasses.asdict(s.margin).keys() == value.keys()
        elif key not in PROBLEM_KEYS:
            assert getattr(s, key) == value, key
    e = EconomicMPCSettings.from_config(cfg["mpc"])
    assert (e.max_iter, e.newton) == (cfg["mpc"]["max_iter"], cfg["mpc"]["newton"])


def test_the_paper_config_gets_the_schema_defaults():
    cfg = cc.load(cc.SCHEMA_PATH.parents[2] / "config" / "quick.yaml")
    s = MPCSettings.from_config(cfg["mpc"])
    assert (s.geodesic_degree, s.plan_constraints, s.penalty, s.max_iter, s.newton) == \
        (6, "relative", 1e4, 200, True)


@pytest.mark.parametrize(("section", "field"), [
    ({"plan_constraints": "loose"}, "mpc.plan_constraints"),
    ({"formulation": "paths"}, "mpc.formulation"),
    ({"discretisation": "rk4"}, "mpc.discretisation"),
    ({"horizon": 3}, "mpc.horizon"),
])
def test_bad_settings_name_their_field(section, field):
    with pytest.raises(ValueError, match=field.replace(".", r"\.")) as err:
        MPCSettings.from_config(section)
    assert "\n" not in str(err.value)


def test_a_config_with_the_paths_formulation_gets_one_line():
    cfg = cc.load(cc.SCHEMA_PATH.parents[2] / "config" / "quick.yaml")
    cfg["mpc"]["formulation"] = "paths"
    with pytest.raises(cc.ConfigError, match="mpc.formulation") as err:
        cc.validate(cfg)
    assert "\n" not in str(err.value)
