"""The Dormand–Prince integrator: accuracy, dense output, stops, and domain rejection as event location."""

from __future__ import annotations

import numpy as np
import pytest

from blfrun.sim.integrate import STATUS_MAX_STEPS, STATUS_OK, STATUS_STOPPED, dopri5


def oscillator(t, y, args, out):
    out[0] = y[1]
    out[1] = -y[0]
    return 0


def run(rhs, y0, t_out, stops=(), rtol=1e-10, atol=1e-12, max_steps=100000, log=0):
    return dopri5(rhs, None, np.asarray(y0, float), np.asarray(t_out, float), np.asarray(stops, float), rtol, atol,
                  0.0, 1.0, max_steps, np.zeros((log, len(y0) + 1)))  # fmt: skip


def test_harmonic_oscillator_and_dense_output():
    t = np.linspace(0, 20, 2001)
    y, n, status, code, t_last, y_last, stats, h = run(oscillator, [1.0, 0.0], t)
    assert status == STATUS_OK and n == len(t) and t_last == 20.0
    np.testing.assert_allclose(y[:, 0], np.cos(t), atol=1e-8)
    np.testing.assert_allclose(y[:, 1], -np.sin(t), atol=1e-8)
    assert stats[1] < stats[0] / 5  # ~6 evaluations per accepted step (FSAL)


def test_steps_land_on_discontinuities():
    def kink(t, y, args, out):
        out[0] = 1.0 if t < 1.234567 else -1.0
        return 0

    y, n, status, *_ = run(kink, [0.0], [0.0, 2.0], stops=[1.234567])
    assert status == STATUS_OK
    assert y[1, 0] == pytest.approx(1.234567 - (2.0 - 1.234567), abs=1e-12)


def test_domain_violation_stops_at_the_boundary_not_beyond():
    """y' = 1 with domain y < 1: accepted states stay inside; the stop time locates the crossing."""

    def ramp(t, y, args, out):
        if y[0] >= 1.0:
            return 7
        out[0] = 1.0
        return 0

    y, n, status, code, t_last, y_last, stats, h = run(ramp, [0.0], np.linspace(0, 3, 31), log=1000)
    assert status == STATUS_STOPPED and code == 7
    assert y_last[0] < 1.0 and t_last == pytest.approx(1.0, abs=1e-9)
    assert n == 10  # samples 0.0 … 0.9; the one at 1.0 lies on the boundary, outside the domain
    logged = stats[4]
    assert logged > 0 and np.all(y_last[0] >= 0)


def test_step_budget():
    _, _, status, *_ = run(oscillator, [1.0, 0.0], [0.0, 100.0], max_steps=10)
    assert status == STATUS_MAX_STEPS


@pytest.mark.parametrize("case", ["oscillator", "kink", "ramp", "budget"])
def test_steps_in_chunks_equal_one_integration_bit_for_bit(case):
    """dopri5_steps (what the compiled kernels run in chunks) cut every 3 attempted steps is dopri5 exactly."""
    from blfrun.sim.integrate import STATUS_RUNNING, dopri5_result, dopri5_state, dopri5_steps

    def kink(t, y, args, out):
        out[0] = 1.0 if t < 1.234567 else -1.0
        out[1] = np.sin(10 * t)
        return 0

    def ramp(t, y, args, out):
        out[0] = 1.0
        out[1] = np.sin(10 * t)
        return 7 if y[0] >= 2.0 else 0

    rhs, stops, max_steps = {"oscillator": (oscillator, [], 100000), "kink": (kink, [1.234567], 100000),
                             "ramp": (ramp, [], 100000), "budget": (oscillator, [], 10)}[case]  # fmt: skip
    y0, t_out, stops = np.array([1.0, 0.5]), np.linspace(0, 3, 31), np.asarray(stops, float)
    whole = dopri5(rhs, None, y0, t_out, stops, 1e-10, 1e-12, 0.0, 1.0, max_steps, np.zeros((1000, 3)))
    log = np.zeros((1000, 3))
    state = dopri5_state(y0, len(t_out), 0.0)
    calls = 1
    while dopri5_steps(rhs, None, t_out, stops, 1e-10, 1e-12, 1.0, max_steps, log, *state, 3) == STATUS_RUNNING:
        calls += 1
    cut = dopri5_result(*state)
    assert calls > 3
    for a, b in zip(whole, cut, strict=True):
        assert np.array_equal(a, b)
    assert whole[2] == {"oscillator": STATUS_OK, "kink": STATUS_OK, "ramp": STATUS_STOPPED,
                        "budget": STATUS_MAX_STEPS}[case]  # fmt: skip
