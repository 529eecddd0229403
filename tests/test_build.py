"""Building the closed loop: initial state, and the hypotheses rejected before simulating."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import make_scenario

from blfrun.build import build, output_times
from blfrun.errors import ScenarioError


def test_paper_initial_state_is_the_origin():
    setup = build(make_scenario())
    x0 = setup.robot.fk(setup.y0[:2]) - setup.loop.params.origin
    np.testing.assert_allclose(x0, [0, 0], atol=2e-6)  # q(0) is printed rounded to 4 decimals


def test_initial_position_by_inverse_kinematics_gives_the_exact_paper_angles():
    setup = build(make_scenario(initial={"x": [0.0, 0.0]}))
    np.testing.assert_allclose(setup.y0[:2], [np.pi / 6, 2 * np.pi / 3], atol=1e-12)


def test_start_outside_the_box_is_rejected_36():
    with pytest.raises(ScenarioError) as e:
        build(make_scenario(initial={"x": [0.0, 0.16]}))
    assert e.value.key == "initial" and "(36)" in e.value.message


def test_trajectory_beyond_beta_kc_is_rejected_14():
    with pytest.raises(ScenarioError) as e:
        build(make_scenario(trajectory={"kind": "circle", "radius": 0.146}))
    assert e.value.key == "trajectory" and "(14)" in e.value.message and "by" in e.value.message


def test_without_saturation_only_assumption_1_applies():
    build(make_scenario(trajectory={"kind": "circle", "radius": 0.146}, reference={"saturation": "none"}))
    with pytest.raises(ScenarioError, match="Assumption 1"):
        build(make_scenario(trajectory={"kind": "circle", "radius": 0.15}, reference={"saturation": "none"}))


def test_wrong_theta_hat_length_and_indefinite_gain():
    with pytest.raises(ScenarioError, match="theta_hat_0"):
        build(make_scenario(controller={"theta_hat_0": [1.0]}))
    with pytest.raises(ScenarioError, match="positive definite"):
        build(make_scenario(controller={"K_v": [[1.0, 2.0], [2.0, 1.0]]}))


def test_constant_barrier_default_is_kc_minus_kd():
    setup = build(make_scenario(controller={"barrier": "constant"}))
    np.testing.assert_allclose(setup.loop.params.k_const, [0.01, 0.01])


def test_output_times_end_exactly_at_the_horizon():
    t = output_times(1.0, 0.3)
    assert t[-1] == 1.0 and np.allclose(t[:-1], [0, 0.3, 0.6, 0.9])
    assert output_times(40.0, 0.01).shape == (4001,)


def test_departures_wrap_a_plain_closed_loop_on_the_measured_force():
    from blfrun.closedloop import ClosedLoop
    from blfrun.departures import DepartedLoop

    plain = build(make_scenario())
    dep = build(make_scenario(departures={"force_bias": [0.3, -0.4], "spike": {"amplitude": 2.0, "measured": False}}))
    assert type(plain.loop) is ClosedLoop and isinstance(dep.loop, DepartedLoop)
    assert type(dep.loop.controller) is ClosedLoop and dep.loop.force is dep.loop.controller.force
    t = np.linspace(0.0, 20.0, 41)
    np.testing.assert_array_equal(dep.loop.force.value(t), plain.loop.force.value(t) + [0.3, -0.4])
    assert dep.F_e == pytest.approx(plain.F_e + 0.5)  # the bias raises F_e; an unmeasured spike does not
    assert set(dep.loop.t_stops) >= set(plain.loop.t_stops) and len(dep.loop.t_stops) > len(plain.loop.t_stops)
