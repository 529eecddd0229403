"""MuJoCo as an independent plant: the builtin two-link arm simulated by MuJoCo at a fixed timestep, under the
controller sampled with a zero-order hold, exactly as the sampled engine (:mod:`blfrun.sim.sampled`) drives its
own plant.

The arm is generated as MJCF from the scenario's parameters (:func:`twolink_mjcf`: the paper's (45) arm — two
hinges about z, a point mass at each link's end, an end-effector site); MuJoCo integrates it with its RK4 at
``simulation.physics_timestep``. At each controller sample t_k the controller block is evaluated through
:func:`blfrun.sim.sampled.sample_controller` on MuJoCo's joint state (the same call the sampled engine makes), τ is
held over [t_k, t_{k+1}) and applied as joint forces, with the prescribed interaction force f_e(t) applied at the
end effector (``xfrc_applied`` at the second link's centre of mass, the end effector: MuJoCo's own Jacobian makes
τ_e = Jᵀf_e (4) at every stage of its steps); the
controller state c = (ζ, ζ̇, θ̂) advances once per sample. The run stops at the box faces (checked after every
physics step) or where the controller cannot evaluate its measurement. See docs/mujoco.md.

``mujoco`` is imported when a run needs it, never at import: without the extra the engine says so
(:meth:`MujocoEngine.supports`).
"""

from __future__ import annotations

import importlib.util
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from blfrun.model.departed import DepartedLoop, HeldInputs
from blfrun.model.domain import CODE_BOX, CODE_NONFINITE, DOMAIN_OK
from blfrun.sim.integrate import STATUS_STOPPED
from blfrun.sim.protocol import RawResult, assemble_result
from blfrun.sim.sampled import sample_controller

if TYPE_CHECKING:
    from blfrun.model.build import Setup
    from blfrun.plant.twolink import TwoLink

__all__ = ["MujocoEngine", "MUJOCO", "twolink_mjcf", "EXTRA_HINT"]

#: what a user without the extra is told
EXTRA_HINT = "MuJoCo is not installed: pip install 'blfrun[mujoco]'"

# a point mass in MuJoCo needs an inertia > 0: this one adds 1e-9 kg·m² to each diagonal entry of M (a relative
# change below 1e-8 on the paper's arm, whose M is of order m·l² = 0.1 kg·m²)
_POINT_INERTIA = 1e-9


