"""Running the runs of a sweep: each one isolated, on a local process pool or a Dask cluster, with progress.

A run is a :class:`Task` (store key + validated scenario). :func:`execute` simulates it in the worker and
returns a plain record (status, message, event, metrics, checks, solver facts, wall time) and, optionally,
its compact time series; it never raises — an exception becomes a record with status ``error`` and the
traceback. Records travel back to the process that drives the sweep, which writes them to the store (so a
remote Dask worker needs no access to the sweep folder, only to the files the scenarios refer to).

Executors:

* ``local`` — a :class:`concurrent.futures.ProcessPoolExecutor`, all cores by default. A worker process that
  dies (a crash in compiled code, the OOM killer) breaks the pool: the pool is restarted and the runs that
  were in flight are rerun one at a time, so only the run that kills a worker on its own is recorded as an
  ``error``; the sweep goes on.
* ``dask`` — Dask distributed through its own :class:`distributed.Client`: an existing scheduler at
  ``address``, or a :class:`distributed.LocalCluster` (one thread per worker process). Dask is an optional
  extra (``pip install 'blfrun[dask]'``), imported only here and only when asked for. A scheduler that is lost,
  or that has no worker for ``$BLFRUN_DASK_WORKER_TIMEOUT`` seconds, is :class:`ExecutorLost`: the sweep stops
  (finished runs kept), it does not wait forever nor turn the loss into error rows.
* ``serial`` — in this process (for debugging and tests).

Only a bounded number of tasks is in flight at once, so memory stays flat in the number of runs. Ctrl-C
cancels what is pending, stops the workers and keeps every finished run (see :func:`run_tasks`).
"""

from __future__ import annotations

import concurrent.futures as cf
import os
import signal
import sys
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import IO, TYPE_CHECKING, Any

from blfrun.core.errors import BlfrunError
from blfrun.core.files import fault_point
from blfrun.runtime import interrupts, jitcache
from blfrun.scenario.schema import Scenario

if TYPE_CHECKING:
    from blfrun.app.sweep.store import Series

__all__ = [
    "Task",
    "ExecutorLost",
    "execute",
    "execute_batch",
    "run_batch",
    "SerialExecutor",
    "LocalExecutor",
    "DaskExecutor",
    "make_executor",
    "map_batches",
    "Progress",
    "Outcome",
    "run_tasks",
    "evaluate_checks",
    "check_workers",
    "max_workers",
    "cpu_count",
]

_SOLVER_KEYS = ("engine", "rhs_evaluations", "steps_accepted", "steps_rejected_error", "steps_rejected_domain",
                "t_end")  # fmt: skip


@dataclass(frozen=True)
class Task:
    """One run to execute: its store key, its validated scenario, whether to keep its series and evaluate checks."""

    key: str
    scenario: Scenario
    series: bool = True
    checks: bool = True


# --- inside a worker ------------------------------------------------------------------------------------------


def evaluate_checks(run: Any) -> list[dict]:
    """The checks of a run (:func:`blfrun.analysis.checks.check_run`) as
    ``{name, status, required, as_expected, value}``."""
    from blfrun.analysis.checks import check_run

    return [
        {"name": c.name, "status": str(c.status), "required": bool(c.required),
         "as_expected": bool(True if c.as_expected is None else c.as_expected), "value": _scalar(c.value)}
        for c in check_run(run).checks or ()
    ]  # fmt: skip


def _scalar(value: Any) -> float | str | None:
    """A check's value for a table cell: a number, a short text, or None."""
    if value is None or isinstance(value, str):
        return value
    try:
        return float(value)
    except (TypeError, ValueError):
        return str(value)


def execute(task: Task) -> tuple[dict, Series | None]:
    """Simulate one task and evaluate its checks; never raises.

    Returns
    -------
    (dict, bytes or None)
        The record for the store and the compact series (see :func:`blfrun.app.sweep.store.series_arrays`).
    """
    return execute_batch([task])[0]


