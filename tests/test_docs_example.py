"""The example run the README shows (docs/example/paper/) is what the code computes today.

Regenerate it with ``BLFRUN_NO_PLUGINS=1 blfrun simulate scenarios/paper.toml --out docs/example/paper --force``
(without the checks of installed plugins).
"""

from __future__ import annotations

import json
import re

from helpers import ROOT

import blfrun
from blfrun.analysis.checks import CHECK_NAMES, check_run

EXAMPLE = ROOT / "docs" / "example" / "paper"
REGENERATE = "blfrun simulate scenarios/paper.toml --out docs/example/paper --force"


def test_committed_example_checks_equal_a_fresh_run():
    committed = json.loads((EXAMPLE / "summary.json").read_text())
    run = blfrun.simulate(blfrun.load_scenario(ROOT / "scenarios" / "paper.toml"))
    judgement = check_run(run)
    fresh = {c.name: str(c.status) for c in judgement.checks if c.name in CHECK_NAMES}  # builtin: no plugin's
    stale = {c["name"]: c["status"] for c in committed["checks"]}
    assert stale == fresh, f"docs/example/paper is stale: regenerate it with `{REGENERATE}`"
    assert committed["status"] == run.status and committed["verdict"]["as_expected"]


def test_readme_shows_the_committed_example():
    readme = (ROOT / "README.md").read_text()
    images = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", readme)
    assert images and all(p.startswith("docs/example/paper/figures/") for p in images)
    assert all((ROOT / p).is_file() for p in images)
    assert REGENERATE in readme
