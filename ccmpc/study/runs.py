"""The run registry: every closed-loop run of a study (:class:`RunSpec`) and every result path.

A run id is composed and parsed here only: ``main``, ``baseline-<name>``, ``sweep/<point>``,
``scaling/<point>``, ``scenario-<id>/<base>`` (``<base>`` is ``main``, ``baseline-<name>`` or
``sweep/<point>``) and ``robust-<case>/<base>`` (``main`` or ``baseline-<name>``), and so is a
run's role (:func:`run_role`: ``main``, a baseline's name, ``sweep``, ``scaling``). The paths of
the stage artifacts (metrics, verification, simulations, tables, figures) are built here too,
and :data:`RUN_ID_PATTERN` / :data:`NUMBER_PATTERN` are the workflow's wildcard constraints.
Numbers in ids and paths are written by :func:`fmt`; ``k_hat`` is (tausteps).
"""

from __future__ import annotations

import copy
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ccmpc.study.errors import ConfigError

__all__ = [
    "HEADLINE_FILE", "KINDS", "METRIC_FILE", "NAME_PATTERN", "NUMBER_PATTERN", "PAPER_SCENARIO",
    "PROCESS_FILE", "RUN_ID_PATTERN",
    "RunSpec", "SCALING_SERIES", "SIM_FILES", "VERIFICATION_FILES", "base_run_id", "base_run_ids",
    "case_config",
    "compose_run_id", "figure_file", "fmt", "growth_file", "is_close", "metric_file", "metric_key",
    "metric_pairs", "named_scenario", "parse_run_id", "predicted_steps", "robustness_runs",
    "run_key", "run_role", "run_spec", "runs", "scaling_points", "scenario_figure_file",
    "scenario_run_id", "scenario_runs",
    "segments", "sim_file", "single_timescale_run_id", "sweep_points", "sweep_run_figure",
    "table_file", "verification_file",
]

# ----------------------------------------------------------------------------- run ids
KINDS = ("main", "baseline", "sweep", "scaling", "scenario", "robust")
"""The kinds of run: the paper's MPC, a baseline, a sweep point, a scaling point, a base run on
a named scenario, a base run under a robustness case."""

NAME_PATTERN = r"[a-z][a-z0-9_]*"
"""A scenario or robustness case id (the schema's ``propertyNames``; the ``scenario``
wildcard)."""
_BASELINE = r"[a-z_]+"
_POINT = r"[A-Za-z0-9_\-][A-Za-z0-9_.\-]*"  # no leading dot: never `.` or `..`
_BASE = rf"main|baseline-{_BASELINE}"
RUN_ID_PATTERN = (rf"{_BASE}|(sweep|scaling)/{_POINT}"
                  rf"|scenario-{NAME_PATTERN}/({_BASE}|sweep/{_POINT})"
                  rf"|robust-{NAME_PATTERN}/({_BASE})")
"""Every run id :func:`compose_run_id` writes (the ``run`` wildcard's constraint)."""
_RUN_ID = re.compile(
    rf"(?P<main>main)|baseline-(?P<baseline>{_BASELINE})|(?P<plain>sweep|scaling)/(?P<point>"
    rf"{_POINT})|scenario-(?P<scenario>{NAME_PATTERN})/(?P<sbase>{_BASE}|sweep/{_POINT})"
    rf"|robust-(?P<case>{NAME_PATTERN})/(?P<rbase>{_BASE})")

NUMBER_PATTERN = r"[0-9]+(\.[0-9]+)?(e-?[0-9]+)?"
"""A number as :func:`fmt` writes it into a path (the ``tau`` and ``beta`` wildcards)."""


def fmt(value: float) -> str:
    """Canonical text of a number in run ids and file names: ``10.0 -> '10'``, ``0.3 -> '0.3'``."""
    return f"{float(value):.10g}"


def is_close(a: float, b: float) -> bool:
    """Float comparison for config values (wildcards round-trip through :func:`fmt`)."""
    return math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12)