def execute_batch(tasks: list[Task]) -> list[tuple[dict, Series | None]]:
    """Simulate a batch of tasks and evaluate their checks; never raises.

    Every task is built first (a task that fails to build is an ``error`` record); the built ones are
    integrated by :func:`blfrun.results.simulate.simulate_many` (the compiled ones in one
    :func:`~blfrun.sim.compiled.kernels.integrate_many` call, the others one by one) and post-processed like
    :func:`blfrun.simulate`. Should the batch call itself raise, each task is run again on its own, so only
    the task that raises is an ``error``.
    """
    from blfrun.model.build import build
    from blfrun.results.simulate import simulate_many

    out: list[tuple[dict, Series | None] | None] = [None] * len(tasks)
    built: list[tuple[int, Any, float]] = []
    for i, task in enumerate(tasks):
        t0 = time.perf_counter()
        fault_point("sweep.run")
        try:
            built.append((i, build(task.scenario), time.perf_counter() - t0))
        except (Exception, SystemExit) as e:  # isolation: the sweep goes on, the row says what happened
            out[i] = _failed(task, e, t0)
    try:
        runs = simulate_many([b[1] for b in built], scenarios=[tasks[b[0]].scenario for b in built])
    except (Exception, SystemExit):  # find the task that raises: each one alone
        runs = None
    for j, (i, setup, build_s) in enumerate(built):
        t0 = time.perf_counter()
        try:
            run = runs[j] if runs is not None else simulate_many([setup], scenarios=[tasks[i].scenario])[0]
            out[i] = _finish(tasks[i], run, build_s)
        except (Exception, SystemExit) as e:
            out[i] = _failed(tasks[i], e, t0)
    return out  # type: ignore[return-value]


def warm_up(task: Task) -> None:
    """Load (or compile) the compiled code a task runs, in this process, keeping no result: a local pool forks
    its workers afterwards and they inherit it, instead of each loading it from numba's cache (~1 s a worker,
    or compiling it when the cache is cold). The task's scenario is run for two output samples, with its checks;
    a failure here is left to the real run to report."""
    from blfrun.app.sweep.store import series_arrays
    from blfrun.model.build import build
    from blfrun.results.simulate import simulate_many

    sim = task.scenario.simulation
    short = task.scenario.model_copy(update={"simulation": sim.model_copy(update={"duration": 2 * sim.output_dt})})
    try:
        run = simulate_many([build(short)], scenarios=[short])[0]
        if task.checks:
            evaluate_checks(run)
        if task.series:
            series_arrays(run.series)
    except Exception:  # the real run reports it
        pass


def _failed(task: Task, e: BaseException, t0: float) -> tuple[dict, None]:
    record, series = _error_record(task, type(e).__name__, f"{type(e).__name__}: {e}", traceback.format_exc())
    record["wall_time_s"] = time.perf_counter() - t0
    return record, series


def _finish(task: Task, run: Any, build_s: float) -> tuple[dict, Series | None]:
    """The record (and compact series) of a simulated task, its checks evaluated; its wall time is its build,
    its simulation (:func:`blfrun.results.simulate.run_from_raw`'s ``wall_time_s``), its checks and its series."""
    from blfrun.app.sweep.store import checks_digests, series_arrays

    t1 = time.perf_counter()
    checks, checks_error = [], None
    try:
        checks = evaluate_checks(run) if task.checks else []
    except Exception as e:  # a run the checks cannot judge keeps its result; the row says why
        checks_error = f"{type(e).__name__}: {e}"
    checks_time = time.perf_counter() - t1
    record = {
        **_base(task),
        "status": run.status,
        "message": run.message,
        "event": run.event,
        "metrics": {k: v for k, v in run.metrics.items() if k not in ("wall_time_s", "compile_time_s")},
        "checks": checks,
        "solver": {k: run.solver.get(k) for k in _SOLVER_KEYS},
        "scenario_hash": run.provenance.get("scenario_hash"),
        "checks_time_s": checks_time,
        "checks_evaluated": task.checks,
        "checks_config": checks_digests(task.scenario.checks)[1] if task.checks else None,  # what judged them
        "checks_error": checks_error,
    }
    series = series_arrays(run.series) if task.series else None
    record["wall_time_s"] = build_s + float(run.metrics.get("wall_time_s") or 0.0) + time.perf_counter() - t1
    if "compile_time_s" in run.metrics:  # the first runs of a worker: its JIT compilation, left out of wall_time_s
        record["compile_time_s"] = run.metrics["compile_time_s"]
    return record, series


def _base(task: Task) -> dict:
    from blfrun import __version__

    return {"key": task.key, "name": task.scenario.name, "blfrun_version": __version__}


def _error_record(task: Task, kind: str, message: str, tb: str) -> tuple[dict, None]:
    """The record of a run that produced no result (an exception, or a worker that died under it)."""
    record = {**_base(task), "status": "error", "message": message, "event": None, "metrics": {}, "checks": [],
              "error": {"type": kind, "traceback": tb}, "wall_time_s": None}  # fmt: skip
    return record, None


