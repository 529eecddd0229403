"""Theorem 1's constants (35), the bound factor (38)–(39), the box survey, the a-priori barrier limits, Remark 1."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from helpers import ROOT, make_scenario
from scipy.integrate import quad

import blfrun
from blfrun.analysis.theory import (
    Theory,
    admittance_l1_gain,
    bound_factor,
    box_survey,
    certificate,
    compass_search,
    compute_theory,
    feasible_fraction,
    reference_envelope,
    theorem_hypotheses,
    worst_case_gap,
)
from blfrun.model.build import build
from blfrun.plant.joint_box import snake_order as _snake


@pytest.fixture(scope="module")
def paper_theory() -> Theory:
    return compute_theory(build(blfrun.load_scenario(ROOT / "scenarios" / "paper.toml")))


def test_paper_constants(paper_theory):
    th = paper_theory
    assert th.applicable and th.missing == []
    # σ/λ_max(Γ⁻¹) = 0.01 is the smallest term of (35); 2κ_z = 8
    assert th.mu == pytest.approx(0.01)
    assert th.mu_terms.active == "σ/λ_max(Γ⁻¹)"
    assert th.mu_terms.kappa == [8.0, 8.0]
    # c = (σ/2)‖θ‖² with the TRUE θ = [1.5, 1.0] (not θ̃ as printed)
    assert th.c == pytest.approx(0.005 * (1.5**2 + 1.0**2))
    # V_2(0) of (28) by hand: the arm rests at x(0) ≈ 0 while x_r(0) = x_d(0) = [0.14, 0], ẋ_r(0) = [0, 0.07]
    setup = build(blfrun.load_scenario(ROOT / "scenarios" / "paper.toml"))
    robot, q0 = setup.robot, setup.y0[:2]
    x0 = robot.fk(q0) - np.array([0.0, 0.3])
    z = x0 - np.array([0.14, 0.0])
    dxr = np.array([0.0, 0.07])
    k_a, k_b = 0.15 + np.array([0.14, 0.0]), 0.15 - np.array([0.14, 0.0])
    xi = np.where(z > 0, z / k_b, z / k_a)
    S = np.sqrt((dxr / k_a) ** 2 + (dxr / k_b) ** 2 + 1.0)  # λ = 1 inside the root
    v = -(-4.0 * z + dxr - z * S)  # v = ẋ − α with ẋ(0) = 0
    Ji = np.linalg.inv(robot.jacobian(q0))
    Mx = Ji.T @ robot.mass_matrix(q0) @ Ji
    V2 = -0.5 * np.log1p(-xi * xi).sum() + 0.5 * v @ Mx @ v + 0.5 * (1.5**2 + 1.0**2)
    assert th.V2_0 == pytest.approx(V2, rel=1e-12)
    assert th.bound_factor == pytest.approx(math.sqrt(1 - math.exp(-2 * (th.V2_0 + 1.625))))
    assert 0.9998 < th.bound_factor < 0.99985  # docs/mathematics.md, (38)–(39): ≈ 0.9998


def test_lambda_max_Mx_is_the_maximum_over_the_box(paper_theory):
    """An independent dense survey (closed-form IK, 121 × 121) never exceeds the reported maximum."""
    setup = build(blfrun.load_scenario(ROOT / "scenarios" / "paper.toml"))
    robot, origin = setup.robot, setup.loop.params.origin
    g = np.linspace(-0.15, 0.15, 121)
    Q = np.array([robot.ik(origin + np.array([a, b])) for a in g for b in g])
    J, M = robot.jacobian(Q), robot.mass_matrix(Q)
    Ji = np.linalg.inv(J)
    lam = np.linalg.eigvalsh(np.swapaxes(Ji, -1, -2) @ M @ Ji)[:, -1]
    assert lam.max() <= paper_theory.lambda_max_Mx * (1 + 1e-9)
    assert lam.max() == pytest.approx(paper_theory.lambda_max_Mx, rel=1e-6)
    assert "41 points per axis" in paper_theory.box.method


def test_snake_visits_neighbours():
    for n in (1, 2, 3):
        order = _snake(4, n)
        assert len(set(order)) == 4**n
        steps = [sum(abs(a - b) for a, b in zip(p, q, strict=True)) for p, q in zip(order, order[1:], strict=False)]
        assert set(steps) == {1}


def test_compass_search_finds_interior_and_boundary_maxima():
    """The bounded refinement of the box survey: a smooth interior maximum to ~1e-9, a maximum on a face exactly,
    and never a value below the start's; the configuration returned with each value seeds the next call."""
    half, step = np.array([1.0, 2.0]), np.array([0.25, 0.5])
    seen = []

    def bump(x, q):
        seen.append(q)
        return -float((x[0] - 0.3) ** 2 + 2.0 * (x[1] + 1.1) ** 2), x * 0 + len(seen)

    v, x = compass_search(bump, np.array([-0.5, 0.5]), np.zeros(2), half, step)
    assert x == pytest.approx([0.3, -1.1], abs=1e-8) and v == pytest.approx(0.0, abs=1e-15)
    assert seen[-1][0] > 1  # continued from the last accepted point's configuration, not the start's

    v, x = compass_search(lambda x, q: (float(x[0] + 0.1 * x[1]), q), np.array([0.0, 0.0]), np.zeros(2), half, step)
    assert x.tolist() == [1.0, 2.0] and v == pytest.approx(1.2)  # on the corner: clipped steps, never outside

    undefined = lambda x, q: (-math.inf, q) if x[0] > 0.2 else (float(x[0]), q)  # noqa: E731 - IK fails beyond
    v, x = compass_search(undefined, np.array([0.0, 0.0]), np.zeros(2), half, step)
    assert 0.2 - 1e-8 < v <= 0.2 and x[0] == v


