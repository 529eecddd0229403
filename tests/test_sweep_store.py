"""The results store: resume, changed axes, determinism, the results table, retried errors."""

from __future__ import annotations

import json
import os
import stat
import subprocess
import threading

import numpy as np
import pandas as pd
import pytest
from fault_helpers import cli
from sweep_helpers import HEADER, comparable, write_sweep

import blfrun.results.simulate
from blfrun.app.sweep import run_sweep
from blfrun.app.sweep.store import ResultStore, series_arrays, series_bytes
from blfrun.core.errors import BlfrunError

GRID = """
[grid]
controller.barrier = ["time-varying", "constant"]
force.amplitude = { values = [0.5, 2.0], multiply = true, name = "force_scale" }
"""


@pytest.fixture
def count_simulations(monkeypatch):
    """Count the simulations run in this process (the serial executor runs them here; every path ends in
    ``run_from_raw``)."""
    calls = []
    real = blfrun.results.simulate.run_from_raw

    def counting(setup, *a, **k):
        calls.append(setup.name)
        return real(setup, *a, **k)

    monkeypatch.setattr(blfrun.results.simulate, "run_from_raw", counting)
    return calls


def test_resume_runs_nothing_the_second_time(tmp_path, count_simulations):
    path = write_sweep(tmp_path, GRID)
    out = tmp_path / "out"
    first = run_sweep(path, out, "serial", report=False, progress=False)
    assert first.outcome.executed == 4 and len(count_simulations) == 4
    second = run_sweep(path, out, "serial", report=False, progress=False)
    assert second.outcome.executed == 0 and second.skipped == 4
    assert len(count_simulations) == 4  # zero simulations the second time
    pd.testing.assert_frame_equal(first.table, second.table)


def test_a_changed_axis_only_runs_the_new_points(tmp_path, count_simulations):
    out = tmp_path / "out"
    run_sweep(write_sweep(tmp_path, GRID), out, "serial", report=False, progress=False)
    wider = GRID.replace("[0.5, 2.0]", "[0.5, 1.0, 2.0]")
    res = run_sweep(write_sweep(tmp_path, wider), out, "serial", report=False, progress=False)
    assert res.outcome.executed == 2 and res.skipped == 4  # force_scale = 1 for both barriers
    assert len(count_simulations) == 6
    assert sorted(count_simulations[4:]) == ["tiny-1", "tiny-4"]
    assert res.table["force_scale"].tolist() == [0.5, 1.0, 2.0] * 2


def test_the_same_sweep_twice_gives_the_same_table(tmp_path):
    path = write_sweep(tmp_path, GRID)
    a = run_sweep(path, tmp_path / "a", "serial", report=False, progress=False)
    b = run_sweep(path, tmp_path / "b", "serial", report=False, progress=False)
    ta, tb = (pd.read_csv(r.out_dir / "results.csv") for r in (a, b))
    pd.testing.assert_frame_equal(comparable(ta), comparable(tb))
    assert (ta["wall_time_s"] > 0).all()


def test_results_csv_has_one_row_per_run_with_values_status_metrics_checks(tmp_path):
    path = write_sweep(tmp_path, GRID, header=HEADER.replace("checks = false", "checks = true"))
    res = run_sweep(path, tmp_path / "out", "serial", report=False, progress=False)
    df = pd.read_csv(res.out_dir / "results.csv")
    assert len(df) == 4 and df["run"].tolist() == [0, 1, 2, 3]
    for col in ("controller.barrier", "force_scale", "status", "message", "max_abs_x_1", "max_abs_x_2",
                "min_constraint_margin_2", "theta_hat_final_2", "check:theorem-1-ii", "checks_as_expected",
                "wall_time_s", "key"):  # fmt: skip
        assert col in df.columns, col
    # the paper's x(0) = 0 is outside the constant barrier's feasible set (Remark 1)
    assert df["status"].tolist() == ["ok", "ok", "infeasible-start", "infeasible-start"]
    assert df.loc[df["status"] == "ok", "check:theorem-1-ii"].eq("passed").all()
    if (res.out_dir / "results.parquet").is_file():
        pd.testing.assert_frame_equal(pd.read_parquet(res.out_dir / "results.parquet"), res.table)
    series = ResultStore(res.out_dir).load_series(df["key"][0])
    assert series["t"][-1] == pytest.approx(1.0) and series["x_1"].dtype.name == "float32"
    ts = ResultStore(res.out_dir).load_timeseries(df["key"][0])  # the storage format read back as a TimeSeries
    assert ts.signal("x").shape == (len(series["t"]), 2) and ts.signal("x").dtype.name == "float32"
    assert np.array_equal(ts.signal("x")[:, 1], series["x_2"]) and np.array_equal(ts.signal("t", steps=True),
                                                                                  series["t"])
    assert list((res.out_dir / "series").glob("part-*.parquet")) and not list((res.out_dir / "series").glob("*.npz"))


