"""Study configuration: loading, schema and semantic validation.

The JSON schema (``config.schema.yaml``, package data beside this module; the workflow's
``workflow/schemas/config.schema.yaml`` links to it) checks types, enums, signs and unknown
keys; :func:`validate` then checks what a schema cannot express (interval order, region inside
bounds, targets that are equilibria reachable with ``u`` in ``U``, a ``workdir`` inside the
checkout, the process of ``plant.model`` importable from ``plant.module``, ...). Every failure
raises :class:`ConfigError` whose message is one line naming the offending field. The runs a
valid config describes, and their paths, are :mod:`ccmpc.study.runs`.
"""

from __future__ import annotations

import copy
import math
import os
import re
from collections.abc import Mapping
from importlib import resources
from pathlib import Path, PurePosixPath
from typing import Any

import jsonschema
import numpy as np
import yaml

from ccmpc.processes import (
    is_module_file,
    make_process,
    module_location,
    params_with_defaults,
    process_class,
)
from ccmpc.processes.base import Process
from ccmpc.study.errors import ConfigError
from ccmpc.study.runs import base_run_ids, fmt, is_close, predicted_steps

__all__ = ["SCHEMA_PATH", "ConfigError", "anchor_paths", "copy_tree", "default_schema", "load",
           "load_schema", "parse_yaml", "validate", "validate_schema", "workdir_path"]

SCHEMA_PATH = resources.files("ccmpc.study") / "config.schema.yaml"  # package data


