"""Helpers shared by the tests (importable as ``helpers``: tests/ is on pytest's pythonpath)."""

from __future__ import annotations

from pathlib import Path

from blfrun.scenario.schema import Scenario, scenario_from_dict

ROOT = Path(__file__).resolve().parents[1]


def make_scenario(**sections) -> Scenario:
    """A scenario from the paper's defaults with whole sections (or top-level keys) replaced."""
    data: dict = {"name": "test", **sections}
    return scenario_from_dict(data, base_dir=ROOT / "scenarios")


def example_plugin_marker(group: str, name: str):
    """Skip a test unless the example plugin (``examples/plugin``) is installed with ``name`` in ``group``."""
    import importlib.util

    import pytest

    from blfrun.core import plugins
    missing = importlib.util.find_spec("blfrun_example_plugin") is None or not any(
        e.name == name for e in plugins.entry_points().get(group, ()))  # fmt: skip
    return pytest.mark.skipif(missing, reason=f"the example plugin (with {group} {name!r}) is not installed: "
                              "pip install -e examples/plugin")  # fmt: skip


def processes_naming(text: str, within: float = 10.0) -> list[str]:
    """The pids of the processes whose command line holds ``text`` (figure workers carry their command's), other
    than this one, after waiting up to ``within`` seconds for them to end."""
    import os
    import subprocess
    import time

    def found() -> list[str]:
        pids = subprocess.run(["pgrep", "-f", text], capture_output=True, text=True).stdout.split()
        return [p for p in pids if int(p) != os.getpid()]

    end = time.monotonic() + within
    while found() and time.monotonic() < end:
        time.sleep(0.05)
    return found()