def test_a_record_on_disk_is_complete_and_keyed_by_content(tmp_path):
    path = write_sweep(tmp_path, GRID)
    res = run_sweep(path, tmp_path / "out", "serial", report=False, progress=False)
    parts = sorted((res.out_dir / "records").glob("part-*.jsonl"))
    lines = [json.loads(line) for p in parts for line in p.read_text().splitlines()]
    assert len(lines) == 4 and not list(res.out_dir.rglob("*.tmp"))
    assert sorted(r["key"] for r in lines) == sorted(res.keys)
    rec = lines[0]
    assert {"key", "status", "metrics", "scenario_hash", "blfrun_version"} <= set(rec)
    # renaming the sweep (and so every scenario) changes no key (another sweep's folder needs force)
    renamed = run_sweep(write_sweep(tmp_path, GRID, "other"), tmp_path / "out", "serial", report=False,
                        progress=False, force=True)  # fmt: skip
    assert renamed.outcome.executed == 0 and renamed.keys == res.keys


def _records_of(res, key: str):
    """The part file holding ``key``'s record, and that part's lines."""
    for part in sorted((res.out_dir / "records").glob("part-*.jsonl")):
        lines = part.read_text().splitlines()
        if any(json.loads(line)["key"] == key for line in lines):
            return part, lines
    raise AssertionError(f"no record of {key}")


def test_a_corrupt_record_is_run_again(tmp_path):
    path = write_sweep(tmp_path, GRID)
    res = run_sweep(path, tmp_path / "out", "serial", report=False, progress=False)
    part, lines = _records_of(res, res.keys[2])
    part.write_text("\n".join("{ truncated" if json.loads(line)["key"] == res.keys[2] else line for line in lines))
    again = run_sweep(path, tmp_path / "out", "serial", report=False, progress=False)
    assert again.outcome.executed == 1
    assert ResultStore(res.out_dir).load(res.keys[2])["key"] == res.keys[2]  # read from the new part


def test_a_store_of_per_run_record_files_is_resumed(tmp_path):
    """Stores written before record parts hold records/<key>.json: they are read (nothing reruns)."""
    path = write_sweep(tmp_path, GRID)
    res = run_sweep(path, tmp_path / "out", "serial", report=False, progress=False)
    for part in (res.out_dir / "records").glob("part-*.jsonl"):
        for line in part.read_text().splitlines():
            (res.out_dir / "records" / f"{json.loads(line)['key']}.json").write_text(line)
        part.unlink()
    again = run_sweep(path, tmp_path / "out", "serial", report=False, progress=False)
    assert again.outcome.executed == 0
    pd.testing.assert_frame_equal(again.table.drop(columns=["wall_time_s", "checks_time_s"]),
                                  res.table.drop(columns=["wall_time_s", "checks_time_s"]))  # fmt: skip


