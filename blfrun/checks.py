"""Checks: does a run (and its scenario) satisfy the hypotheses and the guarantees of Theorem 1?

Each check is a function ``check(view, theory, config) -> Check`` of the run (:class:`RunView`: the time series at
the output samples *and* at every accepted integration step, so that barrier approaches lasting microseconds
between samples are seen), the scenario's :class:`~blfrun.theory.Theory` and the scenario's ``[checks]`` section.
A check is ``passed``, ``failed`` or ``not-applicable`` (with the missing hypothesis as the reason); it gives the
measured value, the limit, and where and when the worst case occurred.

The verdict (:func:`apply_expectations`) compares every status with the scenario's expectation (``[checks]
expect``; by default ``passed``, or ``not-applicable`` where a hypothesis is missing) and the run status with
``expect_status``: a run is *as expected* when every required check is.

Checks before simulating (from the scenario alone): ``assumption-1``, ``initial-in-box``,
``jacobian-nonsingular``, ``barrier-resolution``, ``remark-1``. Checks of the run: ``run-status``,
``theorem-1-i``, ``theorem-1-ii``, ``theorem-1-iii``, ``lyapunov-34``, ``lyapunov-certificate``, ``corollary-1``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    import pandas as pd

    from blfrun.run import Run
    from blfrun.scenario import ChecksConfig, Scenario
    from blfrun.theory import Theory

__all__ = [
    "Check",
    "RunView",
    "CHECK_NAMES",
    "CHECKS",
    "evaluate_checks",
    "apply_expectations",
    "check_run",
    "check_folder",
    "format_value",
    "format_limit",
    "Target",
    "load_target",
    "run_target",
    "scenario_of_summary",
]

PASSED, FAILED, NA = "passed", "failed", "not-applicable"

CHECK_NAMES: tuple[str, ...] = (
    "assumption-1",
    "initial-in-box",
    "jacobian-nonsingular",
    "barrier-resolution",
    "remark-1",
    "run-status",
    "theorem-1-i",
    "theorem-1-ii",
    "theorem-1-iii",
    "lyapunov-34",
    "lyapunov-certificate",
    "corollary-1",
)


@dataclass
class Check:
    """The outcome of one check.

    Attributes
    ----------
    name : str
        Identifier (one of :data:`CHECK_NAMES`).
    title : str
        What is checked, with the paper's equation numbers.
    stage : {"pre", "run"}
        Decided from the scenario before simulating, or from the run.
    status : {"passed", "failed", "not-applicable"}
    value, limit : float or str or None
        The measured worst case and the limit it is compared with (``relation`` says how it must compare).
    relation : str
        "<", "≤", ">", "≥" or "=": passing means ``value relation limit``.
    unit : str
    where : str or None
        Where and when the worst case occurred (axis, time, sample or integration step).
    t, axis : float or int or None
        The same as numbers (axis 1-based).
    reason : str or None
        Why the check is not applicable (the missing hypothesis), or why it failed beyond the value.
    detail : str
        How the value was computed, tolerances.
    data : dict
        Further numbers (per-axis values …).
    expected, required, as_expected
        Filled in by :func:`apply_expectations`.
    """

    name: str
    title: str
    stage: str
    status: str
    value: float | str | None = None
    limit: float | str | None = None
    relation: str = "≤"
    unit: str = ""
    where: str | None = None
    t: float | None = None
    axis: int | None = None
    reason: str | None = None
    detail: str = ""
    data: dict[str, Any] = field(default_factory=dict)
    expected: str | None = None
    required: bool = True
    as_expected: bool | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form (an entry of summary.json's ``checks``)."""
        from blfrun.theory import _plain

        return _plain(asdict(self))

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Check:
        """Inverse of :meth:`to_dict`."""
        names = set(cls.__dataclass_fields__)
        return cls(**{k: v for k, v in d.items() if k in names})


# --- the run as the checks see it -------------------------------------------------------------------------


@dataclass
class RunView:
    """What the checks read from a run: its scenario, how it ended, and its time series.

    ``merged`` is the output samples and the accepted integration steps together, in time order, with a column
    ``_src`` ("sample" or "step").
    """

    scenario: Scenario
    status: str
    message: str
    event: dict | None
    data: pd.DataFrame
    steps: pd.DataFrame
    _merged: pd.DataFrame | None = field(default=None, repr=False)

    @classmethod
    def from_run(cls, run: Run) -> RunView:
        """The view of a finished :class:`~blfrun.run.Run`."""
        return cls(run.scenario, run.status, run.message, run.event, run.data, run.steps)

    @property
    def merged(self) -> pd.DataFrame:
        """Samples and steps in time order."""
        if self._merged is None:
            import pandas as pd

            a = self.data.assign(_src="sample")
            b = self.steps.assign(_src="step") if len(self.steps) else self.steps.assign(_src=[])
            m = pd.concat([a, b], ignore_index=True) if len(b) else a
            self._merged = m.sort_values("t", kind="stable").reset_index(drop=True)
        return self._merged

    @property
    def n(self) -> int:
        """Task dimension."""
        return self.scenario.n

    @property
    def t_end(self) -> float:
        """Last simulated time."""
        return float(self.data["t"].iloc[-1]) if len(self.data) else 0.0

    def axes(self, stem: str, frame: pd.DataFrame | None = None) -> np.ndarray:
        """The per-axis columns ``stem_1 … stem_n`` as an (N, n) array."""
        df = self.merged if frame is None else frame
        cols = [c for c in df.columns if c.startswith(stem + "_") and c[len(stem) + 1 :].isdigit()]
        cols.sort(key=lambda c: int(c[len(stem) + 1 :]))
        return df[cols].to_numpy(dtype=float)

    def col(self, name: str) -> np.ndarray:
        """One column of :attr:`merged`."""
        return self.merged[name].to_numpy(dtype=float)


