"""Short runs shared by the checks, report and CLI tests (importable as ``run_helpers``)."""

from __future__ import annotations

import copy
import functools
import json
from pathlib import Path

from helpers import make_scenario

import blfrun
from blfrun.checks import check_run
from blfrun.run import Run, write_run


@functools.lru_cache(maxsize=16)
def _cached(key: str) -> Run:
    sections = json.loads(key)
    run = blfrun.simulate(make_scenario(**sections))
    check_run(run)
    return run


def short_run(duration: float = 2.0, **sections) -> Run:
    """A checked run of the paper's scenario with some sections replaced and a short horizon (cached; a copy)."""
    sim = {**sections.pop("simulation", {}), "duration": duration}
    run = _cached(json.dumps({**sections, "simulation": sim}, sort_keys=True))
    out = copy.copy(run)
    out.data, out.steps = run.data.copy(), run.steps.copy()
    out.theory, out.checks, out.verdict = (copy.deepcopy(x) for x in (run.theory, run.checks, run.verdict))
    return out


def run_folder(tmp: Path, run: Run, name: str = "run") -> Path:
    """Write a run (with its checks) into ``tmp/name`` and return the folder."""
    return write_run(run, Path(tmp) / name)


def edit_series(folder: Path, stem: str, edit) -> None:
    """Edit a saved run's ``stem`` CSV with ``edit(df)`` and record the edited file in ``summary.json`` as blfrun
    would have written it: a folder that *holds* a different run (not a tampered one, which readers refuse)."""
    import json

    import pandas as pd

    from blfrun.integrity import FILES_KEY, file_record, seal

    path = Path(folder) / f"{stem}.csv"
    df = pd.read_csv(path)
    edit(df)
    df.to_csv(path, index=False, float_format="%.17g")
    raw = path.read_bytes()
    summary = json.loads((Path(folder) / "summary.json").read_text())
    summary[FILES_KEY][path.name] = file_record(raw, list(df.columns), len(df))
    (Path(folder) / "summary.json").write_text(json.dumps(seal(summary), indent=2))
