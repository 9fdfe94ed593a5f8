"""The process registry: one class per process, selected by ``plant.model`` in the config.

A process is a subclass of :class:`ccmpc.processes.base.Process` with a ``name`` (see that
module's docstring and ``README.md``, "Bring your own process"). The registry :data:`MODELS`
holds the shipped ones; a study's own process comes from

* ``plant.module``: a ``.py`` file or an importable module name (:func:`load_module`), imported
  before the model is looked up; every ``Process`` subclass with a ``name`` the module defines
  is registered by that import;
* an installed package's entry point in the group ``ccmpc.processes`` (``name = pkg.mod:Class``
  or ``name = pkg.mod``), looked up when a model name is not registered;
* :func:`register`, at run time in one interpreter.

:func:`make_process` and :func:`process_from` build a process from its config. Every failure is a
``ValueError`` of one line naming the field (``plant.model: ...``, ``plant.module: ...``).
"""

from __future__ import annotations

import copy
import hashlib
import importlib
import importlib.metadata
import importlib.util
import re
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import jsonschema

from ccmpc.processes.base import Process
from ccmpc.processes.coupled_tanks import CoupledTanks
from ccmpc.processes.cstr import CSTR
from ccmpc.processes.quadtank import QuadTank

__all__ = ["CSTR", "ENTRY_POINT_GROUP", "MODELS", "CoupledTanks", "QuadTank", "is_module_file",
           "known_models", "load_module", "make_process", "module_location",
           "params_with_defaults", "process_class", "process_from", "register"]

MODELS: dict[str, type[Process]] = {CoupledTanks.name: CoupledTanks, CSTR.name: CSTR,
                                   QuadTank.name: QuadTank}
ENTRY_POINT_GROUP = "ccmpc.processes"
"""The entry-point group of processes shipped as packages (``[project.entry-points]``)."""

_DOTTED = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*")
_LOADED: dict[str, ModuleType] = {}  # plant.module (file: its resolved path) -> the module


def register(cls: type[Process]) -> type[Process]:
    """Add a process class to :data:`MODELS` under ``cls.name`` (usable as a decorator)."""
    if not (isinstance(cls, type) and issubclass(cls, Process)) or not cls.name:
        raise ValueError("register needs a Process subclass with a non-empty name")
    MODELS[cls.name] = cls
    return cls


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


def is_module_file(where: str) -> bool:
    """Whether ``plant.module`` names a file (ends in ``.py`` or has a path separator) rather
    than an importable module."""
    return where.endswith(".py") or "/" in where or "\\" in where


def module_location(where: str) -> str:
    """``plant.module`` as the jobs see it: a file as its absolute, resolved path (a relative
    one from the current directory); a module name unchanged."""
    return str(Path(where).expanduser().resolve()) if is_module_file(where) else where


def _processes_of(module: ModuleType) -> dict[str, type[Process]]:
    """The named ``Process`` subclasses a module defines (or imports), by name."""
    return {obj.name: obj for obj in vars(module).values()
            if isinstance(obj, type) and issubclass(obj, Process) and obj is not Process
            and obj.name}


def _register_module(module: ModuleType, field: str, where: str) -> None:
    """Register every named process of ``module``; a name another class holds is an error."""
    for name, cls in _processes_of(module).items():
        held = MODELS.get(name)
        if held is not None and held is not cls:
            raise ValueError(f"{field}: {where} defines the process {name!r}, a name "
                             f"{held.__module__}.{held.__qualname__} already has")
    for cls in _processes_of(module).values():
        MODELS[cls.name] = cls


def _import_file(path: Path) -> ModuleType:
    """Import a ``.py`` file under a name unique to its path and the same in every
    interpreter; its directory is appended to ``sys.path`` (its own sibling imports)."""
    if not path.is_file():
        raise ValueError(f"plant.module: file not found: {path}")
    stem = re.sub(r"\W", "_", path.stem)
    name = f"ccmpc_user_{stem}_{hashlib.sha256(str(path).encode()).hexdigest()[:12]}"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise ValueError(f"plant.module: cannot import {path} (not a Python source file)")
    module = importlib.util.module_from_spec(spec)
    if str(path.parent) not in sys.path:
        sys.path.append(str(path.parent))
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    except (Exception, SystemExit) as exc:  # the user's code: any failure is one line
        del sys.modules[name]
        raise ValueError(f"plant.module: cannot import {path} ({_one_line(exc)})") from None
    return module