def run_batch(tasks: list[Task], runner: Callable[[Task], tuple[dict, Series | None]] | None = None) -> list:
    """Execute a batch of tasks in order (the unit of work sent to a worker)."""
    if runner is None:
        return execute_batch(tasks)
    return [runner(t) for t in tasks]


_PR_SET_PDEATHSIG = 1
WATCHDOG_INTERVAL_S = 0.5


def _worker_init(parent: int | None = None) -> None:
    """Pool workers leave Ctrl-C to the parent, which stops them, and never outlive it.

    On Linux ``prctl(PR_SET_PDEATHSIG, SIGKILL)`` has the kernel kill the worker when its parent dies (even by
    SIGKILL); everywhere a daemon thread polls the parent's pid and exits the worker when it changes. A forked
    worker freezes the objects it inherited (``gc.freeze``): the parent's modules and loaded kernels, ~140,000
    objects, are then never traversed by its garbage collector (~0.15 ms a run measured; nor, by the reason
    Python's documentation gives for ``gc.freeze``, are their pages copied by it).
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # not the parent's SIGTERM-as-Ctrl-C handler (inherited by fork)
    jitcache.prepare()  # numba's cache made safe to load (done already in a parent that forked this worker)
    if parent is None:
        return
    import gc

    gc.freeze()
    if sys.platform == "linux":
        try:
            import ctypes

            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
        except (OSError, AttributeError):  # no prctl: the watchdog alone
            pass
    if os.getppid() != parent:  # the parent died before the prctl
        os._exit(1)
    import threading

    def watchdog() -> None:
        while os.getppid() == parent:
            time.sleep(WATCHDOG_INTERVAL_S)
        os._exit(1)

    threading.Thread(target=watchdog, name="blfrun-parent-watchdog", daemon=True).start()


MAX_WORKERS = 64
MAX_WORKERS_ENV = "BLFRUN_MAX_WORKERS"


def cpu_count() -> int:
    """The cores this process may run on (its affinity mask where the system has one)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def max_workers() -> int:
    """The most worker processes a sweep may ask for: ``min(4 × cores, 64)``, or ``$BLFRUN_MAX_WORKERS``."""
    env = os.environ.get(MAX_WORKERS_ENV, "").strip()
    if env:
        try:
            return max(1, int(env))
        except ValueError:
            raise BlfrunError(f"${MAX_WORKERS_ENV} must be a whole number, not {env!r}") from None
    return min(4 * cpu_count(), MAX_WORKERS)


def check_workers(workers: int | None) -> int:
    """``workers`` (default: every core), refused below 1 or above :func:`max_workers`.

    Raises
    ------
    BlfrunError
        Naming ``--workers`` and the limit (each worker is a process of ~250 MB: a thousand would exhaust
        memory or the process limit before the first run).
    """
    if workers is None:
        return min(cpu_count(), max_workers())
    if isinstance(workers, bool) or not isinstance(workers, int):
        raise BlfrunError(f"--workers must be a whole number, got {workers!r}")
    if workers < 1:
        raise BlfrunError(f"--workers must be at least 1, got {workers}")
    limit = max_workers()
    if workers > limit:
        raise BlfrunError(
            f"--workers {workers} is more than the limit of {limit} on this machine ({cpu_count()} cores: "
            f"at most 4 per core and {MAX_WORKERS} in all; ${MAX_WORKERS_ENV} changes it)"
        )
    return workers


# --- executors ------------------------------------------------------------------------------------------------


class WorkerLost(Exception):
    """The worker running a batch died (the batch's runs are retried or recorded as errors)."""


class ExecutorLost(BlfrunError):
    """The executor cannot go on — the Dask scheduler is gone, or no worker is there to run anything: not a
    failure of the runs, so the sweep stops (its finished runs kept, the table written; exit 2)."""


class _Executor:
    """Common shape: a re-entrant context (opened by the first ``with``, closed by the last)."""

    name = "executor"
    workers = 1
    _depth = 0

    def __enter__(self) -> Any:
        if self._depth == 0:
            self._open()
        self._depth += 1
        return self

    def __exit__(self, *exc: Any) -> None:
        self._depth -= 1
        if self._depth == 0:
            if exc and exc[1] is not None:  # Ctrl-C, SIGTERM, a lost scheduler, a full disk: do not wait for work
                self.stop()
            self._close()

    def _open(self) -> None:
        pass

    def _close(self) -> None:
        pass


