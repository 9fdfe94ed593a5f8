"""Units and wording of the stage-4 outputs, all from the process description.

Every name, label and unit of the tables, figures and recordings comes from the plant's
:meth:`ccmpc.processes.base.Process.describe` (``context["process"]``); nothing here knows which
process it is. Trajectory and table columns keep the generic names ``x1..xn``, ``u`` /
``u1..um``. The paper's controller names (``MPC(1,10)``) are :func:`method_label`.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from typing import Any

from ccmpc.study import runs as cr

__all__ = [
    "SECONDS_PER_UNIT", "brackets", "common_unit", "cost_formula", "cost_is_input_energy",
    "economic_cost_text", "economic_cost_unit", "energy_unit", "energy_unit_text",
    "generic_process", "heat_columns", "iae_state_columns", "iae_unit", "iae_unit_text",
    "input_columns", "method_label", "process_of", "seconds_per_time_unit", "segments_label",
    "state_columns", "symbol", "time_unit", "times_unit", "wording",
]


def method_label(segments: list[dict], controller: str = "mpc") -> str:
    """The paper's name of a controller: ``MPC(1,10)`` for segments tau = 1, 10; ``MPC(1)``."""
    taus = ",".join(cr.fmt(s["tau"]) for s in segments)
    if controller == "unconstrained":
        return f"unconstrained MPC({taus})"
    if controller == "contraction_controller":
        return f"contraction controller (tau={cr.fmt(segments[0]['tau'])})"
    return f"MPC({taus})"


def segments_label(segments: list[dict], unit: str = "") -> str:
    """``N_i x tau_i`` per segment with the time unit, e.g. ``1x1s + 3x10s`` (unit ``s``)."""
    return " + ".join(f"{int(s['N'])}x{cr.fmt(s['tau'])}{unit}" for s in segments)


# Every name, label and unit of the stage-4 outputs comes from the process description
# (:meth:`ccmpc.processes.base.Process.describe`, ``context["process"]``); nothing here knows which
# process it is. Trajectory and table columns keep the generic names x1..xn, u / u1..um.
SECONDS_PER_UNIT = {"ms": 1e-3, "s": 1.0, "sec": 1.0, "min": 60.0, "h": 3600.0, "hr": 3600.0,
                    "d": 86400.0}


_SUBSCRIPT = str.maketrans("0123456789", "₀₁₂₃₄₅₆₇₈₉")


def generic_process(n: int, m: int) -> dict:
    """A description with generic names (``x1..xn``, ``u`` or ``u1..um``) and no units."""
    return {"model": "", "n": int(n), "m": int(m),
            "states": [{"name": c, "label": f"state {c}", "unit": ""} for c in state_columns(n)],
            "inputs": [{"name": c, "label": f"input {c}", "unit": ""} for c in input_columns(m)],
            "time_unit": ""}


def process_of(ctx: Mapping) -> dict:
    """``ctx["process"]`` (the describe() dict); generic names from the bounds when absent."""
    proc = ctx.get("process")
    if proc:
        return dict(proc)
    bounds = ctx.get("bounds", {})
    return generic_process(len(bounds.get("x", [[0, 1]] * 2)), len(bounds.get("u", [[0, 1]])))


def state_columns(n: int | Mapping) -> list[str]:
    """``x1 .. xn``, the state columns of trajectories (``n`` or a process description)."""
    n = int(n["n"]) if isinstance(n, Mapping) else int(n)
    return [f"x{i + 1}" for i in range(n)]


def input_columns(m: int | Mapping) -> list[str]:
    """``u`` for one input, else ``u1 .. um`` (``m`` or a process description)."""
    m = int(m["m"]) if isinstance(m, Mapping) else int(m)
    return ["u"] if m == 1 else [f"u{j + 1}" for j in range(m)]


def iae_state_columns(proc: Mapping) -> list[str]:
    """``iae_x1 .. iae_xn``: the per-state IAE columns of the sweep and baselines tables."""
    return [f"iae_{c}" for c in state_columns(proc)]


def symbol(name: str) -> str:
    """A variable name for figures: trailing digits as subscripts (``x1`` -> ``x₁``)."""
    m = re.fullmatch(r"(.*?[^0-9_])_?([0-9]+)", name)
    return m.group(1) + m.group(2).translate(_SUBSCRIPT) if m else name


def brackets(unit: str) -> str:
    """`` [unit]`` or nothing for a dimensionless / unknown unit."""
    return f" [{unit}]" if unit else ""


