"""Checks before simulating, from the scenario and its :class:`~blfrun.analysis.theory.Theory` alone: Assumption 1 /
(14),
x(0) in the box (36), J non-singular over the box, the smallest barrier limit the reference reaches, Remark 1."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from blfrun.analysis.checks.base import Finding, RunView, register
from blfrun.analysis.checks.formatting import vec
from blfrun.core.modes import BarrierMode
from blfrun.core.statuses import CheckStage, CheckStatus

if TYPE_CHECKING:
    from blfrun.analysis.theory import Theory
    from blfrun.scenario.schema import ChecksConfig

PASSED, FAILED = CheckStatus.PASSED, CheckStatus.FAILED
PRE = CheckStage.PRE


@register("assumption-1", "Assumption 1 / (14): |x_d,i(t)| ≤ k_d,i < β·k_c,i (or k_c,i without saturation)", PRE)
def assumption_1(view: RunView, th: Theory, cfg: ChecksConfig) -> Finding:
    """Assumption 1 and condition (14): |x_d,i(t)| ≤ k_d,i < βk_c,i, with the margin."""
    a = th.assumption_1
    margin = np.asarray(a.margin, dtype=float)
    i = int(np.argmin(margin))
    over = np.asarray(a.sampled_max) - np.asarray(a.k_d)
    how = "; ".join(f"axis {j + 1}: {m}" for j, m in enumerate(a.method)) if a.method else "bound of |x_d|"
    c = th.box_centre
    about, band = "", ""
    if c is not None:  # an asymmetric box: the paper's sizes are about its centre, the positions in the task frame
        about = " − c"
        lim = np.asarray(a.limit, dtype=float)
        inside = " × ".join(f"({ci - li:.6g}, {ci + li:.6g})" for ci, li in zip(c, lim, strict=True))
        band = f"; c = {vec(c)} m is the box centre (task frame): x_d must stay in {inside} m"
        if a.x_d_min is not None and a.x_d_max is not None:
            spans = " × ".join(f"[{lo:.6g}, {hi:.6g}]" for lo, hi in zip(a.x_d_min, a.x_d_max, strict=True))
            band += f", it spans {spans} m"
    return Finding(
        PASSED if margin[i] > 0 and np.all(over <= 1e-12) else FAILED, float(margin[i]), 0.0, ">", "m",
        where=f"axis {i + 1}: |x_d| peaks at t = {a.t_max[i]:.6g} s", t=float(a.t_max[i]), axis=i + 1,
        detail=f"smallest margin {a.limit_name} − k_d over the axes; k_d = {vec(a.k_d)} m bounds |x_d{about}| over "
        f"the horizon ({how}), limit {vec(a.limit)} m{band}",
        data={"margin": a.margin, "k_d": a.k_d, "limit": a.limit},
        reason=th.hypotheses_violated.get("assumption-1"),
    )  # fmt: skip


@register("initial-in-box", "(36): x(0) inside the box, |x_i(0)| < k_c,i", PRE)
def initial_in_box(view: RunView, th: Theory, cfg: ChecksConfig) -> Finding:
    """(36): |x_i(0)| < k_c,i."""
    margin = np.asarray(th.initial.margin, dtype=float)
    i = int(np.argmin(margin))
    return Finding(
        PASSED if margin[i] > 0 else FAILED, float(margin[i]), 0.0, ">", "m",
        where=f"axis {i + 1}, x(0) = {vec(th.initial.x0)} m", t=0.0, axis=i + 1,
        detail="smallest k_c,i − |x_i(0)| over the axes" if th.box_centre is None else
        f"smallest distance of x(0) to the faces of the box {th.box_text()} m (task frame) over the axes",
        data=th.initial.to_dict(),
        reason=th.hypotheses_violated.get("initial-in-box"),
    )  # fmt: skip


@register("jacobian-nonsingular", "J non-singular over the box (smallest singular value)", PRE)
def jacobian(view: RunView, th: Theory, cfg: ChecksConfig) -> Finding:
    """J non-singular over the whole box: smallest singular value over the box survey."""
    b = th.box
    sv = float(b.sigma_min_J or 0.0)
    unreachable = int(b.unreachable or 0)
    reason = None
    if unreachable:
        reason = (
            f"{unreachable} of {b.points} grid points are out of reach (first {vec(b.first_unreachable)} m): "
            "the workspace boundary, where J is singular, lies inside the box"
        )
    cond = b.condition_max if b.condition_max is not None else math.nan
    return Finding(
        PASSED if sv >= cfg.jacobian_min_sv and unreachable == 0 else FAILED, sv, cfg.jacobian_min_sv, "≥",
        "m/rad", where=None if b.argmin_sigma_J_x is None else f"x = {vec(b.argmin_sigma_J_x)} m", reason=reason,
        detail=f"{b.method}; largest condition number {cond:.3g}",
        data={k: getattr(b, k) for k in ("sigma_min_J_grid", "sigma_max_J", "condition_max", "points",
                                         "unreachable")},
    )  # fmt: skip


def _blf(view: RunView) -> str | None:
    """Why the barrier's checks do not apply: a controller other than the BLF one has no barrier."""
    kind = view.scenario.controller.kind
    return None if kind == "blf" else f"the controller is '{kind}': the barrier is the BLF controller's"


