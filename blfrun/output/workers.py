"""The processes that draw a report's figures, startable before the run they will draw exists, and the scheduling
of a run's figures onto them.

Contract
--------
* What the workers do is a :class:`Drawing`; the server (:func:`start`, :func:`stop`, :func:`draw_all`) knows
  nothing of the figures. The report's drawing is :mod:`blfrun.output.figures`' (warm up, read a run's data,
  :func:`~blfrun.output.figures.render_one`): :func:`start_workers` starts workers for it (``blfrun simulate``),
  :func:`draw_figures` draws a run's figures on them, or in this process with one worker
  (:func:`default_workers`). :mod:`blfrun.output.figures` only draws and starts no process.
* :func:`start` forks ``n`` workers (the fork start method): the first runs ``warm`` (for the report: matplotlib,
  the fonts, the mathtext grammar, the legend, the symmetric-log scale, the PNG writer), then forks the others
  from itself, warm; each then waits on its pipe. ``blfrun simulate`` starts them before loading the scenario:
  the warm-up runs on the other core while the run is computed.
* :func:`draw_all` draws a run's figures on the started workers (or on workers forked there and then): the run's
  data is pickled once into a temporary file each worker reads; then each is sent one figure name at a time,
  costliest first, whenever it is free. Every message is small, so the caller never blocks on a worker that does
  not read. The workers are used once and end; :func:`stop` ends workers that were started and never used (a
  failed run, a refused output folder), terminating one still warming up.
* A figure that a worker did not return — it raised, the worker died, or did not answer within
  :data:`REPLY_TIMEOUT_S` (then it is killed) — is drawn by the calling process, so an error is raised there, as in
  a serial report; the figures are the same bytes whichever process drew them. Figures are written to the
  absolute path of the folder (a caller that changes directory meanwhile changes nothing).
* A worker ends when its pipe closes (the caller died, stopped or gave up on it); SIGINT and SIGTERM end it
  silently (unless the caller ignores them: then it ignores them too).
* The workers are forked before the caller takes any lock or opens its output, and inherit nothing they could
  hold on to: each closes the parent's ends of every pipe.
"""

from __future__ import annotations

import functools
import os
import pickle
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from pathlib import Path
from typing import TYPE_CHECKING, Any

from blfrun.output.figures import FIGURES, RunData, check_formats, render_one, warm
from blfrun.runtime import interrupts

if TYPE_CHECKING:
    import pandas as pd

    from blfrun.output.figures import FigureInfo
    from blfrun.results.run import TimeSeries

__all__ = [
    "Drawing", "start", "stop", "draw_all", "started", "start_workers", "stop_workers", "draw_figures", "make_figures",
    "default_workers",
]  # fmt: skip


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
    with interrupts.held() as mask:  # the seed sets its own handlers, then restores the mask
        p = ctx.Process(target=_seed, args=(drawing, [b for _, b in pipes], inherited, mask), daemon=True,
                        name="blfrun-figures")  # fmt: skip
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
    """End the started workers that were not used: closing their pipes ends a waiting worker; one still warming up
    is terminated (its copy, if forked, sees its pipe close)."""
    while _STARTED:
        _end(_STARTED.pop(), terminate=True)


def _end(w: _Worker, terminate: bool = False, kill: bool = False) -> None:
    w.conn.close()
    if w.process is None:  # a copy the seed forked: not our child; its closed pipe ends it
        return
    if kill:
        w.process.kill()  # SIGKILL: also a stopped process
    elif terminate:
        w.process.terminate()
    w.process.join(timeout=1.0 if (kill or terminate) else 0.0)  # reaped when gone; a daemon left is ended at exit


def _seed(drawing: Drawing, conns: list[Connection], inherited: list[Connection], mask: set) -> None:
    """The first worker: warm up, fork the other workers from this warm process, then serve the first pipe.
    ``mask``: the caller's signal mask, restored once the default handlers are set."""
    for c in inherited:
        c.close()
    interrupts.defaults_in_child(mask)  # Ctrl-C and SIGTERM end a worker silently (the caller handles them)
    try:
        drawing.warm()
    except Exception:  # noqa: BLE001 - the figures themselves will raise it, in the parent
        pass
    for i, conn in enumerate(conns[1:], 1):
        if os.fork() == 0:  # a copy of this warm process serves pipe i, and only that
            try:
                for j, other in enumerate(conns):
                    if j != i:
                        other.close()
                _serve(drawing, conn)
            finally:
                os._exit(0)
        conn.close()
    _serve(drawing, conns[0])
    for _ in conns[1:]:  # reap the copies (they end when their pipe closes)
        try:
            os.wait()
        except ChildProcessError:
            break


