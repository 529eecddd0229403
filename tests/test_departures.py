"""Realistic departures: validation, the departed loop's physics, the sampled engine, reproducibility, and what the
run's summary says about Theorem 1."""

from __future__ import annotations

import json

import numpy as np
import pytest
from helpers import ROOT, make_scenario

import blfrun
from blfrun.core.errors import ScenarioError
from blfrun.model.build import build
from blfrun.model.departed import Actuator, DepartedLoop, JointFriction, Sensor
from blfrun.model.loop import ClosedLoop
from blfrun.results.departures_summary import describe, theorem_rule
from blfrun.scenario.schema import scenario_hash
from blfrun.sim.engines import integrate_setup

SHORT = {"duration": 0.4, "output_dt": 0.01, "engine": "reference"}
NOISE = {"x": 1e-5, "dx": 1e-4, "f_e": 0.05, "seed": 7}


def run(departures: dict, **sections):
    sections.setdefault("simulation", SHORT)
    return blfrun.simulate(make_scenario(departures=departures, **sections))


# --- the section -----------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("departures", "key", "needle"),
    [
        ({"noise": {"x": 1e-5}}, "departures", "set departures.sample_rate too"),
        ({"sample_rate": -5.0}, "departures.sample_rate", "greater than 0"),
        ({"torque_limit": [1.0, 2.0, 3.0]}, "departures.torque_limit", "needs 1 or 2 values"),
        ({"torque_limit": 0.0}, "departures.torque_limit", "greater than 0"),
        ({"friction": {"viscous": -0.1}}, "departures.friction.viscous", "greater than or equal to 0"),
        ({"spike": {"time": 1.0}}, "departures.spike.amplitude", "Field required"),
        ({"force_bias": [1.0, 0.0, 2.0]}, "departures.force_bias", "needs 1 or 2 values"),
        ({"sample_rate": 1e9}, "departures.sample_rate", "controller samples"),
        ({"spike": {"amplitude": 5.0, "measured": "yes please"}}, "departures.spike.measured", "boolean"),
    ],
)
def test_invalid_departures_name_their_key(departures, key, needle):
    with pytest.raises(ScenarioError) as e:
        build(make_scenario(departures=departures))
    assert e.value.key == key and needle in e.value.message, e.value


def test_the_compiled_engine_refuses_departures():
    with pytest.raises(ScenarioError) as e:
        build(make_scenario(departures={"force_bias": 0.1}, simulation={"engine": "compiled"}))
    assert e.value.key == "simulation.engine"
    setup = build(make_scenario(departures={"force_bias": 0.1}))
    from blfrun.sim.compiled.kernels import COMPILED
    from blfrun.sim.engines import integrate_setup

    assert "does not model [departures]" in COMPILED.supports(setup)
    with pytest.raises(ValueError, match="compiled engine does not model"):
        integrate_setup(setup, "compiled")


def test_no_departures_is_the_paper_loop_with_the_same_hash():
    plain, empty = make_scenario(), make_scenario(departures={})
    assert type(build(empty).loop) is ClosedLoop
    assert scenario_hash(plain) == scenario_hash(empty) and "departures" not in empty.resolved_dict()
    assert describe(empty.departures) == [] and theorem_rule(build(empty)) is None
    on = make_scenario(departures={"sample_rate": 100.0})
    assert scenario_hash(on) != scenario_hash(plain) and on.resolved_dict()["departures"]["sample_rate"] == 100.0


# --- the blocks ------------------------------------------------------------------------------------------------