def compose_run_id(kind: str, name: str | None = None, *, scenario: str | None = None,
                   case: str | None = None, base: str | None = None) -> str:
    """The run id of a run of ``kind`` (:data:`KINDS`).

    Parameters
    ----------
    kind : str
        ``main``, ``baseline``, ``sweep``, ``scaling``, ``scenario`` or ``robust``.
    name : str, optional
        The baseline's name, or the sweep / scaling point's id.
    scenario, case : str, optional
        The named scenario's id (``scenario``) or the robustness case's id (``robust``).
    base : str, optional
        The base run id a ``scenario`` or ``robust`` run repeats.

    Returns
    -------
    str
        The id; :func:`parse_run_id` gives the parts back.
    """
    if kind == "main":
        rid = "main"
    elif kind == "baseline":
        rid = f"baseline-{name}"
    elif kind in ("sweep", "scaling"):
        rid = f"{kind}/{name}"
    elif kind == "scenario":
        rid = f"scenario-{scenario}/{base}"
    elif kind == "robust":
        rid = f"robust-{case}/{base}"
    else:
        raise ValueError(f"run kind: {kind!r} is not one of {', '.join(KINDS)}")
    if not _RUN_ID.fullmatch(rid):
        raise ValueError(f"run id: {rid!r} is not a valid run id")
    return rid


def parse_run_id(run_id: str) -> dict[str, str | None]:
    """The parts of a run id: ``{kind, name, scenario, case, base}`` (absent parts ``None``;
    ``base`` is the id of the base run a scenario or robustness run repeats); a
    :class:`ValueError` naming the id if it is not one :func:`compose_run_id` writes."""
    m = _RUN_ID.fullmatch(run_id)
    if m is None:
        raise ValueError(f"run id: {run_id!r} is not a valid run id")
    out: dict[str, str | None] = {"kind": None, "name": None, "scenario": None, "case": None,
                                  "base": None}
    if m["main"]:
        out["kind"] = "main"
    elif m["baseline"]:
        out.update(kind="baseline", name=m["baseline"])
    elif m["plain"]:
        out.update(kind=m["plain"], name=m["point"])
    elif m["scenario"]:
        out.update(kind="scenario", scenario=m["scenario"], base=m["sbase"])
    else:
        out.update(kind="robust", case=m["case"], base=m["rbase"])
    return out


def run_role(run_id: str) -> str:
    """A run's role in the study: ``main``, the baseline's name, ``sweep`` or ``scaling``; a
    scenario's or robustness case's run has the role of the base run it repeats."""
    parts = parse_run_id(run_id)
    if parts["base"] is not None:
        return run_role(parts["base"])
    return {"main": "main", "baseline": parts["name"]}.get(parts["kind"], parts["kind"])


def base_run_id(role: str) -> str:
    """The base run of a controller's role: ``main``, or the baseline ``baseline-<role>``."""
    return "main" if role == "main" else compose_run_id("baseline", role)


def base_run_ids(cfg: Mapping) -> list[str]:
    """``main`` and ``baseline-<name>`` of every configured baseline, in config order."""
    return [base_run_id(role) for role in ["main", *cfg["baselines"]]]


PAPER_SCENARIO = "paper"
"""The tables' name of the paper's scenario (config ``scenario``), beside the named ones."""


def scenario_run_id(scenario: str, base: str) -> str:
    """The run of base run ``base`` on ``scenario``: on :data:`PAPER_SCENARIO` the base run
    itself, on a named scenario ``scenario-<id>/<base>``."""
    if scenario == PAPER_SCENARIO:
        return base
    return compose_run_id("scenario", scenario=scenario, base=base)


# ----------------------------------------------------------------------------- paths
SIM_FILES = {"summary": "summary.json", "trajectory": "trajectory.parquet",
             "recording": "trajectory.rrd", "plan": "plan.npz"}
"""The files of one closed-loop run under ``results/sims/<run id>/``."""
METRIC_FILE = "results/metrics/tau{tau}_beta{beta}.json"
VERIFICATION_FILES = {"summary": "results/verification/tau{tau}_beta{beta}.json",
                      "figure": "results/verification/tau{tau}_beta{beta}.png",
                      "pairs": "results/verification/tau{tau}_beta{beta}_pairs.csv"}
HEADLINE_FILE = "results/tables/headline.html"
PROCESS_FILE = "results/tables/process.html"
_METRIC_NAME = re.compile(r"tau(?P<tau>[0-9.eE+\-]+)_beta(?P<beta>[0-9.eE+\-]+)\.json")


