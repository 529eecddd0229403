"""The targets of ``blfrun check``: scenario files (built, then simulated) or run folders (read), each checked
into a :class:`blfrun.junit.SuiteResult` for the terminal and JUnit XML."""

from __future__ import annotations

import json
import time
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Literal

from blfrun.checks import check_folder, check_run, validate_check_names
from blfrun.errors import BlfrunError, ScenarioError
from blfrun.junit import SuiteResult

if TYPE_CHECKING:
    from blfrun.build import Setup

__all__ = ["Target", "load_target", "run_target", "refuse_shared_run_dirs"]


@dataclass
class Target:
    """A validated input of ``blfrun check``: a scenario (built) or a run folder (read)."""

    path: Path
    kind: Literal["scenario", "run"]
    name: str
    setup: Setup | None = None


def load_target(path: Path) -> Target:
    """Validate one input of ``blfrun check`` without simulating.

    Raises
    ------
    BlfrunError
        If the file is not a valid scenario (its hypotheses fail up front, or ``[checks]`` names an unknown
        check), or the folder holds no run.
    """
    path = Path(path)
    if path.is_dir():
        summary = path / "summary.json"
        if not summary.is_file():
            raise BlfrunError(f"{path}: not a run folder (no summary.json)")
        try:
            name = json.loads(summary.read_text()).get("name", path.name)
        except (OSError, ValueError, AttributeError) as e:
            raise BlfrunError(f"{summary}: cannot read: {e}") from None
        return Target(path, "run", str(name))
    from blfrun.build import build
    from blfrun.scenario import load_scenario

    s = load_scenario(path)
    validate_check_names(s)
    return Target(path, "scenario", s.name, build(s))


def refuse_shared_run_dirs(targets: Iterable[Target], out_root: Path) -> None:
    """Refuse two scenario inputs that ``--out`` would publish to the same run folder (the same ``name``),
    before anything is simulated or written: the second would be refused part-way (or replace the first).

    Raises
    ------
    ScenarioError
        Naming the second file, the key ``name``, the first file and the folder.
    """
    from blfrun.publish import default_run_dir

    seen: dict[Path, Target] = {}
    for t in targets:
        if t.kind != "scenario" or t.setup is None:
            continue  # a saved run folder is read, not published
        folder = default_run_dir(t.setup.scenario, Path(out_root))
        first = seen.setdefault(folder, t)
        if first is not t:
            also = "is given twice" if first.path == t.path else f"has the name of {first.path}"
            raise ScenarioError(t.path, "name", f"{t.name!r}: this scenario {also}, so --out {out_root} would "
                                f"publish both to {folder}; give each scenario its own name (or check them "
                                "without --out)")  # fmt: skip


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
    blfrun.junit.SuiteResult
    """
    t0 = time.perf_counter()
    if target.kind == "run":
        summary, _, checks = check_folder(target.path)
        status = summary["status"]
    else:
        from blfrun.simulation import simulate_setup

        assert target.setup is not None
        run = simulate_setup(target.setup, engine)
        _, checks = check_run(run)
        status = run.status
        if out_root is not None:
            from blfrun.publish import default_run_dir, publish_run

            publish_run(run, default_run_dir(run.scenario, Path(out_root)))
    return SuiteResult(target.name, str(target.path), [c.to_dict() for c in checks], str(status),
                       time.perf_counter() - t0)  # fmt: skip
