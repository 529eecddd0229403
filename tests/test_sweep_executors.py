"""Executors: isolated runs on the local pool, a dying worker, Ctrl-C, progress, and Dask = local."""

from __future__ import annotations

import io
import os
import subprocess
import sys
import threading
import time

import pandas as pd
import pytest
from fault_helpers import cli, start
from helpers import BLFRUN
from sweep_helpers import HEADER, comparable, write_sweep

from blfrun.app.sweep import run_sweep
from blfrun.app.sweep.executors import LocalExecutor, Progress, SerialExecutor, Task, execute, make_executor, run_tasks
from blfrun.app.sweep.spec import load_sweep
from blfrun.app.sweep.store import ResultStore, run_key
from blfrun.core.errors import BlfrunError

# run 0: ok; run 1: crosses the barrier (no saturation under a 12 N step); run 2: raises inside simulate (see
# `raising_runner`); run 3: ok again — the sweep goes on after both
MIXED = """
force = { kind = "step", time = 0.2, amplitude = [0.0, 12.0] }
[[zip]]
reference.saturation = ["hard", "none", "hard", "soft"]
controller.sigma = [0.01, 0.01, 0.5, 0.01]
"""


def raising_runner(task: Task):
    """:func:`execute` with a post-processing (``run_from_raw``, the simulation's last stage on every path) that
    raises inside the worker for σ = 0.5 (a bug in a run)."""
    import blfrun.results.simulate as simulation

    real = simulation.run_from_raw

    def run_from_raw(setup, *a, **k):
        if setup.loop.params.sigma == 0.5:
            raise RuntimeError("boom inside simulate")
        return real(setup, *a, **k)

    simulation.run_from_raw = run_from_raw
    try:
        return execute(task)
    finally:
        simulation.run_from_raw = real


def _mixed(tmp_path):
    # the [set] table of the header is still open: the first line of MIXED extends it
    return write_sweep(tmp_path, MIXED, header=HEADER.replace("duration = 1.0", "duration = 3.0"))


def test_a_failing_run_does_not_stop_the_others_and_is_recorded_on_its_row(tmp_path):
    res = run_sweep(_mixed(tmp_path), tmp_path / "out", "local", workers=2, report=False, progress=False,
                    runner=raising_runner)  # fmt: skip
    df = res.table
    assert df["status"].tolist()[:3] == ["ok", "barrier-crossed", "error"]
    assert df["status"].iat[3] != "error"
    assert df["event_coordinate"].iat[1] == 2 and 0.2 < df["event_time"].iat[1] < 3.0
    assert df["message"].iat[2] == "RuntimeError: boom inside simulate"
    rec = ResultStore(res.out_dir).load(df["key"].iat[2])
    assert "Traceback" in rec["error"]["traceback"] and "boom inside simulate" in rec["error"]["traceback"]
    assert res.outcome.statuses["error"] == 1 and res.outcome.executed == 4


def test_error_rows_are_retried_by_the_next_invocation(tmp_path):
    path = _mixed(tmp_path)
    run_sweep(path, tmp_path / "out", "serial", report=False, progress=False, runner=raising_runner)
    again = run_sweep(path, tmp_path / "out", "serial", report=False, progress=False)
    assert again.outcome.executed == 1 and again.table["status"].iat[2] != "error"  # fixed: it runs now


def crash_on_sigma(task: Task):
    """A runner whose worker process dies on the run with σ = 0.5 (as a segfault in compiled code would)."""
    if task.scenario.controller.sigma == 0.5:
        os._exit(3)
    return execute(task)


def test_a_worker_that_dies_costs_only_its_own_run(tmp_path):
    path = write_sweep(tmp_path, "[grid]\ncontroller.sigma = [0.0, 0.5, 0.01, 0.02, 0.03]\n")
    res = run_sweep(path, tmp_path / "out", "local", workers=2, report=False, progress=False, runner=crash_on_sigma)
    status = res.table.set_index("controller.sigma")["status"]
    assert status[0.5] == "error" and "worker" in res.table.set_index("controller.sigma")["message"][0.5]
    assert (status.drop(0.5) == "ok").all()
    assert res.outcome.worker_restarts >= 1


class _StopAfter:
    def __init__(self, n: int) -> None:
        self.n, self.saved = n, []

    def __call__(self, record, series):
        self.saved.append(record["key"])
        if len(self.saved) >= self.n:
            raise KeyboardInterrupt


def _tasks(tmp_path, n: int) -> list[Task]:
    sw = load_sweep(
        write_sweep(tmp_path, "[grid]\ncontroller.sigma = [" + ", ".join(f"0.0{i}" for i in range(n)) + "]")
    )
    return [Task(run_key(r.scenario), r.scenario, False, False) for r in sw.runs()]


