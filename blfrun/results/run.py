"""A finished run: its time series, status, metrics and provenance; writing and reading run folders.

A :class:`Run` is frozen. What the checks say of it (Theorem 1's constants, the checks, the verdict: a
:class:`blfrun.analysis.checks.Judgement`) is a value of its own, handed beside the run to :meth:`Run.summary` and
:func:`write_run`, which put it into summary.json.

The time series are read as arrays through :meth:`Run.signal` (:class:`TimeSeries`: ``run.signal("z")`` is the
(N, n) array of z at the output samples, ``run.signal("z", steps=True)`` the samples and the accepted integration
steps merged in time order, computed once); the DataFrames ``run.data`` / ``run.steps`` are the export format
(timeseries.csv, steps.csv, :meth:`Run.to_pandas`). A run just simulated holds its series as one matrix and makes
the DataFrames only when they are read; its CSVs are written from the arrays (so ``blfrun simulate`` never
imports pandas, ~0.3 s).

A run folder holds its two series as CSV (the default: readable anywhere) or as parquet (``series_format =
"parquet"``, with pyarrow installed: smaller and faster to read, bit-exact floats like the CSV). The name says
the format; :func:`series_file` finds whichever a folder holds, and :func:`read_run` reads either.
"""

from __future__ import annotations

import json
import os
import platform
from dataclasses import dataclass, field
from datetime import UTC, datetime
from importlib import import_module
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from blfrun.core.errors import BlfrunError
from blfrun.core.files import atomic_write_bytes, atomic_write_json, atomic_write_text, json_text
from blfrun.core.statuses import RunStatus
from blfrun.model.layout import OPTIONAL_SERIES, SERIES, series_columns
from blfrun.results.integrity import (
    FILES_KEY,
    MAX_SERIES_BYTES,
    SERIES_FORMATS,
    SERIES_STEMS,
    check_series_file,
    file_record,
    read_verified,
    seal,
    series_file,
)
from blfrun.runtime import memo
from blfrun.scenario.frame import FRAME_KEY

if TYPE_CHECKING:
    import pandas as pd

    from blfrun.model.build import Setup
    from blfrun.scenario.schema import Scenario

__all__ = ["Run", "TimeSeries", "time_order", "signals_frame", "write_run", "read_run", "SERIES", "STATUSES",
           "provenance", "SERIES_FORMATS", "SERIES_STEMS", "signals_matrix", "matrix_frame", "check_series_format",
           "series_file", "read_series", "read_summary", "series_frames", "run_integrity", "validate_run_folder",
           "MAX_SERIES_BYTES"]  # fmt: skip

_FIGURES, _NOTEBOOK = "blfrun.output.figures", "blfrun.output.notebook"  # see Run.plot
_CHECKS = "blfrun.analysis.checks"  # see write_run

STATUSES: tuple[str, ...] = tuple(RunStatus)  # kept for callers that list the statuses


def time_order(t_samples: np.ndarray, t_steps: np.ndarray) -> np.ndarray:
    """The permutation that merges a run's output samples and its accepted integration steps in time order.

    The one definition of "samples and steps in time order": row ``r`` of the merged series is row ``order[r]`` of
    the samples followed by the steps. Stable, so at equal times the samples come first (an early stop's last
    sample and the step that reached it), each block in its own order.

    Parameters
    ----------
    t_samples, t_steps : numpy.ndarray
        The times of the samples and of the steps, (N,) and (N_steps,).

    Returns
    -------
    numpy.ndarray
        (N + N_steps,) indices into the samples then the steps.
    """
    return np.argsort(np.concatenate([t_samples, t_steps]), kind="stable")


