"""Building the closed loop: initial state, and the hypotheses rejected before simulating."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import ROOT, make_scenario

from blfrun.core.errors import ScenarioError
from blfrun.model.build import build, output_times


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
    from blfrun.model.departed import DepartedLoop
    from blfrun.model.loop import ClosedLoop

    plain = build(make_scenario())
    dep = build(make_scenario(departures={"force_bias": [0.3, -0.4], "spike": {"amplitude": 2.0, "measured": False}}))
    assert type(plain.loop) is ClosedLoop and isinstance(dep.loop, DepartedLoop)
    assert type(dep.loop.controller) is ClosedLoop and dep.loop.force is dep.loop.controller.force
    t = np.linspace(0.0, 20.0, 41)
    np.testing.assert_array_equal(dep.loop.force.value(t), plain.loop.force.value(t) + [0.3, -0.4])
    assert dep.F_e == pytest.approx(plain.F_e + 0.5)  # the bias raises F_e; an unmeasured spike does not
    assert set(dep.loop.t_stops) >= set(plain.loop.t_stops) and len(dep.loop.t_stops) > len(plain.loop.t_stops)


# --- Assumption 1 on an asymmetric box: a guaranteed bound of x_d − shift, never a sample maximum -------------

ASYM_BOX = {"origin": [0.0, 0.3], "box": [[-0.10, 0.20], [-0.15, 0.15]]}  # shift [0.05, 0], k_c = 0.15, βk_c = 0.1455
H = 40.0 / 20000  # the spacing of a 20001-point sample of the paper's 40 s


def _asym(axis_1: dict) -> dict:
    traj = {"kind": "lissajous", "center": [0.05, 0.0], "amplitude": [axis_1["A"], 0.05],
            "omega": [axis_1["omega"], 0.5], "phase": [axis_1["phase"], 0.0]}  # fmt: skip
    return {"task": ASYM_BOX, "trajectory": traj, "initial": {"x": [0.0, 0.0]}}


def test_a_lissajous_peak_between_samples_breaks_14():
    """A period of 400 sample spacings with its crests halfway between two samples: every sample misses the crest
    by A(1 − cos(π/400)) ≈ 4.5e-6 m, so a sample maximum stays 3.5e-6 m below βk_c while the crest, 1e-6 m above
    it, breaks (14)."""
    w = 2 * np.pi / (400 * H)
    s = make_scenario(**_asym({"A": 0.1455 + 1e-6, "omega": w, "phase": np.pi / 2 - w * 0.5 * H}))
    with pytest.raises(ScenarioError) as e:
        build(s)
    # said in the task frame of the scenario: x_d,1 = 0.05 + 0.145501 m, the band βk_c about the centre 0.05
    msg = e.value.message
    assert e.value.key == "trajectory" and "x_d,1 reaches 0.195501 m" in msg and "(14)" in msg
    assert "(-0.0955, 0.1955) m" in msg and "task.box[0] = [-0.1, 0.2]" in msg


def test_an_aliased_lissajous_leaving_the_box_breaks_14():
    """ω = 2π/h puts every sample at the same phase, where |x_d,1 − 0.05| = 0.1414 m; the curve reaches 0.2 m,
    beyond k_c = 0.15 m: x_d leaves the box (x_d,1 = 0.25 m in the task frame, beyond its face 0.2 m)."""
    s = make_scenario(**_asym({"A": 0.2, "omega": 2 * np.pi / H, "phase": float(np.arcsin(0.1414 / 0.2))}))
    with pytest.raises(ScenarioError) as e:
        build(s)
    assert e.value.key == "trajectory" and "reaches 0.25 m" in e.value.message


def test_k_d_on_an_asymmetric_box_is_the_exact_extremum():
    """The shipped asymmetric box: k_d of the shifted min-jerk reach is exact (its ends), with both signed sides."""
    s = make_scenario(task={"origin": [0.0, 0.3], "box": [[-0.10, 0.20], [-0.05, 0.15]]},
                      trajectory={"kind": "min-jerk", "start": [0.0, 0.0], "goal": [0.15, 0.10]},
                      initial={"x": [0.0, 0.0]})  # fmt: skip
    st = build(s)
    np.testing.assert_allclose(st.x_d_range.hi, [0.10, 0.05], rtol=2e-12)  # goal − shift (+ a rounding allowance)
    np.testing.assert_allclose(st.x_d_range.lo, [-0.05, -0.05], rtol=2e-12)  # start − shift
    np.testing.assert_allclose(st.k_d, [0.10, 0.05], rtol=2e-12)
    assert st.x_d_range.exact.all()


def test_a_force_bound_below_the_force_is_refused(monkeypatch):
    """F_e of Assumption 2 is the model's bound(); one below ‖f_e(t)‖ (a plugin's, say) is refused."""
    from blfrun.scenario.forces import SinusoidForce

    monkeypatch.setattr(SinusoidForce, "bound", lambda self, n, base_dir=None: 1.0)
    with pytest.raises(ScenarioError) as e:
        build(make_scenario(force={"kind": "sinusoid", "amplitude": [3.0, 0.0], "omega": 1.2566}))
    assert e.value.key == "force" and "F_e = 1 N" in e.value.message and "Assumption 2" in e.value.message


def test_f_e_is_the_tighter_of_the_triangle_inequality_and_the_per_axis_bounds():
    """A sum of a pulse (peak [2, 4] N at 10-20 s) and a sinusoid (0.3 N per axis): ‖·‖ of the per-axis bounds
    sqrt(2.3² + 4.3²) is below the triangle inequality 2√5 + 0.3√2."""
    force = {"kind": "sum", "terms": [{"kind": "pulse"}, {"kind": "sinusoid", "amplitude": 0.3, "omega": 3.0}]}
    st = build(make_scenario(force=force))
    assert st.F_e == pytest.approx(np.hypot(2.3, 4.3), rel=1e-9) and st.F_e >= np.hypot(2.3, 4.3)
    assert st.F_e < 2 * np.sqrt(5) + 0.3 * np.sqrt(2)


def test_the_model_does_not_carry_the_scenario_and_nothing_reads_it_back():
    """The frozen model holds what its consumers need, not the Scenario; no module outside build reads
    ``setup.scenario`` (issue 22: hand-offs that do not reach back)."""
    import dataclasses
    import re
    from pathlib import Path

    import blfrun
    from blfrun.scenario.schema import Scenario

    s = make_scenario()
    setup = build(s)
    assert not hasattr(setup, "scenario")
    assert not any(isinstance(getattr(setup, f.name), Scenario) for f in dataclasses.fields(setup))
    assert (setup.name, setup.duration, setup.simulation, setup.checks) == (s.name, s.simulation.duration,
                                                                          s.simulation, s.checks)  # fmt: skip
    with pytest.raises(dataclasses.FrozenInstanceError):
        setup.name = "other"  # type: ignore[misc]
    root = Path(blfrun.__file__).parent
    readers = [str(p.relative_to(root)) for p in root.rglob("*.py")
               if p.name != "build.py" and re.search(r"setup\.scenario\b", p.read_text())]  # fmt: skip
    assert readers == []


def test_the_barrier_is_one_frozen_value_made_by_build():
    """``controller.barrier`` (a mode string or a plugin's table) becomes one :class:`Barrier` in the build:
    the loop's parameters hold it, with its code, flags and reasons."""
    import dataclasses

    from blfrun.model.blocks.barriers import BARRIER_CODES, Barrier

    for mode, flags, theorem in (("time-varying", (True, True), False), ("constant", (True, False), True),
                                 ("none", (False, False), True)):  # fmt: skip
        setup = build(make_scenario(controller={"barrier": mode}, initial={"x": [0.01, 0.0]}))
        b = setup.loop.params.barrier
        assert isinstance(b, Barrier) and b is setup.barrier and str(b) == mode
        assert b.code == BARRIER_CODES[mode] and b.flags == flags and not b.plugin
        assert (b.theorem_reason() is not None) == theorem and b.compiled_reason() is None
        assert int(setup.loop.pack["barrier"][0]) == b.code  # the packed record: the same code as before
        with pytest.raises(dataclasses.FrozenInstanceError):
            b.code = 0  # type: ignore[misc]


def _refusal(**sections) -> ScenarioError:
    with pytest.raises(ScenarioError) as e:
        build(make_scenario(**sections))
    return e.value


def test_a_declared_failure_of_14_is_built_as_an_ablation_with_the_refusals_message():
    """Issue 25: `--set trajectory.radius=0.149 --set 'checks.expect={assumption-1 = "failed"}'` was refused (exit
    2) like the undeclared scenario; declared, it is built, the violation recorded, and Theorem 1 does not apply."""
    from blfrun.analysis.theory import corollary_hypotheses, theorem_hypotheses

    traj = {"kind": "circle", "radius": 0.149}
    refused = _refusal(trajectory=traj)  # undeclared: still refused, same key and message
    assert refused.key == "trajectory" and "(14)" in refused.message
    setup = build(make_scenario(trajectory=traj, checks={"expect": {"assumption-1": "failed"}}))
    assert setup.hypotheses_violated == (("assumption-1", refused.message),)
    assert any(refused.message in r for r in theorem_hypotheses(setup))
    assert any(refused.message in r for r in corollary_hypotheses(setup))
    assert build(make_scenario()).hypotheses_violated == ()  # a scenario as it is records nothing
    # declared something else (or passed): still refused
    assert _refusal(trajectory=traj, checks={"expect": {"initial-in-box": "failed"}}).message == refused.message


def test_a_declared_start_outside_the_box_is_built_and_never_integrated_36():
    from blfrun.core.statuses import RunStatus
    from blfrun.results.simulate import classify, start_result

    refused = _refusal(initial={"x": [0.0, 0.16]})
    setup = build(make_scenario(initial={"x": [0.0, 0.16]}, checks={"expect": {"initial-in-box": "failed"}}))
    assert setup.hypotheses_violated == (("initial-in-box", refused.message),)
    raw = start_result(setup)
    assert raw is not None and raw.stats.steps_accepted == 0  # outside the domain: nothing to integrate
    status, msg, _ = classify(setup, raw)
    assert status == RunStatus.INFEASIBLE_START and refused.message in msg and "outside the box" in msg


def test_a_declared_failure_that_cannot_be_simulated_is_still_refused_saying_why():
    # a box reaching the stretched arm: J singular inside it (the closed loop inverts J)
    box = {"origin": [0.0, 0.45], "k_c": [0.15, 0.15]}
    plain = _refusal(task=box, initial={"x": [0.0, 0.0]})
    declared = _refusal(task=box, initial={"x": [0.0, 0.0]}, checks={"expect": {"jacobian-nonsingular": "failed"}})
    assert declared.key == plain.key and declared.message.startswith(plain.message)
    assert "cannot be simulated" in declared.message and "singular" in declared.message
    # a start out of reach: inverse kinematics has no joint angles to start from
    far = _refusal(initial={"x": [0.0, 0.4]}, checks={"expect": {"initial-in-box": "failed"}})
    assert far.key == "initial.x" and "inverse kinematics" in far.message and "cannot be simulated" in far.message


# --- the messages quote the positions in the task frame (relative to task.origin), with the box [lo, hi] --------


def test_the_initial_in_box_message_quotes_the_given_position_and_the_box():
    """Issue 25: initial.x = [0.2, 0] on the box [-0.10, 0.20] (centre 0.05) was reported as |x_1(0)| = 0.15 ≥ k_c,
    a centred value nobody wrote; it is x_1(0) = 0.2 m against task.box[0] = [-0.1, 0.2]."""
    import blfrun

    s = blfrun.load_scenario(ROOT / "scenarios" / "asymmetric-box.toml", {"initial.x": [0.2, 0.0]})
    with pytest.raises(ScenarioError) as e:
        build(s)
    msg = e.value.message
    assert e.value.key == "initial" and msg.startswith("x(0) = [0.2, 0.0] m is outside the box")
    assert "x_1(0) = 0.2 m is not inside task.box[0] = [-0.1, 0.2] m" in msg and "k_c" not in msg


def test_the_initial_in_box_message_of_a_symmetric_box_is_unchanged():
    with pytest.raises(ScenarioError) as e:
        build(make_scenario(initial={"x": [0.2, 0.0]}))
    assert e.value.message == ("x(0) = [0.2, 0.0] m is outside the box: |x_1(0)| = 0.2 ≥ k_c = 0.15 "
                               "(condition (36))")  # fmt: skip


def test_setup_frame_is_the_box_as_given():
    import blfrun

    st = build(blfrun.load_scenario(ROOT / "scenarios" / "asymmetric-box.toml"))
    assert st.frame.box.tolist() == [[-0.10, 0.20], [-0.05, 0.15]] and st.frame.origin.tolist() == [0.0, 0.3]
    np.testing.assert_array_equal(st.frame.centre, st.shift)
    np.testing.assert_array_equal(st.frame.centre + st.frame.origin, st.loop.params.origin)


def test_a_tiny_force_is_not_refused_for_a_bound_the_norm_underflowed_below():
    """A falsifying example of the slow property test: a pulse of 3.48e-160 N has the exact bound 2‖A‖, but the
    unscaled norm of its samples (squares of 1e-320: subnormal) came out 1e-5 above it and build refused it."""
    from helpers import make_scenario

    from blfrun.model.build import build

    s = build(make_scenario(force={"kind": "pulse", "amplitude": [0.0, 3.4831004989188796e-160], "onset": 0.0,
                                   "rise": 0.25, "hold": 0.0, "fall": 0.25}, simulation={"duration": 1.0}))  # fmt: skip
    assert 0 < s.F_e <= 2 * 3.4831004989188796e-160 * (1 + 1e-12)