def test_a_fifo_among_the_records_is_never_opened_and_its_run_is_run_again(tmp_path):
    path = write_sweep(tmp_path, GRID)
    res = run_sweep(path, tmp_path / "out", "serial", report=False, progress=False)
    part, lines = _records_of(res, res.keys[2])
    fifo = part  # the part holding the record becomes a FIFO: its runs are run again, nothing hangs
    fifo.unlink()
    os.mkfifo(fifo)
    store = ResultStore(res.out_dir)
    worker = threading.Thread(target=store.load, args=(res.keys[2],), daemon=True)
    worker.start()
    worker.join(10)
    if worker.is_alive():  # blocked in open(): unblock it (a writer appears), then fail
        os.close(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK))
        pytest.fail("ResultStore.load opened a FIFO and hung")
    assert store.load(res.keys[2]) is None
    again = run_sweep(path, tmp_path / "out", "serial", report=False, progress=False)
    # its runs are run again into a new part; the FIFO is left alone, never opened
    assert again.outcome.executed == len(lines) and stat.S_ISFIFO(fifo.lstat().st_mode)
    assert again.table["status"].eq("ok").sum() == res.table["status"].eq("ok").sum()


def test_a_folder_that_is_not_a_sweep_is_refused(tmp_path):
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "precious.txt").write_text("keep me")
    with pytest.raises(BlfrunError, match="holds no blfrun sweep"):
        run_sweep(write_sweep(tmp_path, GRID), tmp_path / "out", "serial", report=False, progress=False)


def test_an_interrupted_sweep_does_not_validate_its_points_again(tmp_path, monkeypatch):
    import blfrun.app.sweep.runner as runner
    from blfrun.app.sweep.runner import plan
    from blfrun.app.sweep.spec import load_sweep
    from blfrun.app.sweep.store import ResultStore

    validated = []
    real = runner.build_errors
    monkeypatch.setattr(runner, "build_errors", lambda items: validated.append(len(items)) or real(items))
    sw, store = load_sweep(write_sweep(tmp_path, GRID)), ResultStore(tmp_path / "out")
    plan(sw, store)
    plan(sw, store)
    assert validated == [4, 0]


def interrupt_first(task):
    raise KeyboardInterrupt


def test_results_csv_loads_when_no_run_finished(tmp_path):
    path = write_sweep(tmp_path, GRID)
    res = run_sweep(path, tmp_path / "out", "serial", report=False, progress=False, runner=interrupt_first)
    assert res.outcome.interrupted and res.table.empty
    df = pd.read_csv(res.out_dir / "results.csv")  # a header, no rows (was a 1-byte file: EmptyDataError)
    assert len(df) == 0 and {"run", "status", "message", "key"} <= set(df.columns)
    took = f"runs took {res.outcome.wall_time_s:.1f} s"
    assert res.summary() == f"tiny: 4 runs (0 executed, 0 resumed, 4 not run yet), {took}"


def test_the_summary_line_counts_in_words(tmp_path):
    one = run_sweep(write_sweep(tmp_path, "[grid]\ncontroller.sigma = [0.0]\n", "one"), tmp_path / "one", "serial",
                    report=False, progress=False)  # fmt: skip
    line = one.summary()
    assert line.startswith("one: 1 run (1 executed, 0 resumed), runs took ") and line.endswith(" s — 1 ok"), line


def test_check_values_sit_beside_their_statuses(tmp_path):
    path = write_sweep(tmp_path, "[grid]\ncontroller.sigma = [0.01]\n", top="checks = true",
                       header=HEADER.replace("checks = false\n", ""))  # fmt: skip
    res = run_sweep(path, tmp_path / "out", "serial", report=False, progress=False)
    df = pd.read_csv(res.out_dir / "results.csv")
    status = [c for c in df.columns if c.startswith("check:")]
    assert status
    for c in status:
        name = c[len("check:") :]
        value = f"check.{name}.value"
        assert value in df.columns and list(df.columns).index(value) == list(df.columns).index(c) + 1
    v = df["check.theorem-1-ii.value"]
    assert v.notna().all() and pd.api.types.is_float_dtype(v)