class TimeSeries:
    """A run's time series as arrays, at the output samples and at the accepted integration steps.

    In the spirit of python-control's ``TimeResponseData``: :meth:`signal` returns a signal by name as an array,
    per-axis signals (columns ``stem_1 … stem_n``) as (N, n), scalar ones (``t``, ``V_2``, ``dV_2``) as (N,).
    ``steps=True`` merges the samples and the steps in time order (samples first at equal times), so extrema
    lasting microseconds between samples are seen. Every array is computed once and cached; treat the frames as
    read-only.
    """

    def __init__(self, data: pd.DataFrame, steps: pd.DataFrame, unordered: np.ndarray | None = None,
                 order: np.ndarray | None = None) -> None:  # fmt: skip
        """``unordered`` and ``order``, when the caller has them (a run just simulated): the samples then the steps,
        every column (the matrix the two frames are blocks of), and the permutation :attr:`order` that puts its
        rows in time order."""
        self._frames: list[pd.DataFrame | None] = [data, steps]
        self._setup(list(data.columns), data.to_numpy(float), unordered, order)

    @classmethod
    def of_matrix(cls, unordered: np.ndarray, m: int, columns: tuple[str, ...], order: np.ndarray) -> TimeSeries:
        """The series of a run just simulated: ``unordered`` holds the ``m`` samples then the steps (every column
        of ``columns``), ``order`` puts its rows in time order. The frames :attr:`data` and :attr:`steps` are
        made when first read (blocks of the matrix, not copies), so a command that only writes and checks a run
        never imports pandas."""
        self = cls.__new__(cls)
        self._frames = [None, None]
        self._setup(list(columns), unordered[:m], unordered, order)
        self._steps = unordered[m:]
        return self

    @classmethod
    def of_blocks(cls, samples: np.ndarray, steps: np.ndarray, columns: tuple[str, ...] | list[str]) -> TimeSeries:
        """The series of two arrays, the samples (N, C) and the steps (N_steps, C), under ``columns``: no pandas (the
        figure workers' form of a run, and a sweep's compact float32 series, :func:`blfrun.app.sweep.store.compact`).
        The frames are made when first read."""
        self = cls.__new__(cls)
        self._frames = [None, None]
        self._setup(list(columns), samples, None, None)
        self._steps = steps
        return self

    def __getstate__(self) -> dict[str, Any]:
        """Pickled as its two arrays (the figure workers unpickle it without importing pandas)."""
        samples, steps = self.blocks()
        return {"columns": self.columns, "samples": samples, "steps": steps}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self._frames = [None, None]
        self._setup(list(state["columns"]), state["samples"], None, None)
        self._steps = state["steps"]

    def _setup(self, columns: list[str], samples: np.ndarray, unordered: np.ndarray | None,
               order: np.ndarray | None) -> None:  # fmt: skip
        self.columns: list[str] = columns
        self._index = {c: j for j, c in enumerate(self.columns)}
        stems: dict[str, list[tuple[int, int]]] = {}  # stem → its columns stem_1 … stem_n, in axis order
        for c, j in self._index.items():
            stem, _, axis = c.rpartition("_")
            if stem and axis.isdigit():
                stems.setdefault(stem, []).append((int(axis), j))
        self._stems = {k: [j for _, j in sorted(v)] for k, v in stems.items()}
        self._samples = samples
        self._merged: np.ndarray | None = None
        self._unordered: np.ndarray | None = unordered
        self._rank: np.ndarray | None = None
        self._steps: np.ndarray | None = None
        self._order: np.ndarray | None = order
        self._cache: dict[tuple[str, bool], np.ndarray] = {}

    @property
    def data(self) -> pd.DataFrame:
        """The output samples as a DataFrame (the export format)."""
        if self._frames[0] is None:
            self._frames[0] = matrix_frame(self._samples, tuple(self.columns))
        return self._frames[0]

    @property
    def steps(self) -> pd.DataFrame:
        """The accepted integration steps as a DataFrame."""
        if self._frames[1] is None:
            self._frames[1] = matrix_frame(self._step_array(), tuple(self.columns))
        return self._frames[1]

    @property
    def n_samples(self) -> int:
        """Number of output samples (rows of :attr:`data`)."""
        return len(self._samples)

    def blocks(self) -> tuple[np.ndarray, np.ndarray]:
        """The samples and the steps as arrays, (N, C) and (N_steps, C), columns as :attr:`columns`."""
        return self._samples, self._step_array()

    def _columns(self, name: str) -> list[int]:
        if name in self._index:
            return [self._index[name]]
        if name not in self._stems:
            raise KeyError(f"no signal {name!r} in this run (columns: {', '.join(self.columns)})")
        return self._stems[name]

    @property
    def order(self) -> np.ndarray:
        """Indices that put the concatenated samples and steps in time order (stable: samples first at ties)."""
        if self._order is None:
            t = self._index["t"]
            self._order = time_order(self._samples[:, t], self._step_array()[:, t])
        return self._order

    def _step_array(self) -> np.ndarray:
        """The steps' columns (in :attr:`columns` order) as one array, (N_steps, C)."""
        if self._steps is None:
            if not len(self.steps):
                self._steps = np.zeros((0, len(self.columns)))
            elif list(self.steps.columns) == self.columns:
                self._steps = self.steps.to_numpy(float)
            else:
                self._steps = self.steps[self.columns].to_numpy(float)
        return self._steps

    def unordered(self) -> np.ndarray:
        """Every column over the samples and steps, (N, C), for what does not depend on the time order: row r is
        row ``rank()[r]`` of :meth:`matrix` (the samples then the steps, which a run just simulated has at hand;
        else :meth:`matrix` itself)."""
        return self._unordered if self._unordered is not None else self.matrix()

    def rank(self) -> np.ndarray:
        """For each row of :meth:`unordered`, its row in the time-ordered :meth:`matrix`."""
        if self._rank is None:
            if self._unordered is None:
                self._rank = np.arange(len(self.matrix()))
            else:
                self._rank = np.empty_like(self.order)
                self._rank[self.order] = np.arange(len(self.order))
        return self._rank

    def matrix(self) -> np.ndarray:
        """Every column (in :attr:`columns` order) over the samples and steps in time order, (N, C)."""
        if self._merged is None:
            if self._unordered is not None:  # column-major like the matrix (the readers take columns)
                self._merged = self._unordered.T.take(self.order, axis=1).T
            else:
                self._merged = np.concatenate([self._samples, self._step_array()])[self.order]
        return self._merged

    def signal(self, name: str, steps: bool = False) -> np.ndarray:
        """The signal ``name`` at the samples, or (``steps=True``) at the samples and steps in time order."""
        key = (name, steps)
        if key not in self._cache:
            cols = self._columns(name)
            if not steps:
                a = self._samples[:, cols]
            elif self._merged is not None:
                a = self._merged[:, cols]
            elif self._unordered is not None:  # only these columns merged (the checks read a few of the ~60),
                # gathered along the rows of the transpose: a column-major matrix's columns are contiguous there
                # (7x faster than indexing the rows of the (N, k) copy)
                a = self._unordered.T[cols].take(self.order, axis=1).T
            else:
                a = np.concatenate([self._samples[:, cols], self._step_array()[:, cols]])[self.order]
            self._cache[key] = a[:, 0] if self.columns[cols[0]] == name else a
        return self._cache[key]

    def is_step(self) -> np.ndarray:
        """For each row of the merged series: True at an integration step, False at an output sample."""
        return self.order >= len(self._samples)


