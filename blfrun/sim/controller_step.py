"""A scenario's controller block as a discrete-time controller for a loop of your own: another simulator's, a
real robot's at 1 kHz, or the MuJoCo engine's.

::

    import blfrun
    ctl = blfrun.controller_step(blfrun.load_scenario("scenarios/paper.toml"))
    for t, q, dq, f in my_loop():            # measured at the sample t_k
        tau = ctl.step(t, q, dq, f)          # τ to hold until the next sample

:meth:`ControllerStep.step` does at each sample what the sampled engine (:mod:`blfrun.sim.sampled`) does: the
controller state c = (ζ, ζ̇, θ̂) first advances by forward Euler over the time since the previous sample
(c ← c + (t_k − t_{k−1}) ċ_{k−1}), then the controller block is evaluated on the measured joints, c and the
measured interaction force — the sensor's reading, which holds any ``[[environment]]`` force, so the block runs
without its environment — and τ (32) is returned. The builtin two-link arm's controller is evaluated by the
compiled two-link kernel's right-hand side (one call, the force a constant signal written in place), any other
by the numpy closed loop; :attr:`ControllerStep.engine` says which, and why when not compiled.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from blfrun.model.departed import DepartedLoop
from blfrun.model.domain import DOMAIN_OK, violation_text
from blfrun.sim.sampled import ControllerSample, sample_controller

if TYPE_CHECKING:
    from blfrun.model.build import Setup
    from blfrun.scenario.schema import Scenario

__all__ = ["ControllerStep", "OutsideDomain", "controller_step"]


class OutsideDomain(ValueError):
    """The controller cannot evaluate (24), (33) on what it measured (say |ξ| ≥ 1): no torque exists there."""

    def __init__(self, t: float, code: int) -> None:
        super().__init__(f"t = {t:g} s: the measured state is outside the controller's domain: {violation_text(code)}")
        self.t, self.code = t, code


class ControllerStep:
    """The controller block of a built set-up, stepped at the samples of a loop of your own.

    Parameters
    ----------
    setup : Setup
        :func:`blfrun.model.build.build`'s set-up; its initial state gives c(0) = (ζ(0), ζ̇(0), θ̂(0)). Its
        departures and engine settings are not used: the caller's loop is the plant and the sensor.
    compiled : bool, optional
        None (default): the compiled kernel when it runs this controller; False: the numpy closed loop; True: the
        compiled kernel or a ValueError saying why not.

    Attributes
    ----------
    engine : str
        ``"compiled"`` or ``"reference"``.
    why_not_compiled : str or None
        Why the compiled kernel does not run this controller (None when it does).
    last : ControllerSample or None
        The last sample's output: τ, the task-space force f (31), the measured f_e, ċ.
    """

    def __init__(self, setup: Setup, compiled: bool | None = None) -> None:
        from blfrun.sim.compiled import twolink_kernel

        loop = setup.loop
        block = loop.controller if isinstance(loop, DepartedLoop) else loop
        self._loop = block.sensing()
        self.n = block.n
        self._c0 = np.array(setup.y0[2 * self.n :], dtype=float)
        self.why_not_compiled = twolink_kernel.controller_reason(self._loop)
        if compiled and self.why_not_compiled is not None:
            raise ValueError(f"the compiled kernel does not run this controller: {self.why_not_compiled}")
        use = self.why_not_compiled is None and compiled is not False
        self.engine = "compiled" if use else "reference"
        self._compiled = twolink_kernel.ControllerArgs(self._loop) if use else None
        self.reset()

    def reset(self) -> None:
        """Back to c(0) and no previous sample."""
        self._c = self._c0.copy()
        self._t: float | None = None
        self.last: ControllerSample | None = None

    @property
    def state(self) -> np.ndarray:
        """c = (ζ, ζ̇, θ̂) the last sample was evaluated on (c(0) before the first), a copy."""
        return self._c.copy()

    def state_at(self, t: float) -> np.ndarray:
        """c at a time ``t`` ≥ the last sample's: what a sample at ``t`` starts from (c_k + (t − t_k) ċ_k)."""
        if self._t is None:
            return self._c.copy()
        out = self.last.rate * (float(t) - self._t)
        out += self._c
        return out

    def step(self, t: float, q: np.ndarray, dq: np.ndarray, f_measured: np.ndarray) -> np.ndarray:
        """τ (32) at the sample ``t`` on the measured joint positions ``q``, velocities ``dq`` and interaction force
        ``f_measured`` (task space, N); hold it until the next sample.

        Raises
        ------
        ValueError
            ``t`` not after the previous sample's.
        OutsideDomain
            The measurement is outside the controller's domain; the controller stays as it was (a later sample
            may be evaluated).
        """
        t = float(t)
        if not np.isfinite(t):
            raise ValueError(f"a sample time must be finite, not {t!r}")
        if self._t is not None and not t > self._t:
            raise ValueError(f"sample times must increase: t = {t!r} s after {self._t!r} s")
        c = self.state_at(t)  # (12), (30) by forward Euler over the hold, as a digital controller
        q, dq, f = _floats(q, self.n), _floats(dq, self.n), _floats(f_measured, self.n)
        if self._compiled is not None:
            out = ControllerSample(*self._compiled.evaluate(t, q, dq, c, f))
        else:
            out = sample_controller(self._loop, t, q, dq, c, f)
        if out.code != DOMAIN_OK:
            raise OutsideDomain(t, out.code)
        self._t, self._c, self.last = t, c, out
        return out.tau


def _floats(a: object, n: int) -> np.ndarray:
    """A measurement as n contiguous float64 values (what the compiled call takes), or a ValueError."""
    if np.iscomplexobj(a):
        raise ValueError("a measurement must be real, not complex")
    out = np.ascontiguousarray(a, dtype=np.float64)
    if out.shape != (n,):
        raise ValueError(f"a measurement of {n} values per joint or task axis was expected, not shape {out.shape}")
    return out


def controller_step(scenario: Scenario, compiled: bool | None = None) -> ControllerStep:
    """:class:`ControllerStep` of a scenario (validated and built as for a run: bad input raises ScenarioError)."""
    from blfrun.model.build import build

    return ControllerStep(build(scenario), compiled)
