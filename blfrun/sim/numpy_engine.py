"""The reference engine: :func:`blfrun.sim.integrate.dopri5` as plain Python over the numpy closed loop (any robot).

Its right-hand side is :meth:`blfrun.model.loop.ClosedLoop.rhs`: the robot's numpy plant block and the compiled
controller block run over a batch of one. It integrates every continuous-time set-up (sampled control is the
sampled engine's), in segments so that progress can be reported.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from blfrun.model.build import Setup
from blfrun.sim.integrate import dopri5
from blfrun.sim.protocol import STEP_LOG_CAPACITY, RawResult, assemble_result

__all__ = ["REFERENCE", "ReferenceEngine", "integrate_reference"]


def integrate_reference(setup: Setup, progress: Callable[[float], None] | None = None) -> RawResult:
    """Integrate with the numpy closed loop, in segments so that progress can be reported."""
    sim = setup.simulation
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


class ReferenceEngine:
    """The numpy engine: any robot, continuous-time control (with or without unsampled [departures])."""

    name = "reference"

    def supports(self, setup: Setup) -> str | None:
        """None, unless the controller is sampled (the sampled engine's)."""
        departures = getattr(setup.loop, "departures", None)
        if departures is not None and departures.sample_rate is not None:
            return "the controller is sampled ([departures] sample_rate): the sampled engine integrates it"
        return None

    def integrate(self, setup: Setup, progress: Callable[[float], None] | None = None) -> RawResult:
        """:func:`integrate_reference`."""
        return integrate_reference(setup, progress)


REFERENCE = ReferenceEngine()