def signals_matrix(t: np.ndarray, sig: dict[str, np.ndarray]) -> tuple[np.ndarray, tuple[str, ...]]:
    """The (N, C) matrix of :func:`blfrun.model.layout.series_columns` of evaluated signals (a dict of stem → array,
    :meth:`blfrun.model.loop.ClosedLoop.evaluate`), and its column names."""
    t = np.asarray(t, dtype=float)
    x = np.asarray(sig["x"])
    n, p = x.shape[-1], np.shape(sig["theta_hat"])[-1]
    columns = series_columns(n, p, tuple(c for c, _ in OPTIONAL_SERIES if c in sig))
    out = np.empty((len(columns), len(t))).T  # column-major: the readers take columns
    out[:, 0] = t
    c = 1
    for stem, kind in SERIES + [o for o in OPTIONAL_SERIES if o[0] in sig]:
        a = np.asarray(sig[stem], dtype=float)
        w = 1 if kind is None else a.shape[-1]
        out[:, c : c + w] = a.reshape(len(t), w)
        c += w
    return out, columns


def signals_frame(t: np.ndarray, sig: dict[str, np.ndarray]) -> pd.DataFrame:
    """A DataFrame with one row per time and the columns of :data:`SERIES` (1-based per coordinate)."""
    return matrix_frame(*signals_matrix(t, sig))


def matrix_frame(matrix: np.ndarray, columns: tuple[str, ...]) -> pd.DataFrame:
    """A DataFrame over a (N, C) matrix of :func:`blfrun.model.layout.series_columns` (one block, not copied)."""
    import pandas as pd

    return pd.DataFrame(matrix, columns=_column_index(columns), copy=False)


@memo.function("run.column_index", 16)
def _column_index(columns: tuple[str, ...]) -> pd.Index:
    """The (immutable) column index of a layout, built once: a run's two frames and a sweep's runs share it."""
    import pandas as pd

    return pd.Index(columns)


_VERSIONED = ("numpy", "scipy", "pandas", "pydantic", "numba", "pinocchio")


@memo.function("run.version_of", 16)
def _version_of(module: str) -> str | None:
    """The installed version of a module, without importing it (None if not installed; cached per process:
    reading the package metadata costs ~1.5 ms)."""
    from importlib import metadata

    for dist in {"pinocchio": ("pin", "pinocchio")}.get(module, (module,)):
        try:
            return metadata.version(dist)
        except metadata.PackageNotFoundError:
            continue
    return None


def _git_state(path: Path | None) -> dict[str, Any] | None:
    """Commit and dirty flag of the git repository holding ``path`` (None outside one; never raises)."""
    if path is None:
        return None
    state = _git_state_of(str(Path(path).resolve().parent))
    return None if state is None else dict(state)


