"""The compiled engine: the closed loop of the builtin two-link arm (:mod:`blfrun.sim.compiled.twolink_kernel`) or of a
URDF
serial chain of revolute joints (:mod:`blfrun.sim.compiled.chain_kernel`) as one numba function, integrated by
:func:`blfrun.sim.integrate.dopri5` compiled with it. Both kernels compose their plant block with the compiled
controller block of :mod:`blfrun.model.blocks.controller`.

Also here: :func:`integrate_many` (batches, in parallel), :func:`rhs_function` (the compiled right-hand side as
a Python callable) and :func:`solve_ivp_reference` (an independent DOP853 solution over it, the accuracy
reference of the compiled engine).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from blfrun.model.build import Setup
from blfrun.sim.compiled import chain_kernel as chain
from blfrun.sim.compiled import twolink_kernel as twolink
from blfrun.sim.protocol import RawResult

__all__ = ["COMPILED", "CompiledEngine", "kernel_of", "integrate", "integrate_many", "outputs",
           "rhs_function", "solve_ivp_reference"]  # fmt: skip

_KERNELS = (twolink, chain)


def kernel_of(setup: Setup):
    """The kernel module (:mod:`~blfrun.sim.compiled.twolink_kernel` or :mod:`~blfrun.sim.compiled.chain_kernel`) that
    integrates
    ``setup``, or None."""
    for k in _KERNELS:
        if k.supports(setup) is None:
            return k
    return None


class CompiledEngine:
    """The compiled engine: the builtin two-link arm and URDF chains of revolute joints, no [departures]."""

    name = "compiled"

    def supports(self, setup: Setup) -> str | None:
        """None when a compiled kernel integrates ``setup``, else the reasons of both kernels."""
        reasons = [k.supports(setup) for k in _KERNELS]
        if any(r is None for r in reasons):
            return None
        P = setup.loop.params
        plugin = _plugin_robot(setup) or P.barrier.compiled_reason()
        if plugin is not None:
            return plugin
        for block in (P.controller, P.environment):  # the builtin arm with a block its closed form does not compose
            if block.compiled_reason(closed_form=True) in reasons:
                return block.compiled_reason(closed_form=True)
        if getattr(setup.loop, "departures", None) is not None:
            return reasons[0]
        return "the compiled engine supports the builtin two-link arm and serial revolute URDF chains with 2 or 3 " \
               f"task axes ({'; '.join(r for r in reasons if r)})"

    def integrate(self, setup: Setup, progress: Callable[[float], None] | None = None) -> RawResult:
        """Integrate ``setup``; ``progress`` receives the fraction of simulated time done between the kernel's
        chunks (:func:`blfrun.sim.compiled.kernel_loop.integrate_in_chunks`)."""
        return integrate(setup, progress)


COMPILED = CompiledEngine()


def _plugin_robot(setup: Setup) -> str | None:
    """Why a robot from a plugin cannot be compiled (the kernels hold only the builtin plants), or None."""
    from blfrun.core import plugins
    section = setup.robot_model
    owner = next((p for p in plugins.plugins_of("blfrun.robots") if p.obj is section), None)
    if owner is None:
        return None
    return f"the robot kind {plugins.kind_of(section)!r} comes from a plugin ({owner.dist}): the compiled kernels " \
           "run only the builtin two-link arm and URDF chains, so it runs on the reference engine"


def _kernel(setup: Setup):
    k = kernel_of(setup)
    if k is None:
        raise ValueError(f"the compiled engine cannot integrate this set-up: {COMPILED.supports(setup)}")
    return k


def integrate(setup: Setup, progress: Callable[[float], None] | None = None) -> RawResult:
    """Integrate a set-up with its compiled kernel (``progress``: see :meth:`CompiledEngine.integrate`)."""
    return _kernel(setup).integrate(setup, progress)


def integrate_many(setups, workers: int | None = None, batch_log_rows: int = 65_536) -> list[RawResult]:
    """Integrate many set-ups: two-link ones in one parallel batch (``numba.prange`` over runs), URDF chains on
    threads. Every result is identical to :func:`integrate` of its set-up.

    Parameters
    ----------
    setups : sequence of Setup
    workers : int, optional
        Threads to use (default: numba's default, the number of cores). With 1 the runs are integrated one
        after the other in this thread, outside the parallel loop: a process that never starts numba's
        thread pool (OpenMP) can still fork — a sweep's worker processes, or a process that starts a pool.
    batch_log_rows : int
        Step-log rows reserved per two-link run in the parallel loop
        (:func:`blfrun.sim.compiled.twolink_kernel.integrate_many`).
    """
    setups = list(setups)
    if workers == 1:
        return [_kernel(s).integrate(s) for s in setups]
    res: list[RawResult | None] = [None] * len(setups)
    groups: dict[object, list[int]] = {}
    for i, s in enumerate(setups):
        groups.setdefault(_kernel(s), []).append(i)
    for k, idx in groups.items():
        batch = [setups[i] for i in idx]
        out = k.integrate_many(batch, workers, batch_log_rows) if k is twolink else k.integrate_many(batch, workers)
        for i, r in zip(idx, out, strict=True):
            res[i] = r
    return res  # type: ignore[return-value]


def outputs(setup: Setup, t: np.ndarray, y: np.ndarray) -> np.ndarray | None:
    """Every written signal at times ``t`` and states ``y`` by the compiled kernel's right-hand side: the matrix
    of :func:`blfrun.model.layout.series_columns` (see :func:`blfrun.sim.compiled.twolink_kernel.outputs`), or None
    when the
    set-up's kernel has no compiled output evaluation (URDF chains: their runs are evaluated by the numpy
    closed loop)."""
    k = _kernel(setup)
    return k.outputs(setup, t, y) if k is twolink else None


def rhs_function(setup: Setup):
    """The compiled right-hand side of ``setup`` as a Python callable ``f(t, y, args, out) -> code``, in the
    calling convention of :meth:`blfrun.model.loop.ClosedLoop.rhs` (``args`` is ignored)."""
    return _kernel(setup).rhs_function(setup)


def solve_ivp_reference(setup: Setup, method: str = "DOP853", rtol: float = 1e-10, atol: float = 1e-12) -> np.ndarray:
    """States at ``setup.t_out`` from :func:`scipy.integrate.solve_ivp` over the compiled right-hand side.

    The independent accuracy reference of the compiled engine: a different integrator (DOP853 by default, at
    tight tolerances), run piecewise between the loop's discontinuities ``t_stops`` (each piece starting from the
    state the previous one reached). A stage outside the domain returns NaN, which makes scipy shrink the step.
    Returns an array (len(t_out), number of states); rows past a failure are NaN.
    """
    from scipy.integrate import solve_ivp

    f = rhs_function(setup)
    N = len(setup.y0)
    out = np.zeros(N)

    def fun(t, y):
        if f(t, y, None, out) != 0:
            return np.full(N, np.nan)
        return out.copy()

    t_out = np.asarray(setup.t_out, float)
    t0, t1 = t_out[0], t_out[-1]
    stops = [t for t in np.asarray(setup.loop.t_stops, float) if t0 < t < t1]
    bounds = [t0, *stops, t1]
    Y = np.full((len(t_out), N), np.nan)
    Y[0] = setup.y0
    y = np.asarray(setup.y0, float)
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        sel = np.nonzero((t_out > a) & (t_out <= b))[0]
        t_eval = np.union1d(t_out[sel], [b])
        sol = solve_ivp(fun, (a, b), y, method=method, rtol=rtol, atol=atol, t_eval=t_eval)
        if sol.status != 0:
            break
        Y[sel] = sol.y.T[np.searchsorted(t_eval, t_out[sel])]
        y = sol.y[:, -1]
    return Y
