"""Sweeps under faults and concurrency: another sweep's folder, invalid sweeps, concurrent invocations, SIGKILL
and SIGTERM of `blfrun sweep` and its pool workers, a Dask address that never answers, worker limits — with
real processes, real signals and real sockets."""

from __future__ import annotations

import os
import signal
import socket
import threading
import time
from pathlib import Path

import pandas as pd
import pytest
from fault_helpers import cli, snapshot, start, wait_for
from sweep_helpers import write_sweep

from blfrun.app.sweep import run_sweep
from blfrun.app.sweep.executors import LocalExecutor, check_workers, make_executor, max_workers
from blfrun.core import files as io
from blfrun.core.errors import BlfrunError

GRID = '[grid]\ncontroller.sigma = [0.0, 0.01]\n'
GRID3 = '[grid]\ncontroller.sigma = [0.0, 0.01, 0.02]\n'
INVALID = '[grid]\n"initial.x[0]" = [0.0, 0.5]\n'  # x(0) = 0.5 m is outside the box: a build-time error





def children(pid: int) -> set[int]:
    """Live (non-zombie) processes whose parent is ``pid``."""
    out = set()
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            fields = stat.rsplit(")", 1)[1].split()
            if int(fields[1]) == pid and fields[0] != "Z":
                out.add(int(d.name))
    return out


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"



# --- items 5, 6: another sweep's folder, an invalid sweep ---------------------------------------------------------


@pytest.mark.slow
def test_another_sweep_is_refused_its_folder_unless_forced(tmp_path):
    out = tmp_path / "out"
    a = write_sweep(tmp_path, GRID3, "a")
    assert cli("sweep", str(a), "--out", str(out), "--executor", "serial", "--no-report").returncode == 0
    before = snapshot(out)
    b = write_sweep(tmp_path, GRID, "b")
    r = cli("sweep", str(b), "--out", str(out), "--executor", "serial", "--no-report")
    assert r.returncode == 2 and "holds the sweep 'a', not 'b'" in r.stderr and "Traceback" not in r.stderr
    assert snapshot(out) == before
    resumed = cli("sweep", str(a), "--out", str(out), "--executor", "serial", "--no-report")  # same sweep: resume
    assert resumed.returncode == 0 and "0 executed, 3 resumed" in resumed.stdout
    forced = cli("sweep", str(b), "--out", str(out), "--executor", "serial", "--no-report", "--force")
    assert forced.returncode == 0 and len(pd.read_csv(out / "results.csv")) == 2


def test_a_sweep_never_writes_into_a_run_folder(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "summary.json").write_text("{}")
    (run / "timeseries.csv").write_text("t\n0\n")  # (a file called summary.json alone: blfrun.app.outputs)
    for out in (run, run / "inside", run / "figures" / "deeper"):
        with pytest.raises(BlfrunError, match="run"):
            run_sweep(write_sweep(tmp_path, GRID), out, "serial", report=False, progress=False)
    assert sorted(os.listdir(run)) == ["summary.json", "timeseries.csv"]


@pytest.mark.parametrize("existing", [False, pytest.param(True, marks=pytest.mark.slow)])
def test_an_invalid_sweep_writes_nothing_and_the_corrected_one_runs(tmp_path, existing):
    out = tmp_path / "out"
    if existing:
        out.mkdir()
    r = cli("sweep", str(write_sweep(tmp_path, INVALID, "s")), "--out", str(out), "--executor", "serial")
    assert r.returncode == 2 and "initial" in r.stderr, r.stderr
    assert (sorted(os.listdir(out)) == []) if existing else not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []
    fixed = cli("sweep", str(write_sweep(tmp_path, GRID, "s")), "--out", str(out), "--executor", "serial",
                "--no-report")  # fmt: skip
    assert fixed.returncode == 0, fixed.stderr


def test_a_second_invocation_on_the_same_folder_is_refused(tmp_path):
    out = tmp_path / "out"
    path = write_sweep(tmp_path, GRID, "s")
    first = start("sweep", str(path), "--out", str(out), "--executor", "serial", "--no-report",
                  env={io.FAULT_ENV: "sweep.locked:60"})  # fmt: skip
    try:
        wait_for(first, "fault point sweep.locked")
        second = cli("sweep", str(path), "--out", str(out), "--executor", "serial", "--no-report")
        assert second.returncode == 2 and "another blfrun process" in second.stderr, second.stderr
    finally:
        first.send_signal(signal.SIGINT)
        first.communicate(timeout=60)


# --- items 9, 14: workers -----------------------------------------------------------------------------------------


def test_workers_above_the_limit_are_refused_before_anything_starts(tmp_path, monkeypatch):
    limit = max_workers()
    assert 1 <= limit <= 64 and check_workers(None) <= limit and check_workers(limit) == limit
    for bad in (0, -3, limit + 1, 1000):
        with pytest.raises(BlfrunError, match="--workers"):
            make_executor("local", bad)
        with pytest.raises(BlfrunError, match="--workers"):
            LocalExecutor(bad)
    monkeypatch.setenv("BLFRUN_MAX_WORKERS", "3")
    assert max_workers() == 3 and check_workers(3) == 3
    r = cli("sweep", str(write_sweep(tmp_path, GRID)), "--out", str(tmp_path / "out"), "--workers", "1000")
    assert r.returncode == 2 and "--workers 1000 is more than the limit" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("sig", [pytest.param(signal.SIGKILL, marks=pytest.mark.slow), signal.SIGTERM],
                         ids=["SIGKILL", "SIGTERM"])  # fmt: skip