def test_ctrl_c_stops_the_pool_and_keeps_the_finished_runs(tmp_path):
    tasks = _tasks(tmp_path, 8)
    ex = LocalExecutor(2)
    save = _StopAfter(2)
    out = run_tasks(tasks, ex, save)
    # the 2nd save was interrupted; runs that had finished by then are still offered to save (each raises again
    # here), so how many were offered depends on the timing
    assert out.interrupted and out.executed == 1 and len(save.saved) >= 2
    assert ex._pool is None  # the workers are gone


def interrupt_third(task: Task):
    if task.scenario.controller.sigma == 0.02:
        raise KeyboardInterrupt
    return execute(task)


def test_an_interrupted_sweep_keeps_its_rows_and_resumes(tmp_path):
    path = write_sweep(tmp_path, "[grid]\ncontroller.sigma = [0.0, 0.01, 0.02, 0.03]\n")
    res = run_sweep(path, tmp_path / "out", "serial", report=False, progress=False, runner=interrupt_third)
    assert res.outcome.interrupted and res.report is None
    assert pd.read_csv(res.out_dir / "results.csv")["controller.sigma"].tolist() == [0.0, 0.01]
    done = run_sweep(path, tmp_path / "out", "serial", report=False, progress=False)
    assert done.outcome.executed == 2 and done.skipped == 2 and len(done.table) == 4


def test_progress_shows_counts_rate_and_eta():
    """The bar counted barrier-crossed and infeasible-start runs as "failed" where they were the study's expected
    outcome: it counts statuses, and the runs whose required checks were not as expected."""
    buf = io.StringIO()
    p = Progress(10, "sweep x", skipped=2, stream=buf, interval=0.0)
    for s, expected in (("ok", True), ("barrier-crossed", True), ("error", False)):
        p.update(s, expected)
    line = p.line()
    assert "5/10 (2 resumed)" in line and "ok 1 · barrier-crossed 1 · error 1" in line and "ETA" in line
    assert "not as expected 1" in line and "failed" not in line
    p.close()
    assert buf.getvalue().count("\n") >= 3


def test_executor_choice_errors():
    with pytest.raises(BlfrunError, match="--address needs --executor dask"):
        make_executor("local", address="tcp://x:1")
    with pytest.raises(BlfrunError, match="local or dask"):
        make_executor("slurm")
    with pytest.raises(BlfrunError, match="at least 1"):
        make_executor("local", workers=0)
    assert isinstance(make_executor("serial"), SerialExecutor)


def test_dask_missing_gives_a_clear_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)
    with pytest.raises(BlfrunError, match=r"pip install 'blfrun\[dask\]'"):
        make_executor("dask")


def test_dask_local_cluster_gives_the_same_table_as_the_local_pool(tmp_path):
    pytest.importorskip("distributed")
    path = write_sweep(tmp_path, """
[grid]
controller.barrier = ["time-varying", "constant"]
reference.saturation = ["soft", "none"]
""")  # fmt: skip
    local = run_sweep(path, tmp_path / "local", "local", workers=2, report=False, progress=False)
    dask = run_sweep(path, tmp_path / "dask", "dask", workers=2, report=False, progress=False, dask_processes=False)
    assert dask.outcome.executed == 4
    pd.testing.assert_frame_equal(comparable(local.table), comparable(dask.table))


def sleepy(items):
    time.sleep(60)
    return items


def test_an_interrupt_inside_the_executor_does_not_wait_for_running_work():
    ex = LocalExecutor(1)
    t0 = time.monotonic()
    with pytest.raises(KeyboardInterrupt), ex:
        ex.submit(sleepy, [1])
        time.sleep(1.0)  # the worker is asleep in its task
        raise KeyboardInterrupt
    assert time.monotonic() - t0 < 15 and ex._pool is None


