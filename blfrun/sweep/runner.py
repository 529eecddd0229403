"""``run_sweep``: a sweep file → validated runs → executor → results store → results table → sweep report."""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

from blfrun.errors import BlfrunError
from blfrun.io import safe_name
from blfrun.sweep.executors import (
    Executor,
    Outcome,
    Progress,
    SerialExecutor,
    Task,
    make_executor,
    map_batches,
    run_tasks,
)
from blfrun.sweep.spec import RunSpec, Sweep, build_errors, load_sweep
from blfrun.sweep.store import ResultStore, run_key

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["run_sweep", "SweepResult", "default_sweep_dir", "plan"]

SWEEPS_DIR = Path("reports") / "sweeps"
PARALLEL_VALIDATION = 64  # more runs to validate than this: on the workers


@dataclass
class SweepResult:
    """What a sweep invocation produced."""

    sweep: Sweep
    out_dir: Path
    table: pd.DataFrame
    outcome: Outcome
    runs: list[RunSpec]
    keys: list[str]
    skipped: int  # runs found finished in the store
    report: Path | None = None

    def _repr_html_(self) -> str:
        from blfrun.report.notebook import sweep_html

        return sweep_html(self)


def default_sweep_dir(sweep: Sweep, root: Path = SWEEPS_DIR) -> Path:
    """``reports/sweeps/<sweep name>``."""
    return Path(root) / safe_name(sweep.name)


def _guard(out_dir: Path) -> None:
    if not out_dir.exists():
        return
    if not out_dir.is_dir():
        raise BlfrunError(f"{out_dir} exists and is not a folder")
    if any(out_dir.iterdir()) and not (out_dir / "sweep.json").is_file():
        raise BlfrunError(f"{out_dir} is not empty and holds no blfrun sweep; choose another folder with --out")


def plan(
    sweep: Sweep, store: ResultStore, executor: Executor | None = None, stream: IO[str] | None = None
) -> tuple[list[RunSpec], list[str]]:
    """The validated runs of a sweep and their store keys.

    Every run is validated by the scenario models here; the build-time checks (Assumption 1, (14), (36), the
    box survey), which cost milliseconds a run, run on the executor's workers when there are many, and are
    skipped for runs the store has finished or validated before.
    """
    runs = sweep.expand()
    keys = [run_key(r.scenario) for r in runs]
    known = store.validated()
    todo = [(r.index, r.scenario) for r, k in zip(runs, keys, strict=True)
            if k not in known and not store.finished(k, sweep.file.checks)]  # fmt: skip
    if executor is None or isinstance(executor, SerialExecutor) or len(todo) <= PARALLEL_VALIDATION:
        found = build_errors(todo)
    else:
        if stream is not None:
            stream.write(f"sweep {sweep.name}: validating {len(todo)} runs on {executor.workers} worker(s)…\n")
            stream.flush()
        size = min(200, max(8, -(-len(todo) // (4 * executor.workers))))
        found = map_batches(executor, build_errors, todo, size)
    bad = {i for i, _, _ in found}
    store.mark_validated(keys[i] for i, _ in todo if i not in bad)
    return sweep.apply_build_checks(runs, {i: (k, m) for i, k, m in found}), keys


def run_sweep(
    sweep: Sweep | str | Path,
    out_dir: str | Path | None = None,
    executor: str = "local",
    workers: int | None = None,
    address: str | None = None,
    *,
    report: bool = True,
    worst: int | None = None,
    batch_size: int = 1,
    progress: bool = True,
    stream: IO[str] | None = None,
    runner: Any = None,
    dask_processes: bool = True,
) -> SweepResult:
    """Run (or resume) a sweep and write its results table and report.

    Parameters
    ----------
    sweep : Sweep or path
        A loaded sweep, or a sweep TOML file.
    out_dir : path, optional
        The sweep folder (default ``reports/sweeps/<name>``).
    executor : {"local", "dask", "serial"}
    workers : int, optional
        Local worker processes, or LocalCluster workers (default: every core).
    address : str, optional
        Dask scheduler address (with ``executor="dask"``).
    report : bool
        Write ``report.html`` and its figures (and the run reports of the worst runs).
    worst : int, optional
        How many worst runs get a full run report (default: the sweep file's ``worst``).
    batch_size : int
        Runs per unit of work.
    progress : bool
        Show the progress bar on ``stream`` (default stderr).
    runner : callable, optional
        Replaces :func:`blfrun.sweep.executors.execute` (tests).
    dask_processes : bool
        LocalCluster workers as processes (default) or threads.

    Returns
    -------
    SweepResult

    Raises
    ------
    ScenarioError
        If the sweep file or any expanded scenario is invalid (nothing has run then).
    """
    if not isinstance(sweep, Sweep):
        sweep = load_sweep(sweep)
    out = Path(out_dir) if out_dir is not None else default_sweep_dir(sweep)
    _guard(out)
    ex = make_executor(executor, workers, address, dask_processes)  # fails early on a missing Dask
    store = ResultStore(out)
    with ex:
        runs, keys = plan(sweep, store, ex, (stream or sys.stderr) if progress else None)
        result = _execute(sweep, store, ex, runs, keys, batch_size, runner, progress, stream)
        if report and not result.outcome.interrupted:
            from blfrun.sweep.report import write_report

            result.report = write_report(result, sweep.file.worst if worst is None else worst, ex)
    return result


def _execute(
    sweep: Sweep, store: ResultStore, ex: Executor, runs: list[RunSpec], keys: list[str], batch_size: int,
    runner: Any, progress: bool, stream: IO[str] | None,
) -> SweepResult:  # fmt: skip
    store.write_manifest(sweep, runs, keys)
    todo: dict[str, Task] = {}
    done: set[str] = set()
    for r, k in zip(runs, keys, strict=True):
        if r.invalid is not None or k in todo or k in done:
            continue
        if store.finished(k, sweep.file.checks):
            done.add(k)
        else:
            todo[k] = Task(k, r.scenario, sweep.file.series == "compact", sweep.file.checks)
    bar = Progress(len(todo) + len(done), f"sweep {sweep.name}", len(done), stream, enabled=progress)
    outcome = run_tasks(list(todo.values()), ex, store.save, bar, batch_size, runner)
    table = store.write_tables(sweep, runs, keys)
    return SweepResult(sweep, store.root, table, outcome, runs, keys, len(done))