def _where(view: RunView, row: int, axis: int | None = None, frame: pd.DataFrame | None = None) -> tuple[str, float]:
    """A 'axis i at t = … s (integration step)' description of a row of ``merged``."""
    df = view.merged if frame is None else frame
    t = float(df["t"].iloc[row])
    src = df["_src"].iloc[row] if "_src" in df.columns else "sample"
    what = "integration step" if src == "step" else "output sample"
    ax = f"axis {axis + 1} " if axis is not None else ""
    return f"{ax}at t = {t:.9g} s ({what})", t


def _argworst(a: np.ndarray, largest: bool = True) -> tuple[int, int | None]:
    """(row, column) of the largest (or smallest) entry of a 1-D or 2-D array, NaN-safe."""
    a = np.asarray(a, dtype=float)
    if a.ndim == 1:
        a = a[:, None]
        flat = np.nanargmax(a) if largest else np.nanargmin(a)
        return int(flat), None
    flat = np.nanargmax(a) if largest else np.nanargmin(a)
    r, c = np.unravel_index(int(flat), a.shape)
    return int(r), int(c)


def _crossing(view: RunView) -> tuple[bool, str | None, float | None, int | None]:
    """Whether the run stopped because the state reached the box face or the barrier (kind, time, axis)."""
    ev = view.event or {}
    kind = ev.get("kind")
    if view.status in ("barrier-crossed", "infeasible-start") and kind in ("box", "barrier", "barrier-collapse"):
        axis = ev.get("coordinate")
        return True, kind, ev.get("time"), None if axis is None else int(axis) - 1
    return False, None, None, None


# --- checks before simulating ------------------------------------------------------------------------------


def check_assumption_1(view: RunView, th: Theory, cfg: ChecksConfig) -> Check:
    """Assumption 1 and condition (14): |x_d,i(t)| ≤ k_d,i < βk_c,i, with the margin."""
    a = th.assumption_1
    margin = np.asarray(a["margin"], dtype=float)
    i = int(np.argmin(margin))
    over = np.asarray(a["sampled_max"]) - np.asarray(a["k_d"])
    status = PASSED if margin[i] > 0 and np.all(over <= 1e-12) else FAILED
    return Check(
        "assumption-1",
        "Assumption 1 / (14): |x_d,i(t)| ≤ k_d,i < " + ("β·k_c,i" if a["limit_name"].startswith("β") else "k_c,i"),
        "pre",
        status,
        float(margin[i]),
        0.0,
        ">",
        "m",
        where=f"axis {i + 1}: |x_d| peaks at t = {a['t_max'][i]:.6g} s",
        t=float(a["t_max"][i]),
        axis=i + 1,
        detail=f"smallest margin {a['limit_name']} − k_d over the axes; k_d = {_vec(a['k_d'])} m is the exact bound "
        f"of |x_d| over the horizon, limit {_vec(a['limit'])} m",
        data={"margin": a["margin"], "k_d": a["k_d"], "limit": a["limit"]},
    )


def check_initial_in_box(view: RunView, th: Theory, cfg: ChecksConfig) -> Check:
    """(36): |x_i(0)| < k_c,i."""
    margin = np.asarray(th.initial["margin"], dtype=float)
    i = int(np.argmin(margin))
    return Check(
        "initial-in-box",
        "(36): x(0) inside the box, |x_i(0)| < k_c,i",
        "pre",
        PASSED if margin[i] > 0 else FAILED,
        float(margin[i]),
        0.0,
        ">",
        "m",
        where=f"axis {i + 1}, x(0) = {_vec(th.initial['x0'])} m",
        t=0.0,
        axis=i + 1,
        detail="smallest k_c,i − |x_i(0)| over the axes",
        data=dict(th.initial),
    )


