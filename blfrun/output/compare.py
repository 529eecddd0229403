"""``blfrun compare``: what differs between run folders — scenario keys, metrics, checks — and overlaid figures.

Contract
--------
* :func:`load_compared` reads a run folder (``blfrun simulate``'s, ``blfrun check --out``'s, or a sweep's
  ``worst/run-NNNN``) — anything holding ``summary.json`` and ``timeseries.csv`` (or ``.parquet``); anything else is a
  :class:`~blfrun.core.errors.BlfrunError` naming the folder.
* :func:`compare` returns a :class:`Comparison`: the resolved scenario keys whose values differ (dotted paths into
  summary.json's ``scenario``), every metric with its unit and its change against the first run, every check's status
  and value per run with the status changes marked. The solver's facts (times, right-hand-side evaluations, steps:
  :data:`SOLVER_FACTS` and summary.json's ``solver``) are kept apart, in ``Comparison.solver``: they describe how a
  result was computed, not the result, so they are never counted among the metrics that differ.
* :func:`text_table` is the terminal view; :func:`write_compare` writes ``compare.html`` and its overlaid figures
  (x against the box, z against the barriers, the margins to the box, θ̂, τ; one colour per run) into a folder,
  with the same figure style as the run report. Everything is read from the saved folders, never re-simulated.
* :func:`write_compare` writes only into a new or empty folder or an earlier comparison (``.blfrun-compare.json``
  lists its entries), assembled in a sibling and swapped in whole under the folder's lock; anything else is a
  :class:`~blfrun.core.errors.BlfrunError` and nothing is written.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from html import escape
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from blfrun.core.errors import BlfrunError
from blfrun.core.files import (
    TMP_MARKER,
    FolderLock,
    atomic_write_json,
    atomic_write_text,
    make_sibling_dir,
    recover_folder,
    replace_folder,
    resolve_link,
)
from blfrun.core.sections import read_input_text
from blfrun.output.figures import (
    WIDTH,
    RunData,
    _axes,
    _box_faces,
    _grid,
    _legend_top,
    _plot,
    check_formats,
    run_data,
    save_figure,
    task_box,
)
from blfrun.output.units import metric_unit

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = [
    "ComparedRun", "Comparison", "load_compared", "compare", "text_table", "write_compare", "default_compare_dir",
    "plot_compare", "COMPARE_FILE",
]  # fmt: skip

COMPARE_FILE = "compare.html"
COLORS = ["#000000", "#d62020", "#1f4fd1", "#2a9d3a", "#8e44ad", "#e67e22", "#17a2b8", "#7f7f7f"]
COLOR_NAMES = ["black", "red", "blue", "green", "purple", "orange", "teal", "grey"]
STYLES = ["-", "--", "-.", ":"]
# metrics that are facts about the computation, not results (a rerun changes the times, a tolerance the counts)
SOLVER_FACTS = ("wall_time_s", "compile_time_s", "rhs_evaluations")


@dataclass
class ComparedRun:
    """One run folder in a comparison."""

    label: str  # unique among the compared runs
    folder: Path
    rd: RunData

    @property
    def summary(self) -> dict:
        return self.rd.summary


@dataclass
class MetricRow:
    """One metric across the runs; ``delta`` is each run's value minus the first run's (None where undefined)."""

    name: str
    unit: str
    values: list[Any]
    delta: list[Any]

    @property
    def changed(self) -> bool:
        return any(_differs(v, self.values[0]) for v in self.values[1:])


@dataclass
class CheckRow:
    """One check across the runs: status, value text and whether it was as expected."""

    name: str
    statuses: list[str | None]
    values: list[str]
    as_expected: list[bool | None]

    @property
    def changed(self) -> bool:
        return len(set(self.statuses)) > 1 or len(set(self.as_expected)) > 1


@dataclass
class Comparison:
    """What differs between runs (the first run is the baseline of the deltas)."""

    runs: list[ComparedRun]
    scenario: list[tuple[str, list[Any]]]  # differing resolved keys and their value in each run
    metrics: list[MetricRow] = field(default_factory=list)
    checks: list[CheckRow] = field(default_factory=list)
    solver: list[MetricRow] = field(default_factory=list)  # how each run was computed: not a result, not a difference

    @property
    def labels(self) -> list[str]:
        return [r.label for r in self.runs]


def load_compared(folder: str | Path) -> tuple[Path, RunData]:
    """A run folder's data for comparison.

    Raises
    ------
    BlfrunError
        If the folder holds no run (no summary.json or no timeseries.csv), cannot be read, or its series are not
        those its summary.json records (:func:`blfrun.results.run.read_run`).
    """
    from blfrun.results.run import series_file

    folder = Path(folder)
    if not (folder / "summary.json").is_file() or not series_file(folder, "timeseries").is_file():
        hint = " (a sweep folder: compare its worst/run-NNNN folders)" if (folder / "sweep.json").is_file() else ""
        raise BlfrunError(f"{folder}: not a run folder (no summary.json and timeseries.csv){hint}")
    try:
        return folder, run_data(folder)
    except (OSError, ValueError) as e:
        raise BlfrunError(f"{folder}: cannot read the run ({type(e).__name__}: {e})") from e


def _flatten(d: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(d, dict):
        out: dict[str, Any] = {}
        for k, v in d.items():
            out.update(_flatten(v, f"{prefix}.{k}" if prefix else str(k)))
        return out
    return {prefix: d}


def _differs(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return False
    return a != b


def _delta(v: Any, base: Any) -> Any:
    """v − base for numbers and equal-length number lists; None otherwise."""
    num = (int, float)
    if isinstance(v, bool) or isinstance(base, bool):
        return None
    if isinstance(v, num) and isinstance(base, num):
        return v - base
    if isinstance(v, list) and isinstance(base, list) and len(v) == len(base):
        if all(isinstance(x, num) and not isinstance(x, bool) for x in v + base):
            return [x - y for x, y in zip(v, base, strict=True)]
    return None


def _labels(folders: Sequence[Path], names: Sequence[str]) -> list[str]:
    """Run names, or folder names where names repeat, made unique."""
    base = list(names) if len(set(names)) == len(names) else [f.name or str(f) for f in folders]
    if len(set(base)) < len(base):
        base = [str(f) for f in folders]
    if len(set(base)) < len(base):
        base = [f"{b} ({i + 1})" for i, b in enumerate(base)]
    return base


def compare(folders: Sequence[str | Path]) -> Comparison:
    """Compare run folders: scenario keys that differ, metric deltas against the first, check status changes.

    Parameters
    ----------
    folders : sequence of path
        Two or more run folders.

    Returns
    -------
    Comparison

    Raises
    ------
    BlfrunError
        If fewer than two folders are given or one holds no run.
    """
    if len(folders) < 2:
        raise BlfrunError("compare needs at least two run folders")
    loaded = [load_compared(f) for f in folders]
    names = [str(rd.summary.get("name", f.name)) for f, rd in loaded]
    runs = [
        ComparedRun(lab, f, rd) for lab, (f, rd) in zip(_labels([f for f, _ in loaded], names), loaded, strict=True)
    ]
    flat = [_flatten(r.summary.get("scenario") or {}) for r in runs]
    keys = list(dict.fromkeys(k for f in flat for k in f))
    missing = object()
    diffs = []
    for k in keys:
        vals = [f.get(k, missing) for f in flat]
        if any(_differs(v, vals[0]) for v in vals[1:]):
            diffs.append((k, ["(absent)" if v is missing else v for v in vals]))
    params = (runs[0].summary.get("theory") or {}).get("param_names")
    mkeys = list(dict.fromkeys(k for r in runs for k in (r.summary.get("metrics") or {})))
    metrics, solver = [], []
    for k in mkeys:
        vals = [(r.summary.get("metrics") or {}).get(k) for r in runs]
        row = MetricRow(k, metric_unit(k, params), vals, [_delta(v, vals[0]) for v in vals])
        (solver if k in SOLVER_FACTS else metrics).append(row)
    skeys = [k for k in dict.fromkeys(k for r in runs for k in (r.summary.get("solver") or {}))
             if k not in SOLVER_FACTS and k != "t_end"]  # fmt: skip (t_end is a result: the status says it)
    for k in skeys:
        vals = [(r.summary.get("solver") or {}).get(k) for r in runs]
        solver.append(MetricRow(k, metric_unit(k) if k != "engine" else "", vals, [_delta(v, vals[0]) for v in vals]))
    metrics.append(MetricRow("status", "", [r.summary.get("status") for r in runs], [None] * len(runs)))
    from blfrun.analysis.checks import format_value

    by_run = [{c["name"]: c for c in (r.summary.get("checks") or [])} for r in runs]
    ckeys = list(dict.fromkeys(k for b in by_run for k in b))
    checks = []
    for k in ckeys:
        cs = [b.get(k) for b in by_run]
        checks.append(CheckRow(k, [c["status"] if c else None for c in cs], [format_value(c) if c else "—" for c in cs],
                               [c.get("as_expected") if c else None for c in cs]))  # fmt: skip
    return Comparison(runs, diffs, metrics, checks, solver)


def _fmt(v: Any, width: int = 0) -> str:
    if v is None:
        return "—"
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, float):
        return "nan" if math.isnan(v) else f"{v:.4g}"
    if isinstance(v, list):
        text = "[" + ", ".join(_fmt(x) for x in v) + "]"
    else:
        text = str(v)
    return text if not width or len(text) <= width else text[: width - 1] + "…"


def _signed(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, list):
        return "[" + ", ".join(_signed(x) for x in v) + "]"
    return "0" if v == 0 else f"{v:+.3g}"


def text_table(cmp: Comparison, width: int = 28) -> str:
    """The comparison as plain-text tables (scenario differences, changed metrics with deltas, check changes)."""
    labels = cmp.labels
    lines = ["runs: " + "  ".join(f"[{i + 1}] {r.label} ({r.folder})" for i, r in enumerate(cmp.runs))]

    def table(head: list[str], rows: list[list[str]]) -> None:
        w = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(head)]
        lines.append("  ".join(h.ljust(w[i]) for i, h in enumerate(head)).rstrip())
        lines.append("  ".join("-" * x for x in w))
        lines.extend("  ".join(c.ljust(w[i]) for i, c in enumerate(r)).rstrip() for r in rows)

    cols = [f"[{i + 1}]" for i in range(len(labels))]
    lines.append("")
    if cmp.scenario:
        lines.append(f"scenario: {len(cmp.scenario)} resolved key(s) differ")
        table(["key", *cols], [[k, *(_fmt(v, width) for v in vals)] for k, vals in cmp.scenario])
    else:
        lines.append("scenario: identical resolved scenarios")
    lines.append("")
    changed = [m for m in cmp.metrics if m.changed]
    lines.append(f"metrics: {len(changed)} differ" + (" (Δ against [1])" if changed else ""))
    if changed:
        rows = []
        for m in changed:
            cells = [_fmt(m.values[0], width)]
            for v, d in zip(m.values[1:], m.delta[1:], strict=True):
                cells.append(_fmt(v, width) + (f" (Δ {_signed(d)})" if d is not None else ""))
            rows.append([m.name, m.unit, *cells])
        table(["metric", "unit", *cols], rows)
    lines.append("")
    ch = [c for c in cmp.checks if c.changed]
    lines.append(f"checks: {len(ch)} changed status" if cmp.checks else "checks: none recorded")
    if ch:
        rows = [[c.name, *(f"{s or '—'}{'' if e is None or e else ' ✗'}" for s, e in
                           zip(c.statuses, c.as_expected, strict=True))] for c in ch]  # fmt: skip
        table(["check", *cols], rows)
    if cmp.solver:  # how each run was computed, apart from what it computed
        lines.append("")
        lines.append("solver (how each run was computed; not counted as differences):")
        table(["fact", "unit", *cols], [[m.name, m.unit, *(_fmt(v, width) for v in m.values)] for m in cmp.solver])
    return "\n".join(lines) + "\n"


# --- overlaid figures ---------------------------------------------------------------------------------------


def _look(i: int) -> dict[str, Any]:
    return {"color": COLORS[i % len(COLORS)], "ls": STYLES[(i // len(COLORS)) % len(STYLES)]}


def _n(cmp: Comparison) -> int:
    return min(_axes(r.rd.data, "x").shape[1] for r in cmp.runs)


def _t_end(cmp: Comparison) -> float:
    return max(float(r.rd.data["t"].to_numpy()[-1]) for r in cmp.runs)


def fig_path(cmp: Comparison) -> Figure:
    """x of each run in the task plane (or the x₁–x₂ plane for n = 3) against its box."""
    fig, axs = _grid(1, 3.75, width=WIDTH * 0.9, sharex=False, left=0.72, right=2.0, top=0.12, bottom=0.5)
    ax = axs[0, 0]
    lo, hi = np.full(2, np.inf), np.full(2, -np.inf)  # the union of the boxes, in the task frame of each run
    boxes = []
    for i, r in enumerate(cmp.runs):
        x = _axes(r.rd.data, "x")
        box = task_box(r.summary, x.shape[1])
        boxes.append(box.box[:2].tolist())
        look = _look(i)
        _box_faces(ax, box, 0, 1, ec=look["color"], lw=1.0, ls=look["ls"])
        ax.plot(x[:, 0], x[:, 1], lw=0.9, label=r.label, **look)
        ax.plot(x[-1, 0], x[-1, 1], marker="o", ms=4, color=look["color"], ls="none")
        lo, hi = np.minimum(lo, box.lo[:2]), np.maximum(hi, box.hi[:2])
    if all(b == boxes[0] for b in boxes):
        _box_faces(ax, task_box(cmp.runs[0].summary, 2), 0, 1)
    pad = 0.06 * (hi - lo)  # as the ±1.12 k_c of one box
    ax.set_xlim(lo[0] - pad[0], hi[0] + pad[0])
    ax.set_ylim(lo[1] - pad[1], hi[1] + pad[1])
    ax.set_aspect("equal")
    ax.set_xlabel("$x_1$ (m)")
    ax.set_ylabel("$x_2$ (m)")
    legend = ax.legend(loc="upper left", bbox_to_anchor=(1.03, 1.0), frameon=False, borderaxespad=0, fontsize=8)
    _fit_width(fig, ax, legend)
    return fig


def _fit_width(fig: Figure, ax: Any, legend: Any, pad: float = 0.12) -> None:
    """Make the figure as wide as the axes and the legend to their right need (long run labels, folder paths when
    names repeat, were cut off by a fixed margin); the axes keep their place and size in inches."""
    fig.draw_without_rendering()  # lays out the equal-aspect axes and the legend
    w, h = fig.get_size_inches()
    right = max(legend.get_window_extent().x1, ax.get_window_extent().x1) / fig.dpi + pad
    pos = ax.get_position(original=True)
    left_in, width_in = pos.x0 * w, pos.width * w
    fig.set_size_inches(right, h)
    ax.set_position([left_in / right, pos.y0, width_in / right, pos.height], which="both")


def fig_errors(cmp: Comparison) -> Figure:
    """z_i of each run against its barriers k_b,i and −k_a,i (symmetric-log scale, so small z can be read)."""
    from matplotlib.ticker import FixedLocator, LogFormatterSciNotation, NullLocator

    from blfrun.output.figures import symlog_ticks

    n = _n(cmp)
    fig, axs = _grid(n, 2.3 * n + 0.5, left=0.8, gap=0.2)
    for a in range(n):
        ax = axs[a, 0]
        k_min, k_top = np.inf, 0.0
        for i, r in enumerate(cmp.runs):
            m = r.rd.merged
            t = m["t"].to_numpy()
            z, ka, kb = (m[f"{s}_{a + 1}"].to_numpy(dtype=float) for s in ("z", "k_a", "k_b"))
            look = _look(i)
            _plot(ax, t, kb, color=look["color"], lw=1.6, alpha=0.35)
            _plot(ax, t, -ka, color=look["color"], lw=1.6, alpha=0.35)
            # the baseline drawn on top; the others a little transparent, so a chattering run hides nothing
            _plot(ax, t, z, lw=0.8, label=r.label, zorder=3 if i == 0 else 2, alpha=1.0 if i == 0 else 0.75, **look)
            with np.errstate(all="ignore"):
                k = np.minimum(ka, kb)
                k_min = min(k_min, float(np.nanmin(np.where(k > 0, k, np.nan))) if np.any(k > 0) else k_min)
                k_top = max(k_top, float(np.nanmax(np.maximum(ka, kb))))
        if not np.isfinite(k_min):
            k_min = 1e-6
        k_top = max(k_top, 10 * k_min)
        linthresh = 10.0 ** np.floor(np.log10(k_min / 10))
        top = 10.0 ** np.ceil(np.log10(k_top * 1.05))
        ax.set_yscale("symlog", linthresh=linthresh, linscale=1.0)
        ax.set_ylim(-top, top)
        ax.yaxis.set_major_locator(FixedLocator(symlog_ticks(linthresh, top)))
        ax.yaxis.set_major_formatter(LogFormatterSciNotation(labelOnlyBase=False, linthresh=linthresh))
        ax.yaxis.set_minor_locator(NullLocator())
        ax.set_ylabel(f"$z_{{{a + 1}}}$ (m), sym. log")
    _legend_top(axs[0, 0], min(4, len(cmp.runs)))
    axs[-1, 0].set_xlabel("$t$ (s)")
    axs[-1, 0].set_xlim(0, _t_end(cmp))
    return fig


def fig_margins(cmp: Comparison) -> Figure:
    """The smallest margin to the box over the axes, min_i min(hi_i − x_i, x_i − lo_i) (k_c,i − |x_i| for a
    symmetric box), of each run, log scale."""
    fig, axs = _grid(1, 2.6)
    ax = axs[0, 0]
    for i, r in enumerate(cmp.runs):
        m = r.rd.merged
        x = _axes(m, "x")
        with np.errstate(all="ignore"):
            mm = np.min(task_box(r.summary, x.shape[1]).margin(x), axis=1)  # to the faces [lo, hi]
        _plot(ax, m["t"].to_numpy(), np.where(mm > 0, mm, np.nan), lw=0.9, label=r.label, **_look(i))
    ax.set_yscale("log")
    ax.set_ylabel("min margin to the box (m)")
    ax.set_xlabel("$t$ (s)")
    ax.set_xlim(0, _t_end(cmp))
    _legend_top(ax, min(4, len(cmp.runs)))
    return fig


def _per_run_series(cmp: Comparison, stem: str, ylabel: str, merged: bool) -> Figure:
    n = max(_axes(r.rd.data, stem).shape[1] for r in cmp.runs)
    fig, axs = _grid(n, 1.5 * n + 0.8, gap=0.15)
    for j in range(n):
        ax = axs[j, 0]
        spiky = False
        for i, r in enumerate(cmp.runs):
            df = r.rd.merged if merged else r.rd.data
            col = f"{stem}_{j + 1}"
            if col in df.columns:
                y = df[col].to_numpy(dtype=float)
                _plot(ax, df["t"].to_numpy(), y, lw=0.9, label=r.label, **_look(i))
                typical = float(np.nanpercentile(np.abs(y), 99)) if y.size else 0.0
                spiky |= typical > 0 and float(np.nanmax(np.abs(y))) > 10 * typical
        if spiky:  # microsecond spikes (τ near the faces) would flatten the rest
            ax.set_yscale("symlog", linthresh=_typical(cmp, stem, j, merged), linscale=2.0)
        ax.set_ylabel(ylabel.format(j=j + 1))
    _legend_top(axs[0, 0], min(4, len(cmp.runs)))
    axs[-1, 0].set_xlabel("$t$ (s)")
    axs[-1, 0].set_xlim(0, _t_end(cmp))
    return fig


def _typical(cmp: Comparison, stem: str, j: int, merged: bool) -> float:
    vals = [np.abs((r.rd.merged if merged else r.rd.data).get(f"{stem}_{j + 1}", np.zeros(1))) for r in cmp.runs]
    return max(float(np.nanpercentile(v, 99)) for v in vals) or 1.0


def fig_theta(cmp: Comparison) -> Figure:
    """θ̂_j of each run."""
    from blfrun.output.units import param_unit

    names = (cmp.runs[0].summary.get("theory") or {}).get("param_names") or []
    unit = ", ".join(sorted({param_unit(str(p)) for p in names})) or "SI"
    return _per_run_series(cmp, "theta_hat", "$\\hat\\theta_{{{j}}}$ (" + unit + ")", merged=False)


def fig_tau(cmp: Comparison) -> Figure:
    """τ_i of each run (samples and steps)."""
    return _per_run_series(cmp, "tau", "$\\tau_{{{j}}}$ (N·m)", merged=True)


FIGURES: list[tuple[str, str, Any, str]] = [
    ("path", "compare_path", fig_path, "End-effector paths x in the x₁–x₂ plane, each against its box; dot: end."),
    ("errors", "compare_errors", fig_errors, "Tracking errors z_i (lines) against each run's barriers k_b,i and "
     "−k_a,i (pale, same colour), symmetric-log scale."),
    ("margins", "compare_margins", fig_margins, "Smallest distance of x to a face of the box, log scale (samples "
     "and every integration step)."),
    ("theta", "compare_theta", fig_theta, "Parameter estimates θ̂_j."),
    ("tau", "compare_tau", fig_tau, "Joint torques τ_i (samples and steps)."),
]  # fmt: skip


def plot_compare(cmp: Comparison, name: str) -> Figure:
    """One overlaid figure of a comparison (``path``, ``errors``, ``margins``, ``theta``, ``tau``)."""
    import matplotlib

    from blfrun.output.figures import STYLE

    for key, _, fn, _ in FIGURES:
        if key == name:
            with matplotlib.rc_context(STYLE), np.errstate(all="ignore"):
                return fn(cmp)
    raise KeyError(f"no comparison figure {name!r}; figures: {', '.join(k for k, *_ in FIGURES)}")


# --- HTML ----------------------------------------------------------------------------------------------------

_CSS = """
body { font-family: Georgia, 'Times New Roman', serif; max-width: 75em; margin: 1.5em auto; padding: 0 1em;
       color: #1a1a1a; line-height: 1.4; }
h2 { border-bottom: 1px solid #ccc; margin-top: 1.6em; }
table { border-collapse: collapse; margin: 0.6em 0; font-size: 0.9em; }
th, td { border: 1px solid #d4d4d0; padding: 0.2em 0.5em; text-align: left; vertical-align: top; }
th { background: #efefeb; } td.num { font-family: 'DejaVu Sans Mono', Menlo, monospace; font-size: 0.85em;
  text-align: right; white-space: nowrap; }
tr.changed td:first-child { background: #fff6d6; font-weight: bold; }
td.val { font-family: 'DejaVu Sans Mono', Menlo, monospace; font-size: 0.85em; max-width: 28em;
  overflow-wrap: anywhere; }
.passed { background: #dff2e1; } .failed { background: #f9d9d6; }
.not-applicable { background: #ececec; } .not-evaluated { background: #fbe9c6; }
.small { font-size: 0.85em; color: #444; }
figure { margin: 1em 0; } figure img { max-width: 100%; border: 1px solid #e2e2dd; }
figcaption { font-size: 0.92em; color: #333; }
"""


def _e(x: Any) -> str:
    return escape(str(x), quote=True)


def _html(cmp: Comparison, figures: list[tuple[str, str]], out_dir: Path) -> str:
    def rel(p: Path) -> str:
        import os

        return Path(os.path.relpath(p.resolve(), out_dir.resolve())).as_posix()

    head = "".join(f"<th>[{i + 1}] {_e(r.label)}</th>" for i, r in enumerate(cmp.runs))
    runs = "".join(
        f'<tr><td>[{i + 1}]</td><td>{_e(r.label)}</td><td><code>{_e(r.folder)}</code></td>'
        f"<td>{_e(r.summary.get('status'))}</td><td>{_e(r.summary.get('message', ''))}</td>"
        + (f'<td><a href="{_e(rel(r.folder / "report.html"))}">report</a></td>' if (r.folder / "report.html").is_file()
           else "<td>—</td>") + "</tr>"
        for i, r in enumerate(cmp.runs)
    )  # fmt: skip
    body = [
        f"<h1>Comparison of {len(cmp.runs)} runs</h1>",
        "<table><tr><th></th><th>run</th><th>folder</th><th>status</th><th>message</th><th>report</th></tr>"
        f"{runs}</table>",
        '<h2 id="scenario">Scenario differences</h2>',
    ]
    if cmp.scenario:
        rows = "".join(
            f"<tr><td><code>{_e(k)}</code></td>"
            + "".join(f'<td class="val">{_e(_fmt(v, 160))}</td>' for v in vals)
            + "</tr>"
            for k, vals in cmp.scenario
        )
        body.append(f'<p class="small">The resolved scenario keys whose values differ ({len(cmp.scenario)}).</p>'
                    f"<table><tr><th>key</th>{head}</tr>{rows}</table>")  # fmt: skip
    else:
        body.append("<p>The resolved scenarios are identical.</p>")
    body.append('<h2 id="checks">Checks</h2>')
    if cmp.checks:
        rows = []
        for c in cmp.checks:
            cells = "".join(f'<td class="{_e(s or "")}">{_e(s or "—")} <span class="small">{_e(v)}</span>'
                            f"{'' if e is None or e else ' ✗ not as expected'}</td>"
                            for s, v, e in zip(c.statuses, c.values, c.as_expected, strict=True))  # fmt: skip
            cls = ' class="changed"' if c.changed else ""
            rows.append(f"<tr{cls}><td><code>{_e(c.name)}</code></td>{cells}</tr>")
        n_changed = sum(c.changed for c in cmp.checks)
        body.append(f'<p class="small">Status and value per run; {n_changed} check(s) change status or '
                    "expectation (highlighted rows).</p>"
                    f"<table><tr><th>check</th>{head}</tr>{''.join(rows)}</table>")  # fmt: skip
    else:
        body.append("<p>No checks recorded in these folders.</p>")
    body.append('<h2 id="metrics">Metrics</h2>')
    rows = []
    for m in cmp.metrics:
        cells = [f'<td class="num">{_e(_fmt(m.values[0]))}</td>']
        for v, d in zip(m.values[1:], m.delta[1:], strict=True):
            dd = f'<br/><span class="small">Δ {_e(_signed(d))}</span>' if d is not None and m.changed else ""
            cells.append(f'<td class="num">{_e(_fmt(v))}{dd}</td>')
        cls = ' class="changed"' if m.changed else ""
        rows.append(f"<tr{cls}><td><code>{_e(m.name)}</code></td><td>{_e(m.unit)}</td>{''.join(cells)}</tr>")
    n_diff = sum(m.changed for m in cmp.metrics)
    body.append(f'<p class="small">{n_diff} of {len(cmp.metrics)} metrics differ (highlighted rows); Δ: the run\'s '
                "value minus run [1]'s.</p>"
                f"<table><tr><th>metric</th><th>unit</th>{head}</tr>{''.join(rows)}</table>")  # fmt: skip
    if cmp.solver:
        rows = [f"<tr><td><code>{_e(m.name)}</code></td><td>{_e(m.unit)}</td>"
                + "".join(f'<td class="num">{_e(_fmt(v))}</td>' for v in m.values) + "</tr>" for m in cmp.solver]
        body.append('<h3 id="solver">Solver</h3><p class="small">How each run was computed (times, evaluations, '
                    "steps): facts about the computation, not results, so not counted among the metrics that "
                    f"differ.</p><table><tr><th>fact</th><th>unit</th>{head}</tr>{''.join(rows)}</table>")  # fmt: skip
    body.append('<h2 id="figures">Figures</h2>')
    legend = ", ".join(f"[{i + 1}] {r.label}: {COLOR_NAMES[i % len(COLORS)]}" for i, r in enumerate(cmp.runs))
    body.append(f'<p class="small">One colour per run ({_e(legend)}).</p>')
    for file, caption in figures:
        body.append(
            f'<figure><img src="{_e(file)}" alt="{_e(caption)}"/><figcaption>{_e(caption)}</figcaption></figure>'
        )
    return (
        "<!DOCTYPE html>\n"
        '<html lang="en" xmlns="http://www.w3.org/1999/xhtml">\n<head>\n<meta charset="utf-8"/>\n'
        f"<title>blfrun compare — {_e(' vs '.join(cmp.labels))}</title>\n<style>{_CSS}</style>\n</head>\n<body>\n"
        + "\n".join(body)
        + "\n</body>\n</html>\n"
    )


def default_compare_dir(cmp: Comparison, root: Path = Path("reports") / "compare") -> Path:
    """``reports/compare/<label 1>-vs-<label 2>…`` (each label reduced to a harmless path component)."""
    from blfrun.core.files import safe_name

    return Path(root) / "-vs-".join(safe_name(lab) for lab in cmp.labels)


COMPARE_MARKER = ".blfrun-compare.json"  # what a comparison folder holds: its entries (what a rewrite replaces)


def _guard_compare_dir(out_dir: Path) -> None:
    """Refuse a destination that is not a new or empty folder or an earlier comparison holding only its files."""
    import json

    if not os.path.lexists(out_dir):
        return
    if not out_dir.is_dir():
        raise BlfrunError(f"{out_dir} exists and is not a folder; choose another --out")
    present = {p.name for p in out_dir.iterdir()}
    if not present:
        return
    marker = out_dir / COMPARE_MARKER
    if not marker.is_file():
        raise BlfrunError(f"{out_dir} is not empty and holds no blfrun comparison ({COMPARE_MARKER}); choose "
                          "another folder with --out")  # fmt: skip
    try:
        entries = set(json.loads(read_input_text(marker, "comparison manifest"))["entries"])
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise BlfrunError(f"{marker}: not a comparison manifest ({e}); choose another folder with --out") from None
    foreign = sorted(present - entries - {COMPARE_MARKER})
    if foreign:
        raise BlfrunError(f"{out_dir} holds files blfrun did not write ({', '.join(foreign[:3])}); move them away "
                          "or choose another folder with --out")  # fmt: skip


def write_compare(cmp: Comparison, out_dir: str | Path, figure_formats: Sequence[str] = ("png",)) -> Path:
    """Write ``compare.html`` and ``figures/compare_*`` into ``out_dir``; return the page.

    The folder is assembled under a temporary sibling and swapped into place whole under a
    :class:`~blfrun.core.files.FolderLock` (as a run folder is), with a manifest ``.blfrun-compare.json``. Only a new or
    empty folder, or an earlier comparison holding nothing but its own files, is written (a run folder never).

    Parameters
    ----------
    cmp : Comparison
    out_dir : path
        Folder of the page (a symbolic link: the folder it points to).
    figure_formats : sequence of str
        Any of png, svg, pdf (the page shows PNG, else SVG).

    Raises
    ------
    BlfrunError
        The destination is refused (nothing written), or cannot be written (the previous contents are kept).
    """
    import shutil

    formats = check_formats(figure_formats)
    target = resolve_link(Path(out_dir))
    try:
        _guard_compare_dir(target)  # before anything is created
        target.parent.mkdir(parents=True, exist_ok=True)
        with FolderLock(target):
            _guard_compare_dir(target)  # again under the lock: nobody changed it meanwhile
            recover_folder(target)
            tmp = make_sibling_dir(target)
            try:
                fig_dir = tmp / "figures"
                fig_dir.mkdir()
                shown = []
                for name, stem, _, caption in FIGURES:
                    paths = save_figure(plot_compare(cmp, name), fig_dir / stem, formats)
                    main = next((p for p in paths if p.suffix in (".png", ".svg")), paths[0])
                    shown.append((f"figures/{main.name}", caption))
                atomic_write_text(tmp / COMPARE_FILE, _html(cmp, shown, target))
                entries = sorted(p.name for p in tmp.iterdir() if p.name != TMP_MARKER)
                atomic_write_json(tmp / COMPARE_MARKER, {"format": 1, "entries": entries})
                replace_folder(tmp, target)
            except BaseException:
                shutil.rmtree(tmp, ignore_errors=True)
                raise
    except OSError as e:  # an unwritable or full place, a file where a folder is needed: bad input, one line
        raise BlfrunError(f"cannot write the comparison {out_dir}: {e.strerror or e}; nothing was changed") from None
    return Path(out_dir) / COMPARE_FILE
