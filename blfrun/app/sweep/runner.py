"""``run_sweep``: a sweep file → validated runs → executor → results store → results table → sweep report.

Data safety (docs/sweeps.md, "Faults and concurrency"): every run is validated before anything is written
into the sweep folder; the folder is used only when it is new, empty, or holds this sweep (same name: a
resume) — another sweep's folder only with ``force``, a run folder or a folder blfrun did not write never;
a lock beside the folder (:class:`blfrun.core.files.FolderLock`) refuses a second concurrent invocation; SIGTERM is
handled like Ctrl-C (finished runs kept, ``interrupted`` set); a report not rewritten by this invocation
(``report=False``, or interrupted) is marked stale when ``results.csv`` changed under it.
"""

from __future__ import annotations

import json
import sys
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

from blfrun.app.outputs import check_output_path
from blfrun.app.sweep.executors import (
    Executor,
    Outcome,
    Progress,
    SerialExecutor,
    Task,
    make_executor,
    map_batches,
    run_tasks,
)
from blfrun.app.sweep.result import SweepResult
from blfrun.app.sweep.spec import RunSpec, Sweep, build_errors, load_sweep
from blfrun.app.sweep.store import ResultStore, StoreWriteError, run_key
from blfrun.core.errors import BlfrunError
from blfrun.core.files import FolderLock, atomic_write_text, fault_point, resolve_link, safe_name
from blfrun.runtime import interrupts

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["run_sweep", "SweepResult", "default_sweep_dir", "plan"]

SWEEPS_DIR = Path("reports") / "sweeps"
# more runs to validate than this: on the workers. Fewer are built here (~0.45 ms a run, < 2 s), before the local pool
# forks, so that its workers inherit the loaded build code (executors.warm_up)
PARALLEL_VALIDATION = 4096


def default_sweep_dir(sweep: Sweep, root: Path = SWEEPS_DIR) -> Path:
    """``reports/sweeps/<sweep name>``."""
    return Path(root) / safe_name(sweep.name)


# what a sweep folder holds (a folder holding only these is a sweep whose first invocation stopped early)
SWEEP_ENTRIES = frozenset({"sweep.json", "validated.json", "records", "series", "results.csv", "results.parquet",
                           "report.html", "figures", "worst"})  # fmt: skip
_SWEEP_FOLDERS = ("records", "series", "figures", "worst")  # the entries of SWEEP_ENTRIES that are folders
STALE_MARK = "blfrun-stale-report"


def _inputs(sweep: Sweep) -> list[Path]:
    """The files a sweep reads: its sweep file, its base scenario file."""
    base = sweep.file.base
    return ([] if sweep.source is None else [Path(sweep.source)]) + ([sweep.base_dir / base]
                                                                   if isinstance(base, str) else [])  # fmt: skip


def _guard(out_dir: Path, sweep: Sweep, force: bool = False) -> None:
    """Refuse a sweep folder this sweep may not write into (see the module docstring)."""
    check_output_path("--out", out_dir, _inputs(sweep), owned=[out_dir])
    if not out_dir.exists():
        return
    if not out_dir.is_dir():
        raise BlfrunError(f"{out_dir} exists and is not a folder")
    if (out_dir / "summary.json").is_file():
        raise BlfrunError(f"{out_dir} holds a blfrun run, not a sweep; choose another folder with --out")
    for name in _SWEEP_FOLDERS:  # blfrun removes and rewrites what they hold: never through a link to elsewhere
        entry = out_dir / name
        if entry.is_symlink() or (entry.exists() and not entry.is_dir()):
            raise BlfrunError(f"{entry} is {'a symbolic link' if entry.is_symlink() else 'not a folder'}; blfrun "
                              "writes a sweep's folders only in the sweep folder itself: move it away")  # fmt: skip
    manifest = out_dir / "sweep.json"
    if manifest.is_file():
        try:
            name = json.loads(manifest.read_text()).get("name")
        except (OSError, ValueError, AttributeError):
            name = None
        if name != sweep.name and not force:
            raise BlfrunError(
                f"{out_dir} holds the sweep {name!r}, not {sweep.name!r}; use --force to run {sweep.name!r} "
                "into it (its records are kept, its table and report replaced), or choose another --out"
            )
        return
    foreign = [p.name for p in out_dir.iterdir() if p.name not in SWEEP_ENTRIES and not p.name.startswith(".")]
    if foreign:
        raise BlfrunError(f"{out_dir} is not empty and holds no blfrun sweep; choose another folder with --out")


class _Finished:
    """A run the store has finished, as the driver keeps it: what the table, the plan and the report need (its
    index, values, label and ``[checks]``, shared by the runs that have the same), not its scenario (~10 KB),
    which is expanded again when asked for (the report's worst runs). So a resumed sweep holds ~1 KB a run."""

    __slots__ = ("_sweep", "index", "values", "label", "checks")
    invalid = invalid_key = None

    def __init__(self, sweep: Sweep, run: RunSpec, checks: Any) -> None:
        self._sweep, self.index, self.values, self.label, self.checks = sweep, run.index, run.values, run.label, checks

    @property
    def scenario(self) -> Any:
        """The run's scenario, expanded again."""
        return self._sweep.run_spec(self.index, self.values).scenario