def check_jacobian(view: RunView, th: Theory, cfg: ChecksConfig) -> Check:
    """J non-singular over the whole box: smallest singular value over the box survey."""
    b = th.box
    sv = float(b.get("sigma_min_J") or 0.0)
    unreachable = int(b.get("unreachable") or 0)
    status = PASSED if sv >= cfg.jacobian_min_sv and unreachable == 0 else FAILED
    reason = None
    if unreachable:
        reason = (
            f"{unreachable} of {b['points']} grid points are out of reach (first {_vec(b['first_unreachable'])} m): "
            "the workspace boundary, where J is singular, lies inside the box"
        )
    where = None if b.get("argmin_sigma_J_x") is None else f"x = {_vec(b['argmin_sigma_J_x'])} m"
    return Check(
        "jacobian-nonsingular",
        "J non-singular over the box (smallest singular value)",
        "pre",
        status,
        sv,
        cfg.jacobian_min_sv,
        "≥",
        "m/rad",
        where=where,
        reason=reason,
        detail=f"{b['method']}; largest condition number {b.get('condition_max', math.nan):.3g}",
        data={k: b.get(k) for k in ("sigma_min_J_grid", "sigma_max_J", "condition_max", "points", "unreachable")},
    )


def check_barrier_resolution(view: RunView, th: Theory, cfg: ChecksConfig) -> Check:
    """The smallest k_a, k_b the soft saturation reaches, a priori, against double-precision resolution."""
    kl = th.k_limits
    title = "Smallest barrier limit min(k_a, k_b) resolvable in double precision (a priori)"
    if kl["barrier"] != "time-varying":
        return Check(
            "barrier-resolution", title, "pre", NA,
            reason=f"the barrier is '{kl['barrier']}': its limits are constant, they do not follow x_r into the "
            "saturation band",
        )  # fmt: skip
    env = kl["scenario"]
    ka, kb = np.asarray(env["min_k_a"]), np.asarray(env["min_k_b"])
    both = np.minimum(ka, kb)
    i = int(np.argmin(both))
    side = "k_b" if kb[i] <= ka[i] else "k_a"
    t_min = env[f"t_min_{side}"][i]
    worst = np.asarray(kl["worst_case_F_e"]["min_k"])
    peak = np.asarray(kl["worst_case_axis_peaks"]["min_k"])
    res = th.k_resolution
    data: dict[str, Any] = {
        "a_priori_min_k_a": ka.tolist(),
        "a_priori_min_k_b": kb.tolist(),
        "worst_case_F_e": worst.tolist(),
        "worst_case_axis_peaks": peak.tolist(),
        "l1_gain": kl["l1_gain"],
    }
    measured = None
    if len(view.merged):
        mk = np.minimum(view.axes("k_a"), view.axes("k_b"))
        if mk.size:
            measured = float(np.nanmin(mk))
            data["measured_min"] = measured
    meas_txt = "" if measured is None else f"; measured in the run: {measured:.4g} m"
    detail = (
        f"x_r does not depend on the closed loop, so (12) was integrated on its own (rtol 1e-12){meas_txt}. "
        f"Worst case over every force with ‖f_e‖ ≤ F_e = {kl['worst_case_F_e']['F_e']:.4g} N (Assumption 2; "
        f"|ζ_i| ≤ F_e‖h_i‖₁, ‖h‖₁ = {_vec(kl['l1_gain'])} m/N): {_vec(worst)} m"
        + (" — not resolvable" if worst.min() < res else " — resolvable")
        + f"; with |f_e,i| ≤ this profile's peaks {_vec(kl['worst_case_axis_peaks']['f_peak'])} N: {_vec(peak)} m"
        + (" — not resolvable" if peak.min() < res else " — resolvable")
        + f". Limit: simulation.k_resolution = {res:g} m"
    )
    return Check(
        "barrier-resolution", title, "pre", PASSED if both[i] >= res else FAILED, float(both[i]), res, "≥", "m",
        where=f"{side} on axis {i + 1} at t = {t_min:.9g} s", t=float(t_min), axis=i + 1, detail=detail, data=data,
    )  # fmt: skip


def check_remark_1(view: RunView, th: Theory, cfg: ChecksConfig) -> Check:
    """Remark 1: the feasible initial positions (|ξ(0)| < 1) as a fraction of the box."""
    r = th.remark_1
    title = "Remark 1: feasible initial positions |ξ(0)| < 1, fraction of the box"
    if r["barrier"] == "none":
        return Check("remark-1", title, "pre", NA,
                     reason="no barrier: every start is admitted, and nothing keeps the state in the box")  # fmt: skip
    frac = float(r["fraction"])
    return Check(
        "remark-1", title, "pre", PASSED if frac >= 1.0 - 1e-12 else FAILED, frac, 1.0, "=", "",
        where=f"x_r(0) = {_vec(r['x_r0'])} m, k_a(0) = {_vec(r['k_a0'])} m, k_b(0) = {_vec(r['k_b0'])} m",
        t=0.0,
        detail=f"exact from −k_a,i(0) < x_i − x_r,i(0) < k_b,i(0) intersected with the box; on a grid of "
        f"{r['grid_per_axis']} cell centres per axis: {r['fraction_grid']:.6g}",
        data=dict(r),
    )  # fmt: skip


# --- checks of the run ----------------------------------------------------------------------------------