def times_unit(*units: str) -> str:
    """The product of units as text, e.g. ``cm s``; empty factors are left out."""
    return " ".join(u for u in units if u)


def common_unit(variables: Sequence[Mapping]) -> str | None:
    """The unit shared by every variable, or None when they differ."""
    units = {str(v.get("unit", "")) for v in variables}
    return units.pop() if len(units) == 1 else None


def time_unit(proc: Mapping) -> str:
    """The process's time unit (empty when unknown)."""
    return str(proc.get("time_unit", "") or "")


def seconds_per_time_unit(proc: Mapping) -> float | None:
    """Seconds in one time unit of the process (None when the unit is not known here)."""
    return SECONDS_PER_UNIT.get(time_unit(proc))


def _join(items: Sequence[str]) -> str:
    items = list(items)
    return items[0] if len(items) == 1 else ", ".join(items[:-1]) + " and " + items[-1]


def iae_unit(proc: Mapping) -> str | None:
    """The unit of the summed IAE (``cm s``), or None when the states' units differ."""
    unit = common_unit(proc["states"])
    return None if unit is None else times_unit(unit, time_unit(proc))


def iae_unit_text(proc: Mapping) -> str:
    """The IAE's unit for prose: ``cm s``, or ``mixed units: c_A mol/L min + T K min``."""
    unit = iae_unit(proc)
    if unit is not None:
        return unit or "dimensionless"
    terms = [f"{s['name']} {times_unit(s['unit'], time_unit(proc))}".strip()
             for s in proc["states"]]
    return "mixed units: " + " + ".join(terms)


def energy_unit(proc: Mapping) -> str | None:
    """The unit of ``sum u^2 tau_Delta`` (``V² s``), or None when the inputs' units differ."""
    unit = common_unit(proc["inputs"])
    if unit is None:
        return None
    return times_unit(f"{unit}²" if unit else "", time_unit(proc))


def energy_unit_text(proc: Mapping) -> str:
    unit = energy_unit(proc)
    if unit is not None:
        return unit or "dimensionless"
    terms = [f"{v['name']} {times_unit(v['unit'] + '²', time_unit(proc))}"
             for v in proc["inputs"]]
    return "mixed units: " + " + ".join(terms)


def cost_is_input_energy(ctx: Mapping) -> bool:
    """True when the MPC's economic cost is ``||u||^2`` (no ``u_ref`` / ``u_scale``), so that
    ``economic_cost`` equals ``control_energy``."""
    cost = ctx.get("cost") or {}
    ref, scale = cost.get("u_ref"), cost.get("u_scale")
    return (cost.get("cost", "input_energy") == "input_energy"
            and (ref is None or all(float(v) == 0.0 for v in ref))
            and (scale is None or all(float(v) == 1.0 for v in scale)))


def economic_cost_unit(ctx: Mapping, proc: Mapping | None = None) -> str | None:
    """The unit of ``economic_cost`` (None when unknown: a cost other than input energy)."""
    proc = proc or process_of(ctx)
    cost = ctx.get("cost") or {}
    if cost.get("cost", "input_energy") != "input_energy":
        return None
    if cost.get("u_scale") is not None:  # l is dimensionless, scaled by u_scale
        return time_unit(proc) or "dimensionless"
    return energy_unit_text(proc)


def cost_formula(ctx: Mapping) -> str:
    """The MPC's stage cost as a formula, e.g. ``l = |u|^2`` or
    ``l = |(u - u_ref) / u_scale|^2, u_ref = [300.0], u_scale = [10.0]``."""
    cost = ctx.get("cost") or {}
    if cost.get("cost", "input_energy") != "input_energy":
        return f"l = {cost.get('cost')}"
    inner = "u" if cost.get("u_ref") is None else "u - u_ref"
    text = f"l = |({inner}) / u_scale|^2" if cost.get("u_scale") is not None else f"l = |{inner}|^2"
    extra = [f"{k} = {cost[k]}" for k in ("u_ref", "u_scale") if cost.get(k) is not None]
    return ", ".join([text, *extra])


def economic_cost_text(ctx: Mapping, proc: Mapping | None = None) -> str:
    """What ``economic_cost`` is, with its unit, from the MPC's cost in the context."""
    proc = proc or process_of(ctx)
    cost = ctx.get("cost") or {}
    unit = economic_cost_unit(ctx, proc)
    if unit is None:
        return (f"sum of the MPC's stage cost l ({cost.get('cost')}) times tau_Delta over the "
                f"scenario{brackets(times_unit('units of l', time_unit(proc)))}")
    inner = "u" if cost.get("u_ref") is None else "u - u_ref"
    if cost.get("u_scale") is not None:
        l_text = f"|({inner}) / u_scale|^2 (dimensionless)"
    else:
        l_text = f"|{inner}|^2"
    extra = [f"{k} = {cost[k]}" for k in ("u_ref", "u_scale") if cost.get(k) is not None]
    note = f"; {', '.join(extra)}" if extra else " (equal to control_energy)"
    return (f"sum of the MPC's economic cost l = {l_text} times tau_Delta over the scenario "
            f"[{unit}]{note}")


