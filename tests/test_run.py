"""blfrun/results/run.py: the CSV writer of a run's series writes what pandas' ``to_csv`` writes, byte for byte; a
simulated
run's series are one matrix, its DataFrames made when read."""

from __future__ import annotations

import io

import numpy as np
import pandas as pd
import pytest
from helpers import make_scenario
from run_helpers import short_run

from blfrun.results.run import _csv_bytes

TRICKY = [0.0, -0.0, 1.0, 0.1, 1e-4, 1e-5, 1.5e-5, 1e15, 1e16, 1.2345678901234567e16, 123456789012345.6, np.inf,
          -np.inf, np.nan, 5e-324, 1.7976931348623157e308, 0.3, 2 / 3, -1e-300, 100.0, 1e22, 12345678.9]  # fmt: skip


@pytest.mark.parametrize(
    "df",
    [
        pd.DataFrame({"t": TRICKY, "x_1": TRICKY[::-1]}),
        pd.DataFrame({"t": [np.nan], "x_1": [0.0]}),  # one row, a NaN first
        pd.DataFrame({"t": np.zeros(0), "x_1": np.zeros(0)}),  # no rows: the header alone
        pd.DataFrame({"a,b": [1.0], 'say "x"': [2.0]}),  # header fields pandas quotes
        pd.DataFrame({"t": [0.0, 1.0], "n": [1, 2]}),  # an integer column: pandas' writer
        # headers pandas has its own rules for (its writer): one column (an empty field is written ""),
        # an empty, NaN, non-string or multi-level label, a carriage return
        pd.DataFrame({"t": [1.0, np.nan, 2.0]}),
        pd.DataFrame({"": [1.0, 2.0], "x": [np.nan, 1.0]}),
        pd.DataFrame([[1.0, 2.0]], columns=[np.nan, "x"]),
        pd.DataFrame([[1.0, 2.0]], columns=[0, 1]),
        pd.DataFrame([[1.0, 2.0]], columns=pd.MultiIndex.from_tuples([("a", "1"), ("a", "2")])),
        pd.DataFrame({"a\rb": [1.0], "c": [2.0]}),
        pd.DataFrame(np.random.default_rng(3).standard_normal((50, 4)) * 10.0 ** np.arange(-6, 6, 3),
                     columns=["a", "b", "c", "d"]),  # fmt: skip
    ],
)
def test_csv_bytes_equal_pandas_to_csv(df):
    assert _csv_bytes(df) == df.to_csv(index=False).encode()


def test_a_run_series_reads_back_bit_for_bit():
    run = short_run()
    df = run.to_pandas()
    back = pd.read_csv(io.BytesIO(_csv_bytes(df)))
    assert _csv_bytes(df) == df.to_csv(index=False).encode()
    assert list(back.columns) == list(df.columns)
    np.testing.assert_array_equal(back.to_numpy(), df.to_numpy())


def test_a_simulated_runs_series_merge_lazily_as_a_read_runs_do():
    """A run just simulated hands TimeSeries its matrix (samples, then steps) and the order; every accessor gives
    what a TimeSeries built from the two frames alone (a run read back) gives."""
    import blfrun
    from blfrun.results.run import TimeSeries

    run = blfrun.simulate(make_scenario(simulation={"duration": 2.0}))
    fresh = run.series
    assert fresh._unordered is not None  # the matrix simulate handed over, not a rebuilt TimeSeries
    plain = TimeSeries(run.data, run.steps)
    np.testing.assert_array_equal(fresh.order, plain.order)
    np.testing.assert_array_equal(fresh.matrix(), plain.matrix())
    for name in ("x", "z", "V_2", "t"):
        np.testing.assert_array_equal(fresh.signal(name, steps=True), plain.signal(name, steps=True))
    u, rank = fresh.unordered(), fresh.rank()
    np.testing.assert_array_equal(u, np.concatenate([run.data.to_numpy(), run.steps.to_numpy()]))
    np.testing.assert_array_equal(fresh.matrix()[rank], u)  # row r of unordered is row rank[r] of matrix
    assert np.all(np.diff(fresh.signal("t", steps=True)) >= 0)


def test_a_simulated_runs_frames_are_made_when_read_and_its_files_equal_pandas_to_csv(tmp_path):
    """A run just simulated keeps its series as one matrix: the DataFrames are made on first read (blocks of the
    matrix), and write_run writes the CSVs from the arrays, the bytes pandas' to_csv writes for the frames."""
    import blfrun
    from blfrun.results.run import write_run

    run = blfrun.simulate(make_scenario(simulation={"duration": 2.0}))
    assert run.series._frames == [None, None]
    write_run(run, tmp_path)
    assert run.series._frames == [None, None]  # written from the arrays
    assert (tmp_path / "timeseries.csv").read_bytes() == run.data.to_csv(index=False).encode()
    assert (tmp_path / "steps.csv").read_bytes() == run.steps.to_csv(index=False).encode()
    assert run.data is run.data and run.data.shape == (run.series.n_samples, len(run.series.columns))
    np.testing.assert_array_equal(run.data.to_numpy(), run.series.blocks()[0])