def check_run_status(view: RunView, th: Theory, cfg: ChecksConfig) -> Check:
    """The run reached the end of its horizon."""
    return Check(
        "run-status", "The run reached the end of its horizon", "run", PASSED if view.status == "ok" else FAILED,
        view.status, "ok", "=", "",
        where=None if not view.event else _event_where(view.event), t=(view.event or {}).get("time"),
        detail=view.message,
    )  # fmt: skip


def _event_where(ev: dict) -> str:
    ax = ev.get("coordinate")
    return f"{ev.get('kind')}" + (f" on axis {ax}" if ax else "") + f" at t = {ev.get('time', math.nan):.9g} s"


def _na_theorem(name: str, title: str, th: Theory) -> Check:
    return Check(name, title, "run", NA, reason="; ".join(th.missing) or "μ ≤ 0 or V_2(0) undefined")


def check_theorem_i(view: RunView, th: Theory, cfg: ChecksConfig) -> Check:
    """Theorem 1 (i): −D̲_i(t) ≤ z_i(t) ≤ D̄_i(t), (37)–(39)."""
    title = "Theorem 1 (i): −D̲_i(t) ≤ z_i(t) ≤ D̄_i(t), (37)–(39)"
    if not th.applicable:
        return _na_theorem("theorem-1-i", title, th)
    z, ka, kb = view.axes("z"), view.axes("k_a"), view.axes("k_b")
    bf = th.bound_factor
    with np.errstate(all="ignore"):
        ratio = np.where(z > 0, z / (bf * kb), -z / (bf * ka))
        B = th.certificate(view.col("t"))[:, None]
        sharp = np.abs(view.axes("xi")) / np.sqrt(-np.expm1(-2.0 * B))
    r, c = _argworst(ratio)
    value = float(ratio[r, c])
    where, t = _where(view, r, c)
    crossed, kind, t_ev, ax_ev = _crossing(view)
    status = PASSED if value <= 1.0 and not crossed else FAILED
    reason = None
    if crossed:
        reason = f"the run stopped at the {kind} on axis {(ax_ev or 0) + 1} at t = {t_ev:.9g} s"
        where, t = f"axis {(ax_ev or 0) + 1} at t = {t_ev:.9g} s ({kind})", t_ev
        value = max(value, 1.0 / bf)
    rs, cs = _argworst(sharp)
    return Check(
        "theorem-1-i", title, "run", status, value, 1.0, "≤", "",
        where=where, t=t, axis=(c if not crossed else ax_ev or 0) + 1, reason=reason,
        detail=f"largest z_i/D̄_i (z > 0) or |z_i|/D̲_i (z ≤ 0) over samples and steps, with D̄ = {bf:.6g}·k_b, "
        f"D̲ = {bf:.6g}·k_a (V_2(0) + c/μ = {th.V2_0 + th.c_over_mu:.6g}); with the certificate B(t) in place of "
        f"V_2(0) + c/μ the largest |ξ_i|/sqrt(1 − e^{{−2B(t)}}) is {float(sharp[rs, cs]):.6g}",
        data={"max_ratio_per_axis": np.nanmax(ratio, axis=0).tolist(), "sharp_ratio": float(sharp[rs, cs]),
              "max_abs_xi": np.nanmax(np.abs(view.axes("xi")), axis=0).tolist()},
    )  # fmt: skip


def check_theorem_ii(view: RunView, th: Theory, cfg: ChecksConfig) -> Check:
    """Theorem 1 (ii): the constraint |x_i(t)| < k_c,i, with the smallest margin per axis."""
    title = "Theorem 1 (ii): the constraint |x_i(t)| < k_c,i"
    k_c = np.asarray(th.k_c)
    x = view.axes("x")
    margin = k_c - np.abs(x)
    r, c = _argworst(margin, largest=False)
    value = float(margin[r, c])
    where, t = _where(view, r, c)
    crossed, kind, t_ev, ax_ev = _crossing(view)
    face = crossed and (kind == "box" or view.scenario.controller.barrier == "time-varying")
    reason = None
    if face:
        # the integrator stops at the last state inside the domain; the state reached the face there
        reason = f"the end-effector reached the box face on axis {(ax_ev or 0) + 1} at t = {t_ev:.9g} s"
        value, where, t, c = 0.0, f"axis {(ax_ev or 0) + 1} at t = {t_ev:.9g} s ({kind})", t_ev, ax_ev or 0
    status = PASSED if value > 0 else FAILED
    guaranteed = "guaranteed by Theorem 1" if th.applicable else "not guaranteed: " + "; ".join(th.missing)
    horizon = "" if view.status == "ok" else f" (the run ended at t = {view.t_end:.9g} s: {view.status})"
    return Check(
        "theorem-1-ii", title, "run", status, value, 0.0, ">", "m", where=where, t=t, axis=c + 1, reason=reason,
        detail=f"smallest k_c,i − |x_i| over samples and integration steps{horizon}; per axis "
        f"{_vec(np.nanmin(margin, axis=0))} m; {guaranteed}",
        data={"min_margin_per_axis": np.nanmin(margin, axis=0).tolist()},
    )  # fmt: skip


