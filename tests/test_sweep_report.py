"""The sweep report and the ``blfrun sweep`` command: well-formed HTML, every linked file there, the map of x(0)."""

from __future__ import annotations

import json
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import pandas as pd
import pytest
from helpers import BLFRUN
from sweep_helpers import HEADER, write_sweep

from blfrun.app.sweep import run_sweep
from blfrun.app.sweep.executors import LocalExecutor
from blfrun.app.sweep.report import worst_runs, worst_runs_why
from blfrun.app.sweep.runner import plan
from blfrun.app.sweep.spec import load_sweep
from blfrun.app.sweep.store import ResultStore
from blfrun.core.errors import ScenarioError
from blfrun.results.run import run_integrity

MAP = """
initial.x = [0.0, 0.0]
[grid]
controller.barrier = ["time-varying", "constant"]
"initial.x[0]" = { linspace = [-0.12, 0.135, 3], name = "x0_1" }
"initial.x[1]" = { linspace = [-0.1, 0.0, 2], name = "x0_2" }
"""


class _Links(HTMLParser):
    VOID = {"meta", "img", "br", "hr", "link", "input", "wbr"}

    def __init__(self) -> None:
        super().__init__()
        self.stack: list[str] = []
        self.links: list[str] = []
        self.errors: list[str] = []

    def handle_starttag(self, tag, attrs):
        if tag not in self.VOID:
            self.stack.append(tag)
        self.links += [v for k, v in attrs if k in ("href", "src") and v]

    def handle_endtag(self, tag):
        if not self.stack or self.stack.pop() != tag:
            self.errors.append(f"unbalanced </{tag}>")


@pytest.mark.slow
def test_report_is_well_formed_links_exist_and_draws_the_map(tmp_path):
    header = HEADER.replace("checks = false", "checks = true")
    path = write_sweep(tmp_path, MAP, "map", top='unset = ["initial.q"]\nworst = 2', header=header)
    res = run_sweep(path, tmp_path / "out", "local", workers=2, progress=False)
    html = res.report.read_text()
    parser = _Links()
    parser.feed(html)
    assert parser.errors == [] and parser.stack == []
    for link in parser.links:
        assert (res.out_dir / link).is_file(), link
    figures = {p.name for p in (res.out_dir / "figures").glob("*.png")}
    assert {"x0_map.png", "checks_grid.png", "metrics_vs_controller.barrier.png"} <= figures
    assert "metrics_vs_x0_1.png" not in figures  # x(0) is drawn as the map
    worst = [p for p in (res.out_dir / "worst").iterdir() if p.is_dir()]
    assert len(worst) == 2 and all((p / "summary.json").is_file() for p in worst)
    assert any(link.startswith("worst/") for link in parser.links)
    # a worst run whose files are not those its summary records is published again, not kept
    (worst[0] / "steps.csv").unlink()
    run_sweep(path, tmp_path / "out", "serial", progress=False)
    assert run_integrity(worst[0]) is None and (worst[0] / "steps.csv").is_file()
    # the constant barrier admits only starts near x_d(0) = (0.14, 0): (0.135, 0) here
    df = pd.read_csv(res.out_dir / "results.csv")
    const = df[df["controller.barrier"] == "constant"].set_index(["x0_1", "x0_2"])["status"]
    assert const[(0.135, 0.0)] == "ok" and (const.drop((0.135, 0.0)) == "infeasible-start").all()
    assert (df[df["controller.barrier"] == "time-varying"]["status"] == "ok").all()


def test_worst_runs_take_one_of_each_status_first():
    df = pd.DataFrame({
        "run": range(6),
        "status": ["ok", "ok", "barrier-crossed", "infeasible-start", "barrier-crossed", "ok"],
        "min_constraint_margin_1": [0.01, 0.001, 1e-15, 0.1, 2e-15, 0.02],
        "checks_as_expected": [True, True, False, False, False, False],
    })  # fmt: skip
    assert worst_runs(df, 3) == [2, 3, 5]  # crossed, infeasible, then the ok run whose checks are not as expected
    assert worst_runs(df, 5) == [2, 3, 5, 4, 1]
    assert worst_runs(df, 0) == []
    why = dict(worst_runs_why(df, 6))  # every pick says why it is there: an ok run is not a failure
    assert "status barrier-crossed" in why[2] and "margin to the box" in why[2]
    assert why[5].startswith("worst ok run") and "checks not as expected" in why[5]
    assert "not a failure" in why[0] and "not a failure" not in why[5]