@memo.function("run.git_state_of", 16)
def _git_state_of(folder: str) -> dict[str, Any] | None:
    """(Cached per process: a sweep's workers ask once per folder.)"""
    import subprocess

    try:
        head = subprocess.run(["git", "-C", str(folder), "rev-parse", "HEAD"], capture_output=True, text=True,
                              timeout=2, check=False)  # fmt: skip
        if head.returncode != 0:
            return None
        status = subprocess.run(["git", "-C", str(folder), "status", "--porcelain", "--untracked-files=no"],
                                capture_output=True, text=True, timeout=2, check=False)  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return None
    return {"commit": head.stdout.strip(), "dirty": bool(status.stdout.strip()) if status.returncode == 0 else None}


def provenance(scenario: Scenario) -> dict[str, Any]:
    """Versions, code fingerprint, scenario hash, overrides, command line, git state and date of a run.

    ``git`` is the commit and dirty flag (of the scenario file's folder) of the repository holding the scenario
    file, when there is one; ``command`` is ``sys.argv``; ``overrides`` the ``--set`` values applied on top of
    the file.
    """
    import sys

    from blfrun import __version__
    from blfrun.core.fingerprint import code_fingerprint
    from blfrun.scenario.schema import scenario_hash

    return {
        "blfrun_version": __version__,
        "code_fingerprint": code_fingerprint(),
        "scenario_hash": scenario_hash(scenario),
        "scenario_file": None if scenario.source is None else str(scenario.source),
        "overrides": scenario.overrides,
        "command": list(sys.argv),
        "git": _git_state(scenario.source),
        "date": datetime.now(UTC).isoformat(timespec="seconds"),
        "python": platform.python_version(),
        **{name: _version_of(name) for name in _VERSIONED},
        "machine": f"{platform.system()} {platform.machine()}",
    }


def series_frames(cls: type, series: str) -> type:
    """Make the fields ``data`` and ``steps`` of the dataclass ``cls`` the frames of its :class:`TimeSeries`
    attribute ``series``: the frame given (or assigned) when there is one, else the series' (a run just
    simulated makes its frames only when they are first read, :meth:`TimeSeries.of_matrix`). Assigning a frame
    rebuilds the series from the two frames (a frozen :class:`Run` is given them by its constructor only)."""

    def frame(i: int, name: str) -> property:
        def get(self: Any) -> pd.DataFrame:
            given = self.__dict__.get("_frames", (None, None))[i]
            ts = self.__dict__.get(series)
            return given if given is not None or ts is None else (ts.data, ts.steps)[i]

        def put(self: Any, value: pd.DataFrame | None) -> None:
            frames = list(self.__dict__.get("_frames", (None, None)))  # a new list: a copy of the object shares it
            ts = self.__dict__.get(series)
            if ts is not None and frames[1 - i] is None:
                frames[1 - i] = (ts.data, ts.steps)[1 - i]  # the other frame, before its series is replaced
            frames[i] = value
            self.__dict__["_frames"] = frames
            if series in self.__dict__:  # (not while the dataclass's __init__ sets the fields)
                both = frames[0] is not None and frames[1] is not None
                self.__dict__[series] = TimeSeries(*frames) if both else None

        return property(get, put, doc=f"The {name} as a DataFrame (the export format).")

    cls.data, cls.steps = frame(0, "output samples"), frame(1, "accepted integration steps")
    return cls


class Judged(Protocol):
    """What :meth:`Run.summary` and :func:`write_run` take as a run's judgement
    (:class:`blfrun.analysis.checks.Judgement`):
    the summary.json entries it makes. Named here so that this layer does not import the checks above it."""

    def summary_entries(self) -> dict[str, Any]:
        """``theory``, ``checks``, ``verdict``, ``checks_error`` (those it has), JSON-able."""
        ...