def _time_varying(view: RunView, th: Theory) -> str | None:
    if _blf(view):
        return _blf(view)
    if view.scenario.environment:  # x_r through ζ of (12) depends on f_e(t, x, ẋ): no a-priori x_r of its own
        return "the force has [[environment]] elements: x_r depends on the closed loop through f_e(t, x, ẋ), so " \
               "the a-priori envelope (of the prescribed force alone) is not x_r's"
    barrier = th.k_limits.barrier
    if view.barrier.plugin:
        return f"the plugin barrier '{barrier}' defines its own limits: the a-priori envelope is of the box gaps " \
               "(the time-varying barrier's); its run still stops with precision-lost below k_resolution"
    if barrier != BarrierMode.TIME_VARYING:
        return f"the barrier is '{barrier}': its limits are constant, they do not follow x_r into the saturation band"
    return None


@register(
    "barrier-resolution", "Smallest barrier limit min(k_a, k_b) resolvable in double precision (a priori)", PRE,
    applies=_time_varying,
)  # fmt: skip
def barrier_resolution(view: RunView, th: Theory, cfg: ChecksConfig) -> Finding:
    """The smallest k_a, k_b the soft saturation reaches, a priori, against double-precision resolution."""
    kl = th.k_limits
    env = kl.scenario
    ka, kb = np.asarray(env.min_k_a), np.asarray(env.min_k_b)
    both = np.minimum(ka, kb)
    i = int(np.argmin(both))
    side = "k_b" if kb[i] <= ka[i] else "k_a"
    t_min = (env.t_min_k_b if side == "k_b" else env.t_min_k_a)[i]
    worst = np.asarray(kl.worst_case_F_e.min_k)
    peak = np.asarray(kl.worst_case_axis_peaks.min_k)
    res = th.k_resolution
    data: dict[str, Any] = {
        "a_priori_min_k_a": ka.tolist(),
        "a_priori_min_k_b": kb.tolist(),
        "worst_case_F_e": worst.tolist(),
        "worst_case_axis_peaks": peak.tolist(),
        "l1_gain": kl.l1_gain,
    }
    measured = None
    if view.series.n_samples:
        mk = np.minimum(view.signal("k_a"), view.signal("k_b"))
        if mk.size:
            measured = float(np.nanmin(mk))
            data["measured_min"] = measured
    meas_txt = "" if measured is None else f"; measured in the run: {measured:.4g} m"
    detail = (
        f"x_r does not depend on the closed loop, so ζ of (12) was computed on its own, in closed form, and "
        f"x̄_r = x_d + ζ bounded over the horizon by branch and bound ({env.samples} points, each interval by its "
        f"ends plus M·w²/8 with M ≥ |x̄_r''|); the smallest gaps follow from its extremes, s of (13) being "
        f"monotone{meas_txt}. "
        f"Worst case over every force with ‖f_e‖ ≤ F_e = {kl.worst_case_F_e.F_e:.4g} N (Assumption 2; "
        f"|ζ_i| ≤ F_e‖h_i‖₁, ‖h‖₁ = {vec(kl.l1_gain)} m/N): {vec(worst)} m"
        + (" — not resolvable" if worst.min() < res else " — resolvable")
        + f"; with |f_e,i| ≤ this profile's peaks {vec(kl.worst_case_axis_peaks.f_peak)} N: {vec(peak)} m"
        + (" — not resolvable" if peak.min() < res else " — resolvable")
        + f". Limit: simulation.k_resolution = {res:g} m"
    )
    return Finding(
        PASSED if both[i] >= res else FAILED, float(both[i]), res, "≥", "m",
        where=f"{side} on axis {i + 1} at t = {t_min:.9g} s", t=float(t_min), axis=i + 1, detail=detail, data=data,
    )  # fmt: skip


def _some_barrier(view: RunView, th: Theory) -> str | None:
    if _blf(view):
        return _blf(view)
    if not view.barrier.bounded:  # none, or a plugin barrier bounding nothing
        return "no barrier: every start is admitted, and nothing keeps the state in the box"
    return None


@register("remark-1", "Remark 1: feasible initial positions |ξ(0)| < 1, fraction of the box", PRE,
          applies=_some_barrier)  # fmt: skip
def remark_1(view: RunView, th: Theory, cfg: ChecksConfig) -> Finding:
    """Remark 1: the feasible initial positions (|ξ(0)| < 1) as a fraction of the box."""
    r = th.remark_1
    frac = float(r.fraction)
    return Finding(
        PASSED if frac >= 1.0 - 1e-12 else FAILED, frac, 1.0, "=", "",
        where=f"x_r(0) = {vec(r.x_r0)} m, k_a(0) = {vec(r.k_a0)} m, k_b(0) = {vec(r.k_b0)} m", t=0.0,
        detail=f"exact from −k_a,i(0) < x_i − x_r,i(0) < k_b,i(0) intersected with the box; on a grid of "
        f"{r.grid_per_axis} cell centres per axis: {r.fraction_grid:.6g}",
        data=r.to_dict(),
    )  # fmt: skip


__all__ = ["assumption_1", "initial_in_box", "jacobian", "barrier_resolution", "remark_1"]
