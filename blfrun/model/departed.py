"""Realistic departures as blocks around the paper's closed loop: sensor, actuator, unmodelled friction.

The schema of the ``[departures]`` section is :mod:`blfrun.scenario.departures`; this module resolves it to arrays
(:func:`resolve`) and composes the departed loop from a plain :class:`~blfrun.model.loop.ClosedLoop` and three
blocks, in the shape of a block diagram (Drake's ``Saturation``, pyro's controller/plant split):

- :class:`Sensor` — what the controller measures: f_e,meas = f_e + bias (+ the spike, if measured), and at the
  controller samples Gaussian noise on x, ẋ and f_e. Noise on x and ẋ is realised by moving q and q̇ so that
  Ω(q_m) = x + n_x and J(q_m) q̇_m = ẋ + n_ẋ.
- :class:`Actuator` — what the motors deliver: τ_app = clip(τ, −limit, limit).
- :class:`JointFriction` — the unmodelled plant term τ_fric = b q̇ + τ_c tanh(q̇/v_s), outside the regressor.
- :class:`DepartedPlant` — the robot under the true force and the friction:
  M q̈ + C q̇ + G = τ_app + Jᵀ f_e,true − τ_fric, with its own right-hand side for sampled control.

:class:`DepartedLoop` wires them: its ``controller`` is the plain closed loop built on the *measured* force
(every controller signal (12), (13), (16)–(24), (30)–(33) comes from its public :meth:`ClosedLoop.evaluate`);
only q̈ is replaced by the departed plant's. Its ``dV_2`` is still the true derivative of V_2 (28): the closed
form of (29) plus vᵀΔf, where Δf = J^{-T}(τ_app − τ − τ_fric) + f_e,true − f_e,meas is the task-space force the
departures add; that power is the extra signal ``dV_2_departure`` (it is what voids (34)).

Sampled control (a ``sample_rate``) is an engine, :mod:`blfrun.sim.sampled`: it drives the controller with
explicit state (ζ, ζ̇, θ̂), holds τ between samples and returns the held inputs in ``RawResult.held``.
:meth:`DepartedLoop.evaluate` takes them (``held=``) to write the signals of a sampled run — ``tau``, ``f`` and
``f_e`` are the held values of the last sample, ``dV_2`` and ``dV_2_departure`` NaN;
:func:`blfrun.results.simulate.departed_signals` is the one call for any set-up. Nothing here mutates a loop or a
set-up after it is built.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from blfrun.core.errors import ScenarioError
from blfrun.core.sections import finite_per_axis
from blfrun.model.blocks.environment import NO_ENVIRONMENT, Environment
from blfrun.model.domain import CODE_BOX, CODE_NONFINITE, DOMAIN_OK
from blfrun.model.loop import ClosedLoop, LoopParams
from blfrun.plant.robot import Robot
from blfrun.scenario.departures import DeparturesConfig, FrictionConfig, NoiseConfig, SpikeConfig
from blfrun.scenario.forces import PulseForce
from blfrun.signals.piecewise import Signal

if TYPE_CHECKING:
    from blfrun.scenario.schema import Scenario

__all__ = [
    # the schema, re-exported for `from blfrun.model.departed import DeparturesConfig`
    "DeparturesConfig",
    "NoiseConfig",
    "FrictionConfig",
    "SpikeConfig",
    "MAX_SAMPLES",
    "Sensor",
    "Actuator",
    "JointFriction",
    "DepartedPlant",
    "Departures",
    "DepartedLoop",
    "resolve",
    "make_loop",
    "measured_extra",
    "HeldInputs",
]

MAX_SAMPLES = 20_000_000  # controller samples a run may take (sample_rate × duration)


def _mv(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.einsum("...ij,...j->...i", A, b)


# --- the blocks ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Sensor:
    """What the controller measures (None = exact).

    Attributes
    ----------
    bias : ndarray (n,) or None
        Constant bias on the measured f_e (N).
    noise_std : ndarray (3, n) or None
        Standard deviations of the noise on x, ẋ and f_e, drawn at every controller sample.
    seed : int
        Seed of the noise generator: one stream per seed, bit for bit.
    """

    bias: np.ndarray | None = None
    noise_std: np.ndarray | None = None
    seed: int = 0

    def measured_force(self, force: Signal, spike: Signal | None = None) -> Signal:
        """f_e,meas = f_e + bias (+ ``spike``, a force the sensor sees) as a signal."""
        measured = force if self.bias is None else force.shifted(self.bias)
        return measured if spike is None else measured + spike

    def noise_draws(self, count: int, n: int) -> np.ndarray:
        """(count, 3, n) noise on x, ẋ and f_e at each sample (zero without noise)."""
        if self.noise_std is None:
            return np.zeros((count, 3, n))
        rng = np.random.default_rng(self.seed)
        return rng.standard_normal((count, 3, n)) * self.noise_std

    @staticmethod
    def measured_joints(
        robot: Robot, q: np.ndarray, dq: np.ndarray, n_x: np.ndarray, n_dx: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(q_m, q̇_m) with Ω(q_m) = Ω(q) + n_x (Newton, 4 iterations) and J(q_m) q̇_m = J(q) q̇ + n_ẋ."""
        if not (n_x.any() or n_dx.any()):
            return q, dq
        qm = q.copy()
        if n_x.any():
            target = robot.fk(q) + n_x
            for _ in range(4):
                qm = qm + np.linalg.solve(robot.jacobian(qm), target - robot.fk(qm))
        return qm, np.linalg.solve(robot.jacobian(qm), robot.jacobian(q) @ dq + n_dx)


