"""The figure functions (blfrun.output.figures): one per report figure, returning Figures, thinning that keeps
extrema, every format, units on the axes, Fig. 6's zoom panel."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.figure import Figure
from run_helpers import run_folder, short_run

from blfrun.output.figures import FIGURES, plot, run_data, thin
from blfrun.output.run_report import render_report


@pytest.fixture(scope="module")
def run():
    return short_run(3.0)


@pytest.fixture(scope="module")
def wall_run():
    wall = {"kind": "wall", "point": [0.1, 0.0], "normal": [-1.0, 0.0], "stiffness": 2000.0}
    return short_run(1.0, environment=[wall])


@pytest.mark.parametrize("name", list(FIGURES))
def test_every_figure_is_a_figure(run, wall_run, name):
    fig = plot(wall_run if name == "contact" else run, name)
    assert isinstance(fig, Figure) and fig.axes
    assert all(ax.lines or ax.patches for ax in fig.axes if ax.get_visible())


def test_a_figure_without_its_data_says_why(run):
    with pytest.raises(ValueError, match=r"figure 'contact' has no data for this run \(the run has no "
                       r"\[\[environment\]\] wall\)"):  # fmt: skip
        plot(run, "contact")


def test_one_panel_figures_draw_into_a_given_axes(run, wall_run):
    for name, spec in FIGURES.items():
        if name == "contact":
            run = wall_run
        host = Figure()
        ax = host.add_subplot()
        if spec.single_panel:
            assert plot(run, name, ax=ax) is host and ax.lines
        else:
            with pytest.raises(ValueError, match="several panels"):
                plot(run, name, ax=ax)


def test_run_plot_and_folder_draw_the_same(run, tmp_path):
    folder = run_folder(tmp_path, run)
    a, b = run.plot("errors"), plot(folder, "errors")
    assert len(a.axes) == len(b.axes) == 4  # per axis: the paper's linear view and the symmetric-log zoom
    ya = [ln.get_ydata() for ln in a.axes[1].lines]
    yb = [ln.get_ydata() for ln in b.axes[1].lines]
    assert all(np.allclose(p, q, equal_nan=True) for p, q in zip(ya, yb, strict=True))
    assert run.plot().axes[1].get_yscale() == "symlog"  # the default figure is Fig. 6


def test_series_tables_read_as_the_frames_do(run):
    """The figures read a run's TimeSeries through SeriesTable views (no pandas): every read they make (a column,
    the columns of a stem, the samples and steps merged in time order) gives the frames' values, whether the series
    is the run's own, one made of its frames (a run folder read back) or one unpickled (a figure worker's)."""
    import pickle

    from blfrun.output.figures import RunData, _axes

    by_run, by_frames = RunData({}, run.series), RunData.from_series({}, (run.data.copy(), run.steps.copy()))
    by_worker = pickle.loads(pickle.dumps(by_run))
    assert by_run.series is run.series and by_worker.series._frames == [None, None]  # pickled as arrays only
    for rd in (by_frames, by_worker):
        for a, b in ((by_run.data, rd.data), (by_run.steps, rd.steps), (by_run.merged, rd.merged)):
            assert len(a) == len(b) and a.columns == b.columns == tuple(run.data.columns)
            assert np.array_equal(a["t"].to_numpy(), b["t"].to_numpy())
            for stem in ("x", "z", "tau", "theta_hat"):
                assert np.array_equal(_axes(a, stem), _axes(b, stem), equal_nan=True)
        assert rd.window == by_run.window
    assert np.array_equal(by_run.data["x_1"].to_numpy(), run.data["x_1"].to_numpy())
    assert len(by_run.merged) == len(run.data) + len(run.steps)
    assert np.all(np.diff(by_run.merged["t"].to_numpy()) >= 0)


def test_unknown_figure_lists_the_names(run):
    with pytest.raises(KeyError, match="errors"):
        plot(run, "nope")
    with pytest.raises(TypeError):
        run_data(42)


def test_fig6_zoom_shows_the_smallest_barrier_limit(run):
    rd = run_data(run)
    fig = plot(rd, "errors")
    m = rd.merged
    for i in range(2):
        zoom = fig.axes[2 * i + 1]
        ka, kb = m[f"k_a_{i + 1}"].to_numpy(), m[f"k_b_{i + 1}"].to_numpy()
        k_min = float(np.minimum(ka, kb).min())
        lin = zoom.yaxis.get_transform().linthresh
        assert lin < k_min  # the limit lies in the logarithmic part, where it can be read
        lo, hi = zoom.get_ylim()
        assert hi >= kb.max() and lo <= -ka.max()


def test_theta_axis_is_in_kg(run):
    assert "kg" in plot(run, "theta").axes[0].get_ylabel()


def test_thin_keeps_every_extremum():
    rng = np.random.default_rng(1)
    t = np.sort(rng.uniform(0, 40, 200_000))
    y = np.sin(t) + 1e-3 * rng.standard_normal(t.size)
    y[12345] = 5.0  # a spike one sample wide
    y[150_000:150_100] = np.nan
    tt, yy = thin(t, y, buckets=1000)
    assert len(tt) < 5000 and np.all(np.diff(tt) >= 0)
    assert 5.0 in yy and np.nanmin(yy) == np.nanmin(y)
    assert np.isnan(yy).any()  # the gap stays a gap
    # every pixel column keeps its own extrema
    col = np.minimum(((t - t[0]) * (1000 / (t[-1] - t[0]))).astype(int), 999)
    colk = np.minimum(((tt - t[0]) * (1000 / (t[-1] - t[0]))).astype(int), 999)
    for c in (0, 321, 999):
        assert np.nanmax(yy[colk == c]) == np.nanmax(y[col == c])
        assert np.nanmin(yy[colk == c]) == np.nanmin(y[col == c])
    short = np.arange(10.0)
    assert thin(short, short)[0] is not None and len(thin(short, short)[0]) == 10


@pytest.mark.slow
def test_every_format_is_written_and_linked(run, tmp_path):
    folder = run_folder(tmp_path, run)
    render_report(folder, figure_formats=("png", "svg", "pdf"))
    for spec in FIGURES.values():
        for fmt in ("png", "svg", "pdf"):  # every figure but the contact one, for a run without walls
            assert (folder / "figures" / f"{spec.stem}.{fmt}").is_file() == (spec.name != "contact")
    html = (folder / "report.html").read_text()
    assert 'src="figures/fig6_errors.png"' in html and 'href="figures/fig6_errors.pdf"' in html
    before = {p.name: p.read_bytes() for p in (folder / "figures").iterdir()}
    render_report(folder, figure_formats=("png", "svg", "pdf"))
    assert before == {p.name: p.read_bytes() for p in (folder / "figures").iterdir()}  # no dates embedded
    render_report(folder, figure_formats=("svg",))
    assert 'src="figures/fig6_errors.svg"' in (folder / "report.html").read_text()
    assert not list((folder / "figures").glob("*.png"))


def test_bad_format_writes_nothing(run, tmp_path):
    folder = run_folder(tmp_path, run)
    render_report(folder)
    with pytest.raises(ValueError, match="jpeg"):
        render_report(folder, figure_formats=("png", "jpeg"))
    assert (folder / "figures" / "fig6_errors.png").is_file()


@pytest.mark.slow
def test_serial_and_parallel_rendering_agree(run, tmp_path, monkeypatch):
    a, b = run_folder(tmp_path, run, "a"), run_folder(tmp_path, run, "b")
    monkeypatch.setenv("BLFRUN_REPORT_WORKERS", "1")
    render_report(a)
    monkeypatch.setenv("BLFRUN_REPORT_WORKERS", "2")
    render_report(b)
    pa, pb = sorted((a / "figures").iterdir()), sorted((b / "figures").iterdir())
    assert [p.name for p in pa] == [p.name for p in pb]
    assert all(p.read_bytes() == q.read_bytes() for p, q in zip(pa, pb, strict=True))
    assert (a / "report.html").read_text() == (b / "report.html").read_text()


def test_the_force_caption_and_markers_are_at_the_force_onset():
    """A step at 0.5 s sampled every 0.01 s: "acts from t = 0.49 s" (the last zero sample) one sample early."""
    step = short_run(1.0, force={"kind": "step", "time": 0.5, "amplitude": [2.0, 0.0]})
    pulse = short_run(1.0, force={"kind": "pulse", "onset": 0.25, "rise": 0.1, "hold": 0.3, "fall": 0.1})
    from blfrun.output.figures import fig_force

    assert run_data(step).window == (0.5, None)
    assert "acts from t = 0.5 s." in fig_force(run_data(step))[1]
    assert run_data(pulse).window == pytest.approx((0.25, 0.75), abs=1e-12)  # smooth rise and fall: the zero samples
    samples = run_data(step).data  # the samples alone (a folder written without steps): still the step's time
    from blfrun.output.figures import force_window

    assert force_window(samples) == (0.5, None)


# --- one coordinate frame: an asymmetric box is drawn as task.box, where the positions are ----------------------


@pytest.fixture(scope="module")
def asym_run():
    from helpers import ROOT

    import blfrun

    return blfrun.simulate(blfrun.load_scenario(ROOT / "scenarios" / "asymmetric-box.toml",
                                                {"simulation.duration": 2.0, "initial.x": [0.02, -0.01]}))  # fmt: skip


def test_the_path_figure_draws_the_box_as_given_around_the_path_in_the_task_frame(asym_run):
    """Fig. 5 of the box [-0.10, 0.20] × [-0.05, 0.15]: the rectangle's corners are lo and hi (it was ±0.15 × ±0.10
    about the box centre), x starts at initial.x, and the view is centred on the box."""
    fig = asym_run.plot("path")
    ax = fig.axes[0]
    (box,) = [p for p in ax.patches if type(p).__name__ == "Rectangle"]
    np.testing.assert_allclose([box.get_x(), box.get_y(), box.get_width(), box.get_height()],
                               [-0.10, -0.05, 0.30, 0.20], atol=1e-15)  # fmt: skip
    x = next(ln for ln in ax.lines if ln.get_label() == "$x$")
    np.testing.assert_allclose([x.get_xdata()[0], x.get_ydata()[0]], [0.02, -0.01], atol=1e-15)
    np.testing.assert_allclose([np.mean(ax.get_xlim()), np.mean(ax.get_ylim())], [0.05, 0.05])
    assert any(ln.get_label() == "task origin" for ln in ax.lines)


def test_the_reference_figure_draws_the_faces_and_the_band_about_the_centre(asym_run):
    fig = asym_run.plot("reference")
    beta = asym_run.scenario.reference.beta
    for ax, (lo, hi), c, k in zip(fig.axes, [(-0.10, 0.20), (-0.05, 0.15)], [0.05, 0.05], [0.15, 0.10], strict=True):
        levels = sorted(float(ln.get_ydata()[0]) for ln in ax.lines if len(set(ln.get_ydata())) == 1
                        and ln.get_xdata()[0] == 0 and ln.get_xdata()[1] == 1)  # fmt: skip
        np.testing.assert_allclose(levels, sorted([lo, hi, c - beta * k, c + beta * k]), atol=1e-15)
        assert ax.get_ylim()[0] < lo and ax.get_ylim()[1] > hi


def test_the_margins_figure_measures_to_the_faces(asym_run):
    fig = asym_run.plot("margins")
    x = asym_run.signal("x", steps=True)
    lo, hi = np.array([-0.10, -0.05]), np.array([0.20, 0.15])
    m = np.minimum(hi - x, x - lo)
    top = fig.axes[0]
    for i in range(2):
        np.testing.assert_allclose(top.lines[i].get_ydata(), np.where(m[:, i] > 0, m[:, i], np.nan), atol=1e-15)


def test_a_symmetric_box_is_drawn_as_before(run):
    ax = run.plot("path").axes[0]
    (box,) = [p for p in ax.patches if type(p).__name__ == "Rectangle"]
    assert [box.get_x(), box.get_y(), box.get_width(), box.get_height()] == [-0.15, -0.15, 0.3, 0.3]
    assert not any(ln.get_label() == "task origin" for ln in ax.lines)


def test_labels_with_unicode_subscripts_draw_every_glyph():
    """The sweep map's "x₁(0) (m)" and panels' "max V₂": STIXGeneral has no subscript digits; the style's fallback
    font draws them (matplotlib warned "Glyph 8321 missing" and drew an empty box)."""
    import warnings

    import matplotlib.pyplot as plt

    from blfrun.output.figures import STYLE

    with plt.rc_context(STYLE), warnings.catch_warnings():
        warnings.simplefilter("error")
        fig, ax = plt.subplots()
        ax.set_xlabel("x₁(0) (m), max V₂, |xᵢ| < k_c")
        fig.canvas.draw()
        plt.close(fig)
