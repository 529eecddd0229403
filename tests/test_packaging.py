"""pyproject.toml against the tree: every package and shipped scenario is in the wheel, the license is declared.

The wheel itself is built, installed outside the repository and run by .ci/run (after the tests).
"""

from __future__ import annotations

import fnmatch
import tomllib

import pytest
from helpers import ROOT

PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
SETUPTOOLS = PYPROJECT["tool"]["setuptools"]


def folder(package: str):
    """Where setuptools takes ``package`` from: the longest package-dir prefix that maps it, else its own path."""
    parts = package.split(".")
    for k in range(len(parts), 0, -1):
        mapped = SETUPTOOLS["package-dir"].get(".".join(parts[:k]))
        if mapped is not None:
            return ROOT / mapped / "/".join(parts[k:])
    return ROOT / "/".join(parts)


def test_every_blfrun_package_is_listed():
    on_disk = {
        ".".join(p.parent.relative_to(ROOT).parts) for p in (ROOT / "blfrun").rglob("__init__.py")
    }  # a subpackage missing from the list would be missing from the wheel
    listed = set(SETUPTOOLS["packages"])
    assert on_disk <= listed, f"add {sorted(on_disk - listed)} to [tool.setuptools] packages"
    for package in listed:
        assert folder(package).is_dir(), package


def test_every_shipped_scenario_file_is_package_data():
    data = SETUPTOOLS["package-data"]
    root = folder("blfrun.scenarios")
    files = [p.relative_to(root) for p in root.rglob("*") if p.is_file()]
    assert any(f.name == "paper.toml" for f in files)
    for f in files:
        package = ".".join(("blfrun.scenarios", *f.parts[:-1]))
        assert package in SETUPTOOLS["packages"], f"{f}: add {package} to the packages"
        assert any(fnmatch.fnmatch(f.name, g) for g in data.get(package, [])), f"{f} is not package data"


def test_license_and_typing_metadata():
    project = PYPROJECT["project"]
    assert project["license"] == "BSD-3-Clause"  # an SPDX expression (PEP 639), not the deprecated table
    assert project["license-files"] == ["LICENSE"]
    text = (ROOT / "LICENSE").read_text()
    assert text.startswith("BSD 3-Clause License") and "blfrun authors" in text
    assert "Typing :: Typed" in project["classifiers"]
    assert (ROOT / "blfrun" / "py.typed").is_file() and "py.typed" in SETUPTOOLS["package-data"]["blfrun"]
    assert "License ::" not in " ".join(project["classifiers"])  # PEP 639: the expression replaces them


@pytest.mark.parametrize("extra, needs", [("robots", "example-robot-data-loaders"), ("dev", "build")])
def test_extras(extra, needs):
    assert any(r.startswith(needs) for r in PYPROJECT["project"]["optional-dependencies"][extra])


def test_the_notebook_extra_installs_what_the_notebook_docs_run():
    """docs/notebooks.md tells a user to run `jupyter lab` and `jupyter nbconvert`: the `notebook` extra installs
    both (it held tqdm and ipywidgets only)."""
    import re

    extra = {re.split(r"[<>=!~ \[]", r)[0] for r in PYPROJECT["project"]["optional-dependencies"]["notebook"]}
    commands = set(re.findall(r"`jupyter (\w+)", (ROOT / "docs" / "notebooks.md").read_text()))
    assert commands >= {"lab", "nbconvert"}
    assert {"lab": "jupyterlab", "nbconvert": "nbconvert"}.keys() >= commands
    assert {{"lab": "jupyterlab", "nbconvert": "nbconvert"}[c] for c in commands} <= extra, (commands, extra)
    assert {"tqdm", "ipywidgets"} <= extra