def test_a_copy_given_a_frame_builds_its_series_from_the_frames():
    import dataclasses

    import blfrun

    run = blfrun.simulate(make_scenario(simulation={"duration": 2.0}))
    steps = run.steps
    data = run.data.copy()
    data["V_2"] = 7.0
    new = dataclasses.replace(run, data=data)
    assert new.data is data and new.steps is steps  # the other frame is kept
    assert np.all(new.signal("V_2") == 7.0)  # the series reads the new frame
    assert new.series._unordered is None
    assert not np.all(run.signal("V_2") == 7.0) and run.data is not data  # the original is left alone


def test_a_run_is_frozen_and_checking_it_does_not_change_it(tmp_path):
    """Issue 22 item 3: `Run` was mutable and `check_run` wrote theory, checks and verdict into it. A run is now
    frozen; its judgement is a value handed beside it, which write_run puts into summary.json."""
    import copy
    import dataclasses
    import json

    import blfrun
    from blfrun.analysis.checks import Judgement, check_run
    from blfrun.results.run import write_run

    run = blfrun.simulate(make_scenario(simulation={"duration": 2.0}))
    for name, value in (("status", "ok"), ("metrics", {}), ("data", run.data), ("checks", [])):
        with pytest.raises(dataclasses.FrozenInstanceError):
            setattr(run, name, value)
    before = {k: copy.deepcopy(v) for k, v in vars(run).items() if k not in ("_series", "setup", "scenario", "_frames")}
    judgement = check_run(run)
    assert isinstance(judgement, Judgement) and judgement.error is None
    after = {k: v for k, v in vars(run).items() if k not in ("_series", "setup", "scenario", "_frames")}
    assert after == before and set(vars(run)) >= set(before)  # nothing added, nothing changed
    assert not hasattr(run, "checks") and not hasattr(run, "verdict") and not hasattr(run, "theory")
    theory, checks = judgement  # the documented form of blfrun.check(run)
    assert theory is judgement.theory and checks is judgement.checks and judgement.verdict.as_expected
    with pytest.raises(dataclasses.FrozenInstanceError):
        judgement.verdict = None  # type: ignore[misc]
    keys = list(run.summary(judgement))
    assert keys[-4:] == ["theory", "checks", "verdict", "scenario"]
    assert "checks" not in run.summary() and "checks" not in run.summary(Judgement())
    given = json.loads((write_run(run, tmp_path / "given", judgement=judgement) / "summary.json").read_text())
    judged = json.loads((write_run(run, tmp_path / "judged") / "summary.json").read_text())  # judged by write_run
    unjudged = json.loads((write_run(run, tmp_path / "none", judgement=Judgement()) / "summary.json").read_text())
    assert given == judged and given["checks"] == [c.to_dict() for c in checks]
    assert not {"theory", "checks", "verdict", "checks_error"} & set(unjudged)


@pytest.mark.parametrize("report", [False, pytest.param(True, marks=pytest.mark.slow)], ids=["no-report", "report"])
def test_simulate_never_imports_pandas(tmp_path, report):
    """The command line's parent process writes and checks a run from its arrays, and its figure workers draw
    from them (pandas costs ~0.3 s to import): an import of pandas in either fails this test (the workers are
    forked from the process that refuses it, and each attempt is recorded: a worker's warm-up tolerates an
    import error)."""
    import subprocess
    import sys

    from helpers import ROOT

    code = """
import importlib.abc, sys
class NoPandas(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name == "pandas" or name.startswith("pandas."):
            with open(LOG, "a") as f:
                f.write(f"{os.getpid()} {name}\\n")
            raise ImportError("pandas imported by the command")
        return None
import os
LOG = sys.argv[3]
sys.meta_path.insert(0, NoPandas())
from blfrun.app.cli import main
sys.argv = ["blfrun", "simulate", "scenarios/paper.toml", "--out", sys.argv[1], sys.argv[2],
            "--set", "simulation.duration=3"]
main()
"""
    flag = "--report" if report else "--no-report"
    log = tmp_path / "pandas-imports.log"
    p = subprocess.run([sys.executable, "-c", code, str(tmp_path / "run"), flag, str(log)], cwd=ROOT,
                       capture_output=True, text=True, timeout=300)  # fmt: skip
    assert p.returncode == 0, p.stderr
    assert not log.exists(), log.read_text()
    assert (tmp_path / "run" / "timeseries.csv").is_file()
    assert (tmp_path / "run" / "report.html").is_file() == report
    if report:
        assert len(list((tmp_path / "run" / "figures").glob("*.png"))) == 10


def test_a_copy_of_a_run_assigned_a_frame_leaves_the_original_alone_and_a_view_shares_the_runs_series():
    import copy
    import dataclasses

    import blfrun
    from blfrun.analysis.checks import RunView

    run = blfrun.simulate(make_scenario(simulation={"duration": 2.0}))
    run = dataclasses.replace(run, data=run.data.copy())
    n_steps = len(run.steps)
    twin = dataclasses.replace(copy.copy(run), steps=run.steps.iloc[:0])
    assert len(run.steps) == n_steps and len(run.signal("t", steps=True)) == len(run.data) + n_steps
    assert len(twin.signal("t", steps=True)) == len(run.data)
    view = RunView.from_run(run)
    assert view.series is run.series and view.signal("V_2") is run.signal("V_2", steps=True)  # no copy of its own
    assert view.signal("V_2").shape == (len(run.data) + n_steps,)
    given = run.data.iloc[:5]
    assert RunView.of_frames(run.scenario, run.status, run.message, run.event, given, run.steps).data is given


