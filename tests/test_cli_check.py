"""`blfrun check` (exit codes 0 / 1 / 2, the table, JUnit XML) and `blfrun report`."""

from __future__ import annotations

import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
from run_helpers import edit_series, run_folder, short_run
from typer.testing import CliRunner

from blfrun.checks import check_names
from blfrun.cli import app, main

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


def test_console_script_exit_codes(good_folder, bad_folder, tmp_path):
    """The console script's entry point (not CliRunner; it ends the process with ``os._exit``) propagates the
    exit codes and flushes what the command printed."""

    def run(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-c", "from blfrun.cli import entry; entry()", *args],
                              capture_output=True, text=True)  # fmt: skip

    good = run("check", str(good_folder))
    assert good.returncode == 0 and "as expected" in good.stdout, good
    assert run("check", str(bad_folder)).returncode == 1
    missing = run("check", str(tmp_path / "nope.toml"))
    assert missing.returncode == 2 and "nope.toml" in missing.stderr, missing
    assert run("check").returncode == 2
    closed = subprocess.run([sys.executable, "-c", "from blfrun.cli import entry; entry()", "check",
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
    cli = [sys.executable, "-m", "blfrun.cli"]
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


def test_two_scenarios_of_one_name_under_out_are_refused_before_anything_runs(tmp_path, capsys):
    """`check a.toml b.toml --out D` with one `name`: refused up front (it simulated and published the first, then
    refused the second part-way, without JUnit), one line naming both files, `name` and the folder."""
    a, b = tmp_path / "a.toml", tmp_path / "b.toml"
    a.write_text('name = "same"\n[simulation]\nduration = 0.2\n')
    b.write_text('name = "same"\n[simulation]\nduration = 0.3\n')
    out, xml = tmp_path / "D", tmp_path / "j.xml"
    with pytest.raises(SystemExit) as exit_:
        main(["check", str(a), str(b), "--out", str(out), "--junit", str(xml)])
    assert exit_.value.code == 2
    stdout, stderr = capsys.readouterr()
    (line,) = stderr.strip().splitlines()
    assert line == (f"error: {b}: name: 'same': this scenario has the name of {a}, so --out {out} would publish both "
                    f"to {out / 'same'}; give each scenario its own name (or check them without --out)")  # fmt: skip
    assert not out.exists() and not xml.exists() and stdout == ""
