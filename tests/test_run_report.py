"""The report: well-formed offline HTML, every referenced file present, identical when re-rendered, n = 2 and 3."""

from __future__ import annotations

import re
import tomllib
import xml.etree.ElementTree as ET
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
from helpers import ROOT
from PIL import Image
from run_helpers import run_folder, short_run

import blfrun
from blfrun.analysis.checks import Judgement, check_names, check_run
from blfrun.output.animation import arm_points, make_animation
from blfrun.output.figures import wall_shape
from blfrun.output.html import to_toml
from blfrun.output.publish import publish_run
from blfrun.output.run_report import render_report
from blfrun.results.run import read_run
from blfrun.scenario.schema import scenario_from_dict

VOID = {"meta", "img", "br", "hr", "link", "input", "col", "area", "base", "wbr", "source"}
PAPER_FIGURES = ("fig3_force.png", "fig4_reference.png", "fig5_path.png", "fig6_errors.png")


class Strict(HTMLParser):
    """Tag balance and the files an HTML page refers to."""

    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.stack: list[str] = []
        self.refs: list[str] = []
        self.errors: list[str] = []
        self.ids: set[str] = set()
        self.anchors: list[str] = []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        for key in ("src", "href"):
            if a.get(key):
                (self.anchors if a[key].startswith("#") else self.refs).append(a[key])
        if a.get("id"):
            self.ids.add(a["id"])
        if tag not in VOID:
            self.stack.append(tag)

    def handle_startendtag(self, tag, attrs):
        self.handle_starttag(tag, attrs)
        if tag not in VOID:
            self.stack.pop()

    def handle_endtag(self, tag):
        if not self.stack or self.stack[-1] != tag:
            self.errors.append(f"unexpected </{tag}> with open {self.stack[-3:]}")
        else:
            self.stack.pop()


def assert_well_formed(html_path: Path) -> Strict:
    text = html_path.read_text(encoding="utf-8")
    p = Strict()
    p.feed(text)
    p.close()
    assert not p.errors and not p.stack, (p.errors, p.stack)
    ET.fromstring(text.split("\n", 1)[1])  # XML-parsable after the doctype line
    for ref in p.refs:
        assert "://" not in ref, f"external resource {ref}"  # opens offline
        assert (html_path.parent / ref).is_file(), f"missing {ref}"
    for a in p.anchors:
        assert a[1:] in p.ids, f"dangling anchor {a}"
    return p


@pytest.fixture(scope="module")
def published(tmp_path_factory) -> Path:
    run = short_run(3.0)
    out = tmp_path_factory.mktemp("pub") / "paper-short"
    publish_run(run, out, report=True, animation=True)
    return out


def test_simulate_writes_a_well_formed_report(published):
    p = assert_well_formed(published / "report.html")
    names = {Path(r).name for r in p.refs}
    assert set(PAPER_FIGURES) <= names and "animation.gif" in names
    text = (published / "report.html").read_text()
    for needle in ("theorem-1-i", "lyapunov-certificate", "λ_max(M_x)", "scenario_hash", "as expected"):
        assert needle in text
    summary, _, _ = read_run(published)
    for key in ("mu", "c", "V2_0", "lambda_max_Mx", "bound_factor"):
        assert key in summary["theory"]
    assert len(summary["checks"]) == len(check_names()) and summary["verdict"]["as_expected"]  # plugins included


def test_every_unit_in_the_report_is_one_a_reader_can_parse(published):
    """The Theorem 1 table gave V₂(0) in "– (SI terms of (28))" and c in "1/s (V₂ per second)": a unit cell holds a
    unit, and the footnote says what V₂'s is."""
    text = (published / "report.html").read_text()
    units = re.findall(r'<td class="num">[^<]*</td><td>([^<]*)</td>', text)
    assert units and all("(" not in u and "SI" not in u for u in units), sorted(set(units))
    assert "<td>V₂ ¹</td>" in text and "<td>V₂/s ¹</td>" in text and "¹ V₂ of (28) = V₁ + ½vᵀM_x v" in text


@pytest.mark.slow  # two more full reports (~11 s of a worker); the report's content is judged by the tests above
def test_report_command_rerenders_identically(published, tmp_path):
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(published, copy)
    before = {p.relative_to(copy): p.read_bytes() for p in copy.rglob("*") if p.is_file()}
    render_report(copy)
    after = {p.relative_to(copy): p.read_bytes() for p in copy.rglob("*") if p.is_file()}
    assert before.keys() == after.keys()
    changed = [str(k) for k in before if before[k] != after[k]]
    assert not changed, changed


def test_figures_are_print_quality(published):
    for name in PAPER_FIGURES:
        with Image.open(published / "figures" / name) as im:
            w, h = im.size
            assert w >= 1000 and h >= 400, (name, im.size)  # 200 dpi on a 6.4 in wide figure
            assert im.info.get("dpi", (200, 200))[0] == pytest.approx(200, abs=1)


