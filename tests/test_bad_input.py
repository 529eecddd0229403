"""The bad-input catalogue (docs/bad-input.md), through the command line as a user meets it.

Every row runs ``python -m blfrun.cli simulate <file> --out <an existing run folder>`` and asserts: exit code 2,
one line on stderr naming the file (and the key), no traceback, and the existing run folder byte-identical
afterwards. The subprocesses of all rows run concurrently (module fixture) to keep the suite fast.
"""

from __future__ import annotations

import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from helpers import ROOT

SHORT = '[simulation]\nduration = 0.3\noutput_dt = 0.05\nengine = "reference"\n'
URDF = (ROOT / "scenarios" / "robots" / "twolink.urdf").as_posix()
URDF_ROBOT = f'[robot]\nkind = "urdf"\nurdf = "{URDF}"\nframe = "ee"\ntask_axes = [0, 1]\n'


@dataclass(frozen=True)
class Row:
    """One catalogue entry: a scenario file (plus extra files) and what the error line must contain."""

    id: str
    text: str  # the scenario file's content after the name line; SHORT is appended unless raw
    needles: tuple[str, ...]
    files: dict[str, str] = field(default_factory=dict)
    raw: bool = False


CATALOGUE = [
    Row("toml-syntax", "[controller\nsigma = 1\n", ("TOML syntax error", "line 2, column"), raw=True),
    Row("unknown-key", "[controller]\nsigam = 0.1\n", ("controller.sigam: unknown key (did you mean 'sigma'?)",)),
    Row("unknown-section", "[controler]\nsigma = 0.1\n", ("controler: unknown key (did you mean 'controller'?)",)),
    Row("unknown-kind", '[trajectory]\nkind = "spiral"\n', ("trajectory: unknown kind 'spiral'",)),
    Row("wrong-type", '[controller]\nsigma = "fast"\n', ("controller.sigma: Input should be a valid number",)),
    Row("unit-in-value", '[admittance]\nk_m = "20 kg"\n', ("admittance.k_m", "SI units", "without a unit")),
    Row("degrees-for-radians", "[initial]\nq = [30.0, 120.0]\n", ("initial.q: |q_2| = 120 > 2π", "radians")),
    Row("non-finite", "[task]\norigin = [nan, 0.3]\n", ("task.origin.0: Input should be a finite number",)),
    Row("list-length", "[admittance]\nk_k = [100.0, 100.0, 100.0]\n", ("admittance.k_k", "1 or 2 values")),
    Row("non-positive-gain", "[controller]\nkappa_z = -4.0\n", ("controller.kappa_z", "greater than 0")),
    Row("non-positive-mass", "[robot]\nmasses = [0.0, 1.0]\n", ("robot.masses.0", "greater than 0")),
    Row("not-spd-gain", "[controller]\nK_v = [[1.0, 2.0], [2.0, 1.0]]\n", ("controller.K_v", "positive definite")),
    Row("beta-is-one", "[reference]\nbeta = 1.0\n", ("reference.beta", "less than 1")),
    Row("beta-is-zero", "[reference]\nbeta = 0.0\n", ("reference.beta", "greater than 0")),
    Row(
        "assumption-1",
        "[trajectory]\nradius = 0.149\n",
        ("trajectory: |x_d,1| reaches 0.149 m (at t = 0 s)", "β·k_c (condition (14)) = 0.1455 m by 0.0035 m"),
    ),
    Row("x0-outside-box", "[initial]\nx = [0.2, 0.0]\n", ("initial: x(0) = [0.2, 0.0] m is outside the box",)),
    Row(
        "jacobian-stretched",
        "[task]\nk_c = 0.3\n",
        ("task.k_c: the box reaches base-frame point [0.3, 0.6] m", "stretched (singular Jacobian, q2 = 0)"),
    ),
    Row(
        "jacobian-folded",
        '[task]\norigin = [0.0, 0.05]\nk_c = 0.1\n[trajectory]\nkind = "constant"\npoint = [0.0, 0.0]\n'
        "[initial]\nx = [0.0, 0.0]\n",
        ("task.k_c: the box reaches base-frame point [0.0, 0.0] m", "folded"),
    ),
    Row(
        "jacobian-urdf",
        URDF_ROBOT + '[task]\norigin = [0.0, 0.05]\nk_c = 0.1\n[trajectory]\nkind = "constant"\n'
        "point = [0.0, 0.0]\n[initial]\nx = [0.0, 0.0]\n",
        ("task.k_c: the Jacobian is singular in the box",),
    ),
    Row(
        "box-out-of-reach-urdf",
        URDF_ROBOT + "[task]\nk_c = 0.3\n[initial]\nq = [0.5236, 2.0944]\n",
        ("task.k_c: the box point", "is out of reach of the robot"),
    ),
    Row(
        "urdf-missing",
        '[robot]\nkind = "urdf"\nurdf = "missing.urdf"\nframe = "ee"\ntask_axes = [0, 1]\n',
        ("robot: URDF file '", "missing.urdf' does not exist"),
    ),
    Row(
        "urdf-malformed",
        '[robot]\nkind = "urdf"\nurdf = "bad.urdf"\nframe = "ee"\ntask_axes = [0, 1]\n',
        ("robot: could not parse URDF file '", "bad.urdf does not contain a valid URDF model"),
        {"bad.urdf": '<robot name="x"><link name="a"/>\n<joint oops\n'},
    ),
    Row(
        "csv-missing",
        '[force]\nkind = "csv"\npath = "missing.csv"\n',
        ("force: force CSV file", "missing.csv does not exist (csv.path = 'missing.csv')"),
    ),
    Row(
        "csv-malformed",
        '[force]\nkind = "csv"\npath = "bad.csv"\n',
        ("force: force CSV file", "bad.csv, line 3, column 'f_e_1': 'abc' is not a finite number"),
        {"bad.csv": "t,f_e_1,f_e_2\n0,1,2\n1,abc,3\n"},
    ),
    Row(
        "noise-without-sample-rate",
        "[departures.noise]\nx = 1e-5\n",
        ("departures: noise is drawn at each controller sample: set departures.sample_rate too",),
    ),
    Row("empty-name", "", ("name: String should have at least 1 character",), raw=True),
]


