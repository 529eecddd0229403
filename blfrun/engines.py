"""Simulation engines: integrate a :class:`~blfrun.build.Setup` and return the raw states.

``reference`` runs :func:`blfrun.integrate.dopri5` as plain Python over the numpy closed loop (any robot);
``compiled`` runs the same algorithm jit-compiled over the compiled right-hand side of
:mod:`blfrun.kernel` (the builtin two-link arm, and URDF arms whose joints form a serial chain of revolute
joints, through :mod:`blfrun.kernel_chain`; not runs with departures). Both return a :class:`RawResult`;
everything downstream (signals, metrics, checks, files) is computed from it by the same code.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from blfrun.build import Setup
from blfrun.integrate import dopri5

__all__ = ["RawResult", "integrate_setup", "STEP_LOG_CAPACITY"]

STEP_LOG_CAPACITY = 400_000  # accepted steps kept for between-sample extrema (~32 MB for 10 states)


@dataclass
class RawResult:
    """States at the output samples (and at the stop, if early), the logged steps, and solver facts."""

    t: np.ndarray
    y: np.ndarray
    step_t: np.ndarray
    step_y: np.ndarray
    status: int  # blfrun.integrate.STATUS_*
    code: int  # domain code of the stop (closedloop.CODE_*), 0 otherwise
    t_last: float
    engine: str
    stats: dict = field(default_factory=dict)


def _finish(
    setup: Setup, t_out, y_out, n_out, status, code, t_last, y_last, logs, stats, engine
) -> RawResult:
    t = t_out[:n_out]
    y = y_out[:n_out]
    if t_last > (t[-1] if len(t) else -np.inf) + 1e-15:
        t = np.append(t, t_last)
        y = np.vstack([y, y_last[None, :]])
    log = np.vstack(logs) if logs else np.zeros((0, setup.loop.n_states + 1))
    return RawResult(
        t=t,
        y=y,
        step_t=log[:, 0],
        step_y=log[:, 1:],
        status=int(status),
        code=int(code),
        t_last=float(t_last),
        engine=engine,
        stats={
            "rhs_evaluations": int(stats[0]),
            "steps_accepted": int(stats[1]),
            "steps_rejected_error": int(stats[2]),
            "steps_rejected_domain": int(stats[3]),
            "steps_logged": int(len(log)),
            # between-sample extrema (margins, bounds) are seen only at logged steps
            "step_log_complete": bool(len(log) >= int(stats[1])),
        },
    )


def integrate_reference(setup: Setup, progress: Callable[[float], None] | None = None) -> RawResult:
    """Integrate with the numpy closed loop, in segments so that progress can be reported."""
    sim = setup.scenario.simulation
    loop = setup.loop
    t_out = setup.t_out
    N = loop.n_states
    n_seg = 40 if progress is not None else 1
    bounds = np.unique(np.linspace(0, len(t_out) - 1, n_seg + 1).astype(int))
    y_all = np.zeros((len(t_out), N))
    y_all[0] = setup.y0
    y, h = setup.y0.copy(), 0.0
    total = np.zeros(4, dtype=np.int64)
    logs: list[np.ndarray] = []
    n_done = 1
    status, code, t_last = 0, 0, t_out[0]
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        seg = t_out[a : b + 1]
        step_log = np.zeros((max(0, STEP_LOG_CAPACITY - sum(len(x) for x in logs)), N + 1))
        y_seg, n_seg_out, status, code, t_last, y, stats, h = dopri5(
            loop.rhs, None, y, seg, loop.t_stops, sim.rtol, sim.atol, h, sim.max_step,
            sim.max_steps - int(total[1] + total[2] + total[3]), step_log,
        )  # fmt: skip
        total += stats[:4]
        logs.append(step_log[: stats[4]].copy())
        y_all[a + 1 : a + n_seg_out] = y_seg[1:n_seg_out]
        n_done = a + n_seg_out
        if progress is not None:
            progress(float(seg[n_seg_out - 1] / t_out[-1]))
        if status != 0:
            break
    return _finish(setup, t_out, y_all, n_done, status, code, t_last, y, logs, total, "reference")


def integrate_setup(
    setup: Setup, engine: str = "auto", progress: Callable[[float], None] | None = None
) -> RawResult:
    """Integrate a set-up with the requested engine.

    Parameters
    ----------
    setup : Setup
    engine : {"auto", "compiled", "reference"}
        ``auto`` uses the compiled engine where it supports the robot.
    progress : callable, optional
        Called with the fraction of simulated time done (reference engine only: the compiled one is fast).
    """
    if getattr(setup.loop, "departures", None) is not None:  # realistic departures: numpy engines only
        from blfrun.departures import integrate_departed

        return integrate_departed(setup, engine, progress)
    if engine in ("auto", "compiled"):
        try:
            from blfrun import kernel
        except ImportError:
            kernel = None
        if kernel is not None and kernel.supports(setup):
            out = kernel.integrate(setup)
            return _finish(setup, *out, "compiled")
        if engine == "compiled":
            raise ValueError(
                "the compiled engine supports the builtin two-link arm and serial revolute URDF chains without "
                "[departures]; use engine = 'auto' or 'reference'"
            )
    return integrate_reference(setup, progress)
