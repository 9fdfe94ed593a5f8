"""The version of the code behind an artifact: a content hash of the ``ccmpc`` modules a job uses.

:func:`modules_of` reads a stage script and follows its imports of ``ccmpc`` statically (``ast``:
``import ccmpc.x``, ``from ccmpc.x import y``, ``from . import y``, imports inside functions too,
each package's ``__init__`` included); :func:`code_hash` hashes those files' bytes. The workflow
passes the hash to each rule as ``params.code``, so Snakemake's params rerun trigger reruns exactly
the jobs whose code changed, and each script writes it into its artifacts' metadata.

A study's own process lives outside ``ccmpc`` (``plant.module``, an installed package's entry
point): :func:`process_sources` names its source files and :func:`with_sources` adds their bytes
to the hash of the stages that build the process, so any edit of them reruns exactly those jobs.
Only the files that define the module and the process class are hashed, not what they import.

Parsing is the slow part (a few hundred ms per Snakemake start): :func:`parse_cache` keeps each
file's imports, keyed by a SHA-256 of its name and bytes, in a JSON file (the workflow's is in
``.snakemake/``), so only new or edited files are parsed again. The cache holds parse results,
never hashes: a hash is always of the files' bytes as they are now.
"""

from __future__ import annotations

import ast
import hashlib
import inspect
import json
import os
import sys
import tempfile
from collections.abc import Iterable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path

from ccmpc.processes import load_module, process_class

__all__ = ["PACKAGE", "code_hash", "module_file", "modules_of", "parse_cache", "process_sources",
           "script_hash", "with_sources"]

PACKAGE = "ccmpc"
_ROOT = Path(__file__).resolve().parents[1]  # the ccmpc package directory in use


def module_file(module: str, root: Path = _ROOT) -> Path | None:
    """The source file of a ``ccmpc`` module (a package's ``__init__.py``), or None."""
    parts = module.split(".")
    if parts[0] != PACKAGE:
        return None
    base = root.joinpath(*parts[1:])
    for path in (base / "__init__.py", base.with_suffix(".py")):
        if path.is_file():
            return path
    return None


_BLOCKS = ("body", "orelse", "finalbody", "handlers", "cases")


def _statements(tree: ast.AST):
    """Every statement of a parsed file, nested ones (in functions, classes, branches, ``try``,
    ``with``, ``match``) included: imports are statements, so expressions need no visit."""
    todo = [tree]
    while todo:
        node = todo.pop()
        yield node
        for field in _BLOCKS:
            todo.extend(getattr(node, field, ()))


def _imported(tree: ast.AST, module: str, is_package: bool) -> set[str]:
    """The module names one parsed file imports (candidates; not all of them exist)."""
    package = module if is_package else module.rpartition(".")[0]
    out: set[str] = set()
    for node in _statements(tree):
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: from the module's package, `level - 1` packages up
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            out.add(base)
            out.update(f"{base}.{alias.name}" for alias in node.names)  # submodules imported
    return out


_PARSED: dict[str, frozenset[str]] = {}
"""The ``ccmpc`` imports of each file's content (keyed by :func:`_parse_key`), parsed once per
process (a Snakefile hashes several scripts that share most of their modules) or read from a
:func:`parse_cache`."""
_USED: set[str] = set()  # the keys this process asked for (what a parse cache keeps)


def _parse_key(module: str, is_package: bool, source: bytes) -> str:
    """SHA-256 of what the parse result depends on: the module's name, kind and bytes."""
    head = f"{module}\0{int(is_package)}\0".encode()
    return hashlib.sha256(head + source).hexdigest()


def _imports_of(path: Path, module: str) -> frozenset[str]:
    is_package = path.name == "__init__.py"
    source = path.read_bytes()
    key = _parse_key(module, is_package, source)
    _USED.add(key)
    if key not in _PARSED:
        tree = ast.parse(source, filename=str(path))
        _PARSED[key] = frozenset(m for m in _imported(tree, module, is_package)
                                 if m.split(".")[0] == PACKAGE)
    return _PARSED[key]


def _read_cache(path: Path) -> dict[str, frozenset[str]]:
    """The entries of a parse cache file; none for a missing, unreadable or malformed one
    (a cache: it is rebuilt, never trusted beyond its form)."""
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    entries = doc.get("imports") if isinstance(doc, dict) else None
    if not isinstance(entries, dict):
        return {}
    return {k: frozenset(v) for k, v in entries.items()
            if isinstance(k, str) and len(k) == 64 and isinstance(v, list)
            and all(isinstance(m, str) and m.split(".")[0] == PACKAGE for m in v)}