def heat_columns(ctx: Mapping, proc: Mapping | None = None) -> list[tuple[str, str, str]]:
    """``[(column, title, unit)]`` of the sweep heat maps: the IAE (one per state when the
    states' units differ, their sum being only indicative), the control energy (the economic
    cost instead when the MPC's cost is not ``||u||^2``) and the median solve time."""
    proc = proc or process_of(ctx)
    tu = time_unit(proc)
    out = []
    if iae_unit(proc) is None:
        out += [(c, f"IAE of {s['name']}", times_unit(s["unit"], tu))
                for c, s in zip(iae_state_columns(proc), proc["states"], strict=True)]
    else:
        out.append(("iae", "IAE", iae_unit(proc)))
    if cost_is_input_energy(ctx):
        out.append(("control_energy", "control energy", energy_unit_text(proc)))
    else:
        out.append(("economic_cost", "economic cost", economic_cost_unit(ctx, proc) or ""))
    out.append(("median_s", "median solve time", "ms"))
    return out


def wording(proc: Mapping, ctx: Mapping) -> dict[str, Any]:
    """Phrases for the report captions (``context["labels"]``), all from the process and the
    MPC's cost; a few flags (``iae_mixed``, ``economic_is_energy``, ``real_time_line``) let a
    caption say what the figures and tables show."""
    tu = time_unit(proc)
    states = [f"{s['label']} {s['name']}" for s in proc["states"]]
    inputs = [f"{v['label']} {v['name']}" for v in proc["inputs"]]
    panels = states + inputs
    if len(panels) == 3:
        where = ["top", "middle", "bottom"]
        panel_text = _join([f"{p} ({w})" for p, w in zip(panels, where, strict=True)])
    else:
        panel_text = "from top to bottom: " + ", ".join(panels)
    bounds = ctx.get("bounds", {}).get("u", [])
    u_bounds = _join([f"{v['name']} in [{cr.fmt(b[0])}, {cr.fmt(b[1])}]"
                      + (f" {v['unit']}" if v["unit"] else "")
                      for v, b in zip(proc["inputs"], bounds, strict=False)]) if bounds else ""
    su = common_unit(proc["states"])
    heat = heat_columns(ctx, proc)
    if len(heat) == 3:
        heat_text = _join([f"{title} ({unit}, {w})" if unit else f"{title} ({w})"
                           for (_, title, unit), w in zip(heat, ["left", "middle", "right"],
                                                          strict=True)])
    else:
        heat_text = "from left to right: " + ", ".join(
            f"{title} ({unit})" if unit else title for _, title, unit in heat)
    dt = float(ctx.get("dt", float("nan")))
    per = seconds_per_time_unit(proc)
    period = f"{cr.fmt(dt)} {tu}".strip()
    if per is not None and tu != "s":
        period += f" = {cr.fmt(dt * per)} s"
    return {
        "model": str(proc.get("model", "")),
        "time_unit": tu or "time units",
        "states": _join(states),
        "state_names": ", ".join(s["name"] for s in proc["states"]),
        "state_units": su if su is not None else ", ".join(
            f"{s['name']} in {s['unit'] or '1'}" for s in proc["states"]),
        "inputs": _join(inputs),
        "input_names": ", ".join(v["name"] for v in proc["inputs"]),
        "input_bounds": u_bounds,
        "panels": panel_text,
        "iae_unit": iae_unit_text(proc),
        "iae_mixed": iae_unit(proc) is None,
        "iae_columns": ", ".join(iae_state_columns(proc)),
        "energy_unit": energy_unit_text(proc),
        "economic_cost": economic_cost_text(ctx, proc),
        "economic_unit": economic_cost_unit(ctx, proc) or "units of l times the time unit",
        "cost_formula": cost_formula(ctx),
        "economic_is_energy": cost_is_input_energy(ctx),
        "heat_panels": heat_text,
        "control_period": period,
        "real_time_line": per is not None,
        "notes": dict(proc.get("notes") or {}),  # the process module's own commentary
    }
