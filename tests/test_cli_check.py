"""`blfrun check` (exit codes 0 / 1 / 2, the table, JUnit XML) and `blfrun report`."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
from helpers import BLFRUN, cli_in_process
from run_helpers import edit_series, run_folder, short_run
from typer.testing import CliRunner

from blfrun.analysis.checks import check_names
from blfrun.app.cli import app

runner = CliRunner()


@pytest.fixture(scope="module")
def good_folder(tmp_path_factory) -> Path:
    return run_folder(tmp_path_factory.mktemp("good"), short_run(2.0), "good")


@pytest.fixture
def bad_folder(tmp_path) -> Path:
    """A run folder whose saved time series leaves the box at one sample."""
    folder = run_folder(tmp_path, short_run(2.0), "bad")
    edit_series(folder, "timeseries", lambda df: df.__setitem__("x_1", df["x_1"].where(df.index != 100, 0.151)))
    return folder


def junit(path: Path) -> ET.Element:
    return ET.parse(path).getroot()


def test_check_run_folder_as_expected_exit_0(good_folder, tmp_path):
    xml = tmp_path / "j.xml"
    res = runner.invoke(app, ["check", str(good_folder), "--junit", str(xml)])
    assert res.exit_code == 0, res.output
    assert "as expected" in res.output and "theorem-1-ii" in res.output
    root = junit(xml)
    suites = root.findall("testsuite")
    assert len(suites) == 1 and suites[0].get("name") == "test"
    cases = suites[0].findall("testcase")
    assert [c.get("name") for c in cases][:3] == ["assumption-1", "initial-in-box", "jacobian-nonsingular"]
    assert len(cases) == len(check_names()) and root.get("failures") == "0" and root.get("errors") == "0"
    assert all(c.find("system-out") is not None for c in cases)


def test_check_not_as_expected_exit_1_with_a_junit_failure(good_folder, bad_folder, tmp_path):
    xml = tmp_path / "j.xml"
    res = runner.invoke(app, ["check", str(good_folder), str(bad_folder), "--junit", str(xml)])
    assert res.exit_code == 1, res.output
    assert "FAIL theorem-1-ii" in res.output and "NOT as expected" in res.output
    root = junit(xml)
    assert root.get("tests") == str(2 * len(check_names())) and root.get("failures") == "1"
    failing = [c for c in root.iter("testcase") if c.find("failure") is not None]
    assert [(c.get("classname"), c.get("name")) for c in failing] == [("blfrun.test", "theorem-1-ii")]
    assert "expected passed" in failing[0].find("failure").get("message")


def test_not_required_not_applicable_is_skipped(tmp_path):
    toml = tmp_path / "req.toml"
    toml.write_text('name = "req"\n[simulation]\nduration = 1.5\n'
                    '[checks]\nrequired = ["theorem-1-ii", "run-status"]\n')  # fmt: skip
    xml = tmp_path / "j.xml"
    res = runner.invoke(app, ["check", str(toml), "--junit", str(xml)])
    assert res.exit_code == 0, res.output
    root = junit(xml)
    skipped = {c.get("name") for c in root.iter("testcase") if c.find("skipped") is not None}
    assert "corollary-1" in skipped and "theorem-1-ii" not in skipped
    assert root.get("skipped") == str(len(check_names()) - 2)  # every check but the two required


def test_the_time_of_each_input_includes_building_it_and_is_never_a_bare_zero(good_folder, tmp_path):
    """`blfrun check` printed "[0.0 s]" for inputs whose validation and set-up took seconds (built before the clock
    started) and for a run folder read in milliseconds."""
    import re

    from blfrun.app.ci import load_target, run_target

    toml = tmp_path / "s.toml"
    toml.write_text('name = "s"\n[simulation]\nduration = 0.5\n')
    target = load_target(toml)
    assert target.prepared_s > 0
    assert run_target(target).seconds >= target.prepared_s
    res = runner.invoke(app, ["check", str(good_folder)])
    (line,) = [ln for ln in res.output.splitlines() if ln.startswith("test (")]
    seconds = re.search(r"\[([0-9.e-]+) s\]$", line)
    assert seconds and float(seconds[1]) > 0 and "[0.0 s]" not in line, line


def test_scenario_expected_failure_is_as_expected(tmp_path):
    """A scenario declaring that the constraint breaks: exit 0 when it does."""
    toml = tmp_path / "abl.toml"
    toml.write_text(
        'name = "abl"\n[initial]\nx = [0.14, 0.0]\n[controller]\nbarrier = "constant"\n'
        '[force]\nkind = "step"\ntime = 0.5\namplitude = [8.0, 0.0]\n[simulation]\nduration = 4.0\n'
        '[checks]\nexpect_status = "barrier-crossed"\n[checks.expect]\ntheorem-1-ii = "failed"\nremark-1 = "failed"\n'
    )
    res = runner.invoke(app, ["check", str(toml)])
    assert res.exit_code == 0, res.output
    assert "run barrier-crossed" in res.output and "as expected" in res.output


@pytest.mark.parametrize(
    "make",
    [
        lambda p: p / "missing.toml",
        lambda p: (p / "empty").mkdir() or p / "empty",
        lambda p: (p / "bad.toml").write_text("name = [") and p / "bad.toml",
        lambda p: (p / "unknown.toml").write_text("[checks.expect]\nno-such-check = 'passed'\n") and p / "unknown.toml",
    ],
)
def test_invalid_input_exit_2(tmp_path, make):
    target = make(tmp_path)
    xml = tmp_path / "j.xml"
    res = runner.invoke(app, ["check", str(target), "--junit", str(xml)])
    assert res.exit_code == 2, res.output
    errors = [c for c in junit(xml).iter("testcase") if c.find("error") is not None]
    assert len(errors) == 1


@pytest.mark.slow
def test_console_script_exit_codes(good_folder, bad_folder, tmp_path):
    """The console script's entry point (not CliRunner; it ends the process with ``os._exit``) propagates the
    exit codes and flushes what the command printed."""

    def run(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-c", "from blfrun.app.cli import entry; entry()", *args],
                              capture_output=True, text=True)  # fmt: skip

    good = run("check", str(good_folder))
    assert good.returncode == 0 and "as expected" in good.stdout, good
    assert run("check", str(bad_folder)).returncode == 1
    missing = run("check", str(tmp_path / "nope.toml"))
    assert missing.returncode == 2 and "nope.toml" in missing.stderr, missing
    assert run("check").returncode == 2
    closed = subprocess.run([sys.executable, "-c", "from blfrun.app.cli import entry; entry()", "check",
                             str(good_folder)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            close_fds=True, preexec_fn=lambda: os.close(1))  # fmt: skip
    assert closed.returncode == 0 and "Traceback" not in closed.stderr, closed.stderr  # stdout closed: no flush


def test_check_list():
    res = runner.invoke(app, ["check", "--list"])
    assert res.exit_code == 0 and "lyapunov-certificate" in res.output and "corollary-1" in res.output


def test_report_command(good_folder, tmp_path):
    import shutil

    folder = tmp_path / "r"
    shutil.copytree(good_folder, folder)
    res = runner.invoke(app, ["report", str(folder)])
    assert res.exit_code == 0, res.output
    assert (folder / "report.html").is_file() and (folder / "figures" / "fig6_errors.png").is_file()
    assert runner.invoke(app, ["report", str(tmp_path)]).exit_code == 2


@pytest.mark.slow
def test_ci_is_not_green_when_the_theorem_could_not_be_judged(tmp_path):
    """The false greens of CI: a run that did not finish (solver-failed with the README's required list,
    precision-lost without declaring it) or never started, and an empty required list; real processes."""
    required = '[checks]\nrequired = ["theorem-1-ii", "lyapunov-certificate"]\n'
    cases = {
        "stopped": "[simulation]\nmax_steps = 20\nduration = 2.0\n" + required,
        "precision": '[force]\nkind = "pulse"\namplitude = [3.0, 6.0]\n' + required,
        "infeasible": '[controller]\nbarrier = "constant"\n[initial]\nx = [0.0, 0.0]\n[simulation]\nduration = 1.0\n'
        + required,
    }
    files = []
    for name, body in cases.items():
        (f := tmp_path / f"{name}.toml").write_text(f'name = "{name}"\n{body}')
        files.append(str(f))
    cli = BLFRUN
    r = subprocess.run([*cli, "check", *files, "--junit", str(tmp_path / "j.xml")], capture_output=True, text=True,
                       timeout=300)  # fmt: skip
    assert r.returncode == 1, r.stdout + r.stderr
    heads = [line for line in r.stdout.splitlines() if line.startswith(tuple(cases))]
    assert len(heads) == 3 and all("NOT as expected" in h and "not evaluated" in h for h in heads), heads
    failures = {c.get("name") for c in junit(tmp_path / "j.xml").iter("testcase") if c.find("failure") is not None}
    assert {"run-status", "theorem-1-ii"} <= failures
    r = subprocess.run([*cli, "simulate", files[0], "--no-report", "--out", str(tmp_path / "out")],
                       capture_output=True, text=True, timeout=300)  # fmt: skip
    assert r.returncode == 1 and "NOT as expected" in r.stdout, r.stdout + r.stderr
    (empty := tmp_path / "empty.toml").write_text('name = "empty"\n[checks]\nrequired = []\n')
    r = subprocess.run([*cli, "check", str(empty)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "checks.required" in r.stderr and str(empty) in r.stderr, r.stderr


# --- outputs: never an input, never inside a run or sweep folder; a closed stdout changes nothing -----------------


def _main(capsys, *args: str) -> tuple[int, str]:
    """``blfrun ARGS`` in this process (main: the exit code and stderr as the console script gives them)."""
    from blfrun.app import cli
    with pytest.raises(SystemExit) as e:
        cli.main(list(args))
    return e.value.code, capsys.readouterr().err


@pytest.fixture(scope="module")
def a_sweep(tmp_path_factory) -> Path:
    """A real sweep folder (one run)."""
    from sweep_helpers import write_sweep

    from blfrun.app.sweep import run_sweep

    tmp = tmp_path_factory.mktemp("sweep")
    return run_sweep(write_sweep(tmp, ""), tmp / "SWEEP", "serial", progress=False, report=False).out_dir


def test_junit_and_out_never_overwrite_an_input_or_write_into_a_run_or_sweep_folder(tmp_path, capsys, good_folder,
                                                                                    a_sweep):  # fmt: skip
    (tmp_path / "s").mkdir()
    scen = tmp_path / "s" / "p1.toml"
    scen.write_text('name = "p1"\n[simulation]\nduration = 0.2\nengine = "reference"\n')
    os.link(scen, tmp_path / "s" / "hard.toml")
    guarded = [scen, good_folder / "summary.json", a_sweep / "sweep.json"]
    before = [p.read_bytes() for p in guarded]
    D = tmp_path / "D"
    for inputs, option, path in (
        ([scen], "--junit", scen),
        ([scen], "--junit", tmp_path / "s" / "x" / ".." / "p1.toml"),
        ([scen], "--junit", tmp_path / "s" / "hard.toml"),  # a hard link of the input
        ([good_folder], "--junit", good_folder / "summary.json"),
        ([scen], "--junit", good_folder / "summary.json"),
        ([scen], "--junit", a_sweep / "sweep.json"),
        ([scen], "--junit", a_sweep / "records" / "j.xml"),
        ([scen, "--out", D], "--junit", D / "p1" / "j.xml"),  # inside the run folder check --out publishes
        ([scen], "--out", a_sweep),
        ([scen], "--out", good_folder),
    ):
        code, err = _main(capsys, "check", *map(str, inputs), option, str(path))
        assert code == 2 and err.startswith(f"error: {option} {path}: ") and err.count("\n") == 1, (path, err)
    assert [p.read_bytes() for p in guarded] == before and not D.exists() and not (tmp_path / "s" / "x").exists()


@pytest.mark.slow  # a process with a closed pipe
def test_a_closed_stdout_loses_neither_the_junit_nor_the_verdict(good_folder, bad_folder, tmp_path):
    """``blfrun check … --junit j.xml | head -1`` with the reader gone before the first line: the JUnit file is
    written, the exit code is the verdict's (0 as expected, 1 not), nothing on stderr."""
    procs = {}
    for which, folder in (("0", good_folder), ("1", bad_folder)):  # both at once: the test waits for one
        procs[which] = subprocess.Popen([*BLFRUN, "check", str(folder), "--junit",
                                         str(tmp_path / f"{which}.xml")], stdout=subprocess.PIPE,
                                        stderr=subprocess.PIPE)  # fmt: skip
        procs[which].stdout.close()  # a real pipe, closed early: every write to it meets EPIPE
    for which, proc in procs.items():
        err = proc.stderr.read().decode()
        assert proc.wait(timeout=300) == int(which) and err == "", (which, err)
        assert junit(tmp_path / f"{which}.xml").get("failures") == which