def _number(value: float | str) -> str:
    """A number as :func:`fmt` writes it, or a wildcard such as ``"{tau}"`` as it is."""
    return value if isinstance(value, str) else fmt(value)


def sim_file(run_id: str, what: str = "summary") -> str:
    """``results/sims/<run_id>/<file>`` of a run (``what`` a key of :data:`SIM_FILES`;
    ``run_id`` may be the wildcard ``"{run}"``)."""
    return f"results/sims/{run_id}/{SIM_FILES[what]}"


def metric_file(tau: float | str, beta: float | str) -> str:
    """Path of the stage-1 artifact of ``(tau, beta)`` (numbers, or wildcards as text)."""
    return METRIC_FILE.format(tau=_number(tau), beta=_number(beta))


def verification_file(tau: float | str, beta: float | str, what: str = "summary") -> str:
    """Path of a stage-2 output of ``(tau, beta)`` (``what`` a key of
    :data:`VERIFICATION_FILES`)."""
    return VERIFICATION_FILES[what].format(tau=_number(tau), beta=_number(beta))


def metric_key(path: str | Path) -> tuple[str, str] | None:
    """``(tau, beta)`` as :func:`fmt` text of a stage-1 or stage-2 JSON path, ``None`` for any
    other file name."""
    m = _METRIC_NAME.fullmatch(Path(path).name)
    if m is None:
        return None
    try:
        return fmt(float(m["tau"])), fmt(float(m["beta"]))
    except ValueError:  # e.g. "1.2.3"
        return None


def table_file(name: str, ext: str = "csv") -> str:
    """``results/tables/<name>.<ext>`` (``csv``, ``meta.json`` or ``html``)."""
    return f"results/tables/{name}.{ext}"


def growth_file() -> str:
    """The measured growth of the scaling study as an HTML fragment, beside its table."""
    return table_file("solve_time_scaling_growth", "html")


def figure_file(name: str, ext: str = "png") -> str:
    """``results/figures/<name>.<ext>`` (``png`` or ``svg``)."""
    return f"results/figures/{name}.{ext}"


def scenario_figure_file(scenario_id: str, ext: str = "png") -> str:
    """``results/figures/scenario-<id>.<ext>``: the simulation figure of a named scenario."""
    return figure_file(f"scenario-{scenario_id}", ext)


def sweep_run_figure(point_id: str) -> str:
    """The diagnostic figure of one sweep run."""
    return f"results/figures/sweep_runs/{point_id}.png"


# ----------------------------------------------------------------------------- the runs
@dataclass(frozen=True)
class RunSpec:
    """One closed-loop run of a study.

    Attributes
    ----------
    id : str
        The run id (:func:`compose_run_id`).
    controller : str
        ``mpc`` (constrained), ``unconstrained`` (the economic MPC without contraction
        constraints) or ``contraction_controller`` (equation (ctl int taus) alone).
    segments : tuple of dict
        ``{tau, N, beta}`` per horizon segment.
    kind, name, scenario, case, base
        The parts of the id (:func:`parse_run_id`): a named scenario's run has ``scenario``,
        a robustness run ``case``, both the ``base`` run they repeat.
    """

    id: str
    controller: str
    segments: tuple[dict, ...] = field(hash=False)  # the id alone makes a run unique
    kind: str = field(init=False)
    name: str | None = field(init=False)
    scenario: str | None = field(init=False)
    case: str | None = field(init=False)
    base: str | None = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "segments", tuple(dict(s) for s in self.segments))
        for key, value in parse_run_id(self.id).items():
            object.__setattr__(self, key, value)

    @property
    def role(self) -> str:
        """``main``, the baseline's name, or the role of the base run a scenario / robustness
        run repeats (``sweep`` for a sweep point); ``sweep`` or ``scaling`` otherwise."""
        return run_role(self.id)

    @property
    def metric_files(self) -> list[str]:
        """The metric artifact of each segment, in segment order (a segment's ``metric_beta``,
        set by a model-error margin, names a metric certified for a faster rate)."""
        return [metric_file(s["tau"], s.get("metric_beta", s["beta"])) for s in self.segments]

    @property
    def needed_metric_files(self) -> list[str]:
        """The metric artifacts a run needs, each once (baselines without constraints still
        use the first one for the distance column and the audit)."""
        return list(dict.fromkeys(self.metric_files))

    @property
    def decisions(self) -> int:
        """``sum_i N_i``: the steps the NLP predicts."""
        return sum(int(s["N"]) for s in self.segments)

    def path(self, what: str = "summary") -> str:
        """``results/sims/<id>/<file>`` (``what`` a key of :data:`SIM_FILES`)."""
        return sim_file(self.id, what)

    def as_dict(self) -> dict:
        """The run as the simulation reads it (``case["run"]``): ``{id, controller, segments}``,
        ``scenario`` and ``base`` for a named scenario's run, ``robustness`` and ``base`` for a
        robustness run, and ``metric_files``."""
        out: dict[str, Any] = {"id": self.id, "controller": self.controller,
                               "segments": copy.deepcopy(list(self.segments))}
        if self.scenario is not None:
            out.update(scenario=self.scenario, base=self.base)
        if self.case is not None:
            out.update(robustness=self.case, base=self.base)
        out["metric_files"] = self.metric_files
        return out


