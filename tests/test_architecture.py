"""The architecture contract of pyproject.toml ([tool.importlinter]): one-way stages, no import cycle.

The contract is run on the package as it is, and on a copy with one upward import added, which it must refuse
(so the contract is known to bite).
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

from helpers import ROOT

LINT = [sys.executable, "-c",
        "import sys; from importlinter.cli import lint_imports_command; sys.exit(lint_imports_command())"]


def _lint(root: Path) -> subprocess.CompletedProcess:
    env = {"PYTHONPATH": str(root), "PATH": "/usr/bin:/bin"}
    return subprocess.run([*LINT, "--no-cache"], cwd=root, env=env, capture_output=True, text=True, timeout=120)


def test_the_package_keeps_its_architecture_contract():
    out = _lint(ROOT)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-2000:]
    assert "2 kept, 0 broken" in out.stdout


def _copy(tmp_path: Path) -> Path:
    root = tmp_path / "repo"
    shutil.copytree(ROOT / "blfrun", root / "blfrun", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", root / "pyproject.toml")
    return root


def test_an_upward_import_breaks_the_layers(tmp_path):
    root = _copy(tmp_path)
    modes = root / "blfrun" / "core" / "modes.py"
    modes.write_text(modes.read_text()
                     + "\n\ndef _late():\n    from blfrun.output.run_report import render_report  # noqa\n")
    out = _lint(root)
    assert out.returncode != 0 and "blfrun.core.modes -> blfrun.output.run_report" in out.stdout, out.stdout[-2000:]


def test_a_cycle_inside_a_package_breaks_the_contract(tmp_path):
    root = _copy(tmp_path)
    base = root / "blfrun" / "analysis" / "checks" / "base.py"
    base.write_text(base.read_text() + "\n\ndef _late():\n    from blfrun.analysis.checks import verdict  # noqa\n")
    out = _lint(root)
    assert out.returncode != 0 and "no import cycle" in out.stdout and "BROKEN" in out.stdout, out.stdout[-2000:]


def test_the_package_is_laid_out_as_the_pipeline_and_no_two_modules_share_a_name():
    """40 modules sat directly in blfrun/ beside 5 packages, and names collided (reference.py, the admittance block,
    vs engines/reference.py, the numpy engine): one folder per stage, no loose module, no name twice."""
    package = Path(__file__).resolve().parent.parent / "blfrun"
    stages = {"app", "output", "analysis", "results", "sim", "model", "scenario", "plant", "signals", "core", "runtime"}
    loose = sorted(p.name for p in package.glob("*.py") if p.name != "__init__.py")
    folders = {p.name for p in package.iterdir() if p.is_dir() and any(p.rglob("*.py"))}  # not a stale __pycache__
    assert loose == [] and folders == stages, (loose, folders ^ stages)
    names = [p.name for p in package.rglob("*.py") if p.name != "__init__.py" and "__pycache__" not in p.parts]
    assert sorted({n for n in names if names.count(n) > 1}) == []
