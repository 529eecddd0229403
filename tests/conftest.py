"""Shared fixtures."""

from __future__ import annotations

import pytest
from helpers import ROOT

import blfrun
from blfrun.scenario import Scenario


@pytest.fixture
def paper() -> Scenario:
    """The shipped paper scenario."""
    return blfrun.load_scenario(ROOT / "scenarios" / "paper.toml")