def copy_tree(obj: Any) -> Any:
    """A deep copy of a config tree as plain dicts and lists (Snakemake hands in Mappings)."""
    if isinstance(obj, Mapping):
        return {str(k): copy_tree(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [copy_tree(v) for v in obj]
    return obj


def parse_yaml(text: str) -> Any:
    """YAML as ``yaml.safe_load`` reads it, by libyaml's loader where PyYAML has it (the same
    objects, five to ten times faster)."""
    return yaml.load(text, Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))


def load_schema(path: str | Path | None = None) -> dict:
    """The study's JSON schema (default: the package's)."""
    return parse_yaml((SCHEMA_PATH if path is None else Path(path)).read_text(encoding="utf-8"))


def anchor_paths(doc: Any, directory: str | Path) -> Any:
    """A config file's relative paths made absolute from the file's own ``directory``, in
    place: ``plant.module`` when it names a ``.py`` file (a module name is left alone)."""
    plant = doc.get("plant") if isinstance(doc, dict) else None
    module = plant.get("module") if isinstance(plant, dict) else None
    if isinstance(module, str) and is_module_file(module):
        plant["module"] = os.path.normpath(Path(directory).absolute() / Path(module).expanduser())
    return doc


def load(path: str | Path) -> dict:
    """Read a YAML config file (its relative paths from its directory, :func:`anchor_paths`)
    and :func:`validate` it."""
    path = Path(path)
    try:
        raw = parse_yaml(path.read_text())
    except FileNotFoundError:
        raise ConfigError(str(path), "file not found") from None
    except yaml.YAMLError as exc:
        raise ConfigError(str(path), f"not valid YAML ({str(exc).splitlines()[0]})") from None
    return validate(anchor_paths(raw, path.parent))


def _field(path) -> str:
    out = ""
    for part in path:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "<root>"


def _resolve(schema: dict, root: dict) -> dict:
    while "$ref" in schema:
        ref = schema["$ref"]
        node: Any = root
        for key in ref.lstrip("#/").split("/"):
            node = node[key]
        schema = {**node, **{k: v for k, v in schema.items() if k != "$ref"}}
    return schema


def _fill_defaults(instance: Any, schema: dict, root: dict) -> None:
    schema = _resolve(schema, root)
    if isinstance(instance, dict):
        props = schema.get("properties", {})
        for key, sub in props.items():
            sub_r = _resolve(sub, root)
            if key not in instance and "default" in sub_r:
                instance[key] = copy.deepcopy(sub_r["default"])
            if key in instance:
                _fill_defaults(instance[key], sub_r, root)
        extra = schema.get("additionalProperties")
        if isinstance(extra, dict):  # a mapping of named entries (``scenarios``)
            for key in instance.keys() - props.keys():
                _fill_defaults(instance[key], extra, root)
    elif isinstance(instance, list) and isinstance(schema.get("items"), dict):
        for item in instance:
            _fill_defaults(item, schema["items"], root)


def _full_pattern(validator, pattern: str, instance: Any, schema: dict):
    """The schema's ``pattern`` matched against the whole string (``re.fullmatch``): an id
    pattern's ``$`` alone would let a trailing newline through (``re.search``)."""
    if validator.is_type(instance, "string") and not re.fullmatch(pattern, instance):
        yield jsonschema.ValidationError(f"{instance!r} does not match {pattern!r}")


_Validator = jsonschema.validators.extend(jsonschema.Draft202012Validator,
                                          {"pattern": _full_pattern})


_DEFAULT: dict[str, Any] = {}
"""The package's schema and its validator, read once per process and again when the file
changes (its ``stat``): :func:`validate_schema` runs at every Snakemake start."""


def default_schema() -> tuple[dict, Any]:
    """``(schema, validator)`` of the package's schema, cached (do not modify the schema)."""
    try:
        st = os.stat(os.fspath(SCHEMA_PATH))
        key = (st.st_mtime_ns, st.st_size, st.st_ino)
    except (TypeError, OSError):  # not a plain file (a zipped package): read every time
        key = None
    if key is None or _DEFAULT.get("key") != key:
        schema = load_schema()
        _DEFAULT.update(key=key, schema=schema, validator=_Validator(schema))
    return _DEFAULT["schema"], _DEFAULT["validator"]


def validate_schema(cfg: Any, schema: dict | None = None) -> dict:
    """Check ``cfg`` against the JSON schema (default: the package's) and fill defaults; raise
    :class:`ConfigError`."""
    if schema is None:
        schema, validator = default_schema()
    else:
        validator = _Validator(schema)
    if not isinstance(cfg, dict):
        raise ConfigError("<root>", "the config must be a mapping")
    errors = list(validator.iter_errors(cfg))
    if errors:
        err = min(errors, key=lambda e: (len(e.absolute_path), str(e.absolute_path)))
        err = jsonschema.exceptions.best_match([err]) or err
        message = err.message
        if err.validator == "additionalProperties":
            message = f"unknown key ({message})"
        elif "propertyNames" in err.schema_path:  # a mapping's key (a scenario id)
            message = f"key {message}"
        raise ConfigError(_field(err.absolute_path), message.splitlines()[0])
    _check_finite(cfg)
    cfg = copy.deepcopy(cfg)
    _fill_defaults(cfg, schema, schema)
    return cfg


def _check_finite(node: Any, path: tuple = ()) -> None:
    """Every number is finite: JSON schema ranges let NaN through (every comparison with NaN is
    false) and infinity through an open bound (YAML ``.nan``, ``.inf``)."""
    if isinstance(node, dict):
        for key, value in node.items():
            _check_finite(value, (*path, key))
    elif isinstance(node, list):
        for i, value in enumerate(node):
            _check_finite(value, (*path, i))
    elif isinstance(node, float) and not math.isfinite(node):
        raise ConfigError(_field(path), f"{node} is not a finite number")


def _check_box(field: str, box: list, n: int) -> np.ndarray:
    if len(box) != n:
        raise ConfigError(field, f"needs {n} intervals (one per component), got {len(box)}")
    arr = np.asarray(box, float)
    for i, (lo, hi) in enumerate(arr):
        if not lo < hi:
            raise ConfigError(f"{field}[{i}]", f"lower bound {lo:g} must be below upper {hi:g}")
    return arr


def _check_point(field: str, x: list, box: np.ndarray, what: str) -> np.ndarray:
    if len(x) != len(box):
        raise ConfigError(field, f"needs {len(box)} components, got {len(x)}")
    arr = np.asarray(x, float)
    for i, (v, (lo, hi)) in enumerate(zip(arr, box, strict=True)):
        if not lo <= v <= hi:
            raise ConfigError(f"{field}[{i}]", f"{v:g} is outside {what} [{lo:g}, {hi:g}]")
    return arr


def _check_tau(field: str, tau: float, dt: float) -> None:
    ratio = tau / dt
    if round(ratio) < 1 or abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio):
        raise ConfigError(field, f"tau = {tau:g} must be a whole multiple of plant.dt = {dt:g}")


