"""House rule: a function fits a screen.

Every function and method in ``ccmpc/`` (nested ones too) is at most :data:`MAX_LINES` lines,
counted from its ``def`` to the end of its body, docstring included (decorators not counted).
A literal that assembles an artifact counts like any other code: a long one is built by
helpers, a section each. Checked statically (``ast``).
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "ccmpc"
MAX_LINES = 60

PENDING: set[str] = set()
"""Functions over the limit that are still to be split; the set only shrinks (a function that
fits is an error here until it is taken off)."""


def function_lengths(path: Path, root: Path = ROOT) -> list[tuple[str, int]]:
    """``("file:Class.function", lines)`` of every function in ``path``, nested ones
    included, with ``file`` relative to ``root``."""
    rel = path.relative_to(root).as_posix()
    out: list[tuple[str, int]] = []

    def walk(node: ast.AST, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                name = prefix + child.name
                out.append((f"{rel}:{name}", child.end_lineno - child.lineno + 1))
                walk(child, name + ".")
            elif isinstance(child, ast.ClassDef):
                walk(child, prefix + child.name + ".")
            else:
                walk(child, prefix)

    walk(ast.parse(path.read_text()), "")
    return out


def too_long(package: Path = PACKAGE, root: Path = ROOT) -> dict[str, int]:
    """Every function of ``package`` over :data:`MAX_LINES`, with its length."""
    return {name: n for path in sorted(package.rglob("*.py"))
            for name, n in function_lengths(path, root) if n > MAX_LINES}


def test_functions_fit_a_screen():
    over = {name: n for name, n in too_long().items() if name not in PENDING}
    listing = "\n".join(f"  {name}: {n} lines" for name, n in sorted(over.items()))
    assert not over, f"functions over {MAX_LINES} lines (split them):\n{listing}"


def test_pending_only_shrinks():
    over = too_long()
    done = sorted(name for name in PENDING if name not in over)
    assert not done, f"these fit (or are gone) now: take them off PENDING: {done}"


def test_a_planted_long_function_is_found(tmp_path):
    """The checker itself: a method one line over the limit is listed with its length, one
    at the limit is not."""
    pkg = tmp_path / "ccmpc"
    pkg.mkdir()
    body = "\n".join(f"        x{i} = {i}" for i in range(MAX_LINES - 2))
    (pkg / "planted.py").write_text(
        "class A:\n"
        "    @staticmethod\n"
        f"    def fits():\n        \"\"\"Doc.\"\"\"\n{body}\n\n"
        f"    def long():\n        \"\"\"Doc.\"\"\"\n{body}\n        return 0\n")
    assert too_long(pkg, tmp_path) == {"ccmpc/planted.py:A.long": MAX_LINES + 1}