def _scenario(path: Path, name: str, duration: float = 0.2) -> Path:
    path.write_text(f'name = "{name}"\n[simulation]\nduration = {duration}\nengine = "reference"\n')
    return path


@pytest.mark.slow
def test_two_scenarios_of_the_same_name_under_one_out_the_second_is_its_error_the_rest_run(tmp_path, capsys):
    """``check a.toml b.toml c.toml --out D --junit j.xml``, a and b both named p1: b is that input's error (exit
    2, one line naming it, the name and the input that has the folder), a and c run and are published, the JUnit
    file is written. (Before, b was refused part-way: exit 2, no JUnit file, c never evaluated.)"""
    a, b = _scenario(tmp_path / "a.toml", "p1"), _scenario(tmp_path / "b.toml", "p1", 0.3)
    c = _scenario(tmp_path / "c.toml", "p3")
    D, xml = tmp_path / "D", tmp_path / "j.xml"
    code, err = _main(capsys, "check", str(a), str(b), str(c), "--out", str(D), "--junit", str(xml))
    assert code == 2 and err.count("\n") == 1 and err.startswith(f"error: {b}: name: 'p1'") and str(a) in err, err
    suites = junit(xml).findall("testsuite")
    assert [s.get("name") for s in suites] == ["p1", "p1", "p3"]
    assert [s.get("errors") for s in suites] == ["0", "1", "0"] and suites[2].get("tests") != "0"
    assert sorted(os.listdir(D)) == ["p1", "p3"] and "duration = 0.2" in (D / "p1" / "scenario.toml").read_text()
    code, err = _main(capsys, "check", str(a), str(a), "--out", str(D))  # the same scenario twice: reruns in place
    assert code in (0, 1) and err == "", err


