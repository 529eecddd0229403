"""Ctrl-C and SIGTERM that cannot be lost: while :func:`handling` is active, either signal raises
``KeyboardInterrupt`` in the main thread *and* is remembered.

The memory is what makes an interruption stick. Code blfrun calls may swallow a ``KeyboardInterrupt``:
pydantic-core turns one raised inside a serializer callback (the barrier discriminator of ``model_dump``) into a
warning and carries on. :func:`raise_if_pending` raises it again; the points that make work visible call it (the
folder swap of :func:`blfrun.core.files.replace_folder`, the sweep's loop, the end of every command), so an interrupted
command neither publishes nor reports success. Outside :func:`handling` (library use) nothing is remembered and
:func:`raise_if_pending` does nothing.

While compiled code runs, a Python signal handler must not raise: CPython runs it at the next Python instruction,
and when that is inside numba's conversion of a compiled function's results (which calls
``numba.core.serialize._numba_unpickle``, Python, for every array it returns), the exception is not checked for and
the result tuple keeps a NULL item — a ``SystemError``, or a segmentation fault when the tuple is unpacked.
:func:`deferred` makes the handlers record the signal for the duration of such code and hands it to them at the
points where the caller says Python may raise (between the chunks of a compiled integration).

A SIGINT that the process inherited as ignored (``nohup``, a background job of a non-interactive shell) stays
ignored, and so does an ignored SIGTERM.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Callable, Iterator
from typing import Any

__all__ = ["handling", "pending", "raise_if_pending", "raised_by_code", "held", "deferred", "defaults_in_child"]

_SIGNALS = (signal.SIGINT, signal.SIGTERM)

_pending: list[int] = []  # the signals received while handling (a list: no `global` rebinding in the handler)


def _handler(signum: int, frame: Any) -> None:
    _pending.append(signum)
    raise KeyboardInterrupt(f"signal {signum}")


def pending() -> int | None:
    """The first signal received under :func:`handling` and not yet cleared, or None."""
    return _pending[0] if _pending else None


def raise_if_pending() -> None:
    """Raise ``KeyboardInterrupt`` when a signal was received under :func:`handling` (swallowed or not)."""
    if _pending:
        raise KeyboardInterrupt(f"signal {_pending[0]} (received earlier)")


_depth: list[int] = [0]  # how many handling() blocks are open


def raised_by_code() -> bool:
    """Whether a ``KeyboardInterrupt`` being handled now was raised by code (a plugin's ``raise``), not by a
    signal: known only under :func:`handling`, where every SIGINT and SIGTERM is remembered (False elsewhere)."""
    return bool(_depth[0]) and not _pending


def _install(handler: Callable[[int, Any], None], replace: Callable[[int, Any], bool]) -> dict[int, Any]:
    """Set ``handler`` for the signals whose current handler ``replace(sig, current)`` accepts; the previous ones."""
    previous = {}
    for sig in _SIGNALS:
        if replace(sig, signal.getsignal(sig)):
            previous[sig] = signal.signal(sig, handler)
    return previous


def _restore(previous: dict[int, Any]) -> None:
    for sig, handler in previous.items():
        signal.signal(sig, handler)


@contextlib.contextmanager
def handling() -> Iterator[None]:
    """SIGINT and SIGTERM raise ``KeyboardInterrupt`` and are remembered for the block (main thread only: a
    signal handler can only be set there; elsewhere the block runs unchanged). Blocks nest: the memory is the
    outermost block's (a signal received in an inner block is still remembered after it, one received before
    it is seen inside), cleared when the outermost block is entered and left, so a command started again starts
    clean; the previous handlers are restored on exit."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    if _depth[0] == 0:
        _pending.clear()
    _depth[0] += 1
    # SIGINT: only Python's own handler is replaced (SIG_IGN or an embedding application's stays)
    previous = _install(_handler, lambda sig, current: current is signal.default_int_handler or current is _handler
                        if sig == signal.SIGINT else current is not signal.SIG_IGN)  # fmt: skip
    try:
        yield
    finally:
        _restore(previous)
        _depth[0] -= 1
        if _depth[0] == 0:
            _pending.clear()


@contextlib.contextmanager
def held() -> Iterator[set]:
    """Ctrl-C and SIGTERM held back (blocked) for the block: put around a fork. A signal landing in a fork is
    otherwise handled in an after-fork hook (logging's), where Python prints the ``KeyboardInterrupt`` and drops
    it, and the command runs on. Yields the mask before the block, for the forked process to restore with
    :func:`defaults_in_child`; a signal held meanwhile is raised when the block ends."""
    can = hasattr(signal, "pthread_sigmask")
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, _SIGNALS) if can else set()
    try:
        yield mask
    finally:
        if can:
            signal.pthread_sigmask(signal.SIG_SETMASK, mask)


@contextlib.contextmanager
def deferred() -> Iterator[Callable[[], None]]:
    """SIGINT and SIGTERM recorded, not handled, for the block: put around calls of compiled code (see the
    module docstring) and around a short write that must complete (a sweep's results table). Needs no signal
    mask, which another thread (a pool's, a Dask client's) would not share.

    Yields ``deliver``, which calls the handler that was installed for each signal recorded so far
    (``KeyboardInterrupt`` under :func:`handling`, and Python's default SIGINT handler, raise from it): call it
    where an exception may be raised. Signals still recorded when the block ends are delivered then, after the
    handlers are restored. A signal whose disposition is the default action (SIGTERM in a library process: the
    process ends) or ignored is left alone, and so is every signal outside the main thread (no handler can be set
    there, and the main thread's handlers do not run in this thread's compiled code).

    Yields
    ------
    callable
        ``deliver()``: hand the recorded signals to their handlers, in the order received.
    """
    received: list[tuple[int, Any]] = []
    previous: dict[int, Callable[[int, Any], Any]] = {}

    def record(signum: int, frame: Any) -> None:
        received.append((signum, frame))

    def deliver() -> None:
        while received:
            signum, frame = received.pop(0)
            previous[signum](signum, frame)

    if threading.current_thread() is threading.main_thread():
        for sig in _SIGNALS:
            current = signal.getsignal(sig)
            if callable(current):
                previous[sig] = current
                signal.signal(sig, record)
    try:
        yield deliver
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        deliver()


def defaults_in_child(mask: set) -> None:
    """In a process forked under :func:`held`: SIGINT and SIGTERM to their default action (the caller's handlers
    are not this process's; an ignored one stays ignored), then the caller's mask back."""
    for sig in _SIGNALS:
        if signal.getsignal(sig) is not signal.SIG_IGN:
            signal.signal(sig, signal.SIG_DFL)
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)
