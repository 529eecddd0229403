"""The bad-input catalogue (docs/bad-input.md), through the command line as a user meets it.

Every row runs ``blfrun simulate <file> --out <an existing run folder>`` and asserts: exit code 2, one line on
stderr naming the file (and the key), no traceback, and the existing run folder byte-identical afterwards. The
rows run the command line's ``main`` in this process (:func:`helpers.cli_in_process`: the code the console script
runs, without ~2 s of interpreter start and imports per row); a sample of rows, and every input that could hang a
process (a FIFO, a device), runs ``blfrun`` as a process of its own, and must say the same.
"""

from __future__ import annotations

import re
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from helpers import BLFRUN, ROOT, cli_in_process

SHORT = '[simulation]\nduration = 0.3\noutput_dt = 0.05\nengine = "reference"\n'
URDF = (ROOT / "scenarios" / "robots" / "twolink.urdf").as_posix()
URDF_ROBOT = f'[robot]\nkind = "urdf"\nurdf = "{URDF}"\nframe = "ee"\ntask_axes = [0, 1]\n'


@dataclass(frozen=True)
class Row:
    """One catalogue entry: a scenario file (plus extra files) and what the error line must contain."""

    id: str
    text: str  # the scenario file's content after the name line; SHORT is appended unless raw
    needles: tuple[str, ...]
    files: dict[str, str | bytes] = field(default_factory=dict)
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
    # was "does not exist" for a device, a FIFO and a folder; a huge or subnormal mass ended in "All-NaN slice"
    Row(
        "urdf-is-a-device",
        '[robot]\nkind = "urdf"\nurdf = "/dev/zero"\nframe = "ee"\ntask_axes = [0, 1]\n',
        ("robot: URDF file '/dev/zero' is not a regular file (a FIFO, socket or device?)",),
    ),
    Row(
        "urdf-is-a-folder",
        '[robot]\nkind = "urdf"\nurdf = "."\nframe = "ee"\ntask_axes = [0, 1]\n',
        ("robot: URDF file '", "is a folder, not a URDF file"),
    ),
    Row(
        "urdf-huge-mass",
        '[robot]\nkind = "urdf"\nurdf = "heavy.urdf"\nframe = "ee"\ntask_axes = [0, 1]\n',
        ("heavy.urdf': link 'link1': <mass value>: 1e+300 is outside the range blfrun computes with",),
        {"heavy.urdf": re.sub(r'<mass value="[^"]*"', '<mass value="1e300"', Path(URDF).read_text(), count=1)},
    ),
    Row(
        "urdf-subnormal-mass",
        '[robot]\nkind = "urdf"\nurdf = "light.urdf"\nframe = "ee"\ntask_axes = [0, 1]\n',
        ("light.urdf': link 'link1': <mass value>: 1e-310 is outside the range blfrun computes with",),
        {"light.urdf": re.sub(r'<mass value="[^"]*"', '<mass value="1e-310"', Path(URDF).read_text(), count=1)},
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
    # a control character in the name (it made a JUnit file that was not XML, and names the run folder)
    Row("control-in-name", 'name = "run\\u0001one"\n',
        ("name: name must be printable text: it holds the control character U+0001 at position 3",)),
    # strict types and the representable range (issue 12.10, 14.15, 14.20, 14.23)
    Row("bool-for-number", "[controller]\nsigma = true\n",
        ("controller.sigma: expected a number, got the boolean true",)),
    Row("quoted-number", '[controller]\nsigma = "0.01"\n', ("controller.sigma: expected a number, got the string "
                                                          "'0.01': write it without quotes",)),  # fmt: skip
    Row("overflowing-gain", "[admittance]\nk_k = 1e300\n", ("admittance.k_k: 1e+300 is outside the range blfrun "
                                                           "computes with (1e-30 ≤ |x| ≤ 1e+12, or 0)",)),  # fmt: skip
    Row("ragged-gain", "[controller]\nGamma = [[1.0, 0.0], [0.0]]\n",
        ("controller: controller.Gamma must be 2×2, got rows of lengths [2, 1]",)),
    Row("ragged-kv", "[controller]\nK_v = [[1.0, 0.0], [0.0]]\n", ("controller.K_v: a full K_v must be 2×2",)),
    Row("subnormal-mass", "[robot]\nmasses = [1e-310, 1.0]\n", ("robot.masses.0: 1e-310 is outside the range",)),
    Row("huge-duration", "[simulation]\nduration = 1e308\n", ("simulation.duration: 1e+308 is outside the range",),
        raw=True),
    Row("max-steps-overflow", "[simulation]\nmax_steps = 99999999999999999999\n",
        ("simulation.max_steps: an integer of 20 digits is outside the range",), raw=True),
    Row("too-many-samples", "[simulation]\nduration = 1.0\noutput_dt = 1e-9\n",
        ("simulation.output_dt: duration / output_dt = 1e+09 output samples", "raise output_dt"), raw=True),
    Row("samples-beyond-memory", "[simulation]\nduration = 19.99\noutput_dt = 1e-5\n",  # was accepted, then 5.5 GB
        ("simulation.output_dt: duration / output_dt = 2e+06 output samples (≈ 5.96 GiB of memory), more than the "
         "6.5e+05 accepted",), raw=True),  # fmt: skip
    Row("output-dt-beyond-duration", "[simulation]\nduration = 1.0\noutput_dt = 2.0\n",
        ("simulation.output_dt: the output spacing 2 s exceeds the duration 1 s",), raw=True),
    Row("sweep-file-as-scenario", 'base = "paper.toml"\n[grid]\n"controller.sigma" = [0.0, 0.01]\n',
        ("base: this is a sweep file (it has `base`), not a scenario: run it with `blfrun sweep`",), raw=True),
    Row(
        "csv-overflowing-value",
        '[force]\nkind = "csv"\npath = "big.csv"\n',
        ("force: force CSV file", "big.csv, line 2, column 'f_e_1': '1e308' is not a finite number within ±1e+12"),
        {"big.csv": "t,f_e_1,f_e_2\n0,1e308,2\n1,1,3\n"},
    ),
    Row(
        "csv-latin-1",
        '[force]\nkind = "csv"\npath = "latin.csv"\n',
        ("force: force CSV file", "latin.csv is not UTF-8 text (byte 0xe9 at offset 6); save it as UTF-8"),
        {"latin.csv": "t,f_e_\xe9,f_e_2\n0,1,2\n".encode("latin-1")},
    ),
    Row(
        "csv-long-cell",
        '[force]\nkind = "csv"\npath = "long.csv"\n',
        ("force: force CSV file", "long.csv, line 2: field larger than field limit"),
        {"long.csv": "t,f_e_1,f_e_2\n" + "1" * 200_000 + ",1,2\n"},
    ),
    Row(
        "csv-is-a-folder",
        '[force]\nkind = "csv"\npath = "."\n',
        ("force: force CSV file", "is a folder, not a force CSV file"),
    ),
    Row(
        "csv-too-many-rows",
        '[force]\nkind = "csv"\npath = "rows.csv"\n',
        ("force: force CSV file", "rows.csv: more than 200,000 data rows; resample it"),
        {"rows.csv": "t,f_e_1,f_e_2\n" + "".join(f"{i},0,0\n" for i in range(200_001))},
    ),
    Row(  # was accepted: 200,000 waypoints took 3.1 GB and 141 s, and the cost grew with every waypoint
        "too-many-waypoints",
        "[trajectory]\nkind = \"waypoints\"\ntimes = [" + ", ".join(map(str, range(50_001))) + "]\npoints = ["
        + ", ".join(["0.0"] * 50_001) + "]\n",
        ("trajectory.times: 50,001 waypoints, more than the 50,000 accepted", "thin them out"),
    ),
    Row(  # was accepted: a sum's cost was quadratic in its terms (20,000 terms: 92 s to validate, 235 s to run 5 s)
        "too-many-sum-terms",
        "[force]\nkind = \"sum\"\nterms = [" + ", ".join(['{kind = "constant", amplitude = 0.0}'] * 9_000)
        + ', {kind = "sum", terms = [' + ", ".join(['{kind = "step"}'] * 1_001) + "]}]\n",
        ("force.terms: 10,001 terms (nested sums' included), more than the 10,000 accepted",),
    ),
    Row(  # was accepted by validate, then simulate's "LinAlgError: Singular matrix"
        "sample-rate-below-horizon",
        "[departures]\nsample_rate = 1e-10\n",
        ("departures.sample_rate: 1e-10 Hz takes less than one controller sample in the duration 0.3 s",),
    ),
    Row(  # was exit 3, RecursionError (tomllib itself recurses)
        "deep-nesting",
        "[controller]\nsigma = " + "[" * 500 + "1" + "]" * 500 + "\n",
        ("line 3 (sigma): lists or tables nested more than 32 deep",),
    ),
    Row(  # was the five tables printed whole on the line
        "too-many-elements",
        '[[environment]]\nkind = "spring"\nstiffness = 1.0\n' * 5,
        ("environment: List should have at most 4 items", "(got a list of 5 items: [{'kind': 'spring'", "…)"),
    ),
    Row(
        "nesting-beyond-32",
        "[controller]\nsigma = " + "[" * 40 + "1" + "]" * 40 + "\n",
        ("controller.sigma: lists or tables nested more than 32 deep",),
    ),
]


