"""MuJoCo as an independent plant (blfrun.sim.mujoco_engine): the generated MJCF has the builtin arm's dynamics
(MuJoCo's M and bias forces against the closed form), a run under the sampled controller agrees with the sampled
engine's own plant (different integrators: MuJoCo's RK4 at a fixed step, blfrun's DOPRI5 between the samples), and
what the engine does not run it says, with the reason."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import ROOT, cli_in_process

import blfrun
from blfrun.model.build import build
from blfrun.sim import mujoco_engine
from blfrun.sim.engines import integrate_setup, select_engine

mujoco = pytest.importorskip("mujoco", reason="MuJoCo is not installed: pip install 'blfrun[mujoco]'")

SAMPLED = {"departures.sample_rate": 500.0, "simulation.duration": 1.0, "force.onset": 0.2, "force.rise": 0.2,
           "force.hold": 0.3, "force.fall": 0.2}  # fmt: skip


WALL = {"kind": "wall", "point": [0.1, 0.0], "normal": [-1.0, 0.0], "stiffness": 2000.0}


def _setup(**overrides):
    return build(blfrun.load_scenario(ROOT / "scenarios" / "paper.toml", {**SAMPLED, **overrides}))


def _in_contact(robot, origin, rng, k):
    """k joint states whose end effector is 0–20 mm into the wall at x₁ = 0.1 m, with random joint velocities."""
    out = []
    for _ in range(k):
        target = origin + np.array([0.1 + rng.uniform(0.0, 0.02), rng.uniform(-0.1, 0.1)])
        q = np.array([0.5236, 2.0944])
        for _ in range(30):  # Newton on the forward kinematics
            q = q + np.linalg.solve(robot.jacobian(q), target - robot.fk(q))
        out.append((q, rng.normal(scale=0.2, size=2)))
    return out


@pytest.mark.parametrize("impedance", [1e-4, 0.5])
def test_a_mujoco_wall_is_the_walls_law_on_an_added_mass_with_a_negative_control(impedance):
    """MuJoCo's contact force f = k_e δ + b_e δ̇ + δ̈/R, 1/R = d/((1 − d) A) (wall_solref), at states in contact
    with velocities; the same without the added mass is off at d = 0.5 (the derivation matters)."""
    s = _setup(environment=[{**WALL, "damping": 15.0}])
    robot, origin = s.loop.robot, s.loop.params.origin
    wall = s.loop.params.environment.elements[0]
    plant = _plant(s, [wall], impedance)
    A = float(plant.model.body_invweight0[mujoco.mj_name2id(plant.model, mujoco.mjtObj.mjOBJ_BODY, "ee"), 0])
    added = impedance / ((1 - impedance) * A)
    rng = np.random.default_rng(3)
    worst_without, active = 0.0, 0
    for q, dq in _in_contact(robot, origin, rng, 16):
        plant.data.qpos[:], plant.data.qvel[:] = q, dq
        f_applied = rng.normal(scale=5.0, size=2)
        f_sensor, walls = plant.measure(f_applied)
        assert plant.data.ncon == 1 and plant.data.efc_diagA[0] == pytest.approx(A, rel=1e-12)  # MuJoCo's own A
        x = robot.fk(q) - origin
        J = robot.jacobian(q)
        delta, ddelta = wall.penetration(x), -wall.normal @ (J @ dq)
        dddelta = -wall.normal @ (J @ plant.data.qacc)  # MuJoCo's constraint acceleration J q̈ (no J̇ q̇ term)
        law = 2000.0 * delta + 15.0 * ddelta
        if walls[0] == 0.0:  # the contact is not active: what it would give is adhesive (MuJoCo's cone)
            assert law + added * dddelta <= 1e-9
            continue
        active += 1
        assert walls[0] == pytest.approx(law + added * dddelta, rel=1e-9, abs=1e-9)
        worst_without = max(worst_without, abs(walls[0] - law) / law)
        # the sensor reads every force on the end effector: the applied one and the wall's along its normal
        np.testing.assert_allclose(f_sensor, f_applied + walls[0] * wall.normal, rtol=1e-9, atol=1e-9)
    assert active >= 10
    assert worst_without > (1e-2 if impedance == 0.5 else -1.0), worst_without


def _plant(s, walls=(), impedance=1e-4):
    return mujoco_engine.MujocoPlant(s.loop.robot, 1e-4, walls, s.loop.params.origin, impedance)


PLANTS = [
    ("paper.toml", {"robot.gravity": [0.0, 0.0], "robot.masses": [1.5, 0.8], "robot.lengths": [0.3, 0.25]}),
    ("paper.toml", {"robot.gravity": [0.0, -9.81]}),
    ("paper-urdf.toml", {}),  # the same arm through MuJoCo's URDF compiler: point masses, a fixed-joint frame
    ("arm3.toml", {}),  # a spatial arm under gravity, every link 20 % heavier than its URDF
    ("ur5.toml", {}),  # meshes dropped, the wrist's three joints locked, a 2 kg payload at tool0
]


@pytest.mark.parametrize(("name", "overrides"), PLANTS, ids=["twolink", "twolink-gravity", "paper-urdf", "arm3", "ur5"])
def test_mujocos_plant_has_blfruns_true_dynamics_task_frame_and_force_sensor(name, overrides):
    """M, the bias forces and the task frame against blfrun's true plant (the closed form, Pinocchio's true
    model), a force at the end effector acting there (4), and the sensor reading it."""
    if name == "ur5.toml":
        pytest.importorskip("example_robot_data", reason="the UR5 comes from example-robot-data: blfrun[robots]")
    s = build(blfrun.load_scenario(ROOT / "scenarios" / name, {"departures.sample_rate": 500.0, **overrides}))
    robot, n = s.loop.robot, s.loop.n
    plant = _plant(s)
    rng = np.random.default_rng(0)
    M = np.zeros((plant.model.nv, plant.model.nv))
    for _ in range(20):
        q, dq = np.asarray(s.y0[:n]) + rng.normal(scale=0.5, size=n), rng.normal(size=n)
        plant.set_state(q, dq)
        mujoco.mj_forward(plant.model, plant.data)
        mujoco.mj_fullM(plant.model, plant.data, M)  # (MuJoCo ≥ 3.3; before, mj_fullM(model, M, data.qM))
        scale = np.abs(robot.mass_matrix(q)).max()
        # the point inertia 1e-9 kg·m² on the builtin arm's point masses (and the URDF's zero inertias)
        np.testing.assert_allclose(M[np.ix_(plant.dof, plant.dof)], robot.mass_matrix(q), rtol=0, atol=1e-7 * scale)
        bias = robot.coriolis_matrix(q, dq) @ dq + robot.gravity(q)
        np.testing.assert_allclose(plant.data.qfrc_bias[plant.dof], bias, rtol=0,
                                   atol=1e-7 * max(1.0, np.abs(bias).max()))  # fmt: skip
        np.testing.assert_allclose(plant.data.site_xpos[plant.site][plant.axes], robot.fk(q), rtol=0, atol=1e-12)
        # a force at the end effector acts there: q̈ = M⁻¹(Jᵀf − C q̇ − G) (4), and the sensor reads it
        f = rng.normal(scale=3.0, size=n)
        reading, walls = plant.measure(f)
        ddq = robot.forward_dynamics(q, dq, robot.jacobian(q).T @ f)
        np.testing.assert_allclose(plant.data.qacc[plant.dof], ddq, rtol=0, atol=1e-6 * max(1.0, np.abs(ddq).max()))
        np.testing.assert_allclose(reading, f, rtol=0, atol=1e-9 * np.abs(f).max())
        assert walls.shape == (0,)


@pytest.mark.slow
def test_a_run_on_mujoco_agrees_with_the_sampled_engines_plant():
    s = _setup()
    assert select_engine(s, "mujoco") is mujoco_engine.MUJOCO and select_engine(s, "auto").name == "sampled"
    mj, sampled = integrate_setup(s, "mujoco"), integrate_setup(s, "sampled")
    assert mj.status == sampled.status == 0 and mj.engine == "mujoco" and len(mj.t) == len(s.t_out)
    x = s.loop.robot.fk(mj.y[:, :2])
    dev = float(np.abs(x - s.loop.robot.fk(sampled.y[:, :2])).max())
    # measured 3.0e-9 m (1.2e-9 m at a 2e-5 s step; 1.6e-9 m without force): DOPRI5's rtol 1e-8 between the
    # samples, MuJoCo's RK4 at 1e-4 s with the force held over each step at its midpoint, the
    # point masses' 1e-9 kg·m² inertia; the closed loop does not amplify it within the horizon
    assert dev < 1e-7, dev
    np.testing.assert_allclose(mj.held.tau, sampled.held.tau, rtol=0, atol=1e-5 * np.abs(sampled.held.tau).max())
    assert np.abs(x - x[0]).max() > 1e-2  # the arm moved: the agreement is not of two resting states


def test_the_simulate_api_writes_a_mujoco_run_with_its_engine():
    run = blfrun.simulate(blfrun.load_scenario(ROOT / "scenarios" / "paper.toml",
                                               {**SAMPLED, "simulation.engine": "mujoco",
                                                "simulation.duration": 0.2}))  # fmt: skip
    assert run.status == "ok" and run.solver["engine"] == "mujoco"


@pytest.mark.parametrize(("overrides", "words"), [
    ({"departures.sample_rate": None}, "set departures.sample_rate"),
    ({"departures.torque_limit": 5.0}, "not departures.torque_limit"),
    ({"simulation.physics_timestep": 3e-4}, "does not divide the control period"),
    ({"environment": [{**WALL, "model": "hunt-crossley", "damping": 0.1}]}, "is a hunt-crossley wall"),
])  # fmt: skip
def test_what_the_mujoco_engine_does_not_run_it_says(overrides, words):
    overrides = dict(overrides)
    base = {k: v for k, v in SAMPLED.items() if not (k in overrides and overrides[k] is None)}
    overrides = {k: v for k, v in overrides.items() if v is not None}
    s = build(blfrun.load_scenario(ROOT / "scenarios" / "paper.toml", {**base, **overrides}))
    assert words in mujoco_engine.MUJOCO.supports(s)
    with pytest.raises(ValueError, match=words):
        select_engine(s, "mujoco")


def test_the_command_line_refuses_a_hunt_crossley_wall_on_mujoco_naming_the_engine(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text('name = "hc"\n[[environment]]\nkind = "wall"\npoint = [0.1, 0.0]\nnormal = [-1.0, 0.0]\n'
                 'stiffness = 2000.0\nmodel = "hunt-crossley"\n[departures]\nsample_rate = 1000.0\n'
                 '[simulation]\nengine = "mujoco"\nduration = 0.1\n')  # fmt: skip
    r = cli_in_process("simulate", str(p), "--no-report", cwd=tmp_path)
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr == (f"error: {p}: simulation.engine: engine 'mujoco': environment[0] is a hunt-crossley wall: "
                        "MuJoCo's soft contact is linear in the penetration (model = \"kelvin-voigt\" runs on "
                        "MuJoCo)\n")  # fmt: skip
    assert not (tmp_path / "reports").exists()


@pytest.mark.slow
@pytest.mark.parametrize("name", ["paper-urdf.toml", "arm3.toml", "ur5.toml"])
def test_a_urdf_robot_on_mujoco_agrees_with_the_sampled_engines_plant(name):
    if name == "ur5.toml":
        pytest.importorskip("example_robot_data", reason="the UR5 comes from example-robot-data: blfrun[robots]")
    s = build(blfrun.load_scenario(ROOT / "scenarios" / name, {"departures.sample_rate": 1000.0,
                                                               "simulation.duration": 0.5}))  # fmt: skip
    mj, own = integrate_setup(s, "mujoco"), integrate_setup(s, "sampled")
    assert mj.status == own.status == 0
    r = s.loop.robot
    x, x_own = r.fk(mj.y[:, : r.n]), r.fk(own.y[:, : r.n])
    # measured 2.5e-9 (paper-urdf), 1.9e-10 (arm3), 2.5e-11 m (ur5) over 0.5 s: the two integrators
    assert float(np.abs(x - x_own).max()) < 2e-8
    assert np.abs(x - x[0]).max() > 1e-2


def test_a_task_frame_mujoco_has_no_body_for_is_refused_naming_the_file(tmp_path):
    scenario = ROOT / "scenarios" / "paper-urdf.toml"
    r = cli_in_process("simulate", str(scenario), "--set", "robot.frame=ee_joint", "--set",
                       "departures.sample_rate=500", "--set", "simulation.engine=mujoco", "--out", str(tmp_path / "o"),
                       "--no-report", cwd=tmp_path)  # fmt: skip
    assert r.returncode == 2, r.stderr
    urdf = ROOT / "scenarios" / "robots" / "twolink.urdf"
    assert r.stderr.startswith(f"error: {scenario}: simulation.engine: engine 'mujoco': MuJoCo cannot compile {urdf}: ")
    assert "the task frame 'ee_joint' is not a link" in r.stderr and r.stderr.count("\n") == 1
    assert not (tmp_path / "o").exists()


def test_without_the_extra_the_engine_names_it(monkeypatch):
    monkeypatch.setattr(mujoco_engine, "_available", lambda: False)
    assert mujoco_engine.MUJOCO.supports(_setup()) == "MuJoCo is not installed: pip install 'blfrun[mujoco]'"


@pytest.mark.slow
def test_a_wall_run_on_mujoco_agrees_with_the_sampled_engines_wall():
    """The paper's arm pressing on the wall: MuJoCo's plane geom and contact solver against blfrun's Kelvin–Voigt
    wall on its own plant, under the same 1 kHz controller, over the first contact (0.38–0.56 s) and after."""
    s = build(blfrun.load_scenario(ROOT / "scenarios" / "mujoco-wall.toml", {"simulation.duration": 1.0}))
    mj, own = integrate_setup(s, "mujoco"), integrate_setup(s, "sampled")
    assert mj.status == own.status == 0
    robot, origin = s.loop.robot, s.loop.params.origin
    wall = s.loop.params.environment.elements[0]
    x = robot.fk(mj.y[:, :2]) - origin
    assert wall.penetration(x).max() > 0.02  # it pressed 2 cm and more into the wall
    # measured 3.9e-6 m (5.5e-6 m over the scenario's 6 s): the added mass 1/R = 0.3 g at d = 1e-4 dominates (d =
    # 1e-3 gave 5.6e-5 m, 1e-2 5.6e-4 m; halving MuJoCo's step changed nothing), then the two integrators
    dev = float(np.abs(x - (robot.fk(own.y[:, :2]) - origin)).max())
    assert dev < 1e-5, dev
    kv = np.linalg.norm(wall.force(x, np.einsum("rij,rj->ri", robot.jacobian(mj.y[:, :2]), mj.y[:, 2:4])), axis=-1)
    at_samples = mj.wall_forces[: len(mj.t), 0]  # the samples' rows (the logged steps' follow)
    assert at_samples.max() > 50.0 and len(mj.wall_forces) == len(mj.t) + len(mj.step_t)
    np.testing.assert_allclose(at_samples, kv, rtol=0, atol=1e-3 * kv.max())


def test_the_shipped_mujoco_wall_scenario_reports_the_contact_from_mujocos_solver():
    run = blfrun.simulate(blfrun.load_scenario(ROOT / "scenarios" / "mujoco-wall.toml", {"simulation.duration": 0.7}))
    assert run.status == "ok" and run.solver["engine"] == "mujoco"
    m = run.metrics
    assert m["contact_onsets"] == [1] and m["contact_losses"] == [1] and m["contact_peak_force"][0] > 50.0
    f_true = run.signal("f_e_true")
    # the controller's measured force at its samples is the sensor's; the peak is the solver's normal force over
    # every physics step (each one logged)
    assert run.solver["steps_logged"] == run.solver["steps_accepted"] == 7000
    peak = float(np.abs(run.signal("f_e_true", steps=True)[:, 0]).max())
    assert peak == pytest.approx(m["contact_peak_force"][0], rel=1e-12) and peak > np.abs(f_true[:, 0]).max()
    np.testing.assert_allclose(run.signal("f_e"), f_true, rtol=0, atol=1e-9)
