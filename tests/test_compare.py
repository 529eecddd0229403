"""``blfrun compare`` (blfrun.output.compare): scenario differences, metric deltas, check changes, overlaid figures."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET

import pytest
from helpers import cli_in_process
from run_helpers import run_folder, short_run

from blfrun.core.errors import BlfrunError
from blfrun.output.compare import FIGURES, compare, text_table, write_compare


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("cmp")
    a = run_folder(tmp, short_run(2.0), "a")
    b = run_folder(tmp, short_run(2.0, controller={"barrier": "constant"}), "b")
    return a, b


def test_scenario_metric_and_check_differences(folders):
    cmp = compare(folders)
    keys = dict(cmp.scenario)
    assert keys["controller.barrier"] == ["time-varying", "constant"]
    assert "simulation.duration" not in keys  # equal keys are not listed
    m = {r.name: r for r in cmp.metrics}
    mk = m["min_k_b"]
    assert mk.unit == "m" and mk.changed
    assert mk.delta[1] == pytest.approx([v - w for v, w in zip(mk.values[1], mk.values[0], strict=True)])
    # how a run was computed is not a result: the solver's facts stand apart, never among the metrics that differ
    assert not {"rhs_evaluations", "wall_time_s", "compile_time_s"} & set(m)
    solver = {r.name: r for r in cmp.solver}
    assert solver["rhs_evaluations"].unit == "count" and "wall_time_s" in solver and "steps_accepted" in solver
    names = {c.name for c in cmp.checks}
    assert "theorem-1-i" in names and all(len(c.statuses) == 2 for c in cmp.checks)
    text = text_table(cmp)
    assert "controller.barrier" in text and "constant" in text and "min_k_b" in text and "Δ" in text
    metrics_part, solver_part = text.split("solver (how each run was computed; not counted as differences)")
    assert f"metrics: {sum(r.changed for r in cmp.metrics)} differ" in metrics_part
    assert "rhs_evaluations" not in metrics_part and "wall_time_s" not in metrics_part
    assert "rhs_evaluations" in solver_part


def test_every_legend_lies_inside_its_figure(folders):
    """Labels as long as folder paths (two runs of the same name) fit: the path figure's legend was cut off."""
    from blfrun.output.compare import plot_compare

    cmp = compare([folders[0], folders[0]])
    assert min(len(lab) for lab in cmp.labels) > 30
    for name, *_ in FIGURES:
        fig = plot_compare(cmp, name)
        fig.draw_without_rendering()
        box = fig.bbox
        for legend in [*fig.legends, *(a.get_legend() for a in fig.axes if a.get_legend())]:
            ext = legend.get_window_extent()
            assert box.x0 - 1 <= ext.x0 and ext.x1 <= box.x1 + 1 and box.y0 - 1 <= ext.y0 and ext.y1 <= box.y1 + 1, name


def test_identical_runs_have_no_differences(folders):
    cmp = compare([folders[0], folders[0]])
    assert cmp.scenario == [] and not any(c.changed for c in cmp.checks)
    assert len(set(cmp.labels)) == 2  # told apart even when names and folders repeat
    assert "identical resolved scenarios" in text_table(cmp)


def test_page_is_well_formed_with_every_figure(folders, tmp_path):
    page = write_compare(compare(folders), tmp_path / "out", ("png", "pdf"))
    text = page.read_text()
    root = ET.fromstring(text.split("\n", 1)[1])
    srcs = [e.get("src") for e in root.iter("{http://www.w3.org/1999/xhtml}img")]
    assert len(srcs) == len(FIGURES)
    for src in srcs:
        assert (page.parent / src).is_file() and src.endswith(".png")
    assert all((page.parent / "figures" / f"{stem}.pdf").is_file() for _, stem, _, _ in FIGURES)
    assert "controller.barrier" in text and 'class="changed"' in text


def test_bad_inputs(folders, tmp_path):
    with pytest.raises(BlfrunError, match="at least two"):
        compare([folders[0]])
    (tmp_path / "sweep.json").write_text("{}")
    with pytest.raises(BlfrunError, match="worst/run-NNNN"):
        compare([folders[0], tmp_path])