def test_box_survey_3d_arm():
    """arm3.urdf documents min σ(J) = 0.163 m over an 11³ grid of its 0.08 m box (IK continued from the centre)."""
    setup = build(blfrun.load_scenario(ROOT / "scenarios" / "arm3.toml"))
    b = box_survey(setup, grid=11)
    assert b.unreachable == 0
    assert b.sigma_min_J_grid == pytest.approx(0.163, abs=1e-3)
    assert b.sigma_min_J <= b.sigma_min_J_grid
    assert b.lambda_max_Mx >= b.lambda_max_Mx_grid > 0
    assert "numerical IK continued" in b.method


def test_admittance_l1_gain_matches_quadrature():
    for k_m, k_v, k_k in ((20.0, 20.0, 100.0), (1.0, 0.5, 4.0), (1.0, 10.0, 4.0), (2.0, 4.0, 2.0)):
        disc = k_v * k_v - 4 * k_m * k_k
        if disc < 0:
            wd = math.sqrt(-disc) / (2 * k_m)

            def h(t, k_m=k_m, k_v=k_v, wd=wd):
                return math.exp(-k_v * t / (2 * k_m)) * math.sin(wd * t) / (k_m * wd)
        else:
            r1, r2 = ((-k_v + s * math.sqrt(disc)) / (2 * k_m) for s in (1, -1))

            def h(t, k_m=k_m, r1=r1, r2=r2):
                return (
                    (math.exp(r1 * t) - math.exp(r2 * t)) / (k_m * (r1 - r2))
                    if r1 != r2
                    else t * math.exp(r1 * t) / k_m
                )

        val, _ = quad(lambda t, h=h: abs(h(t)), 0, 200, limit=2000)
        got = float(admittance_l1_gain(np.array([k_m]), np.array([k_v]), np.array([k_k]))[0])
        assert got == pytest.approx(val, rel=1e-5), (k_m, k_v, k_k)


def test_a_priori_smallest_k_b_reproduces_the_measured_values():
    """x_r does not depend on the closed loop: integrating (12) alone predicts the run's smallest k_b.

    The issue quotes the measured values: ~2e-6 m for the paper's force, ~2e-10 m twice it, ~1e-14 m three times.
    """
    got = []
    for k in (1, 2, 3):
        s = make_scenario(force={"kind": "pulse", "amplitude": [k * 1.0, k * 2.0]})
        got.append(min(reference_envelope(build(s)).min_k_b))
    assert got[0] == pytest.approx(1.9438e-6, rel=1e-3)  # the paper run measures 1.94388e-6 m
    assert 1e-10 < got[1] < 3e-10
    assert 5e-15 < got[2] < 3e-14


