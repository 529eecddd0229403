"""The sampled-control engine: the controller at a sample rate, a zero-order hold on τ, the plant in between.

The controller is a discrete-time block with explicit state c = (ζ, ζ̇, θ̂) (pyro's ``DynamicController``);
the plant is continuous (Drake's ``ZeroOrderHold`` between them). At each sample t_k = k/rate:

1. the :class:`~blfrun.model.departed.Sensor` measures: q, q̇ moved so that x and ẋ carry the sample's noise, and
   f_e,meas + the sample's force noise, with the ``[[environment]]`` force at the plant's true state
   (:meth:`ClosedLoop.sensing <blfrun.model.loop.ClosedLoop.sensing>`);
2. the controller block is evaluated through its public :meth:`ClosedLoop.evaluate` on [q_m, q̇_m, c] — (12),
   (13), (16)–(24), (30)–(33), nothing re-derived here; a measurement outside its domain (say a noisy |ξ| ≥ 1)
   stops the run at t_k;
3. τ is held over [t_k, t_{k+1}); the :class:`~blfrun.model.departed.DepartedPlant` alone is integrated over the
   interval by :func:`blfrun.sim.integrate.dopri5` under the applied (clipped) torque, stopping at the box faces;
4. c advances once by its rate at t_k (forward Euler, as a digital controller does): c ← c + (t_{k+1} − t_k) ċ.

Outputs strictly inside an interval carry the held c; an output on t_{k+1} the updated one. The held τ, f and
f_e travel in :attr:`RawResult.held <blfrun.sim.protocol.RawResult.held>`;
:func:`blfrun.results.simulate.departed_signals` writes the run's signals from them. The set-up is not modified.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from blfrun.model.departed import DepartedLoop, HeldInputs
from blfrun.model.domain import DOMAIN_OK
from blfrun.model.loop import ClosedLoop
from blfrun.sim.integrate import STATUS_STOPPED, dopri5
from blfrun.sim.protocol import STEP_LOG_CAPACITY, RawResult, assemble_result

if TYPE_CHECKING:
    from blfrun.model.build import Setup

__all__ = ["ControllerSample", "SampledEngine", "SAMPLED", "sample_controller"]

_LOG_CHUNK = 256  # accepted plant steps logged per sample interval at most


class ControllerSample(NamedTuple):
    """The controller block's output at one sample (a named tuple: made at every sample of a 1 kHz loop)."""

    code: int  # domain code of the measured state (blfrun.model.domain); 0 inside
    tau: np.ndarray  # (n,) commanded torque (32)
    f: np.ndarray  # (n,) task-space control force (31)
    f_e: np.ndarray  # (n,) the force it measured
    rate: np.ndarray  # (2n + p,) ċ = (ζ̇, ζ̈, dθ̂/dt): (12), (30)


def sample_controller(
    controller: ClosedLoop, t: float, q_m: np.ndarray, dq_m: np.ndarray, c: np.ndarray, f_e: np.ndarray | None = None
) -> ControllerSample:
    """Evaluate the controller block at one sample on a measured joint state, its own state c = (ζ, ζ̇, θ̂) and,
    when given, the force sensor's reading ``f_e`` (else the controller's force signal and environment)."""
    n = controller.n
    with np.errstate(all="ignore"):
        sig = controller.evaluate(t, np.concatenate([q_m, dq_m, c]), f_e)
    # copies: the evaluation is the loop's memo of its last state, which a caller changing τ in place would change
    return ControllerSample(controller.domain_code(sig), sig["tau"].copy(), sig["f"].copy(), sig["f_e"].copy(),
                            sig["dy"][2 * n :].copy())  # fmt: skip


