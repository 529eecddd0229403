"""The compiled URDF chain engine (blfrun.plant.chain_dynamics, blfrun.sim.compiled.chain_kernel) against Pinocchio and
the reference.

* the chain's kinematics and dynamics (frame position, J, J̇, the joint-torque regressor Y, the Slotine–Li
  regressor, M, the bias C q̇ + G and the forward dynamics) equal UrdfRobot's (Pinocchio) on random states,
  for arm3.urdf (true model with mass scale and payload) and twolink.urdf;
* the compiled right-hand side equals ``ClosedLoop.rhs`` with the UrdfRobot (derivative and domain code), in
  and out of the domain, for arm3 in every uncertainty mode with and without friction and for the URDF two-link;
* a short arm3 run equals the reference engine's; the engines pick the compiled kernel for chains only.

The first use compiles the chain kernel (≈15–25 s on 2 loaded cores, mostly the integrator with the
right-hand side inlined, see benchmarks/README.md); numba caches it on disk afterwards.
"""

from __future__ import annotations

import os
import zlib

import numpy as np
import pytest
from helpers import ROOT

import blfrun
from blfrun.model.build import build
from blfrun.scenario.schema import scenario_from_dict
from blfrun.sim.compiled import chain_kernel as chain
from blfrun.sim.compiled import kernels as compiled
from blfrun.sim.engines import integrate_reference, integrate_setup

pin = pytest.importorskip("pinocchio")

from blfrun.plant import chain_dynamics  # noqa: E402
from blfrun.plant.urdf import UrdfRobot  # noqa: E402

SEED = int(os.environ.get("BLFRUN_TEST_SEED", "0"))
ROBOTS = ROOT / "scenarios" / "robots"
FRICTION = dict(friction_viscous=[0.3, 0.2, 0.1], friction_coulomb=[0.5, 0.4, 0.2])
ARM3_Q = np.array([0.0, 0.37357261, 1.83784812])


# --- robot functions ----------------------------------------------------------------------------------------------
def _evaluate(robot, c, q, dq, vr, ar, tau):
    n = robot.n
    out = dict(x=np.zeros(3), J=np.zeros((n, n)), Jd=np.zeros((n, n)), Ysl=np.zeros((n, 10 * n)),
               M=np.zeros((n, n)), bias=np.zeros(n), ddq=np.zeros(n))  # fmt: skip
    chain_dynamics.evaluate(q, dq, vr, ar, tau, c["placement_rotation"], c["placement_translation"], c["axis"],
                            c["frame_joint"], c["frame_translation"], c["task_axes"], -c["gravity"], c["body_true"],
                            *out.values())  # fmt: skip
    out["x"] = out["x"][c["task_axes"]]
    return out


ROBOT_CASES = {
    "arm3": (ROBOTS / "arm3.urdf", [0, 1, 2], dict(mass_scale=1.2, payload_mass=0.3, **FRICTION), ARM3_Q),
    "arm3-tilted-gravity": (ROBOTS / "arm3.urdf", [0, 1, 2], dict(gravity=[1.0, -2.0, -9.0]), ARM3_Q),
    "twolink": (ROBOTS / "twolink.urdf", [0, 1], dict(gravity=True), np.array([0.5, 2.0])),
}


@pytest.mark.parametrize("case", ROBOT_CASES)
def test_chain_functions_equal_pinocchio(case):
    path, axes, kw, q_c = ROBOT_CASES[case]
    r = UrdfRobot(path, "ee", axes, **kw)
    c = r.chain_arrays()
    assert c is not None
    n = r.n
    rng = np.random.default_rng(zlib.crc32(f"{case}/{SEED}".encode()))
    zero = np.zeros(n)
    for _ in range(30):
        q = q_c + rng.uniform(-1.0, 1.0, n)
        dq, vr, ar, tau = rng.uniform(-2.0, 2.0, (4, n))
        got = _evaluate(r, c, q, dq, vr, ar, tau)
        want = {
            "x": r.fk(q),
            "J": r.jacobian(q),
            "Jd": r.jacobian_dot(q, dq),
            "Ysl": r.full_regressor(q, dq, vr, ar),
            "M": r.mass_matrix(q),
            "bias": r.rnea(q, dq, zero),  # C q̇ + G of the true plant
            "ddq": r.forward_dynamics(q, dq, tau + r.friction(dq)),  # without friction, as chain_dynamics
        }
        for key, w in want.items():
            np.testing.assert_allclose(got[key], w, rtol=0, atol=1e-12 * max(1.0, np.abs(w).max()), err_msg=key)
        # Y(q, q̇, a) itself: Y_SL with v_r = q̇ is exactly Y(q, q̇, a_r) (Y(q, 2q̇, 0) = 4 × its velocity part)
        Y = _evaluate(r, c, q, dq, dq, ar, tau)["Ysl"]
        Yp = pin.computeJointTorqueRegressor(r.model, r.data, q, dq, ar)
        np.testing.assert_allclose(Y, Yp, rtol=0, atol=1e-12 * max(1.0, np.abs(Yp).max()), err_msg="Y")