def _one_line_error(exc: Exception, default_field: str) -> ConfigError:
    """A ``ValueError`` of the form ``field: message`` as a :class:`ConfigError`."""
    text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    head, sep, rest = text.partition(": ")
    if sep and " " not in head:
        return ConfigError(head, rest)
    return ConfigError(default_field, text)


def validate(cfg: Any) -> dict:
    """Schema and semantic validation; returns a copy with defaults filled in.

    The process (``plant.model``) validates its own ``plant.params`` (its ``PARAMS_SCHEMA``,
    defaults filled in the returned copy) and completes partial targets (``null`` components,
    :meth:`ccmpc.processes.base.Process.complete_target`), so every later stage sees full
    equilibria.
    """
    cfg = validate_schema(cfg)
    _check_workdir(cfg)
    process = _plant_process(cfg["plant"])
    n, m = process.n, process.m
    boxes = _check_sets(cfg, process)
    base_ids = _validate_scenarios(cfg, process, boxes)
    _validate_robustness(cfg, base_ids, n)
    _validate_margin(cfg, "mpc.margin", cfg["mpc"].get("margin", {}), n)
    for key in ("u_ref", "u_scale"):
        vals = cfg["mpc"].get(key)
        if vals is not None and len(vals) != m:
            raise ConfigError(f"mpc.{key}", f"needs {m} components (one per input), "
                                            f"got {len(vals)}")
    _validate_intervals(cfg)
    _validate_scaling(cfg)
    return cfg


def _plant_process(plant: dict) -> Any:
    """The process of ``plant`` (its module imported first, its params validated and filled
    in ``plant``)."""
    try:  # plant.module imported (its processes registered) before the model is looked up
        if plant.get("module") is not None:
            plant["module"] = module_location(plant["module"])
        process_class(plant["model"], plant.get("module"))
    except ValueError as exc:
        raise _one_line_error(exc, "plant.model") from None
    try:
        plant["params"] = params_with_defaults(plant["model"], plant["params"])
        return make_process(plant["model"], plant["params"], plant["discretisation"])
    except (TypeError, ValueError) as exc:
        raise _one_line_error(exc, "plant.params") from None


