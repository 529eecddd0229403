"""The report's figures: the paper's Figs. 3–6 and what the paper leaves out, as print-quality PNGs.

Every figure is drawn from a saved run (summary.json, the time series at the output samples and at every accepted
integration step) with matplotlib's object-oriented API on the Agg canvas (no pyplot, no global state), in a
serif face close to the paper's, 200 dpi. Figures work for n = 2 and n = 3 task axes (the path is shown in the
plane for n = 2 and as three projections for n = 3).

Signals whose extrema can fall between output samples (z against the barrier, the margins to the box) are drawn
from samples and steps merged in time order, so that barrier approaches lasting microseconds are visible.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    import pandas as pd
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

__all__ = ["FigureInfo", "make_figures", "force_window", "STYLE", "DPI"]

DPI = 200
WIDTH = 6.4  # inches: a full text width of a two-column paper is ~7.1 in
STYLE: dict[str, Any] = {
    "font.family": "STIXGeneral",
    "mathtext.fontset": "stix",
    "font.size": 10,
    "axes.labelsize": 10,
    "axes.titlesize": 10,
    "legend.fontsize": 8.5,
    "xtick.labelsize": 9,
    "ytick.labelsize": 9,
    "lines.linewidth": 1.1,
    "axes.grid": True,
    "grid.alpha": 0.25,
    "grid.linewidth": 0.5,
    "legend.framealpha": 0.9,
    "legend.borderaxespad": 0.4,
    "axes.formatter.limits": (-3, 4),
    "axes.formatter.use_mathtext": True,
    "figure.constrained_layout.use": True,
    "svg.hashsalt": "blfrun",
}
C_D, C_R, C_BAR, C_X = "#1f4fd1", "#d62020", "0.55", "black"  # x_d blue, x_r red, x̄_r grey, x black (Fig. 4)


@dataclass
class FigureInfo:
    """One figure file of the report."""

    file: str  # relative to the run folder, e.g. "figures/fig3_force.png"
    title: str
    caption: str


def _merged(data: pd.DataFrame, steps: pd.DataFrame) -> pd.DataFrame:
    import pandas as pd

    if len(steps) == 0:
        return data
    return pd.concat([data, steps], ignore_index=True).sort_values("t", kind="stable").reset_index(drop=True)


def _axes(df: pd.DataFrame, stem: str) -> np.ndarray:
    cols = [c for c in df.columns if c.startswith(stem + "_") and c[len(stem) + 1 :].isdigit()]
    cols.sort(key=lambda c: int(c[len(stem) + 1 :]))
    return df[cols].to_numpy(dtype=float)


def force_window(data: pd.DataFrame) -> tuple[float | None, float | None]:
    """Onset and offset of the external force: the last zero sample before it acts, the first zero after."""
    f = _axes(data, "f_e")
    t = data["t"].to_numpy(dtype=float)
    on = np.flatnonzero(np.any(np.abs(f) > 0, axis=1)) if f.size else np.zeros(0, int)
    if on.size == 0:
        return None, None
    onset = float(t[on[0] - 1]) if on[0] > 0 else float(t[0])
    offset = float(t[on[-1] + 1]) if on[-1] + 1 < len(t) else None
    return onset, offset


def _marks(ax: Axes, window: tuple[float | None, float | None]) -> None:
    for tt in window:
        if tt is not None:
            ax.axvline(tt, color="0.35", lw=0.8, ls=(0, (4, 3)), zorder=0)


def _event(ax: Axes, summary: dict) -> None:
    ev = summary.get("event") or {}
    if ev.get("time") is not None and summary.get("status") != "ok":
        ax.axvline(ev["time"], color="#b00020", lw=1.0, ls="-", alpha=0.6, zorder=0)


def _new(rows: int, height: float, cols: int = 1, sharex: bool = True, **kw: Any) -> tuple[Figure, np.ndarray]:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(WIDTH, height))
    axs = fig.subplots(rows, cols, sharex=sharex, squeeze=False, **kw)
    return fig, axs


def _time_axis(ax: Axes, t: np.ndarray) -> None:
    """The run's time span on the x axis (a run that stopped at t = 0 gets a small window around it)."""
    lo, hi = float(t[0]), float(t[-1])
    if hi <= lo:
        lo, hi = lo - 0.05, lo + 0.05
    ax.set_xlim(lo, hi)