def test_pool_workers_do_not_outlive_a_killed_sweep(tmp_path, sig):
    out = tmp_path / "out"
    proc = start("sweep", str(write_sweep(tmp_path, GRID3, "s")), "--out", str(out), "--workers", "2",
                 env={io.FAULT_ENV: "sweep.run:120"})  # every run pauses in its worker  # fmt: skip
    try:
        wait_for(proc, "fault point sweep.run")
        workers = children(proc.pid)
        assert len(workers) >= 1
        proc.send_signal(sig)
        t0 = time.monotonic()
        while any(alive(p) for p in workers) and time.monotonic() - t0 < 10:
            time.sleep(0.1)
        assert not [p for p in workers if alive(p)], "worker processes outlived the sweep"
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    if sig == signal.SIGTERM:  # handled like Ctrl-C: finished runs kept, results.csv written, exit 130
        assert proc.returncode == 130 and "interrupted" in err, err
        table = pd.read_csv(out / "results.csv")
        assert "status" in table.columns and len(table) == 0


# --- item 13: Dask -------------------------------------------------------------------------------------------------


@pytest.fixture
def silent_server():
    """A TCP socket that accepts connections and never says anything."""
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(8)
    conns = []

    def accept() -> None:
        while True:
            try:
                conns.append(srv.accept()[0])
            except OSError:
                return

    threading.Thread(target=accept, daemon=True).start()
    yield f"tcp://127.0.0.1:{srv.getsockname()[1]}"
    srv.close()
    for c in conns:
        c.close()


@pytest.mark.slow
def test_a_dask_address_that_never_answers_times_out_with_exit_2(tmp_path, silent_server):
    pytest.importorskip("distributed")
    t0 = time.monotonic()
    r = cli("sweep", str(write_sweep(tmp_path, GRID)), "--out", str(tmp_path / "out"), "--executor", "dask",
            "--address", silent_server, env={"BLFRUN_DASK_TIMEOUT": "2"})  # fmt: skip
    assert r.returncode == 2 and "no Dask scheduler answered within 2 s" in r.stderr, r.stderr
    assert time.monotonic() - t0 < 60 and "Traceback" not in r.stderr
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("address", ["garbage", "tcp://127.0.0.1", "tcp://host:port"])
def test_a_garbage_dask_address_is_a_clear_error(address):
    pytest.importorskip("distributed")
    with pytest.raises(BlfrunError, match="is not a Dask scheduler address"):
        make_executor("dask", None, address)


# --- issue 12 item 8 ----------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_ctrl_c_during_the_report_says_interrupted_and_marks_the_old_report_stale(tmp_path):
    from blfrun.app.sweep.runner import STALE_MARK

    out = tmp_path / "out"
    first = cli("sweep", str(write_sweep(tmp_path, "[grid]\ncontroller.sigma = [0.0]\n", "s")), "--out", str(out),
                "--executor", "serial", "--worst", "0")  # fmt: skip
    assert first.returncode == 0 and STALE_MARK not in (out / "report.html").read_text()
    proc = start("sweep", str(write_sweep(tmp_path, GRID, "s")), "--out", str(out), "--executor", "serial",
                 env={io.FAULT_ENV: "sweep.report:60"})  # fmt: skip
    wait_for(proc, "fault point sweep.report")
    proc.send_signal(signal.SIGINT)
    stdout, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and "interrupted" in err, (stdout, err)
    assert "2 runs (1 executed, 1 resumed" in stdout and len(pd.read_csv(out / "results.csv")) == 2
    assert STALE_MARK in (out / "report.html").read_text()


# --- issue 27: the table on every way out --------------------------------------------------------------------------


@pytest.mark.slow
def test_sigterm_while_the_table_is_written_leaves_the_whole_new_table(tmp_path):
    """A SIGTERM at the end of a fresh sweep (while its table was written) left no results.csv: the table's writing
    now completes first (the signal deferred), then exit 130."""
    out = tmp_path / "out"
    proc = start("sweep", str(write_sweep(tmp_path, GRID3, "s")), "--out", str(out), "--executor", "serial",
                 "--no-report", env={io.FAULT_ENV: "sweep.table:4"})  # fmt: skip
    wait_for(proc, "fault point sweep.table")
    proc.send_signal(signal.SIGTERM)
    stdout, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and "interrupted: the finished runs are kept" in err, (stdout, err)
    assert len(pd.read_csv(out / "results.csv")) == 3 and "3 runs (3 executed, 0 resumed)" in stdout


@pytest.mark.slow  # signals to a process tree; the SIGINT variants stay fast
def test_sigterm_during_a_resume_writes_the_table(tmp_path):
    """A resume interrupted before its table was rewritten left none when the earlier invocation had none (it was
    stopped while writing it, or killed): an interrupt anywhere under the folder's lock writes the table."""
    out = tmp_path / "out"
    sweep = write_sweep(tmp_path, GRID3, "s")
    assert cli("sweep", str(sweep), "--out", str(out), "--executor", "serial", "--no-report").returncode == 0
    for name in ("results.csv", "results.parquet"):
        (out / name).unlink()
    proc = start("sweep", str(sweep), "--out", str(out), "--executor", "serial", "--no-report",
                 env={io.FAULT_ENV: "sweep.locked:60"})  # fmt: skip
    wait_for(proc, "fault point sweep.locked")
    proc.send_signal(signal.SIGTERM)
    stdout, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and "interrupted" in err, (stdout, err)
    assert pd.read_csv(out / "results.csv")["status"].tolist() == ["ok"] * 3