def test_a_control_character_in_a_name_still_makes_well_formed_junit(tmp_path, capsys):
    from blfrun.output.junit import SuiteResult, junit_xml

    scen = tmp_path / "s.toml"
    scen.write_text('name = "p\\u0001q\\u001fr"\n[simulation]\nduration = 0.2\nengine = "reference"\n')
    code, err = _main(capsys, "check", str(scen), "--junit", str(tmp_path / "j.xml"))
    assert code == 2 and "name must be printable text" in err, err  # such a name is refused, as an input error
    [suite] = junit(tmp_path / "j.xml").findall("testsuite")  # (ET.parse: not well-formed before)
    assert suite.get("name") == "s" and suite.find("testcase/error") is not None
    # a lone surrogate (a file name read with surrogateescape) and U+FFFF in a message: also written escaped
    doc = junit_xml([SuiteResult("x\ufffe", "d\udcff/s.toml", error="bad \x0b\udcff \ufffftab\tok")])
    case = ET.fromstring(doc).find("testsuite/testcase/error")
    assert case.get("message") == "bad \\x0b\\udcff \\uffff" + "tab\tok" and "\\ufffe" in doc.decode()


def _asymmetric_lissajous(path: Path, amplitude: float, omega: float, phase: float) -> Path:
    """A paper scenario (40 s) on the asymmetric box [-0.10, 0.20] × [-0.15, 0.15] m (the task origin moves by
    0.05 m on axis 1; k_c = 0.15 m, βk_c = 0.1455 m) following a lissajous centred in the box."""
    path.write_text(f"""name = "{path.stem}"
[task]
origin = [0.0, 0.3]
box = [[-0.10, 0.20], [-0.15, 0.15]]
[initial]
x = [0.0, 0.0]
[trajectory]
kind = "lissajous"
center = [0.05, 0.0]
amplitude = [{amplitude!r}, 0.05]
omega = [{omega!r}, 0.5]
phase = [{phase!r}, 0.0]
""")
    return path


