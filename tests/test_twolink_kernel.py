"""The compiled two-link engine (blfrun.sim.compiled.twolink_kernel) against the numpy closed loop and an independent
integrator.

* the compiled right-hand side equals ``ClosedLoop.rhs`` (derivative and domain code) on random states, in and
  out of the domain, for every saturation × barrier × λ placement (with full K_v and Γ, gravity, σ, θ̂(0)),
  and for every trajectory and force kind;
* ``compiled.integrate`` follows the reference engine's trajectory (same algorithm, other implementation);
* issue 2's acceptance test: over the whole 40 s paper run the compiled engine stays within 1e-6 m (in x) of
  ``solve_ivp(method="DOP853", rtol=1e-10, atol=1e-12)``;
* ``integrate_many`` gives, run by run, exactly what ``integrate`` gives.

The first use compiles the kernel (≈10 s once); numba caches it on disk afterwards.
"""

from __future__ import annotations

import os
import zlib

import numpy as np
import pytest
from helpers import make_scenario

from blfrun.model.build import build
from blfrun.results.run import signals_matrix
from blfrun.sim.compiled import kernels as compiled
from blfrun.sim.compiled import twolink_kernel as twolink
from blfrun.sim.engines import integrate_reference

SEED = int(os.environ.get("BLFRUN_TEST_SEED", "0"))
FULL_KV = [[1.2, 0.3], [0.3, 0.9]]
FULL_GAMMA = [[1.0, 0.2], [0.2, 0.5]]


def _random_states(setup, n, rng, spread=1.0):
    """States around the initial one: mostly in the domain, some (larger spread) outside."""
    y0 = setup.y0
    scale = np.r_[0.05, 0.05, 0.3, 0.3, 0.01, 0.01, 0.05, 0.05, 1.0, 1.0] * spread
    return [(rng.uniform(0, setup.t_out[-1]), y0 + rng.normal(size=10) * scale) for _ in range(n)]


def _compare(setup, states):
    """Assert kernel == reference on every state; return (number in the domain, set of codes seen)."""
    f = compiled.rhs_function(setup)
    inside, codes = 0, set()
    a, b = np.zeros(10), np.zeros(10)
    for t, y in states:
        a[:] = 0.0
        b[:] = 0.0
        ca = f(t, y, None, a)
        cb = setup.loop.rhs(t, y, None, b)
        assert ca == cb, f"domain code {ca} (kernel) != {cb} (reference) at t={t}, y={y.tolist()}"
        codes.add(cb)
        if cb == 0:
            inside += 1
            # ~1e-12 relative per block of the state, loosened by the factor 1/(1 − ξ²) that the BLF terms
            # apply to rounding errors (the equations are evaluated in a different order)
            xi = np.max(np.abs(setup.loop.evaluate(t, y)["xi"]))
            tol = 1e-12 / (1.0 - xi * xi)
            for k in range(0, 10, 2):
                scale = np.max(np.abs(b[k : k + 2]))
                assert np.max(np.abs(a[k : k + 2] - b[k : k + 2])) <= tol * scale, (t, y.tolist(), a, b)
    return inside, codes


def _compare_outputs(setup, states):
    """The kernel's output evaluation (``twolink.outputs``) equals ``ClosedLoop.evaluate`` column by column on the
    states inside the domain, to the tolerance of :func:`_compare`."""
    t = np.array([a for a, _ in states])
    y = np.array([b for _, b in states])
    got = twolink.outputs(setup, t, y)
    with np.errstate(all="ignore"):
        sig = setup.loop.evaluate(t, y)
    want, columns = signals_matrix(t, sig)
    assert got.shape == want.shape
    codes = np.array([setup.loop.rhs(a, b, None, np.zeros(10)) for a, b in states])
    inside = codes == 0
    xi = np.max(np.abs(sig["xi"]), axis=1)
    tol = 1e-12 / (1.0 - xi[inside] ** 2)
    for j, c in enumerate(columns):
        a, b = got[inside, j], want[inside, j]
        scale = max(np.max(np.abs(b)), 1e-300)
        bad = np.abs(a - b) > tol * scale
        assert not bad.any(), (c, a[bad][:3], b[bad][:3])