def _validate(
    sweep: Sweep, store: ResultStore, executor: Executor | None, stream: IO[str] | None
) -> tuple[list[RunSpec], list[str], list[str]]:
    """(runs, keys, keys newly validated): every run validated, nothing written (raises on an invalid run). The
    expansion is streamed: a run the store has finished keeps no scenario (:class:`_Finished`)."""
    from blfrun.app.sweep.store import checks_digests

    runs: list[Any] = []
    keys: list[str] = []
    todo: list[tuple[int, Any]] = []
    known = store.validated()
    shared: dict[str, Any] = {}  # [checks] sections by digest
    for r in sweep.iter_expand():
        k = run_key(r.scenario)
        keys.append(k)
        if store.finished(k, sweep.file.checks):
            runs.append(_Finished(sweep, r, shared.setdefault(checks_digests(r.scenario.checks)[1], r.scenario.checks)))
            continue
        runs.append(r)
        if k not in known:
            todo.append((r.index, r.scenario))
    if executor is None or isinstance(executor, SerialExecutor) or len(todo) <= PARALLEL_VALIDATION:
        found = build_errors(todo)
    else:
        if stream is not None:
            stream.write(f"sweep {sweep.name}: validating {len(todo)} runs on {executor.workers} worker(s)…\n")
            stream.flush()
        size = min(200, max(8, -(-len(todo) // (4 * executor.workers))))
        found = map_batches(executor, build_errors, todo, size)
    bad = {i for i, _, _ in found}
    runs = sweep.apply_build_checks(runs, {i: (k, m) for i, k, m in found})  # raises before anything is written
    return runs, keys, [keys[i] for i, _ in todo if i not in bad]


def plan(
    sweep: Sweep, store: ResultStore, executor: Executor | None = None, stream: IO[str] | None = None
) -> tuple[list[RunSpec], list[str]]:
    """The validated runs of a sweep and their store keys (the keys validated are added to ``validated.json``).

    Every run is validated by the scenario models here; the build-time checks (Assumption 1, (14), (36), the
    box survey), which cost milliseconds a run, run on the executor's workers when there are many, and are
    skipped for runs the store has finished or validated before. An invalid run raises before anything is
    written.
    """
    runs, keys, valid = _validate(sweep, store, executor, stream)
    store.mark_validated(valid)
    return runs, keys


def _mark_stale_report(out: Path) -> bool:
    """Put a banner at the top of an earlier ``report.html`` that no longer describes ``results.csv``."""
    report = out / "report.html"
    try:
        text = report.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError):
        return False
    if STALE_MARK in text:
        return True
    when = datetime.now(UTC).isoformat(timespec="seconds")
    banner = (f"<div id='{STALE_MARK}' style='background:#fde2e1;border:2px solid #b00020;padding:.6em;"
              f"margin:.5em 0'><b>Stale report.</b> results.csv was rewritten at {when} by an invocation that did "
              "not write the report (--no-report, or interrupted): the tables and figures below describe an "
              "earlier state. Run the sweep again with the report to refresh it.</div>")  # fmt: skip
    i = text.lower().find("<body")
    j = text.find(">", i) + 1 if i >= 0 else 0
    atomic_write_text(report, text[:j] + banner + text[j:])
    return True


def run_sweep(
    sweep: Sweep | str | Path,
    out_dir: str | Path | None = None,
    executor: str = "local",
    workers: int | None = None,
    address: str | None = None,
    *,
    report: bool = True,
    worst: int | None = None,
    batch_size: int | None = None,
    progress: bool = True,
    stream: IO[str] | None = None,
    runner: Any = None,
    dask_processes: bool = True,
    force: bool = False,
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
    batch_size : int, optional
        Runs per unit of work (integrated together, :func:`blfrun.app.sweep.executors.execute_batch`); default
        :func:`auto_batch_size`.
    progress : bool
        Show the progress bar on ``stream`` (default stderr).
    runner : callable, optional
        Replaces :func:`blfrun.app.sweep.executors.execute` (tests).
    dask_processes : bool
        LocalCluster workers as processes (default) or threads.
    force : bool
        Run into a folder that holds another sweep (its records are kept, its table and report replaced).

    Returns
    -------
    SweepResult

    Raises
    ------
    ScenarioError
        If the sweep file or any expanded scenario is invalid (nothing has run, nothing is written then).
    BlfrunError
        The folder may not be used (see the module docstring), another invocation is using it
        (:class:`blfrun.core.files.FolderBusy`), or the executor cannot start.
    """
    if not isinstance(sweep, Sweep):
        sweep = load_sweep(sweep)
    given = Path(out_dir) if out_dir is not None else default_sweep_dir(sweep)
    check_output_path("--out", given, _inputs(sweep), owned=[given])  # (named as given: a link loop too)
    out = resolve_link(given)
    _guard(out, sweep, force)
    ex = make_executor(executor, workers, address, dask_processes)  # fails early on a missing Dask, bad workers
    store = ResultStore(out)
    with interrupts.handling(), ex:
        runs, keys, valid = _validate(sweep, store, ex, (stream or sys.stderr) if progress else None)
        out.parent.mkdir(parents=True, exist_ok=True)
        with FolderLock(out, "used by a sweep"):
            _guard(out, sweep, force)  # again under the lock: nobody changed it meanwhile
            result = _execute(sweep, store, ex, runs, keys, valid, batch_size, runner, progress, stream)
            if interrupts.pending() is not None:  # swallowed where no loop turned (a resumed sweep's validation)
                result.outcome.interrupted = True
            if result.outcome.stopped is not None:
                _stopped(result)
            if report and not result.outcome.interrupted:
                from blfrun.app.sweep.report import write_report

                t_report = time.perf_counter()
                try:
                    fault_point("sweep.report")
                    result.report = write_report(result, sweep.file.worst if worst is None else worst, ex)
                except KeyboardInterrupt:  # the figures may be half rewritten: the old report is stale now
                    result.outcome.interrupted = result.table_changed = True
                    result.report = None
                result.report_time_s = time.perf_counter() - t_report
            if result.report is None and result.table_changed:
                result.stale_report = _mark_stale_report(out)
    return result


MAX_BATCH = 16  # runs per unit of work: enough to share the batch call, few enough to keep progress and Ctrl-C prompt


def auto_batch_size(tasks: int, workers: int) -> int:
    """Runs per unit of work: ``tasks / (4 workers)`` (every worker gets several units), within [1, 16]."""
    return max(1, min(MAX_BATCH, -(-tasks // (4 * max(1, workers)))))


def _execute(
    sweep: Sweep, store: ResultStore, ex: Executor, runs: list[RunSpec], keys: list[str], valid: list[str],
    batch_size: int | None, runner: Any, progress: bool, stream: IO[str] | None,
) -> SweepResult:  # fmt: skip
    """Run what the store has not finished, then write the results table — on every way out: the end, Ctrl-C or
    SIGTERM (at any point, the table's own writing included), a lost executor, a store that cannot write."""
    outcome, done = Outcome(), set()
    try:
        fault_point("sweep.locked")
        store.mark_validated(valid)
        store.write_manifest(sweep, runs, keys)
        todo: dict[str, Task] = {}
        for r, k in zip(runs, keys, strict=True):
            if r.invalid is not None or k in todo or k in done:
                continue
            if store.finished(k, sweep.file.checks):
                done.add(k)
            else:
                todo[k] = Task(k, r.scenario, sweep.file.series == "compact", sweep.file.checks)
        bar = Progress(len(todo) + len(done), f"sweep {sweep.name}", len(done), stream, enabled=progress)
        size = auto_batch_size(len(todo), ex.workers) if batch_size is None else batch_size
        outcome = run_tasks(list(todo.values()), ex, store.save, bar, size, runner, save_batch=store.save_batch)
    except KeyboardInterrupt:
        outcome.interrupted = True
    except StoreWriteError as e:  # validated.json or sweep.json
        outcome.stopped = str(e)
    table, changed, error = _write_table(store, sweep, runs, keys, outcome)
    if error is not None and outcome.stopped is None:
        outcome.stopped = error
    return SweepResult(sweep, store.root, table, outcome, runs, keys, len(done), table_changed=changed,
                       table_error=error)  # fmt: skip


def _write_table(
    store: ResultStore, sweep: Sweep, runs: list[RunSpec], keys: list[str], outcome: Outcome
) -> tuple[pd.DataFrame, bool, str | None]:
    """(table, whether ``results.csv`` changed, why it could not be written): the table of the runs with a
    record. Ctrl-C and SIGTERM are deferred while it is written (atomically, so an interrupt or a crash leaves
    the previous table or the new one, never none or half of one) and acted on once it is
    (``outcome.interrupted``)."""
    import pandas as pd

    path = store.root / "results.csv"
    table, changed, error = pd.DataFrame(), False, None
    try:
        with interrupts.deferred():
            try:
                before = path.read_bytes()
            except OSError:
                before = None
            try:
                fault_point("sweep.table")
                table = store.write_tables(sweep, runs, keys)
                changed = path.read_bytes() != before
            except StoreWriteError as e:
                error, changed = str(e), True  # results.parquet is gone, results.csv may not describe the store
    except KeyboardInterrupt:  # received while the table was written: it is written
        outcome.interrupted = True
    return table, changed, error


def _stopped(result: SweepResult) -> None:
    """Stop the command with one line (exit 2): why the sweep could not go on, what is kept, how to go on.

    Raises
    ------
    BlfrunError
        Always.
    """
    if result.table_changed and result.report is None:
        _mark_stale_report(result.out_dir)
    if result.table_error is None:
        kept = f"the {len(result.table)} finished runs are kept, their rows in {result.out_dir / 'results.csv'}"
    elif result.table_error != result.outcome.stopped:
        kept = f"the finished runs' records are kept, but not their table ({result.table_error})"
    else:
        kept = "the finished runs' records are kept"
    raise BlfrunError(f"sweep {result.sweep.name} stopped: {result.outcome.stopped}; {kept}; run the same command "
                      "again to resume")  # fmt: skip