def test_worst_case_gap_under_assumption_2(paper_theory):
    kl = paper_theory.k_limits
    # F_e = 2‖[1, 2]‖ = 4.47 N, ‖h‖₁ = 0.02894 m/N: |ζ| ≤ 0.1294 m, far deeper than the pulse ever goes
    assert kl.worst_case_F_e.F_e == pytest.approx(2 * math.sqrt(5))
    zeta = kl.worst_case_F_e.zeta_max[0]
    gamma, edge = 0.0045, 0.1455
    assert kl.worst_case_F_e.min_k[0] == pytest.approx(gamma * math.exp(-(0.14 + zeta - edge) / gamma))
    assert kl.worst_case_F_e.min_k[0] < 1e-13 < kl.scenario.min_k_b[1]
    # the a-priori worst case bounds the actual profile's value from below
    assert min(kl.worst_case_axis_peaks.min_k) <= min(kl.scenario.min_k_b)
    # hard saturation never goes below γ; no saturation leaves the box
    assert worst_case_gap(np.array([0.3]), np.array([0.15]), 0.97, "hard")[0] == pytest.approx(gamma)
    assert worst_case_gap(np.array([0.3]), np.array([0.15]), 0.97, "none")[0] < 0


def test_hypotheses_name_what_is_missing():
    base = build(make_scenario())
    assert theorem_hypotheses(base) == []
    cases = {
        "σ = 0": {"controller": {"sigma": 0.0}},
        "K_v ≤ ½I": {"controller": {"K_v": 0.5}},
        "Property 4": {"reference": {"saturation": "hard"}},
        "time-varying asymmetric BLF": {"controller": {"barrier": "constant"}, "initial": {"x": [0.14, 0.0]}},
    }
    for needle, sections in cases.items():
        st = build(make_scenario(**sections))
        th = compute_theory(st)
        assert not th.applicable
        assert any(needle in m for m in th.missing), (needle, th.missing)
        assert math.isnan(th.bound_factor) and np.isnan(th.certificate(np.array([1.0]))).all()


def test_remark_1_fraction():
    tv = feasible_fraction(build(make_scenario()))
    assert tv.fraction == 1.0 and tv.fraction_grid == 1.0
    const = feasible_fraction(build(make_scenario(controller={"barrier": "constant"}, initial={"x": [0.14, 0.0]})))
    # |x − x_r(0)| < k = k_c − k_d = 0.01 around x_r(0) = [0.14, 0], clipped by the box: (0.02/0.3)²
    assert const.fraction == pytest.approx((0.02 / 0.3) ** 2)
    assert const.fraction_grid == pytest.approx(const.fraction, rel=0.05)


def test_certificate_and_bound_factor():
    t = np.array([0.0, 10.0, 1e9])
    B = certificate(t, 2.0, 0.1, 0.05)
    assert B[0] == 2.0 and B[-1] == pytest.approx(0.5) and B[1] == pytest.approx(1.5 * math.exp(-1) + 0.5)
    assert bound_factor(0.0, 1.0, 0.0) == 0.0


def test_theory_round_trips_through_json(paper_theory):
    d = json.loads(json.dumps(paper_theory.to_dict()))
    for key in ("mu", "c", "V2_0", "lambda_max_Mx", "bound_factor"):
        assert key in d
    back = Theory.from_dict(d)
    assert back.to_dict() == paper_theory.to_dict()
    assert Theory.from_dict({**d, "bound_factor": None}).bound_factor != Theory.from_dict(d).bound_factor


def test_c_uses_the_true_theta_not_the_initial_error():
    """(35) prints c = (σ/2)‖θ̃‖²; the bound needs the constant (σ/2)‖θ‖². With θ̂(0) ≠ 0 the two differ."""
    th = compute_theory(build(make_scenario(controller={"theta_hat_0": [3.0, 3.0]})))
    assert th.c == pytest.approx(0.5 * 0.01 * (1.5**2 + 1.0**2))  # 0.01625, not 0.5·0.01·(1.5² + 2²) = 0.03125


def test_mu_terms_of_35_with_a_full_gamma():
    th = compute_theory(build(make_scenario(controller={"Gamma": [[2.0, 0.5], [0.5, 1.0]], "sigma": 0.1})))
    terms = th.to_dict()["mu_terms"]
    lam_Gi = np.linalg.eigvalsh(np.linalg.inv([[2.0, 0.5], [0.5, 1.0]])).max()
    assert terms["sigma/lambda_max(Gamma^-1)"] == pytest.approx(0.1 / lam_Gi)
    # K_v = I: 2·λ_min(K_v − ½I)/λ_max(M_x) = 1/λ_max(M_x) with λ_max(M_x) = 7.40 kg over the paper's box
    assert terms["2*lambda_min(K_v-I/2)/lambda_max(M_x)"] == pytest.approx(1.0 / th.lambda_max_Mx)
    assert th.lambda_max_Mx == pytest.approx(7.40, abs=0.01)
    assert th.mu == pytest.approx(min(8.0, 1.0 / th.lambda_max_Mx, 0.1 / lam_Gi))


