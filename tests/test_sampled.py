"""The sampled-control engine (blfrun.sim.sampled): the engine contract, the controller read through its
public evaluation with explicit state, the held inputs in the result, and no mutation of the set-up."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import make_scenario

from blfrun.model.build import build
from blfrun.results.simulate import departed_signals
from blfrun.sim.protocol import RawResult
from blfrun.sim.sampled import SAMPLED, sample_controller

FAST = {"duration": 0.1, "output_dt": 0.01, "engine": "reference"}


def sampled_setup(**departures):
    return build(make_scenario(departures={"sample_rate": 100.0, **departures}, simulation=FAST))


def test_supports_only_departed_loops_with_a_sample_rate():
    assert SAMPLED.name == "sampled"
    plain = build(make_scenario(simulation=FAST))
    continuous = build(make_scenario(departures={"force_bias": 0.1}, simulation=FAST))
    for setup in (plain, continuous):
        reason = SAMPLED.supports(setup)
        assert isinstance(reason, str) and "sample_rate" in reason
        with pytest.raises(ValueError, match="sample_rate"):
            SAMPLED.integrate(setup)
    assert SAMPLED.supports(sampled_setup()) is None


def test_the_held_inputs_travel_in_the_result_and_the_setup_is_not_touched():
    setup = sampled_setup(torque_limit=3.0)
    before = dict(vars(setup.loop))
    t, y = np.linspace(0, 0.1, 7), setup.y0 + np.full((7, len(setup.y0)), 1e-3)
    sig_before = setup.loop.evaluate(t, y)
    a, b = SAMPLED.integrate(setup), SAMPLED.integrate(setup)
    assert isinstance(a, RawResult) and a.engine == "sampled" and a.held is not None
    assert len(a.held.t) == 10 and a.held.tau.shape == (10, 2)
    np.testing.assert_array_equal(a.held.t, np.arange(10) / 100.0)
    after = vars(setup.loop)
    assert after.keys() == before.keys() and all(after[k] is v for k, v in before.items())  # nothing rebound
    for k, v in setup.loop.evaluate(t, y).items():
        np.testing.assert_array_equal(v, sig_before[k], err_msg=k)
    np.testing.assert_array_equal(a.y, b.y)  # a second run of the same set-up starts from scratch
    np.testing.assert_array_equal(a.held.tau, b.held.tau)


def test_the_held_torque_is_the_controller_blocks_evaluation_at_the_sample():
    """At a sample that is also an output time, the written state is [q, q̇, c] and the controller block's public
    evaluation of it is exactly what was held."""
    setup = sampled_setup()
    raw = SAMPLED.integrate(setup)
    controller = setup.loop.controller
    for k, tk in enumerate(raw.held.t):
        j = int(np.argmin(np.abs(raw.t - tk)))
        assert raw.t[j] == pytest.approx(tk, abs=1e-12)
        sig = controller.evaluate(float(tk), raw.y[j])
        np.testing.assert_array_equal(raw.held.tau[k], sig["tau"])
        np.testing.assert_array_equal(raw.held.f[k], sig["f"])
        n = setup.loop.n
        out = sample_controller(controller, float(tk), raw.y[j, :n], raw.y[j, n : 2 * n], raw.y[j, 2 * n :])
        assert out.code == 0
        np.testing.assert_array_equal(out.tau, sig["tau"])


def test_force_noise_reaches_the_controller():
    """The measured f_e at a sample is f_e + bias + the drawn noise (the seeded stream of the sensor)."""
    noise = {"f_e": 0.3, "seed": 3}
    setup = sampled_setup(noise=noise, force_bias=[0.1, -0.2])
    raw = SAMPLED.integrate(setup)
    K, n = len(raw.held.t), setup.loop.n
    drawn = setup.loop.departures.sensor.noise_draws(K, n)[:, 2]
    clean = setup.loop.force.value(raw.held.t)  # f_e + bias
    np.testing.assert_allclose(raw.held.f_e - clean, drawn, rtol=0, atol=1e-13)
    assert np.abs(drawn).max() > 0.1
    quiet = SAMPLED.integrate(sampled_setup(noise={"seed": 3}, force_bias=[0.1, -0.2]))
    assert not np.array_equal(quiet.held.tau, raw.held.tau)  # (31) uses the noisy measurement


def test_departed_signals_write_the_held_inputs():
    setup = sampled_setup()
    raw = SAMPLED.integrate(setup)
    sig = departed_signals(setup, raw)
    k = np.clip(np.searchsorted(raw.held.t, raw.t, side="right") - 1, 0, len(raw.held.t) - 1)
    np.testing.assert_array_equal(sig["tau"], raw.held.tau[k])
    np.testing.assert_array_equal(sig["f_e"], raw.held.f_e[k])
    assert np.isnan(sig["dV_2"]).all() and np.all(sig["dy"][:, 2 * setup.loop.n :] == 0.0)
    steps = departed_signals(setup, raw, steps=True)
    assert len(steps["tau"]) == len(raw.step_t) > 0
    free = setup.loop.evaluate(raw.t, raw.y)  # without the held inputs: the controller's continuous law
    assert not np.array_equal(free["tau"], sig["tau"])
    plain = build(make_scenario(simulation=FAST))
    from blfrun.sim.engines import integrate_setup

    praw = integrate_setup(plain, "reference")
    for key, v in departed_signals(plain, praw).items():
        np.testing.assert_array_equal(v, plain.loop.evaluate(praw.t, praw.y)[key], err_msg=key)
