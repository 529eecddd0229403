"""Ablation sweeps: a sweep file's axes expanded into validated scenarios, run in parallel and resumably.

* :mod:`blfrun.app.sweep.spec` — the sweep file format and its expansion (grid, zip, random over dotted paths);
* :mod:`blfrun.app.sweep.store` — the results store keyed by content, and ``results.csv``;
* :mod:`blfrun.app.sweep.executors` — isolated runs on a local process pool or Dask, progress, Ctrl-C;
* :mod:`blfrun.app.sweep.report` — ``report.html`` with figures, the checks grid and the worst runs;
* :mod:`blfrun.app.sweep.runner` — :func:`run_sweep`, which ties them together (``blfrun sweep``).
"""

from __future__ import annotations

from blfrun.app.sweep.result import SweepResult
from blfrun.app.sweep.runner import default_sweep_dir, run_sweep
from blfrun.app.sweep.spec import Sweep, load_sweep, sweep_from_dict

__all__ = ["run_sweep", "SweepResult", "default_sweep_dir", "Sweep", "load_sweep", "sweep_from_dict"]
