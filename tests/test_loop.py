"""The closed loop's equations against independent derivatives along its own vector field.

For a state y at time t with ẏ = F(t, y), the total derivative of any signal s(t, y) is the directional
derivative (s(t + h, y + hF) − s(t − h, y − hF)) / 2h — no integration error involved. This checks α̇ (24)
and dV_2/dt of (29) after the cancellations, which is what proves the corrected adaptation sign.
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers import make_scenario

import blfrun.model.loop as closedloop_module
from blfrun.model.build import build


def states_along_run(setup, times):
    """In-domain states: random perturbations of the initial state (joints, rates, ζ, ζ̇, θ̂) at the given times."""
    rng = np.random.default_rng(0)
    loop = setup.loop
    out = []
    for t in times:
        y = setup.y0.copy()
        y[: loop.n] += rng.normal(scale=0.02, size=loop.n)  # joint angles
        y[loop.n : 2 * loop.n] = rng.normal(scale=0.3, size=loop.n)  # joint rates
        y[2 * loop.n : 4 * loop.n] = rng.normal(scale=0.01, size=2 * loop.n)  # ζ, ζ̇
        y[4 * loop.n :] = rng.uniform(0, 2, size=loop.p)  # θ̂
        sig = loop.evaluate(t, y)
        if loop.domain_code(sig) == 0:
            out.append((t, y))
    assert len(out) >= len(times) // 2
    return out


def directional(loop, key, t, y, h=1e-6):
    f = loop.evaluate(t, y)["dy"]
    return (loop.evaluate(t + h, y + h * f)[key] - loop.evaluate(t - h, y - h * f)[key]) / (2 * h)


SCENARIOS = {
    "paper": {},
    "outside-lambda": {"controller": {"lambda_placement": "outside"}},
    "constant-barrier": {"controller": {"barrier": "constant", "k_barrier": 0.2}},
    "no-barrier": {"controller": {"barrier": "none"}},
    "gravity-full-gains": {
        "robot": {"kind": "twolink", "gravity": [0.0, -9.81]},
        "controller": {"K_v": [[2.0, 0.3], [0.3, 1.5]], "Gamma": [[1.0, 0.2], [0.2, 0.5]], "sigma": 0.1},
    },
}


@pytest.mark.parametrize("name", SCENARIOS)
def test_alpha_dot_is_the_time_derivative_of_alpha(name):
    setup = build(make_scenario(**SCENARIOS[name]))
    for t, y in states_along_run(setup, [0.3, 2.0, 10.5, 15.0, 20.4, 33.0]):
        got = setup.loop.evaluate(t, y)["dalpha"]
        np.testing.assert_allclose(got, directional(setup.loop, "alpha", t, y), rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("name", SCENARIOS)
def test_dV2_closed_form_equals_the_derivative_of_V2(name):
    """(29) with (30)–(31) substituted: the cross terms vᵀψθ̃ and θ̃ᵀψᵀv cancel only with the corrected sign."""
    setup = build(make_scenario(**SCENARIOS[name]))
    for t, y in states_along_run(setup, [0.3, 2.0, 10.5, 15.0, 20.4, 33.0]):
        closed = setup.loop.evaluate(t, y)["dV_2"]
        numeric = directional(setup.loop, "V_2", t, y)
        assert closed == pytest.approx(numeric, rel=1e-6, abs=1e-6)


def test_the_printed_adaptation_sign_breaks_the_cancellation():
    """With (30) as printed, dθ̂/dt = +Γ(ψᵀv − σθ̂), the closed form no longer matches: the test can fail.

    The printed law is −(the corrected rate) − 2σΓθ̂, since the corrected one is −Γ(ψᵀv + σθ̂); V_2 is
    differentiated along the vector field with that θ̂ rate instead."""
    setup = build(make_scenario(controller={"sigma": 0.05}))
    loop, n, h = setup.loop, setup.loop.n, 1e-6
    mismatches = []
    for t, y in states_along_run(setup, [0.3, 2.0, 15.0]):
        sig = loop.evaluate(t, y)
        F = sig["dy"].copy()
        F[4 * n :] = -F[4 * n :] - 2 * loop.params.sigma * loop.params.Gamma @ sig["theta_hat"]
        numeric = (loop.evaluate(t + h, y + h * F)["V_2"] - loop.evaluate(t - h, y - h * F)["V_2"]) / (2 * h)
        mismatches.append(abs(sig["dV_2"] - numeric))
    assert max(mismatches) > 1e-3


def test_regressor_reproduces_task_space_dynamics_property_3():
    """ψθ = M_x φ1 + C_x φ2 + G_x with M_x, C_x of (4), for the builtin robot with gravity."""
    setup = build(make_scenario(robot={"kind": "twolink", "gravity": [0.0, -9.81]}))
    robot = setup.robot
    rng = np.random.default_rng(1)
    for _ in range(5):
        q = np.array([0.5, 2.0]) + rng.normal(scale=0.2, size=2)
        dq, phi1, phi2 = rng.normal(size=(3, 2))
        J, Jd = robot.jacobian(q), robot.jacobian_dot(q, dq)
        Ji = np.linalg.inv(J)
        v_r = Ji @ phi2
        a_r = Ji @ (phi1 - Jd @ v_r)
        Y, y0 = robot.regressor(q, dq, v_r, a_r)
        psi_theta = Ji.T @ (Y @ robot.theta_true + y0)
        M, C, G = robot.mass_matrix(q), robot.coriolis_matrix(q, dq), robot.gravity(q)
        Mx = Ji.T @ M @ Ji
        Cx = Ji.T @ (C - M @ Ji @ Jd) @ Ji
        np.testing.assert_allclose(psi_theta, Mx @ phi1 + Cx @ phi2 + Ji.T @ G, rtol=1e-12, atol=1e-12)


def test_V1_derivative_matches_23_with_the_xr_correction():
    """V̇_1 = Σ ξ/(k(1−ξ²)) (ż − z k̇/k): the bracket holds ẋ_r (docs/mathematics.md: (23) prints ẋ_d)."""
    setup = build(make_scenario())
    loop = setup.loop
    for t, y in states_along_run(setup, [10.5, 15.0, 20.4]):
        sig = loop.evaluate(t, y)
        from blfrun.model.blocks.admittance import ShapedReference
        from blfrun.model.blocks.barriers import barrier_limits, barrier_terms

        ref = ShapedReference(sig["x_r"], sig["dx_r"], sig["ddx_r"], sig["k_a"], sig["k_b"])
        bt = barrier_terms(sig["z"], barrier_limits(ref, loop.params.barrier, loop.params.k_const), loop.params.barrier)
        dz = sig["dx"] - sig["dx_r"]
        closed = np.sum(bt.weight * (dz - sig["z"] * bt.rate))
        assert closed == pytest.approx(directional(loop, "V_1", t, y), rel=1e-6, abs=1e-8)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_domain_codes():
    setup = build(make_scenario())
    loop = setup.loop
    y = setup.y0.copy()
    assert loop.domain_code(loop.evaluate(0.0, y)) == 0
    # move the end-effector onto the upper face of axis 2 (x_2 = k_c): barrier code for coordinate 2
    q = setup.robot.ik(loop.params.origin + np.array([0.0, 0.15 + 1e-9]))
    y[:2] = q
    assert loop.domain_code(loop.evaluate(0.0, y)) == closedloop_module.CODE_BARRIER + 1
    y[0] = np.nan
    assert loop.domain_code(loop.evaluate(0.0, y)) == closedloop_module.CODE_NONFINITE


def test_error_dynamics_40_need_the_coriolis_term():
    """M_x v̇ = ψθ̃ − K_v v + g − C_x v: (40) as printed omits −C_x v (docs/mathematics.md)."""
    setup = build(make_scenario(robot={"kind": "twolink", "gravity": [0.0, -9.81]}))
    loop, robot = setup.loop, setup.robot
    worst_printed = 0.0
    for t, y in states_along_run(setup, [0.3, 2.0, 10.5, 15.0]):
        s = loop.evaluate(t, y)
        q, dq = s["q"], s["dq"]
        J, Jd = robot.jacobian(q), robot.jacobian_dot(q, dq)
        Ji = np.linalg.inv(J)
        v_r = Ji @ s["alpha"]
        a_r = Ji @ (s["dalpha"] - Jd @ v_r)
        Y, y0 = robot.regressor(q, dq, v_r, a_r)
        psi = Ji.T @ Y
        M, C = robot.mass_matrix(q), robot.coriolis_matrix(q, dq)
        Mx, Cx = Ji.T @ M @ Ji, Ji.T @ (C - M @ Ji @ Jd) @ Ji
        dv = directional(loop, "v", t, y)
        g = loop.evaluate(t, y)["f"] + s["f_e"] - psi @ s["theta_hat"] + loop.params.K_v @ s["v"]  # g from (31)
        common = psi @ (s["theta_hat"] - robot.theta_true) - loop.params.K_v @ s["v"] + g
        np.testing.assert_allclose(Mx @ dv, common - Cx @ s["v"], rtol=1e-6, atol=1e-6)
        worst_printed = max(worst_printed, float(np.abs(Mx @ dv - common).max()))
    assert worst_printed > 1e-3


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_domain_code_catches_a_closed_barrier_and_the_box():
    """k_b ≤ 0 with |ξ| < 1 (the reference outside the box) and x outside the box under a constant barrier."""
    # saturation "none" and ζ pushing x̄_r past the face: k_b = k_c − x̄_r < 0 while z > 0 gives ξ < 0, |ξ| < 1
    setup = build(make_scenario(reference={"saturation": "none"}, trajectory={"kind": "constant", "point": [0, 0]}))
    loop = setup.loop
    y = setup.y0.copy()
    y[2 * loop.n + 1] = 0.16  # ζ_2: x̄_r,2 = 0.16 > k_c
    sig = loop.evaluate(0.0, y)
    assert sig["k_b"][1] < 0 and abs(sig["xi"][1]) < 1
    assert loop.domain_code(sig) == closedloop_module.CODE_BARRIER + 1
    # constant barrier k = 0.2: x_2 = 0.155 is outside the box although |z_2| < k
    setup = build(make_scenario(controller={"barrier": "constant", "k_barrier": 0.2},
                                trajectory={"kind": "constant", "point": [0.0, 0.14]}))  # fmt: skip
    loop = setup.loop
    y = setup.y0.copy()
    y[:2] = setup.robot.ik(loop.params.origin + np.array([0.0, 0.155]))
    sig = loop.evaluate(0.0, y)
    assert abs(sig["xi"][1]) < 1
    assert loop.domain_code(sig) == closedloop_module.CODE_BOX + 1


def test_derivatives_inside_the_saturation_band():
    """α̇ and dV_2/dt also where x̄_r lies in the band of (13) (s' < 1, s'' ≠ 0), the force phase's regime."""
    setup = build(make_scenario())
    loop = setup.loop
    rng = np.random.default_rng(3)
    tested = 0
    for t in (14.0, 15.5, 16.0):
        xd = loop.trajectory.value(t)
        for _ in range(20):
            y = setup.y0.copy()
            zeta = np.array([0.0, 0.1475 + rng.uniform(0, 0.02) - xd[1]])  # x̄_r,2 in (βk_c, βk_c + 0.02)
            y[2 * loop.n : 3 * loop.n] = zeta
            y[3 * loop.n : 4 * loop.n] = rng.normal(scale=0.02, size=2)
            x_r = loop.evaluate(t, y)["x_r"]
            y[:2] = setup.robot.ik(loop.params.origin + x_r - np.array([0.0, rng.uniform(0, 1) * 1e-6]))
            y[loop.n : 2 * loop.n] = rng.normal(scale=0.05, size=2)
            y[4 * loop.n :] = rng.uniform(0, 2, size=2)
            sig = loop.evaluate(t, y)
            if loop.domain_code(sig) != 0:
                continue
            assert sig["x_bar_r"][1] > 0.97 * 0.15
            np.testing.assert_allclose(sig["dalpha"], directional(loop, "alpha", t, y, h=1e-8), rtol=1e-4, atol=1e-6)
            assert sig["dV_2"] == pytest.approx(directional(loop, "V_2", t, y, h=1e-8), rel=1e-4, abs=1e-6)
            tested += 1
    assert tested >= 20
