"""The figure workers (blfrun.report.workers): started ahead, they draw the same bytes as the calling process;
one that dies or fails leaves its figures to the caller; unused or orphaned workers end."""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest
from run_helpers import run_folder, short_run

from blfrun.report import render_report, workers
from blfrun.report.figures import FIGURES, start_workers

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


def test_started_workers_draw_what_the_caller_draws(run, tmp_path, two, monkeypatch):
    serial, ahead = run_folder(tmp_path, run, "serial"), run_folder(tmp_path, run, "ahead")
    monkeypatch.setenv("BLFRUN_REPORT_WORKERS", "1")
    render_report(serial)
    monkeypatch.setenv("BLFRUN_REPORT_WORKERS", "2")
    assert start_workers() == 2
    drawn_here = []
    import blfrun.report.figures as figures

    original = figures.render_one
    monkeypatch.setattr(figures, "render_one", lambda *a, **k: drawn_here.append(a[1]) or original(*a, **k))
    render_report(ahead)
    assert workers.started() == 0  # used once
    assert drawn_here == []  # the workers drew every figure (they were forked before the patch)
    assert _figures(ahead) == _figures(serial)
    assert (ahead / "report.html").read_text() == (serial / "report.html").read_text()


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
    workers.stop()
    assert workers.started() == 0
    assert all(_gone(p) for p in pids)


def test_workers_end_when_their_parent_dies(tmp_path):
    """A parent killed without a chance to stop them (SIGKILL): its workers see their pipes close and end."""
    script = textwrap.dedent(
        """
        import os, subprocess, time
        os.environ["BLFRUN_REPORT_WORKERS"] = "2"
        from blfrun.report import workers
        from blfrun.report.figures import start_workers
        start_workers()
        (seed,) = [w.process.pid for w in workers._STARTED if w.process is not None]
        time.sleep(4.0)  # warm by now: the seed has forked its copy
        copies = subprocess.run(["pgrep", "-P", str(seed)], capture_output=True, text=True).stdout.split()
        print(seed, *copies, flush=True)
        os.kill(os.getpid(), 9)
        """
    )
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    pids = [int(p) for p in out.stdout.split()]
    assert len(pids) == 2, out.stderr
    assert all(_gone(p, 30.0) for p in pids)


def _processes_naming(text: str) -> list[str]:
    found = subprocess.run(["pgrep", "-f", text], capture_output=True, text=True).stdout.split()
    return [p for p in found if int(p) != os.getpid()]


@pytest.mark.parametrize("taken", [False, True], ids=["published", "refused"])
def test_cli_simulate_leaves_no_worker_behind(tmp_path, taken):
    """`blfrun simulate` with its report, or refused its output folder (exit 2, workers still warming): no figure
    worker outlives it (they are forked from it, so they carry its command line)."""
    from helpers import ROOT

    out = tmp_path / f"run-{taken}"
    if taken:
        out.mkdir()
        (out / "notes.txt").write_text("mine")
    env = {**os.environ, "BLFRUN_REPORT_WORKERS": "2"}
    r = subprocess.run([sys.executable, "-m", "blfrun.cli", "simulate", str(ROOT / "scenarios" / "paper.toml"),
                        "simulation.duration=0.5", "--out", str(out)], capture_output=True, text=True, env=env,
                       timeout=300)  # fmt: skip
    assert r.returncode == (2 if taken else 0), r.stderr
    end = time.monotonic() + 10.0
    while _processes_naming(str(out)) and time.monotonic() < end:
        time.sleep(0.05)
    assert _processes_naming(str(out)) == []
    if taken:
        assert (out / "notes.txt").read_text() == "mine" and len(list(out.iterdir())) == 1
    else:
        assert (out / "report.html").is_file() and len(list((out / "figures").iterdir())) == len(FIGURES)