def test_a_no_report_run_marks_the_earlier_report_stale(tmp_path):
    from blfrun.app.sweep.runner import STALE_MARK

    out = tmp_path / "out"
    first = run_sweep(write_sweep(tmp_path, "[grid]\ncontroller.sigma = [0.0]\n", "s"), out, "serial", worst=0,
                      progress=False)  # fmt: skip
    assert first.report is not None and STALE_MARK not in (out / "report.html").read_text()
    same = run_sweep(write_sweep(tmp_path, "[grid]\ncontroller.sigma = [0.0]\n", "s"), out, "serial", report=False,
                     progress=False)  # fmt: skip
    assert not same.stale_report and STALE_MARK not in (out / "report.html").read_text()  # table unchanged
    grown = run_sweep(write_sweep(tmp_path, "[grid]\ncontroller.sigma = [0.0, 0.01]\n", "s"), out, "serial",
                      report=False, progress=False)  # fmt: skip
    html = (out / "report.html").read_text()
    assert grown.stale_report and html.count(STALE_MARK) == 1 and "Stale report" in html
    again = run_sweep(write_sweep(tmp_path, "[grid]\ncontroller.sigma = [0.0, 0.01]\n", "s"), out, "serial", worst=0,
                      progress=False)  # fmt: skip
    assert again.report is not None and STALE_MARK not in (out / "report.html").read_text()


def test_series_of_a_store_written_per_run_before_the_columnar_files_are_still_read(tmp_path):
    """A store from before the part files (one series/<key>.npz per run) resumes: its series are found."""
    import numpy as np

    data = pd.DataFrame({"t": np.linspace(0.0, 1.0, 1001), "x_1": np.linspace(0.0, 0.1, 1001), "V_2": np.ones(1001)})
    store = ResultStore(tmp_path / "old")
    (store.series).mkdir(parents=True)
    store.series_path("k0").write_bytes(series_bytes(series_arrays(data)))
    old = store.load_series("k0")
    assert len(old["t"]) == 500 and old["t"][-1] == 1.0 and old["x_1"].dtype.name == "float32"
    store.save_batch([({"key": "k1", "status": "ok"}, series_arrays(data)), ({"key": "k2", "status": "ok"}, None)])
    assert np.array_equal(store.load_series("k1")["x_1"], old["x_1"]) and store.load_series("k2") is None
    assert store.load("k1")["status"] == "ok" and store.load("k2") is not None


CHECKED = HEADER.replace("checks = false", "checks = true")


def test_a_resume_judges_the_stored_runs_by_the_current_checks(tmp_path, count_simulations):
    """Issue 27: a resume kept `actuation-sanity passed` and `checks_as_expected True` under tightened limits. A
    limit changes what a check measures: the runs are simulated again. An expectation only judges the stored
    statuses: the records are re-judged, and the table says so."""
    out = tmp_path / "out"
    grid = "[grid]\ncontroller.sigma = [0.0, 0.01, 0.02]\n"
    first = run_sweep(write_sweep(tmp_path, grid, header=CHECKED), out, "serial", report=False, progress=False)
    assert (first.table["check:actuation-sanity"] == "passed").all() and first.table["checks_as_expected"].all()

    # |τ| is far above 1e-3 N·m; and actuation-sanity decides (the paper's scenario makes it advisory)
    tight = CHECKED + "checks.limits.tau = 1e-3\nchecks.advisory = []\n"
    res = run_sweep(write_sweep(tmp_path, grid, header=tight), out, "serial", report=False, progress=False)
    table = pd.read_csv(out / "results.csv")
    assert res.outcome.executed == 3 and res.skipped == 0 and len(count_simulations) == 6
    assert (table["check:actuation-sanity"] == "failed").all() and not table["checks_as_expected"].any()

    expected = tight + 'checks.expect = { actuation-sanity = "failed" }\n'
    again = run_sweep(write_sweep(tmp_path, grid, header=expected), out, "serial", report=False, progress=False)
    table = pd.read_csv(out / "results.csv")
    assert again.outcome.executed == 0 and again.skipped == 3 and len(count_simulations) == 6
    assert table["checks_as_expected"].all() and table["checks_rejudged"].all()
    assert "3 resumed, 3 re-judged under the current [checks]" in again.summary()

    back = run_sweep(write_sweep(tmp_path, grid, header=tight), out, "serial", report=False, progress=False)
    table = pd.read_csv(out / "results.csv")  # the records of the tight limits, judged as they were made
    assert back.outcome.executed == 0 and not table["checks_as_expected"].any() and not table["checks_rejudged"].any()


