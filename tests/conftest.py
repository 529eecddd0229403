"""Shared fixtures, and the signal state the tests model."""

from __future__ import annotations

import os
import signal

import pytest
from helpers import ROOT

import blfrun
from blfrun.scenario.schema import Scenario

# The Ctrl-C tests model a user at a terminal: SIGINT raises KeyboardInterrupt. A suite started with SIGINT ignored
# (a background job of a non-interactive shell: `bash -c 'pytest' &`) would pass that on to every blfrun it starts,
# which then rightly keeps it ignored (blfrun.runtime.interrupts), and every real-SIGINT test would fail. (A handler,
# unlike
# SIG_IGN, is not inherited across exec: the processes the tests start get the default, as from a terminal.)
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

# The blfrun processes the tests start (~150) import blfrun's ~170 modules each; with PYTHONDONTWRITEBYTECODE set
# (some sandboxes and CI images set it) every one of them compiled those sources again (~0.25 s a process). A
# user's environment writes bytecode; so do the processes of the suite, into the checkout's __pycache__ folders.
os.environ.pop("PYTHONDONTWRITEBYTECODE", None)


def _kernels_cached() -> bool:
    """Whether numba's cache holds the two kernels (their index files, where numba keeps them)."""
    from pathlib import Path

    import numba

    package = Path(blfrun.__file__).resolve().parent
    root = Path(numba.config.CACHE_DIR) if numba.config.CACHE_DIR else package / "sim" / "__pycache__"
    # the integrators bound to each kernel's right-hand side: what a run of each compiles last
    return all(any(root.rglob(f"integrate.dopri5_steps_{kernel}-*.nbi")) for kernel in ("twolink", "chain"))


def pytest_sessionstart(session: pytest.Session) -> None:
    """With an empty numba cache, on the xdist controller before its workers start: compile the kernels once, the
    two-link's and the chain's in two processes at once (tests/precompile.py), instead of in every worker."""
    import subprocess
    import sys
    import time

    config = session.config
    if hasattr(config, "workerinput") or not getattr(config.option, "numprocesses", None) or _kernels_cached():
        return
    t0 = time.perf_counter()
    script = str(ROOT / "tests" / "precompile.py")
    procs = [subprocess.Popen([sys.executable, script, part], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
             for part in ("twolink", "chain")]  # fmt: skip
    for p in procs:
        try:
            p.wait(timeout=600)
        except subprocess.TimeoutExpired:
            p.kill()
    reporter = config.pluginmanager.get_plugin("terminalreporter")
    if reporter is not None:
        reporter.write_line(f"blfrun: compiled the kernels into numba's cache in {time.perf_counter() - t0:.0f} s "
                            "(tests/precompile.py)")  # fmt: skip


@pytest.fixture
def paper() -> Scenario:
    """The shipped paper scenario."""
    return blfrun.load_scenario(ROOT / "scenarios" / "paper.toml")
