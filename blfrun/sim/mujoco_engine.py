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
from blfrun.sim.protocol import STEP_LOG_CAPACITY, RawResult, assemble_result

if TYPE_CHECKING:
    from blfrun.model.blocks.environment import Element
    from blfrun.model.build import Setup
    from blfrun.plant.robot import Robot
    from blfrun.plant.twolink import TwoLink
    from blfrun.plant.urdf import UrdfRobot

__all__ = ["MujocoEngine", "MUJOCO", "MujocoPlant", "twolink_mjcf", "urdf_spec", "plant_spec", "wall_solref",
           "EXTRA_HINT", "TIP_RADIUS"]  # fmt: skip

#: what a user without the extra is told
EXTRA_HINT = "MuJoCo is not installed: pip install 'blfrun[mujoco]'"

# a point mass in MuJoCo needs an inertia > 0: this one adds 1e-9 kg·m² to each diagonal entry of M (a relative
# change below 1e-8 on the paper's arm, whose M is of order m·l² = 0.1 kg·m²)
_POINT_INERTIA = 1e-9

#: the radius of the end effector's tip sphere (m); a wall's plane geom sits this far behind the wall, so that
#: MuJoCo's contact distance is the wall's −δ
TIP_RADIUS = 0.005

def twolink_mjcf(robot: TwoLink, timestep: float) -> str:
    """The builtin two-link arm of (45) as an MJCF model: hinges ``q1``, ``q2`` about z, a point mass at each link's
    end (massless visual capsules, no collisions), gravity in the plane, MuJoCo's RK4 (:func:`plant_spec` adds the
    end effector, its sensor and the walls)."""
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
      </body>
    </body>
  </worldbody>