def test_admittance_response_is_the_exact_solution_of_12():
    """The closed form of ζ (particular solution per piece + homogeneous response across breakpoints) against a
    tight DOP853 solve of (12), for a force mixing pulses, a windowed sinusoid and a step, over- and underdamped."""
    from scipy.integrate import solve_ivp

    from blfrun.analysis.theory import AdmittanceResponse
    from blfrun.signals.piecewise import ScalarSignal

    force = {"kind": "sum", "terms": [
        {"kind": "pulse", "amplitude": [1.0, 2.0]},
        {"kind": "sinusoid", "amplitude": [0.5, 3.0], "omega": [7.0, 40.0], "phase": 0.3, "start": 1.0, "stop": 6.0},
        {"kind": "step", "time": 2.5, "amplitude": [-1.0, 0.5]},
    ]}  # fmt: skip
    for adm in ({"k_m": 20.0, "k_v": 20.0, "k_k": 100.0}, {"k_m": 1.0, "k_v": 30.0, "k_k": 5.0}):
        st = build(make_scenario(force=force, admittance=adm, simulation={"duration": 8.0}))
        P = st.loop.params
        resp = AdmittanceResponse.of(st.loop.force, P.k_m, P.k_v, P.k_k, 8.0)
        sig, n = ScalarSignal(st.loop.force), st.loop.n

        def rhs(t, y, sig=sig, n=n, P=P):
            return np.concatenate([y[n:], (sig.evaluate(t)[0] - P.k_v * y[n:] - P.k_k * y[:n]) / P.k_m])

        stops = np.unique(np.concatenate([[0.0], resp.starts, [8.0]]))
        y, t_all, z_all, dz_all = np.zeros(2 * n), [], [], []
        for a, b in zip(stops[:-1], stops[1:], strict=True):
            tt = np.linspace(a, b, 17)
            sol = solve_ivp(rhs, (a, b), y, method="DOP853", rtol=1e-12, atol=1e-14, t_eval=tt)
            t_all.append(tt), z_all.append(sol.y[:n].T), dz_all.append(sol.y[n:].T)
            y = sol.y[:, -1]
        t = np.concatenate(t_all)
        z, dz, ddz, f = resp.evaluate(t)
        scale = np.abs(np.concatenate(z_all)).max()
        assert np.abs(z - np.concatenate(z_all)).max() <= 1e-9 * scale
        assert np.abs(dz - np.concatenate(dz_all)).max() <= 1e-8 * np.abs(np.concatenate(dz_all)).max()
        assert np.allclose(P.k_m * ddz + P.k_v * dz + P.k_k * z, f, rtol=0, atol=1e-12)  # (12)
        assert np.allclose(resp.zeta(t), z, rtol=0, atol=1e-15)


def test_reference_envelope_is_bounded_for_a_fast_force_and_certified_on_any_grid():
    """A sinusoid at ω = 1e12 rad/s (the largest number a scenario accepts) costs no more than any force (its
    response shrinks as 1/ω, and the branch and bound counts a sinusoid too fast for an interval as a bounded
    wiggle); a first grid that would exceed the bound is coarsened, and the bounds stay the same."""
    from blfrun.analysis.theory import ENVELOPE_MAX_SAMPLES, _reference_envelope

    st = build(make_scenario(force={"kind": "sinusoid", "amplitude": [5.0, 10.0], "omega": 1e12}))
    env = reference_envelope(st)
    assert env.samples <= ENVELOPE_MAX_SAMPLES and env.resolved
    assert max(env.zeta_max) < 1e-12  # the start transient, |ζ| ~ A/(k_m ω ω_n) ≈ 1e-13 m: the force moves nothing
    assert min(env.min_k_b) == pytest.approx(0.01, rel=1e-9)  # k_c − k_d: the force moves nothing
    fine = _reference_envelope(build(make_scenario()), dt=1e-6)  # 4e7 points asked: the first grid is capped
    assert fine.samples <= 3 * ENVELOPE_MAX_SAMPLES and fine.dt > 1e-6
    assert min(fine.min_k_b) == pytest.approx(1.9438284985e-6, rel=1e-9)  # the same bound


def test_reference_envelope_is_shared_by_runs_that_share_its_inputs():
    a = reference_envelope(build(make_scenario()))
    b = reference_envelope(build(make_scenario(controller={"theta_hat_0": [1.0, 2.0], "sigma": 0.05})))
    c = reference_envelope(build(make_scenario(force={"kind": "pulse", "amplitude": [1.5, 2.0]})))
    assert a is b and c is not a and c.min_k_b != a.min_k_b