_LIMIT_UNITS = {"dq": "rad/s", "dx": "m/s", "v": "m/s", "alpha": "m/s", "f": "N", "tau": "N·m", "theta_hat": "",
                "V_2": ""}  # fmt: skip


def check_theorem_iii(view: RunView, th: Theory, cfg: ChecksConfig) -> Check:
    """Theorem 1 (iii): every closed-loop signal finite and below the sanity limits."""
    title = "Theorem 1 (iii): all closed-loop signals bounded (finite, below the sanity limits)"
    df = view.merged.drop(columns=["_src"])
    undefined = [c for c in df.columns if c.startswith("dV_2") and df[c].isna().all()]  # e.g. sampled control
    df = df.drop(columns=undefined)
    num = df.to_numpy(dtype=float)
    bad = ~np.isfinite(num)
    guaranteed = "guaranteed by Theorem 1" if th.applicable else "not guaranteed: " + "; ".join(th.missing)
    if bad.any() or view.status == "non-finite":
        if bad.any():
            r, c = np.argwhere(bad)[0]
            col = df.columns[c]
            where, t = _where(view, int(r))
            where = f"{col} {where}"
        else:
            where, t = _event_where(view.event or {}), (view.event or {}).get("time")
        return Check("theorem-1-iii", title, "run", FAILED, "non-finite", "finite", "=", "", where=where, t=t,
                     reason="a signal is NaN or infinite", detail=guaranteed)  # fmt: skip
    worst = (-math.inf, "", 0, None)
    per: dict[str, float] = {}
    for stem, lim in cfg.limits.model_dump().items():
        a = np.abs(view.axes(stem)) if stem != "V_2" else np.abs(view.col("V_2"))[:, None]
        if a.size == 0:
            continue
        r, c = _argworst(a)
        per[stem] = float(a[r, c])
        if a[r, c] / lim > worst[0]:
            worst = (float(a[r, c] / lim), stem, r, c)
    ratio, stem, r, c = worst
    lim = getattr(cfg.limits, stem)
    where, t = _where(view, r)
    sym = f"{stem}_{c + 1}" if stem != "V_2" else "V_2"
    unit = _LIMIT_UNITS.get(stem, "")
    return Check(
        "theorem-1-iii", title, "run", PASSED if ratio <= 1.0 else FAILED, ratio, 1.0, "≤", "",
        where=f"{sym} = {per[stem]:.4g}{' ' + unit if unit else ''} (limit {lim:g}) {where}",
        t=t, axis=None if stem == "V_2" else c + 1,
        detail="every column finite over samples and steps"
        + (f" ({', '.join(undefined)} undefined in this run: not checked)" if undefined else "")
        + f"; largest |signal|/limit over {', '.join(per)} (checks.limits); {guaranteed}",
        data={"max_abs": per, "limits": cfg.limits.model_dump()},
    )  # fmt: skip


def check_lyapunov_34(view: RunView, th: Theory, cfg: ChecksConfig) -> Check:
    """(34): dV_2/dt ≤ −μV_2 + c along the run, judged on the increments of the simulated V_2."""
    title = "(34): dV_2/dt ≤ −μ V_2 + c along the simulated run"
    if not th.applicable:
        return _na_theorem("lyapunov-34", title, th)
    # Judged on the simulated V_2, not on the closed form of (29): over every interval between consecutive
    # samples/steps, V_2(t_k+1) − V_2(t_k) ≤ ∫ (c − μV_2) dt (trapezoid). The closed form satisfies (34) by
    # algebra alone, so it can only tell whether the constants are right; the increments tell whether the
    # dynamics do what (29) claims.
    t_all, V = view.col("t"), view.col("V_2")
    keep = np.concatenate([[True], np.diff(t_all) > 0]) if len(t_all) else np.zeros(0, bool)
    t_all, V = t_all[keep], V[keep]
    if len(V) < 2:
        return Check("lyapunov-34", title, "run", NA, reason="fewer than two points along the run")
    dt = np.diff(t_all)
    allowed = dt * (th.c - th.mu * 0.5 * (V[1:] + V[:-1]))
    tol = cfg.certificate_rtol * np.maximum(1.0, np.abs(V[1:]))
    excess = (np.diff(V) - allowed) / np.maximum(1.0, np.abs(V[1:]))
    j = int(np.nanargmax(excess))
    where, t = _where(view, int(np.flatnonzero(keep)[j + 1]))
    dV = view.col("dV_2")
    closed = float(np.nanmax(dV + th.mu * view.col("V_2") - th.c))
    ok = bool(np.all(excess <= cfg.certificate_rtol))
    return Check(
        "lyapunov-34", title, "run", PASSED if ok else FAILED, float(excess[j]), cfg.certificate_rtol, "≤", "",
        where=where, t=t,
        detail=f"largest [ΔV_2 − ∫(c − μV_2)dt]/max(1, V_2) over the {len(dt)} intervals between consecutive samples "
        f"and steps of the simulated run (μ = {th.mu:.6g}, c = {th.c:.6g}; tolerance {cfg.certificate_rtol:g} "
        f"relative, integration error); the closed form of (29) gives max(dV_2 + μV_2 − c) = {closed:.4g} 1/s "
        f"(≤ 0 by algebra: it checks the constants, not the run); tolerance per interval {float(tol[j]):.3g}",
        data={"max_excess": float(np.nanmax(excess)), "closed_form_max_excess": closed},
    )  # fmt: skip


