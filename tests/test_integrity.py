"""A run folder's series files against what summary.json records of them (blfrun/results/integrity.py): every reader
refuses a missing, truncated, extended or altered file (exit 2, one line naming the file), and a folder written
before the records is read with a note, never as verified."""

from __future__ import annotations

import csv
import hashlib
import importlib.util
import json
import shutil
import subprocess
from pathlib import Path

import pandas as pd
import pytest
from helpers import ROOT, cli_in_process
from run_helpers import short_run
from typer.testing import CliRunner

from blfrun.app import cli
from blfrun.core.errors import BlfrunError
from blfrun.results.integrity import seal
from blfrun.results.run import read_run, run_integrity, write_run

runner = CliRunner()
PAPER = str(ROOT / "scenarios" / "paper.toml")


def _blfrun(*args: str) -> subprocess.CompletedProcess:
    return cli_in_process(*args)


def _main(capsys, *args: str) -> tuple[int, str]:
    """``blfrun ARGS`` in this process, through the console script's error handling: (exit code, stderr)."""
    capsys.readouterr()
    try:
        cli.main(list(args))
        code = 0
    except SystemExit as e:
        code = e.code
    return code, capsys.readouterr().err


@pytest.fixture(scope="module")
def library(tmp_path_factory) -> dict[str, Path]:
    """A CSV and a parquet run folder written by :func:`blfrun.results.run.write_run` (a short run shared by the
    tests)."""
    tmp = tmp_path_factory.mktemp("integrity-lib")
    run = short_run(2.0)
    out = {"csv": write_run(run, tmp / "csv")}
    if importlib.util.find_spec("pyarrow") is not None:
        out["parquet"] = write_run(run, tmp / "parquet", series_format="parquet")
    return out


@pytest.fixture(scope="module")
def written(tmp_path_factory) -> dict[str, Path]:
    """A CSV and a parquet run folder written by `blfrun simulate` (a real process), without their reports."""
    tmp = tmp_path_factory.mktemp("integrity")
    out = {}
    for fmt in ("csv", "parquet"):
        if fmt == "parquet":
            pytest.importorskip("pyarrow")
        r = _blfrun("simulate", PAPER, "simulation.duration=1.0", f"name={fmt}", "--series-format", fmt,
                    "--no-report", "--out", str(tmp / fmt))  # fmt: skip
        assert r.returncode == 0, r.stderr
        out[fmt] = tmp / fmt
    return out


def _copy(src: Path, dest: Path, legacy: bool = False) -> Path:
    shutil.copytree(src, dest)
    if legacy:  # a folder written before summary.json recorded its files
        summary = json.loads((dest / "summary.json").read_text())
        del summary["files"], summary["summary_sha256"]
        (dest / "summary.json").write_text(json.dumps(summary, indent=2))
    return dest


def _rows(path: Path) -> pd.DataFrame:
    return pd.read_parquet(path) if path.suffix == ".parquet" else pd.read_csv(path)


def _save(df: pd.DataFrame, path: Path) -> None:
    if path.suffix == ".parquet":
        df.to_parquet(path, index=False)
    else:
        path.write_text(df.to_csv(index=False))