@dataclass(frozen=True, eq=False)
class Run:
    """Result of one simulation (frozen: :func:`dataclasses.replace` makes a changed copy).

    Its judgement is not part of it: :func:`blfrun.analysis.checks.check_run` returns it (a
    :class:`blfrun.analysis.checks.Judgement`), to be handed beside the run to :meth:`summary` and :func:`write_run`.

    Attributes
    ----------
    scenario : Scenario
    status : RunStatus
        How the run ended.
    message : str
        Human-readable explanation of the status.
    event : dict or None
        Where the run stopped early: ``time``, ``coordinate`` (1-based) and ``kind``.
    data : pandas.DataFrame
        The time series at the output samples (plus the stop time if the run ended early): the export format;
        read signals with :meth:`signal`.
    steps : pandas.DataFrame
        The same columns at every accepted integration step (closest approaches between samples).
    metrics : dict
    solver : dict
        Engine, counts of evaluations and steps, wall time.
    provenance : dict
    departures : list of dict or None
        The departures from the paper's setting and what the run showed (:func:`blfrun.model.departed.run_report`).
    setup : Setup or None
        The model it ran (:func:`blfrun.simulate` keeps it, so the checks need not build it again).
    """

    scenario: Scenario
    status: RunStatus
    message: str
    event: dict | None
    data: pd.DataFrame
    steps: pd.DataFrame
    metrics: dict
    solver: dict
    provenance: dict
    departures: list[dict] | None = None
    setup: Setup | None = field(default=None, repr=False)
    _series: TimeSeries | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        frames = self.__dict__.get("_frames", (None, None))
        if frames[0] is not None and frames[1] is not None:  # given as frames (read back, or a replaced copy)
            object.__setattr__(self, "_series", TimeSeries(*frames))

    @classmethod
    def of_series(cls, scenario: Scenario, status: RunStatus, message: str, event: dict | None, series: TimeSeries,
                  metrics: dict, solver: dict, provenance: dict, departures: list[dict] | None = None,
                  setup: Setup | None = None) -> Run:  # fmt: skip
        """A run over the series of a run just simulated (its frames are made when first read)."""
        run = cls(scenario, status, message, event, None, None, metrics, solver, provenance, departures, setup=setup)
        object.__setattr__(run, "_series", series)  # a constructor: the run is not yet handed out
        return run

    @property
    def ok(self) -> bool:
        """True when the run reached the end of its horizon."""
        return self.status == RunStatus.OK

    @property
    def series(self) -> TimeSeries:
        """The time series as arrays."""
        return self._series

    def signal(self, name: str, steps: bool = False) -> np.ndarray:
        """A signal as an array: (N, n) per axis (``"z"``, ``"tau"``), (N,) scalar (``"t"``, ``"V_2"``).

        Parameters
        ----------
        name : str
            A column stem of :data:`SERIES` (or a column name).
        steps : bool
            Also the accepted integration steps, merged with the samples in time order.
        """
        return self.series.signal(name, steps)

    def to_pandas(self, steps: bool = False) -> pd.DataFrame:
        """The time series as a DataFrame: the output samples, or samples and steps in time order (column
        ``step``: True at an integration step)."""
        if not steps:
            return self.data.copy()
        import pandas as pd

        both = pd.concat([self.data.assign(step=False), self.steps.assign(step=True)], ignore_index=True)
        return both.iloc[self.series.order].reset_index(drop=True)

    def summary(self, judgement: Judged | None = None) -> dict[str, Any]:
        """The content of ``summary.json``, with the entries of ``judgement``
        (:class:`blfrun.analysis.checks.Judgement`:
        ``theory``, ``checks``, ``verdict``, ``checks_error``) when one is given."""
        out: dict[str, Any] = {
            "name": self.scenario.name,
            "status": str(self.status),
            "message": self.message,
            "event": self.event,
            FRAME_KEY: self.scenario.task.frame().to_dict(),  # what the positions here and in the series are in
            "metrics": self.metrics,
            "solver": self.solver,
            "provenance": self.provenance,
        }
        if self.departures is not None:
            out["departures"] = self.departures
        if judgement is not None:
            out.update(judgement.summary_entries())
        out["scenario"] = self.scenario.resolved_dict()
        return out

    # Notebook conveniences. They delegate to the report layer, which sits above this one: the module is named
    # and imported at call time, as pandas' DataFrame.plot resolves its plotting backend, so that the import graph
    # stays one-way (docs/architecture.md, "The upward references").

    def plot(self, name: str | None = None, ax: Any = None, judgement: Judged | None = None) -> Any:
        """A report figure of this run as a matplotlib Figure (see :func:`blfrun.output.figures.plot`); the run is
        judged for it (Theorem 1's bounds) unless ``judgement`` is given."""
        return import_module(_FIGURES).plot(self, name, ax, judgement=judgement)

    def _repr_html_(self) -> str:
        """The run and its judgement (made for the display: :func:`blfrun.output.notebook.run_html`)."""
        return import_module(_NOTEBOOK).run_html(self)


series_frames(Run, "_series")


def check_series_format(series_format: str) -> str:
    """``series_format`` if this installation can write it.

    Raises
    ------
    ValueError
        For a format not in :data:`SERIES_FORMATS`, or parquet without pyarrow.
    """
    if series_format not in SERIES_FORMATS:
        raise ValueError(f"unknown series format {series_format!r}; formats: {', '.join(SERIES_FORMATS)}")
    if series_format == "parquet":
        from importlib.util import find_spec

        if find_spec("pyarrow") is None:
            raise ValueError("parquet needs pyarrow, which is not installed (pip install 'blfrun[parquet]')")
    return series_format