def check_certificate(view: RunView, th: Theory, cfg: ChecksConfig) -> Check:
    """V_2(t) ≤ (V_2(0) − c/μ)e^{−μt} + c/μ along the run (comparison lemma on (34))."""
    title = "Lyapunov certificate: V_2(t) ≤ (V_2(0) − c/μ)e^{−μt} + c/μ"
    if not th.applicable:
        return _na_theorem("lyapunov-certificate", title, th)
    t_all, V = view.col("t"), view.col("V_2")
    B = th.certificate(t_all)
    ratio = V / B
    if len(ratio) > 1:
        ratio = np.where(t_all > 0, ratio, -np.inf)  # V_2(0)/B(0) = 1 by definition
    r, _ = _argworst(ratio)
    where, t = _where(view, r)
    lim = 1.0 + cfg.certificate_rtol
    return Check(
        "lyapunov-certificate", title, "run", PASSED if ratio[r] <= lim else FAILED, float(ratio[r]), lim, "≤",
        "", where=where, t=t,
        detail=f"largest V_2(t)/B(t) over samples and steps, B(0) = V_2(0) = {th.V2_0:.6g}, c/μ = {th.c_over_mu:.6g}; "
        f"tolerance {cfg.certificate_rtol:g} relative (integration error); the paper's constant bound V_2(0) + c/μ "
        f"= {th.V2_0 + th.c_over_mu:.6g}, max V_2 = {float(np.nanmax(V)):.6g}",
        data={"max_V2": float(np.nanmax(V)), "B_end": float(B[-1]) if len(B) else math.nan},
    )  # fmt: skip


def check_corollary_1(view: RunView, th: Theory, cfg: ChecksConfig) -> Check:
    """Corollary 1 (σ = 0, f_e ≡ 0): dV_2/dt ≤ ρ ≤ 0, V_2 non-increasing, ∫ρ finite; |z| reported."""
    title = "Corollary 1 (σ = 0, f_e ≡ 0): dV_2/dt ≤ ρ ≤ 0, V_2 non-increasing, ∫ρ finite"
    cor = th.corollary_1
    if not cor["applicable"]:
        return Check("corollary-1", title, "run", NA, reason="; ".join(cor["missing"]))
    from blfrun.config import per_axis

    kappa = per_axis(view.scenario.controller.kappa_z, view.n)
    xi = view.axes("xi")
    t_all, V, dV = view.col("t"), view.col("V_2"), view.col("dV_2")
    with np.errstate(all="ignore"):
        rho = -(kappa * xi * xi / (1.0 - xi * xi)).sum(axis=1)
    norm = (dV - rho) / np.maximum.reduce([np.ones_like(dV), np.abs(dV), np.abs(rho)])
    r, _ = _argworst(norm)
    rise = np.diff(V)
    j = int(np.argmax(rise)) if len(rise) else 0
    max_rise = float(rise[j]) if len(rise) else 0.0
    int_rho = float(np.trapezoid(rho, t_all)) if len(t_all) > 1 else 0.0
    drop = float(V[0] - V[-1])
    z = np.linalg.norm(view.axes("z"), axis=1)
    tail = t_all >= 0.9 * t_all[-1]
    ok_rho = norm[r] <= cfg.lyapunov_tol
    ok_mono = max_rise <= cfg.certificate_rtol * max(1.0, abs(V[0]))
    ok_int = np.isfinite(int_rho) and -int_rho <= drop + cfg.certificate_rtol * max(1.0, abs(V[0]))
    where, t = _where(view, r)
    reason = None
    if not ok_mono:
        w, tt = _where(view, j + 1)
        reason = f"V_2 rises by {max_rise:.3g} {w}"
        where, t = w, tt
    elif not ok_int:
        reason = f"−∫ρ dt = {-int_rho:.6g} exceeds V_2(0) − V_2(T) = {drop:.6g}"
    return Check(
        "corollary-1", title, "run", PASSED if ok_rho and ok_mono and ok_int else FAILED, float(norm[r]),
        cfg.lyapunov_tol, "≤", "", where=where, t=t, reason=reason,
        detail=f"largest (dV_2 − ρ)/max(1, |dV_2|, |ρ|), ρ = −Σκ_z,i ξ_i²/(1 − ξ_i²); largest rise of V_2 between "
        f"consecutive samples/steps {max_rise:.3g}; ∫ρ dt = {int_rho:.6g} over [0, {t_all[-1]:.6g}] s (finite, "
        f"−∫ρ ≤ V_2(0) − V_2(T) = {drop:.6g}). Convergence z → 0 is asymptotic: ‖z‖ = {z[0]:.3g} m at t = 0, "
        f"{z[-1]:.3g} m at the end, at most {float(z[tail].max()):.3g} m over the last 10 % of the horizon",
        data={"int_rho": int_rho, "max_rise_V2": max_rise, "z_norm_start": float(z[0]), "z_norm_end": float(z[-1]),
              "z_norm_tail_max": float(z[tail].max())},
    )  # fmt: skip


