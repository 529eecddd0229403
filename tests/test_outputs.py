"""The output-path rule (blfrun.app.outputs): no output is an input, or inside a run or sweep folder not the
command's."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from blfrun.app.outputs import blfrun_folder, check_output_path
from blfrun.core.errors import BlfrunError


def _run_folder(path: Path) -> Path:
    """A folder shaped as a blfrun run (summary.json and its time series)."""
    path.mkdir(parents=True)
    (path / "summary.json").write_text("{}")
    (path / "timeseries.csv").write_text("t\n0\n")
    return path


def _sweep_folder(path: Path) -> Path:
    path.mkdir(parents=True)
    (path / "sweep.json").write_text('{"name": "s"}')
    (path / "records").mkdir()
    return path


@pytest.fixture
def scenario(tmp_path) -> Path:
    (tmp_path / "s").mkdir()
    p = tmp_path / "s" / "p1.toml"
    p.write_text('name = "p1"\n')
    return p


def test_an_input_is_refused_however_it_is_spelt(tmp_path, scenario):
    (tmp_path / "s" / "link.toml").symlink_to("p1.toml")
    os.link(scenario, tmp_path / "s" / "hard.toml")  # the same inode under another name
    (tmp_path / "dirlink").symlink_to("s")
    spellings = [scenario, tmp_path / "s" / "link.toml", tmp_path / "s" / "hard.toml", tmp_path / "s" / "." / "p1.toml",
                 tmp_path / "s" / "missing" / ".." / "p1.toml",  # the write would create missing/
                 tmp_path / "dirlink" / "p1.toml"]  # fmt: skip
    for path in spellings:
        with pytest.raises(BlfrunError, match=r"^--junit .*: is an input of this command") as e:
            check_output_path("--junit", path, [scenario])
        assert str(path) in str(e.value) and "\n" not in str(e.value)
    check_output_path("--junit", tmp_path / "s" / "j.xml", [scenario])  # beside it: fine
    with pytest.raises(BlfrunError, match="inside the input folder"):
        check_output_path("--out", tmp_path / "s" / "cmp", [tmp_path / "s"])


def test_a_run_or_sweep_folder_the_command_does_not_own_is_refused(tmp_path):
    run = _run_folder(tmp_path / "RUN")
    sweep = _sweep_folder(tmp_path / "SWEEP")
    worst = _run_folder(sweep / "worst" / "run-0001")
    for path, what in ((run / "summary.json", "inside the blfrun run folder"), (run, "is the blfrun run folder"),
                       (run / "sub" / "cmp", "inside the blfrun run folder"),
                       (sweep / "sweep.json", "inside the blfrun sweep folder"),
                       (sweep / "records" / "j.xml", "inside the blfrun sweep folder"),
                       (worst / "j.xml", f"run folder {worst}")):  # fmt: skip
        with pytest.raises(BlfrunError, match=what):
            check_output_path("--out", path)
    check_output_path("--out", run, owned=[run])  # simulate --out RUN: its own guard decides
    check_output_path("--out", sweep, owned=[sweep])
    with pytest.raises(BlfrunError, match=f"sweep folder {sweep}"):  # owning a run inside a sweep is no licence
        check_output_path("--out", worst, owned=[worst])
    (tmp_path / "inrun").symlink_to(run)
    with pytest.raises(BlfrunError, match="run folder"):  # through a link
        check_output_path("--junit", tmp_path / "inrun" / "j.xml")


def test_a_folder_merely_holding_a_file_called_summary_json_is_no_run(tmp_path):
    project = tmp_path / "project"
    project.mkdir()
    (project / "summary.json").write_text("my notes")
    (project / "sweep.json").write_text("{}")
    assert blfrun_folder(project) is None
    check_output_path("--out", project / "reports" / "p1")


def test_inside_a_folder_the_command_publishes_is_refused(tmp_path):
    with pytest.raises(BlfrunError, match="that this command publishes"):
        check_output_path("--junit", tmp_path / "D" / "p1" / "j.xml", publishes=[tmp_path / "D" / "p1"])
    with pytest.raises(BlfrunError, match="that this command publishes"):
        check_output_path("--junit", tmp_path / "D" / "p1", publishes=[tmp_path / "D" / "p1"])
    check_output_path("--junit", tmp_path / "D" / "j.xml", publishes=[tmp_path / "D" / "p1"])


def test_a_symbolic_link_loop_is_refused(tmp_path):
    (tmp_path / "loopA").symlink_to("loopB")
    (tmp_path / "loopB").symlink_to("loopA")
    for path in (tmp_path / "loopA", tmp_path / "loopA" / "p1"):
        with pytest.raises(BlfrunError, match=r"^--out .*: a symbolic link loop"):
            check_output_path("--out", path)
    assert os.readlink(tmp_path / "loopA") == "loopB"
