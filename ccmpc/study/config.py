"""Study configuration: loading, schema and semantic validation, the config-to-objects step.

The JSON schema (``config.schema.yaml``, package data beside this module; the workflow's
``workflow/schemas/config.schema.yaml`` links to it) checks types, enums, signs and unknown
keys; :func:`validate` then checks what a schema cannot express (interval order, region inside
bounds, targets that are equilibria reachable with ``u`` in ``U``, ...). Every failure raises
:class:`ConfigError` whose message is one line naming the offending field.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
import yaml

from ccmpc.processes import MODELS, make_process, params_with_defaults
from ccmpc.processes.base import Process

SCHEMA_PATH = resources.files("ccmpc.study") / "config.schema.yaml"  # package data


class ConfigError(ValueError):
    """An invalid study configuration; ``str(err)`` is one line naming the field."""

    def __init__(self, field: str, message: str):
        self.field = field
        super().__init__(f"config error: {field}: {message}")


def copy_tree(obj: Any) -> Any:
    """A deep copy of a config tree as plain dicts and lists (Snakemake hands in Mappings)."""
    if isinstance(obj, Mapping):
        return {str(k): copy_tree(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [copy_tree(v) for v in obj]
    return obj


def load_schema(path: str | Path | None = None) -> dict:
    """The study's JSON schema (default: the package's; libyaml's loader, ten times faster)."""
    text = (SCHEMA_PATH if path is None else Path(path)).read_text(encoding="utf-8")
    return yaml.load(text, Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))


def load(path: str | Path) -> dict:
    """Read a YAML config file and :func:`validate` it."""
    path = Path(path)
    try:
        raw = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise ConfigError(str(path), "file not found") from None
    except yaml.YAMLError as exc:
        raise ConfigError(str(path), f"not valid YAML ({str(exc).splitlines()[0]})") from None
    return validate(raw)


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


