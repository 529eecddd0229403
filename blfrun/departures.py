"""Realistic departures from the paper's setting: sampled control, sensor noise, force bias, unmodelled
friction, torque limits and force spikes.

Each departure is optional and off by default; the ``[departures]`` section of a scenario switches them on::

    [departures]
    sample_rate = 200.0            # Hz: controller at a sample rate, zero-order hold on τ
    force_bias = [0.5, 0.0]        # N: constant bias on the measured f_e
    torque_limit = [4.0, 2.0]      # N·m per joint: the plant receives clip(τ, −limit, limit)

    [departures.noise]             # Gaussian sensor noise, drawn at each controller sample (needs sample_rate)
    x = 1e-5                       # std on x (m), per axis
    dx = 1e-4                      # std on ẋ (m/s)
    f_e = 0.05                     # std on f_e (N)
    seed = 1

    [departures.friction]          # unmodelled joint friction in the plant (not in the regressor)
    viscous = [0.05, 0.05]         # N·m·s/rad per joint
    coulomb = [0.02, 0.02]         # N·m per joint, smoothed as τ_c tanh(q̇ / smoothing)

    [departures.spike]             # a raised-cosine force pulse added to the true force, beyond F_e
    time = 15.0                    # s, start
    duration = 0.2                 # s
    amplitude = [0.0, 10.0]        # N, peak per axis
    measured = true                # the force sensor sees it (false: an unmeasured disturbance)

How they enter the loop
-----------------------
The controller sees the *measured* force f_e,meas = f_e + bias (+ spike if measured) (+ noise at samples):
it drives the admittance (12) and is cancelled in (31). The plant receives the *applied* torque
τ_app = clip(τ), the *true* force f_e + spike and the unmodelled friction τ_fric:
M q̈ + C q̇ + G = τ_app + Jᵀ f_e,true − τ_fric. With continuous control this is :class:`DepartedLoop`, a
:class:`~blfrun.closedloop.ClosedLoop` whose evaluation replaces q̈. Its ``dV_2`` is still the true derivative of
V_2 (28): the closed form of (29) plus vᵀΔf, where Δf = J^{-T}(τ_app − τ − τ_fric) + f_e,true − f_e,meas is the
task-space force the departures add; that power is the extra signal ``dV_2_departure`` (it is what voids (34)).

With a ``sample_rate`` the controller runs at samples t_k = k/rate (:func:`integrate_sampled`): at each it
evaluates (24), (30)–(33) on the measured state (noise on x and ẋ is realised by moving q and q̇ so that
Ω(q_m) = x + n_x and J(q_m) q̇_m = ẋ + n_ẋ), holds τ over [t_k, t_{k+1}), advances ζ, ζ̇ and θ̂ once by their
derivatives at t_k (forward Euler, as a digital controller does), and the plant alone is integrated over the
interval by :func:`blfrun.integrate.dopri5` with a right-hand side that stops at the box faces. In the written
time series of a sampled run ``tau``, ``f`` and ``f_e`` are the held values of the last sample; every other signal
is the paper's definition evaluated at the true state with the held controller states; ``dV_2`` and
``dV_2_departure`` are NaN (V_2 jumps at the samples; no closed form of its derivative applies).

Theorem 1 and the departures
----------------------------
:func:`describe` lists the active departures for ``run.extra["departures"]`` and says which void Theorem 1: all
but a *measured* spike (a bounded force the controller measures is just a larger F_e: Assumption 2 still holds,
with the F_e of the set-up raised accordingly). A torque limit voids it only if the run reaches the limit
(``engaged``, known after the run). :func:`theorem_rule` is listed in :data:`blfrun.theory.HYPOTHESIS_RULES`.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Annotated, Any

import numpy as np
from pydantic import Field, model_validator

from blfrun.closedloop import CODE_BOX, CODE_NONFINITE, DOMAIN_OK, ClosedLoop, LoopParams
from blfrun.config import AxisValues, PositiveAxisValues, Section, per_axis
from blfrun.errors import ScenarioError
from blfrun.integrate import dopri5
from blfrun.robots.base import Robot
from blfrun.signals import Signal

if TYPE_CHECKING:
    from blfrun.build import Setup
    from blfrun.engines import RawResult
    from blfrun.run import Run
    from blfrun.scenario import Scenario

__all__ = [
    "DeparturesConfig",
    "NoiseConfig",
    "FrictionConfig",
    "SpikeConfig",
    "Departures",
    "DepartedLoop",
    "make_loop",
    "integrate_departed",
    "integrate_sampled",
    "describe",
    "theorem_rule",
    "MAX_SAMPLES",
]

MAX_SAMPLES = 20_000_000  # controller samples a run may take (sample_rate × duration)

NonNegativeAxisValues = Annotated[float, Field(ge=0)] | list[Annotated[float, Field(ge=0)]]


# --- the scenario section --------------------------------------------------------------------------------------


class NoiseConfig(Section):
    """Gaussian sensor noise, drawn independently at every controller sample (needs ``sample_rate``)."""

    x: NonNegativeAxisValues = Field(0.0, description="Standard deviation of the noise on the measured x (m).")
    dx: NonNegativeAxisValues = Field(0.0, description="Standard deviation of the noise on the measured ẋ (m/s).")
    f_e: NonNegativeAxisValues = Field(0.0, description="Standard deviation of the noise on the measured f_e (N).")
    seed: int = Field(0, ge=0, description="Seed of the noise generator (same seed, same noise, bit for bit).")


class FrictionConfig(Section):
    """Joint friction in the plant that the controller's regressor does not model."""

    viscous: NonNegativeAxisValues = Field(0.0, description="Viscous coefficient per joint (N·m·s/rad).")
    coulomb: NonNegativeAxisValues = Field(0.0, description="Coulomb level τ_c per joint (N·m).")
    smoothing: float = Field(
        0.01, gt=0, description="Velocity scale v_s of the smooth Coulomb law τ_c tanh(q̇/v_s) (rad/s)."
    )


