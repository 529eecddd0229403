"""blfrun.runtime.interrupts and blfrun.app.console: a Ctrl-C or SIGTERM is never lost, whoever swallows the exception
and
whenever it lands, with real signals sent to real processes."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap

import pytest
from helpers import ROOT

from blfrun.runtime import interrupts


def _python(code: str, cwd, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code), *args], cwd=cwd, capture_output=True,
                          text=True, timeout=120)  # fmt: skip


def _swallowed(sig: int) -> None:
    """Send ``sig`` to this process and swallow the KeyboardInterrupt, as pydantic-core does."""
    try:
        os.kill(os.getpid(), sig)  # (the handler runs at the next bytecode)
        for _ in range(1000):
            pass
    except KeyboardInterrupt:
        pass


def test_a_signal_under_handling_raises_and_is_remembered_after_being_swallowed():
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    for sig in (signal.SIGINT, signal.SIGTERM):
        with interrupts.handling():
            _swallowed(sig)
            assert interrupts.pending() == sig
            with pytest.raises(KeyboardInterrupt):
                interrupts.raise_if_pending()
        assert interrupts.pending() is None  # a new block starts clean
        interrupts.raise_if_pending()  # outside handling: nothing
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before


def test_nested_blocks_share_the_outermost_memory():
    with interrupts.handling():
        _swallowed(signal.SIGINT)  # before the inner block: seen inside it
        with interrupts.handling():
            assert interrupts.pending() == signal.SIGINT
        assert interrupts.pending() == signal.SIGINT
    with interrupts.handling():
        with interrupts.handling():
            _swallowed(signal.SIGTERM)  # inside the inner block: still remembered after it
        assert interrupts.pending() == signal.SIGTERM
    assert interrupts.pending() is None


def test_an_ignored_sigint_stays_ignored():
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        with interrupts.handling():
            assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
            os.kill(os.getpid(), signal.SIGINT)  # ignored: no exception, nothing remembered
            assert interrupts.pending() is None
    finally:
        signal.signal(signal.SIGINT, previous)


def test_deferred_records_signals_and_hands_them_to_the_installed_handlers_when_told():
    """interrupts.deferred (around compiled calls): a signal inside the block runs no raising handler; deliver()
    hands it to the handler installed before (KeyboardInterrupt, remembered under handling); the handlers are
    restored after the block, and a signal still recorded then is delivered at its end."""
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    with interrupts.handling():
        with interrupts.deferred() as deliver:
            os.kill(os.getpid(), signal.SIGTERM)
            for _ in range(1000):  # (the handler runs at the next bytecode: here it must not raise)
                pass
            assert interrupts.pending() is None
            with pytest.raises(KeyboardInterrupt):
                deliver()
            assert interrupts.pending() == signal.SIGTERM
            deliver()  # nothing left
        with pytest.raises(KeyboardInterrupt), interrupts.deferred():
            os.kill(os.getpid(), signal.SIGINT)
            for _ in range(1000):
                pass
        assert signal.getsignal(signal.SIGINT) is interrupts._handler
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before


# A real SIGINT sent to the process from inside pydantic's serializer callback (the barrier discriminator, called
# by every model_dump of a scenario when a barrier plugin is installed): pydantic-core turns the KeyboardInterrupt
# into a warning and returns, and before blfrun.runtime.interrupts the command went on and published the run (exit 0).
_SWALLOWED = """
import os, signal, sys
import blfrun.scenario.schema as S
CALLER, ARGS = sys.argv[1], sys.argv[2:]
if not S.barrier_plugins():
    sys.exit(77)
class Arming(tuple):  # BUILTIN_BARRIERS, read by the discriminator; sends SIGINT in the chosen caller's dump
    done = False
    def __contains__(self, item):
        f = sys._getframe(1)
        if (not Arming.done and f.f_back.f_code.co_name == "model_dump"
                and f.f_back.f_back.f_back.f_code.co_name == CALLER):
            Arming.done = True
            os.kill(os.getpid(), signal.SIGINT)
        return tuple.__contains__(self, item)