def _half_widths(summary: dict, n: int) -> np.ndarray:
    """Box half-widths k_c of a run (an asymmetric ``box`` resolves to its half-widths about its centre)."""
    task = summary["scenario"]["task"]
    if task.get("k_c") is not None:
        return np.asarray(task["k_c"], dtype=float) * np.ones(n)
    box = np.asarray(task["box"], dtype=float)
    return 0.5 * (box[:, 1] - box[:, 0])


def _save(fig: Figure, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI, metadata={"Software": None}, bbox_inches="tight", pad_inches=0.03)


def _lines(ax: Axes, t: np.ndarray, a: np.ndarray, label: str, lw: float = 1.1) -> None:
    """One black line per axis, told apart by dash style; ``label`` is formatted with ``i`` (1-based)."""
    styles = ["-", "--", "-."]
    for i in range(a.shape[1]):
        ax.plot(t, a[:, i], color="black", ls=styles[i % 3], lw=lw, label=label.format(i=i + 1))


def _legend_top(ax: Axes, ncol: int, **kw: Any) -> None:
    """A frameless legend in one row above the axes (never over the curves)."""
    ax.legend(loc="lower right", bbox_to_anchor=(1.0, 1.0), ncol=ncol, frameon=False, borderaxespad=0.1,
              handlelength=2.2, columnspacing=1.2, **kw)  # fmt: skip


# --- the paper's figures ---------------------------------------------------------------------------------


def fig_force(summary: dict, data: pd.DataFrame, path: Path, window: tuple) -> FigureInfo:
    """Fig. 3: the external force f_e(t)."""
    t, f = data["t"].to_numpy(), _axes(data, "f_e")
    fig, axs = _new(1, 2.3)
    ax = axs[0, 0]
    _lines(ax, t, f, "$f_{{e{i}}}$")
    _marks(ax, window)
    _event(ax, summary)
    ax.set_xlabel("$t$ (s)")
    ax.set_ylabel("force (N)")
    _time_axis(ax, t)
    _legend_top(ax, f.shape[1])
    _save(fig, path)
    on, off = window
    when = (
        "" if on is None else f" The force acts from t = {on:g} s" + ("" if off is None else f" to t = {off:g} s") + "."
    )
    return FigureInfo(f"figures/{path.name}", "Fig. 3 — external force", "The external force f_e(t)." + when)


def fig_reference(summary: dict, data: pd.DataFrame, path: Path, window: tuple) -> FigureInfo:
    """Fig. 4: x̄_r (thick grey), x_r (red) and x_d (blue) per axis, onset/offset markers."""
    t = data["t"].to_numpy()
    xb, xr, xd = _axes(data, "x_bar_r"), _axes(data, "x_r"), _axes(data, "x_d")
    n = xr.shape[1]
    k_c = _half_widths(summary, n)
    beta = summary["scenario"]["reference"]["beta"]
    fig, axs = _new(n, 1.9 * n + 0.3)
    for i in range(n):
        ax = axs[i, 0]
        ax.plot(t, xb[:, i], color=C_BAR, lw=3.2, alpha=0.55, solid_capstyle="butt", label=r"$\bar{x}_r$")
        ax.plot(t, xd[:, i], color=C_D, lw=1.0, label="$x_d$")
        ax.plot(t, xr[:, i], color=C_R, lw=1.1, label="$x_r$")
        for s in (1, -1):
            ax.axhline(s * k_c[i], color="black", lw=0.8, ls=":")
            ax.axhline(s * beta * k_c[i], color="0.5", lw=0.6, ls=(0, (1, 2)))
        _marks(ax, window)
        _event(ax, summary)
        ax.set_ylabel(f"$x_{{{i + 1}}}$ (m)")
        hi = max(np.nanmax(np.abs(xb[:, i])), k_c[i]) * 1.08
        ax.set_ylim(-hi, hi)
    _legend_top(axs[0, 0], 3)
    axs[-1, 0].set_xlabel("$t$ (s)")
    _time_axis(axs[-1, 0], t)
    _save(fig, path)
    return FigureInfo(
        f"figures/{path.name}",
        "Fig. 4 — shaped reference",
        "The reference trajectory x_r(t) (red), which deviates from the desired trajectory x_d(t) (blue), is obtained "
        "by saturating x̄_r(t) (thick grey). Vertical dashed lines: onset and offset of the external force; dotted: "
        "the box ±k_c; fine dotted: the saturation onset ±βk_c.",
    )