@pytest.mark.parametrize("address", ["tls://127.0.0.1:47111", "ucx://127.0.0.1:1"])
def test_a_dask_address_of_another_scheme_is_bad_input(tmp_path, address):
    """tls:// and ucx:// were exit 3, TypeError (TLS needs an ssl_context): refused before connecting."""
    import subprocess

    pytest.importorskip("distributed")
    sweep = write_sweep(tmp_path, "[grid]\ncontroller.sigma = [0.0, 0.01]\n")
    r = subprocess.run([*BLFRUN, "sweep", str(sweep), "--out", str(tmp_path / "out"),
                        "--executor", "dask", "--address", address], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert f"--address '{address}': only tcp://host:port scheduler addresses are supported" in r.stderr, r.stderr
    assert not (tmp_path / "out").exists()


# --- a real Dask scheduler and workers, as processes (issue 27) ----------------------------------------------------


def _dask_process(*args: str) -> tuple[subprocess.Popen, str]:
    """``python -m distributed.cli.<args>`` in the background, and the scheduler address it logs."""
    proc = subprocess.Popen([sys.executable, "-m", *args], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True)  # fmt: skip
    t0, seen = time.monotonic(), []
    while time.monotonic() - t0 < 120:
        line = proc.stderr.readline()
        seen.append(line)
        if "Scheduler at:" in line or "Registered to:" in line:
            threading.Thread(target=proc.stderr.read, daemon=True).start()  # keep its pipe drained
            return proc, line.split()[-1]
        if not line and proc.poll() is not None:
            break
    proc.kill()
    raise AssertionError(f"{args}: {''.join(seen)}")


@pytest.fixture
def scheduler():
    """A Dask scheduler process on a free port (no worker): (process, address)."""
    pytest.importorskip("distributed")
    proc, address = _dask_process("distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port", "0",
                                  "--no-dashboard")  # fmt: skip
    yield proc, address
    if proc.poll() is None:
        proc.kill()
    proc.wait()


def _error_lines(stderr: str) -> list[str]:
    """stderr without the progress lines: what blfrun said."""
    return [ln for ln in stderr.splitlines() if ln.strip() and not ln.startswith("sweep ")]


@pytest.mark.slow
def test_a_scheduler_without_workers_times_out_with_one_line(tmp_path, scheduler):
    """Issue 27: a scheduler with no workers waited forever in silence. Now a line says it waits, and after
    $BLFRUN_DASK_WORKER_TIMEOUT the sweep stops, exit 2, one error line, the (empty) table written."""
    _, address = scheduler
    t0 = time.monotonic()
    r = cli("sweep", str(write_sweep(tmp_path, "[grid]\ncontroller.sigma = [0.0, 0.01]\n")), "--out",
            str(tmp_path / "out"), "--executor", "dask", "--address", address,
            env={"BLFRUN_DASK_WORKER_TIMEOUT": "3"})  # fmt: skip
    lines = _error_lines(r.stderr)
    assert r.returncode == 2 and time.monotonic() - t0 < 90, r.stderr
    assert "Traceback" not in r.stderr and len(lines) == 2, r.stderr
    assert f"the Dask scheduler at {address} has no worker yet; waiting up to 3 s" in lines[0], lines
    assert lines[1].startswith("error: sweep tiny stopped: ") and "has had no worker for 3 s" in lines[1], lines
    assert "run the same command again to resume" in lines[1]
    assert len(pd.read_csv(tmp_path / "out" / "results.csv")) == 0  # loads: the header


@pytest.mark.slow
def test_a_scheduler_killed_mid_sweep_stops_with_one_line_the_table_written_and_resumable(tmp_path, scheduler):
    """Issue 27: the scheduler killed mid-sweep was exit 3, two distributed tracebacks, FuturesCancelledError and
    no results.csv. Now: exit 2, one line, the table of the finished runs, and the same sweep resumes."""
    sched, address = scheduler
    worker, _ = _dask_process("distributed.cli.dask_worker", address, "--nthreads", "1", "--no-nanny",
                              "--no-dashboard")  # fmt: skip
    out = tmp_path / "out"
    path = write_sweep(tmp_path, "[random]\nn = 400\nseed = 3\ncontroller.sigma = { low = 1e-4, high = 0.1 }\n")
    try:
        proc = start("sweep", str(path), "--out", str(out), "--executor", "dask", "--address", address, "--no-report")
        t0 = time.monotonic()
        while len(list((out / "records").glob("part-*.jsonl"))) < 3 and time.monotonic() - t0 < 180:
            assert proc.poll() is None, proc.communicate()
            time.sleep(0.2)
        sched.kill()
        _, err = proc.communicate(timeout=180)
    finally:
        worker.kill()
        worker.wait()
    lines = _error_lines(err)
    assert proc.returncode == 2 and "Traceback" not in err and len(lines) == 1, err
    assert lines[0].startswith(f"error: sweep tiny stopped: the Dask scheduler at {address} was lost"), lines
    table = pd.read_csv(out / "results.csv")
    recorded = sum(len(p.read_text().splitlines()) for p in (out / "records").glob("part-*.jsonl"))
    assert 3 <= len(table) == recorded < 400 and (table["status"] == "ok").all()
    assert f"the {len(table)} finished runs are kept" in lines[0]
    done = run_sweep(path, out, "local", workers=2, report=False, progress=False)
    assert done.skipped == len(table) and done.outcome.executed == 400 - len(table) and len(done.table) == 400
