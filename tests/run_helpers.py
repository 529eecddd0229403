"""Short runs shared by the checks, report and CLI tests (importable as ``run_helpers``)."""

from __future__ import annotations

import copy
import dataclasses
import functools
import json
from pathlib import Path

from helpers import make_scenario

import blfrun
from blfrun.analysis.checks import Judgement, check_run
from blfrun.results.run import Run, write_run


@functools.lru_cache(maxsize=16)
def _cached(key: str) -> tuple[Run, Judgement]:
    sections = json.loads(key)
    run = blfrun.simulate(make_scenario(**sections))
    return run, check_run(run)


def _key(duration: float, sections: dict) -> str:
    sim = {**sections.pop("simulation", {}), "duration": duration}
    return json.dumps({**sections, "simulation": sim}, sort_keys=True)


def short_run(duration: float = 2.0, **sections) -> Run:
    """A run of the paper's scenario with some sections replaced and a short horizon (cached; a copy)."""
    run, _ = _cached(_key(duration, sections))
    return dataclasses.replace(run, data=run.data.copy(), steps=run.steps.copy())


def short_judgement(duration: float = 2.0, **sections) -> Judgement:
    """The judgement of :func:`short_run` with the same arguments (cached; a copy)."""
    return copy.deepcopy(_cached(_key(duration, sections))[1])


def run_folder(tmp: Path, run: Run, name: str = "run", judgement: Judgement | None = None) -> Path:
    """Write a run (with its checks: ``judgement``, else judged by write_run) into ``tmp/name``; the folder."""
    return write_run(run, Path(tmp) / name, judgement=judgement)


def edit_series(folder: Path, stem: str, edit) -> None:
    """Edit a saved run's ``stem`` CSV with ``edit(df)`` and record the edited file in ``summary.json`` as blfrun
    would have written it: a folder that *holds* a different run (not a tampered one, which readers refuse)."""
    import json

    import pandas as pd

    from blfrun.results.integrity import FILES_KEY, file_record, seal

    path = Path(folder) / f"{stem}.csv"
    df = pd.read_csv(path)
    edit(df)
    df.to_csv(path, index=False, float_format="%.17g")
    raw = path.read_bytes()
    summary = json.loads((Path(folder) / "summary.json").read_text())
    summary[FILES_KEY][path.name] = file_record(raw, list(df.columns), len(df))
    (Path(folder) / "summary.json").write_text(json.dumps(seal(summary), indent=2))
