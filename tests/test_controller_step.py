"""The public controller step (blfrun.sim.controller_step): a scenario's controller block driven from a loop of
one's own reproduces the sampled engine's run, the compiled and numpy evaluations agree, and what it cannot do it
says."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import ROOT
from scipy.integrate import solve_ivp

import blfrun
from blfrun.model.build import build
from blfrun.sim.controller_step import ControllerStep, OutsideDomain, controller_step
from blfrun.sim.engines import integrate_setup

RATE = 500.0
SAMPLED = {"departures.sample_rate": RATE, "simulation.duration": 1.0, "force.onset": 0.2, "force.rise": 0.2,
           "force.hold": 0.3, "force.fall": 0.2, "simulation.output_dt": 1.0 / RATE}  # fmt: skip


def _scenario(name="paper.toml", **overrides):
    return blfrun.load_scenario(ROOT / "scenarios" / name, {**SAMPLED, **overrides})


@pytest.mark.parametrize("T", [0.15, pytest.param(0.6, marks=pytest.mark.slow)])
def test_driving_the_builtin_plant_through_the_step_reproduces_the_sampled_engines_run(T):
    """The caller's loop: measure, step, hold τ and integrate the plant (scipy's DOP853, an integrator of its
    own) to the next sample; the states at the samples equal the sampled engine's (0.15 s; 0.6 s with the force
    pulse in the slow suite)."""
    s = build(_scenario(**{"simulation.duration": T}))
    robot, force = s.loop.robot, s.loop.force
    ctl = ControllerStep(s)
    assert ctl.engine == "compiled" and ctl.why_not_compiled is None
    ts = np.arange(round(RATE * T)) / RATE
    y = np.array(s.y0[:4], float)
    states = [y.copy()]
    for k, t in enumerate(ts):
        tau = ctl.step(t, y[:2], y[2:], force.value(np.array(t)))

        def plant(tt, yp, tau=tau):
            q, dq = yp[:2], yp[2:]
            return np.r_[dq, robot.forward_dynamics(q, dq, tau + robot.jacobian(q).T @ force.value(np.array(tt)))]

        t1 = ts[k + 1] if k + 1 < len(ts) else T
        y = solve_ivp(plant, (t, t1), y, "DOP853", rtol=1e-11, atol=1e-13).y[:, -1]
        states.append(y.copy())
    engine = integrate_setup(s, "sampled")
    assert engine.status == 0 and len(engine.t) == len(states)
    x, x_engine = robot.fk(np.array(states)[:, :2]), robot.fk(engine.y[:, :2])
    # measured 2.7e-14 m (0.6 s): the same controller on the same states, two tight integrators of the plant
    assert float(np.abs(x - x_engine).max()) < 1e-9
    assert np.abs(x - x[0]).max() > 2e-3  # the arm moved
    np.testing.assert_allclose(ctl.state_at(T), engine.y[-1, 4:], rtol=1e-7, atol=1e-9)


@pytest.mark.parametrize("name", ["paper.toml", "ablation-constant-barrier.toml", "asymmetric-box.toml"])
def test_the_compiled_step_equals_the_numpy_step(name):
    scenario = _scenario(name)
    fast, slow = controller_step(scenario), controller_step(scenario, compiled=False)
    assert fast.engine == "compiled" and slow.engine == "reference"
    rng = np.random.default_rng(2)
    s = build(scenario)
    q0 = np.array(s.y0[:2])
    for k in range(20):
        t = 0.01 * k
        q, dq, f = q0 + rng.normal(scale=2e-3, size=2), rng.normal(scale=0.05, size=2), rng.normal(size=2)
        a, b = fast.step(t, q, dq, f), slow.step(t, q, dq, f)
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-12 * max(1.0, np.abs(b).max()))
        np.testing.assert_allclose(fast.last.rate, slow.last.rate, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(fast.last.f_e, f, rtol=0, atol=0)  # the measured force, as given
    assert np.abs(fast.state - s.y0[4:]).max() > 0  # the state moved


def test_a_measurement_outside_the_domain_raises_and_keeps_the_state():
    ctl = controller_step(_scenario())
    s = build(_scenario())
    q0 = np.array(s.y0[:2])
    ctl.step(0.0, q0, np.zeros(2), np.zeros(2))
    before = ctl.state_at(0.002)
    far = q0 + np.array([0.0, -1.0])  # the end effector far outside the box: the barrier test comes first
    with pytest.raises(OutsideDomain, match="outside the controller's domain: the error z_1 is at its barrier") as e:
        ctl.step(0.002, far, np.zeros(2), np.zeros(2))
    assert e.value.code != 0 and e.value.t == 0.002
    with pytest.raises(ValueError, match="sample times must increase"):
        ctl.step(0.0, q0, np.zeros(2), np.zeros(2))
    np.testing.assert_array_equal(ctl.state_at(0.002), before)


def test_what_the_compiled_step_does_not_run_it_says():
    urdf = controller_step(blfrun.load_scenario(ROOT / "scenarios" / "paper-urdf.toml"))
    assert urdf.engine == "reference" and "builtin two-link" in urdf.why_not_compiled
    ppc = controller_step(blfrun.load_scenario(ROOT / "scenarios" / "ppc.toml"))
    assert ppc.engine == "reference" and "composes only the blf controller" in ppc.why_not_compiled
    with pytest.raises(ValueError, match="does not run this controller: not the builtin two-link robot"):
        ControllerStep(build(blfrun.load_scenario(ROOT / "scenarios" / "paper-urdf.toml")), compiled=True)
    # a wall is in the sensor's reading: the step runs compiled without the environment block
    wall = controller_step(blfrun.load_scenario(ROOT / "scenarios" / "wall-contact.toml"))
    assert wall.engine == "compiled"


@pytest.mark.parametrize("compiled", [True, False])
def test_the_returned_torque_is_the_callers_to_change(compiled):
    """τ changed in place by the caller (a clip, say) changes neither a later step of the same input nor another
    controller of the same set-up (the numpy path returned a view into the loop's memo of its last evaluation)."""
    s = build(_scenario())
    a, b = ControllerStep(s, compiled=compiled), ControllerStep(s, compiled=compiled)
    q0, z = np.array(s.y0[:2]), np.zeros(2)
    tau = a.step(0.0, q0, z, z)
    expected = tau.copy()
    tau[:] = 0.0
    a.reset()
    np.testing.assert_array_equal(a.step(0.0, q0, z, z), expected)
    np.testing.assert_array_equal(b.step(0.0, q0, z, z), expected)


def test_a_non_finite_time_or_a_complex_measurement_is_refused():
    ctl = controller_step(_scenario())
    q0 = np.array(build(_scenario()).y0[:2])
    with pytest.raises(ValueError, match="a sample time must be finite"):
        ctl.step(float("inf"), q0, np.zeros(2), np.zeros(2))
    with pytest.raises(ValueError, match="must be real"):
        ctl.step(0.0, q0 + 0j, np.zeros(2), np.zeros(2))
    with pytest.raises(ValueError, match="2 values"):
        ctl.step(0.0, q0, np.zeros(3), np.zeros(2))
