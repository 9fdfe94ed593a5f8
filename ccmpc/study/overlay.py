"""Config files as a Snakemake user writes them: whole studies and overlays.

The one rule: a config file that says which process it studies (``plant: {model: ...}``) is a
*whole study* and stands alone (the schema's defaults fill what it leaves out); any other file is
an *overlay*, laid over ``config/config.yaml`` (or over the whole study given before it). Overlays
apply in the order given and merge as Snakemake merges config files: mappings key by key, every
other value (lists included) replaced. ``--config key=value`` goes on top of all of them. A study
of one process is therefore never mixed with another process's parameters. A relative path in a
file (``plant.module``) is read from that file's directory before any merge
(:func:`ccmpc.study.config.anchor_paths`), so it means the same in a study and in an overlay.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml

from ccmpc.study.config import ConfigError, anchor_paths, copy_tree, parse_yaml

__all__ = ["compose", "is_study", "layer", "merge", "read"]


def is_study(doc: Mapping) -> bool:
    """Whether a config file is a whole study: it names its process (``plant.model``)."""
    plant = doc.get("plant")
    return isinstance(plant, Mapping) and "model" in plant


def merge(base: Mapping, overlay: Mapping) -> dict:
    """``base`` with ``overlay`` laid over it: mappings merged key by key, other values replaced.

    Parameters
    ----------
    base, overlay
        Config trees (nested mappings); neither is modified.

    Returns
    -------
    dict
        A new tree of plain dicts and lists.
    """
    out = copy_tree(base)
    for key, value in overlay.items():
        key = str(key)
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = merge(out[key], value)
        else:
            out[key] = copy_tree(value)
    return out


def layer(default: Mapping, files: Sequence[tuple[str, Mapping]],
          command_line: Mapping | None = None) -> dict:
    """The study config from the default study, the given files in order and ``--config``.

    Parameters
    ----------
    default
        The default study (``config/config.yaml``), the base unless a whole study is given.
    files
        ``(name, tree)`` of each ``--configfile`` in command-line order. A whole study
        (:func:`is_study`) may come only first; the others are overlays.
    command_line
        The ``--config key=value`` pairs, laid over everything else.

    Returns
    -------
    dict
        The merged, not yet validated, config.

    Raises
    ------
    ConfigError
        A whole study given after another file (naming both).
    """
    config = copy_tree(default)
    for i, (name, doc) in enumerate(files):
        if is_study(doc):
            if i:
                raise ConfigError(name, f"names plant.model (a whole study) after {files[i - 1][0]}"
                                        "; give the study first, overlays after it")
            config = copy_tree(doc)
        else:
            config = merge(config, doc)
    return merge(config, command_line or {})


def read(path: str | Path) -> dict:
    """One config file as a tree (an empty file is an empty overlay), its relative paths
    made absolute from its directory."""
    path = Path(path)
    try:
        doc = parse_yaml(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(str(path), "file not found") from None
    except yaml.YAMLError as exc:
        raise ConfigError(str(path), f"not valid YAML ({str(exc).splitlines()[0]})") from None
    if doc is None:
        return {}
    if not isinstance(doc, Mapping):
        raise ConfigError(str(path), f"a config file is a mapping of sections, not a "
                                     f"{type(doc).__name__}")
    return anchor_paths(copy_tree(doc), path.parent)


def compose(default: str | Path, paths: Sequence[str | Path],
            command_line: Mapping | None = None, replace: bool = False,
            ) -> tuple[dict, list[Any]]:
    """Read and :func:`layer` the config files of a run of the workflow.

    Parameters
    ----------
    default
        The default study's file (``config/config.yaml``).
    paths
        The ``--configfile`` files in command-line order.
    command_line
        The ``--config`` pairs.
    replace
        Snakemake's ``--replace-workflow-config``: the default is not the base of overlays.

    Returns
    -------
    config : dict
        The merged, not yet validated, config.
    used : list
        The files the config comes from, in order (``default`` first when it is the base); the
        items of ``paths`` are returned as given.
    """
    files = [(str(p), read(p)) for p in paths]
    standalone = replace or (bool(files) and is_study(files[0][1]))
    base = {} if standalone else read(default)
    used = list(paths) if standalone else [default, *paths]
    return layer(base, files, command_line), used
