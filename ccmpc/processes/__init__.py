"""The process registry: one module per process, selected by ``plant.model`` in the config.

A user brings a process by writing one module that subclasses
:class:`ccmpc.processes.base.Process` (see that module's docstring and ``README.md``, "Bring your
own process") and registering it, either here in :data:`MODELS` or at run time with
:func:`register`; :func:`make_process` and :func:`process_from` build one from its parameters
or from a config.
"""

from __future__ import annotations

import copy
from typing import Any

import jsonschema

from ccmpc.processes.base import Process
from ccmpc.processes.coupled_tanks import CoupledTanks
from ccmpc.processes.cstr import CSTR
from ccmpc.processes.quadtank import QuadTank

__all__ = ["CSTR", "MODELS", "CoupledTanks", "QuadTank", "make_process", "params_with_defaults",
           "process_from", "register"]

MODELS: dict[str, type[Process]] = {CoupledTanks.name: CoupledTanks, CSTR.name: CSTR,
                                   QuadTank.name: QuadTank}


def register(cls: type[Process]) -> type[Process]:
    """Add a process class to :data:`MODELS` under ``cls.name`` (usable as a decorator)."""
    if not (isinstance(cls, type) and issubclass(cls, Process)) or not cls.name:
        raise ValueError("register needs a Process subclass with a non-empty name")
    MODELS[cls.name] = cls
    return cls


def _fill(instance: dict, schema: dict) -> dict:
    out = copy.deepcopy(instance)
    for key, sub in schema.get("properties", {}).items():
        if key not in out and "default" in sub:
            out[key] = copy.deepcopy(sub["default"])
    return out


def params_with_defaults(model: str, params: Any) -> dict:
    """``plant.params`` checked against the process's ``PARAMS_SCHEMA``, defaults filled.

    Raises ``ValueError`` with one line naming the field (``plant.params.<key>: ...``).
    """
    if model not in MODELS:
        raise ValueError(f"plant.model: unknown model {model!r}; known: {sorted(MODELS)}")
    schema = MODELS[model].PARAMS_SCHEMA
    if params is None:
        params = {}
    errors = list(jsonschema.Draft202012Validator(schema).iter_errors(params))
    if errors:
        err = min(errors, key=lambda e: (len(e.absolute_path), str(e.absolute_path)))
        where = ".".join(str(p) for p in err.absolute_path)
        message = err.message.splitlines()[0]
        if err.validator == "additionalProperties":
            message = f"unknown key ({message})"
        raise ValueError(f"plant.params{'.' + where if where else ''}: {message}")
    return _fill(params, schema)


def make_process(model: str, params: Any, discretisation: str = "euler") -> Process:
    """Build a process from its config: ``plant.model``, ``plant.params``, a discretisation."""
    full = params_with_defaults(model, params)  # names an unknown model first
    return MODELS[model](discretisation=discretisation, **full)


def process_from(cfg: dict, which: str = "plant") -> Process:
    """The plant (``which='plant'``) or the MPC prediction model (``which='mpc'``)."""
    disc = cfg["plant"]["discretisation"] if which == "plant" else cfg["mpc"]["discretisation"]
    return make_process(cfg["plant"]["model"], cfg["plant"]["params"], disc)