def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "blfrun.cli", *args], capture_output=True, text=True, cwd=cwd, timeout=300
    )


def snapshot(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def catalogue(tmp_path_factory):
    """Run every row (and the sweep row) concurrently against one existing run folder."""
    base = tmp_path_factory.mktemp("bad")
    good = base / "good.toml"
    good.write_text('name = "good"\n' + SHORT)
    run_dir = base / "run"
    r = _cli("simulate", str(good), "--out", str(run_dir), "--no-report", cwd=base)
    assert r.returncode == 0, r.stderr
    before = snapshot(run_dir)
    jobs: dict[str, tuple[Path, list[str]]] = {}
    for row in CATALOGUE:
        d = base / row.id
        d.mkdir()
        for name, text in row.files.items():
            (d / name).write_text(text)
        p = d / "s.toml"
        name = 'name = ""\n' if row.id == "empty-name" else f'name = "{row.id}"\n'
        p.write_text(name + row.text + ("" if row.raw else SHORT))
        jobs[row.id] = (p, ["simulate", str(p), "--out", str(run_dir), "--no-report"])
    jobs["missing-file"] = (base / "nope.toml", ["simulate", str(base / "nope.toml"), "--out", str(run_dir)])
    sweep = base / "sweep.toml"
    sweep.write_text('name = "typo"\nbase = "good.toml"\n[grid]\n"controller.sigmaa" = [0.0, 0.01]\n')
    jobs["sweep-unknown-path"] = (sweep, ["sweep", str(sweep), "--out", str(base / "sweep-out"), "--no-report"])
    jobs["force-does-not-help"] = (jobs["jacobian-stretched"][0], [*jobs["jacobian-stretched"][1], "--force"])
    with ThreadPoolExecutor(max_workers=4) as ex:
        futures = {k: ex.submit(_cli, *cmd, cwd=d.parent) for k, (d, cmd) in jobs.items()}
        results = {k: (jobs[k][0], f.result()) for k, f in futures.items()}
    return results, run_dir, before


def _assert_clean_error(path: Path, r: subprocess.CompletedProcess, needles: tuple[str, ...]) -> None:
    err = r.stderr
    assert r.returncode == 2, (r.returncode, r.stdout, err)
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert err.startswith("error: ") and str(path) in err, err
    for needle in needles:
        assert needle in err, (needle, err)


@pytest.mark.parametrize("row", CATALOGUE, ids=lambda r: r.id)
def test_catalogue_row(catalogue, row):
    results, run_dir, before = catalogue
    path, r = results[row.id]
    _assert_clean_error(path, r, row.needles)
    assert snapshot(run_dir) == before


def test_missing_scenario_file(catalogue):
    results, run_dir, before = catalogue
    path, r = results["missing-file"]
    _assert_clean_error(path, r, ("file not found",))
    assert snapshot(run_dir) == before


def test_force_does_not_let_bad_input_touch_results(catalogue):
    results, run_dir, before = catalogue
    path, r = results["force-does-not-help"]
    _assert_clean_error(path, r, ("stretched",))
    assert snapshot(run_dir) == before


def test_sweep_axis_naming_a_path_that_does_not_exist(catalogue):
    results, _, _ = catalogue
    path, r = results["sweep-unknown-path"]
    if "No such command 'sweep'" in r.stderr:
        pytest.skip("the sweep command is not in this CLI yet")
    _assert_clean_error(path, r, ("controller.sigmaa", "unknown key (did you mean 'sigma'?)", "run 0"))
    assert not (path.parent / "sweep-out").exists()


def test_debug_shows_the_traceback_of_a_build_error(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text("[task]\nk_c = 0.3\n")
    r = _cli("--debug", "validate", str(p), cwd=tmp_path)
    assert r.returncode != 0 and "Traceback" in r.stderr and "ScenarioError" in r.stderr


def test_the_catalogue_doc_names_a_test_for_every_row():
    doc = (ROOT / "docs" / "bad-input.md").read_text()
    for row in CATALOGUE:
        assert f"test_catalogue_row[{row.id}]" in doc, row.id
    for name in (
        "test_missing_scenario_file",
        "test_sweep_axis_naming_a_path_that_does_not_exist",
        "test_force_does_not_let_bad_input_touch_results",
    ):
        assert name in doc
