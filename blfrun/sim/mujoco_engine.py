"""MuJoCo as an independent plant: the builtin two-link arm simulated by MuJoCo at a fixed timestep, under the
controller sampled with a zero-order hold, exactly as the sampled engine (:mod:`blfrun.sim.sampled`) drives its
own plant.

The arm is generated as MJCF from the scenario's parameters (:func:`twolink_mjcf`: the paper's (45) arm — two
hinges about z, a point mass at each link's end, a massless end-effector body carrying the tip sphere, the site
``ee`` and a force sensor); MuJoCo integrates it with its RK4 at ``simulation.physics_timestep``. At each
controller sample t_k the controller block is evaluated through the public step API
(:class:`blfrun.sim.controller_step.ControllerStep`: compiled for the builtin arm) on MuJoCo's joint state and the
force sensor's reading, τ is held over [t_k, t_{k+1}) and applied as joint forces; the controller state
c = (ζ, ζ̇, θ̂) advances once per sample, as in the sampled engine.

The interaction force: the prescribed f_e(t), and the ``spring`` and ``human`` elements of ``[[environment]]``
(evaluated from MuJoCo's state at each step's start), are applied at the end effector (``xfrc_applied``; MuJoCo's
own Jacobian makes τ_e = Jᵀf_e (4) at every stage of its steps). A ``wall`` is a MuJoCo plane geom in contact
with the tip sphere: its force comes from MuJoCo's contact solver, with the soft-contact parameters that give it
the wall's stiffness and damping (:func:`wall_solref`, at ``simulation.contact_impedance``). The controller
receives what the force sensor between the end-effector body and the second link reads (the sum of every force
on the end effector). The run stops at the box faces (checked after every physics step) or where the controller
cannot evaluate its measurement. See docs/mujoco.md.

``mujoco`` is imported when a run needs it, never at import: without the extra the engine says so
(:meth:`MujocoEngine.supports`).
"""

from __future__ import annotations

import importlib.util
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from blfrun.model.departed import DepartedLoop, HeldInputs
from blfrun.model.domain import CODE_BOX, CODE_NONFINITE, DOMAIN_OK
from blfrun.signals.piecewise import ScalarSignal
from blfrun.sim.controller_step import ControllerStep, OutsideDomain
from blfrun.sim.integrate import STATUS_STOPPED
from blfrun.sim.protocol import RawResult, assemble_result

if TYPE_CHECKING:
    from blfrun.model.blocks.environment import Element
    from blfrun.model.build import Setup
    from blfrun.plant.twolink import TwoLink

__all__ = ["MujocoEngine", "MUJOCO", "MujocoPlant", "twolink_mjcf", "wall_solref", "EXTRA_HINT", "TIP_RADIUS"]

#: what a user without the extra is told
EXTRA_HINT = "MuJoCo is not installed: pip install 'blfrun[mujoco]'"

# a point mass in MuJoCo needs an inertia > 0: this one adds 1e-9 kg·m² to each diagonal entry of M (a relative
# change below 1e-8 on the paper's arm, whose M is of order m·l² = 0.1 kg·m²)
_POINT_INERTIA = 1e-9

#: the radius of the end effector's tip sphere (m); a wall's plane geom sits this far behind the wall, so that
#: MuJoCo's contact distance is the wall's −δ
TIP_RADIUS = 0.005