CHECKS: list[tuple[str, Callable[[RunView, Theory, ChecksConfig], Check]]] = [
    ("assumption-1", check_assumption_1),
    ("initial-in-box", check_initial_in_box),
    ("jacobian-nonsingular", check_jacobian),
    ("barrier-resolution", check_barrier_resolution),
    ("remark-1", check_remark_1),
    ("run-status", check_run_status),
    ("theorem-1-i", check_theorem_i),
    ("theorem-1-ii", check_theorem_ii),
    ("theorem-1-iii", check_theorem_iii),
    ("lyapunov-34", check_lyapunov_34),
    ("lyapunov-certificate", check_certificate),
    ("corollary-1", check_corollary_1),
]
assert tuple(n for n, _ in CHECKS) == CHECK_NAMES


_CLAIMED_FOR_ALL_T = ("theorem-1-i", "theorem-1-ii", "lyapunov-34", "lyapunov-certificate", "corollary-1")


def _stopped_early(view: RunView) -> bool:
    """The run ended before its horizon for a reason other than reaching the barrier or the box."""
    return view.status not in ("ok", "barrier-crossed", "infeasible-start")


_ALONG_THE_RUN = ("theorem-1-i", "theorem-1-ii", "theorem-1-iii", "lyapunov-34", "lyapunov-certificate", "corollary-1")


def evaluate_checks(view: RunView, th: Theory) -> list[Check]:
    """Every check of :data:`CHECKS` on one run, with the verdict of the scenario's ``[checks]`` section."""
    cfg = view.scenario.checks
    out = []
    for name, fn in CHECKS:
        if view.status == "infeasible-start" and name in _ALONG_THE_RUN:
            # nothing was integrated: the run checks have no trajectory to judge
            reason = "the run never started: its initial state is outside the barrier's domain (|ξ_i(0)| ≥ 1)"
            out.append(Check(name, name, "run", NA, reason=reason))
            continue
        with np.errstate(all="ignore"):
            try:
                chk = fn(view, th, cfg)
            except (KeyError, ValueError, IndexError) as e:  # a run too short or a column missing
                chk = Check(name, name, "run", FAILED, reason=f"could not be evaluated: {type(e).__name__}: {e}")
        if chk.status == PASSED and name in _CLAIMED_FOR_ALL_T and _stopped_early(view):
            # held on the part that ran, but Theorem 1 claims all t: not evaluated beyond the stop
            t_end = float(view.col("t")[-1])
            chk.status = NA
            chk.reason = (f"held on [0, {t_end:.6g}] s, but the run stopped early ({view.status}) before the horizon "
                          f"{view.scenario.simulation.duration:g} s: not evaluated beyond the stop")  # fmt: skip
        out.append(chk)
    apply_expectations(out, cfg, view.status)
    return out


def apply_expectations(checks: list[Check], cfg: ChecksConfig, run_status: str) -> dict[str, Any]:
    """Fill in ``expected``, ``required`` and ``as_expected`` of every check; return the verdict.

    The expected status of a check is ``cfg.expect[name]`` if given, else ``not-applicable`` when the check is
    not applicable (a hypothesis is missing) and ``passed`` otherwise. ``run-status`` is as expected when the run
    status equals ``cfg.expect_status`` (unless ``expect`` names it). Only required checks decide the verdict.
    """
    for c in checks:
        c.required = cfg.required is None or c.name in cfg.required
        if c.name in cfg.expect:
            c.expected = cfg.expect[c.name]
            c.as_expected = c.status == c.expected
        elif c.name == "run-status":
            c.expected = PASSED if cfg.expect_status == "ok" else FAILED
            c.as_expected = run_status == cfg.expect_status
            if cfg.expect_status != "ok":
                c.limit = cfg.expect_status
        else:
            c.expected = NA if c.status == NA else PASSED
            c.as_expected = c.status == c.expected
    return verdict(checks)


def verdict(checks: list[Check]) -> dict[str, Any]:
    """Summary of a list of checks whose expectations are filled in."""
    bad = [c.name for c in checks if c.required and not c.as_expected]
    return {
        "as_expected": not bad,
        "not_as_expected": bad,
        "counts": {s: sum(c.status == s for c in checks) for s in (PASSED, FAILED, NA)},
        "required": sum(c.required for c in checks),
    }


# --- entry points -----------------------------------------------------------------------------------------


