"""Simulation outcomes: ok runs, barrier crossings, precision loss, infeasible starts — never NaN."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import ROOT, make_scenario

import blfrun
from blfrun.results.run import SERIES

SHORT = {"duration": 1.5, "output_dt": 0.05}


def test_short_paper_run_is_ok_and_complete():
    run = blfrun.simulate(make_scenario(simulation=SHORT), engine="reference")
    assert run.status == "ok" and run.event is None
    assert len(run.data) == 31 and run.data["t"].iloc[-1] == 1.5
    for stem, _kind in SERIES:
        assert (stem in run.data) or (f"{stem}_1" in run.data)
    assert np.isfinite(run.data.to_numpy()).all()
    m = run.metrics
    assert all(v > 0 for v in m["min_constraint_margin"]) and m["rhs_evaluations"] > 0


def test_no_saturation_under_a_large_force_crosses_the_barrier():
    """The ablation 'saturation = none' lets x_r leave the box: reported, not crashed, no NaN."""
    s = make_scenario(
        reference={"saturation": "none"},
        force={"kind": "step", "time": 0.2, "amplitude": [0.0, 12.0]},
        simulation={"duration": 3.0, "output_dt": 0.01},
    )
    run = blfrun.simulate(s, engine="reference")
    assert run.status == "barrier-crossed"
    assert run.event["coordinate"] == 2 and 0.2 < run.event["time"] < 3.0
    assert run.data["t"].iloc[-1] == pytest.approx(run.event["time"])
    assert np.isfinite(run.data.to_numpy()).all()


def test_deep_saturation_stops_with_precision_lost():
    s = make_scenario(
        trajectory={"kind": "constant", "point": [0.0, 0.1]},
        initial={"x": [0.0, 0.1]},
        force={"kind": "step", "time": 0.0, "amplitude": [0.0, 30.0]},
        simulation={"duration": 3.0, "output_dt": 0.01},
    )
    run = blfrun.simulate(s, engine="reference")
    assert run.status == "precision-lost", run.message
    assert run.event["coordinate"] == 2 and "k_resolution" in run.message


def test_constant_barrier_cannot_start_far_from_the_reference():
    s = make_scenario(controller={"barrier": "constant"}, initial={"x": [-0.1, -0.1]}, simulation=SHORT)
    run = blfrun.simulate(s, engine="reference")
    assert run.status == "infeasible-start" and run.event["coordinate"] == 1


def test_time_varying_barrier_starts_next_to_a_corner():
    s = make_scenario(initial={"x": [-0.145, -0.145]}, simulation=SHORT)
    run = blfrun.simulate(s, engine="reference")
    assert run.status == "ok" and min(run.metrics["min_constraint_margin"]) > 0


def test_signal_accessor_and_the_dataframe_export():
    """run.signal gives (N, n) arrays (samples, or samples and steps merged in time order, cached)."""
    run = blfrun.simulate(make_scenario(simulation=SHORT))
    z = run.signal("z")
    assert z.shape == (len(run.data), 2) and np.array_equal(z[:, 1], run.data["z_2"].to_numpy())
    assert run.signal("V_2").shape == (len(run.data),)
    both = run.signal("z", steps=True)
    t = run.signal("t", steps=True)
    assert len(both) == len(run.data) + len(run.steps) and np.all(np.diff(t) >= 0)
    assert run.signal("z", steps=True) is both  # computed once
    merged = run.to_pandas(steps=True)
    assert np.array_equal(merged[["z_1", "z_2"]].to_numpy(), both) and merged["step"].sum() == len(run.steps)
    with pytest.raises(KeyError, match="no signal 'zz'"):
        run.signal("zz")
    import dataclasses

    assert dataclasses.replace(run, data=run.data.iloc[:3]).signal("z").shape == (3, 2)  # a replaced frame is seen


def test_summary_keys_are_unchanged():
    run = blfrun.simulate(make_scenario(simulation=SHORT))
    assert list(run.summary()) == ["name", "status", "message", "event", "frame", "metrics", "solver", "provenance",
                                   "scenario"]  # frame: what the positions are relative to (docs/report.md)
    from blfrun.analysis.checks import check_run

    judgement = check_run(run)
    keys = list(run.summary(judgement))
    assert keys[-4:] == ["theory", "checks", "verdict", "scenario"] and run.summary(judgement)["status"] == "ok"
    assert isinstance(run.summary(judgement)["verdict"]["as_expected"], bool)


def test_jit_timer_measures_a_compilation():
    from numba import njit

    from blfrun.results.simulate import jit_timer

    @njit
    def fresh(x):  # a new dispatcher: its first call compiles
        return x + 1.5

    with jit_timer() as jit:
        assert fresh(1.0) == 2.5
    assert jit.seconds > 0
    with jit_timer() as again:
        fresh(2.0)
    assert again.seconds == 0.0


def test_compile_time_is_stated_and_left_out_of_the_wall_time():
    import time

    from blfrun.model.build import build
    from blfrun.results.simulate import run_from_raw, simulate_setup
    from blfrun.sim.engines import integrate_setup

    s = make_scenario(simulation={"duration": 0.5, "output_dt": 0.05})
    setup = build(s)
    warm = simulate_setup(setup, scenario=s)
    assert "compile_time_s" not in simulate_setup(setup, scenario=s).solver  # warm: nothing compiled
    raw = integrate_setup(setup)
    t0 = time.perf_counter() - 1.0  # as if this run had started 1 s ago, 0.75 s of it compiling
    run = run_from_raw(setup, raw, 0.25, t0, compile_time_s=0.75, scenario=s)
    assert run.solver["compile_time_s"] == run.metrics["compile_time_s"] >= 0.75
    assert 0.25 <= run.solver["wall_time_s"] == run.metrics["wall_time_s"] < 0.25 + warm.solver["wall_time_s"] + 1.0


@pytest.mark.parametrize(
    "sections",
    [
        {},  # inside the domain
        {"controller": {"barrier": "constant"}},  # |ξ(0)| ≥ 1 under the constant barrier
        {"controller": {"barrier": "constant"}, "initial": {"x": [-0.1, -0.1]}},
        {"initial": {"x": [-0.145, -0.145]}},  # next to a corner: inside
        {"initial": {"x": [0.01, -0.149], "dq": [40.0, -40.0]}},
        {"controller": {"barrier": "none"}, "reference": {"saturation": "none"}},
        {"controller": {"theta_hat_0": [3.0, 0.0], "sigma": 0.5}, "initial": {"dq": [1.0, 2.0]}},
    ],
)
def test_the_kernel_tests_the_start_and_gives_V2_0_as_the_numpy_loop(sections):
    """start_result and the theory's V₂(0) use the compiled kernel's right-hand side: the same domain code and
    V₂(0) as :meth:`ClosedLoop.domain_code` / :meth:`ClosedLoop.evaluate` of the initial state."""
    from blfrun.analysis.theory import initial_V2
    from blfrun.model.build import build
    from blfrun.results.simulate import start_result
    from blfrun.sim.engines import start_code

    s = make_scenario(simulation=SHORT, **sections)
    setup = build(s)
    with np.errstate(all="ignore"):
        sig0 = setup.loop.evaluate(0.0, setup.y0)
    assert start_code(setup) == setup.loop.domain_code(sig0)
    raw = start_result(setup)
    assert (raw is None) == (setup.loop.domain_code(sig0) == 0)
    V2 = float(sig0["V_2"])
    assert initial_V2(setup) == pytest.approx(V2, rel=1e-12, abs=1e-14) or not np.isfinite(V2)
    if raw is not None:  # its one row: the kernel's evaluation, the numpy loop's values
        run = blfrun.results.simulate.run_from_raw(setup, raw, 0.0, 0.0, scenario=s)
        assert run.status == "infeasible-start" and run.solver["engine"] == "none"
        assert run.signal("z")[0] == pytest.approx(sig0["z"], rel=1e-12)


@pytest.mark.parametrize("sections", [{}, {"controller": {"barrier": "constant"}}])  # a run, an infeasible start
def test_a_reference_engine_run_never_calls_the_compiled_kernel(monkeypatch, sections):
    """The start test, an infeasible start's row and the theory's V₂(0) of a run on the reference engine come from
    the numpy closed loop (the compiled kernel is the compiled engine's alone): V₂(0) is then the series' first
    V_2 exactly."""
    from blfrun.analysis.checks import check_run
    from blfrun.sim.compiled import twolink_kernel as twolink
    def refuse(*_a, **_k):
        raise AssertionError("the compiled kernel was called for a reference-engine run")

    for name in ("start_code", "outputs", "integrate"):
        monkeypatch.setattr(twolink, name, refuse)
    for engine_in in ("file", "argument"):
        sim = {**SHORT, "engine": "reference"} if engine_in == "file" else SHORT
        s = make_scenario(simulation=sim, **sections)
        run = blfrun.simulate(s, engine="reference" if engine_in == "argument" else None)
        th, _checks = check_run(run)
        assert th.V2_0 == run.signal("V_2")[0] or not np.isfinite(th.V2_0)


# --- one coordinate frame: the positions of an asymmetric-box run are relative to task.origin ---------------

ASYM = ROOT / "scenarios" / "asymmetric-box.toml"  # origin [0, 0.3], box [[-0.10, 0.20], [-0.05, 0.15]]


def _asym_run(**overrides):
    return blfrun.simulate(blfrun.load_scenario(ASYM, {"simulation.duration": 1.5, **overrides}))


def test_an_asymmetric_box_run_writes_its_positions_in_the_task_frame():
    """x(0) is initial.x as given, x_d(0) the trajectory's start (both relative to the origin, not the box centre),
    z = x − x_r and k_a, k_b are those of the centred loop, and the box margin is measured to [lo, hi]."""
    run = _asym_run(**{"initial.x": [0.02, -0.01]})
    x, x_d, x_r, x_bar_r = (run.signal(k) for k in ("x", "x_d", "x_r", "x_bar_r"))
    np.testing.assert_allclose(x[0], [0.02, -0.01], atol=1e-15)
    np.testing.assert_allclose(x_d[0], [0.0, 0.0], atol=1e-15)  # min-jerk start = [0, 0] in the task frame
    np.testing.assert_allclose(x_r[0], x_d[0], atol=1e-15)
    np.testing.assert_allclose(x_bar_r[0], x_d[0], atol=1e-15)
    np.testing.assert_allclose(run.signal("z"), x - x_r, atol=1e-15)  # frame-free
    lo, hi = np.array([-0.10, -0.05]), np.array([0.20, 0.15])
    xs = run.signal("x", steps=True)
    np.testing.assert_allclose(run.metrics["min_constraint_margin"], np.minimum(hi - xs, xs - lo).min(axis=0),
                               atol=1e-15)  # fmt: skip
    np.testing.assert_allclose(run.metrics["max_abs_x"], np.abs(xs).max(axis=0))
    s = run.summary()
    assert s["frame"]["origin"] == [0.0, 0.3] and s["frame"]["box"] == [[-0.10, 0.20], [-0.05, 0.15]]
    assert s["frame"]["positions"].startswith("task frame")


def test_a_symmetric_box_states_its_frame_and_converts_nothing():
    """shift 0: the task frame is the loop's own (nothing converted: to_task_frame hands the matrix back as it is),
    and summary.json states the frame all the same."""
    from blfrun.results.simulate import to_task_frame
    from blfrun.scenario.frame import TaskFrame

    m = np.arange(12.0).reshape(4, 3)
    frame = TaskFrame.of_box([0.0, 0.3], k_c=[0.15, 0.1])
    assert frame.symmetric and to_task_frame(m, ("t", "x_1", "x_2"), frame) is m and m[0, 1] == 1.0
    moved = to_task_frame(m.copy(), ("t", "x_1", "x_2"), TaskFrame.of_box([0.0, 0.3], [[-0.1, 0.2], [-0.1, 0.1]]))
    np.testing.assert_array_equal(moved, m + [0.0, 0.05, 0.0])  # only the position columns, by the centre
    summary = blfrun.simulate(make_scenario(simulation=SHORT)).summary()
    assert summary["frame"]["box"] == [[-0.15, 0.15], [-0.15, 0.15]] and summary["frame"]["centre"] == [0.0, 0.0]