class SerialExecutor(_Executor):
    """Runs every batch in this process, at submission."""

    name = "serial"

    def submit(self, fn: Callable, *args: Any) -> cf.Future:
        fut: cf.Future = cf.Future()
        fut.set_result(fn(*args))
        return fut

    def wait(self, handles: list, timeout: float) -> list:
        return list(handles)

    def result(self, handle: cf.Future) -> Any:
        return handle.result()

    def stop(self) -> None:
        pass

    def describe(self) -> str:
        return "serial (this process)"


class LocalExecutor(_Executor):
    """A process pool on this machine.

    Parameters
    ----------
    workers : int, optional
        Worker processes (default: every core; at most :func:`max_workers`).
    """

    name = "local"

    def __init__(self, workers: int | None = None) -> None:
        self.workers = check_workers(workers)
        self._pool: cf.ProcessPoolExecutor | None = None
        self.restarts = 0

    def _start(self) -> cf.ProcessPoolExecutor:
        if self._pool is None:
            self._pool = cf.ProcessPoolExecutor(self.workers, initializer=_worker_init, initargs=(os.getpid(),))
        return self._pool

    def _open(self) -> None:
        self._start()

    def forked(self) -> bool:
        """Whether the pool's worker processes exist (they are forked at the first submission)."""
        return bool(getattr(self._pool, "_processes", None))

    def _close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def submit(self, fn: Callable, *args: Any) -> cf.Future:
        try:
            return self._start().submit(fn, *args)
        except cf.BrokenExecutor:
            self._restart()
            return self._start().submit(fn, *args)

    def wait(self, handles: list, timeout: float) -> list:
        done, _ = cf.wait(handles, timeout=timeout, return_when=cf.FIRST_COMPLETED)
        return list(done)

    def result(self, handle: cf.Future) -> Any:
        try:
            return handle.result()
        except cf.BrokenExecutor as e:
            self._restart()
            raise WorkerLost(f"a worker process died ({type(e).__name__})") from None

    def _restart(self) -> None:
        if self._pool is not None:
            self._kill()
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None
            self.restarts += 1

    def _kill(self) -> None:
        # ProcessPoolExecutor has no public way to stop running tasks: end its processes (ours, by object)
        for p in list((getattr(self._pool, "_processes", None) or {}).values()):
            if p.is_alive():
                p.terminate()

    def stop(self) -> None:
        if self._pool is not None:
            self._kill()
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None

    def describe(self) -> str:
        return f"local process pool, {self.workers} worker(s)"


