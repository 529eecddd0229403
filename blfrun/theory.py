"""Theorem 1's constants and the a-priori facts of a scenario, computed before (and independently of) the run.

Everything here follows DESIGN.md §3, with the paper's misprints corrected:

* μ of (35) = min{2κ_z,i, 2λ_min(K_v − ½I)/λ_max(M_x), σ/λ_max(Γ⁻¹)} with λ_max(M_x) the largest eigenvalue of
  the true task-space inertia M_x = J^{-T} M J^{-1} over the whole constrained box (surveyed on a grid through
  inverse kinematics, then refined by a bounded local search; both values are reported);
* c = (σ/2)‖θ‖² with the *true* θ (the paper prints θ̃, which is not a constant);
* V(0) = V_2(0) of (28) (the paper's "V_n(0)"), which needs θ̃(0) — known in simulation;
* the bound factor sqrt(1 − e^{−2(V_2(0) + c/μ)}) of (38)–(39): D̄_i = k_b,i·factor, D̲_i = k_a,i·factor;
* the comparison-lemma certificate V_2(t) ≤ (V_2(0) − c/μ)e^{−μt} + c/μ, sharper than V_2(0) + c/μ.

And the facts a scenario can be judged by before simulating: Assumption 1 / (14) with its margin, x(0) in the
box (36), the smallest singular value of J over the box, the smallest barrier limit the soft saturation reaches
(exactly for the scenario's own force, and in the worst case over every force allowed by Assumption 2), and
Remark 1's feasible fraction of initial positions.

The smallest barrier limit
--------------------------
x̄_r = x_d + ζ does not depend on the closed loop: ζ obeys the linear admittance (12) driven by the known f_e.
So k_a = k_c + x_r and k_b = k_c − x_r are known *a priori*; :func:`reference_envelope` integrates (12) to
1e-12 and takes the minimum. In the saturation band, k_b = γ exp(−(x̄_r − βk_c)/γ), γ = (1 − β)k_c (13).

For any force with |f_e,i(t)| ≤ F (Assumption 2 gives F = F_e for every axis, since |f_e,i| ≤ ‖f_e‖),
ζ_i = h_i * f_e,i with h_i the impulse response of 1/(k_m s² + k_v s + k_k), so |ζ_i(t)| ≤ F ‖h_i‖₁, and the
bound is attained (by the bang-bang force F·sign h_i(t* − t)). For an underdamped admittance,
‖h‖₁ = (1/k_k)(1 + r)/(1 − r) with r = exp(−πδ/sqrt(1 − δ²)), δ = k_v/(2 sqrt(k_m k_k)) (the half-period lobes of
h decay by r; the first one is the step-response peak (1 + r)/k_k); otherwise h ≥ 0 and ‖h‖₁ = 1/k_k. Hence
x̄_r,i ≤ k_d,i + F‖h_i‖₁ and, with soft saturation,

    k_b,i ≥ γ_i exp(−(k_d,i + F‖h_i‖₁ − βk_c,i)/γ_i)      (when k_d,i + F‖h_i‖₁ > βk_c,i),

the worst case of (19). Both values are compared with ``simulation.k_resolution``, the smallest limit double
precision resolves (z = x − x_r is a difference of two numbers ≈ k_c).
"""

from __future__ import annotations

import copy
import json
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields
from typing import TYPE_CHECKING, Any

import numpy as np

from blfrun.barriers import barrier_limits, barrier_terms
from blfrun.departures_report import theorem_rule
from blfrun.reference import shape_reference
from blfrun.signals import ScalarSignal
from blfrun.workspace import box_grid, default_grid

if TYPE_CHECKING:
    from blfrun.build import Setup
    from blfrun.robots.base import Robot
    from blfrun.scenario import Scenario

__all__ = [
    "Theory",
    "compute_theory",
    "theorem_hypotheses",
    "corollary_hypotheses",
    "HYPOTHESIS_RULES",
    "admittance_l1_gain",
    "worst_case_gap",
    "reference_envelope",
    "box_survey",
    "feasible_fraction",
    "certificate",
    "bound_factor",
    "default_grid",
]

# --- hypotheses ----------------------------------------------------------------------------------------

HypothesisRule = Callable[["Scenario", "Robot"], "str | None"]