def _box(ax: Axes, kx: float, ky: float) -> None:
    from matplotlib.patches import Rectangle

    ax.add_patch(Rectangle((-kx, -ky), 2 * kx, 2 * ky, fill=False, ec="black", lw=1.2, zorder=1))


def fig_path(summary: dict, data: pd.DataFrame, path: Path, window: tuple) -> FigureInfo:
    """Fig. 5: the end-effector path in the plane (or three projections in 3-D) with the box, x_d and x_r."""
    t = data["t"].to_numpy()
    x, xr, xd = _axes(data, "x"), _axes(data, "x_r"), _axes(data, "x_d")
    n = x.shape[1]
    k_c = _half_widths(summary, n)
    pairs = [(0, 1)] if n == 2 else [(0, 1), (0, 2), (1, 2)]
    if n == 2:
        from matplotlib.figure import Figure

        fig = Figure(figsize=(WIDTH * 0.86, 4.3))
        axs = np.array([fig.subplots()])
    else:
        fig, axs2 = _new(1, 2.7, cols=3, sharex=False)
        axs = axs2[0]
    marks = [(w, m) for w, m in zip(window, ("o", "s"), strict=True) if w is not None]
    for k, (a, b) in enumerate(pairs):
        ax = axs[k]
        _box(ax, k_c[a], k_c[b])
        ax.plot(x[:, a], x[:, b], color=C_X, lw=1.0, label="$x$", zorder=2)
        ax.plot(xr[:, a], xr[:, b], color=C_R, lw=0.9, label="$x_r$", zorder=3)
        ax.plot(xd[:, a], xd[:, b], color=C_D, lw=1.2, ls=(0, (1, 1.6)), label="$x_d$", zorder=4)
        ax.plot(x[0, a], x[0, b], marker="^", color="black", ms=5, ls="none", label="$x(0)$")
        for tt, m in marks:
            j = int(np.argmin(np.abs(t - tt)))
            ax.plot(x[j, a], x[j, b], marker=m, mfc="white", mec="black", ms=5, ls="none",
                    label=f"$x$ at $t$ = {tt:g} s")  # fmt: skip
        lim = np.array([k_c[a], k_c[b]]) * 1.12
        ax.set_xlim(-lim[0], lim[0])
        ax.set_ylim(-lim[1], lim[1])
        ax.set_aspect("equal")
        ax.set_xlabel(f"$x_{{{a + 1}}}$ (m)")
        ax.set_ylabel(f"$x_{{{b + 1}}}$ (m)")
    if n == 2:
        axs[0].legend(loc="upper left", bbox_to_anchor=(1.03, 1.0), frameon=False, borderaxespad=0)
    else:
        h, lab = axs[0].get_legend_handles_labels()
        fig.legend(h, lab, loc="outside lower center", ncol=len(lab), fontsize=8)
    _save(fig, path)
    extra = "" if not marks else " Markers: x at " + " and ".join(f"t = {w:g} s" for w, _ in marks) + "."
    where = "in the task plane" if n == 2 else "projected on the three coordinate planes"
    return FigureInfo(
        f"figures/{path.name}",
        "Fig. 5 — path in the constrained task space",
        f"The end-effector path x (black) {where}, tracking the reference x_r (red) inside the constrained task "
        f"space (square); the desired trajectory x_d is dotted.{extra}",
    )