def test_animation_has_frames_and_draws_the_arm(tmp_path):
    run = short_run(3.0)
    folder = run_folder(tmp_path, run)
    summary, data, _ = read_run(folder)
    pts = arm_points(summary, data)
    assert pts.shape == (len(data), 3, 2)
    # the elbow is l1 from the base and l2 from the end-effector, the base fixed at −origin
    import numpy as np

    assert np.allclose(np.linalg.norm(pts[:, 1] - pts[:, 0], axis=1), 0.3)
    assert np.allclose(np.linalg.norm(pts[:, 2] - pts[:, 1], axis=1), 0.3)
    assert np.allclose(pts[:, 0], [0.0, -0.3], atol=1e-12)
    gif = make_animation(summary, data, tmp_path / "a.gif", max_frames=20)
    with Image.open(gif) as im:
        assert im.n_frames == 20 or im.n_frames == 21


def test_an_asymmetric_box_has_an_animation(tmp_path):
    """`simulate scenarios/asymmetric-box.toml --animation` failed with "cannot convert float NaN to integer" (the
    box read from task.k_c, which an asymmetric box leaves null), exit 2, and the run was lost."""
    run = short_run(1.0, task={"box": [[-0.12, 0.18], [-0.15, 0.15]]})
    out = tmp_path / "asym"
    publish_run(run, out, report=True, animation=True)
    with Image.open(out / "animation.gif") as im:
        assert im.n_frames >= 10
        im.seek(0)
        frame = np.asarray(im.convert("RGB"))
    assert (frame < 60).all(axis=2).any()  # the box outline and the arm are drawn


def test_the_animation_draws_the_box_as_given_around_x_in_the_task_frame(tmp_path, monkeypatch):
    """The animation reads x in the task frame (relative to task.origin) and draws task.box as [lo, hi] there: an
    outline of ±k_c about 0 around that x puts x(0) = 0 in the middle of a box [-0.12, 0.18] (fraction 0.5, not 0.4)."""
    from PIL import ImageDraw

    box = [[-0.12, 0.18], [-0.05, 0.15]]
    folder = run_folder(tmp_path, short_run(1.0, task={"box": box}))
    summary, data, _ = read_run(folder)
    drawn: dict[str, list] = {"rectangle": [], "ellipse": []}
    for name in drawn:
        real = getattr(ImageDraw.ImageDraw, name)

        def spy(self, xy, *args, _real=real, _name=name, **kwargs):
            drawn[_name].append((xy, kwargs))
            return _real(self, xy, *args, **kwargs)

        monkeypatch.setattr(ImageDraw.ImageDraw, name, spy)
    make_animation(summary, data, tmp_path / "a.gif", max_frames=2)
    (u_lo, v_hi), (u_hi, v_lo) = drawn["rectangle"][0][0]  # the first frame's box: (lo_1, hi_2), (hi_1, lo_2)
    # the end-effector's ring: the one black outline of a 14-pixel radius (×2 supersampling) per frame
    rings = [xy for xy, kw in drawn["ellipse"] if kw.get("outline") == (0, 0, 0) and xy[2] - xy[0] == 28]
    u_x, v_x = (rings[0][0] + rings[0][2]) / 2, (rings[0][1] + rings[0][3]) / 2
    x0 = data[["x_1", "x_2"]].to_numpy()[0]  # the first frame's: the paper's start, at the task origin to 2e-6 m
    (lo1, hi1), (lo2, hi2) = box
    assert (u_x - u_lo) / (u_hi - u_lo) == pytest.approx((x0[0] - lo1) / (hi1 - lo1), abs=1e-9)  # 0.4
    assert (v_lo - v_x) / (v_lo - v_hi) == pytest.approx((x0[1] - lo2) / (hi2 - lo2), abs=1e-9)  # 0.25


def test_the_animation_shades_a_walls_side_and_draws_its_plane(tmp_path):
    """A wall at x₁ = 0.1 m with its normal towards −x₁ (free space on the box's side): the right edge of the view
    (beyond the plane) is shaded, the left edge is not; a wall parallel to the view is not drawn."""
    summary, data, _ = read_run(run_folder(tmp_path, short_run(1.0)))
    wall = {"kind": "wall", "point": [0.1, 0.0], "normal": [-1.0, 0.0], "stiffness": 2000.0}
    summary["scenario"]["environment"] = [wall]
    with Image.open(make_animation(summary, data, tmp_path / "a.gif", max_frames=2)) as im:
        frame = np.asarray(im.convert("RGB")).astype(int)
    mid = frame.shape[0] // 2
    assert np.abs(frame[mid, -3] - 232).max() <= 8 and (frame[mid, 2] == 255).all()
    line, side = wall_shape(wall, 2, 0, 1, 0.4)
    assert np.allclose(line[:, 0], 0.1) and (side[:, 0] >= 0.1).all()  # the plane, and the side beyond it
    assert wall_shape({**wall, "normal": [0.0, 0.0, 1.0], "point": [0.0, 0.0, 0.1]}, 3, 0, 1, 0.4) is None


