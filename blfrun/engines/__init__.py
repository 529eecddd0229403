"""Simulation engines: integrate a :class:`~blfrun.build.Setup` and return the raw states.

``reference`` runs :func:`blfrun.integrate.dopri5` as plain Python over the numpy closed loop (any robot);
``compiled`` runs the same algorithm jit-compiled over the compiled right-hand side of
:mod:`blfrun.kernel` (the builtin two-link arm, and URDF arms whose joints form a serial chain of revolute
joints, through :mod:`blfrun.kernel_chain`; not runs with departures). Both return a :class:`RawResult`;
everything downstream (signals, metrics, checks, files) is computed from it by the same code.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from blfrun.build import Setup
from blfrun.engines.base import STEP_LOG_CAPACITY, RawResult, SolverStats, assemble_result
from blfrun.integrate import dopri5

__all__ = ["RawResult", "SolverStats", "integrate_setup", "integrate_reference", "STEP_LOG_CAPACITY"]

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
    return assemble_result(N, t_out, y_all, n_done, status, code, t_last, y, logs, total, "reference")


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
        from blfrun.engines.sampled import SAMPLED

        if engine == "compiled":
            raise ValueError("the compiled engine does not model [departures]; use --engine auto or reference")
        if SAMPLED.supports(setup) is None:
            return SAMPLED.integrate(setup, progress)
        return integrate_reference(setup, progress)
    if engine in ("auto", "compiled"):
        try:
            from blfrun import kernel
        except ImportError:
            kernel = None
        if kernel is not None and kernel.supports(setup):
            out = kernel.integrate(setup)
            return assemble_result(setup.loop.n_states, *out, "compiled")
        if engine == "compiled":
            raise ValueError(
                "the compiled engine supports the builtin two-link arm and serial revolute URDF chains without "
                "[departures]; use engine = 'auto' or 'reference'"
            )
    return integrate_reference(setup, progress)