@pytest.mark.slow  # the CLI layer over compare(), tested in-process here
def test_command_line(folders, tmp_path):
    out = tmp_path / "page"
    cmd = [sys.executable, "-m", "blfrun.app.cli", "compare", *map(str, folders), "--out", str(out)]
    p = subprocess.run(cmd, capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    assert "controller.barrier" in p.stdout and (out / "compare.html").is_file()
    bad = subprocess.run([*cmd[:4], str(folders[0]), str(tmp_path / "missing")], capture_output=True, text=True)
    assert bad.returncode == 2 and "not a run folder" in bad.stderr and "Traceback" not in bad.stderr
    fmt = subprocess.run([*cmd, "--figure-format", "png,gif"], capture_output=True, text=True)
    assert fmt.returncode == 2 and "gif" in fmt.stderr


def _cli(*args: str) -> subprocess.CompletedProcess:
    return cli_in_process("compare", *args)


def _files(folder):
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.mark.slow
def test_compare_out_writes_only_a_new_folder_or_an_earlier_comparison(folders, tmp_path):
    runs = list(map(str, folders))
    out = tmp_path / "page"
    assert _cli(*runs, "--out", str(out)).returncode == 0
    first = _files(out)
    r = _cli(*runs, "--out", str(out))  # an earlier comparison: replaced whole
    assert r.returncode == 0 and set(_files(out)) == set(first), r.stderr
    (out / "notes.txt").write_text("mine")  # a file blfrun did not write: refused, kept
    r = _cli(*runs, "--out", str(out))
    assert r.returncode == 2 and "notes.txt" in r.stderr and (out / "notes.txt").read_text() == "mine"
    before = _files(folders[0])  # a run folder (here one of the inputs): refused, nothing added
    r = _cli(*runs, "--out", str(folders[0]))
    assert r.returncode == 2 and "--out" in r.stderr and "is an input of this command" in r.stderr, r.stderr
    assert _files(folders[0]) == before
    (tmp_path / "afile").write_text("x")
    for dest, needle in ((tmp_path / "afile", "is not a folder"), (tmp_path / "afile" / "sub", "cannot write")):
        r = _cli(*runs, "--out", str(dest))
        assert r.returncode == 2 and needle in r.stderr and "Traceback" not in r.stderr, r.stderr
        assert len(r.stderr.strip().splitlines()) == 1
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        if not os.access(ro, os.W_OK):  # root writes anywhere
            r = _cli(*runs, "--out", str(ro / "page"))
            assert r.returncode == 2 and "cannot write" in r.stderr and "Traceback" not in r.stderr, r.stderr
    finally:
        ro.chmod(0o755)
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []  # no lock or temporary left


@pytest.mark.parametrize("how", ["list", "abc"])
def test_compare_of_a_tampered_run_folder_exits_2(folders, tmp_path, how):
    bad = tmp_path / "bad"
    shutil.copytree(folders[1], bad)
    if how == "list":
        (bad / "summary.json").write_text("[]")
    else:
        lines = (bad / "timeseries.csv").read_text().splitlines()
        lines[1] = "abc," + lines[1].split(",", 1)[1]
        (bad / "timeseries.csv").write_text("\n".join(lines) + "\n")
    r = _cli(str(folders[0]), str(bad), "--out", str(tmp_path / "page"))
    assert r.returncode == 2 and r.stderr.startswith("error: ") and "Traceback" not in r.stderr, r.stderr
    assert ("summary.json" if how == "list" else "timeseries.csv") in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and not (tmp_path / "page").exists()


# --- a real full disk: a tmpfs in a private mount namespace (as tests/test_publish.py) --------------------------

FULL_DISK = """
import json, os, shutil, subprocess, sys
from pathlib import Path
fs = Path(sys.argv[1])
subprocess.run(["mount", "-t", "tmpfs", "-o", "size=512k", "tmpfs", str(fs)], check=True)
shutil.copytree(sys.argv[2], fs / "run")
def snap(f):
    return {p.relative_to(f).as_posix(): p.read_bytes().hex() for p in sorted(f.rglob("*")) if p.is_file()}
before = snap(fs / "run")
fill = os.open(fs / "fill", os.O_WRONLY | os.O_CREAT)  # the disk is full
try:
    while True:
        os.write(fill, bytes(4096))
except OSError:
    os.close(fill)
def cli(*a):
    r = subprocess.run([sys.executable, "-m", "blfrun.app.cli", *a], capture_output=True, text=True)
    return [r.returncode, r.stderr]
res = {"compare": cli("compare", sys.argv[2], sys.argv[3], "--out", str(fs / "cmp")),
       "report": cli("report", str(fs / "run"))}
print(json.dumps({**res, "kept": snap(fs / "run") == before,
                  "left": sorted(p.name for p in fs.iterdir() if p.name not in ("run", "fill"))}))
"""


@pytest.mark.slow
def test_a_full_disk_leaves_no_lock_or_temporary_behind(folders, tmp_path):
    """compare and report on a full disk: one line naming what could not be written, exit 2, no ``.cmp.lock``
    (it was left empty), no temporary, the run folder unchanged."""
    unshare = ["unshare", "-m"] if os.geteuid() == 0 else ["unshare", "-rm"]
    if not shutil.which("unshare") or subprocess.run([*unshare, "true"], capture_output=True).returncode != 0:
        pytest.skip("no private mount namespace here (unshare) for a tiny tmpfs")
    fs = tmp_path / "fs"
    fs.mkdir()
    r = subprocess.run([*unshare, sys.executable, "-c", FULL_DISK, str(fs), *map(str, folders[:2])],
                       capture_output=True, text=True, timeout=300)  # fmt: skip
    if r.returncode != 0 and "mount" in r.stderr:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip().splitlines()[-1]}")
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    assert res["kept"] and res["left"] == [], res  # (an empty .cmp.lock was left)
    for what, needle in (("compare", "cannot write the comparison"), ("report", "cannot write the report")):
        code, err = res[what]
        assert code == 2 and needle in err and "No space left on device" in err, (what, err)
        assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_the_overlaid_path_draws_each_box_as_given(tmp_path):
    """Two runs of the asymmetric box: the boxes are [-0.10, 0.20] × [-0.05, 0.15] where the paths are (task frame),
    and the margins are to those faces."""
    import numpy as np
    from helpers import ROOT

    import blfrun
    from blfrun.output.compare import fig_margins, fig_path

    runs = [blfrun.simulate(blfrun.load_scenario(ROOT / "scenarios" / "asymmetric-box.toml",
                                                 {"simulation.duration": 1.0, "initial.x": x0}))
            for x0 in ([0.02, -0.01], [0.1, 0.1])]  # fmt: skip
    cmp = compare([run_folder(tmp_path, r, f"r{i}") for i, r in enumerate(runs)])
    ax = fig_path(cmp).axes[0]
    rects = [p for p in ax.patches if type(p).__name__ == "Rectangle"]
    assert rects and all(np.allclose([p.get_x(), p.get_y(), p.get_width(), p.get_height()], [-0.1, -0.05, 0.3, 0.2])
                         for p in rects)  # fmt: skip
    starts = [(ln.get_xdata()[0], ln.get_ydata()[0]) for ln in ax.lines if len(ln.get_xdata()) > 2]
    np.testing.assert_allclose(starts, [[0.02, -0.01], [0.1, 0.1]], atol=1e-15)
    assert ax.get_xlim()[0] < -0.1 and ax.get_xlim()[1] > 0.2
    lines = fig_margins(cmp).axes[0].lines
    x = runs[1].signal("x", steps=True)
    m = np.minimum(np.array([0.2, 0.15]) - x, x - np.array([-0.1, -0.05])).min(axis=1)
    np.testing.assert_allclose(lines[1].get_ydata(), m, atol=1e-15)