def _serve(drawing: Drawing, conn: Connection) -> None:
    """Load a run's data (from the file named in the first message), then draw figures by name until told to stop
    (None). Anything that goes wrong ends the worker quietly: the caller draws what it did not get back."""
    try:
        job = conn.recv()
        if job is None:
            return
        with open(job["data"], "rb") as f:
            prepared = drawing.prepare(pickle.load(f))
        fig_dir, formats = job["fig_dir"], job["formats"]
        while (name := conn.recv()) is not None:
            try:
                info = drawing.draw(prepared, name, fig_dir, formats)
            except Exception:  # noqa: BLE001 - the parent draws this one itself, and raises there
                conn.send((name, False, None))
            else:
                conn.send((name, True, info))
    except Exception:  # noqa: BLE001 - the pipe closed (the caller is gone or gave up), or the data is unreadable
        return
    finally:
        conn.close()


#: How long a worker may take to answer (its warm-up included: matplotlib's first use builds its font cache)
#: before the caller gives up on it and draws its figures itself.
REPLY_TIMEOUT_S = 60.0


def draw_all(
    drawing: Drawing,
    names: Sequence[str],
    data: Any,
    fig_dir: Path,
    formats: Sequence[str],
    draw_here: Callable[[str], Any],
    workers: int,
    cost: Callable[[str], float],
    timeout: float | None = None,
) -> dict[str, Any]:
    """Each figure of ``names`` drawn by the workers (started ones, else ``workers`` forked now with ``drawing``).

    ``data`` is what ``drawing.prepare`` takes: pickled once into a temporary file that each worker reads (every
    message on a pipe is then small, so no send blocks on a worker that does not read). ``draw_here(name)`` draws
    a figure in this process, for what the workers did not return: a figure that raised in a worker, or that of a
    worker that died or did not answer within ``timeout`` seconds (default :data:`REPLY_TIMEOUT_S`; the worker is
    then killed). Returns ``{name: the figure's result}`` for every name.
    """
    timeout = REPLY_TIMEOUT_S if timeout is None else timeout
    pool = [_STARTED.pop() for _ in range(len(_STARTED))] or _fork(min(workers, len(names)), drawing)
    todo = sorted(names, key=lambda n: -cost(n))  # costliest first: the workers finish together
    done: dict[str, Any] = {}
    of = {w.conn: w for w in pool}
    busy: dict[Connection, float] = {}  # a worker drawing a figure → when it was asked
    free: list[Connection] = []
    fd, path = tempfile.mkstemp(prefix="blfrun-figures-", suffix=".pickle")
    try:
        with os.fdopen(fd, "wb") as f:
            pickle.dump(data, f, protocol=pickle.HIGHEST_PROTOCOL)
        job = {"data": path, "fig_dir": Path(fig_dir).resolve(), "formats": tuple(formats)}
        for w in pool:
            try:
                w.conn.send(job)
                free.append(w.conn)
            except OSError:
                _end(w)
        while free or busy:
            while free and todo:
                c = free.pop()
                try:
                    c.send(todo[0])
                except OSError:
                    _end(of[c])
                    continue
                todo.pop(0)
                busy[c] = time.monotonic()
            if not busy:
                break
            left = min(busy.values()) + timeout - time.monotonic()
            for c in wait(list(busy), timeout=max(0.0, left)):
                del busy[c]
                try:
                    name, ok, info = c.recv()
                except (EOFError, OSError):  # the worker died: its figure is drawn here
                    _end(of[c])
                    continue
                if ok:
                    done[name] = info
                free.append(c)
            for c in [c for c, t in busy.items() if time.monotonic() - t > timeout]:  # stuck: given up
                del busy[c]
                _end(of[c], kill=True)
    finally:
        for w in pool:
            if not w.conn.closed:
                try:
                    w.conn.send(None)
                except OSError:
                    pass
                _end(w)
        os.unlink(path)
    for name in names:
        if name not in done:
            done[name] = draw_here(name)
    return done