def test_actuator_friction_and_sensor_blocks():
    act = Actuator(np.array([1.0, 2.0]))
    tau = np.array([[3.0, -3.0], [0.5, 1.0]])
    np.testing.assert_array_equal(act.applied(tau), [[1.0, -2.0], [0.5, 1.0]])
    assert Actuator().applied(tau) is tau  # the ideal actuator passes τ through
    fr = JointFriction(np.array([0.1, 0.2]), np.array([0.05, 0.0]), 0.01)
    np.testing.assert_allclose(fr.torque(np.array([0.02, -1.0])), [0.1 * 0.02 + 0.05 * np.tanh(2.0), -0.2])
    setup = build(make_scenario())
    robot, q, dq = setup.robot, setup.y0[:2], np.array([0.3, -0.2])
    n_x, n_dx = np.array([1e-4, -2e-4]), np.array([1e-3, 0.0])
    qm, dqm = Sensor.measured_joints(robot, q, dq, n_x, n_dx)
    np.testing.assert_allclose(robot.fk(qm), robot.fk(q) + n_x, rtol=0, atol=1e-14)
    np.testing.assert_allclose(robot.jacobian(qm) @ dqm, robot.jacobian(q) @ dq + n_dx, rtol=0, atol=1e-14)
    assert Sensor.measured_joints(robot, q, dq, 0 * n_x, 0 * n_dx)[0] is q
    sensor = Sensor(bias=np.array([0.5, -0.5]), noise_std=np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 2.0]]), seed=4)
    t = np.linspace(0.0, 20.0, 9)
    np.testing.assert_array_equal(
        sensor.measured_force(setup.loop.force).value(t), setup.loop.force.value(t) + [0.5, -0.5]
    )
    draws = sensor.noise_draws(500, 2)
    np.testing.assert_array_equal(draws, Sensor(noise_std=sensor.noise_std, seed=4).noise_draws(500, 2))
    assert np.all(draws[:, :2] == 0) and 1.5 < draws[:, 2, 1].std() < 2.5


# --- the continuous departed loop ------------------------------------------------------------------------------


def test_inactive_limits_leave_every_signal_unchanged():
    """A departed loop whose departures never act (a huge torque limit, zero friction) is the paper's loop."""
    base = build(make_scenario())
    dep = build(make_scenario(departures={"torque_limit": 1e9, "friction": {"viscous": 0.0, "coulomb": 0.0}}))
    assert isinstance(dep.loop, DepartedLoop) and type(dep.loop.controller) is ClosedLoop
    rng = np.random.default_rng(0)
    y = base.y0 + 0.01 * rng.standard_normal((5, len(base.y0)))
    t = np.linspace(0.0, 12.0, 5)
    a, b = base.loop.evaluate(t, y), dep.loop.evaluate(t, y)
    for k in a:
        np.testing.assert_allclose(b[k], a[k], rtol=1e-12, atol=1e-12, err_msg=k)
    np.testing.assert_allclose(b["dV_2_departure"], 0.0, atol=1e-12)