def segments(cfg: Mapping, segs: list[dict] | None = None) -> list[dict]:
    """Segments (default the MPC's, ``mpc.segments``) with each ``beta`` filled in from
    ``mpc.beta``."""
    beta = cfg["mpc"]["beta"]
    return [{"tau": float(s["tau"]), "N": int(s["N"]), "beta": float(s.get("beta", beta))}
            for s in (cfg["mpc"]["segments"] if segs is None else segs)]


def predicted_steps(segs: list[dict], dt: float) -> int:
    """``k_hat = sum_i N_i tau_i / tau_Delta``, paper equation (tausteps)."""
    return int(round(sum(s["N"] * s["tau"] for s in segs) / dt))


def sweep_points(cfg: Mapping) -> list[dict]:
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


def _base_runs(cfg: Mapping) -> list[RunSpec]:
    """``main``, the baselines and the sweep runs (see :func:`runs`)."""
    segs = segments(cfg)
    dt = float(cfg["plant"]["dt"])
    beta = float(cfg["mpc"]["beta"])
    margin = margin_of(cfg)
    out = [RunSpec("main", "mpc", _margin_segments(segs, "mpc", margin))]
    for name in cfg["baselines"]:
        if name == "single_timescale":
            controller, own = "mpc", [{"tau": dt, "N": predicted_steps(segs, dt), "beta": beta}]
        elif name == "short_horizon":  # equal effort: the main MPC's decisions, tau_Delta each
            controller, own = "mpc", [{"tau": dt, "N": sum(s["N"] for s in segs), "beta": beta}]
        elif name == "unconstrained":
            controller, own = "unconstrained", segs
        else:
            controller, own = "contraction_controller", [{"tau": dt, "N": 1, "beta": beta}]
        out.append(RunSpec(compose_run_id("baseline", name), controller,
                           _margin_segments(own, controller, margin)))
    out += [RunSpec(compose_run_id("sweep", p["id"]), "mpc", p["segments"])
            for p in sweep_points(cfg)]
    return out


def run_key(spec: RunSpec) -> tuple:
    """What makes two runs the same closed loop: the controller and its segments
    ``(tau, N, beta)`` (the plant, scenario and MPC settings are shared by every run on the
    paper's ``scenario``; the runs of the named ``scenarios`` are never merged with those)."""
    return (spec.controller,
            tuple((fmt(s["tau"]), int(s["N"]), fmt(s["beta"])) for s in spec.segments))


SCALING_SERIES = ("single-timescale", "multi-timescale", "timescales")


def _scaling_candidates(cfg: Mapping) -> list[dict]:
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
        out.append({"series": "single-timescale",
                    "id": compose_run_id("scaling", f"single-k{k}"),
                    "segments": [{"tau": dt, "N": k, "beta": beta}]})
    if len(segs) > 1:
        ns = {int(n) for n in sc.get("N_last", [])}
        if ns:
            ns.add(segs[-1]["N"])  # the main MPC is on this line
        for n in sorted(ns):
            s = [dict(x) for x in segs[:-1]] + [dict(segs[-1], N=n)]
            out.append({"series": "multi-timescale",
                        "id": compose_run_id("scaling", f"multi-k{predicted_steps(s, dt)}"),
                        "segments": s})
    for lst in sc.get("timescales", []):
        s = segments(cfg, lst)
        horizon = "_".join(f"{x['N']}x{fmt(x['tau'])}" for x in s)
        out.append({"series": "timescales",
                    "id": compose_run_id("scaling",
                                         f"p{len(s)}-k{predicted_steps(s, dt)}-{horizon}"),
                    "segments": s})
    return out


