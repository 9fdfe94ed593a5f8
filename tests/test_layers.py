"""The library's layers point down only, with no import circle and no private import across
modules.

Layers, top to bottom (``ccmpc/<package>``): report > study > simulation > verify > control >
geodesic > synthesis > processes > the utilities ``io``, ``codegen``, ``jobserver``,
``polynomial``, ``interval`` and ``status``.
``verify`` sits above ``control``: it checks the contraction controller's law (ctl int taus)
on sampled pairs.
Checked statically (``ast``), lazy imports inside functions included.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "ccmpc"
UTILITIES = ("io", "codegen", "jobserver", "polynomial", "interval", "status")
LAYERS = [*UTILITIES, "processes", "synthesis", "geodesic", "control", "verify", "simulation",
          "study", "report"]
RANK = {name: (0 if name in UTILITIES else LAYERS.index(name)) for name in LAYERS}


def module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


MODULES = {module_name(p): p for p in PACKAGE.rglob("*.py")}


def imports(path: Path) -> list[tuple[str, list[str]]]:
    """``(module, names)`` of every ``ccmpc`` import in a file, lazy ones included."""
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if node.module == "ccmpc" or node.module.startswith("ccmpc."):
                names = [a.name for a in node.names]
                subs = [f"{node.module}.{n}" for n in names if f"{node.module}.{n}" in MODULES]
                out.append((node.module, names))
                out.extend((s, []) for s in subs)
        elif isinstance(node, ast.Import):
            out.extend((a.name, []) for a in node.names if a.name.startswith("ccmpc."))
    return out


def layer(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[1] in RANK else None


def test_every_module_is_in_a_layer():
    stray = [m for m in MODULES if m != "ccmpc" and layer(m) is None]
    assert not stray, f"modules outside the layers {LAYERS}: {stray}"


@pytest.mark.parametrize("module", sorted(m for m in MODULES if m != "ccmpc"))
def test_imports_point_down(module):
    mine = RANK[layer(module)]
    bad = []
    for target, _ in imports(MODULES[module]):
        other = layer(target)
        if other is not None and other != layer(module) and RANK[other] > mine:
            bad.append(target)
    assert not bad, f"{module} (layer {layer(module)}) imports layers above it: {bad}"


@pytest.mark.parametrize("module", sorted(MODULES))
def test_no_private_imports_across_modules(module):
    bad = [f"{target}.{n}" for target, names in imports(MODULES[module]) if target != module
           for n in names if n.startswith("_") and n != "__version__"]
    assert not bad, f"{module} imports private names of other modules: {bad}"


def test_no_import_circle():
    graph = {m: {t for t, _ in imports(p) if t in MODULES and t != m} for m, p in MODULES.items()}
    # a package imports its own submodules to re-export them: that edge is not a dependency
    for m in graph:
        graph[m] = {t for t in graph[m] if not t.startswith(m + ".")}
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for t in sorted(graph[m]):
            if state.get(t) == 1:
                cycle = stack[stack.index(t):] + [t]
                pytest.fail("import circle: " + " -> ".join(cycle))
            if t not in state:
                visit(t)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)


def test_a_test_module_would_catch_an_upward_import(tmp_path):
    """The checker itself: an upward import written to a file is found."""
    f = tmp_path / "x.py"
    f.write_text("def g():\n    from ccmpc.report.tables import x\n")
    assert ("ccmpc.report.tables", ["x"]) in imports(f)