@pytest.fixture
def small_disk(tmp_path):
    """A 4 MiB tmpfs (root only), unmounted after: a disk that fills up for real (ENOSPC from the kernel)."""
    disk = tmp_path / "disk"
    disk.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=4m", "tmpfs", str(disk)], capture_output=True, text=True)
    if r.returncode:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip()}")
    yield disk
    subprocess.run(["umount", "-l", str(disk)], check=False)


@pytest.mark.slow
def test_a_full_disk_stops_the_sweep_with_one_line_naming_the_file(tmp_path, small_disk):
    """Issue 27: a full disk turned the store's write errors into `error` rows, `OSError [Errno 28]`, naming no
    file. A store that cannot write is not a run's failure: exit 2, one line naming the file and the reason, no
    error row, and the sweep resumes once there is room."""
    filler = small_disk / "filler"
    filler.write_bytes(b"\0" * (4 * 1024 * 1024 - 320 * 1024))  # ~320 KB left: the plan and a few parts
    out = small_disk / "out"
    sweep = write_sweep(tmp_path, "[random]\nn = 96\nseed = 5\ncontroller.sigma = { low = 1e-4, high = 0.1 }\n")
    r = cli("sweep", str(sweep), "--out", str(out), "--workers", "2", "--no-report")
    lines = [ln for ln in r.stderr.splitlines() if ln.strip() and not ln.startswith("sweep ")]
    assert r.returncode == 2 and "Traceback" not in r.stderr and len(lines) == 1, r.stderr
    assert lines[0].startswith("error: sweep tiny stopped: cannot write " + str(out)), lines
    assert "No space left on device (errno 28)" in lines[0] and "run the same command again to resume" in lines[0]
    if (out / "results.csv").exists():
        assert "error" not in set(pd.read_csv(out / "results.csv")["status"])
    filler.unlink()
    again = cli("sweep", str(sweep), "--out", str(out), "--workers", "2", "--no-report")
    table = pd.read_csv(out / "results.csv")
    assert again.returncode == 0 and len(table) == 96 and set(table["status"]) == {"ok"}, again.stderr


@pytest.mark.slow
def test_a_resume_with_nothing_left_holds_about_a_kilobyte_a_run(tmp_path, monkeypatch):
    """Issue 27: resuming a finished sweep held ~15 KB a run (every expanded scenario, then every row as a dict).
    Now a finished run is kept without its scenario and the table is written in chunks (64 rows here, so that
    the chunk does not hide the slope): the traced peak of a resume is under 6 KB a run (21 KB before)."""
    import tracemalloc

    import blfrun.app.sweep.store as store_module

    # raising=False: the tree before had no TABLE_CHUNK, and the test must measure (and fail) there too
    monkeypatch.setattr(store_module, "TABLE_CHUNK", 64, raising=False)
    n, out = 400, tmp_path / "out"
    path = write_sweep(tmp_path, f"[random]\nn = {n}\nseed = 1\ncontroller.sigma = {{ low = 1e-4, high = 0.1 }}\n",
                       header=HEADER.replace("duration = 1.0", "duration = 0.2"))  # fmt: skip
    run_sweep(path, out, "local", workers=2, report=False, progress=False)
    run_sweep(path, out, "serial", report=False, progress=False)  # (what a resume imports, loaded once)
    tracemalloc.start()
    try:
        res = run_sweep(path, out, "serial", report=False, progress=False)
        base, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert res.skipped == n and res.outcome.executed == 0 and len(res.table) == n
    print(f"traced peak of the resume: {peak / n:.0f} B a run")
    assert peak / n < 6000, f"{peak / n:.0f} B a run"  # 21,082 B before, 3,514 B after (traced)
