"""The processes that draw a report's figures, startable before the run they will draw exists.

Contract
--------
* What the workers do is a :class:`Drawing` (:mod:`blfrun.report.figures` defines the report's, and starts them
  through :func:`~blfrun.report.figures.start_workers`; this module imports nothing of the figures).
* :func:`start` forks ``n`` workers (the fork start method): the first runs ``warm`` (for the report: matplotlib,
  the fonts, the mathtext grammar, the legend, the symmetric-log scale, the PNG writer), then forks the others
  from itself, warm; each then waits on its pipe. ``blfrun simulate`` starts them before building the scenario,
  so that this costs nothing on the way: the run is computed on the other core meanwhile.
* :func:`draw_all` draws a run's figures on the started workers (or on workers forked there and then): each
  worker receives the run's data once, then one figure name at a time, costliest first, whenever it is free.
  The workers are used once and end; :func:`stop` ends workers that were started and never used (a failed run,
  a refused output folder).
* A worker ends when its pipe closes (the parent died or stopped it) and on SIGINT or SIGTERM, silently. A figure
  that a worker did not return (it raised, or the worker died) is drawn by the calling process, so an error is
  raised there, as in a serial report; the figures are the same bytes whichever process drew them.
* The workers are forked before the caller takes any lock or opens its output, and inherit nothing they could
  hold on to: each closes the parent's ends of every pipe.
"""

from __future__ import annotations

import os
import signal
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from typing import Any

__all__ = ["Drawing", "start", "stop", "draw_all", "started"]


@dataclass(frozen=True)
class Drawing:
    """What a worker does: ``warm()`` once, ``prepare(data)`` once per job, then ``draw(prepared, name, fig_dir,
    formats)`` for each figure name it is sent (its result is sent back)."""

    warm: Callable[[], None]
    prepare: Callable[[Any], Any]
    draw: Callable[[Any, str, Any, Sequence[str]], Any]


@dataclass
class _Worker:
    process: Any  # the multiprocessing.Process of the first worker; None for the copies it forks
    conn: Connection


_STARTED: list[_Worker] = []


def started() -> int:
    """Number of workers started by :func:`start` and not used or stopped yet."""
    return len(_STARTED)


def _fork(n: int, drawing: Drawing) -> list[_Worker]:
    """``n`` workers: one forked from here, which forks the others from itself once it is warm (so that the
    warm-up runs once, on one core, beside the caller)."""
    import multiprocessing as mp

    ctx = mp.get_context("fork")
    pipes = [ctx.Pipe(duplex=True) for _ in range(n)]
    here = [a for a, _ in pipes]
    inherited = [w.conn for w in _STARTED] + here
    p = ctx.Process(target=_seed, args=(drawing, [b for _, b in pipes], inherited), daemon=True, name="blfrun-figures")
    p.start()
    for _, b in pipes:
        b.close()
    return [_Worker(p if i == 0 else None, c) for i, c in enumerate(here)]


def start(n: int, drawing: Drawing) -> int:
    """Fork ``n`` workers now (none when ``n`` ≤ 1 or workers are started already); return how many there are."""
    if n > 1 and not _STARTED:
        _STARTED.extend(_fork(n, drawing))
    return len(_STARTED)


def stop() -> None:
    """End the started workers that were not used (closing their pipes ends them)."""
    while _STARTED:
        _end(_STARTED.pop())


def _end(w: _Worker) -> None:
    w.conn.close()
    if w.process is not None:
        w.process.join(timeout=0)  # reaps it when it is gone; a daemon still warming up is ended at exit


def _seed(drawing: Drawing, conns: list[Connection], inherited: list[Connection]) -> None:
    """The first worker: warm up, fork the other workers from this warm process, then serve the first pipe."""
    for c in inherited:
        c.close()
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    try:
        drawing.warm()
    except Exception:  # noqa: BLE001 - the figures themselves will raise it, in the parent
        pass
    for i, conn in enumerate(conns[1:], 1):
        if os.fork() == 0:  # a copy of this warm process serves pipe i
            for j, other in enumerate(conns):
                if j != i:
                    other.close()
            _serve(drawing, conn)
            os._exit(0)
        conn.close()
    _serve(drawing, conns[0])
    for _ in conns[1:]:  # reap the copies (they end when their pipe closes)
        try:
            os.wait()
        except ChildProcessError:
            break


def _serve(drawing: Drawing, conn: Connection) -> None:
    """Receive a run's data, then draw figures by name until told to stop (None) or the pipe closes."""
    try:
        job = conn.recv()
        if job is None:
            return
        prepared = drawing.prepare(job["data"])
        fig_dir, formats = job["fig_dir"], job["formats"]
        while (name := conn.recv()) is not None:
            try:
                info = drawing.draw(prepared, name, fig_dir, formats)
            except Exception:  # noqa: BLE001 - the parent draws this one itself, and raises there
                conn.send((name, False, None))
            else:
                conn.send((name, True, info))
    except (EOFError, OSError):  # the parent is gone or stopped us
        return
    finally:
        conn.close()


def draw_all(
    drawing: Drawing,
    names: Sequence[str],
    data: Any,
    fig_dir: Any,
    formats: Sequence[str],
    draw_here: Callable[[str], Any],
    workers: int,
    cost: Callable[[str], float],
) -> dict[str, Any]:
    """Each figure of ``names`` drawn by the workers (started ones, else ``workers`` forked now with ``drawing``).

    ``data`` is what ``drawing.prepare`` takes (sent to each worker once); ``draw_here(name)`` draws a figure in
    this process, for what the workers did not return. Returns ``{name: the figure's result}`` for every name.
    """
    pool = [_STARTED.pop() for _ in range(len(_STARTED))] or _fork(min(workers, len(names)), drawing)
    todo = sorted(names, key=lambda n: -cost(n))  # costliest first: the workers finish together
    done: dict[str, Any] = {}
    busy: dict[Connection, str | None] = {}
    try:
        for w in pool:
            try:
                w.conn.send({"data": data, "fig_dir": fig_dir, "formats": tuple(formats)})
            except OSError:
                continue
            busy[w.conn] = None
        free = list(busy)
        while busy:
            while free and todo:
                c = free.pop()
                name = todo.pop(0)
                try:
                    c.send(name)
                    busy[c] = name
                except OSError:
                    todo.insert(0, name)
                    busy.pop(c, None)
            if not any(v is not None for v in busy.values()):
                break
            for c in wait([c for c, v in busy.items() if v is not None]):
                try:
                    name, ok, info = c.recv()
                except (EOFError, OSError):  # the worker died: its figure is drawn here
                    busy.pop(c)
                    continue
                busy[c] = None
                if ok:
                    done[name] = info
                free.append(c)
    finally:
        for w in pool:
            try:
                w.conn.send(None)
            except OSError:
                pass
            _end(w)
    for name in names:
        if name not in done:
            done[name] = draw_here(name)
    return done