class DaskExecutor(_Executor):
    """Dask distributed: an existing scheduler at ``address``, or a LocalCluster started (and closed) here.

    Parameters
    ----------
    address : str, optional
        Scheduler address (``tcp://host:8786``); default: start a LocalCluster.
    workers : int, optional
        Worker processes of the LocalCluster (default: every core); ignored with ``address``.
    processes : bool
        LocalCluster workers as processes (default) or threads of this process.
    timeout : float
        Seconds to connect to the scheduler at ``address``, handshake included (something that accepts the
        connection but never answers would otherwise hang the command); ``$BLFRUN_DASK_TIMEOUT`` overrides
        the default.
    worker_timeout : float
        Seconds the scheduler may have no worker at all before the sweep stops with :class:`ExecutorLost`
        (default 60 s, ``$BLFRUN_DASK_WORKER_TIMEOUT``); a line on stderr says so when it starts without one.
    """

    name = "dask"

    def __init__(
        self, address: str | None = None, workers: int | None = None, processes: bool = True,
        timeout: float | None = None, worker_timeout: float | None = None,
    ) -> None:  # fmt: skip
        try:
            import distributed
        except ImportError:
            raise BlfrunError(
                "--executor dask needs Dask distributed, an optional dependency: pip install 'blfrun[dask]'"
            ) from None
        self._dist = distributed
        self.address = _check_address(address) if address else None
        self.timeout = _seconds(timeout, DASK_TIMEOUT_ENV, DASK_TIMEOUT_S, "the Dask connection timeout")
        self.worker_timeout = _seconds(worker_timeout, DASK_WORKER_TIMEOUT_ENV, DASK_WORKER_TIMEOUT_S,
                                       "the time to wait for a Dask worker")  # fmt: skip
        self._no_worker_since: float | None = None
        self._polled = 0.0
        self._quiet: list[tuple[Any, int]] = []
        self.n_workers = check_workers(workers)
        self.processes = processes
        self.client: Any = None
        self.cluster: Any = None
        self.workers = self.n_workers
        self._futures: set = set()

    def _open(self) -> None:
        d = self._dist
        try:
            if self.address:
                self.client = self._connect()
            else:
                self.cluster = d.LocalCluster(
                    n_workers=self.n_workers, threads_per_worker=1, processes=self.processes,
                    dashboard_address=None, silence_logs=50,
                )  # fmt: skip
                self.client = d.Client(self.cluster)
        except (OSError, TimeoutError) as e:
            self._close()
            where = self.address or "a LocalCluster"
            raise BlfrunError(f"cannot connect to the Dask scheduler at {where}: {e}") from None
        self._silence()
        threads = sum(self.client.nthreads().values())
        self.workers = max(1, threads)
        if not threads:
            sys.stderr.write(f"blfrun: {self._where()} has no worker yet; waiting up to {self.worker_timeout:g} s "
                             f"for one (${DASK_WORKER_TIMEOUT_ENV})\n")  # fmt: skip
            sys.stderr.flush()
            self._no_worker_since = time.monotonic()

    def _where(self) -> str:
        return f"the Dask scheduler at {self.address}" if self.address else "the Dask LocalCluster"

    def _silence(self) -> None:
        """Quiet distributed's loggers while the executor is open: a lost scheduler is reported by blfrun in one
        line (:class:`ExecutorLost`), not by the client's reconnection tracebacks."""
        import logging

        for name in ("distributed", "distributed.client", "distributed.comm", "distributed.core", "tornado"):
            log = logging.getLogger(name)
            self._quiet.append((log, log.level))
            log.setLevel(logging.CRITICAL + 1)

    def _lost(self, e: BaseException) -> ExecutorLost:
        text = str(e).strip().splitlines()[0] if str(e).strip() else ""
        return ExecutorLost(f"{self._where()} was lost ({type(e).__name__}{': ' + text if text else ''})")

    def _check_workers(self) -> None:
        """Raise :class:`ExecutorLost` when the scheduler cannot be reached, or has had no worker for longer
        than ``worker_timeout`` (polled once a second)."""
        now = time.monotonic()
        if now - self._polled < 1.0:
            return
        self._polled = now
        try:
            threads = sum(self.client.nthreads(callback_timeout=self.timeout).values())
        except Exception as e:  # the scheduler is gone (CommClosedError, OSError, a time-out)
            raise self._lost(e) from None
        if threads:
            self._no_worker_since = None
        elif self._no_worker_since is None:
            self._no_worker_since = now
        elif now - self._no_worker_since > self.worker_timeout:
            raise ExecutorLost(
                f"{self._where()} has had no worker for {self.worker_timeout:g} s: nothing can run "
                f"(start workers with `dask worker {self.address or 'ADDRESS'}`; ${DASK_WORKER_TIMEOUT_ENV} sets how "
                "long to wait)"
            )

    def _connect(self) -> Any:
        """A Client of the scheduler at ``address`` within ``timeout`` seconds, handshake included.

        ``Client(timeout=)`` bounds the TCP connect but not a peer that accepts and then says nothing, so the
        connection is made on a daemon thread that is abandoned when it overruns.
        """
        box: dict[str, Any] = {}

        def connect() -> None:
            try:
                box["client"] = self._dist.Client(self.address, timeout=f"{self.timeout}s")
            except BaseException as e:  # handed to the caller
                box["error"] = e

        t = threading.Thread(target=connect, name="blfrun-dask-connect", daemon=True)
        t.start()
        t.join(self.timeout + 1.0)
        if "client" in box:
            return box["client"]
        err = box.get("error")
        if err is None:
            raise BlfrunError(
                f"--address {self.address}: no Dask scheduler answered within {self.timeout:g} s (something "
                f"accepts connections there but does not speak Dask's protocol?); ${DASK_TIMEOUT_ENV} sets the "
                "timeout"
            )
        if isinstance(err, (OSError, TimeoutError, ValueError, TypeError)):  # TypeError: a comm's missing setup
            raise BlfrunError(f"cannot connect to the Dask scheduler at {self.address}: {err}") from None
        raise err

    def _close(self) -> None:
        for obj in (self.client, self.cluster):
            if obj is not None:
                try:
                    obj.close(timeout=self.timeout) if obj is self.client else obj.close()
                except Exception:  # closing a cluster that is already gone
                    pass
        self.client = self.cluster = None
        while self._quiet:
            log, level = self._quiet.pop()
            log.setLevel(level)

    def submit(self, fn: Callable, *args: Any) -> Any:
        try:
            fut = self.client.submit(fn, *args, pure=False)
        except Exception as e:  # a closed client: the scheduler is gone
            raise self._lost(e) from None
        self._futures.add(fut)
        return fut

    def wait(self, handles: list, timeout: float) -> list:
        try:
            done, _ = self._dist.wait(handles, timeout=timeout, return_when="FIRST_COMPLETED")
        except self._dist.TimeoutError:
            done = []
        except Exception as e:
            raise self._lost(e) from None
        if not done:
            self._check_workers()
        return list(done)

    def result(self, handle: Any) -> Any:
        self._futures.discard(handle)
        try:
            return handle.result()
        except self._dist.KilledWorker as e:
            raise WorkerLost(f"Dask gave up on the task after its workers died ({e})") from None
        except (cf.CancelledError, self._dist.comm.CommClosedError) as e:  # the client lost its scheduler
            raise self._lost(e) from None
        finally:
            try:
                handle.release()
            except Exception:  # a client already closed
                pass

    def stop(self) -> None:
        if self.client is not None and self._futures:
            try:
                self.client.cancel(list(self._futures), force=True)
            except Exception:  # the scheduler may already be gone
                pass
        self._futures.clear()

    def describe(self) -> str:
        where = f"scheduler {self.address}" if self.address else f"LocalCluster, {self.workers} worker(s)"
        return f"Dask ({where})"