def twolink_mjcf(robot: TwoLink, timestep: float, walls: Sequence[Element] = (),
                 origin: np.ndarray | None = None, impedance: float = 1e-4) -> str:  # fmt: skip
    """The builtin two-link arm of (45) as an MJCF model: hinges about z, a point mass at each link's end (massless
    visual capsules, no collisions), a massless end-effector body ``ee`` with the tip sphere, the site ``ee`` and a
    force sensor, gravity in the plane, MuJoCo's RK4; each wall (its point and normal in the loop's frame, the box
    centre ``origin`` in the base frame) a plane geom paired with the tip (frictionless, ``condim`` 1) at the
    constraint ``impedance`` d, its ``solref`` set by :func:`wall_solref` once the model is compiled."""
    l1, l2 = robot.l1, robot.l2
    m1, m2 = (float(m) for m in robot.theta_true)
    gx, gy = (float(g) for g in robot.g)
    I = _POINT_INERTIA
    planes, pairs = [], []
    for k, e in enumerate(walls):
        nx, ny = (float(v) for v in e.normal)
        px, py = (float(v) for v in np.asarray(origin, float) + e.anchor - TIP_RADIUS * e.normal)
        planes.append(f'    <geom name="wall{k}" type="plane" pos="{px!r} {py!r} 0" zaxis="{nx!r} {ny!r} 0" '
                      'size="0 0 1" contype="0" conaffinity="0"/>\n')  # fmt: skip
        pairs.append(f'    <pair geom1="tip" geom2="wall{k}" condim="1" solref="-1 0" '
                     f'solimp="{impedance!r} {impedance!r} 0.001 0.5 2"/>\n')  # fmt: skip
    contact = f"  <contact>\n{''.join(pairs)}  </contact>\n" if pairs else ""
    return f"""<mujoco model="blfrun-twolink">
  <option timestep="{timestep!r}" integrator="RK4" gravity="{gx!r} {gy!r} 0"/>
  <worldbody>
{''.join(planes)}    <body name="link1">
      <joint name="q1" type="hinge" axis="0 0 1" damping="0" armature="0"/>
      <inertial pos="{l1!r} 0 0" mass="{m1!r}" diaginertia="{I!r} {I!r} {I!r}"/>
      <geom type="capsule" fromto="0 0 0 {l1!r} 0 0" size="0.01" mass="0" contype="0" conaffinity="0"/>
      <body name="link2" pos="{l1!r} 0 0">
        <joint name="q2" type="hinge" axis="0 0 1" damping="0" armature="0"/>
        <inertial pos="{l2!r} 0 0" mass="{m2!r}" diaginertia="{I!r} {I!r} {I!r}"/>
        <geom type="capsule" fromto="0 0 0 {l2!r} 0 0" size="0.01" mass="0" contype="0" conaffinity="0"/>
        <body name="ee" pos="{l2!r} 0 0">
          <inertial pos="0 0 0" mass="0" diaginertia="0 0 0"/>
          <geom name="tip" type="sphere" size="{TIP_RADIUS!r}" mass="0" contype="0" conaffinity="0"/>
          <site name="ee" size="{TIP_RADIUS!r}"/>
        </body>
      </body>
    </body>
  </worldbody>
{contact}  <sensor>
    <force name="ee_force" site="ee"/>
  </sensor>
</mujoco>
"""


def wall_solref(stiffness: float, damping: float, A: float, d: float) -> tuple[float, float]:
    """MuJoCo's direct ``solref`` (−K·d², −B·d) of a contact that acts as a spring of ``stiffness`` (N/m) and a
    damper of ``damping`` (N·s/m) at the constraint impedance ``d``.

    MuJoCo's contact force f solves (A_c + R) f = a_ref − a₀ for the contact distance r = −δ, with
    a_ref = −B ṙ − K d r, R = (1 − d)/d · A (A its approximate inverse mass of the contact, ``efc_diagA``; A_c the
    exact one) and a₀ the unconstrained r̈; so R f = a_ref − r̈ and f = (K d δ + B δ̇ + δ̈)/R: the wall's law
    k_e δ + b_e δ̇ for K = k_e (1 − d) A / d², B = b_e (1 − d) A / d, on an added mass 1/R = d/((1 − d) A).
    """
    return -stiffness * (1.0 - d) * A, -damping * (1.0 - d) * A


def _available() -> bool:
    return importlib.util.find_spec("mujoco") is not None


