"""Safe outputs: atomic writes, run folders swapped in whole, paths inside the output folder, reproducible runs."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from helpers import make_scenario

import blfrun
from blfrun.core import files as io
from blfrun.core.errors import BlfrunError
from blfrun.output import publish
from blfrun.output.publish import default_run_dir, guard_run_dir, publish_run

SHORT = {"duration": 0.2, "output_dt": 0.05, "engine": "reference"}


def snapshot(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def leftovers(parent: Path) -> list[str]:
    return sorted(p.name for p in parent.iterdir() if p.name.startswith("."))


@pytest.fixture(scope="module")
def runs():
    """Two short runs of two different scenarios."""
    a = blfrun.simulate(make_scenario(name="a", simulation=SHORT))
    b = blfrun.simulate(make_scenario(name="b", controller={"sigma": 0.05}, simulation=SHORT))
    return a, b


@pytest.fixture
def published(tmp_path, runs):
    out = tmp_path / "run"
    publish_run(runs[0], out, report=False)
    return out, snapshot(out)


def test_a_failed_file_write_keeps_the_old_file(tmp_path, monkeypatch):
    p = tmp_path / "f.json"
    io.atomic_write_text(p, "old")

    def boom(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError, match="disk full"):
        io.atomic_write_json(p, {"new": 1})
    assert p.read_text() == "old" and leftovers(tmp_path) == []


def test_a_crash_while_writing_keeps_the_old_run(published, runs, monkeypatch):
    out, before = published
    calls = []

    def crash_on_summary(path, data):
        calls.append(Path(path).name)
        if Path(path).name == "summary.json":
            raise RuntimeError("crash mid-write")
        return io.atomic_write_json(path, data)

    monkeypatch.setattr("blfrun.results.run.atomic_write_json", crash_on_summary)
    with pytest.raises(RuntimeError, match="crash mid-write"):
        publish_run(runs[1], out, report=False, force=True)
    assert "scenario.json" in calls  # files were written before the crash …
    assert snapshot(out) == before and leftovers(out.parent) == []  # … into a folder that is gone


def test_an_interrupt_while_writing_keeps_the_old_run(published, runs, monkeypatch):
    out, before = published

    def interrupt(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr("blfrun.results.run.atomic_write_text", interrupt)
    with pytest.raises(KeyboardInterrupt):
        publish_run(runs[1], out, report=False, force=True)
    assert snapshot(out) == before and leftovers(out.parent) == []


@pytest.mark.parametrize("exchange", [True, False], ids=["exchange", "two-renames"])
def test_a_failed_swap_restores_the_old_run(published, runs, monkeypatch, exchange):
    out, before = published
    real = os.rename

    def fail_into_place(src, dst):
        if Path(dst) == out and Path(src).name.endswith(".tmp"):
            raise OSError("rename failed")
        return real(src, dst)

    def fail_exchange(a, b):
        raise OSError("exchange failed")

    monkeypatch.setattr(os, "rename", fail_into_place)
    if exchange:
        monkeypatch.setattr(io, "exchange_paths", fail_exchange)
    else:
        monkeypatch.setenv(io.NO_EXCHANGE_ENV, "1")
    with pytest.raises(OSError, match="failed"):
        publish_run(runs[1], out, report=False, force=True)
    assert snapshot(out) == before and leftovers(out.parent) == []


@pytest.mark.parametrize(
    "name",
    [
        "../../escape",
        "/etc/passwd",
        "..",
        ".",
        "a/b\\c",
        "naïve ünïcode",
        "机器人",
        "x" * 300,
        "CON",
        ".hidden",
        "~root",
        "$HOME",
        "-rf",
    ],
)
def test_default_run_dir_stays_inside_the_root(tmp_path, name):
    d = default_run_dir(make_scenario(name=name), tmp_path)
    assert d.parent == tmp_path and d.resolve().parent == tmp_path.resolve()
    assert d.name and not d.name.startswith(".") and len(d.name) <= 120 and "/" not in d.name and d.name.isascii()
    assert io.safe_name("") == "scenario"


def test_a_hostile_name_is_written_inside_the_root(tmp_path):
    root = tmp_path / "reports"
    for name in ("/tmp/../../etc/x", "../../../up"):
        r = blfrun.simulate(make_scenario(name=name, simulation=SHORT))
        out = default_run_dir(r.scenario, root)
        publish_run(r, out, report=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["reports"]
    assert sorted(p.name for p in root.iterdir()) == ["tmp_.._.._etc_x", "up"]  # one component each


def test_folders_that_are_not_this_run_are_refused(tmp_path, runs):
    s = runs[0].scenario
    stranger = tmp_path / "stranger"
    stranger.mkdir()
    (stranger / "notes.txt").write_text("mine")
    with pytest.raises(BlfrunError, match="holds no blfrun run"):
        guard_run_dir(s, stranger, force=False)
    (tmp_path / "file").write_text("x")
    with pytest.raises(BlfrunError, match="not a folder"):
        guard_run_dir(s, tmp_path / "file", force=False)
    corrupt = tmp_path / "corrupt"
    corrupt.mkdir()
    (corrupt / "summary.json").write_text("{not json")
    with pytest.raises(BlfrunError, match="different scenario"):
        guard_run_dir(s, corrupt, force=False)
    with pytest.raises(BlfrunError, match="holds no blfrun run"):
        guard_run_dir(s, stranger, force=True)  # --force never replaces what is not a run
    guard_run_dir(s, tmp_path / "new", force=False)  # a new folder is fine


def test_the_same_scenario_reruns_in_place(published, runs):
    out, before = published
    again = blfrun.simulate(make_scenario(name="a", simulation=SHORT))
    guard_run_dir(again.scenario, out, force=False)  # same hash: allowed
    publish_run(again, out, report=False)
    after = snapshot(out)
    assert after["timeseries.csv"] == before["timeseries.csv"] and leftovers(out.parent) == []
    with pytest.raises(BlfrunError, match="--force"):
        guard_run_dir(runs[1].scenario, out, force=False)


def test_reruns_are_bit_identical(tmp_path, runs):
    again = blfrun.simulate(make_scenario(name="a", simulation=SHORT))
    for r, d in ((runs[0], "one"), (again, "two")):
        blfrun.write_run(r, tmp_path / d)
    for f in ("timeseries.csv", "steps.csv", "scenario.json"):
        assert (tmp_path / "one" / f).read_bytes() == (tmp_path / "two" / f).read_bytes(), f


def test_publish_module_uses_a_sibling_temporary_folder(tmp_path, runs, monkeypatch):
    """The temporary folder is created beside the destination (same file system: the rename is atomic)."""
    made = []
    real = publish.make_sibling_dir

    def spy(target):
        made.append(real(target))
        return made[-1]

    monkeypatch.setattr(publish, "make_sibling_dir", spy)
    out = tmp_path / "deep" / "run"
    publish_run(runs[0], out, report=False)
    assert made and made[0].parent == out.parent and not made[0].exists()