def scaling_points(cfg: Mapping) -> list[dict]:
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
    known = {run_key(r): r.id for r in reversed(_base_runs(cfg))}  # the first run wins
    out = []
    for cand in _scaling_candidates(cfg):
        rid = known.setdefault(run_key(RunSpec(cand["id"], "mpc", cand["segments"])),
                               cand["id"])
        out.append({"series": cand["series"], "p": len(cand["segments"]),
                    "k_hat": predicted_steps(cand["segments"], dt),
                    "decisions": sum(int(s["N"]) for s in cand["segments"]),
                    "segments": cand["segments"], "run_id": rid})
    return out


def named_scenario(cfg: Mapping, scenario_id: str) -> dict:
    """The scenario ``scenarios.<scenario_id>`` in the shape of ``scenario`` (``x0``, ``t_end``,
    ``targets`` and its ``price`` if any; its ``runs`` list left out)."""
    try:
        scen = cfg.get("scenarios", {})[scenario_id]
    except KeyError:
        raise ConfigError("scenarios", f"no scenario {scenario_id!r} in this config") from None
    return {k: copy.deepcopy(scen[k]) for k in ("x0", "t_end", "targets", "price") if k in scen}


def scenario_runs(cfg: Mapping) -> list[RunSpec]:
    """The runs of the named scenarios (``scenarios``), in config order: for every scenario id
    and every base run in its ``runs`` (``sweep``: every sweep run), the base run's controller
    and segments on that scenario."""
    base = {r.id: r for r in _base_runs(cfg)}
    sweep_ids = [r.id for r in base.values() if r.kind == "sweep"]
    out = []
    for sid, scen in cfg.get("scenarios", {}).items():
        for j, entry in enumerate(scen.get("runs", ["main"])):
            for bid in (sweep_ids if entry == "sweep" else [entry]):
                if bid not in base:  # validate() says so first; a config it did not see
                    raise ConfigError(f"scenarios.{sid}.runs[{j}]",
                                      f"no run {bid!r} in this config")
                out.append(RunSpec(compose_run_id("scenario", scenario=sid, base=bid),
                                   base[bid].controller, base[bid].segments))
    return out


def margin_of(cfg: Mapping, case: str | None = None) -> dict:
    """The model-error margin (``mpc.margin``) of the runs of a robustness case (its own
    ``margin`` laid over ``mpc.margin``) or, without a case, of the study's other runs."""
    out = dict(cfg["mpc"].get("margin") or {})
    if case is not None:
        out.update(cfg.get("robustness", {}).get("cases", {}).get(case, {}).get("margin") or {})
    return out


def _margin_segments(segs: Sequence[Mapping], controller: str, margin: Mapping) -> list[dict]:
    """The segments of an MPC run under a margin: the first one's ``metric_beta``."""
    segs = [dict(s) for s in segs]
    mb = margin.get("metric_beta")
    if controller == "mpc" and margin.get("enabled") and mb is not None and segs:
        segs[0]["metric_beta"] = float(mb)
    return segs


def robustness_runs(cfg: Mapping) -> list[RunSpec]:
    """The robustness runs (``robustness``): for every case and every base run in
    ``robustness.runs``, the base run on the paper's scenario under that case (and the case's
    model-error margin)."""
    rob = cfg.get("robustness", {})
    base = {r.id: r for r in _base_runs(cfg)}
    out = []
    for cid in rob.get("cases", {}):
        margin = margin_of(cfg, cid)
        for j, bid in enumerate(rob.get("runs", ["main"])):
            if bid not in base:
                raise ConfigError(f"robustness.runs[{j}]", f"no run {bid!r} in this config")
            b = base[bid]
            segs = [{k: v for k, v in s.items() if k != "metric_beta"} for s in b.segments]
            out.append(RunSpec(compose_run_id("robust", case=cid, base=bid), b.controller,
                               _margin_segments(segs, b.controller, margin)))
    return out