def _alter(folder: Path, how: str, fmt: str) -> str:
    """Alter the folder as a user (or a crash) might; the name of the file altered."""
    steps, data = folder / f"steps.{fmt}", folder / f"timeseries.{fmt}"
    if how == "deleted-steps":
        steps.unlink()
        return steps.name
    if how == "removed-column":
        if fmt == "csv":  # as a spreadsheet would: the column cut out of the text
            rows = list(csv.reader(data.read_text().splitlines()))
            i = rows[0].index("x_1")
            data.write_text("".join(",".join(r[:i] + r[i + 1 :]) + "\n" for r in rows))
        else:
            _save(_rows(data).drop(columns="x_1"), data)
        return data.name
    if how == "truncated":
        if fmt == "csv":  # a copy cut short
            steps.write_bytes(steps.read_bytes()[: steps.stat().st_size // 2])
        else:
            _save(_rows(steps).iloc[:100], steps)
        return steps.name
    if how == "byte-changed":
        if fmt == "csv":
            raw = bytearray(steps.read_bytes())
            i = raw.index(b"\n", 2000) + 3  # a digit of the first value of a row
            raw[i] = ord("7") if raw[i] != ord("7") else ord("3")
            steps.write_bytes(bytes(raw))
        else:
            df = _rows(steps)
            df.iloc[10, 5] += 1e-9
            _save(df, steps)
        return steps.name
    assert how == "rows-appended"
    if fmt == "csv":
        data.write_bytes(data.read_bytes() + data.read_bytes().splitlines(keepends=True)[-1])
    else:
        df = _rows(data)
        _save(pd.concat([df, df.iloc[-1:]], ignore_index=True), data)
    return data.name


ALTERATIONS = {  # how → what the one line says
    "deleted-steps": "missing: summary.json records it",
    "removed-column": "columns differ from those summary.json records ('x_1' missing)",
    "truncated": "rows expected",
    "byte-changed": "digest differs: the file was modified after the run was written",
    "rows-appended": "rows expected",
}


@pytest.mark.parametrize("source", ["library", pytest.param("written", marks=pytest.mark.slow)])
@pytest.mark.parametrize("fmt", ["csv", "parquet"])
@pytest.mark.parametrize("how", list(ALTERATIONS))
def test_check_report_and_compare_refuse_an_altered_run_folder(request, tmp_path, capsys, how, fmt, source):
    """On folders written by write_run, and (slow) by `blfrun simulate`."""
    folders = request.getfixturevalue(source)
    if fmt not in folders:
        pytest.skip("no pyarrow")
    folder = _copy(folders[fmt], tmp_path / "run")
    name = _alter(folder, how, fmt)
    before = {p.name: p.read_bytes() for p in folder.iterdir()}
    other = folders["csv"]
    for args in (["check", str(folder)], ["report", str(folder)],
                 ["compare", str(other), str(folder), "--out", str(tmp_path / "cmp")]):  # fmt: skip
        code, err = _main(capsys, *args)
        assert code == 2, (args, err)
        assert err.startswith(f"error: {folder / name}: ") and ALTERATIONS[how] in err, (args, err)
        assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert {p.name: p.read_bytes() for p in folder.iterdir()} == before  # nothing written into it
    assert not (tmp_path / "cmp").exists()


def test_the_messages_say_how_many_rows_and_the_library_reader_refuses_too(library, tmp_path):
    folder = _copy(library["csv"], tmp_path / "run")
    rows = json.loads((folder / "summary.json").read_text())["files"]["steps.csv"]["rows"]
    lines = (folder / "steps.csv").read_text().splitlines(keepends=True)
    (folder / "steps.csv").write_text("".join(lines[: 1 + rows // 2]))
    msg = f"steps.csv: {rows} rows expected, {rows // 2} found: the file was truncated or extended"
    for reader in (read_run, run_integrity):
        with pytest.raises(BlfrunError, match=msg):
            reader(folder)


@pytest.mark.slow
def test_a_deleted_steps_file_is_no_longer_a_false_green_in_a_real_process(written, tmp_path):
    """Before the records, `check` exited 0 and judged theorem-1-ii on the output samples only."""
    folder = _copy(written["csv"], tmp_path / "run")
    (folder / "steps.csv").unlink()
    r = _blfrun("check", str(folder))
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert r.stderr == f"error: {folder / 'steps.csv'}: missing: summary.json records it " + (
        f"({json.loads((folder / 'summary.json').read_text())['files']['steps.csv']['rows']} rows); the run folder "
        "is incomplete\n")  # fmt: skip


@pytest.mark.slow
def test_the_records_are_those_of_the_bytes_written(written, library):
    for fmt, folder in [*written.items(), *library.items()]:
        files = json.loads((folder / "summary.json").read_text())["files"]
        assert sorted(files) == [f"steps.{fmt}", f"timeseries.{fmt}"]
        summary, data, steps = read_run(folder)
        for name, df in ((f"timeseries.{fmt}", data), (f"steps.{fmt}", steps)):
            raw = (folder / name).read_bytes()
            assert files[name] == {"columns": list(df.columns), "rows": len(df), "bytes": len(raw),
                                   "sha256": hashlib.sha256(raw).hexdigest()}  # fmt: skip
        assert len(steps) == summary["solver"]["steps_logged"] > 0
        assert run_integrity(folder) is None
        assert list(summary)[-1] == "scenario"  # the resolved scenario stays last


@pytest.mark.parametrize("edit", ["status", "check", "theory", "digest-removed"])
def test_an_edited_summary_is_refused_as_an_edited_series_is(library, tmp_path, capsys, edit):
    """A stopped run whose summary.json status was edited to "ok" was "Theorem 1 verified" in `check` (exit 0);
    checks edited to passed turned `report` and `compare` green; μ and c of the theory flipped the certificate."""
    folder = _copy(library["csv"], tmp_path / "run")
    path = folder / "summary.json"
    summary = json.loads(path.read_text())
    if edit == "status":
        summary.update(status="ok", message="", event=None)
    elif edit == "check":
        summary["checks"][0]["status"] = "passed" if summary["checks"][0]["status"] != "passed" else "failed"
    elif edit == "theory":
        summary["theory"]["c"] = 0.0
    else:
        del summary["summary_sha256"]
    path.write_text(json.dumps(summary, indent=2))
    for command in ("check", "report"):
        code, err = _main(capsys, command, str(folder))
        assert code == 2 and err.startswith(f"error: {path}: "), err
        assert "modified after the run was written" in err, err
    code, err = _main(capsys, "compare", str(library["csv"]), str(folder), "--out", str(tmp_path / "cmp"))
    assert code == 2 and f"{path}: " in err, err
    with pytest.raises(BlfrunError, match="modified after the run was written"):
        read_run(folder)


def test_the_summary_digest_is_of_what_a_reader_reads(library):
    """Re-serialising summary.json (another indent, key order) keeps it verified: the digest is of the content."""
    summary = json.loads((library["csv"] / "summary.json").read_text())
    assert seal(summary) == summary and list(seal(summary))[-1] == "scenario"
    shuffled = dict(reversed(list(summary.items())))
    assert seal(shuffled)["summary_sha256"] == summary["summary_sha256"]


def test_a_library_written_folder_is_verified_and_a_stale_series_of_the_other_format_refused(tmp_path):
    pytest.importorskip("pyarrow")
    run = short_run(2.0)
    folder = write_run(run, tmp_path / "r")
    assert run_integrity(folder) is None
    (folder / "steps.parquet").write_bytes(b"PAR1")  # would be what an older reader reads
    with pytest.raises(BlfrunError, match=r"steps\.parquet: not written with this run \(summary\.json records "
                       r"steps\.csv\); remove it"):  # fmt: skip
        read_run(folder)


@pytest.mark.parametrize(
    ("files", "needle"),
    [
        ([], "files: a table of the run's data files is expected"),
        ({"timeseries.csv": {}}, "files.timeseries.csv: columns (a list of names), rows (a count) and sha256"),
        ({"notes.txt": {}}, "files.notes.txt: not a data file of a run folder"),
        ("only-timeseries", "files: records timeseries.csv, not the run's two series of one format"),
        ("a-third", "files: records timeseries.csv, steps.csv, steps.parquet, not the run's two series"),
    ],
)
def test_a_malformed_files_table_is_refused_naming_summary_json(library, tmp_path, files, needle):
    folder = _copy(library["csv"], tmp_path / "run")
    summary = json.loads((folder / "summary.json").read_text())
    recorded = summary["files"]
    if isinstance(files, str):
        files = {"only-timeseries": {"timeseries.csv": recorded["timeseries.csv"]},
                 "a-third": {**recorded, "steps.parquet": recorded["steps.csv"]}}[files]  # fmt: skip
    summary["files"] = files
    (folder / "summary.json").write_text(json.dumps(seal(summary)))  # as a faulty writer would: its digest matches
    res = runner.invoke(cli.app, ["check", str(folder)])
    assert res.exit_code == 2 and f"{folder / 'summary.json'}: {needle}" in res.output, res.output


# --- folders written before the records ----------------------------------------------------------------------


@pytest.mark.parametrize("command", ["check", pytest.param("report", marks=pytest.mark.slow),
                                     pytest.param("compare", marks=pytest.mark.slow)])  # fmt: skip
def test_a_folder_written_before_the_records_is_read_with_a_note_never_as_verified(library, tmp_path, capsys,
                                                                                  command):  # fmt: skip
    folder = _copy(library["csv"], tmp_path / "old", legacy=True)
    note = "integrity not verifiable (written by blfrun 0.1.0 before digests): its columns and rows were checked"
    assert run_integrity(folder).startswith(note)
    args = {"check": [str(folder)], "report": [str(folder)],
            "compare": [str(library["csv"]), str(folder), "--out", str(tmp_path / "cmp")]}[command]  # fmt: skip
    code, err = _main(capsys, command, *args)
    assert code == 0 and err.startswith(f"note: {folder}: {note}"), err
    assert "files" not in json.loads((folder / "summary.json").read_text())  # the report does not bless it


@pytest.mark.parametrize(
    ("how", "needle"),
    [
        ("deleted-steps", "steps.csv: missing: the run's accepted integration steps"),
        ("removed-column", "timeseries.csv: columns are not those of a run's series ('x_1' missing)"),
        ("truncated", "rows expected (summary.json: solver.steps_logged)"),
    ],
)
def test_a_folder_written_before_the_records_is_still_refused_when_its_summary_or_layout_says_so(
    library, tmp_path, capsys, how, needle
):
    folder = _copy(library["csv"], tmp_path / "old", legacy=True)
    _alter(folder, how, "csv")
    for args in (["check", str(folder)], ["report", str(folder)]):
        code, err = _main(capsys, *args)
        assert code == 2 and needle in err and len(err.strip().splitlines()) == 1, (args, err)
    with pytest.raises(BlfrunError, match=needle.replace("(", r"\(").replace(")", r"\)")):
        read_run(folder)