def _process(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    """``blfrun *args`` as a process of its own (the console script, as a user runs it)."""
    return subprocess.run([*BLFRUN, *args], capture_output=True, text=True, cwd=cwd, timeout=300)


def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return cli_in_process(*args, cwd=cwd)


def snapshot(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def catalogue(tmp_path_factory):
    """Run every row (and the sweep row) against one existing run folder."""
    base = tmp_path_factory.mktemp("bad")
    good = base / "good.toml"
    good.write_text('name = "good"\n' + SHORT)
    run_dir = base / "run"
    r = _process("simulate", str(good), "--out", str(run_dir), "--no-report", cwd=base)
    assert r.returncode == 0, r.stderr
    before = snapshot(run_dir)
    jobs: dict[str, tuple[Path, list[str]]] = {}
    for row in CATALOGUE:
        d = base / row.id
        d.mkdir()
        for name, text in row.files.items():
            (d / name).write_bytes(text if isinstance(text, bytes) else text.encode())
        p = d / "s.toml"
        name = 'name = ""\n' if row.id == "empty-name" else "" if row.text.startswith("name") else \
            f'name = "{row.id}"\n'  # fmt: skip
        p.write_text(name + row.text + ("" if row.raw else SHORT))
        jobs[row.id] = (p, ["simulate", str(p), "--out", str(run_dir), "--no-report"])
    jobs["missing-file"] = (base / "nope.toml", ["simulate", str(base / "nope.toml"), "--out", str(run_dir)])
    sweep = base / "sweep.toml"
    sweep.write_text('name = "typo"\nbase = "good.toml"\n[grid]\n"controller.sigmaa" = [0.0, 0.01]\n')
    jobs["sweep-unknown-path"] = (sweep, ["sweep", str(sweep), "--out", str(base / "sweep-out"), "--no-report"])
    jobs["force-does-not-help"] = (jobs["jacobian-stretched"][0], [*jobs["jacobian-stretched"][1], "--force"])
    results = {k: (d, _cli(*cmd, cwd=d.parent)) for k, (d, cmd) in jobs.items()}
    return results, run_dir, before, jobs


def _assert_clean_error(path: Path, r: subprocess.CompletedProcess, needles: tuple[str, ...]) -> None:
    err = r.stderr
    assert r.returncode == 2, (r.returncode, r.stdout, err)
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert err.startswith("error: ") and str(path) in err, err
    for needle in needles:
        assert needle in err, (needle, err)


@pytest.mark.parametrize("row", CATALOGUE, ids=lambda r: r.id)
@pytest.mark.xdist_group("bad-input-catalogue")  # one worker builds the module fixture, not every worker
def test_catalogue_row(catalogue, row):
    results, run_dir, before, _jobs = catalogue
    path, r = results[row.id]
    _assert_clean_error(path, r, row.needles)
    assert snapshot(run_dir) == before


@pytest.mark.xdist_group("bad-input-catalogue")  # one worker builds the module fixture, not every worker
def test_missing_scenario_file(catalogue):
    results, run_dir, before, _jobs = catalogue
    path, r = results["missing-file"]
    _assert_clean_error(path, r, ("file not found",))
    assert snapshot(run_dir) == before


@pytest.mark.xdist_group("bad-input-catalogue")  # one worker builds the module fixture, not every worker
def test_force_does_not_let_bad_input_touch_results(catalogue):
    results, run_dir, before, _jobs = catalogue
    path, r = results["force-does-not-help"]
    _assert_clean_error(path, r, ("stretched",))
    assert snapshot(run_dir) == before


@pytest.mark.xdist_group("bad-input-catalogue")  # one worker builds the module fixture, not every worker
def test_sweep_axis_naming_a_path_that_does_not_exist(catalogue):
    results, _, _, _jobs = catalogue
    path, r = results["sweep-unknown-path"]
    if "No such command 'sweep'" in r.stderr:
        pytest.skip("the sweep command is not in this CLI yet")
    _assert_clean_error(path, r, ("controller.sigmaa", "unknown key (did you mean 'sigma'?)", "run 0"))
    assert not (path.parent / "sweep-out").exists()


#: rows run again as processes of their own: a TOML error, a build-time hypothesis, a URDF device, the sweep
PROCESS_ROWS = ("toml-syntax", "assumption-1", "urdf-is-a-device", "sweep-unknown-path")


@pytest.mark.xdist_group("bad-input-catalogue")
def test_rows_run_as_processes_say_what_they_say_in_process(catalogue):
    """The in-process rows are what the console script says: the same exit code and the same stderr."""
    results, run_dir, before, jobs = catalogue
    for key in PROCESS_ROWS:
        path, cmd = jobs[key]
        r = _process(*cmd, cwd=path.parent)
        assert (r.returncode, r.stderr) == (results[key][1].returncode, results[key][1].stderr), key
    assert snapshot(run_dir) == before


def test_debug_shows_the_traceback_of_a_build_error(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text("[task]\nk_c = 0.3\n")
    r = _process("--debug", "validate", str(p), cwd=tmp_path)  # the traceback the interpreter prints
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


# --- inputs that are not regular files, encodings, overrides (issue 14.10, 14.19, 12.1) ------------------------


@pytest.mark.parametrize("kind", [pytest.param("folder", marks=pytest.mark.slow), "fifo",
                                  pytest.param("device", marks=pytest.mark.slow)])  # fifo: the one that could hang
def test_a_scenario_path_that_is_not_a_regular_file_is_refused_without_hanging(tmp_path, kind):
    import os

    if kind == "folder":
        path, needle = tmp_path / "folder.toml", "is a folder, not a scenario file"
        path.mkdir()
    elif kind == "fifo":
        path, needle = tmp_path / "pipe.toml", "is not a regular file (a FIFO, socket or device?)"
        os.mkfifo(path)
    else:
        path, needle = Path("/dev/zero"), "is not a regular file"
    for cmd in ("validate", "simulate"):
        r = _process(cmd, str(path), cwd=tmp_path)  # the 300 s timeout would fail a hang
        _assert_clean_error(path, r, (needle,))


def test_a_sweep_whose_base_is_a_device_is_refused(tmp_path):
    sweep = tmp_path / "sw.toml"
    sweep.write_text('name = "sw"\nbase = "/dev/zero"\n[grid]\n"controller.sigma" = [0.0, 0.01]\n')
    r = _process("sweep", str(sweep), "--out", str(tmp_path / "out"), "--no-report", cwd=tmp_path)
    _assert_clean_error(sweep, r, ("base: cannot read base scenario '/dev/zero': is not a regular file",))
    assert not (tmp_path / "out").exists()


def test_a_utf8_byte_order_mark_is_accepted(tmp_path):
    p = tmp_path / "bom.toml"
    p.write_bytes(b"\xef\xbb\xbf" + ('name = "bom"\n' + SHORT).encode())
    r = _cli("validate", str(p), cwd=tmp_path)
    assert r.returncode == 0, r.stderr


def test_a_scenario_that_is_not_utf8_names_the_file(tmp_path):
    p = tmp_path / "latin.toml"
    p.write_bytes('description = "caf\xe9"\n'.encode("latin-1"))
    _assert_clean_error(p, _cli("validate", str(p), cwd=tmp_path), ("is not UTF-8 text (byte 0xe9 at offset 18)",))


@pytest.mark.parametrize(
    ("override", "needles"),
    [
        ("controller.sigam=0", ("controller.sigam: unknown key (did you mean 'sigma'?)",
                                "(from the override controller.sigam=0)")),  # fmt: skip
        ("controler.sigma=0", ("controler: unknown key (did you mean 'controller'?)",)),
        ("controller.sigma=fast",
         ("controller.sigma: Input should be a valid number", 'override controller.sigma="fast"')),
        ("controller.sigma=-1", ("controller.sigma: Input should be greater than or equal to 0",)),
        ("controller.sigma.x=1", ("controller.sigma.x: override: controller.sigma is a value, not a table",)),
        ("initial.x[5]=0", ("initial.x[5]: override:", "indexes a list that neither the base nor its defaults hold")),
        ("force.kind=spiral", ("force: unknown kind 'spiral'",)),
        # were "ValueError: TOML cannot hold inf here" (exit 2 without the file) and TypeError (exit 3)
        ("controller.sigma=1e400", ("controller.sigma: not a finite number (got inf) (from the override",)),
        ("controller.sigma=nan", ("controller.sigma: not a finite number (got nan)",)),
        ("controller.sigma=1979-05-27", ("controller.sigma: a TOML date or time (1979-05-27) is not a scenario",)),
        ("controller.sigma=" + "[" * 40 + "1" + "]" * 40, ("controller.sigma: lists or tables nested more than 32",)),
    ],
)
def test_a_bad_override_names_the_path_and_the_closest_key(tmp_path, override, needles):
    p = tmp_path / "s.toml"
    p.write_text('name = "s"\n' + SHORT)
    for args in (["validate", str(p), "--set", override], ["simulate", str(p), override, "--out", str(tmp_path / "o")]):
        _assert_clean_error(p, _cli(*args, cwd=tmp_path), needles)
    assert not (tmp_path / "o").exists()


def test_an_override_nested_too_deeply_to_parse_is_a_usage_error(tmp_path):
    """500 nested brackets in --set: was exit 3, RecursionError."""
    p = tmp_path / "s.toml"
    p.write_text('name = "s"\n' + SHORT)
    r = _cli("validate", str(p), "--set", "controller.sigma=" + "[" * 2000 + "1" + "]" * 2000, cwd=tmp_path)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert "controller.sigma: lists or tables nested more than 32 deep" in r.stderr, r.stderr


@pytest.mark.parametrize("option", ["--grid", "--set"])
def test_a_date_in_a_command_line_sweep_is_refused(tmp_path, option):
    """Was exit 3, ``TypeError: Object of type date is not JSON serializable``."""
    p = tmp_path / "s.toml"
    p.write_text('name = "s"\n' + SHORT)
    axes = ["--grid", "controller.sigma=0,1979-05-27"] if option == "--grid" else [
        "--grid", "controller.sigma=0,0.01", "--set", "controller.kappa_z=1979-05-27"]  # fmt: skip
    r = _cli("sweep", str(p), *axes, "--out", str(tmp_path / "out"), "--no-report", cwd=tmp_path)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    assert "a TOML date or time (1979-05-27) is not a scenario value" in r.stderr, r.stderr
    assert not (tmp_path / "out").exists()


def test_a_sweep_nested_too_deeply_is_refused(tmp_path):
    """Was exit 3, RecursionError."""
    (tmp_path / "good.toml").write_text('name = "good"\n' + SHORT)
    sweep = tmp_path / "sw.toml"
    sweep.write_text('name = "sw"\nbase = "good.toml"\n[grid]\n"controller.sigma" = ' + "[" * 500 + "1" + "]" * 500)
    r = _cli("sweep", str(sweep), "--out", str(tmp_path / "out"), "--no-report", cwd=tmp_path)
    _assert_clean_error(sweep, r, ('line 4 ("controller.sigma"): lists or tables nested more than 32 deep',))


@pytest.mark.parametrize("exc", [RecursionError, MemoryError])
def test_main_turns_recursion_and_memory_errors_into_exit_2(monkeypatch, capsys, exc):
    """The last line of defence of ``blfrun.app.cli.main``: input that exhausts the stack or memory is bad input."""
    from blfrun.app import cli
    def boom(**_kw):
        raise exc("boom")

    monkeypatch.setattr(cli, "app", boom)
    with pytest.raises(SystemExit) as e:
        cli.main(["validate", "x.toml"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("error: the input is ") and exc.__name__ in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("kind", ["fifo", "too-large"])
def test_a_urdf_that_is_a_fifo_or_too_large_is_refused_unread(tmp_path, kind):
    """Was "does not exist" (FIFO) or a parse of hundreds of MB; refused by stat before parsing."""
    import os

    u = tmp_path / "r.urdf"
    if kind == "fifo":
        os.mkfifo(u)
        needle = "r.urdf' is not a regular file (a FIFO, socket or device?)"
    else:
        with open(u, "wb") as fh:
            fh.truncate(300 * 2**20)  # sparse: nothing is written
        needle = "r.urdf' is 300.0 MiB, larger than the 64 MiB accepted for a URDF file"
    p = tmp_path / "s.toml"
    p.write_text('name = "s"\n[robot]\nkind = "urdf"\nurdf = "r.urdf"\nframe = "ee"\ntask_axes = [0, 1]\n' + SHORT)
    _assert_clean_error(p, (_process if kind == "fifo" else _cli)("validate", str(p), cwd=tmp_path), (needle,))
