"""One home per status: the artifact and step statuses are defined in ``ccmpc/status.py`` only.

The library, the workflow (scripts, rules, Snakefile, caption templates) and the benchmarks name
an artifact status through :class:`ccmpc.status.ArtifactStatus`: a quoted ``completed``,
``not_run``, ``not_verified`` or ``optimal`` anywhere else fails, naming the file and line. The
tests are not searched: they compare against the plain strings, independent of the enum.
"""

from __future__ import annotations

import ast
import json
import re
from pathlib import Path

from ccmpc import status
from ccmpc.control import status as control_status
from ccmpc.status import ArtifactStatus, Status

ROOT = Path(__file__).resolve().parent.parent
HOME = ROOT / "ccmpc" / "status.py"
BARE = ("completed", "not_run", "not_verified", "optimal")
"""The artifact statuses as the artifacts spell them."""
QUOTED = re.compile(r"(['\"])(" + "|".join(BARE) + r")\1")


def searched(root: Path = ROOT) -> list[Path]:
    """Every file of the library, the workflow and the benchmarks under ``root``, the enum's
    own module left out."""
    files = [*root.glob("ccmpc/**/*.py"), *root.glob("bench/**/*.py"),
             *root.glob("workflow/scripts/*.py"), *root.glob("workflow/rules/*.smk"),
             *root.glob("workflow/report/*.rst"),
             *[p for p in (root / "Snakefile", root / "workflow/Snakefile") if p.is_file()]]
    own = root / HOME.relative_to(ROOT)
    return sorted(p for p in files if p != own)


def bare_statuses(paths: list[Path], root: Path = ROOT) -> list[str]:
    """``file:line: text`` of every quoted bare artifact status in ``paths``."""
    out = []
    for path in paths:
        for no, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            if QUOTED.search(line):
                out.append(f"{path.relative_to(root)}:{no}: {line.strip()}")
    return out


def test_no_bare_artifact_status_outside_the_enum():
    paths = searched()
    assert any(p.suffix == ".rst" for p in paths) and any(p.suffix == ".smk" for p in paths)
    found = bare_statuses(paths)
    assert not found, "bare artifact statuses (use ccmpc.status.ArtifactStatus):\n" + "\n".join(
        found)


def test_the_checker_finds_a_planted_bare_status(tmp_path):
    """A copy of a script with one status typed out is caught, by file and line."""
    script = ROOT / "workflow/scripts/tabulate.py"
    copy = tmp_path / "workflow/scripts/tabulate.py"
    copy.parent.mkdir(parents=True)
    lines = script.read_text(encoding="utf-8").splitlines()
    lines.insert(3, 'DONE = "not_run"')
    copy.write_text("\n".join(lines) + "\n", encoding="utf-8")
    assert searched(tmp_path) == [copy]
    assert bare_statuses([copy], tmp_path) == ['workflow/scripts/tabulate.py:4: DONE = "not_run"']
    copy.write_text("x = {'optimal': 1}\ny = 'optimal_inaccurate'  # ``completed`` in prose\n")
    assert bare_statuses([copy], tmp_path) == ["workflow/scripts/tabulate.py:1: x = {'optimal': 1}"]


def test_the_enum_spells_the_artifacts_strings():
    assert {s.value for s in ArtifactStatus} >= set(BARE)
    for text in BARE:
        member = ArtifactStatus(text)
        assert member == text and str(member) == text and f"{member}" == text
        assert json.dumps({"status": member}) == json.dumps({"status": text})


def test_each_status_enum_has_one_definition():
    """``Status`` and ``ArtifactStatus`` are classes of ``ccmpc/status.py`` only; the control
    layer maps IPOPT's words onto the same ``Status``."""
    defined = {}
    for path in (ROOT / "ccmpc").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ClassDef) and node.name in ("Status", "ArtifactStatus"):
                defined.setdefault(node.name, []).append(path.relative_to(ROOT).as_posix())
    assert defined == {"Status": ["ccmpc/status.py"], "ArtifactStatus": ["ccmpc/status.py"]}
    assert control_status.from_ipopt({"return_status": "Solve_Succeeded"}) is Status.SOLVED
    assert control_status.from_ipopt({}) is status.Status.SOLVER_FAILED