S.BUILTIN_BARRIERS = Arming(S.BUILTIN_BARRIERS)
from blfrun.app.cli import main
sys.argv = ["blfrun", *ARGS]
main()
"""


@pytest.mark.parametrize("caller", [pytest.param("scenario_hash", marks=pytest.mark.slow), "write_run"])
def test_a_ctrl_c_swallowed_by_pydantic_still_exits_130_and_publishes_nothing(tmp_path, caller):
    out = tmp_path / "run"
    p = _python(_SWALLOWED, ROOT, caller, "simulate", "scenarios/paper.toml", "--out", str(out), "--no-report")
    if p.returncode == 77:
        pytest.skip("the example plugin is not installed (no callable discriminator): pip install -e examples/plugin")
    assert p.returncode == 130, p.stderr
    assert "interrupted" in p.stderr and "Traceback" not in p.stderr
    assert not out.exists()
    assert [q.name for q in tmp_path.iterdir()] == []  # no temporary folder or lock left


def test_a_ctrl_c_swallowed_while_a_sweep_validates_stops_the_sweep_with_130(tmp_path):
    out = tmp_path / "sweep"
    p = _python(_SWALLOWED, ROOT, "scenario_hash", "sweep", "scenarios/paper.toml", "--grid",
                "controller.sigma=0.0,0.01,0.02,0.03,0.04,0.05,0.06,0.07", "--set", "simulation.duration=30",
                "--out", str(out), "--no-report", "--executor", "serial")  # fmt: skip
    if p.returncode == 77:
        pytest.skip("the example plugin is not installed (no callable discriminator): pip install -e examples/plugin")
    assert p.returncode == 130, p.stderr
    assert "interrupted: the finished runs are kept" in p.stderr and "Traceback" not in p.stderr
    assert "8 executed" not in p.stdout  # stopped, not run to the end


# A signal while the command line is still importing: typer (before any blfrun code runs: the console script's
# own handling) or pydantic (imported as the command is set up, before the command's own handlers)
_EARLY = """
import importlib.abc, os, signal, sys
SIG, MODULE, OUT = getattr(signal, sys.argv[1]), sys.argv[2], sys.argv[3]
class Signalling(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name == MODULE:
            sys.meta_path.remove(self)
            os.kill(os.getpid(), SIG)
        return None
sys.meta_path.insert(0, Signalling())
sys.argv = ["blfrun", "simulate", "scenarios/paper.toml", "--out", OUT, "--no-report", "--set",
            "simulation.duration=1"]
from blfrun.app.console import entry
entry()
"""


@pytest.mark.parametrize("module", ["typer", "pydantic"])
@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_a_signal_while_the_command_line_loads_is_exit_130_without_a_traceback(tmp_path, sig, module):
    out = tmp_path / "run"
    p = _python(_EARLY, ROOT, sig, module, str(out))
    assert p.returncode == 130, (p.returncode, p.stderr)
    assert p.stderr.startswith("interrupted") and "Traceback" not in p.stderr, p.stderr
    assert not out.exists()


def test_the_console_script_is_blfrun_console_entry():
    from importlib.metadata import entry_points

    (ep,) = [e for e in entry_points(group="console_scripts") if e.name == "blfrun"]
    assert ep.value == "blfrun.app.console:entry"


@pytest.mark.parametrize("fork", ["figure-workers", pytest.param("compile-ahead", marks=pytest.mark.slow)])
def test_a_ctrl_c_while_the_command_forks_stops_it_at_once(tmp_path, fork):
    """blfrun simulate forks its figure workers (with the report) and, on a first use (an empty numba cache), the
    process that compiles the theory's batch functions ahead (blfrun.app.warmup.compile_ahead). A Ctrl-C landing
    while either forked was handled in an after-fork hook (logging's), printed and dropped: the command ran on to
    its end (up to ~8 s on a first use) before exiting 130. It now stops at once. The signal is sent to the
    command's group, as a terminal's Ctrl-C, the moment its first child appears: that hit the window of
    compile_ahead's fork every time before the fix, the figure workers' (multiprocessing's) only now and then."""
    import time
    from pathlib import Path

    env = dict(os.environ)
    args = ["--out", str(tmp_path / "run")]
    if fork == "compile-ahead":  # --no-report: its only child is compile_ahead's
        env["NUMBA_CACHE_DIR"] = str(tmp_path / "cache")
        args.append("--no-report")
    else:
        env["BLFRUN_REPORT_WORKERS"] = "2"
    cmd = [sys.executable, "-c", "from blfrun.app.console import entry; entry()", "simulate", "scenarios/paper.toml",
           *args]  # fmt: skip
    p = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         start_new_session=True)  # fmt: skip
    children = Path(f"/proc/{p.pid}/task/{p.pid}/children")
    deadline = time.monotonic() + 120
    while p.poll() is None and time.monotonic() < deadline:
        try:
            if children.read_text().split():
                break
        except OSError:
            break
    sent = time.monotonic()
    os.killpg(p.pid, signal.SIGINT)
    out, err = p.communicate(timeout=120)
    assert p.returncode == 130, err
    assert time.monotonic() - sent < 5.0, "the command ran on after the Ctrl-C"
    assert "Exception ignored" not in err and "Traceback" not in err, err
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_in_a_deferred_block_is_acted_on_when_the_block_ends(sig):
    """`deferred` (around the sweep's table): the block runs to its end, then KeyboardInterrupt, remembered."""
    done = []
    with interrupts.handling():
        with pytest.raises(KeyboardInterrupt):
            with interrupts.deferred():
                os.kill(os.getpid(), sig)
                for _ in range(1000):
                    pass
                done.append(True)
        assert done == [True] and interrupts.pending() == sig
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


# --- a signal during a long compiled integration ----------------------------------------------------------------------
# 40,000 s of the paper: ~30 s in the compiled kernel on an idle core. Before the kernel ran in chunks, a signal
# was acted on only when the kernel returned, and then the process crashed: the Python handler ran inside numba's
# boxing of the kernel's result tuple (numba.core.serialize._numba_unpickle) and raised there, which numba does not
# check: a NULL in the tuple, a segmentation fault (-11) when it was unpacked (a SystemError when less unlucky).
_LONG_PAPER = ["simulation.duration=40000", "simulation.output_dt=1"]
# The signal is sent when the run reports progress (between the kernel's chunks), or at the latest this many
# seconds after the start: the old kernel reported none, and at this time it was integrating still.
_FALLBACK_SECONDS = 20.0


def _signal_when(proc: subprocess.Popen, stream, marker: str, sig: int) -> tuple[float, bool, str]:
    """Read ``stream`` (a pipe or a pty of ``proc``) on a thread until ``marker`` appears (or the fallback time
    passes), send ``sig`` to ``proc``, wait for it; (seconds from the signal to the exit, whether the marker was
    seen before the signal, everything read)."""
    import threading
    import time

    seen = threading.Event()
    chunks: list[str] = []

    def read() -> None:
        while True:
            try:
                data = os.read(stream, 4096) if isinstance(stream, int) else stream.read1(4096)
            except OSError:  # a pty whose other end closed
                break
            if not data:
                break
            chunks.append(data.decode(errors="replace"))
            if marker in "".join(chunks):
                seen.set()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    seen.wait(_FALLBACK_SECONDS)
    marked = seen.is_set()
    if proc.poll() is not None:
        reader.join(timeout=10)
        raise AssertionError(f"the run ended (exit {proc.returncode}) before the signal: {''.join(chunks)[-2000:]}")
    sent = time.monotonic()
    proc.send_signal(sig)
    proc.wait(timeout=300)
    elapsed = time.monotonic() - sent
    reader.join(timeout=10)
    print(f"signal {sig} -> exit {proc.returncode} in {elapsed:.2f} s")  # (pytest -s: the measured time)
    return elapsed, marked, "".join(chunks)


@pytest.mark.slow
@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_a_signal_during_a_long_compiled_simulate_exits_130_promptly(tmp_path, sig):
    """``blfrun simulate`` (stderr on a terminal, so that the progress line shows) gets the signal while the kernel
    integrates: exit 130 within seconds, one line, nothing written (not a segfault ~30 s later)."""
    import pty

    out = tmp_path / "run"
    master, slave = pty.openpty()
    cmd = [sys.executable, "-c", "from blfrun.app.console import entry; entry()", "simulate", "scenarios/paper.toml",
           "--out", str(out), "--no-report", *(a for kv in _LONG_PAPER for a in ("--set", kv))]  # fmt: skip
    proc = subprocess.Popen(cmd, cwd=ROOT, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=slave)
    os.close(slave)
    try:
        elapsed, marked, err = _signal_when(proc, master, "simulating paper [", getattr(signal, sig))
    finally:
        os.close(master)
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, (proc.returncode, err[-2000:])
    assert marked, "the signal was sent before the integration reported progress"
    assert elapsed < 10.0, f"{elapsed:.1f} s from the signal to the exit"
    assert "interrupted" in err and "Traceback" not in err, err[-2000:]
    assert not out.exists() and [p.name for p in tmp_path.iterdir()] == []  # nothing written, nothing left


_LIBRARY = """
import signal, sys, time
import blfrun
if sys.argv[1] == "SIGTERM":  # a library user's own handler that raises, as Python's SIGINT handler does
    signal.signal(signal.SIGTERM, signal.default_int_handler)
overrides = {k: float(v) for k, v in (kv.split("=") for kv in sys.argv[2:])}
s = blfrun.load_scenario("scenarios/paper.toml", overrides=overrides)
def progress(fraction):
    sys.stderr.write(f"integrating {fraction:.6f}\\n")
    sys.stderr.flush()
try:
    blfrun.simulate(s, progress=progress)
except KeyboardInterrupt:
    sys.stderr.write("KeyboardInterrupt\\n")
    sys.exit(42)
sys.exit(0)
"""


@pytest.mark.slow
@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_a_signal_during_a_long_compiled_library_simulate_raises_keyboardinterrupt(sig):
    """``blfrun.simulate`` in a child process: the signal (SIGINT; SIGTERM with a handler that raises, as Python's
    SIGINT handler does) raises ``KeyboardInterrupt`` from the call within seconds, not a crash."""
    proc = subprocess.Popen([sys.executable, "-c", _LIBRARY, sig, *_LONG_PAPER], cwd=ROOT, stdin=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)  # fmt: skip
    try:
        elapsed, marked, err = _signal_when(proc, proc.stderr, "integrating", getattr(signal, sig))
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 42, (proc.returncode, err[-2000:])
    assert marked, "the signal was sent before the integration reported progress"
    assert elapsed < 10.0, f"{elapsed:.1f} s from the signal to the exit"
    assert err.rstrip().endswith("KeyboardInterrupt") and "Traceback" not in err and "SystemError" not in err, err