# --- the report's figures on the workers ---------------------------------------------------------------------

# relative drawing cost of the figures (measured on the paper run), for scheduling them on the workers
_COST = {"errors": 5, "margins": 4, "lyapunov": 3, "path": 3, "reference": 2}


def _drawing() -> Drawing:
    """What the figure workers do: warm up, read a run's data, draw a figure by name."""
    return Drawing(warm=warm, prepare=lambda job: RunData.from_series(*job), draw=render_one)


def default_workers() -> int:
    """Processes to draw a report's figures with: 2 when the machine has two cores and this process may fork
    (the main process of a POSIX system, without other threads; not a pool worker, which renders reports in
    parallel already), else 1.

    ``BLFRUN_REPORT_WORKERS`` overrides it (1 draws in this process).
    """
    import multiprocessing as mp
    import threading

    env = os.environ.get("BLFRUN_REPORT_WORKERS")
    if env is not None:
        try:
            return max(1, int(env))
        except ValueError:
            return 1
    if "fork" not in mp.get_all_start_methods() or mp.parent_process() is not None:
        return 1
    if threading.active_count() > 1:  # forking beside other threads (a Dask client, a GUI) can deadlock
        return 1
    return 2 if (os.cpu_count() or 1) >= 2 else 1


def start_workers(n: int | None = None) -> int:
    """Start the report's figure workers now, before the run they will draw exists (``blfrun simulate`` does,
    so that they load matplotlib while the run is computed); the next :func:`draw_figures` uses them.

    ``n`` defaults to :func:`default_workers` (and is never more); returns the number started (0: the figures will
    be drawn in this process). :func:`stop_workers` ends them if they are not used.
    """
    most = default_workers()
    return start(min(n or most, most), _drawing())


def stop_workers() -> None:
    """End the figure workers started by :func:`start_workers` and not used."""
    stop()


def draw_figures(
    summary: dict,
    series: TimeSeries | tuple[pd.DataFrame, pd.DataFrame],
    fig_dir: Path,
    formats: Sequence[str] = ("png",),
    workers: int | None = None,
) -> list[FigureInfo]:
    """Draw every figure of a run into ``fig_dir``; return them in report order.

    Parameters
    ----------
    summary : dict
        The run's summary.json (with ``theory`` for the bounds and the certificate).
    series : TimeSeries or (DataFrame, DataFrame)
        The run's time series (the workers receive it pickled as its arrays: they never import pandas), or its
        two frames (the output samples and the accepted integration steps).
    fig_dir : Path
        Folder to write the figures into (created).
    formats : sequence of str
        Any of ``png``, ``svg``, ``pdf``.
    workers : int, optional
        Processes drawing the figures (the ones ``blfrun simulate`` started while the run was computed, else
        forked here); default :func:`default_workers`.
    """
    formats = check_formats(formats)
    if isinstance(series, tuple):  # one TimeSeries for every process (the workers unpickle its arrays)
        series = RunData.from_series(summary, series).series
    fig_dir = Path(fig_dir)
    fig_dir.mkdir(parents=True, exist_ok=True)
    here = functools.cache(lambda: RunData.from_series(summary, series))  # for the figures drawn in this process
    workers = default_workers() if workers is None else max(1, int(workers))
    if workers > 1:
        done = draw_all(
            _drawing(), list(FIGURES), (summary, series), fig_dir, formats,
            draw_here=lambda name: render_one(here(), name, fig_dir, formats), workers=workers,
            cost=lambda name: _COST.get(name, 1),
        )  # fmt: skip
        out = [done[name] for name in FIGURES]
    else:
        out = [render_one(here(), name, fig_dir, formats) for name in FIGURES]
    return [f for f in out if f is not None]


def make_figures(
    summary: dict,
    data: pd.DataFrame,
    steps: pd.DataFrame,
    fig_dir: Path,
    formats: Sequence[str] = ("png",),
    workers: int | None = None,
) -> list[FigureInfo]:
    """:func:`draw_figures` of a run's two frames (``data``: the output samples, ``steps``: the accepted
    integration steps)."""
    return draw_figures(summary, (data, steps), fig_dir, formats, workers)