def fig_errors(summary: dict, merged: pd.DataFrame, path: Path, window: tuple) -> FigureInfo:
    """Fig. 6: z_i between −k_a,i and k_b,i, with the theorem's bounds D̄_i, −D̲_i."""
    t = merged["t"].to_numpy()
    z, ka, kb = _axes(merged, "z"), _axes(merged, "k_a"), _axes(merged, "k_b")
    n = z.shape[1]
    th = summary.get("theory") or {}
    bf = th.get("bound_factor")
    fig, axs = _new(n, 1.9 * n + 0.3)
    for i in range(n):
        ax = axs[i, 0]
        ax.plot(t, kb[:, i], color=C_R, lw=1.8, alpha=0.55, label="$k_b$")
        ax.plot(t, -ka[:, i], color=C_D, lw=1.8, alpha=0.55, label="$-k_a$")
        if bf is not None and np.isfinite(bf):
            ax.plot(t, bf * kb[:, i], color="#7a0000", lw=0.7, ls=(0, (3, 2)), label=r"$\overline{D}$")
            ax.plot(t, -bf * ka[:, i], color="#0a1f66", lw=0.7, ls=(0, (3, 2)), label=r"$-\underline{D}$")
        ax.plot(t, z[:, i], color="black", lw=1.1, label="$z$")
        _marks(ax, window)
        _event(ax, summary)
        ax.set_ylabel(f"$z_{{{i + 1}}}$ (m)")
    _legend_top(axs[0, 0], 5)
    axs[-1, 0].set_xlabel("$t$ (s)")
    _time_axis(axs[-1, 0], t)
    _save(fig, path)
    bound = ""
    if bf is not None and np.isfinite(bf):
        bound = (f" Dashed: the bounds D̄ = {bf:.6g}·k_b and D̲ = {bf:.6g}·k_a of Theorem 1 (i) (they lie almost on the "
                 "barriers: the Lyapunov certificate is the sharper test).")  # fmt: skip
    return FigureInfo(
        f"figures/{path.name}",
        "Fig. 6 — tracking errors and barriers",
        "The tracking errors z_i = x_i − x_r,i (black) stay between the time-varying barriers −k_a,i (blue) and k_b,i "
        "(red), drawn from output samples and every integration step." + bound,
    )


# --- what the paper leaves out ----------------------------------------------------------------------------


def fig_xi(summary: dict, merged: pd.DataFrame, path: Path, window: tuple) -> FigureInfo:
    """ξ_i(t) with ±1 (the barrier) and ± the bound factor."""
    t, xi = merged["t"].to_numpy(), _axes(merged, "xi")
    bf = (summary.get("theory") or {}).get("bound_factor")
    fig, axs = _new(1, 2.4)
    ax = axs[0, 0]
    _lines(ax, t, xi, "$\\xi_{{{i}}}$", lw=1.0)
    for s in (1, -1):
        ax.axhline(s, color="#b00020", lw=0.9)
    _marks(ax, window)
    _event(ax, summary)
    ax.set_ylim(-1.08, 1.08)
    _time_axis(ax, t)
    ax.set_xlabel("$t$ (s)")
    ax.set_ylabel(r"$\xi_i$ (–)")
    _legend_top(ax, xi.shape[1])
    _save(fig, path)
    extra = "" if bf is None else f" Theorem 1 (i) bounds |ξ_i| by {bf:.6g}."
    return FigureInfo(f"figures/{path.name}", "Normalised errors ξ_i",
                      "ξ_i = z_i/k_b,i (z_i > 0) or z_i/k_a,i (z_i ≤ 0) of (20)–(21); the barrier is |ξ_i| = 1 "
                      "(red)." + extra)  # fmt: skip


