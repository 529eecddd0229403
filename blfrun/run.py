"""A finished run: its time series, status, metrics and provenance; writing and reading run folders."""

from __future__ import annotations

import json
import platform
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from blfrun.io import atomic_write_json, atomic_write_text

if TYPE_CHECKING:
    import pandas as pd

    from blfrun.build import Setup
    from blfrun.scenario import Scenario

__all__ = ["Run", "signals_frame", "write_run", "read_run", "SERIES", "STATUSES", "provenance"]

# Time-series columns: (stem, per-axis kind) with kind "n" (task/joint axes), "p" (parameters), or None.
SERIES: list[tuple[str, str | None]] = [
    ("q", "n"), ("dq", "n"), ("x", "n"), ("dx", "n"), ("x_d", "n"), ("x_bar_r", "n"), ("x_r", "n"),
    ("dx_r", "n"), ("z", "n"), ("k_a", "n"), ("k_b", "n"), ("xi", "n"), ("alpha", "n"), ("dalpha", "n"),
    ("v", "n"), ("f_e", "n"), ("f", "n"), ("tau", "n"), ("theta_hat", "p"), ("V_1", None), ("V_2", None),
    ("dV_2", None),
]  # fmt: skip

# Columns written only when the loop provides them (runs with departures: blfrun.departures).
OPTIONAL_SERIES: list[tuple[str, str | None]] = [("f_e_true", "n"), ("tau_applied", "n"), ("dV_2_departure", None)]

STATUSES = ("ok", "barrier-crossed", "precision-lost", "non-finite", "solver-failed", "infeasible-start")


def signals_frame(t: np.ndarray, sig: dict[str, np.ndarray]) -> pd.DataFrame:
    """A DataFrame with one row per time and the columns of :data:`SERIES` (1-based per coordinate)."""
    import pandas as pd

    cols: dict[str, np.ndarray] = {"t": np.asarray(t, dtype=float)}
    for stem, kind in SERIES + [c for c in OPTIONAL_SERIES if c[0] in sig]:
        a = np.asarray(sig[stem])
        if kind is None:
            cols[stem] = a
        else:
            for i in range(a.shape[-1]):
                cols[f"{stem}_{i + 1}"] = a[..., i]
    return pd.DataFrame(cols)


def provenance(scenario: Scenario) -> dict[str, Any]:
    """Versions, scenario hash and date of a run."""
    import numpy
    import scipy

    from blfrun import __version__
    from blfrun.scenario import scenario_hash

    return {
        "blfrun_version": __version__,
        "scenario_hash": scenario_hash(scenario),
        "scenario_file": None if scenario.source is None else str(scenario.source),
        "date": datetime.now(UTC).isoformat(timespec="seconds"),
        "python": platform.python_version(),
        "numpy": numpy.__version__,
        "scipy": scipy.__version__,
        "machine": f"{platform.system()} {platform.machine()}",
    }


@dataclass
class Run:
    """Result of one simulation.

    Attributes
    ----------
    scenario : Scenario
    status : str
        One of :data:`STATUSES`.
    message : str
        Human-readable explanation of the status.
    event : dict or None
        Where the run stopped early: ``time``, ``coordinate`` (1-based) and ``kind``.
    data : pandas.DataFrame
        The time series at the output samples (plus the stop time if the run ended early).
    steps : pandas.DataFrame
        The same columns at every accepted integration step (closest approaches between samples).
    metrics : dict
    solver : dict
        Engine, counts of evaluations and steps, wall time.
    provenance : dict
    extra : dict
        Sections added by later stages (``checks``, ``theory``).
    """

    scenario: Scenario
    status: str
    message: str
    event: dict | None
    data: pd.DataFrame
    steps: pd.DataFrame
    metrics: dict
    solver: dict
    provenance: dict
    extra: dict = field(default_factory=dict)
    setup: Setup | None = field(default=None, repr=False)

    @property
    def ok(self) -> bool:
        """True when the run reached the end of its horizon."""
        return self.status == "ok"

    def summary(self) -> dict[str, Any]:
        """The content of ``summary.json``."""
        return {
            "name": self.scenario.name,
            "status": self.status,
            "message": self.message,
            "event": self.event,
            "metrics": self.metrics,
            "solver": self.solver,
            "provenance": self.provenance,
            **self.extra,
            "scenario": self.scenario.resolved_dict(),
        }

    def plot(self, name: str | None = None, ax: Any = None) -> Any:
        """A report figure of this run as a matplotlib Figure (see :func:`blfrun.report.figures.plot`)."""
        from blfrun.report.figures import plot

        return plot(self, name, ax)

    def _repr_html_(self) -> str:
        from blfrun.report.notebook import run_html

        return run_html(self)


def write_run(run: Run, out_dir: Path) -> Path:
    """Write ``timeseries.csv``, ``steps.csv``, ``scenario.toml``-equivalent JSON and ``summary.json``.

    Every file is written atomically; ``summary.json`` is written last, so a folder with a summary is
    complete.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    # pandas writes floats with repr(): the shortest text that reads back bit for bit
    atomic_write_text(out_dir / "timeseries.csv", run.data.to_csv(index=False))
    atomic_write_text(out_dir / "steps.csv", run.steps.to_csv(index=False))
    atomic_write_json(out_dir / "scenario.json", run.scenario.resolved_dict())
    atomic_write_json(out_dir / "summary.json", run.summary())
    return out_dir


def read_run(run_dir: Path) -> tuple[dict, pd.DataFrame, pd.DataFrame]:
    """Read a run folder: (summary, time series, steps).

    Raises
    ------
    FileNotFoundError
        If the folder holds no complete run.
    """
    import pandas as pd

    run_dir = Path(run_dir)
    summary_path = run_dir / "summary.json"
    if not summary_path.is_file():
        raise FileNotFoundError(f"{run_dir} holds no summary.json (not a run folder, or an unfinished run)")
    summary = json.loads(summary_path.read_text())
    data = pd.read_csv(run_dir / "timeseries.csv")
    steps_path = run_dir / "steps.csv"
    steps = pd.read_csv(steps_path) if steps_path.is_file() else data.iloc[:0]
    return summary, data, steps
