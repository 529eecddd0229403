"""Helpers shared by the tests (importable as ``helpers``: tests/ is on pytest's pythonpath)."""

from __future__ import annotations

from pathlib import Path

from blfrun.scenario import Scenario, scenario_from_dict

ROOT = Path(__file__).resolve().parents[1]


def make_scenario(**sections) -> Scenario:
    """A scenario from the paper's defaults with whole sections (or top-level keys) replaced."""
    data: dict = {"name": "test", **sections}
    return scenario_from_dict(data, base_dir=ROOT / "scenarios")