def fig_lyapunov(summary: dict, merged: pd.DataFrame, path: Path, window: tuple) -> FigureInfo:
    """V_2(t) against its certificate, and the slack of (34)."""
    t, V, dV = merged["t"].to_numpy(), merged["V_2"].to_numpy(), merged["dV_2"].to_numpy()
    th = summary.get("theory") or {}
    ok = bool(th.get("applicable"))
    fig, axs = _new(2 if ok else 1, 4.2 if ok else 2.4)
    ax = axs[0, 0]
    ax.plot(t, V, color="black", lw=1.1, label="$V_2$")
    cap = "V_2(t) of (28)."
    if ok:
        mu, c, V0 = th["mu"], th["c"], th["V2_0"]
        B = (V0 - c / mu) * np.exp(-mu * t) + c / mu
        ax.plot(t, B, color=C_R, lw=1.0, ls="--", label=r"$(V_2(0)-c/\mu)e^{-\mu t}+c/\mu$")
        ax.axhline(V0 + c / mu, color="0.4", lw=0.8, ls=":", label=r"$V_2(0)+c/\mu$")
        ax.axhline(c / mu, color="0.6", lw=0.6, ls="-.", label=r"$c/\mu$")
        ax2 = axs[1, 0]
        # what the (34) check judges: the mean of dV_2/dt + μV_2 − c over each interval of the simulated run
        keep = np.concatenate([[True], np.diff(t) > 0])
        tk, Vk = t[keep], V[keep]
        dt = np.diff(tk)
        sim = (np.diff(Vk) - dt * (c - mu * 0.5 * (Vk[1:] + Vk[:-1]))) / dt
        closed = dV + mu * V - c
        ax2.plot(t, closed, color="0.6", lw=0.7, label="closed form of (29)")
        ax2.plot(0.5 * (tk[1:] + tk[:-1]), sim, color="black", lw=0.8, label="simulated $V_2$ (interval means)")
        ax2.axhline(0.0, color="#b00020", lw=0.9)
        ax2.set_yscale("symlog", linthresh=1e-4)
        low = np.nanmin(np.concatenate([sim, closed])) if len(sim) else -1.0
        ax2.set_ylim(min(-1e-3, 2.0 * low), 1e-2)
        ax2.set_ylabel(r"$\dot V_2+\mu V_2-c$")
        ax2.legend(loc="lower right", fontsize=8, frameon=False)
        _marks(ax2, window)
        cap = (f"V_2(t) of (28) (black) below its certificate (dashed; μ = {mu:.4g}, c = {c:.4g}, c/μ = {c / mu:.4g}) "
               "and the paper's constant bound V_2(0) + c/μ (dotted). Below: dV_2/dt + μV_2 − c, which (34) keeps "
               "≤ 0, from the simulated V_2 (mean over each interval between samples and steps: what the check "
               "judges) and from the closed form of (29) (grey; ≤ 0 by algebra); symmetric-log scale.")  # fmt: skip
    else:
        cap += " Theorem 1 does not apply (" + "; ".join(th.get("missing", [])) + "): no certificate."
    _marks(ax, window)
    _event(ax, summary)
    ax.set_ylabel("$V_2$")
    _legend_top(ax, 4 if ok else 1)
    axs[-1, 0].set_xlabel("$t$ (s)")
    _time_axis(axs[-1, 0], t)
    _save(fig, path)
    return FigureInfo(f"figures/{path.name}", "Lyapunov function and certificate", cap)