def test_assumption_1_on_an_asymmetric_box_is_a_bound_not_a_sample(tmp_path):
    """Issue 27: k_d of the shifted x_d was the largest of 20,001 samples of the 40 s horizon (h = 2 ms).

    * ``between``: a period of 400 h with every crest halfway between two samples; A = βk_c + 1e-6 m, so the
      samples miss the crest by A(1 − cos(π/400)) ≈ 4.5e-6 m and `assumption-1` passed (margin 3.5e-6 m) while
      the curve breaks (14);
    * ``aliased``: ω = 2π/h puts every sample at the same phase, where |x_d,1 − 0.05| = 0.1414 m, while the curve
      reaches 0.2 m > k_c from the centre (0.25 m in the task frame, beyond the face 0.2 m): x_d leaves the box, and
      `assumption-1` passed with margin 0.0041 m.

    Both are now refused before simulating (exit 2, one line each naming the file and the key), the exact crest
    in the message. On 565e783 the command exited 1 (``between`` as expected, ``aliased`` failing only its
    run status and actuation), with `assumption-1` passed on both."""
    h = 40.0 / 20000
    w = 2 * math.pi / (400 * h)
    between = _asymmetric_lissajous(tmp_path / "between.toml", 0.1455 + 1e-6, w, math.pi / 2 - w * 0.5 * h)
    aliased = _asymmetric_lissajous(tmp_path / "aliased.toml", 0.2, 2 * math.pi / h, math.asin(0.1414 / 0.2))
    xml = tmp_path / "j.xml"
    p = subprocess.run([sys.executable, "-c", "from blfrun.app.cli import entry; entry()", "check", str(between),
                        str(aliased), "--junit", str(xml), "--out", str(tmp_path / "runs")],
                       capture_output=True, text=True, timeout=600)  # fmt: skip
    assert p.returncode == 2, (p.stdout, p.stderr)
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 2 and "Traceback" not in p.stderr, p.stderr
    # in the task frame of the scenario (issue 25): the crest x_d,1 = 0.05 + 0.145501 m, and 0.05 + 0.2 m
    assert f"{between}: trajectory: x_d,1 reaches 0.195501 m" in lines[0] and "(14)" in lines[0], lines
    assert f"{aliased}: trajectory: x_d,1 reaches 0.25 m" in lines[1], lines
    errors = [c for c in junit(xml).iter("testcase") if c.find("error") is not None]
    assert len(errors) == 2 and "assumption-1" not in p.stdout


