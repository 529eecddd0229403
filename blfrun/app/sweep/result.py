"""What :func:`blfrun.app.sweep.runner.run_sweep` hands on: the sweep, its runs, the table and how it went — the one
hand-off between running a sweep and reporting it (:mod:`blfrun.app.sweep.report` reads it)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from blfrun.app.sweep.executors import Outcome
from blfrun.app.sweep.spec import RunSpec, Sweep

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["SweepResult"]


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
    table_changed: bool = True  # results.csv differs from what was there before this invocation
    stale_report: bool = False  # an earlier report.html was kept and marked stale
    table_error: str | None = None  # why results.csv could not be written (a full disk)
    report_time_s: float = 0.0  # writing the report, its worst runs re-simulated included

    def summary(self) -> str:
        """The one-line account: ``name: 12 runs (4 executed, 8 resumed), runs took 3.1 s — 10 ok, 2 barrier-crossed``
        (the runs' time: the report's is :attr:`report_time_s`)."""
        n = len(self.runs)
        left = n - len(self.table)
        stopped = f", {left} not run yet" if left and (self.outcome.interrupted or self.outcome.stopped) else ""
        rejudged = int((self.table["checks_rejudged"] == True).sum()) if "checks_rejudged" in self.table else 0  # noqa: E712
        again = f", {rejudged} re-judged under the current [checks]" if rejudged else ""
        line = (f"{self.sweep.name}: {n} run{'s' if n != 1 else ''} ({self.outcome.executed} executed, "
                f"{self.skipped} resumed{again}{stopped}), runs took {self.outcome.wall_time_s:.1f} s")  # fmt: skip
        if not self.table.empty and "status" in self.table.columns:
            counts = self.table["status"].value_counts()
            line += " — " + ", ".join(f"{c} {s}" for s, c in counts.items())
        return line

    def _repr_html_(self) -> str:
        from blfrun.output.notebook import sweep_html

        return sweep_html(self)