class MujocoEngine:
    """The plant simulated by MuJoCo under the sampled controller (see the module docstring)."""

    name = "mujoco"

    def supports(self, setup: Setup) -> str | None:
        """None for the builtin two-link arm with ``departures.sample_rate`` (and no other departure; Kelvin–Voigt
        walls) when MuJoCo is installed, else why not."""
        from blfrun.plant.twolink import TwoLink

        loop = setup.loop
        for k, e in enumerate(loop.params.environment.elements):  # what the scenario asks first, then the install
            if e.kind == "wall/hunt-crossley":
                return (f"environment[{k}] is a hunt-crossley wall: MuJoCo's soft contact is linear in the "
                        "penetration (model = \"kelvin-voigt\" runs on MuJoCo)")  # fmt: skip
        if not _available():
            return EXTRA_HINT
        if type(loop.robot) is not TwoLink:
            return "the mujoco engine runs the builtin two-link arm (URDF robots through MuJoCo are not built yet)"
        if not isinstance(loop, DepartedLoop) or loop.departures.sample_rate is None:
            return "the mujoco engine drives MuJoCo's plant from a sampled controller: set departures.sample_rate"
        d = setup.departures
        others = [name for name, on in (("noise", d.noise is not None), ("force_bias", d.force_bias is not None),
                                         ("torque_limit", d.torque_limit is not None),
                                         ("friction", d.friction is not None), ("spike", d.spike is not None))
                  if on]  # fmt: skip
        if others:
            return f"the mujoco engine models departures.sample_rate only, not departures.{others[0]}"
        period = 1.0 / loop.departures.sample_rate
        steps = period / setup.simulation.physics_timestep
        if abs(steps - round(steps)) > 1e-6 * steps:
            return (f"simulation.physics_timestep = {setup.simulation.physics_timestep:g} s does not divide the "
                    f"control period 1/departures.sample_rate = {period:g} s")  # fmt: skip
        return None

    def integrate(self, setup: Setup, progress: Callable[[float], None] | None = None) -> RawResult:
        """Simulate the set-up; the held inputs are in the result's ``held`` (as the sampled engine's), the force
        sensor's reading and each wall's contact force at the outputs in ``f_e_true`` and ``wall_forces``."""
        reason = self.supports(setup)
        if reason is not None:
            raise ValueError(reason)
        loop: DepartedLoop = setup.loop
        robot, n, N = loop.robot, loop.n, loop.n_states
        dt = float(setup.simulation.physics_timestep)
        env = loop.params.environment
        walls = [e for e in env.elements if e.wall]
        applied = replace(env, elements=tuple(e for e in env.elements if not e.wall))  # springs, humans
        plant = MujocoPlant(robot, dt, walls, loop.params.origin, float(setup.simulation.contact_impedance))
        data = plant.data
        data.qpos[:], data.qvel[:] = setup.y0[:n], setup.y0[n : 2 * n]
        t_out = np.asarray(setup.t_out, float)
        t_end = float(t_out[-1])
        ts = loop.departures.sample_times(t_end)
        per_sample = round((1.0 / loop.departures.sample_rate) / dt)
        force = loop.plant.true_force
        origin, k_c = loop.params.origin, loop.params.k_c
        controller = ControllerStep(setup)  # the public step API: compiled for the builtin arm's controllers
        c = controller.state
        prescribed = ScalarSignal(force)

        def f_applied(t: float) -> np.ndarray:  # the prescribed force and the springs' and humans' on the state
            f = prescribed.evaluate(t)[0]
            if applied:
                q, dq = data.qpos[:n], data.qvel[:n]
                f = f + applied.force(robot.fk(q) - origin, robot.jacobian(q) @ dq, t)
            return f

        y_all = np.zeros((len(t_out), N))
        f_all, w_all = np.zeros((len(t_out), n)), np.zeros((len(t_out), len(walls)))
        y_all[0] = setup.y0
        f_all[0], w_all[0] = plant.measure(f_applied(0.0))
        n_done = 1
        held = [np.zeros((len(ts), n)) for _ in range(3)]
        status, code, t_last, k_done, physics_steps = 0, DOMAIN_OK, 0.0, 0, 0
        eps = 0.5 * dt
        for k, tk in enumerate(ts):
            f_m = plant.measure(f_applied(float(tk)))[0]  # the force sensor's reading
            try:
                controller.step(float(tk), data.qpos[:n], data.qvel[:n], f_m)
            except OutsideDomain as e:
                status, code, t_last = STATUS_STOPPED, e.code, float(tk)
                break
            out, c = controller.last, controller.state
            k_done = k + 1
            held[0][k], held[1][k], held[2][k] = out.tau, out.f, out.f_e
            steps = per_sample if k + 1 < len(ts) else max(1, round((t_end - tk) / dt))
            for j in range(steps):
                t = float(tk) + j * dt
                # the prescribed force at the step's midpoint, held over the step (second order in dt; at its start
                # it lags a ramp by half a step), applied at the end effector: τ_e = Jᵀ f_e (4) by MuJoCo
                plant.step(f_applied(t + 0.5 * dt), out.tau)  # τ under the zero-order hold
                physics_steps += 1
                t_now = float(tk) + (j + 1) * dt
                q, dq = data.qpos[:n], data.qvel[:n]
                if not (np.all(np.isfinite(q)) and np.all(np.isfinite(dq))):
                    status, code, t_last = STATUS_STOPPED, CODE_NONFINITE, t_now
                    break
                if np.any(~(np.abs(robot.fk(q) - origin) < k_c)):  # a box face: the run ends there
                    status, code, t_last = STATUS_STOPPED, CODE_BOX, t_now
                    break
                last = j + 1 == steps
                if not last and n_done < len(t_out) and abs(t_out[n_done] - t_now) < eps:
                    y_all[n_done] = np.concatenate([q, dq, c])  # inside the interval: the held c
                    f_all[n_done], w_all[n_done] = plant.measure(f_applied(t_now))
                    n_done += 1
            if status != 0:
                break
            t_now = float(tk) + steps * dt
            c = controller.state_at(t_now)  # ζ, ζ̇, θ̂ advance once per sample (forward Euler)
            if n_done < len(t_out) and abs(t_out[n_done] - t_now) < eps:  # an output on t_{k+1}: the updated c
                y_all[n_done] = np.concatenate([data.qpos[:n], data.qvel[:n], c])
                f_all[n_done], w_all[n_done] = plant.measure(f_applied(t_now))
                n_done += 1
            if progress is not None and k % max(1, len(ts) // 40) == 0:
                progress(t_now / t_end)
        inputs = HeldInputs(ts[:k_done].copy(), *(h[:k_done] for h in held)) if k_done else None
        if progress is not None:
            progress(1.0)
        # MuJoCo's RK4 evaluates its dynamics 4 times a step; its steps are not logged (a fixed grid)
        counts = np.array([4 * physics_steps, physics_steps, 0, 0], dtype=np.int64)
        last_state = np.concatenate([data.qpos[:n], data.qvel[:n], c])
        raw = assemble_result(N, t_out, y_all, n_done, status, code, t_last if status else t_end, last_state, [],
                              counts, self.name, inputs)  # fmt: skip
        f_out, w_out = f_all[:n_done], w_all[:n_done]
        if len(raw.t) > n_done:  # the stop, after the last output: its state's force
            f_last, w_last = plant.measure(f_applied(raw.t_last))
            f_out, w_out = np.vstack([f_out, f_last]), np.vstack([w_out, w_last])
        return replace(raw, f_e_true=f_out, wall_forces=w_out if walls else None)


class MujocoPlant:
    """The MuJoCo model and data of a run (Model/Data: the model is not changed after :func:`wall_solref`)."""

    def __init__(self, robot: TwoLink, dt: float, walls: Sequence[Element], origin: np.ndarray,
                 impedance: float) -> None:  # fmt: skip
        import mujoco

        self.mujoco = mujoco
        self.model = mujoco.MjModel.from_xml_string(twolink_mjcf(robot, dt, walls, origin, impedance))
        self.data = mujoco.MjData(self.model)
        self.n = robot.n
        ee = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "ee")
        # the end effector's body: a force in xfrc_applied acts at the end effector, and MuJoCo maps it through
        # its own Jacobian at every RK4 stage; the sensor between it and link2 reads every force on it
        self.ee_force = self.data.xfrc_applied[ee]
        self.site = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, "ee")
        sensor = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SENSOR, "ee_force")
        self.reading = self.data.sensordata[self.model.sensor_adr[sensor] : self.model.sensor_adr[sensor] + 3]
        # MuJoCo's A of a tip–wall contact: the bodies' translational inverse weights at qpos0 (the world's is 0)
        A = float(self.model.body_invweight0[ee, 0])
        for k, e in enumerate(walls):
            self.model.pair_solref[k] = wall_solref(float(e.stiffness[0]), float(e.damping[0]), A, impedance)
        self.geoms = [mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, f"wall{k}") for k in range(len(walls))]
        self._wrench = np.zeros(6)
        mujoco.mj_forward(self.model, self.data)

    def step(self, f_e: np.ndarray, tau: np.ndarray) -> None:
        """One physics step under the force ``f_e`` at the end effector and the joint torques ``tau``."""
        n = self.n
        self.ee_force[:n] = f_e
        self.data.qfrc_applied[:n] = tau
        self.mujoco.mj_step(self.model, self.data)

    def measure(self, f_e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(the force sensor's reading as the force on the end effector in the task frame, each wall's normal
        contact force) at the current state, with ``f_e`` applied at the end effector."""
        mj, n = self.mujoco, self.n
        self.ee_force[:n] = f_e
        mj.mj_forward(self.model, self.data)
        # the sensor reads the force link2 exerts on the massless end-effector body, in the site's frame: minus
        # the sum of the forces on that body
        f = -(self.data.site_xmat[self.site].reshape(3, 3) @ self.reading)[:n]
        walls = np.zeros(len(self.geoms))
        for i in range(self.data.ncon):
            g = self.data.contact.geom[i]
            for k, geom in enumerate(self.geoms):
                if geom in (g[0], g[1]):
                    mj.mj_contactForce(self.model, self.data, i, self._wrench)
                    walls[k] += abs(self._wrench[0])  # the normal component, condim 1
        return f, walls


MUJOCO = MujocoEngine()
"""The MuJoCo engine (name ``"mujoco"``); ``engine = "auto"`` never picks it: it is asked for."""