def test_a_long_series_is_written_in_blocks_as_pandas_writes_it_in_bounded_memory():
    # the cells of every row at once cost ~12 KB a step row: 200,000 waypoints (a step each) took 3.1 GB
    import tracemalloc

    from blfrun.results import run as run_module
    rows = int(2.5 * getattr(run_module, "CSV_BLOCK_ROWS", 1024))  # rows over several blocks
    a = np.random.default_rng(5).standard_normal((rows, 70))
    a[::97, 3] = np.nan
    df = pd.DataFrame(a, columns=[f"c{i}" for i in range(70)])
    tracemalloc.start()
    try:
        got = _csv_bytes(df)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert got == df.to_csv(index=False).encode()
    assert peak < 3.5 * len(got), peak / len(got)  # the file's bytes twice and one block of cells (was 6.9×)


def test_a_run_folder_is_validated_beside_the_code_that_reads_it(tmp_path):
    """blfrun.results.run.validate_run_folder (what `blfrun report`, `check` and `compare` call before reading a
    folder, in
    the CLI before): an intact folder passes with no note; a summary.json with a status that is no run status, or a
    truncated series, is refused naming the file and the key."""
    import json

    from run_helpers import run_folder

    from blfrun.core.errors import BlfrunError
    from blfrun.results.run import validate_run_folder

    folder = run_folder(tmp_path, short_run(2.0))
    assert validate_run_folder(folder) is None
    with pytest.raises(BlfrunError, match="no summary.json"):
        validate_run_folder(tmp_path)
    series = folder / "timeseries.csv"
    series.write_bytes(series.read_bytes()[: len(series.read_bytes()) // 2])
    with pytest.raises(BlfrunError, match="timeseries.csv"):
        validate_run_folder(folder)
    summary = folder / "summary.json"
    summary.write_text(json.dumps({**json.loads(summary.read_text()), "status": "fine"}))
    with pytest.raises(BlfrunError, match=r"summary.json: status: 'fine' is not a run status"):
        validate_run_folder(folder)


def test_samples_and_steps_are_merged_in_time_order_once_and_every_reader_uses_that_merge(tmp_path):
    """"Samples and steps in time order" is written once (:func:`blfrun.results.run.time_order`): the order a run
    just simulated carries (simulate's) is a direct lexsort on (sample-before-step at ties, t), and so is the one
    of its frames read back; the checks' view, the figures and a sweep's compact series read that one TimeSeries.
    (Before, simulate, TimeSeries and the figures' SeriesTable/pandas sort each merged on their own, and the
    figures held a copy of their own: RunData had no ``series``.)"""
    import pickle

    from blfrun.analysis.checks import RunView
    from blfrun.app.sweep.store import series_arrays
    from blfrun.output.figures import RunData
    from blfrun.results.run import TimeSeries, read_run, time_order, write_run
    from blfrun.results.simulate import _series

    run = short_run(2.0)
    t, ts = run.data["t"].to_numpy(), run.steps["t"].to_numpy()
    assert len(ts) and np.isin(ts, t).any()  # ties between samples and steps exist: the tie rule is exercised
    both = np.concatenate([t, ts])
    lex = np.lexsort((np.arange(len(both)), both))  # by t, then samples (lower rows) first, each block in order
    assert np.array_equal(run.series.order, lex) and np.array_equal(time_order(t, ts), lex)
    merged_t = run.signal("t", steps=True)
    assert np.array_equal(merged_t, both[lex]) and np.array_equal(run.series.is_step(), lex >= len(t))
    _, read_data, read_steps = read_run(write_run(run, tmp_path / "run"))
    assert np.array_equal(TimeSeries(read_data, read_steps).order, lex)
    # one object: the checks' view and the figures read the run's own series, and the merge it made
    view, rd = RunView.from_run(run), RunData({}, run.series)
    assert view.series is run.series is rd.series
    assert np.array_equal(rd.merged["t"].to_numpy(), merged_t) and np.shares_memory(rd.merged.values,
                                                                                    run.series.matrix())
    worker = pickle.loads(pickle.dumps(rd))  # what a figure worker draws from: the same arrays, merged the same way
    assert np.array_equal(worker.merged.values, rd.merged.values, equal_nan=True)
    # the sweep's compact series is taken from the run's TimeSeries and reads back as one
    compact = series_arrays(run.series)
    assert np.array_equal(compact["x_1"], run.signal("x")[:, 0][np.linspace(0, len(t) - 1, min(len(t), 500))
                                                                  .astype(int)].astype(np.float32))
    assert _series.__globals__["time_order"] is time_order  # simulate's order is this one function
