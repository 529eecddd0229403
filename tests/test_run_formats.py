"""Run folders with CSV or parquet series (blfrun/results/run.py: write_run, read_run, series_file;
`--series-format`)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pandas as pd
import pytest
from helpers import ROOT
from run_helpers import short_run
from typer.testing import CliRunner

from blfrun.app import cli
from blfrun.core.errors import BlfrunError
from blfrun.output.publish import MANIFEST, RUN_ENTRIES, publish_run
from blfrun.results.run import SERIES_FORMATS, check_series_format, read_run, read_series, series_file, write_run

pytest.importorskip("pyarrow")
runner = CliRunner()
PAPER = str(ROOT / "scenarios" / "paper.toml")


def _without_pyarrow(monkeypatch) -> None:
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "pyarrow" else real(name, *a))


def test_parquet_round_trips_bit_for_bit(tmp_path):
    run = short_run(2.0)
    folder = write_run(run, tmp_path / "p", series_format="parquet")
    names = {p.name for p in folder.iterdir()}
    assert {"timeseries.parquet", "steps.parquet"} <= names and not names & {"timeseries.csv", "steps.csv"}
    summary, data, steps = read_run(folder)
    assert summary["name"] == run.scenario.name and len(steps) > 0
    pd.testing.assert_frame_equal(data, run.data, check_exact=True)
    pd.testing.assert_frame_equal(steps, run.steps, check_exact=True)
    # the CSV of the same run reads back to the same frames
    _, data_csv, steps_csv = read_run(write_run(run, tmp_path / "c"))
    pd.testing.assert_frame_equal(data_csv, data, check_exact=True)
    pd.testing.assert_frame_equal(steps_csv, steps, check_exact=True)


def test_rewriting_in_the_other_format_removes_the_stale_series(tmp_path):
    run = short_run(2.0)
    folder = write_run(run, tmp_path / "r", series_format="parquet")
    write_run(run, folder)  # csv
    assert series_file(folder, "timeseries").name == "timeseries.csv"
    assert not (folder / "timeseries.parquet").exists() and not (folder / "steps.parquet").exists()
    write_run(run, folder, series_format="parquet")
    assert not (folder / "timeseries.csv").exists() and series_file(folder, "steps").name == "steps.parquet"


def test_unknown_format_and_parquet_without_pyarrow_write_nothing(tmp_path, monkeypatch):
    run = short_run(2.0)
    with pytest.raises(ValueError, match="unknown series format 'xml'"):
        write_run(run, tmp_path / "x", series_format="xml")
    folder = write_run(run, tmp_path / "p", series_format="parquet")
    _without_pyarrow(monkeypatch)
    with pytest.raises(ValueError, match="parquet needs pyarrow"):
        check_series_format("parquet")
    with pytest.raises(ValueError, match="parquet needs pyarrow"):
        write_run(run, tmp_path / "y", series_format="parquet")
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()
    with pytest.raises(BlfrunError, match=r"timeseries\.parquet: parquet needs pyarrow"):
        read_series(folder / "timeseries.parquet")


def test_publish_lists_the_parquet_files_and_a_csv_rerun_replaces_them(tmp_path):
    assert {"timeseries.parquet", "steps.parquet"} <= RUN_ENTRIES
    run = short_run(2.0)
    folder = publish_run(run, tmp_path / "run", report=False, series_format="parquet")
    assert {"timeseries.parquet", "steps.parquet"} <= set(json.loads((folder / MANIFEST).read_text())["entries"])
    publish_run(short_run(2.0), folder, report=False)  # same scenario, csv: the guard accepts the parquet folder
    assert (folder / "timeseries.csv").is_file() and not (folder / "timeseries.parquet").exists()


def test_cli_formats_match_the_library():
    assert cli.SERIES_FORMATS == SERIES_FORMATS


@pytest.fixture(scope="module")
def cli_folders(tmp_path_factory) -> tuple[Path, Path]:
    """A parquet and a CSV run folder written by `blfrun simulate` (with their reports)."""
    tmp = tmp_path_factory.mktemp("fmt")
    out = []
    for fmt in ("parquet", "csv"):
        folder = tmp / fmt
        res = runner.invoke(cli.app, ["simulate", PAPER, "--set", "simulation.duration=1.0", "--set",
                                      f"name={fmt}", "--series-format", fmt, "--out", str(folder)])  # fmt: skip
        assert res.exit_code == 0, res.output
        out.append(folder)
    return out[0], out[1]


@pytest.mark.slow
def test_cli_simulate_writes_parquet_and_report_check_compare_read_it(cli_folders, tmp_path):
    pq, csv = cli_folders
    assert (pq / "timeseries.parquet").is_file() and (pq / "steps.parquet").is_file()
    assert not (pq / "timeseries.csv").exists() and (pq / "report.html").is_file()
    assert (csv / "timeseries.csv").is_file() and not (csv / "timeseries.parquet").exists()
    res = runner.invoke(cli.app, ["report", str(pq)])
    assert res.exit_code == 0, res.output
    res = runner.invoke(cli.app, ["check", str(pq)])
    assert res.exit_code == 0 and "as expected" in res.output, res.output
    res = runner.invoke(cli.app, ["compare", str(pq), str(csv), "--out", str(tmp_path / "cmp")])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "cmp" / "compare.html").is_file()


@pytest.mark.parametrize("legacy", [False, True], ids=["recorded", "legacy"])
def test_check_of_a_parquet_folder_with_text_in_a_column_exit_2(cli_folders, tmp_path, legacy):
    import shutil

    folder = Path(shutil.copytree(cli_folders[0], tmp_path / "bad"))
    if legacy:  # written before summary.json recorded its files: the content checks still refuse it
        summary = json.loads((folder / "summary.json").read_text())
        del summary["files"]
        (folder / "summary.json").write_text(json.dumps(summary))
    df = pd.read_parquet(folder / "timeseries.parquet")
    df["x_1"] = df["x_1"].astype(str)
    df.to_parquet(folder / "timeseries.parquet", index=False)
    res = runner.invoke(cli.app, ["check", str(folder)])
    assert res.exit_code == 2
    needle = "column 'x_1': not numbers throughout" if legacy else "digest differs: the file was modified"
    assert f"timeseries.parquet: {needle}" in res.output


def test_cli_series_format_bad_values_exit_2(tmp_path, monkeypatch):
    res = runner.invoke(cli.app, ["simulate", PAPER, "--series-format", "parqet", "--out", str(tmp_path / "a")])
    assert res.exit_code == 2 and "did you mean 'parquet'" in res.output
    _without_pyarrow(monkeypatch)
    res = runner.invoke(cli.app, ["simulate", PAPER, "--series-format", "parquet", "--out", str(tmp_path / "b")])
    assert res.exit_code == 2 and "--series-format: parquet needs pyarrow" in res.output
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
