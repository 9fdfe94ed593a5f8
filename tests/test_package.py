"""The package that installs: the wheel holds every module and data file of ``ccmpc/``, and the
installed (non-editable) package runs the first stage of config/quick.yaml."""

import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest
from study_copy import QUICK, copy_workflow

ROOT = Path(__file__).resolve().parent.parent


def _source_files() -> set[str]:
    """Every file of ccmpc/ that git tracks (modules and package data)."""
    proc = subprocess.run(["git", "ls-files", "ccmpc"], cwd=ROOT, capture_output=True, text=True)
    if proc.returncode != 0:  # not a git checkout: the files on disk
        return {p.relative_to(ROOT).as_posix() for p in (ROOT / "ccmpc").rglob("*")
                if p.is_file() and "__pycache__" not in p.parts}
    return set(proc.stdout.split())


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """The wheel, built from a copy of the project (no build/ left in the source tree)."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    shutil.copytree(ROOT / "ccmpc", src / "ccmpc", ignore=shutil.ignore_patterns("__pycache__"))
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet", str(src),
                           "-w", str(tmp / "dist")], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    (found,) = (tmp / "dist").glob("ccmpc-*.whl")
    return found


def test_the_wheel_holds_every_module_and_data_file(wheel):
    with zipfile.ZipFile(wheel) as whl:
        packaged = {n for n in whl.namelist() if n.startswith("ccmpc/")}
    assert packaged == _source_files()
    assert "ccmpc/study/config.schema.yaml" in packaged
    assert "ccmpc/control/mpc.py" in packaged and "ccmpc/verify/lmi.py" in packaged


def test_the_workflow_schema_is_the_package_schema():
    link = ROOT / "workflow" / "schemas" / "config.schema.yaml"
    assert link.resolve() == (ROOT / "ccmpc" / "study" / "config.schema.yaml").resolve()


def _venv(tmp: Path, wheel: Path) -> Path:
    """A fresh venv with the wheel installed and the test environment's dependencies visible
    (a .pth line: a plain path, so the editable install's finder there is not run)."""
    venv = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    python = venv / "bin" / "python"
    site = Path(subprocess.run([str(python), "-c", "import sysconfig; "
                                "print(sysconfig.get_paths()['purelib'])"],
                               capture_output=True, text=True, check=True).stdout.strip())
    (site / "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    proc = subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install",
                           "--quiet", "--no-deps", "--no-index", "--ignore-installed", str(wheel)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return python


def test_the_installed_package_runs_the_first_stage(wheel, tmp_path):
    """A fresh venv, the wheel installed (not editable), no source tree on the path: the
    synthesis jobs of config/quick.yaml in a scratch copy of the workflow (about 10 s)."""
    python = _venv(tmp_path, wheel)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    site = str(python.parent.parent / "lib")
    proc = subprocess.run([str(python), "-c", "import sys, ccmpc\nfrom ccmpc.study import config"
                           "\nprint(ccmpc.__file__); print(config.SCHEMA_PATH)\n"
                           "print(any('editable' in repr(f) for f in sys.meta_path))"],
                          capture_output=True, text=True, env=env, cwd=tmp_path, check=True)
    module, schema, editable = proc.stdout.split()
    assert module.startswith(site) and schema.startswith(site) and editable == "False"
    assert Path(schema).is_file()
    work = copy_workflow(tmp_path / "work")
    assert not (work / "ccmpc").exists()
    proc = subprocess.run([str(python), "-m", "snakemake", "--cores", "2", "--until",
                           "synthesise_metric", *QUICK], cwd=work, env=env, capture_output=True,
                          text=True, timeout=900, stdin=subprocess.DEVNULL)
    assert proc.returncode == 0, proc.stderr[-4000:]
    metrics = sorted(p.name for p in (work / "results" / "metrics").glob("*.json"))
    assert metrics == ["tau10_beta0.3.json", "tau1_beta0.3.json", "tau1_beta0.35.json",
                       "tau20_beta0.3.json"]
    assert not (work / "results" / "verification").exists()