#: every combination; the fast suite runs the ones that hold each saturation, barrier and λ placement at least once
#: (the others, 15 of 18 at ~1 s each, in the slow suite)
FAST_OPTIONS = {("soft", "time-varying", "inside"), ("hard", "constant", "outside"), ("none", "none", "inside")}
OPTIONS = [
    (sat, bar, lam) if (sat, bar, lam) in FAST_OPTIONS else pytest.param(sat, bar, lam, marks=pytest.mark.slow)
    for sat in ("soft", "hard", "none")
    for bar in ("time-varying", "constant", "none")
    for lam in ("inside", "outside")
]


@pytest.mark.parametrize(("saturation", "barrier", "lam"), OPTIONS)
def test_rhs_matches_reference_for_every_option(saturation, barrier, lam):
    controller = {"barrier": barrier, "lambda_placement": lam, "K_v": FULL_KV, "Gamma": FULL_GAMMA,
                  "sigma": 0.05, "theta_hat_0": [0.7, 1.3], "kappa_z": [4.0, 3.0]}  # fmt: skip
    if barrier == "constant":
        controller["k_barrier"] = [0.12, 0.1]
    s = build(
        make_scenario(
            robot={"kind": "twolink", "lengths": [0.3, 0.32], "masses": [1.5, 1.0], "gravity": [0.3, -9.81]},
            reference={"saturation": saturation, "beta": 0.95},
            controller=controller,
            force={"kind": "pulse", "amplitude": [3.0, 6.0], "onset": 1.0},
            admittance={"k_m": [20.0, 15.0], "k_v": [20.0, 25.0], "k_k": [100.0, 60.0]},
        )
    )
    rng = np.random.default_rng(zlib.crc32(f"{saturation}/{barrier}/{lam}/{SEED}".encode()))
    states = _random_states(s, 150, rng) + _random_states(s, 100, rng, spread=6.0)
    # states whose reference x̄_r is deep in the saturation band (tiny k_b): resolution and barrier codes
    for t, y in _random_states(s, 50, rng):
        y = y.copy()
        y[4:6] = rng.uniform(-0.06, 0.06, 2)  # ζ
        states.append((t, y))
    inside, codes = _compare(s, states)
    _compare_outputs(s, states)
    assert inside >= 50
    if barrier != "none":
        assert codes & {1, 2}, codes  # barrier violations were exercised
    assert codes & {100, 101} or barrier != "none", codes


def _csv(tmp_path):
    p = tmp_path / "f.csv"
    t = np.linspace(0, 40, 81)
    rows = ["t,f_e_1,f_e_2", *[f"{a},{np.sin(a)},{np.cos(0.3 * a)}" for a in t]]
    p.write_text("\n".join(rows))
    return str(p)


TRAJECTORIES = [
    {"kind": "circle", "radius": 0.1, "omega": 0.7, "phase": 0.3, "center": [0.01, -0.02]},
    {"kind": "lissajous", "amplitude": [0.1, 0.08], "omega": [0.5, 1.1], "phase": [0.0, 0.4]},
    {"kind": "constant", "point": [0.05, -0.03]},
    {"kind": "min-jerk", "start": [0.0, 0.0], "goal": [0.1, -0.05], "t_start": 2.0, "duration": 3.0},
    {"kind": "waypoints", "times": [0.0, 5.0, 12.0, 30.0], "points": [[0.0, 0.0], [0.1, 0.05], [-0.05, 0.1],
                                                                     [0.0, 0.0]]},
]
FORCES = [
    {"kind": "pulse"},
    {"kind": "step", "time": 5.0, "amplitude": [1.0, -2.0], "duration": 7.0},
    {"kind": "constant", "amplitude": [0.5, -0.3]},
    {"kind": "sinusoid", "amplitude": [1.0, 2.0], "omega": [0.5, 2.0], "phase": [0.1, 0.0], "offset": [0.2, 0.0],
     "start": 3.0, "stop": 25.0},
    {"kind": "none"},
    {"kind": "sum", "terms": [{"kind": "pulse"}, {"kind": "sinusoid", "amplitude": 0.5, "omega": 3.0}]},
    "csv",
]


