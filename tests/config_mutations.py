"""Hypothesis strategies: one mutation of a shipped study config, and the field it must name.

Every strategy starts from a raw copy of ``config/config.yaml`` (the coupled tanks) or
``config/cstr.yaml`` (the CSTR) and applies one change. :func:`invalid` draws a change that
makes the config invalid and knows the ``ConfigError.field`` the rejection must name;
:func:`valid` draws a change that keeps it valid. A drawn case is a :class:`Mutation`.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from hypothesis import assume
from hypothesis import strategies as st

from ccmpc.processes import make_process
from ccmpc.study import config as cc

ROOT = Path(__file__).resolve().parent.parent
RAW = {"tanks": yaml.safe_load((ROOT / "config" / "config.yaml").read_text()),
       "cstr": yaml.safe_load((ROOT / "config" / "cstr.yaml").read_text()),
       "quadtank": yaml.safe_load((ROOT / "config" / "quadtank.yaml").read_text())}
PROCESSES = tuple(RAW)
_DELETE = object()


@dataclass
class Mutation:
    kind: str
    process: str  # tanks | cstr | quadtank
    config: dict
    field: str | None  # the field the rejection names; None for a valid config
    what: str  # the change, for messages


def field_of(path: tuple) -> str:
    """The config's own spelling of a path (``scenario.targets[1].t``, ``<root>``)."""
    return cc._field(path)


def get(cfg: Any, path: tuple) -> Any:
    for key in path:
        cfg = cfg[key]
    return cfg


def put(cfg: dict, path: tuple, value: Any) -> dict:
    """``cfg`` with ``path`` set to ``value`` (or deleted, ``_DELETE``), creating mappings."""
    node = cfg
    for key in path[:-1]:
        if isinstance(node, dict) and key not in node:
            node[key] = {}
        node = node[key]
    if value is _DELETE:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return cfg


def base(proc: str) -> dict:
    return copy.deepcopy(RAW[proc])


def _process(proc: str):
    plant = RAW[proc]["plant"]
    return make_process(plant["model"], plant.get("params", {}),
                        plant.get("discretisation", "euler"))


PROCESS = {p: _process(p) for p in PROCESSES}


def scenarios_of(proc: str) -> list[tuple]:
    """Paths of the config's scenarios: the paper's ``scenario`` and each named one."""
    out = [("scenario",)]
    out += [("scenarios", sid) for sid in RAW[proc].get("scenarios", {})]
    return out


