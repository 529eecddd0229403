"""MuJoCo as an independent plant (blfrun.sim.mujoco_engine): the generated MJCF has the builtin arm's dynamics
(MuJoCo's M and bias forces against the closed form), a run under the sampled controller agrees with the sampled
engine's own plant (different integrators: MuJoCo's RK4 at a fixed step, blfrun's DOPRI5 between the samples), and
what the engine does not run it says, with the reason."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import ROOT

import blfrun
from blfrun.model.build import build
from blfrun.sim import mujoco_engine
from blfrun.sim.engines import integrate_setup, select_engine

mujoco = pytest.importorskip("mujoco", reason="MuJoCo is not installed: pip install 'blfrun[mujoco]'")

SAMPLED = {"departures.sample_rate": 500.0, "simulation.duration": 1.0, "force.onset": 0.2, "force.rise": 0.2,
           "force.hold": 0.3, "force.fall": 0.2}  # fmt: skip


def _setup(**overrides):
    return build(blfrun.load_scenario(ROOT / "scenarios" / "paper.toml", {**SAMPLED, **overrides}))


@pytest.mark.parametrize("gravity", [(0.0, 0.0), (0.0, -9.81)])
def test_the_mjcf_arm_has_the_closed_forms_mass_matrix_and_bias_forces(gravity):
    s = _setup(**{"robot.gravity": list(gravity), "robot.masses": [1.5, 0.8], "robot.lengths": [0.3, 0.25]})
    robot = s.loop.robot
    model = mujoco.MjModel.from_xml_string(mujoco_engine.twolink_mjcf(robot, 1e-4))
    data = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    M = np.zeros((2, 2))
    for _ in range(20):
        q, dq = rng.uniform(-np.pi, np.pi, 2), rng.normal(size=2)
        data.qpos[:], data.qvel[:] = q, dq
        mujoco.mj_forward(model, data)
        mujoco.mj_fullM(model, data, M)  # (MuJoCo ≥ 3.3; before, mj_fullM(model, M, data.qM))
        np.testing.assert_allclose(M, robot.mass_matrix(q), rtol=1e-7, atol=1e-8)  # the point inertia: 1e-9
        bias = robot.coriolis_matrix(q, dq) @ dq + robot.gravity(q)
        np.testing.assert_allclose(data.qfrc_bias, bias, rtol=1e-7, atol=1e-8)
        site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "ee")
        np.testing.assert_allclose(data.site_xpos[site][:2], robot.fk(q), rtol=0, atol=1e-14)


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
    ({"environment": [{"kind": "spring", "stiffness": 10.0}]}, None),
])  # fmt: skip
def test_what_the_mujoco_engine_does_not_run_it_says(overrides, words):
    overrides = dict(overrides)
    base = {k: v for k, v in SAMPLED.items() if not (k in overrides and overrides[k] is None)}
    overrides = {k: v for k, v in overrides.items() if v is not None}
    if "environment" in overrides:  # with [departures] refused at build already, naming environment
        with pytest.raises(blfrun.ScenarioError, match="environment"):
            build(blfrun.load_scenario(ROOT / "scenarios" / "paper.toml", {**base, **overrides}))
        return
    s = build(blfrun.load_scenario(ROOT / "scenarios" / "paper.toml", {**base, **overrides}))
    assert words in mujoco_engine.MUJOCO.supports(s)
    with pytest.raises(ValueError, match=words):
        select_engine(s, "mujoco")


def test_a_urdf_robot_is_refused_with_the_reason():
    s = build(blfrun.load_scenario(ROOT / "scenarios" / "paper-urdf.toml", {"departures.sample_rate": 500.0}))
    assert "builtin two-link arm" in mujoco_engine.MUJOCO.supports(s)


def test_without_the_extra_the_engine_names_it(monkeypatch):
    monkeypatch.setattr(mujoco_engine, "_available", lambda: False)
    assert mujoco_engine.MUJOCO.supports(_setup()) == "MuJoCo is not installed: pip install 'blfrun[mujoco]'"