@pytest.mark.parametrize("trajectory", TRAJECTORIES, ids=lambda d: d["kind"])
@pytest.mark.parametrize("force", FORCES, ids=lambda d: d if isinstance(d, str) else d["kind"])
def test_rhs_matches_reference_for_every_signal(trajectory, force, tmp_path):
    if force == "csv":
        force = {"kind": "csv", "path": _csv(tmp_path)}
    s = build(make_scenario(trajectory=trajectory, force=force, initial={"x": [0.0, 0.0]}))
    rng = np.random.default_rng(7)
    states = _random_states(s, 60, rng)
    # every piece of every signal: times at and around the breakpoints
    for tb in s.loop.t_stops:
        for dt in (-1e-9, 0.0, 1e-9, 0.3):
            states.append((tb + dt, states[0][1]))
    inside, _ = _compare(s, states)
    assert inside >= 10


def test_rhs_nonfinite_and_box_codes():
    s = build(make_scenario(controller={"barrier": "none"}, reference={"saturation": "none"}))
    y = s.y0.copy()
    y[2] = np.nan
    _compare(s, [(1.0, y)])
    y = s.y0.copy()
    y[0] += 1.2  # far outside the box
    inside, codes = _compare(s, [(1.0, y)])
    assert codes == {100}


def _x(setup, Y):
    return setup.robot.fk(Y[:, :2]) - setup.loop.params.origin


def _engines_agree(s, atol_x):
    ref = integrate_reference(s)
    out = compiled.integrate(s)
    assert out.status == ref.status == 0 and len(out.t) == len(s.t_out) and out.t_last == s.t_out[-1]
    np.testing.assert_allclose(_x(s, out.y), _x(s, ref.y), rtol=0, atol=atol_x)
    assert out.step_y.shape == (out.stats.steps_accepted, 10) and out.stats.step_log_complete
    np.testing.assert_allclose(out.step_y[-1], out.y[-1])


# The two engines run the same algorithm on right-hand sides equal to ~1e-15; the step sequences coincide
# until a rounding-level difference flips one accept/reject decision, after which the trajectories differ by
# the integration error (~1e-7 m at the paper's rtol 1e-8). So "same trajectory to 1e-8 m" is tested at
# tolerances whose integration error is below that.
@pytest.mark.slow
def test_integrate_follows_reference_engine_through_force_onset():
    s = build(make_scenario(force={"kind": "pulse", "onset": 1.5}, simulation={"duration": 3.0, "rtol": 1e-10,
                                                                              "atol": 1e-12}))  # fmt: skip
    _engines_agree(s, 1e-8)


@pytest.mark.slow
def test_integrate_follows_reference_engine_paper_12s():
    s = build(make_scenario(simulation={"duration": 12.0, "rtol": 1e-10, "atol": 1e-12}))
    _engines_agree(s, 1e-8)


def test_issue2_acceptance_compiled_paper_run_within_1e6_m_of_dop853():
    """Issue 2 acceptance: the 40 s paper run, compiled engine vs DOP853 rtol 1e-10 / atol 1e-12 (1e-6 m in x)."""
    s = build(make_scenario())
    out = compiled.integrate(s)
    assert out.status == 0 and len(out.t) == len(s.t_out)
    Y = compiled.solve_ivp_reference(s, "DOP853", rtol=1e-10, atol=1e-12)
    assert np.all(np.isfinite(Y))
    dev = np.abs(_x(s, out.y) - _x(s, Y)).max()
    assert dev < 1e-6, f"max deviation in x {dev:.3g} m"


