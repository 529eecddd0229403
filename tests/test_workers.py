"""The figure workers (blfrun.output.workers): started ahead, they draw the same bytes as the calling process;
one that dies or fails leaves its figures to the caller; unused or orphaned workers end."""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from helpers import BLFRUN, processes_naming
from run_helpers import run_folder, short_run

from blfrun.output import workers
from blfrun.output.figures import FIGURES
from blfrun.output.run_report import render_report
from blfrun.output.workers import start_workers

#: the figures of a run without [[environment]] walls: every one but the contact figure
WALL_FREE_FIGURES = [name for name in FIGURES if name != "contact"]

pytestmark = pytest.mark.skipif(not hasattr(os, "fork"), reason="the workers are forked")


@pytest.fixture(scope="module")
def run():
    return short_run(3.0)


@pytest.fixture
def two(monkeypatch):
    monkeypatch.setenv("BLFRUN_REPORT_WORKERS", "2")
    yield
    workers.stop()


def _figures(folder):
    return {p.name: p.read_bytes() for p in sorted((folder / "figures").iterdir())}


def _pids():
    return [w.process.pid for w in workers._STARTED if w.process is not None]


def _gone(pid: int, timeout: float = 10.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            if os.waitpid(pid, os.WNOHANG)[0] == pid:
                return True
        except ChildProcessError:  # not our child (or reaped already): ask the kernel
            try:
                os.kill(pid, 0)
            except ProcessLookupError:
                return True
        time.sleep(0.05)
    return False


@pytest.mark.slow
def test_started_workers_draw_what_the_caller_draws(run, tmp_path, two, monkeypatch):
    serial, ahead = run_folder(tmp_path, run, "serial"), run_folder(tmp_path, run, "ahead")
    monkeypatch.setenv("BLFRUN_REPORT_WORKERS", "1")
    render_report(serial)
    monkeypatch.setenv("BLFRUN_REPORT_WORKERS", "2")
    assert start_workers() == 2
    drawn_here = []
    import blfrun.output.figures as figures

    original = figures.render_one
    monkeypatch.setattr(figures, "render_one", lambda *a, **k: drawn_here.append(a[1]) or original(*a, **k))
    render_report(ahead)
    assert workers.started() == 0  # used once
    assert drawn_here == []  # the workers drew every figure (they were forked before the patch)
    assert _figures(ahead) == _figures(serial)
    assert (ahead / "report.html").read_text() == (serial / "report.html").read_text()


@pytest.mark.slow
def test_a_killed_worker_leaves_its_figures_to_the_caller(run, tmp_path, two, monkeypatch):
    serial, ahead = run_folder(tmp_path, run, "serial"), run_folder(tmp_path, run, "ahead")
    monkeypatch.setenv("BLFRUN_REPORT_WORKERS", "1")
    render_report(serial)
    monkeypatch.setenv("BLFRUN_REPORT_WORKERS", "2")
    start_workers()
    (seed,) = _pids()
    os.kill(seed, signal.SIGKILL)  # the first worker (the second is its fork, or never forked)
    assert _gone(seed)
    render_report(ahead)
    assert _figures(ahead) == _figures(serial)


def test_a_figure_that_fails_in_a_worker_raises_in_the_caller(run, tmp_path, two, monkeypatch):
    folder = run_folder(tmp_path, run)

    def broken(rd, ax=None):
        raise RuntimeError("no ink")

    monkeypatch.setitem(FIGURES, "xi", dataclasses.replace(FIGURES["xi"], draw=broken))  # the workers inherit it
    start_workers()
    with pytest.raises(RuntimeError, match="no ink"):
        render_report(folder)
    assert workers.started() == 0


def test_stopped_workers_end(two):
    start_workers()
    pids = _pids()
    assert pids and workers.started() == 2
    workers.stop()  # still warming up: terminated, not left to finish its warm-up
    assert workers.started() == 0
    assert all(_gone(p, 2.0) for p in pids)


def _copies(seed: int) -> list[int]:
    return [int(p) for p in subprocess.run(["pgrep", "-P", str(seed)], capture_output=True, text=True).stdout.split()]


@pytest.mark.slow
@pytest.mark.parametrize("stuck", ["seed", "both"])
def test_a_stuck_worker_is_given_up_on(run, tmp_path, two, monkeypatch, stuck):
    """Workers that stop answering (SIGSTOP) cost the reply timeout, not a hang: the caller draws their figures,
    kills the seed, and exits normally."""
    serial, ahead = run_folder(tmp_path, run, "serial"), run_folder(tmp_path, run, "ahead")
    monkeypatch.setenv("BLFRUN_REPORT_WORKERS", "1")
    render_report(serial)
    monkeypatch.setenv("BLFRUN_REPORT_WORKERS", "2")
    monkeypatch.setattr(workers, "REPLY_TIMEOUT_S", 1.5)
    start_workers()
    (seed,) = _pids()
    end = time.monotonic() + 60
    while not _copies(seed) and time.monotonic() < end:  # warm: the copy is forked
        time.sleep(0.05)
    stopped = [seed] + (_copies(seed) if stuck == "both" else [])
    for p in stopped:
        os.kill(p, signal.SIGSTOP)
    try:
        t0 = time.monotonic()
        render_report(ahead)
        assert time.monotonic() - t0 < 60
        assert _figures(ahead) == _figures(serial)
        assert _gone(seed, 5.0)  # killed (SIGKILL ends a stopped process)
    finally:
        for p in stopped:
            try:
                os.kill(p, signal.SIGKILL)
            except ProcessLookupError:
                pass


@pytest.mark.slow  # a change of directory around the workers
def test_figures_go_to_the_folder_named_before_a_change_of_directory(run, tmp_path, two, monkeypatch):
    here, there = tmp_path / "a", tmp_path / "b"
    here.mkdir(), there.mkdir()
    run_folder(there, run, "run")
    monkeypatch.chdir(here)
    start_workers()  # forked in a/
    monkeypatch.chdir(there)
    render_report(Path("run"))
    assert len(list((there / "run" / "figures").glob("*.png"))) == len(WALL_FREE_FIGURES)
    assert not list(here.rglob("*.png"))


@pytest.mark.slow  # a killed process tree; the worker tests of one process stay fast
def test_workers_end_when_their_parent_dies(tmp_path):
    """A parent killed without a chance to stop them (SIGKILL): its workers see their pipes close and end."""
    script = textwrap.dedent(
        """
        import os, subprocess, time
        os.environ["BLFRUN_REPORT_WORKERS"] = "2"
        from blfrun.output import workers
        from blfrun.output.workers import start_workers
        start_workers()
        (seed,) = [w.process.pid for w in workers._STARTED if w.process is not None]
        end = time.monotonic() + 60
        copies = []
        while not copies and time.monotonic() < end:  # warm: the seed forks its copy
            time.sleep(0.05)
            copies = subprocess.run(["pgrep", "-P", str(seed)], capture_output=True, text=True).stdout.split()
        print(seed, *copies, flush=True)
        os.kill(os.getpid(), 9)
        """
    )
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    pids = [int(p) for p in out.stdout.split()]
    assert len(pids) == 2, out.stderr
    assert all(_gone(p, 30.0) for p in pids)


@pytest.mark.parametrize("taken", [False, pytest.param(True, marks=pytest.mark.slow)], ids=["published", "refused"])
def test_cli_simulate_leaves_no_worker_behind(tmp_path, taken):
    """`blfrun simulate` with its report, or refused its output folder (exit 2, workers still warming): no figure
    worker outlives it (they are forked from it, so they carry its command line)."""
    from helpers import ROOT

    out = tmp_path / f"run-{taken}"
    if taken:
        out.mkdir()
        (out / "notes.txt").write_text("mine")
    env = {**os.environ, "BLFRUN_REPORT_WORKERS": "2"}
    r = subprocess.run([*BLFRUN, "simulate", str(ROOT / "scenarios" / "paper.toml"),
                        "simulation.duration=0.5", "--out", str(out)], capture_output=True, text=True, env=env,
                       timeout=300)  # fmt: skip
    assert r.returncode == (2 if taken else 0), r.stderr
    assert processes_naming(str(out)) == []
    if taken:
        assert (out / "notes.txt").read_text() == "mine" and len(list(out.iterdir())) == 1
    else:
        assert (out / "report.html").is_file() and len(list((out / "figures").iterdir())) == len(WALL_FREE_FIGURES)


def _ignores_sigint(pid: int) -> bool:
    status = Path(f"/proc/{pid}/status").read_text()
    mask = int(next(line.split()[1] for line in status.splitlines() if line.startswith("SigIgn:")), 16)
    return bool(mask & (1 << (signal.SIGINT - 1)))


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="reads /proc")
@pytest.mark.parametrize("ignored", [False, True])
def test_workers_keep_an_ignored_sigint(two, ignored):
    """Ctrl-C ends a worker silently, except where the caller ignores it (a background job): then it ignores it too."""
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN if ignored else signal.default_int_handler)
    try:
        start_workers()
    finally:
        signal.signal(signal.SIGINT, previous)
    (seed,) = _pids()
    end = time.monotonic() + 60
    while not _copies(seed) and time.monotonic() < end:  # the seed has set its handlers and warmed up
        time.sleep(0.05)
    assert _ignores_sigint(seed) is ignored
    assert all(_ignores_sigint(c) is ignored for c in _copies(seed))