def _vector_sweep():
    """The table of ``--grid controller.sigma=0,0.01,0.05 --grid 'force.amplitude=[8,0],[16,0]'`` (results.csv's
    columns: a vector axis as one column per component), with metrics of which some are the same in every run."""
    from blfrun.app.sweep.spec import Axis

    rows = [{"run": i, "controller.sigma": s, "force.amplitude_1": a, "force.amplitude_2": 0, "status": "ok",
             "min_constraint_margin_1": 0.0077 + 1e-5 * i, "max_abs_xi_1": 0.4828, "V2_max": 2.331, "t_end": 5.0,
             "wall_time_s": 0.03, "check:run-status": "passed",
             "check:theorem-1-i": "passed" if s else "not-applicable"}
            for i, (s, a) in enumerate((s, a) for s in (0.0, 0.01, 0.05) for a in (8, 16))]  # fmt: skip
    axes = [Axis("controller.sigma", "controller.sigma", (0.0, 0.01, 0.05), "grid"),
            Axis("force.amplitude", "force.amplitude", ([8, 0], [16, 0]), "grid")]  # fmt: skip
    return pd.DataFrame(rows), axes


def test_a_vector_axis_is_one_parameter_not_one_per_component():
    from blfrun.app.sweep import report as sr

    df, axes = _vector_sweep()
    df = sr._with_vector_axes(df, axes)
    params = sr._params(axes, df)
    assert [c for c, _ in params] == ["controller.sigma", "force.amplitude"]  # not amplitude_1 and amplitude_2
    assert df["force.amplitude"].tolist()[:2] == ["[8, 0]", "[16, 0]"]


def test_checks_grid_has_one_run_status_column(tmp_path, monkeypatch):
    from blfrun.app.sweep import report as sr

    fig = _spy_figure(monkeypatch)
    df, axes = _vector_sweep()
    df = sr._with_vector_axes(df, axes)
    sr._plot_checks_grid(df, sr._params(axes, df), tmp_path / "g.png")
    names = [t.get_text() for t in fig["fig"].axes[0].get_xticklabels()]
    assert names.count("run-status") == 1 and "run status" not in names  # one column, not both


def _spy_figure(monkeypatch) -> dict:
    from blfrun.app.sweep import report as sr

    drawn = {}
    orig = sr._figure

    def spy(*a, **k):
        drawn["fig"] = orig(*a, **k)
        return drawn["fig"]

    monkeypatch.setattr(sr, "_figure", spy)
    return drawn