@pytest.mark.slow
def test_integrate_many_equals_sequential_integrate():
    setups = [build(make_scenario(force={"kind": "pulse", "amplitude": [a, 2 * a]}, simulation={"duration": d}))
              for a, d in ((0.0, 6.0), (1.0, 12.0), (2.5, 4.0), (1.7, 8.0))]  # fmt: skip
    many = compiled.integrate_many(setups, workers=2)
    # a run whose log overflows the per-run batch buffer is redone alone: same result
    few_rows = compiled.integrate_many(setups[:2], batch_log_rows=50)
    for i, s in enumerate(setups):
        one = compiled.integrate(s)
        for got in (many[i], few_rows[i]) if i < 2 else (many[i],):
            for field in ("t", "y", "step_t", "step_y"):
                assert np.array_equal(getattr(got, field), getattr(one, field)), field
            assert (got.status, got.code, got.t_last, got.stats) == (one.status, one.code, one.t_last, one.stats)


def test_engines_use_the_kernel_for_twolink():
    from blfrun.sim.engines import integrate_setup

    s = build(make_scenario(simulation={"duration": 2.0}))
    assert compiled.COMPILED.supports(s) is None
    raw = integrate_setup(s, "compiled")
    assert raw.engine == "compiled" and raw.status == 0 and raw.stats.steps_accepted > 0


@pytest.mark.parametrize("scenario", ["paper.toml", "arm3.toml"])
def test_closedloop_single_state_fast_path_equals_batch(scenario):
    """ClosedLoop.evaluate on one state (matmul, scalar signals) equals its batch evaluation to rounding."""
    from helpers import ROOT

    import blfrun

    s = build(blfrun.load_scenario(ROOT / "scenarios" / scenario))
    loop = s.loop
    rng = np.random.default_rng(3)
    Y = s.y0 + rng.normal(size=(40, len(s.y0))) * 0.01
    T = np.r_[rng.uniform(0, 40, 36), loop.t_stops[:4]]
    with np.errstate(all="ignore"):
        batch = loop.evaluate(T, Y)
        for k in range(len(T)):
            one = loop.evaluate(float(T[k]), Y[k])
            assert one.keys() == batch.keys()
            for key, val in one.items():
                ref = np.asarray(batch[key][k], dtype=float)
                assert np.shape(val) == ref.shape, key
                scale = max(float(np.max(np.abs(ref))), 1e-300) if ref.size else 1.0
                assert np.max(np.abs(np.asarray(val, dtype=float) - ref), initial=0.0) <= 1e-13 * scale, key


def test_paper_run_written_signals_equal_the_numpy_evaluation():
    """A run's time series come from the kernel's output evaluation; over the whole paper run they equal the numpy
    closed loop's: the state and what depends on it smoothly to 1e-12 of each column's scale, everything within
    1e-8 (the BLF terms amplify rounding by 1/(1 − ξ²) where k_b ≈ 2e-6 m at 14–17 s)."""
    s = build(make_scenario())
    raw = compiled.integrate(s)
    t, y = np.concatenate([raw.t, raw.step_t]), np.concatenate([raw.y, raw.step_y])
    got = compiled.outputs(s, t, y)
    with np.errstate(all="ignore"):
        want, columns = signals_matrix(t, s.loop.evaluate(t, y))
    smooth = {"t", "q", "dq", "x", "dx", "x_d", "x_bar_r", "x_r", "dx_r", "k_a", "k_b", "theta_hat", "V_2"}
    for j, c in enumerate(columns):
        stem = c.rsplit("_", 1)[0] if c[-1].isdigit() and not c.startswith("V_") else c
        rel = np.max(np.abs(got[:, j] - want[:, j])) / max(np.max(np.abs(want[:, j])), 1e-300)
        assert rel <= (1e-12 if stem in smooth else 1e-8), (c, rel)