def read_series(path: Path) -> pd.DataFrame:
    """A series file as a DataFrame, by its suffix (``.parquet``, else CSV).

    Raises
    ------
    BlfrunError
        A parquet file without pyarrow installed; a file that is not a regular file (a FIFO, a device) or is
        larger than :data:`MAX_SERIES_BYTES` (1 GiB) — it is never opened then.
    OSError, ValueError
        The file cannot be read, or is not a table.
    """
    path = Path(path)
    check_series_file(path)
    return _parse_series(path, path if path.suffix != ".parquet" else None)


def _parse_series(path: Path, source: Path | bytes | None) -> pd.DataFrame:
    """The series file ``path`` as a DataFrame, parsed from ``source`` (its bytes, or a path to read)."""
    import io

    import pandas as pd

    if path.suffix == ".parquet":
        try:
            check_series_format("parquet")
        except ValueError as e:
            raise BlfrunError(f"{path}: {e}") from None
    src = io.BytesIO(source) if isinstance(source, bytes) else (source or path)
    return pd.read_parquet(src) if path.suffix == ".parquet" else pd.read_csv(src)


def _series_bytes(df: pd.DataFrame, series_format: str) -> bytes:
    if series_format == "parquet":
        import io

        buf = io.BytesIO()
        df.to_parquet(buf, index=False)  # float64 columns: bit-exact
        return buf.getvalue()
    return _csv_bytes(df)


def _csv_bytes(df: pd.DataFrame) -> bytes:
    """``df.to_csv(index=False)``, byte for byte, in half its time when every column is float64 (a run's series).

    pandas writes a float as ``repr`` does (the shortest text that reads back bit for bit), NaN as an empty
    field and ends lines with ``os.linesep``; so does this. Other frames go to pandas' writer: other dtypes, and
    headers that are not two or more distinct non-empty strings (one column writes an empty field as ``""``;
    pandas has its own rules for other labels).
    """
    import pandas as pd

    labels = list(df.columns)
    if type(df.columns) is not pd.Index or not _plain_labels(labels) or not all(dt == np.float64 for dt in df.dtypes):
        return df.to_csv(index=False).encode()
    return _matrix_csv_bytes(labels, [df[name].to_numpy() for name in df.columns], len(df))


def _plain_labels(labels: list) -> bool:
    """Two or more distinct non-empty strings: the headers :func:`_matrix_csv_bytes` writes as pandas does."""
    return (len(labels) >= 2 and len(set(labels)) == len(labels)
            and all(type(c) is str and c and "\r" not in c for c in labels))  # fmt: skip


CSV_BLOCK_ROWS = 1024  # rows turned into text at a time: a str per cell costs ~80 B, its CSV text ~20 B


def _matrix_csv_bytes(labels: list[str], columns: list[np.ndarray], rows: int) -> bytes:
    """The CSV of float64 ``columns`` under plain ``labels`` as ``DataFrame.to_csv(index=False)`` writes it.

    Made a block of rows at a time, so that the transient memory is the file's bytes plus one block's cells
    (all the cells at once cost ~12 KB a row of ~70 columns: 3 GB for 200,000 waypoints' steps).
    """
    eol = os.linesep
    out = bytearray((",".join(_csv_field(c) for c in labels) + eol).encode())
    for r0 in range(0, rows, CSV_BLOCK_ROWS):
        cols = []
        for a in columns:
            block = a[r0 : r0 + CSV_BLOCK_ROWS]
            text = list(map(float.__repr__, block.tolist()))
            nan = np.isnan(block)
            if nan.any():
                for i in np.flatnonzero(nan).tolist():
                    text[i] = ""
            cols.append(text)
        out += (eol.join(map(",".join, zip(*cols, strict=True))) + eol).encode()
    return bytes(out)


def _series_files(run: Run, series_format: str) -> list[tuple[bytes, list[str], int]]:
    """The bytes, columns and number of rows of the two series files: a just-simulated run's CSVs from its
    arrays (no frames made)."""
    ts = run.__dict__.get("_series")
    if (series_format == "csv" and ts is not None and not any(f is not None for f in ts._frames)
            and _plain_labels(ts.columns)):  # fmt: skip
        return [(_matrix_csv_bytes(ts.columns, list(block.T), len(block)), list(ts.columns), len(block))
                for block in ts.blocks()]  # fmt: skip
    return [(_series_bytes(df, series_format), [str(c) for c in df.columns], len(df)) for df in (run.data, run.steps)]