def check_run(run: Run) -> tuple[Theory, list[Check]]:
    """Theory and checks of a finished run (its set-up must be attached, as :func:`blfrun.simulate` does).

    The results are also stored in ``run.extra`` (``theory``, ``checks``, ``verdict``) so that they land in
    summary.json.
    """
    from blfrun.build import build
    from blfrun.theory import compute_theory

    setup = run.setup if run.setup is not None else build(run.scenario)
    th = compute_theory(setup)
    checks = evaluate_checks(RunView.from_run(run), th)
    run.extra["theory"] = th.to_dict()
    run.extra["checks"] = [c.to_dict() for c in checks]
    run.extra["verdict"] = verdict(checks)
    return th, checks


def scenario_of_summary(summary: dict, run_dir: Path) -> Scenario:
    """The scenario a run folder was simulated from (relative paths resolved as when it ran, if possible)."""
    from blfrun.scenario import scenario_from_dict

    src = (summary.get("provenance") or {}).get("scenario_file")
    base = Path(src).parent if src and Path(src).is_file() else Path(run_dir)
    return scenario_from_dict(dict(summary["scenario"]), base_dir=base, source=Path(src) if src else None)


def check_folder(run_dir: Path, recompute_theory: bool = False) -> tuple[dict, Theory, list[Check]]:
    """Re-evaluate the checks of a saved run folder from its time series.

    The theory is read from summary.json (or recomputed from the saved scenario when absent or asked for).

    Returns
    -------
    (summary, theory, checks)
    """
    from blfrun.run import read_run
    from blfrun.theory import Theory, compute_theory

    summary, data, steps = read_run(run_dir)
    scenario = scenario_of_summary(summary, run_dir)
    if "theory" in summary and not recompute_theory:
        th = Theory.from_dict(summary["theory"])
    else:
        from blfrun.build import build

        th = compute_theory(build(scenario))
    view = RunView(scenario, summary["status"], summary.get("message", ""), summary.get("event"), data, steps)
    return summary, th, evaluate_checks(view, th)


# --- formatting ---------------------------------------------------------------------------------------------


def _vec(v: Any) -> str:
    a = np.atleast_1d(np.asarray(v, dtype=float))
    return "[" + ", ".join(f"{x:.4g}" for x in a) + "]"


def format_value(c: Check | dict) -> str:
    """The measured value as text."""
    v = c["value"] if isinstance(c, dict) else c.value
    unit = (c["unit"] if isinstance(c, dict) else c.unit) or ""
    if v is None:
        return "—"
    if isinstance(v, str):
        return v
    return f"{v:.6g}" + (f" {unit}" if unit else "")


def format_limit(c: Check | dict) -> str:
    """The relation and the limit as text ("≤ 1", "≥ 1e-13 m")."""
    get = c.get if isinstance(c, dict) else lambda k: getattr(c, k)
    lim = get("limit")
    if lim is None:
        return "—"
    unit = get("unit") or ""
    text = lim if isinstance(lim, str) else f"{lim:.6g}" + (f" {unit}" if unit else "")
    return f"{get('relation')} {text}"


# --- checking command-line targets (scenario files or run folders) -------------------------------------------


@dataclass
class Target:
    """A validated input of ``blfrun check``: a scenario (built) or a run folder (read)."""

    path: Path
    kind: str  # "scenario" | "run"
    name: str
    setup: Any = None


def load_target(path: Path) -> Target:
    """Validate one input of ``blfrun check`` without simulating.

    Raises
    ------
    BlfrunError
        If the file is not a valid scenario (or its hypotheses fail up front), or the folder holds no run.
    """
    from blfrun.errors import BlfrunError

    path = Path(path)
    if path.is_dir():
        summary = path / "summary.json"
        if not summary.is_file():
            raise BlfrunError(f"{path}: not a run folder (no summary.json)")
        import json

        try:
            name = json.loads(summary.read_text()).get("name", path.name)
        except (OSError, ValueError) as e:
            raise BlfrunError(f"{summary}: cannot read: {e}") from None
        return Target(path, "run", str(name))
    from blfrun.build import build
    from blfrun.scenario import load_scenario

    s = load_scenario(path)
    return Target(path, "scenario", s.name, build(s))


def run_target(target: Target, engine: str | None = None, out_root: Path | None = None):
    """Simulate a scenario (or read a run folder) and evaluate its checks.

    Parameters
    ----------
    target : Target
    engine : str, optional
        Engine override for scenarios.
    out_root : Path, optional
        Also publish each simulated run (with its report) to ``out_root/<name>``.

    Returns
    -------
    blfrun.junit.SuiteResult
    """
    import time

    from blfrun.junit import SuiteResult

    t0 = time.perf_counter()
    if target.kind == "run":
        summary, _, checks = check_folder(target.path)
        status = summary["status"]
    else:
        from blfrun.simulation import simulate_setup

        run = simulate_setup(target.setup, engine)
        _, checks = check_run(run)
        status = run.status
        if out_root is not None:
            from blfrun.publish import default_run_dir, publish_run

            publish_run(run, default_run_dir(run.scenario, Path(out_root)))
    return SuiteResult(target.name, str(target.path), [c.to_dict() for c in checks], status,
                       time.perf_counter() - t0)  # fmt: skip