@dataclass(frozen=True)
class Actuator:
    """The motors: a saturation of the commanded torque (None = ideal)."""

    torque_limit: np.ndarray | None = None  # (n,) N·m per joint

    def applied(self, tau: np.ndarray) -> np.ndarray:
        """τ_app = clip(τ, −limit, limit)."""
        lim = self.torque_limit
        return tau if lim is None else np.clip(tau, -lim, lim)


@dataclass(frozen=True)
class JointFriction:
    """Joint friction of the plant that the controller's regressor (5) does not model."""

    viscous: np.ndarray  # (n,) N·m·s/rad
    coulomb: np.ndarray  # (n,) N·m
    smoothing: float = 0.01  # rad/s

    def torque(self, dq: np.ndarray) -> np.ndarray:
        """τ_fric(q̇) = b q̇ + τ_c tanh(q̇/v_s)."""
        return self.viscous * dq + self.coulomb * np.tanh(dq / self.smoothing)


class DepartedPlant:
    """The robot under the departures: M q̈ + C q̇ + G = τ_app + Jᵀ f_e,true − τ_fric.

    Parameters
    ----------
    robot : Robot
    true_force : Signal
        The prescribed force acting on the end-effector (the scenario's, plus an unmeasured or measured spike).
    friction : JointFriction or None
    origin, k_c : ndarray
        Task origin and box half-widths: the plant's own right-hand side stops at the box faces (36).
    environment : Environment
        The ``[[environment]]`` elements: f_e,true adds their force at the plant's true x, ẋ (the sensor measures
        that force, whatever the controller's joint measurement).
    """

    def __init__(
        self,
        robot: Robot,
        true_force: Signal,
        friction: JointFriction | None,
        origin: np.ndarray,
        k_c: np.ndarray,
        environment: Environment = NO_ENVIRONMENT,
    ) -> None:
        self.robot, self.true_force, self.friction = robot, true_force, friction
        self.origin, self.k_c, self.environment = origin, k_c, environment
        self.n = robot.n

    def interaction_force(self, t: np.ndarray | float, q: np.ndarray, dq: np.ndarray, J: np.ndarray) -> np.ndarray:
        """f_e,true at times ``t`` (...,) and joint states (..., n): the prescribed force plus the environment's
        at x = Ω(q) − origin, ẋ = J q̇ (3)."""
        f = self.true_force.value(t)
        if not self.environment:
            return f
        x = self.robot.fk(q) - self.origin
        return f + self.environment.force(x, _mv(J, dq), t)

    def friction_torque(self, dq: np.ndarray) -> np.ndarray:
        """τ_fric(q̇), zero without friction."""
        return np.zeros_like(dq) if self.friction is None else self.friction.torque(dq)

    def acceleration(
        self, t: np.ndarray | float, q: np.ndarray, dq: np.ndarray, J: np.ndarray, tau_applied: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q̈, f_e,true, τ_fric) of the departed plant (1), vectorised over a leading batch axis."""
        f_true = self.interaction_force(t, q, dq, J)
        tau_fric = self.friction_torque(dq)
        tau_total = tau_applied + _mv(np.swapaxes(J, -1, -2), f_true) - tau_fric
        return self.robot.forward_dynamics(q, dq, tau_total), f_true, tau_fric

    def rhs(self, t: float, yp: np.ndarray, tau_applied: np.ndarray, out: np.ndarray) -> int:
        """Right-hand side of [q, q̇] under a held applied torque (:func:`blfrun.sim.integrate.dopri5` convention).

        Returns a :mod:`blfrun.model.domain` code: non-finite state, then the box faces, then a non-finite q̈.
        """
        n = self.n
        q, dq = yp[:n], yp[n:]
        with np.errstate(all="ignore"):
            x = self.robot.fk(q) - self.origin
            if not (np.all(np.isfinite(x)) and np.all(np.isfinite(dq))):
                return CODE_NONFINITE
            outside = ~(np.abs(x) < self.k_c)
            if outside.any():
                return CODE_BOX + int(np.argmax(outside))
            ddq = self.acceleration(t, q, dq, self.robot.jacobian(q), tau_applied)[0]
        if not np.all(np.isfinite(ddq)):
            return CODE_NONFINITE
        out[:n] = dq
        out[n:] = ddq
        return DOMAIN_OK


# --- resolved departures ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Departures:
    """The departures of a scenario as blocks (None = off)."""

    sensor: Sensor
    actuator: Actuator
    friction: JointFriction | None = None
    sample_rate: float | None = None  # Hz: sampled control (blfrun.sim.sampled)
    spike: Signal | None = None
    spike_peak: float = 0.0  # ‖peak‖ of the spike (N)
    spike_measured: bool = True

    def sample_times(self, t_end: float) -> np.ndarray:
        """Controller sample times k/rate in [0, t_end) (at least t = 0)."""
        count = max(1, math.ceil(t_end * self.sample_rate - 1e-9))
        return np.arange(count) / self.sample_rate


def _axis(value: Any, n: int, key: str, src: Any) -> np.ndarray:
    try:
        return finite_per_axis(value, n, key)
    except ValueError as e:
        raise ScenarioError(src, key, str(e)) from None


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
    sensor: dict[str, Any] = {}
    if d.noise is not None:
        sensor["noise_std"] = np.stack(
            [_axis(getattr(d.noise, k), n, f"departures.noise.{k}", src) for k in ("x", "dx", "f_e")]
        )
        sensor["seed"] = d.noise.seed
    if d.force_bias is not None:
        sensor["bias"] = _axis(d.force_bias, n, "departures.force_bias", src)
    kw: dict[str, Any] = {"sample_rate": d.sample_rate}
    if d.friction is not None:
        kw["friction"] = JointFriction(
            _axis(d.friction.viscous, n, "departures.friction.viscous", src),
            _axis(d.friction.coulomb, n, "departures.friction.coulomb", src),
            d.friction.smoothing,
        )
    limit = None if d.torque_limit is None else _axis(d.torque_limit, n, "departures.torque_limit", src)
    if d.spike is not None:
        peak = _axis(d.spike.amplitude, n, "departures.spike.amplitude", src)
        half = 0.5 * d.spike.duration  # the pulse (47) with no plateau: peak 2a at the middle
        pulse = PulseForce(amplitude=(0.5 * peak).tolist(), onset=d.spike.time, rise=half, hold=0.0, fall=half)
        kw.update(spike=pulse.build(n), spike_peak=float(np.linalg.norm(peak)), spike_measured=d.spike.measured)
    return Departures(Sensor(**sensor), Actuator(limit), **kw)


def measured_extra(d: Departures) -> float:
    """What the departures add to the bound F_e of the *measured* force: ‖bias‖ (+ the peak of a measured spike).

    Sensor noise is Gaussian and has no bound.
    """
    bias = d.sensor.bias
    return (0.0 if bias is None else float(np.linalg.norm(bias))) + (
        d.spike_peak if d.spike is not None and d.spike_measured else 0.0
    )


# --- the departed closed loop ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class HeldInputs:
    """What a sampled controller computed at its samples t_k and held until t_{k+1} (rows: samples)."""

    t: np.ndarray  # (K,)
    tau: np.ndarray  # (K, n) commanded torque
    f: np.ndarray  # (K, n) task-space control force (31)
    f_e: np.ndarray  # (K, n) measured force


class DepartedLoop:
    """The closed loop with departures: the controller measures, the plant receives something else.

    Offers the interface of :class:`ClosedLoop` that engines and checks use (``robot``, ``trajectory``,
    ``force`` — the measured one —, ``params``, ``n``, ``p``, ``n_states``, ``split``, ``initial_state``,
    ``Gamma_inv``, ``t_stops``, ``evaluate``, ``domain_code``, ``rhs``), built by composition.

    Parameters
    ----------
    robot, trajectory, params
        As for :class:`ClosedLoop`.
    force : Signal
        The interaction force of the scenario (before bias and spike).
    departures : Departures

    Attributes
    ----------
    controller : ClosedLoop
        The paper's loop on the measured force: the controller block (and the paper's plant, whose q̈ is
        replaced).
    plant : DepartedPlant
    departures : Departures
    """

    def __init__(
        self, robot: Robot, trajectory: Signal, force: Signal, params: LoopParams, departures: Departures
    ) -> None:
        d = departures
        measured = d.sensor.measured_force(force, d.spike if d.spike_measured else None)
        true = force if d.spike is None else force + d.spike
        self.controller = ClosedLoop(robot, trajectory, measured, params)
        self.plant = DepartedPlant(robot, true, d.friction, params.origin, params.k_c, params.environment)
        self.departures = d
        self.t_stops = np.union1d(self.controller.t_stops, true.breakpoints())

    # --- the interface of ClosedLoop, from the controller block ------------------------------------------
    @property
    def robot(self) -> Robot:
        """The plant's robot (true parameters and regressor)."""
        return self.controller.robot

    @property
    def trajectory(self) -> Signal:
        """x_d(t)."""
        return self.controller.trajectory

    @property
    def force(self) -> Signal:
        """The force the controller measures (without the sample noise)."""
        return self.controller.force

    @property
    def true_force(self) -> Signal:
        """The force acting on the plant."""
        return self.plant.true_force

    @property
    def params(self) -> LoopParams:
        """The controller's parameters."""
        return self.controller.params

    @property
    def n(self) -> int:
        """Number of joints (= task axes)."""
        return self.controller.n

    @property
    def p(self) -> int:
        """Number of dynamic parameters."""
        return self.controller.p

    @property
    def n_states(self) -> int:
        """Length of the state vector [q, q̇, ζ, ζ̇, θ̂]."""
        return self.controller.n_states

    @property
    def Gamma_inv(self) -> np.ndarray:
        """Γ⁻¹ of (28)."""
        return self.controller.Gamma_inv

    def split(self, y: np.ndarray) -> tuple[np.ndarray, ...]:
        """(q, q̇, ζ, ζ̇, θ̂) views of a state array."""
        return self.controller.split(y)

    def initial_state(self, q0: np.ndarray, dq0: np.ndarray, theta_hat0: np.ndarray) -> np.ndarray:
        """State at t = 0 (see :meth:`ClosedLoop.initial_state`)."""
        return self.controller.initial_state(q0, dq0, theta_hat0)

    def domain_code(self, sig: dict[str, np.ndarray]) -> int:
        """The controller's domain (:meth:`ClosedLoop.domain_code`) on the departed signals."""
        return self.controller.domain_code(sig)

    # --- evaluation ----------------------------------------------------------------------------------------
    def evaluate(self, t: np.ndarray | float, y: np.ndarray, held: HeldInputs | None = None) -> dict[str, np.ndarray]:
        """Every signal of :meth:`ClosedLoop.evaluate`, with the departed plant's q̈.

        Parameters
        ----------
        t, y
            As for :meth:`ClosedLoop.evaluate`.
        held : HeldInputs, optional
            The inputs a sampled controller held (``RawResult.held`` of :data:`blfrun.sim.sampled.SAMPLED`):
            ``tau``, ``f`` and ``f_e`` are those of the last sample at or before ``t``; ζ, ζ̇, θ̂ do not move
            between samples (their rates in ``dy`` are 0) and ``dV_2``, ``dV_2_departure`` are NaN (V_2 jumps at
            the samples; no closed form of its derivative applies).

        Returns
        -------
        dict
            The keys of :meth:`ClosedLoop.evaluate` plus ``f_e_true`` (the force acting on the plant),
            ``tau_applied`` (after the limits) and ``dV_2_departure`` (vᵀΔf, the power the departures inject).
        """
        n = self.n
        t = np.asarray(t, dtype=float)
        sig = self.controller.evaluate(t, y)
        if held is not None:
            k = np.clip(np.searchsorted(held.t, t, side="right") - 1, 0, len(held.t) - 1)
            sig.update(tau=held.tau[k], f=held.f[k], f_e=held.f_e[k])
        q, dq = sig["q"], sig["dq"]
        J = self.robot.jacobian(q)
        tau_app = self.departures.actuator.applied(sig["tau"])
        ddq, f_true, tau_fric = self.plant.acceleration(t, q, dq, J, tau_app)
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

    #: the right-hand side of the continuous departed loop (:func:`blfrun.sim.integrate.dopri5` convention):
    #: :meth:`ClosedLoop.rhs` over this loop's ``evaluate`` and ``domain_code``
    rhs = ClosedLoop.rhs


def make_loop(
    s: Scenario, robot: Robot, trajectory: Signal, force: Signal, params: LoopParams
) -> tuple[ClosedLoop | DepartedLoop, float]:
    """The closed loop of a scenario, with its departures if any, and the bound of the force it measures.

    Returns
    -------
    loop : ClosedLoop or DepartedLoop
        A plain :class:`ClosedLoop` when no departure is active, else a :class:`DepartedLoop`.
    extra_F_e : float
        :func:`measured_extra` (0 without departures).
    """
    dep = resolve(s)
    if dep is None:
        return ClosedLoop(robot, trajectory, force, params), 0.0
    return DepartedLoop(robot, trajectory, force, params, dep), measured_extra(dep)