def test_theory_sections_are_typed(paper_theory):
    from blfrun.analysis.theory import BarrierLimits, BoxSurvey, FeasibleSet, MuTerms, ReferenceEnvelope

    th = paper_theory
    assert isinstance(th.k_limits, BarrierLimits) and isinstance(th.k_limits.scenario, ReferenceEnvelope)
    assert isinstance(th.box, BoxSurvey) and isinstance(th.remark_1, FeasibleSet)
    assert isinstance(th.mu_terms, MuTerms) and th.mu == pytest.approx(th.mu_terms.leakage)
    d = th.to_dict()  # summary.json keeps its keys
    assert set(d["k_limits"]["worst_case_F_e"]) == {"F_e", "zeta_max", "min_k"}
    assert set(d["k_limits"]["worst_case_axis_peaks"]) == {"f_peak", "zeta_max", "min_k"}
    assert set(d["mu_terms"]) == {"2*kappa_z", "2*lambda_min(K_v-I/2)/lambda_max(M_x)", "sigma/lambda_max(Gamma^-1)",
                                  "active"}  # fmt: skip


def test_reference_envelope_finds_a_crest_the_search_grid_straddles():
    """x_d,1 = 0.13 sin(ωt) with a period of 314.5 grid spacings (10 ms): every other crest falls on a sample, the
    others halfway between two, 6.5e-6 m below their top. A small pulse lifts one of those by 2e-6 m: that crest is
    the true max of x̄_r, and a search refined around the best samples (the even crests) misses it. The envelope is
    a bound: never above the smallest k_b of a dense sample, and within 1e-9 of it."""
    from blfrun.analysis.theory import AdmittanceResponse

    w = 2 * math.pi / 3.145
    traj = {"kind": "lissajous", "amplitude": [0.13, 0.05], "omega": [w, 0.5], "phase": [math.pi / 2 - w, 0.0]}
    force = {"kind": "pulse", "amplitude": [1.5e-4, 0.0], "onset": 14.8, "rise": 0.5, "hold": 0.5, "fall": 0.5}
    st = build(make_scenario(trajectory=traj, force=force))
    env = reference_envelope(st)
    P = st.loop.params
    resp = AdmittanceResponse.of(st.loop.force, P.k_m, P.k_v, P.k_k, 40.0)
    t = np.linspace(0.0, 40.0, 1_000_001)
    k_b = 0.15 - (st.loop.trajectory.value(t) + resp.zeta(t))[:, 0]  # x̄_r stays in the linear band (< βk_c)
    assert env.min_k_b[0] <= k_b.min() <= env.min_k_b[0] + 1e-9 * 0.15
    assert abs(env.t_min_k_b[0] - t[np.argmin(k_b)]) < 1e-3  # the lifted crest, at 16.725 s


def test_force_peaks_are_bounds_not_samples():
    """The shipped lissajous scenario's 3 N sinusoid peaks between the envelope's samples: its per-axis peak, which
    the worst-case gap multiplies by ‖h‖₁, is the exact 3 N (a bound), not a sample below it."""
    st = build(blfrun.load_scenario(ROOT / "scenarios" / "lissajous.toml"))
    env = reference_envelope(st)
    assert env.f_peak[0] >= 3.0 and env.f_peak[0] == pytest.approx(3.0, rel=1e-14) and env.f_peak[1] == 0.0


def test_the_particular_solution_of_a_sum_is_that_of_its_terms_bit_for_bit():
    # _particular solves every piece of every channel at once (a long sum has a channel a term)
    from blfrun.analysis.theory import _particular
    from blfrun.scenario.forces import PulseForce, SinusoidForce, StepForce, SumForce

    terms = [
        PulseForce(),
        StepForce(time=2.0, amplitude=[0.5, -1.0], duration=3.0),
        SinusoidForce(amplitude=[0.3, 0.1], omega=4.0, phase=0.5, offset=[0.1, 0.0], start=1.0, stop=6.0),
    ]
    k_m, k_v, k_k = np.array([20.0, 15.0]), np.array([20.0, 25.0]), np.array([100.0, 80.0])
    whole = _particular(SumForce(terms=terms).build(2), k_m, k_v, k_k).channels
    alone = [c for f in terms for c in _particular(f.build(2), k_m, k_v, k_k).channels]
    assert len(whole) == len(alone) == 3
    for a, b in zip(whole, alone, strict=True):
        for name in ("edges", "origin", "poly", "sin"):
            assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert _particular(SumForce().build(2), k_m, k_v, k_k).channels == ()