class SpikeConfig(Section):
    """A raised-cosine force pulse added to the true interaction force (beyond the F_e of the force profile)."""

    time: float = Field(15.0, ge=0, description="Start of the spike (s).")
    duration: float = Field(0.2, gt=0, description="Length of the spike (s); the peak is at its middle.")
    amplitude: AxisValues = Field(description="Peak force per task axis (N).")
    measured: bool = Field(
        True, description="true: the force sensor measures the spike; false: an unmeasured disturbance."
    )


class DeparturesConfig(Section):
    """Realistic departures from the paper (each off unless given; see :mod:`blfrun.departures`)."""

    sample_rate: float | None = Field(
        None, gt=0, description="Controller rate (Hz): zero-order hold on τ, states advanced once per sample."
    )
    noise: NoiseConfig | None = Field(None, description="Sensor noise on x, ẋ and f_e (needs `sample_rate`).")
    force_bias: AxisValues | None = Field(None, description="Constant bias on the measured f_e (N), per axis.")
    friction: FrictionConfig | None = Field(None, description="Unmodelled joint friction in the plant.")
    torque_limit: PositiveAxisValues | None = Field(
        None, description="Actuator limits |τ_i| ≤ limit_i per joint (N·m); the plant receives the clipped τ."
    )
    spike: SpikeConfig | None = Field(None, description="A force spike beyond the F_e bound.")

    @model_validator(mode="after")
    def _noise_needs_samples(self) -> DeparturesConfig:
        if self.noise is not None and self.sample_rate is None:
            raise ValueError(
                "noise is drawn at each controller sample: set departures.sample_rate too (e.g. 1000.0 Hz)"
            )
        return self

    @property
    def active(self) -> bool:
        """True when any departure is switched on."""
        return any(getattr(self, k) is not None for k in type(self).model_fields)


# --- resolved departures ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Departures:
    """The departures of a scenario as arrays (per task axis or per joint; None = off)."""

    sample_rate: float | None = None
    noise_std: np.ndarray | None = None  # (3, n): x, ẋ, f_e
    seed: int = 0
    bias: np.ndarray | None = None
    viscous: np.ndarray | None = None
    coulomb: np.ndarray | None = None
    smoothing: float = 0.01
    torque_limit: np.ndarray | None = None
    spike: Signal | None = None
    spike_peak: float = 0.0  # ‖peak‖ of the spike (N)
    spike_measured: bool = True


def _axis(value: Any, n: int, key: str, src: Any) -> np.ndarray:
    try:
        arr = per_axis(value, n, key)
    except ValueError as e:
        raise ScenarioError(src, key, str(e)) from None
    if not np.all(np.isfinite(arr)):
        raise ScenarioError(src, key, f"must be finite, got {value!r}")
    return arr


