"""Rich display in notebooks: the compact HTML summaries behind ``Run._repr_html_`` and ``SweepResult._repr_html_``.

The summaries are small, self-contained HTML fragments (inline styles only, every text escaped): the status, the
verdict, the checks table and a few key metrics with their units for a run; the outcome counts, the checks verdict
and the folder for a sweep. They read a run through ``Run.summary(judgement)`` (the content of summary.json), so
the same function shows a run in memory and one read back from its folder (:func:`folder_html`).
"""

from __future__ import annotations

from html import escape
from pathlib import Path
from typing import Any

from blfrun.output.units import metric_unit

__all__ = ["run_html", "summary_html", "folder_html", "sweep_html", "KEY_METRICS"]

KEY_METRICS = ("min_constraint_margin", "max_abs_xi", "max_abs_z", "tracking_error_final", "V2_max", "max_abs_tau",
               "wall_time_s")  # fmt: skip
_GOOD, _BAD, _NA, _NE = "#dff2e1", "#f9d9d6", "#ececec", "#fbe9c6"
_CELL = "border:1px solid #d4d4d0;padding:1px 6px;text-align:left"


def _e(x: Any) -> str:
    return escape(str(x), quote=True)


def _num(v: Any) -> str:
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list):
        return "[" + ", ".join(_num(x) for x in v) + "]"
    return "—" if v is None else str(v)


def _badge(text: str, good: bool) -> str:
    return (f'<span style="background:{_GOOD if good else _BAD};padding:0 6px;border-radius:6px;'
            f'font-weight:bold">{_e(text)}</span>')  # fmt: skip


def _table(head: tuple[str, ...], rows: list[list[tuple[str, str]]]) -> str:
    """Rows of (cell text, background colour or "")."""
    out = ['<table style="border-collapse:collapse;font-size:0.85em;margin:4px 0">', "<tr>"]
    out += [f'<th style="{_CELL};background:#efefeb">{_e(h)}</th>' for h in head]
    out.append("</tr>")
    for r in rows:
        cells = "".join(f'<td style="{_CELL}{";background:" + bg if bg else ""}">{_e(t)}</td>' for t, bg in r)
        out.append(f"<tr>{cells}</tr>")
    out.append("</table>")
    return "".join(out)


def summary_html(summary: dict) -> str:
    """The compact HTML summary of a run from its summary (summary.json's content)."""
    from blfrun.analysis.checks import format_limit, format_value, headline

    name = summary.get("name", "run")
    status = summary.get("status", "?")
    expected_status = ((summary.get("scenario") or {}).get("checks") or {}).get("expect_status", "ok")
    checks = summary.get("checks")
    parts = [f"<div><b>blfrun run <code>{_e(name)}</code></b>: {_badge(status, status == expected_status)} "
             f"— {_e(summary.get('message', ''))}"]  # fmt: skip
    if checks is None:
        why = summary.get("checks_error") or "not evaluated (blfrun.check(run) evaluates them)"
        parts.append(f"<br/>checks: {_e(why)}")
    else:
        bad = [c["name"] for c in checks if c.get("required", True) and not c.get("as_expected")]
        verdict = headline(checks)
        parts.append(f"<br/>checks: {_badge(verdict, not bad)}")
        colour = {"passed": _GOOD, "failed": _BAD, "not-applicable": _NA, "not-evaluated": _NE}
        rows = [[(c["name"], ""), (c["status"], colour.get(c["status"], "")), (format_value(c), ""),
                 (format_limit(c), ""), (("✓ " if c.get("as_expected") else "✗ ") + str(c.get("expected", "")),
                                         _GOOD if c.get("as_expected") else _BAD)] for c in checks]  # fmt: skip
        parts.append(_table(("check", "status", "value", "limit", "as expected"), rows))
    metrics = summary.get("metrics") or {}
    params = (summary.get("theory") or {}).get("param_names")
    rows = [[(k, ""), (_num(metrics[k]), ""), (metric_unit(k, params), "")] for k in KEY_METRICS if k in metrics]
    if rows:
        parts.append(_table(("metric", "value", "unit"), rows))
    parts.append("</div>")
    return "".join(parts)


def run_html(run: Any, judgement: Any = None) -> str:
    """The compact HTML summary of a :class:`~blfrun.results.run.Run` (``Run._repr_html_``) with its judgement: the one
    given, else the run is judged for the display (:func:`blfrun.analysis.checks.judge`, ~15 ms; the run is frozen, so
    there is nowhere to keep an earlier one)."""
    if judgement is None:
        from blfrun.analysis.checks import judge

        judgement = judge(run)
    return summary_html(run.summary(judgement))


def folder_html(run_dir: str | Path) -> str:
    """The compact HTML summary of a run folder: its summary.json, below a warning when its series files are not
    those summary.json records or cannot be verified (:func:`blfrun.results.run.run_integrity`), since the checks shown
    are the recorded ones."""
    from blfrun.core.errors import BlfrunError
    from blfrun.results.run import read_summary, run_integrity

    summary = read_summary(Path(run_dir))
    try:
        note = run_integrity(Path(run_dir), summary)
    except BlfrunError as e:
        note = f"refused: {e} (the checks below are those summary.json records)"
    warning = "" if note is None else f"<div>files: {_badge(note, False)}</div>"
    return warning + summary_html(summary)


def sweep_html(result: Any) -> str:
    """The compact HTML summary of a :class:`~blfrun.app.sweep.result.SweepResult` (``SweepResult._repr_html_``)."""
    df = result.table
    name = result.sweep.name
    parts = [f"<div><b>blfrun sweep <code>{_e(name)}</code></b>: {len(result.runs)} runs "
             f"({result.outcome.executed} executed now, {result.skipped} resumed) in "
             f"<code>{_e(result.out_dir)}</code>"]  # fmt: skip
    if result.outcome.interrupted:
        parts.append(" — " + _badge("interrupted", False))
    if not df.empty and "status" in df.columns:
        counts = df["status"].value_counts()
        rows = [[(str(s), _GOOD if s == "ok" else _BAD), (str(int(n)), "")] for s, n in counts.items()]
        parts.append(_table(("status", "runs"), rows))
    if "checks_as_expected" in df.columns:
        n_exp = int((df["checks_as_expected"].astype(str) == "True").sum())
        parts.append(f"checks: {_badge(f'{n_exp} of {len(df)} runs as expected', n_exp == len(df))}")
    if result.report is not None:
        parts.append(f"<br/>report: <code>{_e(result.report)}</code>")
    parts.append("</div>")
    return "".join(parts)