def _csv_field(text: str) -> str:
    """A header field as pandas quotes it (minimal quoting)."""
    if any(ch in text for ch in ',"\n'):
        return '"' + text.replace('"', '""') + '"'
    return text


def write_run(run: Run, out_dir: Path, series_format: str = "csv", *, judgement: Judged | None = None) -> Path:
    """Write ``timeseries.csv``, ``steps.csv``, ``scenario.json``, ``scenario.toml`` and ``summary.json``.

    ``summary.json`` holds the run's judgement (Theorem 1's constants, the checks, the verdict): ``judgement``
    when given (:func:`blfrun.analysis.checks.check_run`'s), else the run is judged here
    (:func:`blfrun.analysis.checks.judge`:
    a run whose checks cannot be evaluated is written with ``checks_error``). An empty
    :class:`~blfrun.analysis.checks.Judgement` writes none.

    ``scenario.toml`` is the resolved scenario (:func:`blfrun.scenario.schema.scenario_to_toml`): ``blfrun simulate
    <run folder>/scenario.toml`` re-runs it. Every file is written atomically; ``summary.json`` is written last,
    so a folder with a summary is complete. ``summary.json`` records under ``files`` each series file's columns,
    rows, size and sha256 (:func:`blfrun.results.integrity.file_record`, from the bytes written), which every reader
    verifies (:func:`read_run`).

    Parameters
    ----------
    run : Run
    out_dir : Path
    series_format : {"csv", "parquet"}
        The format of the two series (``timeseries.parquet`` and ``steps.parquet`` with parquet, which needs
        pyarrow); the files of the other format, if the folder held them, are removed.
    judgement : Judgement, optional
        What the checks say of the run (computed here when not given).

    Raises
    ------
    ValueError
        For an unknown format, or parquet without pyarrow (nothing is written then).
    PluginError
        A broken plugin, when the run is judged here (nothing is written then).
    """
    from blfrun.scenario.schema import scenario_to_toml

    check_series_format(series_format)
    if judgement is None:  # the checks sit above this layer: named and imported at call time (as Run.plot)
        judgement = import_module(_CHECKS).judge(run)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    files = {}
    for stem, (raw, columns, rows) in zip(SERIES_STEMS, _series_files(run, series_format), strict=True):
        atomic_write_bytes(out_dir / f"{stem}.{series_format}", raw)
        files[f"{stem}.{series_format}"] = file_record(raw, columns, rows)
        for other in SERIES_FORMATS:  # a stale series of the other format would be read instead
            if other != series_format:
                (out_dir / f"{stem}.{other}").unlink(missing_ok=True)
    atomic_write_json(out_dir / "scenario.json", run.scenario.resolved_dict())
    atomic_write_text(out_dir / "scenario.toml", scenario_to_toml(run.scenario, out_dir))
    summary = run.summary(judgement)
    scenario = summary.pop("scenario")  # the files before the scenario, which stays last
    written = json.loads(json_text({**summary, FILES_KEY: files, "scenario": scenario}))  # as a reader will see it
    atomic_write_json(out_dir / "summary.json", seal(written))
    return out_dir


def read_summary(run_dir: Path) -> dict:
    """The content of a run folder's ``summary.json``.

    Raises
    ------
    FileNotFoundError
        If the folder holds no complete run.
    """
    summary_path = Path(run_dir) / "summary.json"
    if not summary_path.is_file():
        raise FileNotFoundError(f"{run_dir} holds no summary.json (not a run folder, or an unfinished run)")
    return json.loads(summary_path.read_text())


def read_run(run_dir: Path) -> tuple[dict, pd.DataFrame, pd.DataFrame]:
    """Read a run folder: (summary, time series, steps), the series as CSV or parquet.

    Each series file is read once and verified against what summary.json records of it before it is parsed
    (:func:`blfrun.results.integrity.read_verified`): every reader of a run folder comes through here. The
    positions are in the task frame (an older folder's asymmetric box, centred then, is moved on reading). A folder
    written before the records is read after the checks its summary allows (:func:`run_integrity` says so).

    Raises
    ------
    FileNotFoundError
        If the folder holds no complete run.
    BlfrunError
        A series file missing, truncated, extended or modified after the run was written (the message names
        the file and what differs); parquet series without pyarrow installed.
    """
    run_dir = Path(run_dir)
    summary = read_summary(run_dir)
    files = read_verified(run_dir, summary).files
    data, steps = (_legacy_frame(summary, _parse_series(*files[stem])) for stem in SERIES_STEMS)
    return summary, data, steps