def validate_schema(cfg: Any, schema: dict | None = None) -> dict:
    """Check ``cfg`` against the JSON schema and fill defaults; raise :class:`ConfigError`."""
    schema = load_schema() if schema is None else schema
    if not isinstance(cfg, dict):
        raise ConfigError("<root>", "the config must be a mapping")
    validator = jsonschema.Draft202012Validator(schema)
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
    :meth:`ccmpc.models.Process.complete_target`), so every later stage sees full equilibria.
    """
    cfg = validate_schema(cfg)
    plant = cfg["plant"]
    if plant["model"] not in MODELS:
        raise ConfigError("plant.model", f"unknown model {plant['model']!r}; known: "
                                         f"{sorted(MODELS)}")
    try:
        plant["params"] = params_with_defaults(plant["model"], plant["params"])
        process = make_process(plant["model"], plant["params"], plant["discretisation"])
    except (TypeError, ValueError) as exc:
        raise _one_line_error(exc, "plant.params") from None
    n, m = process.n, process.m
    xbox = _check_box("bounds.x", cfg["bounds"]["x"], n)
    ubox = _check_box("bounds.u", cfg["bounds"]["u"], m)
    rbox = _check_box("region.x", cfg["region"]["x"], n)
    for i in range(n):
        if rbox[i, 0] < xbox[i, 0] or rbox[i, 1] > xbox[i, 1]:
            raise ConfigError(f"region.x[{i}]", "the contraction region must lie inside bounds.x")
    try:  # what the process's SOS route needs of the region (tanks: no empty tank in it)
        process.sos_route(float(plant["dt"]), rbox)
    except ValueError as exc:
        raise _one_line_error(exc, "region.x") from None
    except NotImplementedError:  # a process without an SOS route: nothing to check here
        pass
    _validate_scenario("scenario", cfg["scenario"], process, plant["model"], xbox, ubox, rbox,
                       plant["dt"])
    base_ids = ["main"] + [f"baseline-{name}" for name in cfg["baselines"]]
    for sid, scen in cfg["scenarios"].items():
        field = f"scenarios.{sid}"
        _validate_scenario(field, scen, process, plant["model"], xbox, ubox, rbox, plant["dt"])
        for j, rid in enumerate(scen["runs"]):
            if rid not in base_ids + ["sweep"]:
                raise ConfigError(f"{field}.runs[{j}]", f"{rid!r} is not a run of this config "
                                                        f"(main, a configured baseline or "
                                                        f"sweep: {', '.join(base_ids)}, sweep)")
    _validate_robustness(cfg, base_ids, n)
    for key in ("u_ref", "u_scale"):
        vals = cfg["mpc"].get(key)
        if vals is not None and len(vals) != m:
            raise ConfigError(f"mpc.{key}", f"needs {m} components (one per input), "
                                            f"got {len(vals)}")
    dt = plant["dt"]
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
    _validate_scaling(cfg)
    return cfg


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


def fmt(value: float) -> str:
    """Canonical text of a number in file names: ``10.0 -> '10'``, ``0.3 -> '0.3'``."""
    text = f"{float(value):.10g}"
    return text


def segments(cfg: dict, segs: list[dict] | None = None) -> list[dict]:
    """Segments (default the MPC's, ``mpc.segments``) with each ``beta`` filled in from
    ``mpc.beta``."""
    beta = cfg["mpc"]["beta"]
    return [{"tau": float(s["tau"]), "N": int(s["N"]), "beta": float(s.get("beta", beta))}
            for s in (cfg["mpc"]["segments"] if segs is None else segs)]


def sweep_points(cfg: dict) -> list[dict]:
    """Every combination of the sweep lists, each as ``{id, beta, segments}``."""
    base = segments(cfg)
    sw = cfg["sweep"]
    out = []
    for beta in sw["beta"]:
        for n1 in sw.get("N1", [base[0]["N"]]):
            for tau1 in sw.get("tau1", [base[0]["tau"]]):
                for n2 in sw.get("N2", [base[1]["N"]] if len(base) > 1 else [None]):
                    for tau2 in sw.get("tau2", [base[1]["tau"]] if len(base) > 1 else [None]):
                        segs = [{"tau": float(tau1), "N": int(n1), "beta": float(beta)}]
                        if n2 is not None:
                            segs.append({"tau": float(tau2), "N": int(n2), "beta": float(beta)})
                        segs += [dict(s, beta=float(beta)) for s in base[2:]]
                        pid = f"beta{fmt(beta)}_N1-{n1}_tau1-{fmt(tau1)}"
                        if n2 is not None:
                            pid += f"_N2-{n2}_tau2-{fmt(tau2)}"
                        out.append({"id": pid, "beta": float(beta), "segments": segs})
    return out


def predicted_steps(segs: list[dict], dt: float) -> int:
    """``k_hat = sum_i N_i tau_i / tau_Delta``, paper equation (tausteps)."""
    return int(round(sum(s["N"] * s["tau"] for s in segs) / dt))


def metric_pairs(cfg: dict) -> list[tuple[float, float]]:
    """Every ``(tau, beta)`` the study needs a metric for: MPC, baselines, sweep, scaling."""
    pairs = {(s["tau"], s["beta"]) for s in segments(cfg)}
    pairs.add((float(cfg["plant"]["dt"]), float(cfg["mpc"]["beta"])))
    for point in sweep_points(cfg):
        pairs.update((s["tau"], s["beta"]) for s in point["segments"])
    for point in scaling_points(cfg):
        pairs.update((s["tau"], s["beta"]) for s in point["segments"])
    return sorted(pairs)


def is_close(a: float, b: float) -> bool:
    """Float comparison for config values (wildcards round-trip through :func:`fmt`)."""
    return math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12)


def _base_runs(cfg: dict) -> list[dict]:
    """``main``, the baselines and the sweep runs (see :func:`runs`)."""
    segs = segments(cfg)
    dt = float(cfg["plant"]["dt"])
    beta = float(cfg["mpc"]["beta"])
    out = [{"id": "main", "controller": "mpc", "segments": segs}]
    for name in cfg["baselines"]:
        if name == "single_timescale":
            k_hat = predicted_steps(segs, dt)
            spec = {"controller": "mpc", "segments": [{"tau": dt, "N": k_hat, "beta": beta}]}
        elif name == "short_horizon":  # equal effort: the main MPC's decisions, tau_Delta each
            spec = {"controller": "mpc",
                    "segments": [{"tau": dt, "N": sum(s["N"] for s in segs), "beta": beta}]}
        elif name == "unconstrained":
            spec = {"controller": "unconstrained", "segments": segs}
        else:
            spec = {
                "controller": "contraction_controller",
                "segments": [{"tau": dt, "N": 1, "beta": beta}],
            }
        out.append({"id": f"baseline-{name}", **spec})
    out += [
        {"id": f"sweep/{p['id']}", "controller": "mpc", "segments": p["segments"]}
        for p in sweep_points(cfg)
    ]
    return out


def run_key(spec: dict) -> tuple:
    """What makes two runs the same closed loop: the controller and its segments
    ``(tau, N, beta)`` (the plant, scenario and MPC settings are shared by every run on the
    paper's ``scenario``; the runs of the named ``scenarios`` are never merged with those)."""
    return (spec["controller"],
            tuple((fmt(s["tau"]), int(s["N"]), fmt(s["beta"])) for s in spec["segments"]))


SCALING_SERIES = ("single-timescale", "multi-timescale", "timescales")


def _scaling_candidates(cfg: dict) -> list[dict]:
    """The points of the solve-time scaling study, each with its own run id (before reuse)."""
    segs = segments(cfg)
    dt = float(cfg["plant"]["dt"])
    beta = float(cfg["mpc"]["beta"])
    sc = cfg.get("scaling", {})
    k_main = predicted_steps(segs, dt)
    out = []
    ks = [int(k) for k in sc.get("k_hat", [])]
    if "single_timescale" in cfg.get("baselines", []) and k_main not in ks:
        ks.append(k_main)  # the baseline is measured anyway: a free point of the series
    for k in sorted(set(ks)):
        out.append({"series": "single-timescale", "id": f"scaling/single-k{k}",
                    "segments": [{"tau": dt, "N": k, "beta": beta}]})
    if len(segs) > 1:
        ns = {int(n) for n in sc.get("N_last", [])}
        if ns:
            ns.add(segs[-1]["N"])  # the main MPC is on this line
        for n in sorted(ns):
            s = [dict(x) for x in segs[:-1]] + [dict(segs[-1], N=n)]
            out.append({"series": "multi-timescale",
                        "id": f"scaling/multi-k{predicted_steps(s, dt)}", "segments": s})
    for lst in sc.get("timescales", []):
        s = segments(cfg, lst)
        horizon = "_".join(f"{x['N']}x{fmt(x['tau'])}" for x in s)
        out.append({"series": "timescales",
                    "id": f"scaling/p{len(s)}-k{predicted_steps(s, dt)}-{horizon}",
                    "segments": s})
    return out


def scaling_points(cfg: dict) -> list[dict]:
    """The solve-time scaling study (``scaling:``), one point per series and horizon.

    Series: ``single-timescale`` (``MPC(tau_Delta)`` with ``N = k_hat`` for every
    ``scaling.k_hat``, and the ``single_timescale`` baseline's ``k_hat``), ``multi-timescale``
    (the main segments with the last segment's ``N`` set to each ``scaling.N_last``, and the
    main MPC itself) and ``timescales`` (each list of ``scaling.timescales``: ``p`` segments at
    one fixed ``k_hat``). Each point is ``{series, p, k_hat, decisions, segments, run_id}``
    (``decisions = sum_i N_i``, the steps the NLP predicts). A point that is the same closed loop
    as another run (:func:`run_key`: ``main``, a baseline, a sweep run or an earlier scaling
    point) reuses that run's id: nothing is simulated twice.
    """
    dt = float(cfg["plant"]["dt"])
    known = {run_key(r): r["id"] for r in reversed(_base_runs(cfg))}  # the first run wins
    out = []
    for cand in _scaling_candidates(cfg):
        key = run_key({"controller": "mpc", "segments": cand["segments"]})
        rid = known.setdefault(key, cand["id"])
        out.append({"series": cand["series"], "p": len(cand["segments"]),
                    "k_hat": predicted_steps(cand["segments"], dt),
                    "decisions": sum(int(s["N"]) for s in cand["segments"]),
                    "segments": cand["segments"], "run_id": rid})
    return out


def scenario_run_id(scenario_id: str, base_id: str) -> str:
    """The run id of base run ``base_id`` (``main``, ``baseline-<name>``) on the named scenario
    ``scenarios.<scenario_id>``: ``scenario-<scenario_id>/<base_id>``."""
    return f"scenario-{scenario_id}/{base_id}"


def named_scenario(cfg: dict, scenario_id: str) -> dict:
    """The scenario ``scenarios.<scenario_id>`` in the shape of ``scenario`` (``x0``, ``t_end``,
    ``targets`` and its ``price`` if any; its ``runs`` list left out)."""
    try:
        scen = cfg.get("scenarios", {})[scenario_id]
    except KeyError:
        raise ConfigError("scenarios", f"no scenario {scenario_id!r} in this config") from None
    return {k: copy.deepcopy(scen[k]) for k in ("x0", "t_end", "targets", "price") if k in scen}


def scenario_runs(cfg: dict) -> list[dict]:
    """The runs of the named scenarios (``scenarios``), in config order: for every scenario id
    and every base run in its ``runs``, ``{id, controller, segments, scenario, base}`` with the
    base run's controller and segments, ``scenario`` the scenario id and ``base`` the base run's
    id; ``id`` is :func:`scenario_run_id`."""
    base = {r["id"]: r for r in _base_runs(cfg)}
    sweep_ids = [r for r in base if r.startswith("sweep/")]
    out = []
    for sid, scen in cfg.get("scenarios", {}).items():
        for j, entry in enumerate(scen.get("runs", ["main"])):
            for bid in (sweep_ids if entry == "sweep" else [entry]):
                if bid not in base:  # validate() says so first; a config it did not see
                    raise ConfigError(f"scenarios.{sid}.runs[{j}]",
                                      f"no run {bid!r} in this config")
                spec = base[bid]
                out.append({"id": scenario_run_id(sid, bid), "controller": spec["controller"],
                            "segments": copy.deepcopy(spec["segments"]), "scenario": sid,
                            "base": bid})
    return out


def robustness_run_id(case_id: str, base_id: str) -> str:
    """The run id of base run ``base_id`` under ``robustness.cases.<case_id>``:
    ``robust-<case_id>/<base_id>``."""
    return f"robust-{case_id}/{base_id}"


def robustness_runs(cfg: dict) -> list[dict]:
    """The robustness runs (``robustness``): for every case and every base run in
    ``robustness.runs``, ``{id, controller, segments, robustness, base}`` on the paper's
    scenario, ``robustness`` the case id."""
    rob = cfg.get("robustness", {})
    base = {r["id"]: r for r in _base_runs(cfg)}
    out = []
    for cid in rob.get("cases", {}):
        for j, bid in enumerate(rob.get("runs", ["main"])):
            if bid not in base:
                raise ConfigError(f"robustness.runs[{j}]", f"no run {bid!r} in this config")
            out.append({"id": robustness_run_id(cid, bid), "controller": base[bid]["controller"],
                        "segments": copy.deepcopy(base[bid]["segments"]), "robustness": cid,
                        "base": bid})
    return out


def runs(cfg: dict) -> list[dict]:
    """Every closed-loop run of the study: ``main``, ``baseline-<name>``, ``sweep/<id>``, the
    scaling runs ``scaling/single-k<k>``, ``scaling/multi-k<k>``, ``scaling/p<p>-k<k>-<NxTau>_..``
    and the named scenarios' runs ``scenario-<id>/<base run>``.

    Each run is ``{id, controller, segments}`` with ``controller`` one of ``mpc`` (constrained),
    ``unconstrained`` (the economic MPC without contraction constraints) and
    ``contraction_controller`` (equation (ctl int taus) alone). ``single_timescale`` is
    ``MPC(tau_Delta)`` with the same number of predicted plant steps ``k_hat`` as the main MPC.
    The scaling runs (:func:`scaling_points`) are listed only when no other run is the same
    closed loop. The runs of a named scenario (:func:`scenario_runs`, its sweep included when
    its ``runs`` name ``sweep``) also carry ``scenario`` (its id) and ``base`` (the base run they
    repeat on it); the robustness runs ``robust-<case>/<base run>`` (:func:`robustness_runs`)
    carry ``robustness`` (the case id) and ``base``; every other run uses ``scenario``.
    ``short_horizon`` is ``MPC(tau_Delta)`` with ``N = sum_i N_i``, the main MPC's decisions.
    """
    out = _base_runs(cfg)
    seen = {r["id"] for r in out}
    for point in scaling_points(cfg):
        if point["run_id"] not in seen:
            seen.add(point["run_id"])
            out.append({"id": point["run_id"], "controller": "mpc",
                        "segments": point["segments"]})
    out += scenario_runs(cfg)
    out += robustness_runs(cfg)
    return out


def run_spec(cfg: dict, run_id: str) -> dict:
    """The run with id ``run_id`` (see :func:`runs`); a clear error if there is none."""
    for spec in runs(cfg):
        if spec["id"] == run_id:
            return {
                **spec,
                "metric_files": [metric_file(s["tau"], s["beta"]) for s in spec["segments"]],
            }
    raise ConfigError("run", f"no run {run_id!r} in this config")


def metric_file(tau: float, beta: float) -> str:
    """Path of the stage-1 artifact of ``(tau, beta)``."""
    return f"results/metrics/tau{fmt(tau)}_beta{fmt(beta)}.json"


def run_metric_files(spec: dict) -> list[str]:
    """The metric artifacts a run needs (one per distinct segment ``(tau, beta)``; baselines
    without constraints still use the first one for the distance column and the audit)."""
    seen: list[str] = []
    for s in spec["segments"]:
        f = metric_file(s["tau"], s["beta"])
        if f not in seen:
            seen.append(f)
    return seen


def case_config(cfg: dict, run_id: str) -> dict:
    """The config slice a closed-loop run depends on (its Snakemake ``params``): changing
    another part of the config (e.g. the sweep lists) does not invalidate it.

    Its ``scenario`` is the one the run simulates: the paper's ``scenario``, or for a run of a
    named scenario (``run.scenario`` is its id) ``scenarios.<id>`` (:func:`named_scenario`);
    the other named scenarios are not part of the slice. A robustness run's slice has the
    case's plant discretisation in ``plant`` and its disturbance, noise and seed in
    ``perturbation`` (:func:`ccmpc.simulate.perturbations_from`)."""
    keys = ("plant", "bounds", "region", "scenario", "audit")
    mpc = {k: v for k, v in cfg["mpc"].items() if k not in ("segments", "beta")}
    spec = run_spec(cfg, run_id)
    case = {**{k: copy.deepcopy(cfg[k]) for k in keys}, "mpc": mpc, "run": spec}
    if spec.get("scenario") is not None:
        case["scenario"] = named_scenario(cfg, spec["scenario"])
    if spec.get("robustness") is not None:  # the plant as the case has it, and its perturbation
        rc = copy.deepcopy(cfg["robustness"]["cases"][spec["robustness"]])
        case["plant"]["discretisation"] = rc.pop("plant", "exact")
        case["perturbation"] = rc
    return case