def resolve(s: Scenario) -> Departures | None:
    """The resolved departures of a scenario, or None when none is active.

    Raises
    ------
    ScenarioError
        On a per-axis list of the wrong length, a non-finite value, too many samples, or the compiled engine.
    """
    d, n, src = s.departures, s.n, s.source
    if not d.active:
        return None
    if s.simulation.engine == "compiled":
        raise ScenarioError(
            src,
            "simulation.engine",
            'the compiled engine does not model [departures]; use engine = "auto" or "reference"',
        )
    if d.sample_rate is not None and d.sample_rate * s.simulation.duration > MAX_SAMPLES:
        raise ScenarioError(
            src,
            "departures.sample_rate",
            f"{d.sample_rate:g} Hz over {s.simulation.duration:g} s is more than {MAX_SAMPLES:.3g} controller samples",
        )
    kw: dict[str, Any] = {"sample_rate": d.sample_rate}
    if d.noise is not None:
        kw["noise_std"] = np.stack(
            [_axis(getattr(d.noise, k), n, f"departures.noise.{k}", src) for k in ("x", "dx", "f_e")]
        )
        kw["seed"] = d.noise.seed
    if d.force_bias is not None:
        kw["bias"] = _axis(d.force_bias, n, "departures.force_bias", src)
    if d.friction is not None:
        kw["viscous"] = _axis(d.friction.viscous, n, "departures.friction.viscous", src)
        kw["coulomb"] = _axis(d.friction.coulomb, n, "departures.friction.coulomb", src)
        kw["smoothing"] = d.friction.smoothing
    if d.torque_limit is not None:
        kw["torque_limit"] = _axis(d.torque_limit, n, "departures.torque_limit", src)
    if d.spike is not None:
        from blfrun.forces import PulseForce

        peak = _axis(d.spike.amplitude, n, "departures.spike.amplitude", src)
        half = 0.5 * d.spike.duration  # the pulse (47) with no plateau: peak 2a at the middle
        pulse = PulseForce(amplitude=(0.5 * peak).tolist(), onset=d.spike.time, rise=half, hold=0.0, fall=half)
        kw.update(spike=pulse.build(n), spike_peak=float(np.linalg.norm(peak)), spike_measured=d.spike.measured)
    return Departures(**kw)


def make_loop(
    s: Scenario, robot: Robot, trajectory: Signal, force: Signal, params: LoopParams
) -> tuple[ClosedLoop, float]:
    """The closed loop of a scenario, with its departures if any, and the bound of the force it measures.

    Returns
    -------
    loop : ClosedLoop
        A plain :class:`ClosedLoop` when no departure is active, else a :class:`DepartedLoop`.
    extra_F_e : float
        What the departures add to the bound F_e of the *measured* force (‖bias‖, plus the spike's peak when
        measured); 0 without departures. Sensor noise is Gaussian and has no bound.
    """
    dep = resolve(s)
    if dep is None:
        return ClosedLoop(robot, trajectory, force, params), 0.0
    return DepartedLoop(robot, trajectory, force, params, dep), _measured_extra(dep)


# --- the departed closed loop ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class HeldInputs:
    """What a sampled controller computed at its samples (rows: samples t_k)."""

    t: np.ndarray  # (K,)
    tau: np.ndarray  # (K, n) commanded
    f: np.ndarray  # (K, n) task-space control force (31)
    f_e: np.ndarray  # (K, n) measured force