HYPOTHESIS_RULES: list[HypothesisRule] = []
"""Extra hypotheses of Theorem 1 and Corollary 1, each ``rule(scenario, robot) -> reason or None``.

A module that adds a departure from the paper's setting (sampled control, sensor noise, torque limits …)
appends a rule here that returns why the departure voids the theorem (e.g. "control at 100 Hz with zero-order
hold: the theorem is for continuous-time control"), so the theorem checks become not-applicable with that reason.
"""


def _parametrisation_rule(s: Scenario, robot: Robot) -> str | None:
    if getattr(robot, "parametrisation_exact", True) is False:
        return (
            "the true plant is outside the span of the controller's regressor (unmodelled dynamics), "
            "so Property 3 (5) does not hold"
        )
    return None


HYPOTHESIS_RULES.append(_parametrisation_rule)


def _common_rules(s: Scenario, robot: Robot) -> list[str]:
    out = []
    for rule in (*HYPOTHESIS_RULES, theorem_rule):  # the departures' rule, asked for explicitly
        reason = rule(s, robot)
        if reason:
            out.append(reason)
    return out


def theorem_hypotheses(s: Scenario, robot: Robot, K_v: np.ndarray) -> list[str]:
    """The hypotheses of Theorem 1 that a scenario misses, each as a reason (empty: the theorem applies).

    Parameters
    ----------
    s : Scenario
    robot : Robot
    K_v : ndarray (n, n)
        The resolved K_v of (31).
    """
    out: list[str] = []
    c = s.controller
    if c.barrier != "time-varying":
        out.append(f"the barrier is '{c.barrier}': Theorem 1 is proved for the time-varying asymmetric BLF (16)–(17)")
    if s.reference.saturation == "hard":
        out.append(
            "hard saturation of the reference: x_r is not differentiable where x̄_r enters ±βk_c, which voids "
            "Property 4 (bounded ẋ_r, ẍ_r; α̇ needs ẍ_r)"
        )
    elif s.reference.saturation == "none":
        out.append("no saturation of the reference: x_r = x̄_r may leave the box, so (19) (k_a, k_b ≥ k̲ > 0) fails")
    if c.sigma <= 0:
        out.append("σ = 0: μ = 0 in (35) and (34) bounds nothing (Corollary 1 covers σ = 0 with f_e ≡ 0)")
    lam = float(np.linalg.eigvalsh(0.5 * (K_v + K_v.T)).min()) - 0.5
    if lam <= 0:
        out.append(f"K_v ≤ ½I: λ_min(K_v − ½I) = {lam:.3g} ≤ 0, so μ ≤ 0 in (35)")
    return out + _common_rules(s, robot)


def corollary_hypotheses(s: Scenario, robot: Robot, F_e: float) -> list[str]:
    """The hypotheses of Corollary 1 (σ = 0, f_e ≡ 0, the time-varying BLF) that a scenario misses."""
    out: list[str] = []
    if s.controller.sigma > 0:
        out.append(f"σ = {s.controller.sigma:g} > 0: Corollary 1 is for the adaptation law without leakage")
    if F_e > 0:
        out.append(f"f_e is not identically zero (F_e = {F_e:.4g} N): Corollary 1 needs f_e ≡ 0")
    if s.controller.barrier != "time-varying":
        out.append(f"the barrier is '{s.controller.barrier}', not the time-varying BLF (16)–(17)")
    return out + _common_rules(s, robot)


# --- the admittance's worst case ---------------------------------------------------------------------------


def admittance_l1_gain(k_m: np.ndarray, k_v: np.ndarray, k_k: np.ndarray) -> np.ndarray:
    """‖h‖₁ (m/N) of the impulse response of 1/(k_m s² + k_v s + k_k), per axis (see the module docstring)."""
    k_m, k_v, k_k = (np.asarray(a, dtype=float) for a in (k_m, k_v, k_k))
    delta = k_v / (2.0 * np.sqrt(k_m * k_k))
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.exp(-np.pi * delta / np.sqrt(np.maximum(1.0 - delta * delta, 1e-300)))
        under = (1.0 + r) / (1.0 - r) / k_k
    return np.where(delta < 1.0, under, 1.0 / k_k)


