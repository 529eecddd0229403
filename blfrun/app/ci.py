"""The targets of ``blfrun check``: scenario files (built, then simulated) or run folders (read), each checked
into a :class:`blfrun.output.junit.SuiteResult` for the terminal and JUnit XML."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from blfrun.analysis.checks import check_folder, check_run, validate_check_names
from blfrun.core.errors import BlfrunError
from blfrun.output.junit import SuiteResult

if TYPE_CHECKING:
    from blfrun.model.build import Setup
    from blfrun.scenario.schema import Scenario

__all__ = ["Target", "load_target", "run_target"]


@dataclass(frozen=True)
class Target:
    """A validated input of ``blfrun check``: a scenario (with its model, built) or a run folder (read)."""

    path: Path
    kind: Literal["scenario", "run"]
    name: str
    setup: Setup | None = None
    prepared_s: float = 0.0  # reading, validating and building it (part of the time its line reports)
    scenario: Scenario | None = None  # beside the model: the run records it, its run folder is named after it


def load_target(path: Path, overrides: dict[str, Any] | None = None) -> Target:
    """Validate one input of ``blfrun check`` (a scenario with its ``--set`` overrides) without simulating.

    Raises
    ------
    BlfrunError
        If the file is not a valid scenario (its hypotheses fail up front, or ``[checks]`` names an unknown
        check), or the folder holds no run.
    """
    path = Path(path)
    t0 = time.perf_counter()
    if path.is_dir():
        summary = path / "summary.json"
        if not summary.is_file():
            raise BlfrunError(f"{path}: not a run folder (no summary.json)")
        try:
            name = json.loads(summary.read_text()).get("name", path.name)
        except (OSError, ValueError, AttributeError) as e:
            raise BlfrunError(f"{summary}: cannot read: {e}") from None
        return Target(path, "run", str(name), prepared_s=time.perf_counter() - t0)
    from blfrun.model.build import build
    from blfrun.scenario.schema import load_scenario

    s = load_scenario(path, overrides or None)
    validate_check_names(s)
    setup = build(s)
    return Target(path, "scenario", s.name, setup, time.perf_counter() - t0, s)


def run_target(target: Target, engine: str | None = None, out_root: Path | None = None) -> SuiteResult:
    """Simulate a scenario (or read a run folder) and evaluate its checks.

    Parameters
    ----------
    target : Target
    engine : str, optional
        Engine override for scenarios.
    out_root : Path, optional
        Also publish each simulated run (with its report) to ``out_root/<name>``.

    Returns
    -------
    blfrun.output.junit.SuiteResult
    """
    t0 = time.perf_counter()
    if target.kind == "run":
        summary, _, checks = check_folder(target.path)
        status = summary["status"]
    else:
        from blfrun.results.simulate import simulate_setup

        assert target.setup is not None and target.scenario is not None
        run = simulate_setup(target.setup, engine, scenario=target.scenario)
        judgement = check_run(run)
        checks, status = judgement.checks, run.status
        if out_root is not None:
            from blfrun.output.publish import default_run_dir, publish_run

            publish_run(run, default_run_dir(run.scenario, Path(out_root)), judgement=judgement)
    return SuiteResult(target.name, str(target.path), [c.to_dict() for c in checks], str(status),
                       target.prepared_s + time.perf_counter() - t0)  # fmt: skip
