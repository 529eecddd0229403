"""blfrun: adaptive admittance control under task-space constraints, after Tee, Yan & Li (ICRA 2010).

The library API mirrors the command line::

    import blfrun
    scenario = blfrun.load_scenario("scenarios/paper.toml")
    run = blfrun.simulate(scenario)
    theory, checks = blfrun.check(run)       # Theorem 1, check by check
    blfrun.write_run(run, "reports/paper")

Heavy modules are imported on first use so that ``blfrun --help`` stays fast.
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

__version__ = "0.1.0"

_API = {
    "load_scenario": "blfrun.scenario",
    "scenario_from_dict": "blfrun.scenario",
    "scenario_hash": "blfrun.scenario",
    "Scenario": "blfrun.scenario",
    "simulate": "blfrun.simulation",
    "simulate_setup": "blfrun.simulation",
    "Run": "blfrun.run",
    "write_run": "blfrun.run",
    "read_run": "blfrun.run",
    "ScenarioError": "blfrun.errors",
    "check_run": "blfrun.checks",
    "check_folder": "blfrun.checks",
    "compute_theory": "blfrun.theory",
    "render_report": "blfrun.report",
    "BlfrunError": "blfrun.errors",
}

__all__ = ["__version__", *_API]


_ALIASES = {"check": ("blfrun.checks", "check_run")}

__all__ += list(_ALIASES)


def __getattr__(name: str) -> Any:
    if name in _API:
        return getattr(import_module(_API[name]), name)
    if name in _ALIASES:
        module, attr = _ALIASES[name]
        return getattr(import_module(module), attr)
    raise AttributeError(f"module 'blfrun' has no attribute {name!r}")