def fig_theta(summary: dict, data: pd.DataFrame, path: Path, window: tuple) -> FigureInfo:
    """θ̂_j(t) against the true θ_j."""
    t, th_hat = data["t"].to_numpy(), _axes(data, "theta_hat")
    th = summary.get("theory") or {}
    true = th.get("theta_true") or []
    names = th.get("param_names") or [f"θ{j + 1}" for j in range(th_hat.shape[1])]
    fig, axs = _new(1, 2.5)
    ax = axs[0, 0]
    colors = ["#1f4fd1", "#d62020", "#2a9d3a", "#8e44ad", "#e67e22", "#17a2b8"]
    for j in range(th_hat.shape[1]):
        col = colors[j % len(colors)]
        ax.plot(t, th_hat[:, j], color=col, lw=1.1, label=f"$\\hat\\theta_{{{j + 1}}}$ ({names[j]})")
        if j < len(true):
            ax.axhline(true[j], color=col, lw=0.8, ls="--", label=f"$\\theta_{{{j + 1}}}$ true")
    _marks(ax, window)
    _event(ax, summary)
    _time_axis(ax, t)
    ax.set_xlabel("$t$ (s)")
    ax.set_ylabel("parameter estimate (SI)")
    _legend_top(ax, min(4, th_hat.shape[1] + len(true)))
    _save(fig, path)
    tv = ", ".join(f"{n} = {v:g}" for n, v in zip(names, true, strict=False))
    return FigureInfo(f"figures/{path.name}", "Parameter estimates",
                      f"The estimates θ̂(t) (solid) and the true parameters (dashed: {tv}). With σ-modification θ̂ "
                      "need not converge to θ; the theorem only needs it bounded.")  # fmt: skip


def fig_tau(summary: dict, merged: pd.DataFrame, path: Path, window: tuple) -> FigureInfo:
    """Joint torques τ_i(t) (samples and steps: the spikes near the faces last microseconds)."""
    t, tau = merged["t"].to_numpy(), _axes(merged, "tau")
    fig, axs = _new(1, 2.4)
    ax = axs[0, 0]
    _lines(ax, t, tau, "$\\tau_{{{i}}}$", lw=0.9)
    _marks(ax, window)
    _event(ax, summary)
    _time_axis(ax, t)
    typical = float(np.nanpercentile(np.abs(tau), 99)) if tau.size else 0.0
    peak = float(np.nanmax(np.abs(tau))) if tau.size else 0.0
    if typical > 0 and peak > 10 * typical:
        # microsecond spikes would flatten the rest: linear up to the 99th percentile, logarithmic beyond
        ax.set_yscale("symlog", linthresh=typical, linscale=2.0)
    ax.set_xlabel("$t$ (s)")
    ax.set_ylabel("torque (N·m)")
    _legend_top(ax, tau.shape[1])
    _save(fig, path)
    return FigureInfo(f"figures/{path.name}", "Joint torques",
                      "The control torques τ = Jᵀf of (32), from output samples and every integration step: the "
                      "spikes are the barrier term g (33) acting for microseconds where x approaches a face; τ also "
                      "jumps where x̄_r enters the saturation band ((13) is C¹ but not C²). When spikes dominate, the "
                      "axis is linear up to the 99th percentile of |τ| and logarithmic beyond.")  # fmt: skip


def fig_margins(summary: dict, merged: pd.DataFrame, path: Path, window: tuple) -> FigureInfo:
    """Distances to the box, k_c − |x_i|, and the barrier limits min(k_a, k_b), log scale."""
    t = merged["t"].to_numpy()
    x, ka, kb = _axes(merged, "x"), _axes(merged, "k_a"), _axes(merged, "k_b")
    n = x.shape[1]
    k_c = _half_widths(summary, n)
    res = summary["scenario"]["simulation"].get("k_resolution")
    fig, axs = _new(2, 4.4)
    styles = ["-", "--", "-."]
    with np.errstate(all="ignore"):
        m = k_c - np.abs(x)
        k = np.minimum(ka, kb)
    for i in range(n):
        axs[0, 0].plot(t, np.where(m[:, i] > 0, m[:, i], np.nan), color="black", ls=styles[i % 3], lw=0.9,
                       label=f"$k_{{c,{i + 1}}}-|x_{{{i + 1}}}|$")  # fmt: skip
        axs[1, 0].plot(t, np.where(k[:, i] > 0, k[:, i], np.nan), color="black", ls=styles[i % 3], lw=0.9,
                       label=f"$\\min(k_{{a,{i + 1}}},k_{{b,{i + 1}}})$")  # fmt: skip
    if res:
        axs[1, 0].axhline(res, color="#b00020", lw=0.9, label=r"$k_\mathrm{res}$")
    for ax in axs[:, 0]:
        ax.set_yscale("log")
        _marks(ax, window)
        _event(ax, summary)
        _legend_top(ax, n + 1)
    axs[0, 0].set_ylabel("margin to the box (m)")
    axs[1, 0].set_ylabel("barrier limit (m)")
    axs[-1, 0].set_xlabel("$t$ (s)")
    _time_axis(axs[-1, 0], t)
    _save(fig, path)
    mm = (summary.get("metrics") or {}).get("min_constraint_margin")
    extra = "" if not mm else " Smallest margins: " + ", ".join(f"{v:.3g} m" for v in mm) + "."
    return FigureInfo(f"figures/{path.name}", "Margins to the box",
                      "Distance of the end-effector to the faces of the box (top) and the smaller barrier limit "
                      "(bottom), log scale, from output samples and every integration step; the red line is the "
                      "smallest limit double precision resolves." + extra)  # fmt: skip