def _write_cache(path: Path, entries: dict[str, frozenset[str]]) -> None:
    """``entries`` to ``path`` atomically (temp file, rename); a failure leaves no file."""
    doc = {"imports": {k: sorted(v) for k, v in sorted(entries.items())}}
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".part")
        with os.fdopen(fd, "w") as out:
            json.dump(doc, out)
        os.replace(tmp, path)
    except OSError:  # a read-only checkout: no cache, the same hashes
        if tmp is not None and os.path.exists(tmp):
            os.unlink(tmp)


@contextmanager
def parse_cache(path: str | Path) -> Iterator[None]:
    """Within the block, files whose imports ``path`` (JSON) holds are not parsed again; at its
    end ``path`` keeps the entries the block used (a stale file's entry drops out).

    Keyed by content, so an edited file is parsed again: every :func:`modules_of` and
    :func:`script_hash` is what it would be without the cache.
    """
    path = Path(path)
    cached = _read_cache(path)
    for key, imports in cached.items():
        _PARSED.setdefault(key, imports)
    _USED.clear()
    try:
        yield
    finally:
        used = {k: _PARSED[k] for k in _USED if k in _PARSED}
        if used != cached:
            _write_cache(path, used)


def _parents(module: str) -> list[str]:
    """``a.b.c`` -> ``[a, a.b, a.b.c]``: importing a module runs every package above it."""
    parts = module.split(".")
    return [".".join(parts[: i + 1]) for i in range(len(parts))]


def _closure(start: tuple[str, ...], root: Path) -> tuple[str, ...]:
    seen: set[str] = set()
    todo = [m for name in start for m in _parents(name)]
    while todo:
        name = todo.pop()
        path = module_file(name, root)
        if name in seen or path is None:
            continue
        seen.add(name)
        for imported in _imports_of(path, name):
            todo.extend(_parents(imported))
    return tuple(sorted(seen))


def modules_of(script_path: str | Path, root: Path = _ROOT) -> list[str]:
    """Every ``ccmpc`` module a script runs: the transitive closure of its imports.

    Parameters
    ----------
    script_path
        A Python file (e.g. ``workflow/scripts/simulate_closed_loop.py``).
    root
        The ``ccmpc`` package directory whose files are followed (default: the one in use).

    Returns
    -------
    list of str
        Sorted dotted module names, packages' ``__init__`` included (``ccmpc``,
        ``ccmpc.control``, ``ccmpc.control.mpc``, ...).
    """
    start = tuple(sorted(_imports_of(Path(script_path), "__main__")))
    return list(_closure(start, Path(root)))


def code_hash(modules: Iterable[str], root: Path = _ROOT) -> str:
    """SHA-256 (hex) of the modules' names and bytes, in sorted order.

    Raises
    ------
    ValueError
        A module that has no source file under ``root``.
    """
    digest = hashlib.sha256()
    for module in sorted(set(modules)):
        path = module_file(module, root)
        if path is None:
            raise ValueError(f"code_hash: no source file for module {module!r} under {root}")
        digest.update(module.encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()


def script_hash(script_path: str | Path, root: Path = _ROOT) -> str:
    """:func:`code_hash` of :func:`modules_of` a script: the code version of its artifacts."""
    return code_hash(modules_of(script_path, root), root)


def process_sources(cfg: Mapping, root: Path = _ROOT) -> list[Path]:
    """The source files of a validated study's process outside the ``ccmpc`` package ``root``:
    the ``plant.module`` file (or the imported module's file) and the file defining the process
    class; ``[]`` for a shipped process (its modules are in every stage's closure)."""
    plant = cfg["plant"]
    files: set[Path] = set()
    if plant.get("module") is not None:
        files.add(Path(load_module(plant["module"]).__file__ or ""))
    cls = process_class(plant["model"], plant.get("module"))
    module = sys.modules.get(cls.__module__)
    if module is not None and getattr(module, "__file__", None):
        files.add(Path(inspect.getsourcefile(module) or module.__file__))
    root = Path(root).resolve()
    out = [p.resolve() for p in files if p.name and p.is_file()]
    return sorted(p for p in out if root not in p.parents)


def with_sources(code: str, files: Iterable[str | Path]) -> str:
    """``code`` (a :func:`code_hash`) extended by the files' bytes in sorted order; unchanged
    for no files (a shipped process's jobs keep their hash)."""
    files = sorted(Path(p) for p in files)
    if not files:
        return code
    digest = hashlib.sha256(code.encode() + b"\0")
    for path in files:
        digest.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()
