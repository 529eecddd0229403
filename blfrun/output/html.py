"""The report page: one offline ``report.html`` (no scripts, no external resources) beside ``figures/*.png``.

The page is well-formed XHTML-compatible HTML (every element closed, every text escaped), so both
:mod:`html.parser` and an XML parser read it. It shows the run's status and verdict, the checks table with
colours, Theorem 1's constants, the figures, the metrics, the solver statistics, the provenance and the resolved
scenario (as TOML).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Sequence
from html import escape
from typing import Any

from blfrun.analysis.checks.formatting import format_counts
from blfrun.analysis.checks.verdict import headline
from blfrun.output.figures import FigureInfo

__all__ = ["render_html", "to_toml", "metrics_table"]

CSS = """
body { font-family: Georgia, 'Times New Roman', serif; max-width: 70em; margin: 1.5em auto; padding: 0 1em;
       color: #1a1a1a; line-height: 1.4; }
h1 { font-size: 1.7em; margin-bottom: 0.2em; } h2 { border-bottom: 1px solid #ccc; margin-top: 1.8em; }
code, pre, td.num { font-family: 'DejaVu Sans Mono', Menlo, Consolas, monospace; font-size: 0.88em; }
pre { background: #f6f6f4; padding: 0.8em; overflow-x: auto; border: 1px solid #e2e2dd; }
table { border-collapse: collapse; margin: 0.6em 0; font-size: 0.92em; }
th, td { border: 1px solid #d4d4d0; padding: 0.25em 0.5em; vertical-align: top; text-align: left; }
th { background: #efefeb; } td.num { text-align: right; white-space: nowrap; }
.passed { background: #dff2e1; } .failed { background: #f9d9d6; }
.not-applicable { background: #ececec; } .not-evaluated { background: #fbe9c6; }
.badge { display: inline-block; padding: 0.1em 0.6em; border-radius: 0.6em; font-weight: bold; }
.ok { background: #dff2e1; } .bad { background: #f9d9d6; }
tr.unexpected td { border: 2px solid #b00020; } td.small, span.small { font-size: 0.85em; color: #444; }
figure { margin: 1.2em 0; } figure img { max-width: 100%; border: 1px solid #e2e2dd; }
figcaption { font-size: 0.92em; color: #333; margin-top: 0.3em; } nav a { margin-right: 1em; }
"""


def _e(x: Any) -> str:
    return escape(str(x), quote=True)


def _num(v: Any) -> str:
    if v is None:
        return "—"
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, float):
        return "NaN" if math.isnan(v) else f"{v:.6g}"
    if isinstance(v, list):
        return "[" + ", ".join(_num(x) for x in v) + "]"
    return str(v)


def _table(head: Sequence[str], rows: Iterable[Sequence[str]], cls: str = "") -> str:
    """A table from already-escaped cell HTML."""
    out = [
        f'<table class="{cls}">' if cls else "<table>",
        "<tr>" + "".join(f"<th>{_e(h)}</th>" for h in head) + "</tr>",
    ]
    for r in rows:
        out.append("<tr>" + "".join(r) + "</tr>")
    out.append("</table>")
    return "\n".join(out)


def _kv_table(items: Iterable[tuple[str, Any]]) -> str:
    return _table(
        ("quantity", "value"), ([f"<td>{_e(k)}</td>", f'<td class="num">{_e(_num(v))}</td>'] for k, v in items)
    )


def _unit_table(items: Iterable[tuple[str, Any, str]]) -> str:
    """A quantity / value / unit table (SI units; "–" for a dimensionless quantity)."""
    return _table(("quantity", "value", "unit"), ([f"<td>{_e(k)}</td>", f'<td class="num">{_e(_num(v))}</td>',
                                                  f"<td>{_e(u)}</td>"] for k, v, u in items))  # fmt: skip


def metrics_table(metrics: dict, param_names: list[str] | None = None) -> str:
    """The metrics (or solver statistics) with their units."""
    from blfrun.output.units import metric_unit

    return _unit_table((k, v, metric_unit(k, param_names)) for k, v in metrics.items())


def _checks_table(checks: list[dict]) -> str:
    from blfrun.analysis.checks import format_limit, format_value

    rows = []
    for c in checks:
        st = c["status"]
        ok = c.get("as_expected")
        mark = "✓" if ok else "✗"
        note = c.get("reason") or ""
        detail = c.get("detail") or ""
        req = "" if c.get("required", True) else " (not required)"
        tr_cls = "" if ok or not c.get("required", True) else "unexpected"
        rows.append((tr_cls, [
            f'<td><code>{_e(c["name"])}</code><br/><span class="small">{_e(c.get("title", ""))}</span></td>',
            f'<td class="{_e(st)}">{_e(st)}</td>',
            f'<td class="num">{_e(format_value(c))}</td>',
            f'<td class="num">{_e(format_limit(c))}</td>',
            f'<td class="small">{_e(c.get("where") or "")}</td>',
            f'<td class="{"passed" if ok else "failed"}">{mark} {_e(c.get("expected") or "")}{_e(req)}</td>',
            f'<td class="small">{_e(note)}{"<br/>" if note and detail else ""}{_e(detail)}</td>',
        ]))  # fmt: skip
    head = ("check", "status", "value", "limit", "worst case: where / when", "as expected", "reason · how computed")
    out = ["<table>", "<tr>" + "".join(f"<th>{_e(h)}</th>" for h in head) + "</tr>"]
    for cls, cells in rows:
        out.append((f'<tr class="{cls}">' if cls else "<tr>") + "".join(cells) + "</tr>")
    out.append("</table>")
    return "\n".join(out)


def _theory_section(th: dict) -> str:
    if not th:
        return "<p>No Theorem 1 constants (run folder written before checks existed).</p>"
    box = th.get("box", {})
    kl = th.get("k_limits", {})
    env = kl.get("scenario", {})
    items: list[tuple[str, Any, str]] = [
        ("Theorem 1 applies", th.get("applicable"), ""),
        ("μ of (35)", th.get("mu"), "1/s"),
        ("  active term", (th.get("mu_terms") or {}).get("active"), ""),
        ("  2κ_z,i", (th.get("mu_terms") or {}).get("2*kappa_z"), "1/s"),
        ("  2λ_min(K_v − ½I)/λ_max(M_x)", (th.get("mu_terms") or {}).get("2*lambda_min(K_v-I/2)/lambda_max(M_x)"),
         "1/s"),
        ("  σ/λ_max(Γ⁻¹)", (th.get("mu_terms") or {}).get("sigma/lambda_max(Gamma^-1)"), "1/s"),
        ("c = (σ/2)‖θ‖² (true θ)", th.get("c"), "V₂/s ¹"),
        ("c/μ", th.get("c_over_mu"), "V₂ ¹"),
        ("V_2(0) of (28)", th.get("V2_0"), "V₂ ¹"),
        ("λ_max(M_x) over the box", th.get("lambda_max_Mx"), "kg"),
        ("bound factor sqrt(1 − e^{−2(V_2(0)+c/μ)})", th.get("bound_factor"), "–"),
        ("smallest singular value of J over the box", box.get("sigma_min_J"), "m/rad"),
        ("a-priori min k_a per axis", env.get("min_k_a"), "m"),
        ("a-priori min k_b per axis", env.get("min_k_b"), "m"),
        ("worst-case min k under ‖f_e‖ ≤ F_e", (kl.get("worst_case_F_e") or {}).get("min_k"), "m"),
        ("admittance ‖h‖₁ per axis", kl.get("l1_gain"), "m/N"),
        ("Remark 1: feasible fraction of the box", (th.get("remark_1") or {}).get("fraction"), "–"),
    ]  # fmt: skip
    parts = [_unit_table(items), f'<p class="small">{_e(V2_UNIT_NOTE)}</p>']
    if th.get("missing"):
        parts.append("<p>Missing hypotheses of Theorem 1:</p><ul>" + "".join(f"<li>{_e(m)}</li>" for m in th["missing"])
                     + "</ul>")  # fmt: skip
    grid_max, where = _e(_num(box.get("lambda_max_Mx_grid"))), _e(_num(box.get("argmax_Mx_x")))
    parts.append(f'<p class="small">λ_max(M_x) and σ(J): {_e(box.get("method", ""))}; grid maximum of λ_max(M_x) '
                 f"{grid_max} kg; maximum at x = {where} m.</p>")  # fmt: skip
    return "\n".join(parts)


V2_UNIT_NOTE = ("¹ V₂ of (28) = V₁ + ½vᵀM_x v + ½θ̃ᵀΓ⁻¹θ̃ adds the dimensionless barrier term V₁ to an energy "
                "in J and a term in the units of θ̃ and Γ; its values, from SI inputs, are in that sum's unit, "
                "written V₂ (c of (35) in V₂ per second).")


def to_toml(data: dict, prefix: str = "") -> str:
    """A resolved scenario (nested dicts of plain values) as TOML text; null values become comments."""
    lines: list[str] = []
    tables: list[tuple[str, dict]] = []
    for k, v in data.items():
        key = k if k.replace("_", "").replace("-", "").isalnum() else json.dumps(k)
        if isinstance(v, dict):
            tables.append((f"{prefix}{key}", v))
        elif v is None:
            lines.append(f"# {key} = (default: none)")
        else:
            lines.append(f"{key} = {_toml_value(v)}")
    out = "\n".join(lines)
    for name, sub in tables:
        body = to_toml(sub, prefix=f"{name}.")
        out += f"\n\n[{name}]\n{body}" if body.strip() else f"\n\n[{name}]"
    return out.strip("\n")


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return (
            repr(v) if not (isinstance(v, float) and (math.isinf(v) or math.isnan(v))) else ("inf" if v > 0 else "nan")
        )
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + " }"
    return json.dumps(str(v))


def _figure(f: FigureInfo) -> str:
    """A figure with its caption; the image shown is PNG (else SVG), the other formats are linked."""
    img = (f'<img src="{_e(f.file)}" alt="{_e(f.title)}"/>' if f.file.endswith((".png", ".svg"))
           else f'<a href="{_e(f.file)}">{_e(f.title)} ({_e(f.file.rsplit(".", 1)[-1].upper())})</a>')  # fmt: skip
    others = [x for x in f.files if x != f.file]
    links = (
        ""
        if not others
        else " " + " · ".join(f'<a href="{_e(x)}">{_e(x.rsplit(".", 1)[-1].upper())}</a>' for x in others)
    )
    return f"<figure>{img}<figcaption><b>{_e(f.title)}.</b> {_e(f.caption)}{links}</figcaption></figure>"


def frame_note(summary: dict) -> str:
    """The report's statement of the coordinate frame of every position it shows (docs/report.md, "Coordinate
    frame"); empty when the summary says nothing of the task."""
    from blfrun.scenario.frame import TaskFrame

    frame = TaskFrame.of_summary(summary)
    if frame is None:
        return ""
    centre = "" if frame.symmetric else (
        f" The closed loop works about the box centre c = {_num(frame.centre.tolist())} m (the paper's box ±k_c, "
        f"k_c = {_num(frame.k_c.tolist())} m); k_d and the bounds of |x̄_r| in the theory are sizes about c.")
    return (f'<p id="frame" class="small">Coordinate frame: {_e(frame.describe())}. Every position of this report '
            f"— x, x_d, x_r, x̄_r, x(0), the figures, the checks — and of timeseries/steps is in this frame."
            f"{_e(centre)}</p>")  # fmt: skip


def render_html(summary: dict, checks: list[dict], figures: list[FigureInfo], animation: str | None = None) -> str:
    """The report page of one run.

    Parameters
    ----------
    summary : dict
        The run's summary.json.
    checks : list of dict
        The checks (``summary["checks"]``, or re-evaluated for an older folder).
    figures : list of FigureInfo
    animation : str, optional
        Relative path of the GIF, if one was written.
    """
    name = summary.get("name", "run")
    status = summary.get("status", "?")
    required = [c for c in checks if c.get("required", True)]
    bad = [c["name"] for c in required if not c.get("as_expected")]
    verdict = headline(checks)
    prov = summary.get("provenance") or {}
    solver = summary.get("solver") or {}
    metrics = summary.get("metrics") or {}
    sc = summary.get("scenario") or {}
    ev = summary.get("event")
    exp_status = (sc.get("checks") or {}).get("expect_status", "ok")
    body: list[str] = [
        f"<h1>{_e(name)}</h1>",
        f"<p>{_e(sc.get('description', ''))}</p>" if sc.get("description") else "",
        f'<p><span class="badge {"ok" if not bad else "bad"}">{_e(verdict)}</span> — checks: '
        f"{_e(format_counts(checks))}; {len(required)} required</p>",
        f'<p>Run status: <span class="badge {"ok" if status == exp_status else "bad"}">{_e(status)}</span> '
        f"(expected: {_e(exp_status)}) — {_e(summary.get('message', ''))}</p>",
        '<nav><a href="#checks">checks</a><a href="#theory">Theorem 1 constants</a><a href="#figures">figures</a>'
        + ('<a href="#animation">animation</a>' if animation else "")
        + '<a href="#metrics">metrics</a><a href="#provenance">provenance</a><a href="#scenario">scenario</a></nav>',
    ]
    body.append(frame_note(summary))
    if summary.get("checks_error"):
        body.append(f'<p class="badge bad">The checks could not be evaluated: {_e(summary["checks_error"])}</p>')
    if ev:
        body.append(f"<p>Stopped early: {_e(ev.get('kind'))} on axis {_e(ev.get('coordinate'))} at "
                    f"t = {_e(_num(ev.get('time')))} s.</p>")  # fmt: skip
    legend = ("Green: passed, red: failed, grey: not applicable (the reason names the missing hypothesis), amber: "
              "not evaluated (the run could not be judged: the reason says why). "
              "A red-bordered row is a required check whose outcome is not the expected one.")  # fmt: skip
    body += ['<h2 id="checks">Checks</h2>', _checks_table(checks), f'<p class="small">{legend}</p>']
    body += ['<h2 id="theory">Theorem 1 constants</h2>', _theory_section(summary.get("theory") or {})]
    body.append('<h2 id="figures">Figures</h2>')
    for f in figures:
        body.append(_figure(f))
    if animation:
        body += ['<h2 id="animation">Animation</h2>',
                 f'<figure><img src="{_e(animation)}" alt="animation of the arm"/><figcaption>The arm in the box: '
                 "end-effector x (black), reference x_r (red), desired x_d (blue), force f_e (green arrow)."
                 "</figcaption></figure>"]  # fmt: skip
    params = (summary.get("theory") or {}).get("param_names")
    body += ['<h2 id="metrics">Metrics</h2>', metrics_table(dict(sorted(metrics.items())), params),
             "<h3>Solver</h3>", metrics_table(solver),
             '<h2 id="provenance">Provenance</h2>', _kv_table(prov.items()),
             '<h2 id="scenario">Resolved scenario</h2>', f"<pre>{_e(to_toml(sc))}</pre>"]  # fmt: skip
    return (
        "<!DOCTYPE html>\n"
        '<html lang="en" xmlns="http://www.w3.org/1999/xhtml">\n<head>\n<meta charset="utf-8"/>\n'
        f"<title>blfrun report — {_e(name)}</title>\n<style>{CSS}</style>\n</head>\n<body>\n"
        + "\n".join(b for b in body if b)
        + "\n</body>\n</html>\n"
    )