def worst_case_gap(x_bar_max: np.ndarray, k_c: np.ndarray, beta: float, saturation: str) -> np.ndarray:
    """Smallest distance of x_r to the box face when |x̄_r,i| can reach ``x_bar_max`` (per axis, m).

    Negative when the reference itself can leave the box (``saturation = "none"``).
    """
    x_bar_max, k_c = np.asarray(x_bar_max, dtype=float), np.asarray(k_c, dtype=float)
    if saturation == "none":
        return k_c - x_bar_max
    edge = beta * k_c
    gamma = (1.0 - beta) * k_c
    if saturation == "hard":
        return np.where(x_bar_max > edge, gamma, k_c - x_bar_max)
    over = np.maximum(x_bar_max - edge, 0.0)
    return np.where(over > 0, gamma * np.exp(-over / gamma), k_c - x_bar_max)


def reference_envelope(setup: Setup, dt: float = 1e-3) -> dict[str, Any]:
    """The reference x_r(t) of a scenario computed without the closed loop, and its smallest gaps to the box.

    ζ of (12) is integrated exactly enough (DOP853, rtol 1e-12) piece by piece between the force's breakpoints,
    sampled every ``dt`` and refined around the minimum by a bounded scalar search on the dense output.

    Returns
    -------
    dict
        ``min_k_a``, ``min_k_b`` (per axis, m), ``t_min_k_a``, ``t_min_k_b`` (s), ``zeta_max`` (per axis, m),
        ``x_bar_max`` (per axis, max |x̄_r|, m), ``f_peak`` (per axis, max |f_e,i|, N).
    """
    key = _envelope_key(setup, dt)
    if key not in _ENVELOPES:
        if len(_ENVELOPES) >= 64:
            _ENVELOPES.pop(next(iter(_ENVELOPES)))
        _ENVELOPES[key] = _reference_envelope(setup, dt)
    return copy.deepcopy(_ENVELOPES[key])


_ENVELOPES: dict[str, dict[str, Any]] = {}


def _envelope_key(setup: Setup, dt: float) -> str:
    """What x_r(t) depends on: the trajectory, force, admittance, shaping, box and horizon (not the loop)."""
    from blfrun.scenario import _file_digests

    d = setup.scenario.resolved_dict()
    parts = {k: d.get(k) for k in ("trajectory", "force", "admittance", "reference", "task", "departures")}
    parts.update(duration=setup.scenario.simulation.duration, dt=dt, files=_file_digests(setup.scenario))
    return json.dumps(parts, sort_keys=True, default=str)