def test_the_plant_gets_the_true_force_clipped_torque_and_friction():
    s = make_scenario(
        departures={
            "torque_limit": [2.0, 1.0],
            "force_bias": [0.3, -0.2],
            "friction": {"viscous": 0.1, "coulomb": 0.05},
            "spike": {"time": 0.1, "duration": 0.2, "amplitude": [0.0, 8.0], "measured": False},
        }
    )
    setup = build(s)
    loop, robot = setup.loop, setup.robot
    t, y = 0.2, setup.y0 + np.r_[0.0, 0.0, 0.4, -0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    sig = loop.evaluate(t, y)
    base = loop.controller.evaluate(t, y)  # the controller's view
    np.testing.assert_allclose(sig["f_e"], base["f_e"])  # measured: f_e + bias, no spike (unmeasured)
    np.testing.assert_allclose(sig["f_e_true"] - sig["f_e"], np.r_[-0.3, 8.0 + 0.2])  # spike peak at t = 0.2
    np.testing.assert_allclose(sig["tau_applied"], np.clip(sig["tau"], [-2, -1], [2, 1]))
    q, dq = y[:2], y[2:4]
    J = robot.jacobian(q)
    fric = 0.1 * dq + 0.05 * np.tanh(dq / 0.01)
    ddq = robot.forward_dynamics(q, dq, sig["tau_applied"] + J.T @ sig["f_e_true"] - fric)
    np.testing.assert_allclose(sig["dy"][2:4], ddq, rtol=1e-12)
    np.testing.assert_allclose(sig["dy"][4:], base["dy"][4:])  # ζ, θ̂ follow the controller's measured force
    assert setup.F_e == pytest.approx(2 * np.linalg.norm([1.0, 2.0]) + np.linalg.norm([0.3, -0.2]))


def test_dV2_is_the_true_derivative_with_departures():
    """dV_2 = (29) + vᵀΔf equals the finite difference of V_2 along a run with every continuous departure."""
    r = run(
        {
            "force_bias": [0.5, -0.5],
            "friction": {"viscous": 0.05, "coulomb": 0.02},
            "torque_limit": 30.0,
            "spike": {"time": 0.05, "duration": 0.2, "amplitude": [3.0, 0.0], "measured": False},
        },
        simulation={"duration": 0.3, "output_dt": 5e-4, "rtol": 1e-11, "atol": 1e-13, "engine": "reference"},
    )
    d = r.data
    fd = np.gradient(d["V_2"].to_numpy(), d["t"].to_numpy())[2:-2]
    dv = d["dV_2"].to_numpy()[2:-2]
    power = d["dV_2_departure"].to_numpy()[2:-2]
    assert np.abs(power).max() > 1e-2 * np.abs(dv).max()  # the departures matter here
    np.testing.assert_allclose(fd, dv, atol=2e-3 * np.abs(dv).max())
    assert np.abs(fd - (dv - power)).max() > 10 * np.abs(fd - dv).max()  # (29) alone is off by the power


def test_torque_limit_engagement_decides_whether_theorem1_is_void():
    tight, loose = run({"torque_limit": 0.6}), run({"torque_limit": 1e4})
    for r, engaged in ((tight, True), (loose, False)):
        (entry,) = r.departures
        assert entry["name"] == "torque_limit" and entry["engaged"] is engaged and entry["voids_theorem1"] is engaged
    assert np.abs(tight.data[["tau_applied_1", "tau_applied_2"]].to_numpy()).max() <= 0.6
    assert np.abs(tight.data[["tau_1", "tau_2"]].to_numpy()).max() > 0.6


# --- sampled control -------------------------------------------------------------------------------------------


FAST = {"duration": 0.2, "output_dt": 0.01, "engine": "reference"}


@pytest.fixture(scope="module")
def continuous():
    return run({}, simulation=FAST)


def test_sampled_control_converges_to_the_continuous_loop(continuous):
    x = continuous.data[["x_1", "x_2"]].to_numpy()
    errors = []
    for rate in (250.0, 2000.0):
        r = run({"sample_rate": rate}, simulation=FAST)
        assert r.status == "ok" and r.solver["engine"] == "sampled"
        errors.append(np.abs(r.data[["x_1", "x_2"]].to_numpy() - x).max())
    assert errors[1] < errors[0] / 4 and errors[1] < 1e-4  # first order in the sample period


def test_the_torque_is_held_between_samples():
    r = run({"sample_rate": 50.0}, simulation={"duration": 0.2, "output_dt": 0.005, "engine": "reference"})
    d = r.data
    k = np.floor(d["t"].to_numpy() * 50.0 + 1e-9).astype(int)
    for col in ("tau_1", "tau_2", "theta_hat_1", "f_e_2"):
        for kk in np.unique(k[:-1]):
            assert d[col][k == kk].nunique() == 1, (col, kk)
    assert d["tau_1"].nunique() >= 10
    assert r.departures[0]["samples"] == 10
    assert d["dV_2"].isna().all() and np.isfinite(d[["x_1", "x_2", "V_2", "tau_1"]].to_numpy()).all()


def test_same_seed_is_bit_identical_and_the_seed_matters(tmp_path):
    dep = {"sample_rate": 500.0, "noise": NOISE, "force_bias": 0.1, "friction": {"viscous": 0.02}}
    a, b = run(dep, simulation=FAST), run(dep, simulation=FAST)
    c = run({**dep, "noise": {**NOISE, "seed": 8}}, simulation=FAST)
    for r, name in ((a, "a"), (b, "b")):
        blfrun.write_run(r, tmp_path / name)
    for f in ("timeseries.csv", "steps.csv"):
        assert (tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes()
    assert not a.data.equals(c.data)
    quiet = run({**dep, "noise": {"seed": 7}}, simulation=FAST)
    loud = run({k: v for k, v in dep.items() if k != "noise"}, simulation=FAST)
    assert quiet.data.equals(loud.data)  # zero standard deviations: the noise table changes nothing


def test_a_slow_controller_leaves_the_box_and_says_where():
    r = run({"sample_rate": 15.0}, simulation={"duration": 2.0, "output_dt": 0.01, "engine": "reference"})
    assert r.status == "barrier-crossed" and r.event["coordinate"] in (1, 2), r.message
    assert r.data["t"].iloc[-1] == pytest.approx(r.event["time"])
    assert r.departures[0]["stopped_at_sample"] is False  # the true state reached the face in between
    assert np.isfinite(r.data[["x_1", "x_2", "tau_1", "tau_2"]].to_numpy()).all()


# --- what the summary says -------------------------------------------------------------------------------------


def test_summary_lists_the_departures_and_theorem1(tmp_path):
    dep = {
        "sample_rate": 400.0,
        "noise": NOISE,
        "force_bias": 0.2,
        "friction": {"coulomb": 0.01},
        "torque_limit": 50.0,
        "spike": {"time": 0.1, "duration": 0.1, "amplitude": [0.0, 4.0]},
    }
    s = make_scenario(departures=dep, simulation=SHORT)
    r = blfrun.simulate(s)
    blfrun.write_run(r, tmp_path)
    entries = json.loads((tmp_path / "summary.json").read_text())["departures"]
    assert [e["name"] for e in entries] == ["sample_rate", "noise", "force_bias", "friction", "torque_limit", "spike"]
    assert {e["name"]: e["voids_theorem1"] for e in entries} == {
        "sample_rate": True,
        "noise": True,
        "force_bias": True,
        "friction": True,
        "torque_limit": False,
        "spike": False,
    }
    assert all(set(e) >= {"name", "setting", "summary", "voids_theorem1", "reason"} for e in entries)
    assert entries[1]["setting"]["seed"] == 7 and entries[5]["peak"] == pytest.approx(4.0)
    from blfrun.analysis.theory import HYPOTHESIS_RULES, theorem_hypotheses

    # listed explicitly in theory.HYPOTHESIS_RULES (an immutable tuple), not registered by an import side effect
    assert isinstance(HYPOTHESIS_RULES, tuple) and theorem_rule in HYPOTHESIS_RULES
    reasons = theorem_hypotheses(r.setup)
    assert any("zero-order hold" in x and "friction" in x for x in reasons)
    measured_spike = make_scenario(departures={"spike": {"amplitude": 5.0}})
    assert theorem_rule(build(measured_spike)) is None
    assert describe(measured_spike.departures)[0]["voids_theorem1"] is False


def test_a_noisy_measurement_outside_the_barrier_stops_at_a_sample():
    r = run({"sample_rate": 200.0, "noise": {"x": 0.05}}, simulation={**FAST, "duration": 0.3})
    assert r.status == "barrier-crossed" and r.event["kind"] == "barrier"
    assert r.event["time"] * 200.0 == pytest.approx(round(r.event["time"] * 200.0))
    assert r.departures[0]["stopped_at_sample"] is True
    assert min(r.metrics["min_constraint_margin"]) > 0  # the true end-effector is still inside the box


# --- departures with an [[environment]] --------------------------------------------------------------------------

WALL = {"kind": "wall", "point": [0.1, 0.0], "normal": [-1.0, 0.0], "stiffness": 2000.0, "damping": 10.0}


def _wall_scenario(**overrides):
    return blfrun.load_scenario(ROOT / "scenarios" / "paper.toml", {"environment": [WALL], **overrides})


def _pressing(robot, origin):
    """A joint state whose end effector is 8 mm into the wall, moving into it."""
    target, q = origin + np.array([0.108, 0.03]), np.array([0.5236, 2.0944])
    for _ in range(30):
        q = q + np.linalg.solve(robot.jacobian(q), target - robot.fk(q))
    return q, np.linalg.solve(robot.jacobian(q), np.array([0.05, 0.02]))


def test_the_departed_plant_feels_the_environment_at_its_true_state_and_the_sensor_measures_it():
    s = build(_wall_scenario(**{"departures.force_bias": [0.3, -0.2], "departures.friction.viscous": 0.1,
                                "force.onset": 0.0}))  # fmt: skip
    loop, robot = s.loop, s.robot
    q, dq = _pressing(robot, loop.params.origin)
    t, y = 0.5, np.concatenate([q, dq, s.y0[4:]])
    sig = loop.evaluate(t, y)
    wall = loop.params.environment.elements[0]
    x, J = robot.fk(q) - loop.params.origin, robot.jacobian(q)
    f_wall = wall.force(x, J @ dq)
    assert f_wall[0] < -15.0  # the wall pushes back: 2000 N/m × 8 mm + 10 N·s/m × 0.05 m/s
    np.testing.assert_allclose(sig["f_e_true"], loop.true_force.value(np.array(t)) + f_wall, rtol=1e-12)
    np.testing.assert_allclose(sig["f_e"], sig["f_e_true"] + [0.3, -0.2], rtol=1e-12)  # the bias on the contact too
    ddq = robot.forward_dynamics(q, dq, sig["tau_applied"] + J.T @ sig["f_e_true"] - 0.1 * dq)
    np.testing.assert_allclose(sig["dy"][2:4], ddq, rtol=1e-12)


def test_a_sampled_controller_measures_the_wall_at_the_true_state_not_at_its_noisy_joints():
    """f_e at each sample = prescribed + the wall's force at the plant's state + the sample's force noise; the wall
    at the controller's noisy measured position would be off by k·n_x (a negative control)."""
    s = build(_wall_scenario(**{"departures.sample_rate": 1000.0, "departures.noise.x": 1e-3,
                                "departures.noise.f_e": 0.05, "departures.noise.seed": 3,
                                "simulation.duration": 0.5, "simulation.output_dt": 1e-3}))  # fmt: skip
    raw = integrate_setup(s, "sampled")
    assert raw.status == 0
    loop, robot = s.loop, s.robot
    wall = loop.params.environment.elements[0]
    k = np.searchsorted(raw.t, raw.held.t)  # the outputs on the samples: the plant's state there
    q, dq = raw.y[k, :2], raw.y[k, 2:4]
    x = robot.fk(q) - loop.params.origin
    f_wall = wall.force(x, np.einsum("rij,rj->ri", robot.jacobian(q), dq))
    assert (f_wall[:, 0] < -5.0).sum() > 50  # samples in contact
    noise = loop.departures.sensor.noise_draws(len(raw.held.t), 2)
    expected = loop.force.value(raw.held.t) + f_wall + noise[:, 2]
    np.testing.assert_allclose(raw.held.f_e, expected, rtol=0, atol=1e-9)
    at_measured = wall.force(x + noise[:, 0], np.einsum("rij,rj->ri", robot.jacobian(q), dq))
    assert np.abs(at_measured - f_wall).max() > 1.0


@pytest.mark.slow
def test_a_departed_run_pressing_on_a_wall_is_within_1e6_m_of_dop853():
    from scipy.integrate import solve_ivp

    s = build(_wall_scenario(**{"departures.friction.viscous": 0.1, "departures.force_bias": [0.2, 0.0],
                                "simulation.duration": 1.0, "simulation.rtol": 1e-10, "simulation.atol": 1e-12}))
    raw = integrate_setup(s, "reference")
    assert raw.status == 0
    loop, out = s.loop, np.zeros(len(s.y0))

    def fun(t, y):
        return out.copy() if loop.rhs(t, y, None, out) == 0 else np.full(len(y), np.nan)

    ref = solve_ivp(fun, (0.0, 1.0), s.y0, "DOP853", t_eval=s.t_out, rtol=1e-10, atol=1e-12)
    x, x_ref = (loop.robot.fk(Y[:, :2]) for Y in (raw.y, ref.y.T))
    assert loop.params.environment.elements[0].penetration(x - loop.params.origin).max() > 0.01
    assert float(np.abs(x - x_ref).max()) < 1e-6