def fig_steps(summary: dict, steps: pd.DataFrame, path: Path, window: tuple) -> FigureInfo | None:
    """Accepted step sizes of the integrator."""
    if len(steps) < 3:
        return None
    t = steps["t"].to_numpy()
    h = np.diff(t)
    fig, axs = _new(1, 2.3)
    ax = axs[0, 0]
    ax.plot(t[1:], h, color="black", lw=0.7)
    ax.set_yscale("log")
    _marks(ax, window)
    _event(ax, summary)
    _time_axis(ax, np.array([0.0, t[-1]]))
    ax.set_xlabel("$t$ (s)")
    ax.set_ylabel("step size (s)")
    _save(fig, path)
    s = summary.get("solver") or {}
    rej = f"{s.get('steps_rejected_error', '?')} rejected by error control, {s.get('steps_rejected_domain', '?')} " \
          "rejected for leaving the domain (|ξ| ≥ 1 or the box)"  # fmt: skip
    return FigureInfo(f"figures/{path.name}", "Integrator step sizes",
                      f"Accepted step sizes of the adaptive integrator ({s.get('engine', '?')} engine, "
                      f"{s.get('steps_accepted', len(t))} accepted steps; {rej}).")  # fmt: skip


def make_figures(summary: dict, data: pd.DataFrame, steps: pd.DataFrame, fig_dir: Path) -> list[FigureInfo]:
    """Draw every figure of a run into ``fig_dir``; return them in report order.

    Parameters
    ----------
    summary : dict
        The run's summary.json (with ``theory`` for the bounds and the certificate).
    data, steps : DataFrame
        Time series at the output samples and at the accepted integration steps.
    fig_dir : Path
        Folder to write the PNGs into (created).
    """
    import matplotlib

    fig_dir = Path(fig_dir)
    fig_dir.mkdir(parents=True, exist_ok=True)
    merged = _merged(data, steps)
    window = force_window(data)
    out: list[FigureInfo | None] = []
    with matplotlib.rc_context(STYLE), np.errstate(all="ignore"):
        out.append(fig_force(summary, data, fig_dir / "fig3_force.png", window))
        out.append(fig_reference(summary, data, fig_dir / "fig4_reference.png", window))
        out.append(fig_path(summary, data, fig_dir / "fig5_path.png", window))
        out.append(fig_errors(summary, merged, fig_dir / "fig6_errors.png", window))
        out.append(fig_xi(summary, merged, fig_dir / "xi.png", window))
        out.append(fig_lyapunov(summary, merged, fig_dir / "lyapunov.png", window))
        out.append(fig_theta(summary, data, fig_dir / "theta.png", window))
        out.append(fig_tau(summary, merged, fig_dir / "tau.png", window))
        out.append(fig_margins(summary, merged, fig_dir / "margins.png", window))
        out.append(fig_steps(summary, steps, fig_dir / "steps.png", window))
    return [f for f in out if f is not None]