def test_chain_arrays_only_for_serial_revolute_chains(tmp_path):
    arm3 = UrdfRobot(ROBOTS / "arm3.urdf", "ee", [0, 1, 2])
    c = arm3.chain_arrays()
    np.testing.assert_array_equal(c["axis"], [[0, 0, 1], [0, 1, 0], [0, 1, 0]])
    assert c["frame_joint"] == 2 and c["friction"] == "none" and c["Phi"].shape == (30, 3)
    np.testing.assert_allclose(c["frame_translation"], [0, 0, 0.3])
    # a prismatic joint: no chain export, so the reference engine runs it
    text = (ROBOTS / "arm3.urdf").read_text().replace('<joint name="elbow" type="revolute">',
                                                      '<joint name="elbow" type="prismatic">')  # fmt: skip
    (tmp_path / "p.urdf").write_text(text)
    r = UrdfRobot(tmp_path / "p.urdf", "ee", [0, 1, 2])
    assert r.chain_arrays() is None


# --- closed loop ----------------------------------------------------------------------------------------------------
def _arm3(robot=None, controller=None, reference=None, simulation=None):
    s = blfrun.load_scenario(ROOT / "scenarios" / "arm3.toml")
    d = s.model_dump(by_alias=True)
    d["robot"] = {**d["robot"], **(robot or {})}
    d["controller"] = {**d["controller"], **(controller or {})}
    d["reference"] = {**d["reference"], **(reference or {})}
    d["simulation"] = {**d["simulation"], **(simulation or {})}
    if robot and ("uncertain" in robot or "friction_viscous" in robot):
        d["controller"].pop("theta_hat_0")
    return build(scenario_from_dict(d, base_dir=s.base_dir, source=s.source))


def _compare(s, n_in=150, n_out=100, seed=0):
    """Assert kernel == ClosedLoop.rhs on random states; return (number in the domain, set of codes)."""
    f = compiled.rhs_function(s)
    n, N = s.robot.n, len(s.y0)
    p = N - 4 * n
    rng = np.random.default_rng(seed)
    scale = np.r_[[0.05] * n, [0.3] * n, [0.01] * n, [0.05] * n, [0.3] * p]
    a, b = np.zeros(N), np.zeros(N)
    inside, codes = 0, set()
    for k in range(n_in + n_out):
        t = rng.uniform(0, s.t_out[-1])
        y = s.y0 + rng.normal(size=N) * scale * (1.0 if k < n_in else 6.0)
        if k % 5 == 4:
            y[2 * n : 3 * n] = rng.uniform(-0.06, 0.06, n)  # ζ deep in the saturation band
        a[:] = 0.0
        b[:] = 0.0
        ca = f(t, y, None, a)
        cb = s.loop.rhs(t, y, None, b)
        assert ca == cb, f"domain code {ca} (kernel) != {cb} (reference) at t={t}, y={y.tolist()}"
        codes.add(cb)
        if cb == 0:
            inside += 1
            xi = np.max(np.abs(s.loop.evaluate(t, y)["xi"]))
            tol = 1e-11 / (1.0 - xi * xi)  # rounding amplified by the BLF's 1/(1 − ξ²)
            for lo, hi in ((0, n), (n, 2 * n), (2 * n, 3 * n), (3 * n, 4 * n), (4 * n, N)):
                scale_b = max(np.max(np.abs(b[lo:hi])), 1e-300)
                assert np.max(np.abs(a[lo:hi] - b[lo:hi])) <= tol * scale_b, (lo, t, y.tolist())
    return inside, codes


LOOP_CASES = {
    "masses": {},
    "masses-friction": dict(**FRICTION),
    "masses-payload-friction-known": dict(payload_mass=0.3, nominal_friction_known=True, **FRICTION),
    "payload": dict(uncertain="payload", mass_scale=1.0, payload_mass=0.4),
    "inertial-friction": dict(uncertain="inertial", payload_mass=0.3, **FRICTION),
}