</mujoco>
"""


def urdf_spec(robot: UrdfRobot):
    """A URDF robot through MuJoCo's URDF compiler, as blfrun's true plant (``mujoco.MjSpec``).

    Visual and collision elements are dropped before MuJoCo reads the file (meshes are optional, and contact is
    the walls' alone); links joined by fixed joints stay bodies (the task frame is one); zero inertias get MuJoCo's
    lower bound 1e-9 kg·m² (point masses, as the builtin arm's). Then the model becomes the plant blfrun
    simulates: every mass and inertia times ``mass_scale``, the payload a point mass at the task frame, each
    locked joint removed with its body turned to the locked angle, no joint damping, armature, friction, stiffness
    or limits (blfrun's plant has none), blfrun's gravity.

    Raises
    ------
    ValueError
        MuJoCo's own message when it cannot read the file.
    """
    import xml.etree.ElementTree as ET

    import mujoco

    if robot.urdf_file is None:
        raise ValueError(f"the robot {robot.urdf!r} has no URDF file for MuJoCo to read")
    root = ET.parse(robot.urdf_file).getroot()
    for link in root.iter("link"):
        for tag in ("visual", "collision"):
            for e in link.findall(tag):
                link.remove(e)
    for e in root.findall("mujoco"):
        root.remove(e)
    ET.SubElement(ET.SubElement(root, "mujoco"), "compiler", fusestatic="false", discardvisual="true",
                  boundinertia=repr(_POINT_INERTIA))  # fmt: skip
    spec = mujoco.MjSpec.from_string(ET.tostring(root, encoding="unicode"))
    for body in spec.bodies:
        if body.name != "world":
            body.mass *= robot.mass_scale
            body.inertia = np.asarray(body.inertia) * robot.mass_scale
            body.fullinertia = np.asarray(body.fullinertia) * robot.mass_scale
    for name, angle in robot.locked_joints.items():
        _lock(spec, name, angle)
    for joint in spec.joints:
        for attr in ("damping", "armature", "frictionloss", "stiffness"):  # scalars or arrays, by MuJoCo version
            value = getattr(joint, attr)
            setattr(joint, attr, np.zeros_like(np.asarray(value, dtype=float)) if np.ndim(value) else 0.0)
        joint.limited = mujoco.mjtLimited.mjLIMITED_FALSE
    if robot.payload_mass > 0:
        payload = spec.body(robot.frame).add_body(name="blfrun_payload")
        payload.mass, payload.ipos, payload.inertia = robot.payload_mass, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]
        payload.explicitinertial = True  # a point mass at the frame (the inertia bound: 1e-9 kg·m²)
    spec.option.gravity = np.asarray(robot.g, dtype=float)
    return spec


def _lock(spec, name: str, angle: float) -> None:
    """Remove the 1-DoF joint ``name`` from ``spec``, its body placed where the joint at ``angle`` put it."""
    import mujoco

    joint = spec.joint(name)
    body = joint.parent
    axis = np.asarray(joint.axis, dtype=float) / np.linalg.norm(joint.axis)
    p = np.asarray(joint.pos, dtype=float)
    R_body = np.zeros(9)
    mujoco.mju_quat2Mat(R_body, np.asarray(body.quat, dtype=float))
    R_body = R_body.reshape(3, 3)
    if joint.type == mujoco.mjtJoint.mjJNT_HINGE:  # a turn by angle about the axis through the joint's position
        turn = np.zeros(4)
        mujoco.mju_axisAngle2Quat(turn, axis, angle)
        R = np.zeros(9)
        mujoco.mju_quat2Mat(R, turn)
        body.pos = np.asarray(body.pos, dtype=float) + R_body @ (p - R.reshape(3, 3) @ p)
        q = np.zeros(4)
        mujoco.mju_mulQuat(q, np.asarray(body.quat, dtype=float), turn)
        body.quat = q
    else:  # a slide by angle (m) along the axis
        body.pos = np.asarray(body.pos, dtype=float) + R_body @ (angle * axis)
    spec.delete(joint)


def plant_spec(robot: Robot, timestep: float, walls: Sequence[Element] = (), origin: np.ndarray | None = None,
               impedance: float = 1e-4):  # fmt: skip
    """The MuJoCo model of the plant (``mujoco.MjSpec``): :func:`twolink_mjcf` or :func:`urdf_spec`, with MuJoCo's
    RK4 at ``timestep``, a massless end-effector body ``blfrun_ee`` at the task frame carrying the tip sphere, the
    site ``blfrun_ee`` and the force sensor ``blfrun_ee_force`` between it and its parent, and each wall (its point
    and normal in the loop's frame, the box centre ``origin`` in the base frame) a plane geom paired with the tip
    (frictionless, ``condim`` 1) at the constraint ``impedance`` d, its ``solref`` set by :func:`wall_solref` once
    compiled."""
    import mujoco

    from blfrun.plant.twolink import TwoLink

    if type(robot) is TwoLink:
        spec = mujoco.MjSpec.from_string(twolink_mjcf(robot, timestep))
        parent, at = spec.body("link2"), [robot.l2, 0.0, 0.0]
    else:
        spec = urdf_spec(robot)
        parent, at = spec.body(robot.frame), [0.0, 0.0, 0.0]
        if parent is None:
            raise ValueError(f"the task frame {robot.frame!r} is not a link of {robot.urdf!r}: MuJoCo has bodies for "
                             "links only")  # fmt: skip
    spec.option.timestep = timestep
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_RK4
    ee = parent.add_body(name="blfrun_ee", pos=at)
    # massless, its centre of mass at the task frame (set: an unset one is placed by MuJoCo's compiler, which put
    # it 0.3 m away and with it the point where xfrc_applied acts): the sensor reads the forces on it, nothing else
    ee.mass, ee.ipos, ee.inertia, ee.explicitinertial = 0.0, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], True
    ee.add_geom(name="blfrun_tip", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[TIP_RADIUS, 0, 0], contype=0, conaffinity=0)
    ee.add_site(name="blfrun_ee", size=[TIP_RADIUS, 0, 0])
    spec.add_sensor(name="blfrun_ee_force", type=mujoco.mjtSensor.mjSENS_FORCE, objtype=mujoco.mjtObj.mjOBJ_SITE,
                    objname="blfrun_ee")  # fmt: skip
    axes = _task_axes(robot)
    for k, e in enumerate(walls):
        normal, point = np.zeros(3), np.zeros(3)
        normal[axes] = e.normal
        point[axes] = np.asarray(origin, float) + e.anchor - TIP_RADIUS * e.normal
        turn = np.zeros(4)  # a plane's normal is its z axis
        mujoco.mju_quatZ2Vec(turn, normal)
        spec.worldbody.add_geom(name=f"blfrun_wall{k}", type=mujoco.mjtGeom.mjGEOM_PLANE, pos=point, quat=turn,
                                size=[0, 0, 1], contype=0, conaffinity=0)  # fmt: skip
        spec.add_pair(geomname1="blfrun_tip", geomname2=f"blfrun_wall{k}", condim=1, solref=[-1.0, 0.0],
                      solimp=[impedance, impedance, 0.001, 0.5, 2.0])  # fmt: skip
    return spec


def _task_axes(robot: Robot) -> list[int]:
    """The base-frame axes of the task coordinates (the builtin arm's plane: x, y)."""
    return [int(a) for a in getattr(robot, "task_axes", (0, 1))]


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
        """None for the builtin two-link arm or a URDF robot that MuJoCo compiles, with ``departures.sample_rate``
        (and no other departure; Kelvin–Voigt walls) when MuJoCo is installed, else why not."""
        from blfrun.plant.twolink import TwoLink
        from blfrun.plant.urdf import UrdfRobot

        loop = setup.loop
        for k, e in enumerate(loop.params.environment.elements):  # what the scenario asks first, then the install
            if e.kind == "wall/hunt-crossley":
                return (f"environment[{k}] is a hunt-crossley wall: MuJoCo's soft contact is linear in the "
                        "penetration (model = \"kelvin-voigt\" runs on MuJoCo)")  # fmt: skip
        robot = loop.robot
        if type(robot) not in (TwoLink, UrdfRobot):
            return "the mujoco engine runs the builtin two-link arm and URDF robots, not a plugin's robot"
        if type(robot) is UrdfRobot and (robot.friction_viscous is not None or robot.friction_coulomb is not None):
            return ("robot.friction_viscous / friction_coulomb: the robot's joint friction is not modelled on the "
                    "mujoco engine")  # fmt: skip
        if not _available():
            return EXTRA_HINT
        if type(robot) is UrdfRobot:
            try:
                plant_spec(robot, float(setup.simulation.physics_timestep)).compile()
            except ValueError as e:  # MuJoCo's message: a file it cannot read, a frame it has no body for
                return f"MuJoCo cannot compile {robot.urdf}: {' '.join(str(e).split())}"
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
        """Simulate the set-up; the held inputs are in the result's ``held`` (as the sampled engine's), every
        physics step in its step log, the force sensor's reading and each wall's contact force at the output
        samples and then at the logged steps in ``f_e_true`` and ``wall_forces``."""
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
        plant.set_state(setup.y0[:n], setup.y0[n : 2 * n])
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
                q, dq = plant.q(), plant.dq()
                f = f + applied.force(robot.fk(q) - origin, robot.jacobian(q) @ dq, t)
            return f

        y_all = np.zeros((len(t_out), N))
        f_all, w_all = np.zeros((len(t_out), n)), np.zeros((len(t_out), len(walls)))
        y_all[0] = setup.y0
        measured = plant.measure(f_applied(0.0))  # the sensor and the walls at the current state (its latest step)
        f_all[0], w_all[0] = measured
        n_done = 1
        # every physics step is logged (as the adaptive engines log their accepted steps): the margins and the
        # contact between the output samples, each with the sensor's reading and the walls' forces
        cap = min(STEP_LOG_CAPACITY, len(ts) * per_sample + 1)
        log, log_f, log_w = np.empty((cap, 1 + N)), np.empty((cap, n)), np.empty((cap, len(walls)))
        n_log = 0
        held = [np.zeros((len(ts), n)) for _ in range(3)]
        status, code, t_last, k_done, physics_steps = 0, DOMAIN_OK, 0.0, 0, 0
        eps = 0.5 * dt
        for k, tk in enumerate(ts):
            f_m = measured[0]  # the force sensor's reading at t_k: the interval's last step ended there
            try:
                controller.step(float(tk), plant.q(), plant.dq(), f_m)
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
                q, dq = plant.q(), plant.dq()
                if not (np.all(np.isfinite(q)) and np.all(np.isfinite(dq))):
                    status, code, t_last = STATUS_STOPPED, CODE_NONFINITE, t_now
                    break
                if np.any(~(np.abs(robot.fk(q) - origin) < k_c)):  # a box face: the run ends there
                    status, code, t_last = STATUS_STOPPED, CODE_BOX, t_now
                    break
                last = j + 1 == steps
                measured = plant.measure(f_applied(t_now))
                if n_log < cap:  # inside the interval the held c (the step's end, before the update at t_{k+1})
                    log[n_log, 0], log[n_log, 1:] = t_now, np.concatenate([q, dq, c])
                    log_f[n_log], log_w[n_log] = measured
                    n_log += 1
                if not last and n_done < len(t_out) and abs(t_out[n_done] - t_now) < eps:
                    y_all[n_done] = np.concatenate([q, dq, c])  # inside the interval: the held c
                    f_all[n_done], w_all[n_done] = measured
                    n_done += 1
            if status != 0:
                break
            t_now = float(tk) + steps * dt
            c = controller.state_at(t_now)  # ζ, ζ̇, θ̂ advance once per sample (forward Euler)
            if n_done < len(t_out) and abs(t_out[n_done] - t_now) < eps:  # an output on t_{k+1}: the updated c
                y_all[n_done] = np.concatenate([plant.q(), plant.dq(), c])
                f_all[n_done], w_all[n_done] = measured
                n_done += 1
            if progress is not None and k % max(1, len(ts) // 40) == 0:
                progress(t_now / t_end)
        inputs = HeldInputs(ts[:k_done].copy(), *(h[:k_done] for h in held)) if k_done else None
        if progress is not None:
            progress(1.0)
        # MuJoCo's RK4 evaluates its dynamics 4 times a step; every step is accepted (a fixed grid)
        counts = np.array([4 * physics_steps, physics_steps, 0, 0], dtype=np.int64)
        last_state = np.concatenate([plant.q(), plant.dq(), c])
        raw = assemble_result(N, t_out, y_all, n_done, status, code, t_last if status else t_end, last_state,
                              [log[:n_log]], counts, self.name, inputs)  # fmt: skip
        f_out, w_out = f_all[:n_done], w_all[:n_done]
        if len(raw.t) > n_done:  # the stop, after the last output: its state's force
            f_last, w_last = plant.measure(f_applied(raw.t_last))
            f_out, w_out = np.vstack([f_out, f_last]), np.vstack([w_out, w_last])
        # at the output samples, then at the logged steps (the rows of the run's series)
        f_out, w_out = np.vstack([f_out, log_f[:n_log]]), np.vstack([w_out, log_w[:n_log]])
        return replace(raw, f_e_true=f_out, wall_forces=w_out if walls else None)


class MujocoPlant:
    """The MuJoCo model and data of a run (Model/Data: the model is not changed after :func:`wall_solref`), with
    the joint state and the end effector's force in blfrun's joint order and task axes."""

    def __init__(self, robot: Robot, dt: float, walls: Sequence[Element], origin: np.ndarray,
                 impedance: float) -> None:  # fmt: skip
        import mujoco

        self.mujoco = mujoco
        self.model = plant_spec(robot, dt, walls, origin, impedance).compile()
        self.data = mujoco.MjData(self.model)
        self.n = robot.n
        names = getattr(robot, "joint_names", ["q1", "q2"])  # blfrun's joint order
        ids = [mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, name) for name in names]
        self.qpos = np.array([self.model.jnt_qposadr[i] for i in ids])
        self.dof = np.array([self.model.jnt_dofadr[i] for i in ids])
        self.axes = np.array(_task_axes(robot))
        ee = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "blfrun_ee")
        # the end effector's body: a force in xfrc_applied acts at the end effector, and MuJoCo maps it through
        # its own Jacobian at every RK4 stage; the sensor between it and its parent reads every force on it
        self.ee_force = self.data.xfrc_applied[ee]
        self.site = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, "blfrun_ee")
        sensor = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SENSOR, "blfrun_ee_force")
        self.reading = self.data.sensordata[self.model.sensor_adr[sensor] : self.model.sensor_adr[sensor] + 3]
        # MuJoCo's A of a tip–wall contact: the bodies' translational inverse weights at qpos0 (the world's is 0)
        A = float(self.model.body_invweight0[ee, 0])
        for k, e in enumerate(walls):
            self.model.pair_solref[k] = wall_solref(float(e.stiffness[0]), float(e.damping[0]), A, impedance)
        self.geoms = [mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, f"blfrun_wall{k}")
                      for k in range(len(walls))]  # fmt: skip
        self._wrench = np.zeros(6)
        mujoco.mj_forward(self.model, self.data)

    def set_state(self, q: np.ndarray, dq: np.ndarray) -> None:
        """The joint positions and velocities, in blfrun's order."""
        self.data.qpos[self.qpos], self.data.qvel[self.dof] = q, dq

    def q(self) -> np.ndarray:
        """The joint positions in blfrun's order (a copy)."""
        return self.data.qpos[self.qpos]

    def dq(self) -> np.ndarray:
        """The joint velocities in blfrun's order (a copy)."""
        return self.data.qvel[self.dof]

    def step(self, f_e: np.ndarray, tau: np.ndarray) -> None:
        """One physics step under the force ``f_e`` (task axes) at the end effector and the joint torques ``tau``."""
        self.ee_force[self.axes] = f_e
        self.data.qfrc_applied[self.dof] = tau
        self.mujoco.mj_step(self.model, self.data)

    def measure(self, f_e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(the force sensor's reading as the force on the end effector along the task axes, each wall's normal
        contact force) at the current state, with ``f_e`` applied at the end effector."""
        mj = self.mujoco
        self.ee_force[self.axes] = f_e
        mj.mj_forward(self.model, self.data)
        # the sensor reads the force the parent exerts on the massless end-effector body, in the site's frame:
        # minus the sum of the forces on that body
        f = -(self.data.site_xmat[self.site].reshape(3, 3) @ self.reading)[self.axes]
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