def _mv(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.einsum("...ij,...j->...i", A, b)


class DepartedLoop(ClosedLoop):
    """The closed loop with departures: the controller measures, the plant receives something else.

    Parameters
    ----------
    robot, trajectory, params
        As for :class:`ClosedLoop`.
    force : Signal
        The interaction force of the scenario (before bias and spike).
    departures : Departures
    """

    def __init__(
        self, robot: Robot, trajectory: Signal, force: Signal, params: LoopParams, departures: Departures
    ) -> None:
        d = departures
        measured = force if d.bias is None else force.shifted(d.bias)
        true = force
        if d.spike is not None:
            true = true + d.spike
            if d.spike_measured:
                measured = measured + d.spike
        super().__init__(robot, trajectory, measured, params)  # the controller's force is the measured one
        self.true_force = true
        self.departures = d
        self.t_stops = np.union1d(self.t_stops, true.breakpoints())
        self.held: HeldInputs | None = None  # filled by integrate_sampled

    # --- plant ---------------------------------------------------------------------------------------------
    def applied_torque(self, tau: np.ndarray) -> np.ndarray:
        """The torque the actuators deliver: τ clipped to the limits."""
        lim = self.departures.torque_limit
        return tau if lim is None else np.clip(tau, -lim, lim)

    def joint_friction(self, dq: np.ndarray) -> np.ndarray:
        """Unmodelled friction torque τ_fric(q̇) = b q̇ + τ_c tanh(q̇/v_s)."""
        d = self.departures
        if d.viscous is None:
            return np.zeros_like(dq)
        return d.viscous * dq + d.coulomb * np.tanh(dq / d.smoothing)

    def plant_acceleration(self, t, q, dq, J, tau_applied) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q̈, f_e,true, τ_fric) of M q̈ + C q̇ + G = τ_app + Jᵀ f_e,true − τ_fric."""
        f_true = self.true_force.value(t)
        tau_fric = self.joint_friction(dq)
        tau_total = tau_applied + _mv(np.swapaxes(J, -1, -2), f_true) - tau_fric
        return self.robot.forward_dynamics(q, dq, tau_total), f_true, tau_fric

    # --- evaluation ----------------------------------------------------------------------------------------
    def evaluate(self, t: np.ndarray | float, y: np.ndarray) -> dict[str, np.ndarray]:
        """Every signal of :meth:`ClosedLoop.evaluate`, with the plant's q̈ of the departed loop.

        Extra keys: ``f_e_true`` (the force acting on the plant), ``tau_applied`` (after the limits),
        ``dV_2_departure`` (vᵀΔf, the power the departures inject into V_2).
        """
        n = self.n
        t = np.asarray(t, dtype=float)
        sig = super().evaluate(t, y)
        held = self.held
        if held is not None:  # a finished sampled run: the torque was held from the last sample
            k = np.clip(np.searchsorted(held.t, t, side="right") - 1, 0, len(held.t) - 1)
            sig.update(tau=held.tau[k], f=held.f[k], f_e=held.f_e[k])
        q, dq = sig["q"], sig["dq"]
        J = self.robot.jacobian(q)
        tau_app = self.applied_torque(sig["tau"])
        ddq, f_true, tau_fric = self.plant_acceleration(t, q, dq, J, tau_app)
        dy = sig["dy"].copy()
        dy[..., n : 2 * n] = ddq
        if held is not None:
            dy[..., 2 * n :] = 0.0  # ζ, ζ̇, θ̂ are held between samples
            power = np.full(np.shape(sig["V_2"]), np.nan)
            dV2 = power
        else:
            dtau = tau_app - sig["tau"] - tau_fric + _mv(np.swapaxes(J, -1, -2), f_true - sig["f_e"])
            delta_f = np.linalg.solve(np.swapaxes(J, -1, -2), dtau[..., None])[..., 0]  # J^{-T} Δτ
            power = np.einsum("...i,...i->...", sig["v"], delta_f)
            dV2 = sig["dV_2"] + power
        sig.update(dy=dy, f_e_true=f_true, tau_applied=tau_app, dV_2=dV2, dV_2_departure=power)
        return sig

    # --- sampled control -----------------------------------------------------------------------------------
    def sample_times(self, t_end: float) -> np.ndarray:
        """Controller sample times k/rate in [0, t_end)."""
        rate = self.departures.sample_rate
        count = max(1, math.ceil(t_end * rate - 1e-9))
        return np.arange(count) / rate

    def noise_draws(self, count: int) -> np.ndarray:
        """(count, 3, n) noise on x, ẋ and f_e at each sample (zero without noise); one stream per seed."""
        d = self.departures
        if d.noise_std is None:
            return np.zeros((count, 3, self.n))
        rng = np.random.default_rng(d.seed)
        return rng.standard_normal((count, 3, self.n)) * d.noise_std

    def measured_state(self, y: np.ndarray, n_x: np.ndarray, n_dx: np.ndarray) -> np.ndarray:
        """The state the controller sees: q, q̇ moved so that x and ẋ carry the noise (Newton on Ω)."""
        n, robot = self.n, self.robot
        q, dq = y[:n], y[n : 2 * n]
        if not (n_x.any() or n_dx.any()):
            return y
        qm = q.copy()
        if n_x.any():
            target = robot.fk(q) + n_x
            for _ in range(4):
                qm = qm + np.linalg.solve(robot.jacobian(qm), target - robot.fk(qm))
        dqm = np.linalg.solve(robot.jacobian(qm), robot.jacobian(q) @ dq + n_dx)
        return np.concatenate([qm, dqm, y[2 * n :]])

    def controller(self, t: float, y_meas: np.ndarray, f_noise: np.ndarray) -> dict[str, np.ndarray]:
        """The controller's evaluation (24), (30)–(33) at one sample, on a measured state and force."""
        loop: ClosedLoop = self
        if f_noise.any():
            loop = copy.copy(self)
            loop.force = self.force.shifted(f_noise)
        with np.errstate(all="ignore"):
            return ClosedLoop.evaluate(loop, t, y_meas)

    def plant_rhs(self, t: float, yp: np.ndarray, tau_applied: np.ndarray, out: np.ndarray) -> int:
        """Right-hand side of the plant alone, [q, q̇], under a held torque; stops at the box faces."""
        n, P = self.n, self.params
        q, dq = yp[:n], yp[n:]
        with np.errstate(all="ignore"):
            x = self.robot.fk(q) - P.origin
            if not (np.all(np.isfinite(x)) and np.all(np.isfinite(dq))):
                return CODE_NONFINITE
            outside = ~(np.abs(x) < P.k_c)
            if outside.any():
                return CODE_BOX + int(np.argmax(outside))
            ddq = self.plant_acceleration(t, q, dq, self.robot.jacobian(q), tau_applied)[0]
        if not np.all(np.isfinite(ddq)):
            return CODE_NONFINITE
        out[:n] = dq
        out[n:] = ddq
        return DOMAIN_OK