@pytest.mark.slow
@pytest.mark.parametrize("case", LOOP_CASES)
def test_rhs_equals_reference_arm3(case):
    s = _arm3(LOOP_CASES[case], {"K_v": [[5.0, 0.5, 0.0], [0.5, 4.0, 0.2], [0.0, 0.2, 6.0]], "sigma": 0.05})
    assert chain.supports(s) is None
    inside, codes = _compare(s, seed=zlib.crc32(f"{case}/{SEED}".encode()))
    assert inside >= 50
    assert codes & {1, 2, 3} and codes & {200, 201, 202}, codes  # barrier and resolution codes exercised


@pytest.mark.parametrize(("barrier", "saturation", "lam"),
                         [("constant", "hard", "outside"), ("none", "none", "inside")])  # fmt: skip
def test_rhs_equals_reference_arm3_other_options(barrier, saturation, lam):
    controller = {"barrier": barrier, "lambda_placement": lam}
    if barrier == "constant":
        controller["k_barrier"] = 0.07
    s = _arm3(None, controller, {"saturation": saturation})
    inside, codes = _compare(s, seed=zlib.crc32(f"{barrier}/{SEED}".encode()))
    assert inside >= 50
    assert codes & ({100, 101, 102} if barrier == "none" else {1, 2, 3}), codes


def test_rhs_equals_reference_urdf_twolink():
    s = build(blfrun.load_scenario(ROOT / "scenarios" / "paper-urdf.toml"))
    assert chain.supports(s) is None
    inside, codes = _compare(s, seed=SEED)
    assert inside >= 50 and codes & {1, 2}, codes


def test_rhs_nonfinite_codes():
    s = _arm3()
    f = compiled.rhs_function(s)
    out = np.zeros(len(s.y0))
    for k in (0, 4, 12):  # q, q̇, θ̂
        y = s.y0.copy()
        y[k] = np.nan
        assert f(1.0, y, None, out) == s.loop.rhs(1.0, y, None, out) == 300


# Same algorithm, right-hand sides equal to ~1e-14: the step sequences coincide until a rounding-level difference
# flips an accept/reject decision; after that the runs differ by the integration error (measured: 4e-10 m in x,
# 6e-8 relative in q̇, whose fast closed-loop modes amplify it).
def test_short_arm3_run_equals_reference_engine():
    s = _arm3(simulation={"duration": 2.0, "rtol": 1e-10, "atol": 1e-12})
    ref = integrate_reference(s)
    out = compiled.integrate(s)
    y_out = out.y
    assert out.status == ref.status == 0 and len(out.t) == len(s.t_out) and out.t_last == s.t_out[-1]
    np.testing.assert_allclose(s.robot.fk(y_out[:, :3]), s.robot.fk(ref.y[:, :3]), rtol=0, atol=1e-8)
    np.testing.assert_allclose(y_out[:, :3], ref.y[:, :3], rtol=0, atol=1e-8)
    for lo, hi in ((3, 6), (6, 9), (9, 12), (12, 15)):
        np.testing.assert_allclose(y_out[:, lo:hi], ref.y[:, lo:hi], rtol=0, atol=1e-6 * np.abs(ref.y[:, lo:hi]).max())
    assert abs(out.stats.rhs_evaluations - ref.stats.rhs_evaluations) < 0.05 * out.stats.rhs_evaluations
    assert out.step_y.shape == (out.stats.steps_accepted, len(s.y0))


def test_engines_pick_the_chain_kernel():
    s = _arm3(simulation={"duration": 0.5})
    raw = integrate_setup(s, "compiled")
    assert raw.engine == "compiled" and raw.status == 0 and raw.stats.steps_accepted > 0
    assert integrate_setup(s, "reference").engine == "reference"
    paper = build(blfrun.load_scenario(ROOT / "scenarios" / "paper.toml"))
    # the builtin robot has its own kernel (the chain kernel runs it too, for what the closed form refuses)
    assert compiled.kernel_of(paper).__name__ == "blfrun.sim.compiled.twolink_kernel"
    assert chain.supports(paper) is None and compiled.kernel_of(s) is chain
    # integrate_many on threads gives, run by run, what integrate gives
    setups = [s, _arm3(simulation={"duration": 0.3})]
    for got, s_i in zip(compiled.integrate_many(setups, workers=2), setups, strict=True):
        one = compiled.integrate(s_i)
        assert np.array_equal(got.y, one.y) and got.stats == one.stats