def _reference_envelope(setup: Setup, dt: float) -> dict[str, Any]:
    from scipy.integrate import solve_ivp
    from scipy.optimize import minimize_scalar

    s, loop = setup.scenario, setup.loop
    P = loop.params
    n = loop.n
    T = float(s.simulation.duration)
    k_m, k_v, k_k = P.k_m, P.k_v, P.k_k

    force = ScalarSignal(loop.force)

    def rhs(t: float, y: np.ndarray) -> np.ndarray:
        f = force.evaluate(t)[0]
        return np.concatenate([y[n:], (f - k_v * y[n:] - k_k * y[:n]) / k_m])

    stops = np.unique(np.concatenate([[0.0], loop.t_stops[(loop.t_stops > 0) & (loop.t_stops < T)], [T]]))
    sols = []
    y = np.zeros(2 * n)
    for a, b in zip(stops[:-1], stops[1:], strict=True):
        sol = solve_ivp(rhs, (a, b), y, method="DOP853", rtol=1e-12, atol=1e-15, dense_output=True)
        sols.append((a, b, sol.sol))
        y = sol.y[:, -1]

    def zeta_at(t: np.ndarray) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        out = np.zeros((t.size, 2 * n))
        for a, b, f in sols:
            m = (t >= a) & (t <= b)
            if m.any():
                out[m] = f(t[m]).T
        return out

    def gaps(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        zz = zeta_at(t)
        xd, dxd, ddxd = loop.trajectory.evaluate(t)
        f = loop.force.value(t)
        ddz = (f - k_v * zz[:, n:] - k_k * zz[:, :n]) / k_m
        ref = shape_reference(xd + zz[:, :n], dxd + zz[:, n:], ddxd + ddz, P.k_c, P.beta, P.saturation)
        return ref.gap_lower, ref.gap_upper, xd + zz[:, :n]

    m = max(2, int(math.ceil(T / dt)) + 1)
    tt = np.unique(np.concatenate([np.linspace(0.0, T, m), stops]))
    ka, kb, xbar = gaps(tt)
    zeta = zeta_at(tt)[:, :n]
    out: dict[str, Any] = {
        "zeta_max": np.abs(zeta).max(axis=0).tolist(),
        "x_bar_max": np.abs(xbar).max(axis=0).tolist(),
        "f_peak": np.abs(loop.force.value(tt)).max(axis=0).tolist(),
        "samples": int(tt.size),
        "dt": float(dt),
    }
    for key, arr, col in (("k_a", ka, 0), ("k_b", kb, 1)):
        mins, tmins = [], []
        for i in range(n):
            j = int(np.argmin(arr[:, i]))
            lo, hi = tt[max(j - 1, 0)], tt[min(j + 1, tt.size - 1)]
            best_t, best = float(tt[j]), float(arr[j, i])
            if hi > lo:
                r = minimize_scalar(
                    lambda t, i=i, col=col: math.log(max(gaps(np.array([t]))[col][0, i], 1e-300)),
                    bounds=(lo, hi), method="bounded", options={"xatol": 1e-9},
                )  # fmt: skip
                val = float(gaps(np.array([r.x]))[col][0, i])
                if val < best:
                    best_t, best = float(r.x), val
            mins.append(best)
            tmins.append(best_t)
        out[f"min_{key}"] = mins
        out[f"t_min_{key}"] = tmins
    return out


# --- the box survey ------------------------------------------------------------------------------------------


def _ik_solver(setup: Setup) -> tuple[Callable[[np.ndarray, np.ndarray], np.ndarray], str]:
    """An IK function ``(x_task, q_neighbour) -> q`` on the branch of the initial configuration."""
    robot = setup.robot
    origin = setup.loop.params.origin
    q0 = setup.y0[: robot.n]
    if setup.scenario.robot.kind == "twolink":
        elbow = "negative" if q0[1] < 0 else "positive"

        def ik(x: np.ndarray, q_near: np.ndarray) -> np.ndarray:
            return robot.ik(origin + x, elbow=elbow)

        return ik, f"closed-form two-link IK, {elbow} elbow (the branch of q(0))"

    def ik_generic(x: np.ndarray, q_near: np.ndarray) -> np.ndarray:
        return robot.ik(origin + x, q_near)

    return ik_generic, "numerical IK continued from the neighbouring grid point (branch of q(0))"


def _task_inertia(robot: Robot, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """λ_max(M_x) and the singular values of J at joint configurations Q (N, n)."""
    J = robot.jacobian(Q)
    M = robot.mass_matrix(Q)
    with np.errstate(all="ignore"):
        Jinv = np.linalg.inv(J)
        Mx = np.swapaxes(Jinv, -1, -2) @ M @ Jinv
        lam = np.linalg.eigvalsh(0.5 * (Mx + np.swapaxes(Mx, -1, -2)))[..., -1]
    sv = np.linalg.svd(J, compute_uv=False)
    return lam, sv


def box_survey(setup: Setup, grid: int | None = None, refine: bool = True) -> dict[str, Any]:
    """λ_max(M_x) (true parameters) and the singular values of J over the closed constraint box.

    The box [−k_c, k_c]ⁿ (faces included: the supremum over the open box is the maximum over its closure) is
    sampled on ``grid`` points per axis visited in boustrophedon order, each point solved by inverse
    kinematics on the branch of q(0) (generic robots start Newton from the neighbouring point's solution; the
    first point is reached from x(0) by continuation). The extrema are then refined by a bounded local search
    (L-BFGS-B from the best grid point); the reported values are the extremes of both.
    """
    from scipy.optimize import minimize

    robot = setup.robot
    P = setup.loop.params
    n = robot.n
    k_c = P.k_c
    m = grid or default_grid(n)
    ik, _ = _ik_solver(setup)  # for the local refinement
    bg = box_grid(robot, setup.scenario.robot.kind, P.origin, k_c, setup.y0[:n], m)
    X, Q = bg.X, bg.Q
    failed = X[~bg.reachable].tolist()
    ok = ~np.isnan(Q[:, 0])
    out: dict[str, Any] = {
        "method": f"grid of {m} points per axis ({len(X)} points, box faces included), {bg.method}"
        + (", refined by L-BFGS-B" if refine else ""),
        "grid_per_axis": m,
        "points": int(len(X)),
        "unreachable": len(failed),
        "first_unreachable": failed[0] if failed else None,
    }
    if not ok.any():
        out.update(lambda_max_Mx=math.nan, sigma_min_J=0.0, lambda_max_Mx_grid=math.nan)
        return out
    lam, sv = _task_inertia(robot, Q[ok])
    Xok, Qok = X[ok], Q[ok]
    j_lam, j_sv = int(np.nanargmax(lam)), int(np.argmin(sv[:, -1]))
    best_lam, x_lam = float(lam[j_lam]), Xok[j_lam]
    best_sv, x_sv = float(sv[j_sv, -1]), Xok[j_sv]
    out.update(
        lambda_max_Mx_grid=best_lam,
        sigma_min_J_grid=best_sv,
        sigma_max_J=float(sv[:, 0].max()),
        condition_max=float(np.max(sv[:, 0] / sv[:, -1])),
    )
    if refine:
        bounds = [(-k, k) for k in k_c]

        def local(fun_sign: float, which: str, x_start: np.ndarray, q_start: np.ndarray) -> tuple[float, np.ndarray]:
            state = {"q": q_start.copy()}

            def obj(x: np.ndarray) -> float:
                try:
                    qq = ik(np.asarray(x), state["q"])
                except ValueError:
                    return math.inf
                state["q"] = qq
                lam_, sv_ = _task_inertia(robot, qq[None, :])
                v = float(lam_[0]) if which == "lam" else float(sv_[0, -1])
                return -fun_sign * v if np.isfinite(v) else math.inf

            try:
                r = minimize(obj, x_start, method="L-BFGS-B", bounds=bounds, options={"maxiter": 100})
            except (ValueError, FloatingPointError):
                return math.nan, x_start
            return -fun_sign * float(r.fun), np.asarray(r.x)

        v, xv = local(1.0, "lam", x_lam, Qok[j_lam])
        if np.isfinite(v) and v > best_lam:
            best_lam, x_lam = v, xv
        v, xv = local(-1.0, "sv", x_sv, Qok[j_sv])
        if np.isfinite(v) and v < best_sv:
            best_sv, x_sv = v, xv
    out.update(
        lambda_max_Mx=best_lam,
        argmax_Mx_x=np.asarray(x_lam).tolist(),
        sigma_min_J=best_sv if not failed else 0.0,
        sigma_min_J_reached=best_sv,
        argmin_sigma_J_x=np.asarray(x_sv).tolist(),
    )
    return out


# --- Remark 1 ----------------------------------------------------------------------------------------------


def feasible_fraction(setup: Setup, per_axis_points: int | None = None) -> dict[str, Any]:
    """Fraction of the box of initial positions x(0) with |ξ(0)| < 1 for the barrier in use (Remark 1).

    Evaluated with the run's own barrier functions on the cell centres of a grid (200 per axis in 2-D, 60 in
    3-D), at rest (the reference at t = 0 is x_r(0) = s(x_d(0)), ζ(0) = 0), and exactly from the intervals
    −k_a,i(0) < x_i − x_r,i(0) < k_b,i(0) intersected with the box.
    """
    P = setup.loop.params
    n = setup.loop.n
    m = per_axis_points or (200 if n <= 2 else 60)
    xd, dxd, ddxd = setup.loop.trajectory.evaluate(np.zeros(1))
    ref = shape_reference(xd, dxd, ddxd, P.k_c, P.beta, P.saturation)
    lim = barrier_limits(ref, P.barrier, P.k_const)
    centres = [(-k + (np.arange(m) + 0.5) * 2 * k / m) for k in P.k_c]
    X = np.stack(np.meshgrid(*centres, indexing="ij"), axis=-1).reshape(-1, n)
    z = X - ref.x_r
    limb = type(lim)(*(np.broadcast_to(a, X.shape) for a in lim))
    if P.barrier == "none":
        feas = np.ones(len(X), dtype=bool)
        exact = 1.0
    else:
        with np.errstate(all="ignore"):
            bt = barrier_terms(z, limb, P.barrier)
        feas = np.all((np.abs(bt.xi) < 1.0) & (limb.k_a > 0) & (limb.k_b > 0), axis=1)
        lo = np.maximum(ref.x_r[0] - lim.k_a[0], -P.k_c)
        hi = np.minimum(ref.x_r[0] + lim.k_b[0], P.k_c)
        exact = float(np.prod(np.clip(hi - lo, 0.0, None) / (2 * P.k_c)))
    return {
        "fraction": exact,
        "fraction_grid": float(feas.mean()),
        "grid_per_axis": m,
        "x_r0": ref.x_r[0].tolist(),
        "k_a0": lim.k_a[0].tolist(),
        "k_b0": lim.k_b[0].tolist(),
        "barrier": P.barrier,
    }


# --- Theorem 1 -----------------------------------------------------------------------------------------------


def certificate(t: np.ndarray, V2_0: float, mu: float, c: float) -> np.ndarray:
    """The comparison-lemma bound (V_2(0) − c/μ)e^{−μt} + c/μ of (34)."""
    t = np.asarray(t, dtype=float)
    return (V2_0 - c / mu) * np.exp(-mu * t) + c / mu


def bound_factor(V2_0: float, mu: float, c: float) -> float:
    """sqrt(1 − e^{−2(V_2(0) + c/μ)}) of (38)–(39)."""
    return math.sqrt(-math.expm1(-2.0 * (V2_0 + c / mu)))


@dataclass
class Theory:
    """Theorem 1's constants and the a-priori facts of one scenario (JSON-able: :meth:`to_dict`).

    ``mu``, ``c``, ``bound_factor`` and ``c_over_mu`` are NaN when the theorem does not apply (``missing``
    says why); ``lambda_max_Mx`` and the surveys are computed regardless.
    """

    n: int
    k_c: list[float]
    applicable: bool
    missing: list[str]
    mu: float
    mu_terms: dict[str, Any]
    c: float
    c_over_mu: float
    V2_0: float
    lambda_max_Mx: float
    bound_factor: float
    theta_true: list[float]
    param_names: list[str]
    sigma: float
    box: dict[str, Any]
    assumption_1: dict[str, Any]
    initial: dict[str, Any]
    k_limits: dict[str, Any]
    remark_1: dict[str, Any]
    corollary_1: dict[str, Any]
    k_resolution: float
    F_e: float
    notes: list[str] = field(default_factory=list)

    def certificate(self, t: np.ndarray) -> np.ndarray:
        """V_2's certificate at times ``t`` (NaN when the theorem does not apply)."""
        if not self.applicable:
            return np.full(np.shape(t), np.nan)
        return certificate(t, self.V2_0, self.mu, self.c)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able data (the ``theory`` section of summary.json)."""
        return _plain(asdict(self))

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Theory:
        """Inverse of :meth:`to_dict` (JSON null → NaN for the float fields)."""
        kw: dict[str, Any] = {}
        for f in fields(cls):
            v = d.get(f.name)
            if f.type in ("float", float):
                kw[f.name] = math.nan if v is None else float(v)
            elif v is None and f.name in ("missing", "theta_true", "param_names", "k_c", "notes"):
                kw[f.name] = []
            elif v is None and f.type.startswith("dict"):
                kw[f.name] = {}
            else:
                kw[f.name] = v
        return cls(**kw)


def _plain(obj: Any) -> Any:
    """Plain Python data (numpy scalars and arrays to floats and lists; NaN stays NaN)."""
    from blfrun.io import json_default

    return json.loads(json.dumps(obj, default=json_default))


def compute_theory(setup: Setup, grid: int | None = None) -> Theory:
    """Everything Theorem 1 and the pre-simulation checks need, for one built scenario.

    Parameters
    ----------
    setup : Setup
        From :func:`blfrun.build.build`.
    grid : int, optional
        Grid points per axis of the box survey (default :func:`default_grid`, or ``checks.box_grid``).
    """
    s, loop = setup.scenario, setup.loop
    P, robot = loop.params, loop.robot
    n = loop.n
    grid = grid or getattr(s.checks, "box_grid", None)
    missing = theorem_hypotheses(s, robot, P.K_v)
    box = box_survey(setup, grid)
    lam_Mx = float(box["lambda_max_Mx"])
    lam_K = float(np.linalg.eigvalsh(0.5 * (P.K_v + P.K_v.T)).min()) - 0.5
    lam_Gi = float(np.linalg.eigvalsh(0.5 * (loop.Gamma_inv + loop.Gamma_inv.T)).max())
    terms = {
        "2*kappa_z": (2.0 * P.kappa_z).tolist(),
        "2*lambda_min(K_v-I/2)/lambda_max(M_x)": 2.0 * lam_K / lam_Mx if lam_Mx > 0 else math.nan,
        "sigma/lambda_max(Gamma^-1)": P.sigma / lam_Gi,
    }
    flat = [*terms["2*kappa_z"], terms["2*lambda_min(K_v-I/2)/lambda_max(M_x)"], terms["sigma/lambda_max(Gamma^-1)"]]
    mu = float(np.min(flat))  # a NaN term (λ_max(M_x) undefined) makes μ NaN: the theorem is then not applicable
    names = [f"2κ_z,{i + 1}" for i in range(n)] + ["2λ_min(K_v − ½I)/λ_max(M_x)", "σ/λ_max(Γ⁻¹)"]
    terms["active"] = names[int(np.nanargmin(flat))] if np.isfinite(flat).any() else "undefined"
    theta = np.asarray(robot.theta_true, dtype=float)
    c = 0.5 * P.sigma * float(theta @ theta)  # (35) with the true θ
    with np.errstate(all="ignore"):
        sig0 = loop.evaluate(0.0, setup.y0)
    V2_0 = float(sig0["V_2"])
    if not np.isfinite(mu) and not missing:
        missing = [*missing, "μ of (35) is undefined (λ_max(M_x) over the box could not be computed)"]
    applicable = not missing and mu > 0 and np.isfinite(V2_0)
    if applicable:
        c_over_mu, bf = c / mu, bound_factor(V2_0, mu, c)
    else:
        c_over_mu, bf = math.nan, math.nan
    # Assumption 1 / (14) on the trajectory
    T = float(s.simulation.duration)
    tt = np.linspace(0.0, T, 20001)
    xd = loop.trajectory.value(tt)
    limit = P.k_c if P.saturation == "none" else P.beta * P.k_c
    jmax = np.argmax(np.abs(xd), axis=0)
    a1 = {
        "k_d": np.asarray(setup.k_d).tolist(),
        "limit": limit.tolist(),
        "limit_name": "k_c (Assumption 1)" if P.saturation == "none" else "β·k_c (condition (14))",
        "margin": (limit - setup.k_d).tolist(),
        "t_max": [float(tt[j]) for j in jmax],
        "sampled_max": np.abs(xd).max(axis=0).tolist(),
    }
    x0 = robot.fk(setup.y0[:n]) - P.origin
    initial = {"x0": x0.tolist(), "margin": (P.k_c - np.abs(x0)).tolist()}
    # smallest barrier limits: exact for this force, and Assumption 2's worst case
    env = reference_envelope(setup)
    l1 = admittance_l1_gain(P.k_m, P.k_v, P.k_k)
    k_d = np.asarray(setup.k_d, dtype=float)
    worst_Fe = worst_case_gap(k_d + setup.F_e * l1, P.k_c, P.beta, P.saturation)
    worst_peak = worst_case_gap(k_d + np.asarray(env["f_peak"]) * l1, P.k_c, P.beta, P.saturation)
    k_limits = {
        "barrier": P.barrier,
        "saturation": P.saturation,
        "l1_gain": l1.tolist(),
        "gamma": ((1.0 - P.beta) * P.k_c).tolist(),
        "scenario": env,
        "worst_case_F_e": {
            "F_e": setup.F_e,
            "zeta_max": (setup.F_e * l1).tolist(),
            "min_k": worst_Fe.tolist(),
        },
        "worst_case_axis_peaks": {
            "f_peak": env["f_peak"],
            "zeta_max": (np.asarray(env["f_peak"]) * l1).tolist(),
            "min_k": worst_peak.tolist(),
        },
    }
    cor = corollary_hypotheses(s, robot, setup.F_e)
    return Theory(
        n=n,
        k_c=P.k_c.tolist(),
        applicable=bool(applicable),
        missing=missing,
        mu=mu,
        mu_terms=terms,
        c=c,
        c_over_mu=c_over_mu,
        V2_0=V2_0,
        lambda_max_Mx=lam_Mx,
        bound_factor=bf,
        theta_true=theta.tolist(),
        param_names=list(robot.param_names),
        sigma=float(P.sigma),
        box=box,
        assumption_1=a1,
        initial=initial,
        k_limits=k_limits,
        remark_1=feasible_fraction(setup),
        corollary_1={"applicable": not cor, "missing": cor},
        k_resolution=float(P.k_resolution),
        F_e=float(setup.F_e),
    )