def _walk(node: Any, path: tuple = ()):
    yield path, node
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _walk(v, (*path, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _walk(v, (*path, i))


def _nullable(path: tuple) -> bool:
    """A target's component (``null``: completed by the process), or a margin's rate or
    disturbance bound (``null``: the segment's own / none declared)."""
    if len(path) >= 2 and path[-2] == "margin" and path[-1] in (
            "constraint_beta", "metric_beta", "disturbance_bound"):
        return True
    return len(path) >= 2 and path[-2] == "x" and any(p == "targets" for p in path)


NODES = {p: [path for path, _ in _walk(RAW[p]) if path] for p in PROCESSES}
KNOWN_KEYS = set()
for _path, _node in _walk(cc.load_schema()):
    if _path and _path[-1] == "properties" and isinstance(_node, dict):
        KNOWN_KEYS |= set(_node)
for _p in PROCESSES:
    KNOWN_KEYS |= set(PROCESS[_p].PARAMS_SCHEMA["properties"])
KNOWN_KEYS |= {"falling"}


# ------------------------------------------------------------------------------------------
# invalid configs
def _wrong_value(value: Any, path: tuple) -> st.SearchStrategy:
    if isinstance(value, bool):
        bad = [1, "yes", None, [True]]
    elif isinstance(value, (int, float)):
        bad = ["text", True, [1.0], {"v": 1.0}] + ([] if _nullable(path) else [None])
        if isinstance(value, int) and path[-1] in ("N", "arrhenius_degree") or (
                len(path) > 1 and path[-2] in ("N1", "N2", "k_hat", "N_last")):
            bad.append(1.5)  # an integer field
    elif isinstance(value, str):
        bad = [1, 2.5, True, None, ["text"]]
    elif isinstance(value, list):
        bad = ["text", 1.0, True, {"v": 1}]
    else:  # a mapping
        bad = ["text", 1.0, [1.0], True]
    return st.sampled_from(bad)


@st.composite
def wrong_type(draw) -> Mutation:
    proc = draw(st.sampled_from(PROCESSES))
    cfg = base(proc)
    path = draw(st.sampled_from(NODES[proc]))
    value = draw(_wrong_value(get(cfg, path), path))
    return Mutation("wrong_type", proc, put(cfg, path, value), field_of(path),
                    f"{field_of(path)} = {value!r}")


def _required(proc: str) -> list[tuple[tuple, str]]:
    cfg = RAW[proc]
    out = [((k,), "<root>") for k in ("plant", "bounds", "region", "scenario", "mpc", "sweep")]
    out += [(("plant", "model"), "plant"), (("bounds", "x"), "bounds"),
            (("bounds", "u"), "bounds"), (("region", "x"), "region")]
    out += [(("mpc", k), "mpc") for k in ("cost", "beta", "segments")]
    out += [(("sweep", k), "sweep") for k in ("beta", "N2", "tau2")]
    out += [(("plant", "params", k), "plant.params")
            for k in PROCESS[proc].PARAMS_SCHEMA.get("required", [])]
    for scen in scenarios_of(proc):
        out += [((*scen, k), field_of(scen)) for k in ("x0", "t_end", "targets")]
        for j in range(len(get(cfg, scen)["targets"])):
            tgt = (*scen, "targets", j)
            out += [((*tgt, k), field_of(tgt)) for k in ("t", "x")]
    for j in range(len(cfg["mpc"]["segments"])):
        seg = ("mpc", "segments", j)
        out += [((*seg, k), field_of(seg)) for k in ("tau", "N")]
    for i, lst in enumerate(cfg.get("scaling", {}).get("timescales", [])):
        for j in range(len(lst)):
            seg = ("scaling", "timescales", i, j)
            out += [((*seg, k), field_of(seg)) for k in ("tau", "N")]
    return out


REQUIRED = {p: _required(p) for p in PROCESSES}


@st.composite
def missing_key(draw) -> Mutation:
    proc = draw(st.sampled_from(PROCESSES))
    path, field = draw(st.sampled_from(REQUIRED[proc]))
    return Mutation("missing_key", proc, put(base(proc), path, _DELETE), field,
                    f"{field_of(path)} deleted")


# mappings with a fixed set of keys (not those of named entries, where a new key is a new entry)
NAMED_ENTRIES = ("scenarios", "cases", "solver")
_MAPPINGS = {p: [path for path, node in _walk(RAW[p]) if isinstance(node, dict)
                 and path[-1:] not in [(k,) for k in NAMED_ENTRIES]] for p in PROCESSES}


@st.composite
def unknown_key(draw) -> Mutation:
    proc = draw(st.sampled_from(PROCESSES))
    path = draw(st.sampled_from(_MAPPINGS[proc] + [("audit",), ("verification",)]))
    key = draw(st.from_regex(r"[a-z][a-z0-9_]{0,10}", fullmatch=True)
               .filter(lambda k: k not in KNOWN_KEYS))
    value = draw(st.one_of(st.integers(-5, 5), st.floats(-10, 10), st.booleans(),
                           st.text("abc", max_size=3)))
    cfg = put(base(proc), (*path, key), value)
    return Mutation("unknown_key", proc, cfg, field_of(path), f"{field_of((*path, key))} added")


def _below(lo: float, integer: bool, strict: bool) -> st.SearchStrategy:
    if integer:
        return st.integers(int(lo) - 10**6, int(lo) - (1 if not strict else 0))
    return st.floats(lo - 1e6, lo, exclude_max=not strict, allow_nan=False)


def _above(hi: float, integer: bool, strict: bool) -> st.SearchStrategy:
    if integer:
        return st.integers(int(hi) + (1 if not strict else 0), int(hi) + 10**6)
    return st.floats(hi, hi + 1e6, exclude_min=not strict, allow_nan=False)


def _ranges(proc: str) -> list[tuple[tuple, bool, float | None, float | None, bool, bool]]:
    """``(path, integer, lo, hi, lo_open, hi_open)`` of every range-checked field."""
    cfg = RAW[proc]
    pos = (0.0, None, True, False)
    out = [(("plant", "dt"), False, *pos), (("mpc", "beta"), False, 0.0, 1.0, True, False),
           (("mpc", "penalty"), False, *pos), (("mpc", "max_iter"), True, 1, None, False, False),
           (("mpc", "geodesic_degree"), True, 2, 32, False, False),
           (("audit", "geodesic_degree"), True, 2, 48, False, False),
           (("synthesis", "W_degree"), True, 0, 6, False, False),
           (("synthesis", "L_degree"), True, 0, 8, False, False),
           (("synthesis", "margin"), False, *pos), (("synthesis", "w_lo"), False, *pos),
           (("synthesis", "objective_slack"), False, 0.0, 1.0, False, True),
           (("synthesis", "bounds_grid"), True, 3, None, False, False),
           (("synthesis", "check_grid"), True, 2, None, False, False),
           (("verification", "grid"), True, 2, None, False, False),
           (("verification", "random"), True, 0, None, False, False),
           (("verification", "pairs"), True, 1, None, False, False),
           (("verification", "u_grid"), True, 2, None, False, False),
           (("verification", "seed"), True, 0, None, False, False)]
    schema = PROCESS[proc].PARAMS_SCHEMA["properties"]
    for k, sub in schema.items():
        if "exclusiveMinimum" in sub:
            out.append((("plant", "params", k), False, sub["exclusiveMinimum"], None, True, False))
        elif "exclusiveMaximum" in sub:
            out.append((("plant", "params", k), False, None, sub["exclusiveMaximum"], False, True))
        else:
            out.append((("plant", "params", k), True, sub["minimum"], sub["maximum"], False,
                        False))
    for scen in scenarios_of(proc):
        out.append(((*scen, "t_end"), False, *pos))
        for j in range(len(get(cfg, scen)["targets"])):
            out.append(((*scen, "targets", j, "t"), False, 0.0, None, False, False))
    for j in range(len(cfg["mpc"]["segments"])):
        out += [(("mpc", "segments", j, "tau"), False, *pos),
                (("mpc", "segments", j, "N"), True, 1, None, False, False),
                (("mpc", "segments", j, "beta"), False, 0.0, 1.0, True, False)]
    for key, integer in (("beta", False), ("N2", True), ("tau2", False)):
        for i in range(len(cfg["sweep"][key])):
            out.append((("sweep", key, i), integer, *((0.0, 1.0, True, False) if key == "beta"
                                                      else (1, None, False, False) if integer
                                                      else pos)))
    for key in ("k_hat", "N_last"):
        for i in range(len(cfg.get("scaling", {}).get(key, []))):
            out.append((("scaling", key, i), True, 1, None, False, False))
    return out


RANGES = {p: _ranges(p) for p in PROCESSES}


@st.composite
def out_of_range(draw) -> Mutation:
    proc = draw(st.sampled_from(PROCESSES))
    path, integer, lo, hi, lo_open, hi_open = draw(st.sampled_from(RANGES[proc]))
    sides = [s for s, b in (("below", lo), ("above", hi)) if b is not None]
    side = draw(st.sampled_from(sides))
    value = draw(_below(lo, integer, lo_open) if side == "below"
                 else _above(hi, integer, hi_open))
    return Mutation("out_of_range", proc, put(base(proc), path, value), field_of(path),
                    f"{field_of(path)} = {value!r}")


_BOXES = [("bounds", "x"), ("bounds", "u"), ("region", "x")]


@st.composite
def reversed_bounds(draw) -> Mutation:
    proc = draw(st.sampled_from(PROCESSES))
    cfg = base(proc)
    box = draw(st.sampled_from(_BOXES))
    i = draw(st.integers(0, len(get(cfg, box)) - 1))
    lo, hi = get(cfg, box)[i]
    interval = draw(st.sampled_from([[hi, lo], [lo, lo], [hi, hi]]))
    return Mutation("reversed_bounds", proc, put(cfg, (*box, i), interval),
                    field_of((*box, i)), f"{field_of((*box, i))} = {interval}")


@st.composite
def region_outside_bounds(draw) -> Mutation:
    proc = draw(st.sampled_from(PROCESSES))
    cfg = base(proc)
    i = draw(st.integers(0, len(cfg["region"]["x"]) - 1))
    (blo, bhi), (rlo, rhi) = cfg["bounds"]["x"][i], cfg["region"]["x"][i]
    d = draw(st.floats(1e-6, 1e3)) * (bhi - blo)
    interval = draw(st.sampled_from([[blo - d, rhi], [rlo, bhi + d], [blo - d, bhi + d]]))
    return Mutation("region_outside_bounds", proc, put(cfg, ("region", "x", i), interval),
                    f"region.x[{i}]", f"region.x[{i}] = {interval}")


def _outside(lo: float, hi: float) -> st.SearchStrategy:
    w = hi - lo
    return st.one_of(st.floats(lo - 100 * w, lo, exclude_max=True),
                     st.floats(hi, hi + 100 * w, exclude_min=True))


@st.composite
def x0_outside_bounds(draw) -> Mutation:
    proc = draw(st.sampled_from(PROCESSES))
    cfg = base(proc)
    scen = draw(st.sampled_from(scenarios_of(proc)))
    i = draw(st.integers(0, len(cfg["bounds"]["x"]) - 1))
    value = draw(_outside(*cfg["bounds"]["x"][i]))
    path = (*scen, "x0", i)
    return Mutation("x0_outside_bounds", proc, put(cfg, path, value), field_of(path),
                    f"{field_of(path)} = {value!r}")


def _completed(x: list) -> set[int]:
    """The components of a target the process completes: its ``null`` ones, or (a target
    given in full) the last."""
    free = {i for i, v in enumerate(x) if v is None}
    return free or {len(x) - 1}


def _complete(proc: str, x: list) -> list[float]:
    return [float(v) for v in PROCESS[proc].complete_target(list(x))]


@st.composite
def target_outside(draw) -> Mutation:
    """A target with a component outside the contraction region (and sometimes outside
    ``bounds.x`` too); the others inside it, given explicitly."""
    proc = draw(st.sampled_from(PROCESSES))
    cfg = base(proc)
    scen = draw(st.sampled_from(scenarios_of(proc)))
    targets = get(cfg, scen)["targets"]
    j = draw(st.integers(0, len(targets) - 1))
    x = _complete(proc, targets[j]["x"])
    i = draw(st.integers(0, len(x) - 1))
    lo, hi = cfg["region"]["x"][i]
    x[i] = draw(_outside(lo, hi))
    path = (*scen, "targets", j, "x")
    return Mutation("target_outside", proc, put(cfg, path, x), field_of((*path, i)),
                    f"{field_of(path)} = {x}")


@st.composite
def target_not_equilibrium(draw) -> Mutation:
    proc = draw(st.sampled_from(PROCESSES))
    cfg = base(proc)
    scen = draw(st.sampled_from(scenarios_of(proc)))
    targets = get(cfg, scen)["targets"]
    j = draw(st.integers(0, len(targets) - 1))
    region = cfg["region"]["x"]
    x = [draw(st.floats(lo, hi)) for lo, hi in region]
    free = _completed(targets[j]["x"])
    try:
        eq = PROCESS[proc].complete_target([None if i in free else v for i, v in enumerate(x)])
    except ValueError:  # no equilibrium with these given components: x is none either
        eq = None
    # far from the equilibrium with the given components (a relative 1e-3 of the region)
    assume(eq is None or any(abs(x[i] - eq[i]) > 1e-3 * (region[i][1] - region[i][0])
                             for i in free))
    path = (*scen, "targets", j, "x")
    return Mutation("target_not_equilibrium", proc, put(cfg, path, x), field_of(path),
                    f"{field_of(path)} = {x}")


def times_error(times: list[float], t_end: float, field: str) -> str | None:
    """The field of the first target time the scenario check refuses (None: all good)."""
    if times[0] != 0:
        return f"{field}.targets[0].t"
    for j, t in enumerate(times):
        if (j and not t > times[j - 1]) or not t < t_end:
            return f"{field}.targets[{j}].t"
    return None


@st.composite
def unsorted_times(draw) -> Mutation:
    proc = draw(st.sampled_from(PROCESSES))
    cfg = base(proc)
    scen = draw(st.sampled_from(scenarios_of(proc)))
    s = get(cfg, scen)
    times = [t["t"] for t in s["targets"]]
    how = draw(st.sampled_from(["swap", "repeat", "first_late", "past_end", "shuffle"]))
    if how == "swap":
        j = draw(st.integers(0, len(times) - 2))
        times[j], times[j + 1] = times[j + 1], times[j]
    elif how == "repeat":
        j = draw(st.integers(1, len(times) - 1))
        times[j] = draw(st.floats(0.0, times[j - 1]))
    elif how == "first_late":
        times[0] = draw(st.floats(1e-9, times[1] if len(times) > 1 else s["t_end"],
                                  exclude_max=True))
    elif how == "past_end":
        j = draw(st.integers(0, len(times) - 1))
        times[j] = draw(st.floats(s["t_end"], 10 * s["t_end"]))
    else:
        times = draw(st.permutations(times))
    field = times_error(times, s["t_end"], field_of(scen))
    assume(field is not None)
    for tgt, t in zip(s["targets"], times, strict=True):
        tgt["t"] = t
    return Mutation("unsorted_times", proc, cfg, field, f"{field_of(scen)} times {times}")


def _empty_lists(proc: str) -> list[tuple]:
    cfg = RAW[proc]
    out = [("sweep", k) for k in ("beta", "N2", "tau2", "N1", "tau1")]
    out += [("mpc", "segments"), ("bounds", "x"), ("bounds", "u"), ("region", "x")]
    for scen in scenarios_of(proc):
        out += [(*scen, "targets"), (*scen, "x0")]
        out += [(*scen, "targets", j, "x") for j in range(len(get(cfg, scen)["targets"]))]
        if scen[0] == "scenarios":
            out.append((*scen, "runs"))
    out += [("scaling", "timescales", i) for i in range(len(cfg["scaling"]["timescales"]))]
    out += [("mpc", k) for k in ("u_ref", "u_scale") if k in cfg["mpc"]]
    return out


EMPTY = {p: _empty_lists(p) for p in PROCESSES}


@st.composite
def empty_list(draw) -> Mutation:
    proc = draw(st.sampled_from(PROCESSES))
    path = draw(st.sampled_from(EMPTY[proc]))
    return Mutation("empty_list", proc, put(base(proc), path, []), field_of(path),
                    f"{field_of(path)} = []")


@st.composite
def wrong_length(draw) -> Mutation:
    """A state or input vector (or box) with a component too many or too few."""
    proc = draw(st.sampled_from(PROCESSES))
    cfg = base(proc)
    choices = [("bounds", "x"), ("bounds", "u"), ("region", "x"), ("mpc", "u_ref"),
               ("mpc", "u_scale")]
    for scen in scenarios_of(proc):
        choices += [(*scen, "x0")]
        choices += [(*scen, "targets", j, "x") for j in range(len(get(cfg, scen)["targets"]))]
    path = draw(st.sampled_from(choices))
    parent = get(cfg, path[:-1])
    value = list(parent[path[-1]]) if path[-1] in parent else [1.0]
    if len(value) > 1 and draw(st.booleans()):
        value = value[:-1]
    else:
        value += [value[-1]] * draw(st.integers(1, 3))
    return Mutation("wrong_length", proc, put(cfg, path, value), field_of(path),
                    f"{field_of(path)} = {value}")


_NUMERIC = {p: [path for path, node in _walk(RAW[p])
                if isinstance(node, (int, float)) and not isinstance(node, bool)]
            for p in PROCESSES}


@st.composite
def non_finite(draw) -> Mutation:
    proc = draw(st.sampled_from(PROCESSES))
    path = draw(st.sampled_from(_NUMERIC[proc]))
    value = draw(st.sampled_from([math.nan, math.inf, -math.inf]))
    return Mutation("non_finite", proc, put(base(proc), path, value), field_of(path),
                    f"{field_of(path)} = {value}")


INVALID_KINDS = {
    "wrong_type": wrong_type, "missing_key": missing_key, "unknown_key": unknown_key,
    "out_of_range": out_of_range, "reversed_bounds": reversed_bounds,
    "region_outside_bounds": region_outside_bounds, "x0_outside_bounds": x0_outside_bounds,
    "target_outside": target_outside, "target_not_equilibrium": target_not_equilibrium,
    "unsorted_times": unsorted_times, "empty_list": empty_list, "wrong_length": wrong_length,
    "non_finite": non_finite,
}


def invalid() -> st.SearchStrategy:
    return st.one_of(*[s() for s in INVALID_KINDS.values()])


# ------------------------------------------------------------------------------------------
# valid configs
@st.composite
def valid_beta(draw) -> Mutation:
    proc = draw(st.sampled_from(PROCESSES))
    beta = draw(st.floats(0.05, 0.95).map(lambda b: round(b, 3)))
    cfg = base(proc)
    return Mutation("valid_beta", proc, put(cfg, ("mpc", "beta"), beta), None,
                    f"mpc.beta = {beta}")


def _equilibrium_ok(proc: str, x: np.ndarray) -> bool:
    cfg = RAW[proc]
    region, ubox = np.asarray(cfg["region"]["x"]), np.asarray(cfg["bounds"]["u"])
    u = PROCESS[proc].equilibrium_input(x)
    return bool(np.all(np.isfinite(x)) and np.all((region[:, 0] <= x) & (x <= region[:, 1]))
                and np.all((ubox[:, 0] <= u) & (u <= ubox[:, 1])))


@st.composite
def valid_target(draw) -> Mutation:
    """A target replaced by another equilibrium in the region (computed by the process; given
    in full or with one component ``null``)."""
    proc = draw(st.sampled_from(PROCESSES))
    cfg = base(proc)
    scen = draw(st.sampled_from(scenarios_of(proc)))
    targets = get(cfg, scen)["targets"]
    j = draw(st.integers(0, len(targets) - 1))
    region = cfg["region"]["x"]
    free = _completed(targets[j]["x"])
    given = [i for i in range(len(region)) if i not in free]
    if len(given) == 1:  # one component given: any one of them
        given = [draw(st.integers(0, len(region) - 1))]
    partial = [None] * len(region)
    for i in given:
        partial[i] = round(draw(st.floats(*region[i])), 4)
    try:
        x = PROCESS[proc].complete_target(partial)
    except ValueError:
        assume(False)
    assume(_equilibrium_ok(proc, x))
    given = draw(st.sampled_from(["partial", "full"]))
    value = partial if given == "partial" else [float(c) for c in x]
    path = (*scen, "targets", j, "x")
    return Mutation("valid_target", proc, put(cfg, path, value), None,
                    f"{field_of(path)} = {value}")


@st.composite
def valid_x0(draw) -> Mutation:
    proc = draw(st.sampled_from(PROCESSES))
    cfg = base(proc)
    scen = draw(st.sampled_from(scenarios_of(proc)))
    x0 = [round(draw(st.floats(lo, hi)), 4) for lo, hi in cfg["bounds"]["x"]]
    return Mutation("valid_x0", proc, put(cfg, (*scen, "x0"), x0), None,
                    f"{field_of((*scen, 'x0'))} = {x0}")


@st.composite
def valid_times(draw) -> Mutation:
    proc = draw(st.sampled_from(PROCESSES))
    cfg = base(proc)
    scen = draw(st.sampled_from(scenarios_of(proc)))
    s = get(cfg, scen)
    k = len(s["targets"])
    inner = draw(st.lists(st.floats(0.01, 0.99).map(lambda f: round(f * s["t_end"], 3)),
                          min_size=k - 1, max_size=k - 1, unique=True))
    times = [0.0, *sorted(inner)]
    assume(times_error(times, s["t_end"], "") is None)
    for tgt, t in zip(s["targets"], times, strict=True):
        tgt["t"] = t
    return Mutation("valid_times", proc, cfg, None, f"{field_of(scen)} times {times}")


@st.composite
def valid_sweep(draw) -> Mutation:
    proc = draw(st.sampled_from(PROCESSES))
    cfg = base(proc)
    betas = draw(st.lists(st.floats(0.05, 0.95).map(lambda b: round(b, 2)), min_size=1,
                          max_size=3, unique=True))
    return Mutation("valid_sweep", proc, put(cfg, ("sweep", "beta"), betas), None,
                    f"sweep.beta = {betas}")


@st.composite
def valid_optional_deleted(draw) -> Mutation:
    proc = draw(st.sampled_from(PROCESSES))
    cfg = base(proc)
    options = [k for k in ("synthesis", "verification", "scaling", "scenarios", "baselines")
               if k in cfg]
    options += [("mpc", k) for k in ("discretisation", "u_ref", "u_scale") if k in cfg["mpc"]]
    key = draw(st.sampled_from(options))
    path = key if isinstance(key, tuple) else (key,)
    return Mutation("valid_optional_deleted", proc, put(cfg, path, _DELETE), None,
                    f"{field_of(path)} deleted")


VALID_KINDS = {"valid_beta": valid_beta, "valid_target": valid_target, "valid_x0": valid_x0,
               "valid_times": valid_times, "valid_sweep": valid_sweep,
               "valid_optional_deleted": valid_optional_deleted}


def valid() -> st.SearchStrategy:
    return st.one_of(*[s() for s in VALID_KINDS.values()])