@pytest.mark.slow
def test_the_issues_ablation_of_assumption_1_runs_when_declared_and_is_refused_when_not(tmp_path):
    """Issue 25: `blfrun simulate scenarios/paper.toml --set trajectory.radius=0.149 --set 'checks.expect=
    {assumption-1 = "failed"}'` was refused with exit 2; declared, it runs as an ablation and says so (it fails on the
    old code: exit 2 either way)."""
    from helpers import ROOT

    def blfrun(*args: str) -> subprocess.CompletedProcess:
        return cli_in_process(*args)

    out = tmp_path / "run"
    args = ["simulate", str(ROOT / "scenarios" / "paper.toml"), "--set", "trajectory.radius=0.149",
            "--out", str(out), "--no-report"]  # fmt: skip
    refused = blfrun(*args)
    assert refused.returncode == 2 and "trajectory: |x_d,1| reaches 0.149 m" in refused.stderr, refused
    assert "(14)" in refused.stderr and "Traceback" not in refused.stderr and not out.exists()
    res = blfrun(*args, "--set", 'checks.expect={assumption-1 = "failed"}')
    assert res.returncode == 0, res
    assert "as expected: the run failed what it was declared to fail (assumption-1 failed)" in res.stdout
    table = blfrun("check", str(out))
    assert table.returncode == 0, table
    rows = {line.split()[1]: line for line in table.stdout.splitlines() if line.startswith(("  ok", "  --"))}
    assert rows["assumption-1"].split()[2:6] == ["failed", "-0.0035", "m", ">"], rows["assumption-1"]
    for name in ("theorem-1-i", "lyapunov-34", "lyapunov-certificate"):  # need Assumption 1: never a green
        assert "not-applicable" in rows[name], rows[name]
    assert "passed" in rows["theorem-1-ii"]  # a fact of the run, judged as ever


def test_a_start_outside_the_box_declared_is_an_infeasible_start_as_expected(tmp_path):
    toml = tmp_path / "outside.toml"
    toml.write_text(
        'name = "outside"\n[initial]\nx = [-0.16, -0.145]\n[simulation]\nduration = 1.0\n'
        '[checks]\nexpect_status = "infeasible-start"\nrequired = ["initial-in-box"]\n'
        '[checks.expect]\ninitial-in-box = "failed"\ntheorem-1-ii = "not-evaluated"\n'
    )
    res = runner.invoke(app, ["check", str(toml)])
    assert res.exit_code == 0, res.output
    assert "as expected: the run failed what it was declared to fail (initial-in-box failed, run infeasible-start" \
        in res.output
    assert "|x_1(0)| = 0.16 ≥ k_c = 0.15 (condition (36)), as declared" in res.output  # the not-evaluated rows
    toml.write_text(toml.read_text().replace('initial-in-box = "failed"\n', ""))
    refused = runner.invoke(app, ["check", str(toml)])
    assert refused.exit_code == 2 and "(36)" in refused.output, refused.output
