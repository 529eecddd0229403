"""`blfrun check` (exit codes 0 / 1 / 2, the table, JUnit XML) and `blfrun report`."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pandas as pd
import pytest
from run_helpers import run_folder, short_run
from typer.testing import CliRunner

from blfrun.checks import check_names
from blfrun.cli import app

runner = CliRunner()


@pytest.fixture(scope="module")
def good_folder(tmp_path_factory) -> Path:
    return run_folder(tmp_path_factory.mktemp("good"), short_run(2.0), "good")


@pytest.fixture
def bad_folder(tmp_path) -> Path:
    """A run folder whose saved time series leaves the box at one sample."""
    folder = run_folder(tmp_path, short_run(2.0), "bad")
    df = pd.read_csv(folder / "timeseries.csv")
    df.loc[100, "x_1"] = 0.151
    df.to_csv(folder / "timeseries.csv", index=False, float_format="%.17g")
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
      reaches 0.2 m > k_c: x_d leaves the box, and `assumption-1` passed with margin 0.0041 m.

    Both are now refused before simulating (exit 2, one line each naming the file and the key), the exact crest
    in the message. On 565e783 the command exited 1 (``between`` as expected, ``aliased`` failing only its
    run status and actuation), with `assumption-1` passed on both."""
    h = 40.0 / 20000
    w = 2 * math.pi / (400 * h)
    between = _asymmetric_lissajous(tmp_path / "between.toml", 0.1455 + 1e-6, w, math.pi / 2 - w * 0.5 * h)
    aliased = _asymmetric_lissajous(tmp_path / "aliased.toml", 0.2, 2 * math.pi / h, math.asin(0.1414 / 0.2))
    xml = tmp_path / "j.xml"
    p = subprocess.run([sys.executable, "-c", "from blfrun.cli import entry; entry()", "check", str(between),
                        str(aliased), "--junit", str(xml), "--out", str(tmp_path / "runs")],
                       capture_output=True, text=True, timeout=600)  # fmt: skip
    assert p.returncode == 2, (p.stdout, p.stderr)
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 2 and "Traceback" not in p.stderr, p.stderr
    assert f"{between}: trajectory: |x_d,1| reaches 0.145501 m" in lines[0] and "(14)" in lines[0], lines
    assert f"{aliased}: trajectory: |x_d,1| reaches 0.2 m" in lines[1], lines
    errors = [c for c in junit(xml).iter("testcase") if c.find("error") is not None]
    assert len(errors) == 2 and "assumption-1" not in p.stdout