def test_metric_figure_drops_constant_panels_and_reads_like_the_run_report(tmp_path, monkeypatch):
    """A metric the same in every run gets no panel (the caption names it); the run report's fonts, at sizes
    readable at the page's width; a qualitative palette."""
    from matplotlib.colors import to_rgb

    from blfrun.app.sweep import report as sr

    drawn = _spy_figure(monkeypatch)
    df, axes = _vector_sweep()
    df = sr._with_vector_axes(df, axes)
    sm = sr.summary_metrics(df)
    assert sr._plot_metrics_vs(df, sm, "controller.sigma", axes[0], ["force.amplitude"], False, tmp_path / "m.png")
    fig = drawn["fig"]
    titles = [a.get_title() for a in fig.axes if a.get_visible()]
    assert titles == ["min margin to the box (m)"]  # max |ξ|, max V₂, time reached: constant, no panel
    assert {"max V₂", "time reached (s)"} <= {label for label, _ in sr._constants(sm)}
    texts = [t for a in fig.axes if a.get_visible() for t in [a.title, a.xaxis.label, *a.get_yticklabels()]]
    assert all(t.get_fontname() == "STIXGeneral" for t in texts)  # the run report's style (figures.STYLE)
    # text of ≥ 9 pt on a figure shown at ≤ ~1150 px: ≥ ~9 px on the page (it was 8 pt on a 16 in figure)
    assert min(t.get_fontsize() for t in texts) >= 9 and fig.get_figwidth() <= 11
    # 18 variants: no two drawn alike, no two of a line style in near-identical shades
    many = pd.DataFrame({"a": [i // 3 for i in range(18)], "b": [i % 3 for i in range(18)]})
    looks = sr._line_looks(many, ["a", "b"], sr._variant_labels(many, ["a", "b"]))
    assert len(set(looks.values())) == 18
    for g, (c, ls) in looks.items():
        for h, (d, ms) in looks.items():
            if g != h and ls == ms:
                assert sum(abs(x - y) for x, y in zip(to_rgb(c), to_rgb(d), strict=True)) > 0.3


def test_runs_table_wraps_long_headers_and_scrolls_sideways():
    """A table of many axes fits the page (it ran off at 1400 px): headers may break at dots and underscores,
    and its box scrolls sideways rather than cutting it."""
    from blfrun.app.sweep import report as sr

    df, axes = _vector_sweep()
    df = sr._with_vector_axes(df, axes)
    table = sr._runs_table(df, sr._params(axes, df), sr.summary_metrics(df), [], {}, Path("."))
    assert "controller.<wbr>sigma" in table and "<div class='scroll'>" in table
    assert "overflow-x:auto" in sr._CSS and "max-width:100%" in sr._CSS


def test_parallel_validation_names_the_first_bad_run(tmp_path):
    values = ", ".join(f"[{0.001 * i:.3f}, 0.0]" for i in range(70)) + ", [0.2, 0.0]"
    body = f"[grid]\ninitial.x = [{values}]\n"
    sw = load_sweep(write_sweep(tmp_path, body, top='unset = ["initial.q"]'))
    with pytest.raises(ScenarioError) as e:
        plan(sw, ResultStore(tmp_path / "out"), LocalExecutor(2))
    assert e.value.key == "initial" and e.value.message.startswith("run 70 (x=[0.2, 0])")
    sw = load_sweep(write_sweep(tmp_path, body, "rec", top='unset = ["initial.q"]\non_invalid = "record"'))
    runs, keys = plan(sw, ResultStore(tmp_path / "out"), LocalExecutor(2))
    assert [r.index for r in runs if r.invalid] == [70] and len(keys) == 71


def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([*BLFRUN, *args], capture_output=True, text=True, cwd=cwd,
                          timeout=300)  # fmt: skip


def test_the_sweep_command_runs_resumes_and_reports(tmp_path):
    path = write_sweep(tmp_path, "[grid]\ncontroller.sigma = [0.0, 0.01]\n", "cli")
    r = _cli("sweep", str(path), "--workers", "2", "--no-report", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    out = tmp_path / "reports" / "sweeps" / "cli"
    assert "2 runs (2 executed, 0 resumed)" in r.stdout and (out / "results.csv").is_file()
    assert "ETA" in r.stderr and "| ok 2 |" in r.stderr and "failed" not in r.stderr
    # the command's time and its parts (the summary said "in 4.5 s" for 60 s: the report was left out)
    (took,) = [ln for ln in r.stdout.splitlines() if ln.startswith("  took ")]
    assert "start-up, imports and validation" in took and ", runs " in took and "runs took" in r.stdout
    assert json.loads((out / "sweep.json").read_text())["name"] == "cli"
    again = _cli("sweep", str(path), "--out", str(out), "--executor", "serial", "--no-report", cwd=tmp_path)
    assert again.returncode == 0 and "(0 executed, 2 resumed)" in again.stdout


def test_the_sweep_command_reports_invalid_input_in_one_line(tmp_path):
    path = write_sweep(tmp_path, "[grid]\ncontroller.sigmaa = [0.0]\n", "bad")
    r = _cli("sweep", str(path), cwd=tmp_path)
    assert r.returncode == 2 and "controller.sigmaa" in r.stderr and "run 0" in r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "reports").exists()
    r = _cli("sweep", str(write_sweep(tmp_path, "", "ok")), "--executor", "local", "--address", "x", cwd=tmp_path)
    assert r.returncode == 2 and "--address needs --executor dask" in r.stderr


def _synthetic(n_b: int):
    """A results table over a categorical axis ``a`` (2 values) × a numeric axis ``b`` (n_b values)."""
    import numpy as np

    from blfrun.app.sweep.spec import Axis

    rows = [{"run": i, "a": a, "b": b, "status": "ok" if (i % 3) else "barrier-crossed",
             "min_constraint_margin_1": 1e-3 * (1 + b), "max_abs_xi_1": 0.1 * b, "t_end": 1.0}
            for i, (a, b) in enumerate((a, b) for a in ("x", "y") for b in np.linspace(0, 1, n_b))]  # fmt: skip
    axes = [Axis("p.a", "a", ("x", "y"), "grid"), Axis("p.b", "b", tuple(np.linspace(0, 1, n_b)), "grid")]
    return pd.DataFrame(rows), axes


@pytest.mark.parametrize("n_b", [5, 60])
def test_metric_figures_lines_or_points_by_variant_count(tmp_path, monkeypatch, n_b):
    """Few variants: one line per variant in one collection; more than MAX_VARIANTS: points coloured by status."""
    from matplotlib.collections import LineCollection, PathCollection

    from blfrun.app.sweep import report as sr

    drawn = _spy_figure(monkeypatch)
    df, axes = _synthetic(n_b)
    sr._plot_metrics_vs(df, sr.summary_metrics(df), "a", axes[0], ["b"], False, tmp_path / "m.png")
    assert (tmp_path / "m.png").is_file()
    points = [c for c in drawn["fig"].axes[0].collections if isinstance(c, PathCollection)]
    assert sum(len(c.get_offsets()) for c in points) == len(df)  # every run drawn once
    legend_texts = [t.get_text() for lg in drawn["fig"].legends for t in lg.get_texts()]
    if n_b > sr.MAX_VARIANTS:
        assert set(legend_texts) == {"ok", "barrier-crossed"}  # statuses, not 60 variants
    else:
        assert len(legend_texts) == n_b
    # a numeric axis with few variants of the other: one line per variant, all in one collection
    sr._plot_metrics_vs(df, sr.summary_metrics(df), "b", axes[1], ["a"], False, tmp_path / "l.png")
    lines = [c for c in drawn["fig"].axes[0].collections if isinstance(c, LineCollection)]
    assert len(lines) == 1 and len(lines[0].get_segments()) == 2


def test_a_wall_sweep_gets_contact_panels_a_log_axis_and_controllers_named_by_kind(tmp_path, monkeypatch):
    """A stiffness axis over orders of magnitude is drawn on a log scale, the contact metrics get panels (and a
    sweep without walls none, not even "no value"), a table-valued axis is labelled by its kind first."""
    from blfrun.app.sweep import report as sr
    from blfrun.app.sweep.spec import Axis

    drawn = _spy_figure(monkeypatch)
    kinds = ['{"kind": "blf"}', '{"k_1": 0.1, "kind": "ppc"}']
    stiff = (1e2, 1e3, 1e4, 1e5, 1e6)  # five values: a numeric axis (fewer are drawn as categories)
    rows = [{"run": f"r{i}", "k": k, "c": c, "status": "ok", "min_constraint_margin_1": 1e-3 * (1 + i),
             "t_end": 1.0 + i, "contact_peak_force_1": k * (1 + j) * 1e-2, "contact_onsets_1": i}
            for i, (k, (j, c)) in enumerate((k, jc) for k in stiff for jc in enumerate(kinds))]  # fmt: skip
    df = pd.DataFrame(rows)
    axes = [Axis("k", "k", stiff, "grid"), Axis("c", "c", tuple(kinds), "grid")]
    assert sr._plot_metrics_vs(df, sr.summary_metrics(df), "k", axes[0], ["c"], False, tmp_path / "m.png")
    fig = drawn["fig"]
    titles = [ax.get_title() for ax in fig.axes if ax.get_visible()]
    assert "peak contact force (N)" in titles and "contacts made (bounces)" in titles
    assert all(ax.get_xscale() == "log" for ax in fig.axes if ax.get_visible())
    legend = [t.get_text() for lg in fig.legends for t in lg.get_texts()]
    assert legend == ["blf", "ppc (k_1=0.1)"]
    plain = df.drop(columns=["contact_peak_force_1", "contact_onsets_1"])
    assert "contact_peak_force" not in sr.summary_metrics(plain)
    assert all("contact" not in label for label, _ in sr._constants(sr.summary_metrics(plain)))


@pytest.mark.slow
def test_the_report_removes_only_its_own_worst_runs_and_never_follows_a_linked_worst(tmp_path):
    import shutil

    from blfrun.core.errors import BlfrunError

    path = write_sweep(tmp_path, "[grid]\ncontroller.sigma = [0.0, 0.01]\n", "w", top="worst = 1")
    out = tmp_path / "out"
    run_sweep(path, out, "serial", progress=False)
    worst = out / "worst"
    [picked] = list(worst.iterdir())
    shutil.copytree(picked, worst / "run-0042")  # a worst run of an earlier invocation: blfrun's, removed
    (worst / "run-0099").mkdir()
    (worst / "run-0099" / "data.txt").write_text("mine")  # a user's folder of the same pattern: kept
    shutil.copytree(picked, worst / "run-0007")
    (worst / "run-0007" / "notes.txt").write_text("mine too")  # a run holding a file blfrun did not write: kept
    run_sweep(path, out, "serial", progress=False)
    assert sorted(p.name for p in worst.iterdir()) == sorted([picked.name, "run-0007", "run-0099"])
    assert (worst / "run-0099" / "data.txt").read_text() == "mine" and (worst / "run-0007" / "notes.txt").is_file()
    assert (picked / "summary.json").is_file()
    other = tmp_path / "other-run"  # worst/run-NNNN a link to a run of another scenario: never replaced through it
    shutil.copytree(picked, other)
    summary = json.loads((other / "summary.json").read_text())
    summary["provenance"]["scenario_hash"] = "another"
    (other / "summary.json").write_text(json.dumps(summary))
    theirs = (other / "summary.json").read_bytes()
    shutil.rmtree(picked)
    picked.symlink_to(other)
    run_sweep(path, out, "serial", progress=False)
    assert (other / "summary.json").read_bytes() == theirs and picked.is_symlink()
    assert f"worst/{picked.name}" not in (out / "report.html").read_text()  # (a folder it did not write: no link)
    foreign = tmp_path / "foreign"  # worst/ a link to someone else's folder: refused before anything runs
    (foreign / "run-0000").mkdir(parents=True)
    (foreign / "run-0000" / "f.txt").write_text("theirs")
    shutil.rmtree(worst)
    worst.symlink_to(foreign)
    table = (out / "results.csv").read_bytes()
    with pytest.raises(BlfrunError, match="worst is a symbolic link"):
        run_sweep(path, out, "serial", progress=False)
    assert sorted(p.relative_to(foreign).as_posix() for p in foreign.rglob("*")) == ["run-0000", "run-0000/f.txt"]
    assert (out / "results.csv").read_bytes() == table and worst.is_symlink()


def test_the_starts_map_geometry_is_in_the_task_frame():
    """Remark 1's map of starts x(0) (the task frame of initial.x): on the asymmetric box, the box is task.box and
    x_d(0), x_r(0) and the feasible set are where the sweep's x(0) are (they were about the box centre)."""
    from types import SimpleNamespace

    import numpy as np
    from helpers import ROOT

    import blfrun
    from blfrun.app.sweep.report import _barrier_geometry

    s = blfrun.load_scenario(ROOT / "scenarios" / "asymmetric-box.toml", {"initial.x": [0.02, -0.01]})
    box, x_r0, lo, hi, x_d0 = _barrier_geometry(SimpleNamespace(runs=[SimpleNamespace(scenario=s)]), 0)
    assert box.box.tolist() == [[-0.10, 0.20], [-0.05, 0.15]]
    np.testing.assert_allclose(x_d0, [0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(x_r0, [0.0, 0.0], atol=1e-15)
    assert np.all(lo < [0.02, -0.01]) and np.all(hi > [0.02, -0.01])  # this start is feasible (it runs ok)
    np.testing.assert_allclose([lo, hi], [[-0.10, -0.05], [0.20, 0.15]], atol=1e-15)  # the time-varying barrier