# --- engines ---------------------------------------------------------------------------------------------------


def integrate_departed(
    setup: Setup, engine: str = "auto", progress: Callable[[float], None] | None = None
) -> RawResult:
    """Integrate a set-up with departures: the sampled engine with a sample rate, else the reference engine."""
    from blfrun.engines import integrate_reference

    if engine == "compiled":
        raise ValueError("the compiled engine does not model [departures]; use --engine auto or reference")
    if setup.loop.departures.sample_rate is None:
        return integrate_reference(setup, progress)
    return integrate_sampled(setup, progress)


def integrate_sampled(setup: Setup, progress: Callable[[float], None] | None = None) -> RawResult:
    """Sampled control with zero-order hold (see the module docstring); fills ``setup.loop.held``."""
    from blfrun.engines.base import STEP_LOG_CAPACITY, assemble_result
    from blfrun.integrate import STATUS_STOPPED

    loop: DepartedLoop = setup.loop
    loop.held = None
    sim = setup.scenario.simulation
    n, N = loop.n, loop.n_states
    t_out = setup.t_out
    t_end = float(t_out[-1])
    ts = loop.sample_times(t_end)
    noise = loop.noise_draws(len(ts))
    force_stops = loop.true_force.breakpoints()
    y_all = np.zeros((len(t_out), N))
    y_all[0] = setup.y0
    n_done = 1
    held_tau, held_f, held_fe = (np.zeros((len(ts), n)) for _ in range(3))
    yp, ctrl = setup.y0[: 2 * n].copy(), setup.y0[2 * n :].copy()
    total = np.zeros(4, dtype=np.int64)
    logs: list[np.ndarray] = []
    n_logged = 0
    h, status, code, t_last = 0.0, 0, 0, 0.0
    eps = 1e-9 / loop.departures.sample_rate
    k_done = 0
    for k, tk in enumerate(ts):
        tk1 = float(ts[k + 1]) if k + 1 < len(ts) else t_end
        y_meas = loop.measured_state(np.concatenate([yp, ctrl]), noise[k, 0], noise[k, 1])
        sig = loop.controller(float(tk), y_meas, noise[k, 2])
        code = loop.domain_code(sig)
        if code != DOMAIN_OK:  # the controller cannot evaluate (24), (33) on what it measures
            status, t_last = STATUS_STOPPED, float(tk)
            break
        k_done = k + 1
        held_tau[k], held_f[k], held_fe[k] = sig["tau"], sig["f"], sig["f_e"]
        j_lo = int(np.searchsorted(t_out, tk + eps, side="right"))
        j_hi = int(np.searchsorted(t_out, tk1 + eps, side="right"))
        inner = t_out[j_lo:j_hi]
        ends_on_output = len(inner) > 0 and inner[-1] >= tk1 - eps
        seg = np.concatenate([[tk], inner[:-1] if ends_on_output else inner, [tk1]])
        stops = force_stops[np.searchsorted(force_stops, tk, "right") : np.searchsorted(force_stops, tk1, "left")]
        step_log = np.zeros((max(0, min(256, STEP_LOG_CAPACITY - n_logged)), 2 * n + 1))
        y_seg, n_seg, status, code, t_last, yp, stats, h = dopri5(
            loop.plant_rhs,
            loop.applied_torque(sig["tau"]),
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
            logs.append(np.hstack([step_log[: stats[4]], np.broadcast_to(ctrl, (int(stats[4]), len(ctrl)))]))
            n_logged += int(stats[4])
        # outputs strictly inside the interval carry the held controller states
        n_inner = min(n_seg - 1, len(seg) - 2)
        y_all[j_lo : j_lo + n_inner] = np.hstack([y_seg[1 : 1 + n_inner], np.broadcast_to(ctrl, (n_inner, len(ctrl)))])
        n_done = j_lo + n_inner
        if status != 0:
            break
        ctrl = ctrl + (tk1 - tk) * sig["dy"][2 * n :]  # ζ, ζ̇, θ̂ advance once per sample (forward Euler)
        if ends_on_output:  # an output on t_{k+1} sees the states updated there
            y_all[n_done] = np.concatenate([yp, ctrl])
            n_done += 1
        if progress is not None and k % max(1, len(ts) // 40) == 0:
            progress(tk1 / t_end)
    loop.held = HeldInputs(ts[:k_done].copy(), held_tau[:k_done], held_f[:k_done], held_fe[:k_done]) if k_done else None
    if progress is not None:
        progress(1.0)
    return assemble_result(
        N, t_out, y_all, n_done, status, code, t_last, np.concatenate([yp, ctrl]), logs, total, "sampled"
    )


# --- what the run's summary says -------------------------------------------------------------------------------


def _fmt(a: Any) -> str:
    a = np.atleast_1d(np.asarray(a, dtype=float))
    return f"{a[0]:g}" if np.all(a == a[0]) else "[" + ", ".join(f"{v:g}" for v in a) + "]"


def describe(s: Scenario) -> list[dict[str, Any]]:
    """The active departures of a scenario, a priori (before any run).

    Returns
    -------
    list of dict
        One entry per active departure, in a fixed order (``sample_rate``, ``noise``, ``force_bias``,
        ``friction``, ``torque_limit``, ``spike``), each with ``name``, ``setting`` (the scenario's table or value,
        as JSON), ``summary`` (one line), ``voids_theorem1`` (bool; for ``torque_limit`` true a priori, settled by
        :func:`run_report`) and ``reason`` (why it voids Theorem 1, or why it does not).
    """
    d = s.departures
    if not d.active:
        return []
    out: list[dict[str, Any]] = []

    def add(name: str, summary: str, voids: bool, reason: str) -> None:
        value = getattr(d, name)
        setting = value.model_dump(mode="json") if isinstance(value, Section) else value
        out.append({"name": name, "setting": setting, "summary": summary, "voids_theorem1": voids, "reason": reason})

    if d.sample_rate is not None:
        add(
            "sample_rate",
            f"controller at {d.sample_rate:g} Hz with zero-order hold on τ",
            True,
            "Theorem 1 is proved for continuous-time control; a sampled controller with zero-order hold is not "
            "covered (V_2 jumps at the samples and (29) does not hold between them)",
        )
    if d.noise is not None:
        nz = d.noise
        add(
            "noise",
            f"sensor noise (std) x {_fmt(nz.x)} m, ẋ {_fmt(nz.dx)} m/s, f_e {_fmt(nz.f_e)} N, seed {nz.seed}",
            True,
            "the controller uses noisy x, ẋ and f_e; Theorem 1 assumes exact measurements (f_e cancels "
            "exactly in (31) and z, v are the true errors)",
        )
    if d.force_bias is not None:
        add(
            "force_bias",
            f"bias {_fmt(d.force_bias)} N on the measured f_e",
            True,
            "the bias is not cancelled in (31): a persistent unmodelled force the proof of (34) has no term for",
        )
    if d.friction is not None:
        fr = d.friction
        add(
            "friction",
            f"unmodelled joint friction: viscous {_fmt(fr.viscous)} N·m·s/rad, Coulomb {_fmt(fr.coulomb)} N·m",
            True,
            "the plant's friction is outside the controller's regressor, so Property 3 (5) does not hold",
        )
    if d.torque_limit is not None:
        add(
            "torque_limit",
            f"actuator limits |τ| ≤ {_fmt(d.torque_limit)} N·m",
            True,
            "where the commanded torque exceeds a limit, the plant receives less than (32) and the cancellations "
            "of (29) fail (Theorem 1 holds only while the limits are not reached)",
        )
    if d.spike is not None:
        sp = d.spike
        peak = float(np.linalg.norm(np.atleast_1d(np.asarray(sp.amplitude, dtype=float))))
        what = "measured" if sp.measured else "unmeasured"
        reason = (
            "a bounded force the controller measures is cancelled in (31) and shapes x_r like any other: "
            "Assumption 2 holds with F_e raised by the spike's peak, so Theorem 1 still applies"
            if sp.measured
            else "an unmeasured force is a disturbance the controller cannot cancel; (29)–(34) have no term for it"
        )
        add(
            "spike",
            f"{what} force spike, peak {peak:.4g} N at t = {sp.time + sp.duration / 2:g} s ({sp.duration:g} s long)",
            not sp.measured,
            reason,
        )
    return out


def run_report(setup: Setup, run: Run) -> list[dict[str, Any]]:
    """:func:`describe` completed with what the run showed (for ``run.extra["departures"]``).

    Adds to ``torque_limit``: ``engaged`` (did the commanded τ exceed a limit at any output sample or step),
    ``max_abs_tau_commanded`` (per joint) and ``voids_theorem1 = engaged``; to ``spike``: ``peak`` (N) and
    ``F_e`` (the profile's bound it exceeds); to ``sample_rate``: ``samples`` (how many the run took) and
    ``stopped_at_sample`` (the run ended because the controller, evaluating what it *measured* at a sample, left its
    domain, e.g. a noisy |ξ| ≥ 1, rather than the true state reaching the box face between samples).
    """
    out = describe(setup.scenario)
    loop = setup.loop
    for entry in out:
        if entry["name"] == "torque_limit":
            tau = np.vstack([_columns(run.data, "tau", loop.n), _columns(run.steps, "tau", loop.n)])
            top = np.max(np.abs(tau), axis=0) if len(tau) else np.zeros(loop.n)
            engaged = bool(np.any(top > loop.departures.torque_limit))
            entry.update(engaged=engaged, max_abs_tau_commanded=top.tolist(), voids_theorem1=engaged)
        elif entry["name"] == "spike":
            entry.update(peak=loop.departures.spike_peak, F_e=setup.F_e - _measured_extra(loop.departures))
        elif entry["name"] == "sample_rate":
            rate, ev = loop.departures.sample_rate, run.event or {}
            at_sample = ev.get("kind") in ("barrier", "resolution", "non-finite") and abs(
                ev["time"] * rate - round(ev["time"] * rate)
            ) < 1e-6 * max(1.0, ev["time"] * rate)
            entry.update(samples=0 if loop.held is None else len(loop.held.t), stopped_at_sample=bool(at_sample))
    return out


def _measured_extra(d: Departures) -> float:
    return (0.0 if d.bias is None else float(np.linalg.norm(d.bias))) + (
        d.spike_peak if d.spike is not None and d.spike_measured else 0.0
    )


def _columns(frame: Any, stem: str, n: int) -> np.ndarray:
    return np.column_stack([frame[f"{stem}_{i + 1}"].to_numpy() for i in range(n)]) if len(frame) else np.zeros((0, n))


def theorem_rule(s: Scenario, robot: Robot) -> str | None:
    """Why the scenario's departures void Theorem 1 (for :data:`blfrun.theory.HYPOTHESIS_RULES`), or None."""
    reasons = [f"{d['summary']}: {d['reason']}" for d in describe(s) if d["voids_theorem1"]]
    return "; ".join(reasons) or None
