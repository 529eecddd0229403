"""blfrun/run.py: the CSV writer of a run's series writes what pandas' ``to_csv`` writes, byte for byte."""

from __future__ import annotations

import io

import numpy as np
import pandas as pd
import pytest
from helpers import make_scenario
from run_helpers import short_run

from blfrun.run import _csv_bytes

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
    from blfrun.run import TimeSeries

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
