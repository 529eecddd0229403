"""Helpers shared by the tests (importable as ``helpers``: tests/ is on pytest's pythonpath)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from blfrun.scenario.schema import Scenario, scenario_from_dict

ROOT = Path(__file__).resolve().parents[1]

#: the command a user runs: the console script of this interpreter's environment (pip install -e), else the module
BLFRUN = ([str(_script)] if (_script := Path(sys.executable).with_name("blfrun")).is_file()
          else [sys.executable, "-m", "blfrun.app.cli"])  # fmt: skip


def make_scenario(**sections) -> Scenario:
    """A scenario from the paper's defaults with whole sections (or top-level keys) replaced."""
    data: dict = {"name": "test", **sections}
    return scenario_from_dict(data, base_dir=ROOT / "scenarios")


def cli_in_process(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    """``blfrun *args`` run by :func:`blfrun.app.cli.main` in this process, with ``cwd`` as the working folder:
    its exit code, stdout and stderr as a ``CompletedProcess``.

    The code after the interpreter's start is the console script's (``blfrun.app.console.entry`` adds only the
    SIGTERM handler and the fast exit), without ~2 s of imports and numba's first load per call. For what a command
    says, returns and writes; what needs a process of its own (signals, hangs, start-up, process trees, a
    traceback printed by the interpreter) runs ``blfrun`` as one. An exception that escapes ``main`` — what the
    console script would print as a traceback — fails the test here.
    """
    import contextlib
    import io
    import os

    from blfrun.app import cli

    out, err = io.StringIO(), io.StringIO()
    state = dict(cli._state)
    here, argv = os.getcwd(), sys.argv
    sys.argv = ["blfrun", *args]  # what the run's provenance records as its command
    try:
        if cwd is not None:
            os.chdir(cwd)
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                cli.main(list(args))
                code = 0
            except SystemExit as e:  # as blfrun.app.cli.entry: sys.exit("message") prints it, status 1
                code = e.code if isinstance(e.code, int) else 0 if e.code is None else 1
                if not isinstance(e.code, int | None):
                    print(e.code, file=sys.stderr)
    finally:
        os.chdir(here)
        sys.argv = argv
        cli._state.clear()
        cli._state.update(state)
    return subprocess.CompletedProcess(["blfrun", *args], code, out.getvalue(), err.getvalue())


def example_plugin_marker(group: str, name: str):
    """Skip a test unless the example plugin (``examples/plugin``) is installed with ``name`` in ``group``."""
    import importlib.util

    import pytest

    from blfrun.core import plugins
    missing = importlib.util.find_spec("blfrun_example_plugin") is None or not any(
        e.name == name for e in plugins.entry_points().get(group, ()))  # fmt: skip
    return pytest.mark.skipif(missing, reason=f"the example plugin (with {group} {name!r}) is not installed: "
                              "pip install -e examples/plugin")  # fmt: skip


def processes_naming(text: str, within: float = 10.0) -> list[str]:
    """The pids of the processes whose command line holds ``text`` (figure workers carry their command's), other
    than this one, after waiting up to ``within`` seconds for them to end."""
    import os
    import time

    def found() -> list[str]:
        pids = subprocess.run(["pgrep", "-f", text], capture_output=True, text=True).stdout.split()
        return [p for p in pids if int(p) != os.getpid()]

    end = time.monotonic() + within
    while found() and time.monotonic() < end:
        time.sleep(0.05)
    return found()


def random_states(setup, rng, k: int = 100, t_max: float = 2.0) -> list:
    """``k`` (t, y) pairs around a set-up's initial state: mostly inside the loop's domain, some outside."""
    import numpy as np

    N = len(setup.y0)
    scale = np.r_[[0.05] * 2, [0.3] * 2, [0.01] * 2, [0.05] * 2, [0.3] * (N - 8)]
    return [(rng.uniform(0.0, t_max), setup.y0 + rng.normal(size=N) * scale) for _ in range(k)]


def assert_compiled_rhs_equals_numpy(setup, states, min_inside: int, rtol: float = 1e-11) -> None:
    """The compiled kernel's right-hand side of ``setup`` equals the numpy closed loop's (``ClosedLoop.rhs``) on
    ``states``: the same domain code everywhere, the same derivative to ``rtol`` where the state is inside, which
    at least ``min_inside`` of them are."""
    import numpy as np

    from blfrun.sim.compiled import kernels as compiled

    f = compiled.rhs_function(setup)
    a, b = np.zeros(len(setup.y0)), np.zeros(len(setup.y0))
    inside = 0
    for t, y in states:
        ca, cb = f(t, y, None, a), setup.loop.rhs(t, y, None, b)
        assert ca == cb, (t, ca, cb)
        if cb == 0:
            inside += 1
            np.testing.assert_allclose(a, b, rtol=rtol, atol=rtol * np.abs(b).max())
    assert inside >= min_inside, inside