def runs(cfg: Mapping) -> list[RunSpec]:
    """Every closed-loop run of the study, in order: ``main``, the baselines, the sweep, the
    scaling runs not already run as another (:func:`scaling_points`), the named scenarios'
    runs (:func:`scenario_runs`) and the robustness runs (:func:`robustness_runs`).

    ``single_timescale`` is ``MPC(tau_Delta)`` with the main MPC's ``k_hat`` (tausteps);
    ``short_horizon`` is ``MPC(tau_Delta)`` with ``N = sum_i N_i``, the main MPC's decisions.
    """
    out = _base_runs(cfg)
    seen = {r.id for r in out}
    for point in scaling_points(cfg):
        if point["run_id"] not in seen:
            seen.add(point["run_id"])
            out.append(RunSpec(point["run_id"], "mpc", point["segments"]))
    return out + scenario_runs(cfg) + robustness_runs(cfg)


def run_spec(cfg: Mapping, run_id: str) -> RunSpec:
    """The run with id ``run_id`` (see :func:`runs`); a :class:`ConfigError` if there is none."""
    for spec in runs(cfg):
        if spec.id == run_id:
            return spec
    raise ConfigError("run", f"no run {run_id!r} in this config")


def single_timescale_run_id(cfg: Mapping) -> str | None:
    """The run that is ``MPC(tau_Delta)`` at the main MPC's ``k_hat`` (Table I's second row):
    ``baseline-single_timescale`` when configured, else ``scaling/single-k<k_hat>``."""
    ids = [r.id for r in runs(cfg)]
    k_main = predicted_steps(segments(cfg), float(cfg["plant"]["dt"]))
    for rid in (compose_run_id("baseline", "single_timescale"),
                compose_run_id("scaling", f"single-k{k_main}")):
        if rid in ids:
            return rid
    return None


def metric_pairs(cfg: Mapping) -> list[tuple[float, float]]:
    """Every ``(tau, beta)`` the study needs a metric for: MPC, baselines, sweep, scaling, and
    the faster metrics of the model-error margins (``metric_beta``)."""
    pairs = {(s["tau"], s["beta"]) for s in segments(cfg)}
    for spec in runs(cfg):
        pairs.update((float(s["tau"]), float(s["metric_beta"])) for s in spec.segments
                     if "metric_beta" in s)
    pairs.add((float(cfg["plant"]["dt"]), float(cfg["mpc"]["beta"])))
    for point in sweep_points(cfg):
        pairs.update((s["tau"], s["beta"]) for s in point["segments"])
    for point in scaling_points(cfg):
        pairs.update((s["tau"], s["beta"]) for s in point["segments"])
    return sorted(pairs)


def case_config(cfg: Mapping, run: str | RunSpec) -> dict:
    """The config slice a closed-loop run depends on (its Snakemake ``params``): changing
    another part of the config (e.g. the sweep lists) does not invalidate it.

    Its ``scenario`` is the one the run simulates: the paper's ``scenario``, or for a run of a
    named scenario ``scenarios.<id>`` (:func:`named_scenario`); the other named scenarios are
    not part of the slice. A robustness run's slice has the case's plant discretisation in
    ``plant`` and its disturbance, noise and seed in ``perturbation``. ``run`` is
    :meth:`RunSpec.as_dict`. ``run`` is the run's id or its :class:`RunSpec` of
    :func:`runs` ``(cfg)`` (what a workflow holds already)."""
    keys = ("plant", "bounds", "region", "scenario", "audit")
    mpc = {k: v for k, v in cfg["mpc"].items() if k not in ("segments", "beta")}
    spec = run if isinstance(run, RunSpec) else run_spec(cfg, run)
    case = {**{k: copy.deepcopy(cfg[k]) for k in keys}, "mpc": mpc, "run": spec.as_dict()}
    if spec.scenario is not None:
        case["scenario"] = named_scenario(cfg, spec.scenario)
    if spec.case is not None:  # the plant as the case has it, its perturbation and margin
        rc = copy.deepcopy(cfg["robustness"]["cases"][spec.case])
        case["plant"]["discretisation"] = rc.pop("plant", "exact")
        rc.pop("margin", None)
        case["perturbation"] = rc
        case["mpc"]["margin"] = margin_of(cfg, spec.case)
    return case