Executor = SerialExecutor | LocalExecutor | DaskExecutor

DASK_TIMEOUT_S = 10.0
DASK_TIMEOUT_ENV = "BLFRUN_DASK_TIMEOUT"
DASK_WORKER_TIMEOUT_S = 60.0
DASK_WORKER_TIMEOUT_ENV = "BLFRUN_DASK_WORKER_TIMEOUT"


def _seconds(value: float | None, env_name: str, default: float, what: str) -> float:
    """``value``, else ``$env_name``, else ``default``: a positive, finite number of seconds."""
    if value is None:
        env = os.environ.get(env_name, "").strip()
        try:
            value = float(env) if env else default
        except ValueError:
            raise BlfrunError(f"${env_name} must be a number of seconds, not {env!r}") from None
    if not value > 0 or value == float("inf"):
        raise BlfrunError(f"{what} must be a positive number of seconds, not {value!r}")
    return float(value)


def _check_address(address: str) -> str:
    """A scheduler address Dask can parse (``tcp://host:port``), or a clear error naming ``--address``."""
    from distributed.comm import get_address_host_port, parse_address

    try:
        scheme, loc = parse_address(address)
        if scheme in ("tcp", "tls"):
            get_address_host_port(address)
    except (ValueError, TypeError) as e:
        raise BlfrunError(f"--address {address!r} is not a Dask scheduler address (tcp://host:port): {e}") from None
    if scheme != "tcp":  # tls:// needs an ssl_context, ucx:// its own stack: both failed as a TypeError in Client
        raise BlfrunError(f"--address {address!r}: only tcp://host:port scheduler addresses are supported, not "
                          f"{scheme}:// (blfrun configures no TLS or UCX security)")  # fmt: skip
    return address


def make_executor(
    kind: str = "local", workers: int | None = None, address: str | None = None, processes: bool = True
) -> Executor:
    """An executor by name: ``local``, ``dask`` or ``serial``.

    Raises
    ------
    BlfrunError
        For an unknown name, ``--address`` without Dask, or Dask not installed.
    """
    check_workers(workers)
    if address and kind != "dask":
        raise BlfrunError("--address needs --executor dask")
    if kind == "local":
        return LocalExecutor(workers)
    if kind == "dask":
        return DaskExecutor(address, workers, processes)
    if kind == "serial":
        return SerialExecutor()
    raise BlfrunError(f"--executor must be local or dask (or serial), not {kind!r}")


def map_batches(executor: Executor, fn: Callable[[list], list], items: list, batch_size: int) -> list:
    """``fn`` over ``items`` in batches on the executor; the concatenated results, in order.

    For work that cannot fail but by a bug (validation): a lost worker or an exception is raised here.
    """
    with executor:
        return collect(executor, submit_batches(executor, fn, items, batch_size))