def twolink_mjcf(robot: TwoLink, timestep: float) -> str:
    """The builtin two-link arm of (45) as an MJCF model: hinges about z, a point mass at each link's end (massless
    visual capsules, no collisions), the end effector as the site ``ee``, gravity in the plane, MuJoCo's RK4."""
    l1, l2 = robot.l1, robot.l2
    m1, m2 = (float(m) for m in robot.theta_true)
    gx, gy = (float(g) for g in robot.g)
    I = _POINT_INERTIA
    return f"""<mujoco model="blfrun-twolink">
  <option timestep="{timestep!r}" integrator="RK4" gravity="{gx!r} {gy!r} 0"/>
  <worldbody>
    <body name="link1">
      <joint name="q1" type="hinge" axis="0 0 1" damping="0" armature="0"/>
      <inertial pos="{l1!r} 0 0" mass="{m1!r}" diaginertia="{I!r} {I!r} {I!r}"/>
      <geom type="capsule" fromto="0 0 0 {l1!r} 0 0" size="0.01" mass="0" contype="0" conaffinity="0"/>
      <body name="link2" pos="{l1!r} 0 0">
        <joint name="q2" type="hinge" axis="0 0 1" damping="0" armature="0"/>
        <inertial pos="{l2!r} 0 0" mass="{m2!r}" diaginertia="{I!r} {I!r} {I!r}"/>
        <geom type="capsule" fromto="0 0 0 {l2!r} 0 0" size="0.01" mass="0" contype="0" conaffinity="0"/>
        <site name="ee" pos="{l2!r} 0 0" size="0.005"/>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


def _available() -> bool:
    return importlib.util.find_spec("mujoco") is not None


class MujocoEngine:
    """The plant simulated by MuJoCo under the sampled controller (see the module docstring)."""

    name = "mujoco"

    def supports(self, setup: Setup) -> str | None:
        """None for the builtin two-link arm with ``departures.sample_rate`` (and no other departure, no
        ``[[environment]]``) when MuJoCo is installed, else why not."""
        from blfrun.plant.twolink import TwoLink

        if not _available():
            return EXTRA_HINT
        loop = setup.loop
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
        if loop.params.environment:
            return "[[environment]] elements on the mujoco engine are not built yet (walls as MuJoCo geoms)"
        period = 1.0 / loop.departures.sample_rate
        steps = period / setup.simulation.physics_timestep
        if abs(steps - round(steps)) > 1e-6 * steps:
            return (f"simulation.physics_timestep = {setup.simulation.physics_timestep:g} s does not divide the "
                    f"control period 1/departures.sample_rate = {period:g} s")  # fmt: skip
        return None

    def integrate(self, setup: Setup, progress: Callable[[float], None] | None = None) -> RawResult:
        """Simulate the set-up; the held inputs are in the result's ``held`` (as the sampled engine's)."""
        reason = self.supports(setup)
        if reason is not None:
            raise ValueError(reason)
        import mujoco

        loop: DepartedLoop = setup.loop
        robot, n, N = loop.robot, loop.n, loop.n_states
        dt = float(setup.simulation.physics_timestep)
        model = mujoco.MjModel.from_xml_string(twolink_mjcf(robot, dt))
        data = mujoco.MjData(model)
        # the end effector's body: its centre of mass is the site (the point mass at the link's end), so a force in
        # xfrc_applied acts at the end effector, and MuJoCo maps it through its own Jacobian at every RK4 stage
        ee_body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "link2")
        data.qpos[:], data.qvel[:] = setup.y0[:n], setup.y0[n : 2 * n]
        mujoco.mj_forward(model, data)
        c = setup.y0[2 * n :].copy()
        t_out = np.asarray(setup.t_out, float)
        t_end = float(t_out[-1])
        ts = loop.departures.sample_times(t_end)
        per_sample = round((1.0 / loop.departures.sample_rate) / dt)
        force = loop.plant.true_force
        origin, k_c = loop.params.origin, loop.params.k_c
        y_all = np.zeros((len(t_out), N))
        y_all[0] = setup.y0
        n_done = 1
        held = [np.zeros((len(ts), n)) for _ in range(3)]
        status, code, t_last, k_done, physics_steps = 0, DOMAIN_OK, 0.0, 0, 0
        eps = 0.5 * dt
        for k, tk in enumerate(ts):
            out = sample_controller(loop.controller, float(tk), data.qpos[:n].copy(), data.qvel[:n].copy(), c)
            if out.code != DOMAIN_OK:
                status, code, t_last = STATUS_STOPPED, out.code, float(tk)
                break
            k_done = k + 1
            held[0][k], held[1][k], held[2][k] = out.tau, out.f, out.f_e
            steps = per_sample if k + 1 < len(ts) else max(1, round((t_end - tk) / dt))
            for j in range(steps):
                t = float(tk) + j * dt
                # the prescribed force at the step's midpoint, held over the step (second order in dt; at its start
                # it lags a ramp by half a step), applied at the end effector: τ_e = Jᵀ f_e (4) by MuJoCo
                data.xfrc_applied[ee_body, :n] = force.value(np.array(t + 0.5 * dt))
                data.qfrc_applied[:n] = out.tau  # the zero-order hold
                mujoco.mj_step(model, data)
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
                    n_done += 1
            if status != 0:
                break
            c = c + (steps * dt) * out.rate  # ζ, ζ̇, θ̂ advance once per sample (forward Euler)
            t_now = float(tk) + steps * dt
            if n_done < len(t_out) and abs(t_out[n_done] - t_now) < eps:  # an output on t_{k+1}: the updated c
                y_all[n_done] = np.concatenate([data.qpos[:n], data.qvel[:n], c])
                n_done += 1
            if progress is not None and k % max(1, len(ts) // 40) == 0:
                progress(t_now / t_end)
        inputs = HeldInputs(ts[:k_done].copy(), *(h[:k_done] for h in held)) if k_done else None
        if progress is not None:
            progress(1.0)
        # MuJoCo's RK4 evaluates its dynamics 4 times a step; its steps are not logged (a fixed grid)
        counts = np.array([4 * physics_steps, physics_steps, 0, 0], dtype=np.int64)
        last_state = np.concatenate([data.qpos[:n], data.qvel[:n], c])
        return assemble_result(N, t_out, y_all, n_done, status, code, t_last if status else t_end, last_state, [],
                               counts, self.name, inputs)  # fmt: skip


MUJOCO = MujocoEngine()
"""The MuJoCo engine (name ``"mujoco"``); ``engine = "auto"`` never picks it: it is asked for."""