def load_module(where: str) -> ModuleType:
    """Import ``plant.module`` once per interpreter and register the processes it defines.

    Parameters
    ----------
    where
        A ``.py`` file (absolute, or relative to the current directory; config files give it
        relative to their own directory, :func:`ccmpc.study.config.anchor_paths`) or an
        importable module name (``pkg.processes``).

    Raises
    ------
    ValueError
        One line naming ``plant.module``: a missing file, an import error (its type and
        message), a name held by another process class.
    """
    key = module_location(where)
    module = _LOADED.get(key)
    if module is None:
        if is_module_file(where):
            module = _import_file(Path(key))
        elif not _DOTTED.fullmatch(where):
            raise ValueError(f"plant.module: {where!r} is neither a .py file nor a module name")
        else:
            try:
                module = importlib.import_module(where)
            except (Exception, SystemExit) as exc:
                raise ValueError(f"plant.module: cannot import {where} ({_one_line(exc)})") \
                    from None
    _register_module(module, "plant.module", key)  # again if the registry was edited since
    _LOADED[key] = module
    return module


def _entry_points() -> dict[str, list[importlib.metadata.EntryPoint]]:
    out: dict[str, list[importlib.metadata.EntryPoint]] = {}
    for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
        if ep.value not in [e.value for e in out.get(ep.name, [])]:
            out.setdefault(ep.name, []).append(ep)
    return out


def known_models() -> list[str]:
    """The registered process names and those installed packages provide (entry points)."""
    return sorted(set(MODELS) | set(_entry_points()))


def _from_entry_point(model: str) -> None:
    """Register the process an installed package provides under ``model``, if one does."""
    found = _entry_points().get(model, [])
    if len(found) > 1:
        raise ValueError(f"plant.model: {model!r} is provided by several entry points of "
                         f"{ENTRY_POINT_GROUP}: {', '.join(ep.value for ep in found)}")
    if not found:
        return
    ep = found[0]
    where = f"the entry point {model} = {ep.value}"
    try:
        obj = ep.load()
    except (Exception, SystemExit) as exc:
        raise ValueError(f"plant.model: cannot import {where} ({_one_line(exc)})") from None
    if isinstance(obj, ModuleType):
        _register_module(obj, "plant.model", where)
        if model not in _processes_of(obj):
            raise ValueError(f"plant.model: {where} defines no Process named {model!r}")
    elif isinstance(obj, type) and issubclass(obj, Process) and obj.name == model:
        register(obj)
    else:
        raise ValueError(f"plant.model: {where} is not a module or a Process named {model!r}")


def process_class(model: str, module: str | None = None) -> type[Process]:
    """The process class of ``plant.model`` (and ``plant.module``, imported first if given).

    Without a module: the registry, else the entry points of :data:`ENTRY_POINT_GROUP`.
    Raises ``ValueError`` with one line naming ``plant.module`` (a module that cannot be
    imported or defines no process of that name) or ``plant.model`` (an unknown name).
    """
    if module is not None:
        defined = _processes_of(load_module(module))
        if model not in defined:
            has = f"it defines {', '.join(sorted(defined))}" if defined else "it defines none"
            raise ValueError(f"plant.module: {module_location(module)} defines no Process "
                             f"named {model!r} ({has})")
        return defined[model]
    if model not in MODELS:
        _from_entry_point(model)
    if model not in MODELS:
        raise ValueError(f"plant.model: unknown model {model!r}; known: {known_models()}")
    return MODELS[model]


def _fill(instance: dict, schema: dict) -> dict:
    out = copy.deepcopy(instance)
    for key, sub in schema.get("properties", {}).items():
        if key not in out and "default" in sub:
            out[key] = copy.deepcopy(sub["default"])
    return out


def params_with_defaults(model: str, params: Any, module: str | None = None) -> dict:
    """``plant.params`` checked against the process's ``PARAMS_SCHEMA``, defaults filled.

    Raises ``ValueError`` with one line naming the field (``plant.params.<key>: ...``).
    """
    schema = process_class(model, module).PARAMS_SCHEMA  # names an unknown model first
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


def make_process(model: str, params: Any, discretisation: str = "euler",
                 module: str | None = None) -> Process:
    """Build a process from its config: ``plant.model``, ``plant.params``, a discretisation
    and ``plant.module`` (imported first when given: every job is a fresh interpreter)."""
    full = params_with_defaults(model, params, module)
    return process_class(model, module)(discretisation=discretisation, **full)


def process_from(cfg: dict, which: str = "plant") -> Process:
    """The plant (``which='plant'``) or the MPC prediction model (``which='mpc'``)."""
    plant = cfg["plant"]
    disc = plant["discretisation"] if which == "plant" else cfg["mpc"]["discretisation"]
    return make_process(plant["model"], plant["params"], disc, plant.get("module"))