def submit_batches(executor: Executor, fn: Callable[[list], list], items: list, batch_size: int) -> list:
    """Submit ``fn`` over ``items`` in batches; the handles, for :func:`collect` (the caller works meanwhile)."""
    batches = [items[i : i + batch_size] for i in range(0, len(items), max(1, batch_size))]
    return [executor.submit(fn, b) for b in batches]


def collect(executor: Executor, handles: list) -> list:
    """The concatenated results of :func:`submit_batches`' handles, in order (waits for all)."""
    pending = set(handles)
    while pending:
        pending -= set(executor.wait(list(pending), timeout=0.25))
    return [x for h in handles for x in executor.result(h)]


# --- progress -------------------------------------------------------------------------------------------------


def _as_expected(record: dict) -> bool | None:
    """Whether a run's required checks were all as expected; None when its checks were not evaluated."""
    if not record.get("checks_evaluated"):
        return None
    if record.get("checks_error") or not record.get("checks"):
        return False
    return all(c["as_expected"] for c in record["checks"] if c["required"])


class Progress:
    """A progress bar with rate, ETA, the runs per status and the runs not as expected, on stderr.

    On a terminal it redraws one line; elsewhere (CI logs) it prints a line every ``interval`` seconds.
    """

    def __init__(
        self, total: int, label: str = "sweep", skipped: int = 0, stream: IO[str] | None = None,
        interval: float = 10.0, enabled: bool = True,
    ) -> None:  # fmt: skip
        self.total, self.label, self.skipped = total, label, skipped
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.interval = interval if not self.tty else 0.1
        self.enabled = enabled
        self.done = 0
        self.statuses: dict[str, int] = {}  # run status -> runs, in the order first seen
        self.unexpected = 0  # runs whose required checks were not all as expected (or could not be judged)
        self.judged = 0
        self.t0 = time.monotonic()
        self._last = -1e9
        self._width = 0

    def update(self, status: str, as_expected: bool | None = None) -> None:
        """Count one finished run: its status, and whether its required checks were as expected (None: the
        checks were not evaluated). A status is not a failure: an ablation's ``barrier-crossed`` and a feasibility
        study's ``infeasible-start`` are what the study expects; the checks say what was not."""
        self.done += 1
        self.statuses[status] = self.statuses.get(status, 0) + 1
        if as_expected is not None:
            self.judged += 1
            self.unexpected += not as_expected
        self.tick()

    def line(self) -> str:
        """The current progress line."""
        todo = self.total - self.skipped
        frac = self.done / todo if todo else 1.0
        elapsed = time.monotonic() - self.t0
        if self.done and self.done < todo:
            eta = _hms(elapsed / self.done * (todo - self.done))
        else:
            eta = "--:--" if self.done < todo else "done"
        bar = "#" * int(24 * frac)
        resumed = f" ({self.skipped} resumed)" if self.skipped else ""
        rate = f"{self.done / elapsed:.1f} runs/s" if elapsed > 0 and self.done else "…"
        counts = " · ".join(f"{k} {v}" for k, v in self.statuses.items()) or "no run finished yet"
        judged = f" | not as expected {self.unexpected}" if self.judged else ""
        return (f"{self.label} [{bar:<24}] {self.skipped + self.done}/{self.total}{resumed} | {counts}{judged} | "
                f"{rate} | elapsed {_hms(elapsed)} | ETA {eta}")

    def tick(self, force: bool = False) -> None:
        """Redraw (rate-limited)."""
        now = time.monotonic()
        if not self.enabled or (not force and now - self._last < self.interval):
            return
        self._last = now
        text = self.line()
        if self.tty:
            self.stream.write("\r" + text.ljust(self._width))
            self._width = len(text)
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def close(self) -> None:
        """Final line."""
        if self.enabled:
            self._last = -1e9
            self.tick(force=True)
            if self.tty:
                self.stream.write("\n")
                self.stream.flush()


def _hms(seconds: float) -> str:
    s = int(round(seconds))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60}:{s % 60:02d}"


# --- the loop -------------------------------------------------------------------------------------------------


@dataclass
class Outcome:
    """What :func:`run_tasks` did."""

    executed: int = 0  # tasks whose record came back (this invocation)
    statuses: dict[str, int] = field(default_factory=dict)
    interrupted: bool = False
    worker_restarts: int = 0
    wall_time_s: float = 0.0
    stopped: str | None = None  # why the sweep stopped before its end: the executor lost, a store write failed