def _legacy_frame(summary: dict, df: pd.DataFrame) -> pd.DataFrame:
    """A series of a folder written before summary.json stated its frame: an asymmetric box's positions were then
    about the box centre; they are read in the task frame, as every reader now expects (docs/report.md,
    "Coordinate frame"). Any other series is returned as it is."""
    from blfrun.scenario.frame import POSITION_STEMS, TaskFrame

    if FRAME_KEY in summary:
        return df
    frame = TaskFrame.of_summary(summary)
    if frame is None or frame.symmetric:
        return df
    df = df.copy()
    for stem in POSITION_STEMS:
        for i, c in enumerate(frame.centre.tolist()):
            if f"{stem}_{i + 1}" in df.columns:
                df[f"{stem}_{i + 1}"] = df[f"{stem}_{i + 1}"] + c
    return df


def run_integrity(run_dir: Path, summary: dict | None = None) -> str | None:
    """Verify a run folder's series files as :func:`read_run` does, without parsing them.

    Returns
    -------
    str or None
        None when every file is as summary.json records it; else why that could not be verified (a folder
        written before the records, whose columns and rows were checked).

    Raises
    ------
    BlfrunError
        As :func:`read_run`.
    """
    run_dir = Path(run_dir)
    return read_verified(run_dir, read_summary(run_dir) if summary is None else summary).note


def validate_run_folder(run_dir: Path) -> str | None:
    """Refuse a folder that is not an intact run (missing or tampered summary.json, series files that are not
    those summary.json records), naming the file and the key, before ``blfrun report``, ``check`` or ``compare``
    reads it.

    Parameters
    ----------
    run_dir : Path
        The run folder.

    Returns
    -------
    str or None
        None when the series are as summary.json records them; else why they could not be verified (a folder
        written before the records), for the caller to say: readable, but never silently taken for verified.

    Raises
    ------
    BlfrunError
        What is wrong, naming the file and the key (a :class:`~blfrun.core.errors.ScenarioError` for the scenario).
    """
    from blfrun.core.errors import ScenarioError
    from blfrun.core.sections import read_input_text

    run_dir = Path(run_dir)
    summary_path = run_dir / "summary.json"
    if not summary_path.is_file():
        raise BlfrunError(f"{run_dir}: not a run folder (no summary.json)")
    try:
        summary = json.loads(read_input_text(summary_path, "run summary"))
    except (OSError, ValueError) as e:
        raise BlfrunError(f"{summary_path}: cannot read: {e}") from None
    if not isinstance(summary, dict):
        raise BlfrunError(f"{summary_path}: not a run summary (a JSON object is expected)")
    if summary.get("status") not in STATUSES:
        raise BlfrunError(f"{summary_path}: status: {summary.get('status')!r} is not a run status")
    if not isinstance(summary.get("scenario"), dict):
        raise BlfrunError(f"{summary_path}: scenario: missing (the resolved scenario of the run)")
    checks = summary.get("checks", [])
    if not isinstance(checks, list):
        raise BlfrunError(f"{summary_path}: checks: a list is expected")
    for i, c in enumerate(checks):
        if not (isinstance(c, dict) and isinstance(c.get("name"), str) and isinstance(c.get("status"), str)):
            raise BlfrunError(f"{summary_path}: checks.{i}: each check needs a name and a status")
    from blfrun.scenario.schema import scenario_from_dict

    try:
        scenario_from_dict(dict(summary["scenario"]), run_dir, None)
    except ScenarioError as e:
        raise ScenarioError(summary_path, f"scenario.{e.key}" if e.key else "scenario", e.message) from None
    note = run_integrity(run_dir, summary)  # the series against what summary.json records of them
    import pandas as pd

    series = series_file(run_dir, "timeseries")
    try:
        head = read_series(series)
    except (OSError, ValueError) as e:
        raise BlfrunError(f"{series}: cannot read: {e}") from None
    bad = [c for c in head.columns if not pd.api.types.is_numeric_dtype(head[c])]
    if bad or "t" not in head.columns:
        raise BlfrunError(f"{series}: column {bad[0] if bad else 't'!r}: " + (
            "not numbers throughout" if bad else "missing"))  # fmt: skip
    t_end = (summary.get("solver") or {}).get("t_end")
    if isinstance(t_end, int | float) and not isinstance(t_end, bool):
        # the series always ends at the time reached (engines append t_last), so a shorter one was truncated
        reached = float(head["t"].max()) if len(head) else float("-inf")
        if not reached >= t_end - 1e-6 * max(1.0, abs(t_end)):
            raise BlfrunError(f"{series}: column 't': ends at {reached:g} s, before the end time {t_end:g} s that "
                              "summary.json records (solver.t_end): a truncated time series")  # fmt: skip
    return note
