"""Admittance (12) and soft saturation (13): values, derivatives, cancellation-free gaps."""

from __future__ import annotations

import numpy as np
import pytest

from blfrun.model.blocks.admittance import admittance_acceleration, shape_reference

KC, BETA = np.array([0.15]), 0.97
GAMMA = (1 - BETA) * KC


def s(x):
    return shape_reference(np.atleast_1d(x), np.ones(1), np.zeros(1), KC, BETA, "soft")


def paper_saturation(xb: float) -> float:
    """(13) exactly as printed."""
    b, g = BETA * KC[0], GAMMA[0]
    if abs(xb) <= b:
        return xb
    if xb < -b:
        return -g * (1 - np.exp((xb + b) / g)) - b
    return g * (1 - np.exp((b - xb) / g)) + b


@pytest.mark.parametrize("xb", [-0.5, -0.16, -0.1456, -0.1455, -0.1, 0.0, 0.07, 0.1455, 0.1456, 0.149, 0.2, 1.0])
def test_soft_saturation_matches_13(xb):
    assert s(xb).x_r[0] == pytest.approx(paper_saturation(xb), abs=1e-16)


def test_saturation_stays_inside_box_and_gaps_are_exact():
    xb = np.linspace(-2, 2, 4001)
    ref = shape_reference(xb, np.ones_like(xb), np.zeros_like(xb), KC, BETA, "soft")
    # x_r itself rounds to k_c deep in the band; the gaps carry the exact (positive) distance
    assert np.all(np.abs(ref.x_r) <= KC[0])
    assert np.all(ref.gap_upper > 0) and np.all(ref.gap_lower > 0)
    np.testing.assert_allclose(ref.gap_upper, KC[0] - ref.x_r, atol=1e-16)
    np.testing.assert_allclose(ref.gap_lower, KC[0] + ref.x_r, atol=1e-16)
    # deep in the band the gap is γ·exp(−(x̄ − βk_c)/γ), far below what k_c − x_r can resolve
    deep = shape_reference(np.array([0.3]), np.ones(1), np.zeros(1), KC, BETA, "soft")
    expected = GAMMA[0] * np.exp(-(0.3 - BETA * KC[0]) / GAMMA[0])
    assert deep.gap_upper[0] == pytest.approx(expected, rel=1e-14)
    assert expected < 1e-14


@pytest.mark.parametrize("xb", [-0.3, -0.147, -0.12, 0.0, 0.1, 0.146, 0.15, 0.2])
def test_chain_rule_derivatives_against_finite_differences(xb):
    """Along x̄(t) = xb + a t + ½ b t², ẋ_r and ẍ_r are the time derivatives of s(x̄(t))."""
    a, b = 0.3, -2.0

    def xr(t):
        return shape_reference(np.array([xb + a * t + 0.5 * b * t * t]), np.array([a + b * t]), np.array([b]),
                               KC, BETA, "soft")  # fmt: skip

    h = 1e-5
    r0, rp, rm = xr(0.0), xr(h), xr(-h)
    assert r0.dx_r[0] == pytest.approx((rp.x_r[0] - rm.x_r[0]) / (2 * h), rel=1e-6, abs=1e-12)
    assert r0.ddx_r[0] == pytest.approx((rp.dx_r[0] - rm.dx_r[0]) / (2 * h), rel=1e-5, abs=1e-9)


def test_soft_saturation_is_c1_but_not_c2_at_the_band_edge():
    e = BETA * KC[0]
    lo, hi = s(e - 1e-12), s(e + 1e-12)
    assert lo.x_r[0] == pytest.approx(hi.x_r[0], abs=1e-11)
    assert lo.dx_r[0] == pytest.approx(hi.dx_r[0], abs=1e-9)  # s' continuous
    jump = shape_reference(np.array([e + 1e-12]), np.ones(1), np.zeros(1), KC, BETA, "soft").ddx_r[0]
    assert jump == pytest.approx(-1 / GAMMA[0], rel=1e-6)  # s'' jumps from 0 to −1/γ


def test_hard_and_none_modes():
    xb = np.array([0.2])
    hard = shape_reference(xb, np.ones(1), np.ones(1), KC, BETA, "hard")
    assert hard.x_r[0] == pytest.approx(BETA * KC[0]) and hard.dx_r[0] == 0 and hard.ddx_r[0] == 0
    none = shape_reference(xb, np.ones(1), np.ones(1), KC, BETA, "none")
    assert none.x_r[0] == 0.2 and none.gap_upper[0] == pytest.approx(-0.05)
    with pytest.raises(ValueError, match="saturation"):
        shape_reference(xb, xb, xb, KC, BETA, "tanh")


def test_admittance_12():
    z, dz, f = np.array([0.01]), np.array([0.2]), np.array([3.0])
    dd = admittance_acceleration(z, dz, f, np.array([20.0]), np.array([20.0]), np.array([100.0]))
    assert 20 * dd[0] + 20 * 0.2 + 100 * 0.01 == pytest.approx(3.0)