@dataclass
class _Batch:
    tasks: list[Task]
    suspect: bool = False  # rerun alone after a worker died


def _done(handle: Any) -> bool:
    try:
        return bool(handle.done()) and not handle.cancelled()
    except Exception:  # a Dask future whose client is gone
        return False


def _batches(tasks: list[Task], size: int) -> Iterable[_Batch]:
    for i in range(0, len(tasks), size):
        yield _Batch(tasks[i : i + size])


def run_tasks(
    tasks: list[Task],
    executor: Executor,
    save: Callable[[dict, Any], None],
    progress: Progress | None = None,
    batch_size: int = 1,
    runner: Callable[[Task], tuple[dict, Any]] | None = None,
    save_batch: Callable[[list[tuple[dict, Any]]], None] | None = None,
) -> Outcome:
    """Execute tasks on an executor, saving each record as it arrives.

    Parameters
    ----------
    tasks : list of Task
    executor : executor
        Entered and left here.
    save : callable
        ``save(record, series)``, called in this process for every finished run (unless ``save_batch``).
    progress : Progress, optional
    batch_size : int
        Runs per unit of work sent to a worker.
    runner : callable, optional
        Replaces :func:`execute` (must be picklable for a pool: a module-level function).
    save_batch : callable, optional
        ``save_batch([(record, series), …])``, called instead of ``save`` once per finished unit of work (the
        store writes a batch's series as one columnar file).

    Returns
    -------
    Outcome
        With ``interrupted`` set when Ctrl-C stopped the loop; every run finished by then is saved.
    """
    out = Outcome()
    t0 = time.perf_counter()
    pending: deque[_Batch] = deque(_batches(tasks, max(1, batch_size)))

    def finish(results: list) -> None:
        if save_batch is not None:
            save_batch(results)
        for record, series in results:
            if save_batch is None:
                save(record, series)
            out.executed += 1
            out.statuses[record["status"]] = out.statuses.get(record["status"], 0) + 1
            if progress is not None:
                progress.update(record["status"], _as_expected(record))

    with executor:
        window = 1 if isinstance(executor, SerialExecutor) else 2 * executor.workers + 1
        inflight: dict[Any, _Batch] = {}
        try:
            if tasks and runner is None and isinstance(executor, LocalExecutor) and not executor.forked():
                warm_up(tasks[0])  # the workers fork after this and inherit the loaded kernels
            while pending or inflight:
                while pending and len(inflight) < window:
                    if pending[0].suspect and inflight:
                        break  # a suspect runs alone, so that a dying worker points at it
                    b = pending.popleft()
                    inflight[executor.submit(run_batch, b.tasks, runner)] = b
                    if b.suspect:
                        break
                for h in executor.wait(list(inflight), timeout=0.25):
                    b = inflight.pop(h)
                    try:
                        results = executor.result(h)
                    except WorkerLost as e:
                        if not (b.suspect or (len(b.tasks) == 1 and isinstance(executor, DaskExecutor))):
                            pending.extendleft(_Batch([t], suspect=True) for t in reversed(b.tasks))
                            continue
                        results = [_error_record(t, "WorkerLost", f"worker lost: {e}", str(e)) for t in b.tasks]
                    except ExecutorLost:
                        raise
                    except Exception as e:  # an infrastructure failure of this unit of work only
                        tb = traceback.format_exc()
                        results = [_error_record(t, type(e).__name__, f"{type(e).__name__}: {e}", tb) for t in b.tasks]
                    finish(results)  # a store that cannot write stops the sweep (BlfrunError), not the runs
                if progress is not None:
                    progress.tick()
                interrupts.raise_if_pending()  # a Ctrl-C that something swallowed still stops the loop
        except BlfrunError as e:  # the executor is lost, or the store cannot write: nothing more can finish
            out.stopped = str(e)
            executor.stop()
        except KeyboardInterrupt:
            out.interrupted = True
            executor.stop()
            for h in [h for h in inflight if _done(h)]:  # finished before the interrupt: keep them
                try:
                    finish(executor.result(h))
                except (Exception, KeyboardInterrupt):  # cancelled or lost with the pool
                    pass
    out.worker_restarts = getattr(executor, "restarts", 0)
    out.wall_time_s = time.perf_counter() - t0
    if progress is not None:
        progress.close()
    return out