@pytest.mark.slow  # a rare folder shape
def test_old_folder_without_checks_gets_them_in_the_report(tmp_path):
    """A folder written before the checks existed (no checks/theory in summary.json) still renders a full report."""
    import json

    folder = run_folder(tmp_path, short_run(2.0), judgement=Judgement())  # written unjudged
    summary = json.loads((folder / "summary.json").read_text())
    assert "checks" not in summary
    render_report(folder)
    assert_well_formed(folder / "report.html")
    assert "theorem-1-ii" in (folder / "report.html").read_text()
    assert "checks" not in json.loads((folder / "summary.json").read_text())  # results untouched


def test_resolved_scenario_is_valid_toml():
    s = blfrun.load_scenario(ROOT / "scenarios" / "paper.toml")
    text = to_toml(s.resolved_dict())
    back = scenario_from_dict(tomllib.loads(text), base_dir=ROOT / "scenarios")
    assert back.resolved_dict() == s.resolved_dict()


def test_three_dimensional_run_report(tmp_path):
    s = blfrun.load_scenario(ROOT / "scenarios" / "arm3.toml")
    d = s.resolved_dict()
    d["simulation"]["duration"] = 1.0
    d["checks"]["box_grid"] = 5
    run = blfrun.simulate(scenario_from_dict(d, s.base_dir, s.source))
    out = publish_run(run, tmp_path / "arm3", report=True, animation=True, judgement=check_run(run))
    p = assert_well_formed(out / "report.html")
    assert set(PAPER_FIGURES) <= {Path(r).name for r in p.refs}
    with Image.open(out / "figures" / "fig5_path.png") as im:
        assert im.size[0] > im.size[1]  # three projections side by side
    with Image.open(out / "animation.gif") as im:
        assert im.size[0] > im.size[1]  # top and side views


# --- one coordinate frame: the report states it; a folder written before the frame is read in it -------------


def _asym_folder(tmp_path, name="asym"):
    run = blfrun.simulate(blfrun.load_scenario(ROOT / "scenarios" / "asymmetric-box.toml",
                                               {"simulation.duration": 1.0, "initial.x": [0.02, -0.01]}))  # fmt: skip
    return run, run_folder(tmp_path, run, name)


@pytest.mark.slow  # a full report; the frame itself is tested on the figures and the animation
def test_the_report_states_the_coordinate_frame(tmp_path):
    _, folder = _asym_folder(tmp_path)
    render_report(folder)
    html = (folder / "report.html").read_text()
    frame = re.search(r'<p id="frame"[^>]*>(.*?)</p>', html, re.S).group(1)
    assert "task origin [0, 0.3] m" in frame and "box [-0.1, 0.2] × [-0.05, 0.15] m" in frame
    assert "box centre c = [0.05, 0.05] m" in frame
    sym = run_folder(tmp_path, short_run(1.0), "sym")
    render_report(sym)
    text = re.search(r'<p id="frame"[^>]*>(.*?)</p>', (sym / "report.html").read_text(), re.S).group(1)
    assert "box [-0.15, 0.15] × [-0.15, 0.15] m" in text and "centre" not in text


def test_a_folder_written_before_the_frame_is_read_in_the_task_frame(tmp_path):
    """An asymmetric-box folder of an earlier version: no ``frame`` in summary.json, its series about the box centre.
    read_run moves them to the task frame, so the figures draw them against task.box, and its checks agree."""
    import json

    from run_helpers import edit_series

    from blfrun.analysis.checks import check_folder
    from blfrun.results.integrity import seal

    run, folder = _asym_folder(tmp_path)
    centre = json.loads((folder / "summary.json").read_text())["frame"]["centre"]

    def centred(df):
        for stem in ("x", "x_d", "x_bar_r", "x_r"):
            for i, c in enumerate(centre):
                df[f"{stem}_{i + 1}"] -= c

    for stem in ("timeseries", "steps"):
        edit_series(folder, stem, centred)
    summary = json.loads((folder / "summary.json").read_text())
    summary.pop("frame")
    summary["theory"].pop("box_bounds")
    (folder / "summary.json").write_text(json.dumps(seal(summary), indent=2))
    _, data, steps = read_run(folder)
    np.testing.assert_allclose(data[["x_1", "x_2"]].to_numpy(), run.data[["x_1", "x_2"]].to_numpy(), atol=1e-15)
    np.testing.assert_allclose(steps["x_r_1"].to_numpy(), run.steps["x_r_1"].to_numpy(), atol=1e-15)
    live = {c.name: c.status for c in check_run(run).checks}
    assert {c.name: c.status for c in check_folder(folder)[2]} == live