class SampledEngine:
    """Sampled control with zero-order hold on τ (see the module docstring); runs departed loops with a rate."""

    name = "sampled"

    def supports(self, setup: Setup) -> str | None:
        """None for a set-up with ``departures.sample_rate``, else why not."""
        loop = setup.loop
        if not isinstance(loop, DepartedLoop) or loop.departures.sample_rate is None:
            return "the sampled engine runs scenarios with departures.sample_rate (continuous control otherwise)"
        return None

    def integrate(self, setup: Setup, progress: Callable[[float], None] | None = None) -> RawResult:
        """Integrate the set-up; the held inputs are in the result's ``held``."""
        reason = self.supports(setup)
        if reason is not None:
            raise ValueError(reason)
        loop: DepartedLoop = setup.loop
        dep, plant, sensor, robot = loop.departures, loop.plant, loop.departures.sensor, loop.robot
        sim = setup.simulation
        n, N = loop.n, loop.n_states
        t_out = setup.t_out
        t_end = float(t_out[-1])
        ts = dep.sample_times(t_end)
        noise = sensor.noise_draws(len(ts), n)
        force_noise = bool(noise[:, 2].any())
        env = loop.params.environment
        controller = loop.controller.sensing()  # a sensor's reading is its force (with the environment's)
        force_stops = np.union1d(plant.true_force.breakpoints(), env.breakpoints())
        y_all = np.zeros((len(t_out), N))
        y_all[0] = setup.y0
        n_done = 1
        held_tau, held_f, held_fe = (np.zeros((len(ts), n)) for _ in range(3))
        yp, c = setup.y0[: 2 * n].copy(), setup.y0[2 * n :].copy()  # plant state, controller state
        total = np.zeros(4, dtype=np.int64)
        logs: list[np.ndarray] = []
        n_logged = 0
        h, status, code, t_last = 0.0, 0, 0, 0.0
        eps = 1e-9 / dep.sample_rate
        k_done = 0
        for k, tk in enumerate(ts):
            tk1 = float(ts[k + 1]) if k + 1 < len(ts) else t_end
            f_m = None  # the sensor's f_e at this sample: f_e,meas + n_f + the environment's at the true state
            if force_noise or env:
                f_m = loop.force.value(np.array(float(tk))) + noise[k, 2]
                if env:
                    J = robot.jacobian(yp[:n])
                    f_m = f_m + env.force(robot.fk(yp[:n]) - loop.params.origin, J @ yp[n:], float(tk))
            q_m, dq_m = sensor.measured_joints(robot, yp[:n], yp[n:], noise[k, 0], noise[k, 1])
            out = sample_controller(controller, float(tk), q_m, dq_m, c, f_m)
            code = out.code
            if code != DOMAIN_OK:  # the controller cannot evaluate (24), (33) on what it measures
                status, t_last = STATUS_STOPPED, float(tk)
                break
            k_done = k + 1
            held_tau[k], held_f[k], held_fe[k] = out.tau, out.f, out.f_e
            j_lo = int(np.searchsorted(t_out, tk + eps, side="right"))
            j_hi = int(np.searchsorted(t_out, tk1 + eps, side="right"))
            inner = t_out[j_lo:j_hi]
            ends_on_output = len(inner) > 0 and inner[-1] >= tk1 - eps
            seg = np.concatenate([[tk], inner[:-1] if ends_on_output else inner, [tk1]])
            stops = force_stops[np.searchsorted(force_stops, tk, "right") : np.searchsorted(force_stops, tk1, "left")]
            step_log = np.zeros((max(0, min(_LOG_CHUNK, STEP_LOG_CAPACITY - n_logged)), 2 * n + 1))
            y_seg, n_seg, status, code, t_last, yp, stats, h = dopri5(
                plant.rhs,
                dep.actuator.applied(out.tau),  # zero-order hold on the applied torque
                yp,
                seg,
                stops,
                sim.rtol,
                sim.atol,
                h,
                min(sim.max_step, (tk1 - tk) * (1 + 1e-9)),  # a little over: a whole step lands on t_{k+1}
                sim.max_steps - int(total[1:].sum()),
                step_log,
            )
            total += stats[:4]
            if stats[4]:
                logs.append(np.hstack([step_log[: stats[4]], np.broadcast_to(c, (int(stats[4]), len(c)))]))
                n_logged += int(stats[4])
            # outputs strictly inside the interval carry the held controller state
            n_inner = min(n_seg - 1, len(seg) - 2)
            y_all[j_lo : j_lo + n_inner] = np.hstack([y_seg[1 : 1 + n_inner], np.broadcast_to(c, (n_inner, len(c)))])
            n_done = j_lo + n_inner
            if status != 0:
                break
            c = c + (tk1 - tk) * out.rate  # ζ, ζ̇, θ̂ advance once per sample (forward Euler)
            if ends_on_output:  # an output on t_{k+1} sees the state updated there
                y_all[n_done] = np.concatenate([yp, c])
                n_done += 1
            if progress is not None and k % max(1, len(ts) // 40) == 0:
                progress(tk1 / t_end)
        held = HeldInputs(ts[:k_done].copy(), held_tau[:k_done], held_f[:k_done], held_fe[:k_done]) if k_done else None
        if progress is not None:
            progress(1.0)
        return assemble_result(
            N, t_out, y_all, n_done, status, code, t_last, np.concatenate([yp, c]), logs, total, self.name, held
        )


SAMPLED = SampledEngine()
"""The sampled-control engine (name ``"sampled"``)."""