def _check_sets(cfg: dict, process: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``bounds.x``, ``bounds.u`` and ``region.x`` as boxes, the region inside ``X`` and
    what the process's SOS route needs of it."""
    n, m = process.n, process.m
    xbox = _check_box("bounds.x", cfg["bounds"]["x"], n)
    ubox = _check_box("bounds.u", cfg["bounds"]["u"], m)
    rbox = _check_box("region.x", cfg["region"]["x"], n)
    for i in range(n):
        if rbox[i, 0] < xbox[i, 0] or rbox[i, 1] > xbox[i, 1]:
            raise ConfigError(f"region.x[{i}]", "the contraction region must lie inside bounds.x")
    try:  # what the process's SOS route needs of the region (tanks: no empty tank in it)
        process.sos_route(float(cfg["plant"]["dt"]), rbox)
    except ValueError as exc:
        raise _one_line_error(exc, "region.x") from None
    except NotImplementedError:  # a process without an SOS route: nothing to check here
        pass
    return xbox, ubox, rbox


def _validate_scenarios(cfg: dict, process: Any, boxes: tuple) -> list[str]:
    """The main scenario and every named one (their runs among the config's); returns the
    base run ids."""
    plant = cfg["plant"]
    xbox, ubox, rbox = boxes
    _validate_scenario("scenario", cfg["scenario"], process, plant["model"], xbox, ubox, rbox,
                       plant["dt"])
    base_ids = base_run_ids(cfg)
    for sid, scen in cfg["scenarios"].items():
        field = f"scenarios.{sid}"
        _validate_scenario(field, scen, process, plant["model"], xbox, ubox, rbox, plant["dt"])
        for j, rid in enumerate(scen["runs"]):
            if rid not in base_ids + ["sweep"]:
                raise ConfigError(f"{field}.runs[{j}]", f"{rid!r} is not a run of this config "
                                                        f"(main, a configured baseline or "
                                                        f"sweep: {', '.join(base_ids)}, sweep)")
    return base_ids


def _validate_intervals(cfg: dict) -> None:
    """Every segment's and swept interval a multiple of ``plant.dt``, the first one equal to
    it (the paper's ``tau_1 = tau_Delta``)."""
    dt = cfg["plant"]["dt"]
    for j, seg in enumerate(cfg["mpc"]["segments"]):
        _check_tau(f"mpc.segments[{j}].tau", seg["tau"], dt)
    # The first segment's interval is the sampling period (the paper's tau_1 = tau_Delta): the
    # hard first-step constraint, the envelope and the audit all count plant steps of dt.
    same = f"must equal plant.dt = {dt:g} (tau_1 = tau_Delta)"
    if not is_close(cfg["mpc"]["segments"][0]["tau"], dt):
        raise ConfigError("mpc.segments[0].tau", same)
    for j, tau in enumerate(cfg["sweep"].get("tau1", [])):
        if not is_close(tau, dt):
            raise ConfigError(f"sweep.tau1[{j}]", same)
    for key in ("tau1", "tau2"):
        for j, tau in enumerate(cfg["sweep"].get(key, [])):
            _check_tau(f"sweep.{key}[{j}]", tau, dt)
    if len(cfg["mpc"]["segments"]) < 2 and ("N2" in cfg["sweep"] or "tau2" in cfg["sweep"]):
        raise ConfigError("sweep", "sweeping N2/tau2 needs at least two mpc.segments")


_ESCAPE = "set allow_external_workdir: true for a directory elsewhere"


def _check_workdir(cfg: dict) -> None:
    """``workdir`` relative and inside the checkout (no ``..``), unless
    ``allow_external_workdir``."""
    if cfg["allow_external_workdir"]:
        return
    workdir = cfg["workdir"]
    posix = PurePosixPath(workdir.replace("\\", "/"))
    if os.path.isabs(workdir) or posix.is_absolute():
        raise ConfigError("workdir", f"{workdir!r} is absolute; a study's workdir is relative "
                                     f"to the checkout ({_ESCAPE})")
    if ".." in posix.parts:
        raise ConfigError("workdir", f"{workdir!r} leads out of the checkout ('..'; {_ESCAPE})")


def workdir_path(cfg: Mapping, checkout: str | Path) -> str:
    """The study's ``workdir`` as an absolute path from the ``checkout`` (the Snakefile's
    directory); a relative one that resolves outside it (a symlink) is a :class:`ConfigError`
    unless ``allow_external_workdir``."""
    root = Path(checkout).resolve()
    path = root / cfg["workdir"]
    if not cfg.get("allow_external_workdir"):
        real = path.resolve()
        if real != root and root not in real.parents:
            raise ConfigError("workdir", f"{cfg['workdir']!r} resolves to {real}, outside the "
                                         f"checkout {root} ({_ESCAPE})")
    return str(path)


def _validate_scenario(field: str, scen: dict, process: Process, model: str, xbox: np.ndarray,
                       ubox: np.ndarray, rbox: np.ndarray, dt: float | None = None) -> None:
    """A scenario (``scenario`` or ``scenarios.<id>``, named by ``field``): ``x0`` in
    ``bounds.x``; target times from 0, increasing strictly, before ``t_end``; every target an
    equilibrium of the process (``null`` components completed in place) inside ``region.x``,
    held by a ``u*`` in ``bounds.u``."""
    n = process.n
    _check_point(f"{field}.x0", scen["x0"], xbox, "bounds.x")
    if dt is not None and not scen["t_end"] >= dt:
        raise ConfigError(f"{field}.t_end", f"{scen['t_end']:g} is shorter than one sampling "
                                            f"period plant.dt = {dt:g}")
    price = scen.get("price") or []
    if price and price[0]["t"] != 0:
        raise ConfigError(f"{field}.price[0].t", "the first price must take effect at t = 0")
    for j, entry in enumerate(price):
        if j and not entry["t"] > price[j - 1]["t"]:
            raise ConfigError(f"{field}.price[{j}].t", "price times must increase strictly")
        if not entry["t"] < scen["t_end"]:
            raise ConfigError(f"{field}.price[{j}].t",
                              f"must be before {field}.t_end = {scen['t_end']:g}")
    targets = scen["targets"]
    if targets[0]["t"] != 0:
        raise ConfigError(f"{field}.targets[0].t", "the first target must take effect at t = 0")
    for j, tgt in enumerate(targets):
        f = f"{field}.targets[{j}]"
        if j and not tgt["t"] > targets[j - 1]["t"]:
            raise ConfigError(f"{f}.t", "target times must increase strictly")
        if not tgt["t"] < scen["t_end"]:
            raise ConfigError(f"{f}.t", f"must be before {field}.t_end = {scen['t_end']:g}")
        if len(tgt["x"]) != n:
            raise ConfigError(f"{f}.x", f"needs {n} components, got {len(tgt['x'])}")
        if None not in tgt["x"]:  # a full target: a component outside the region is named
            _check_point(f"{f}.x", tgt["x"], rbox, "the contraction region region.x")
        try:
            with np.errstate(all="ignore"):  # e.g. exp overflow far off: one error line only
                full = process.complete_target(list(tgt["x"]))
        except (TypeError, ValueError, ZeroDivisionError, FloatingPointError) as exc:
            raise ConfigError(f"{f}.x", str(exc).splitlines()[0]) from None
        if not np.all(np.isfinite(full)):
            raise ConfigError(f"{f}.x", f"{model} has no equilibrium matching {tgt['x']}")
        tgt["x"] = [float(v) for v in full]
        x_star = _check_point(f"{f}.x", tgt["x"], rbox, "the contraction region region.x")
        residual = process.equilibrium_residual(x_star)
        if residual > 1e-9 * max(1.0, float(np.linalg.norm(x_star))):
            raise ConfigError(f"{f}.x", f"not an equilibrium of {model} "
                                        f"(residual {residual:.3g}); no constant u holds it")
        u_star = process.equilibrium_input(x_star)
        for i, (v, (lo, hi)) in enumerate(zip(u_star, ubox, strict=True)):
            if not lo <= v <= hi:
                raise ConfigError(f"{f}.x", f"needs u*[{i}] = {v:.4g}, outside bounds.u "
                                            f"[{lo:g}, {hi:g}]")


def _validate_robustness(cfg: dict, base_ids: list[str], n: int) -> None:
    """``robustness``: its runs are base runs of this config; each case's disturbance names
    parameters the process knows (validated by its ``PARAMS_SCHEMA``), has one ``rate`` per
    state and takes effect before ``scenario.t_end``; ``noise_std`` has one value or one per
    state."""
    rob = cfg.get("robustness", {})
    for j, rid in enumerate(rob.get("runs", [])):
        if rid not in base_ids:
            raise ConfigError(f"robustness.runs[{j}]", f"{rid!r} is not a run of this config "
                                                       f"(main or a configured baseline: "
                                                       f"{', '.join(base_ids)})")
    model = cfg["plant"]["model"]
    for cid, case in rob.get("cases", {}).items():
        f = f"robustness.cases.{cid}"
        dist = case.get("disturbance")
        if dist and dist.get("rate") is not None and len(dist["rate"]) != n:
            raise ConfigError(f"{f}.disturbance.rate", f"needs {n} components (one per state), "
                                                       f"got {len(dist['rate'])}")
        if dist and dist.get("params"):
            unknown = sorted(set(dist["params"]) - set(cfg["plant"]["params"]))
            if unknown:
                raise ConfigError(f"{f}.disturbance.params",
                                  f"{unknown[0]!r} is not a parameter of {model} "
                                  f"(known: {', '.join(sorted(cfg['plant']['params']))})")
            try:
                params = params_with_defaults(model, {**cfg["plant"]["params"],
                                                      **dist["params"]})
                make_process(model, params, case["plant"])
            except (TypeError, ValueError) as exc:
                err = _one_line_error(exc, f"{f}.disturbance.params")
                field = err.field.replace("plant.params", f"{f}.disturbance.params", 1)
                raise ConfigError(field, str(err).split(": ", 2)[-1]) from None
        if dist and not dist["t"] < cfg["scenario"]["t_end"]:
            raise ConfigError(f"{f}.disturbance.t", f"must be before scenario.t_end = "
                                                    f"{cfg['scenario']['t_end']:g}")
        std = case.get("noise_std")
        if isinstance(std, list) and len(std) not in (1, n):
            raise ConfigError(f"{f}.noise_std", f"needs 1 or {n} components (one per state), "
                                                f"got {len(std)}")
        if case.get("margin"):
            margin = {**cfg["mpc"].get("margin", {}), **case["margin"]}
            _validate_margin(cfg, f"{f}.margin", margin, n)
            _check_disturbance_bound(cfg, f, dist, margin, n)


def _validate_margin(cfg: dict, field: str, margin: dict, n: int) -> None:
    """A model-error margin (``mpc.margin`` or a case's): its disturbance bound has one value
    per state. (Rates are not constrained: a ``constraint_beta`` not above ``beta`` leaves no
    room for a declared disturbance, and the run reports the ball's radius as infinite.)"""
    if not margin.get("enabled"):
        return
    wbar = margin.get("disturbance_bound")
    if wbar is not None and len(wbar) != n:
        raise ConfigError(f"{field}.disturbance_bound", f"needs {n} components (one per "
                                                        f"state), got {len(wbar)}")


def _check_disturbance_bound(cfg: dict, f: str, dist: dict | None, margin: dict, n: int) -> None:
    """The case's disturbance within its declared bound: a ``rate`` component by component; a
    change of ``params`` as the largest change of the vector field over the region (sampled on
    a grid of 21 points per state)."""
    wbar = margin.get("disturbance_bound")
    if not dist:
        return
    if wbar is None:
        if margin.get("enabled"):
            raise ConfigError(f"{f}.margin.disturbance_bound",
                              "the case has a disturbance: declare its bound")
        return
    wbar = np.asarray(wbar, float)
    w = np.zeros(n)
    if dist.get("rate") is not None:
        w += np.abs(np.asarray(dist["rate"], float))
    if dist.get("params"):
        model = cfg["plant"]["model"]
        nominal = make_process(model, cfg["plant"]["params"], "euler")
        moved = make_process(model, params_with_defaults(
            model, {**cfg["plant"]["params"], **dist["params"]}), "euler")
        box = np.asarray(cfg["region"]["x"], float)
        axes = [np.linspace(lo, hi, 21) for lo, hi in box]
        X = np.stack([a.ravel() for a in np.meshgrid(*axes, indexing="ij")], axis=1)
        w += np.abs(moved.rhs_batch(X)[0] - nominal.rhs_batch(X)[0]).max(axis=0)
        umax = np.abs(np.asarray(cfg["bounds"]["u"], float)).max(axis=1)
        w += np.abs(np.asarray(moved.B_c, float) - np.asarray(nominal.B_c, float)) @ umax
    over = np.flatnonzero(w > wbar * (1 + 1e-12))
    if len(over):
        i = int(over[0])
        raise ConfigError(f"{f}.margin.disturbance_bound",
                          f"component {i} is {wbar[i]:g}, but the case's disturbance reaches "
                          f"{w[i]:.4g} over the region")


def _validate_scaling(cfg: dict) -> None:
    """``scaling``: ``N_last`` needs a multi-timescale main MPC; every ``timescales`` list starts
    at ``tau_1 = plant.dt``, has whole multiples of ``dt`` increasing strictly, and all lists
    predict the same ``k_hat`` (the series compares ``p`` at a fixed horizon)."""
    sc = cfg.get("scaling", {})
    dt = float(cfg["plant"]["dt"])
    if sc.get("N_last") and len(cfg["mpc"]["segments"]) < 2:
        raise ConfigError("scaling.N_last", "varying the last segment's N needs at least two "
                                            "mpc.segments (a multi-timescale MPC)")
    first_k, seen = None, {}
    for j, lst in enumerate(sc.get("timescales", [])):
        f = f"scaling.timescales[{j}]"
        for i, seg in enumerate(lst):
            _check_tau(f"{f}[{i}].tau", seg["tau"], dt)
            if i and not seg["tau"] > lst[i - 1]["tau"]:
                raise ConfigError(f"{f}[{i}].tau", f"tau = {seg['tau']:g} must exceed the "
                                                   f"previous segment's {lst[i - 1]['tau']:g} "
                                                   "(p counts distinct timescales)")
        if not is_close(lst[0]["tau"], dt):
            raise ConfigError(f"{f}[0].tau", f"must equal plant.dt = {dt:g} (tau_1 = tau_Delta)")
        k = predicted_steps(lst, dt)
        if first_k is None:
            first_k = k
        elif k != first_k:
            raise ConfigError(f, f"predicts k_hat = {k} plant steps, scaling.timescales[0] "
                                 f"{first_k}: every list needs the same k_hat")
        horizon = tuple((fmt(s["tau"]), int(s["N"])) for s in lst)
        if horizon in seen:
            raise ConfigError(f, f"the same segments N x tau as scaling.timescales"
                                 f"[{seen[horizon]}] (one run id per horizon)")
        seen[horizon] = j
