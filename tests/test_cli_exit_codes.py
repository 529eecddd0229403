"""Every documented exit code of every command (docs/cli.md): 0, 1, 2 and 130 on SIGINT.

The commands run the command line's ``main`` in this process (:func:`helpers.cli_in_process`), except where the
process is what is tested: SIGINT, inputs that could hang (FIFOs), the exit code of the console script itself.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
from helpers import BLFRUN, ROOT, cli_in_process

SHORT = '[simulation]\nduration = 0.5\noutput_dt = 0.05\nengine = "reference"\n'
LONG = '[simulation]\nduration = 400.0\nengine = "reference"\n'  # minutes with the reference engine


def blfrun(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return cli_in_process(*args, cwd=cwd)


def blfrun_process(*args: str, cwd: Path, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([*BLFRUN, *args], capture_output=True, text=True, cwd=cwd, timeout=timeout)


def scenario(folder: Path, name: str, text: str = "", sim: str = SHORT) -> Path:
    p = folder / f"{name}.toml"
    p.write_text(f'name = "{name}"\n{text}{sim}')
    return p


def interrupt(args: list[str], cwd: Path, after: float = 4.0, ready: Path | None = None) -> subprocess.CompletedProcess:
    """Start ``blfrun *args``, send SIGINT once it has worked for ``after`` seconds (counted from when ``ready``
    exists, if given: a fixed delay from the start is no measure of progress on a loaded machine), and wait."""
    proc = subprocess.Popen([*BLFRUN, *args], cwd=cwd, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)  # fmt: skip
    deadline = time.monotonic() + 240
    while ready is not None and not ready.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(after)
    assert proc.poll() is None, proc.communicate()
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    return subprocess.CompletedProcess(args, proc.returncode, out, err)


# --- simulate ----------------------------------------------------------------------------------------------------


def test_simulate_0_when_every_required_check_is_as_expected(tmp_path):
    r = blfrun("simulate", str(scenario(tmp_path, "ok")), "--out", str(tmp_path / "run"), "--no-report", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "Theorem 1 verified" in r.stdout and re.search(r"checks: \d+ passed, 0 failed, \d+ not applicable", r.stdout)


def test_simulate_1_when_a_required_check_is_not_as_expected(tmp_path):
    # the run ends fine, but the scenario expects the barrier to be crossed: run-status is not as expected
    p = scenario(tmp_path, "expects-crossing", '[checks]\nexpect_status = "barrier-crossed"\n')
    r = blfrun("simulate", str(p), "--out", str(tmp_path / "run"), "--no-report", cwd=tmp_path)
    assert r.returncode == 1, (r.stdout, r.stderr)
    assert "NOT as expected: run-status" in r.stdout
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["status"] == "ok"  # the run is written


def test_simulate_0_for_an_expected_failure(tmp_path):
    # the constant-barrier ablation crosses the box, as its [checks] expect
    p = ROOT / "scenarios" / "ablation-constant-barrier.toml"
    r = blfrun("simulate", str(p), "--out", str(tmp_path / "run"), "--no-report", cwd=tmp_path)
    assert r.returncode == 0, (r.stdout, r.stderr)
    assert "barrier-crossed" in r.stdout and "as expected: the run failed what it was declared to fail" in r.stdout


def test_simulate_2_on_bad_input_writes_nothing(tmp_path):
    r = blfrun("simulate", str(scenario(tmp_path, "bad", "[controller]\nsigma = -1.0\n")), "--out",
               str(tmp_path / "run"), cwd=tmp_path)  # fmt: skip
    assert r.returncode == 2 and r.stderr.startswith("error: ") and not (tmp_path / "run").exists()


@pytest.mark.slow
def test_simulate_130_on_sigint_leaves_the_run_folder_as_it_was(tmp_path):
    out = tmp_path / "run"
    assert blfrun("simulate", str(scenario(tmp_path, "long")), "--out", str(out), "--no-report",
                  cwd=tmp_path).returncode == 0  # fmt: skip
    before = (out / "summary.json").read_bytes()
    r = interrupt(["simulate", str(scenario(tmp_path, "long", sim=LONG)), "--out", str(out), "--no-report",
                   "--force"], tmp_path)  # fmt: skip
    assert r.returncode == 130, (r.stdout, r.stderr)
    assert "interrupted" in r.stderr and "Traceback" not in r.stderr
    assert (out / "summary.json").read_bytes() == before


# --- validate ----------------------------------------------------------------------------------------------------


def test_validate_0_and_2_with_one_line_per_invalid_file(tmp_path):
    good = scenario(tmp_path, "good")
    assert blfrun("validate", str(good), str(ROOT / "scenarios" / "sweeps" / "ablation.toml"),
                  cwd=tmp_path).returncode == 0  # fmt: skip
    bad1 = scenario(tmp_path, "bad1", "[controller]\nsigam = 1.0\n")
    bad2 = scenario(tmp_path, "bad2", "[controller]\nsigma = true\n")
    r = blfrun("validate", str(bad1), str(good), str(bad2), str(tmp_path / "missing.toml"), cwd=tmp_path)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 3 and "bad1.toml" in lines[0] and "bad2.toml" in lines[1] and "missing.toml" in lines[2]
    assert "good.toml: ok" in r.stdout


def test_validate_applies_overrides(tmp_path):
    good = scenario(tmp_path, "good")
    r = blfrun("validate", str(good), "controller.sigma=0", "--set", "force.kind=none", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    r = blfrun("validate", str(good), "--set", "reference.beta=1.5", cwd=tmp_path)
    assert r.returncode == 2 and "reference.beta" in r.stderr and "override reference.beta=1.5" in r.stderr


# --- check -------------------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_check_evaluates_every_input_and_2_wins_over_1(tmp_path):
    good = scenario(tmp_path, "good")
    failing = scenario(tmp_path, "failing", '[checks]\nexpect_status = "barrier-crossed"\n')
    invalid = scenario(tmp_path, "invalid", "[controller]\nsigam = 1.0\n")
    missing = tmp_path / "missing.toml"
    xml = tmp_path / "j.xml"
    r = blfrun("check", str(good), str(invalid), str(failing), str(missing), "--junit", str(xml), cwd=tmp_path)
    assert r.returncode == 2, (r.stdout, r.stderr)
    errors = [line for line in r.stderr.splitlines() if line.startswith("error: ")]
    assert len(errors) == 2 and "invalid.toml" in errors[0] and "missing.toml" in errors[1]
    assert "good (" in r.stdout and "failing (" in r.stdout  # the valid ones still ran
    root = ET.parse(xml).getroot()
    names = [s.get("name") for s in root.findall("testsuite")]
    assert names == ["good", "invalid", "failing", "missing"]
    assert root.get("errors") == "2" and root.get("failures") == "1"
    # without the invalid inputs: 1; with only the good one: 0
    assert blfrun("check", str(good), str(failing), cwd=tmp_path).returncode == 1
    assert blfrun("check", str(good), cwd=tmp_path).returncode == 0


def test_check_applies_overrides_to_scenarios(tmp_path):
    good = scenario(tmp_path, "good")
    r = blfrun("check", str(good), "--set", 'checks.expect_status="barrier-crossed"', cwd=tmp_path)
    assert r.returncode == 1, (r.stdout, r.stderr)


def test_check_out_does_not_overwrite_a_run_of_another_scenario(tmp_path):
    out = tmp_path / "out"
    (tmp_path / "o").mkdir()
    other = scenario(tmp_path / "o", "good", "[controller]\nsigma = 0.05\n")  # same name, another scenario
    assert blfrun("simulate", str(other), "--out", str(out / "good"), "--no-report", cwd=tmp_path).returncode == 0
    before = (out / "good" / "summary.json").read_bytes()
    r = blfrun("check", str(scenario(tmp_path, "good")), "--out", str(out), cwd=tmp_path)
    assert r.returncode == 2 and "--force" in r.stderr, (r.stdout, r.stderr)
    assert (out / "good" / "summary.json").read_bytes() == before


def test_check_an_unwritable_junit_path_is_bad_input_before_anything_runs(tmp_path):
    (tmp_path / "afile").write_text("x")
    r = blfrun("check", str(scenario(tmp_path, "good")), "--junit", str(tmp_path / "afile" / "j.xml"), cwd=tmp_path)
    assert r.returncode == 2 and "--junit" in r.stderr and "is not a folder" in r.stderr
    assert "good (" not in r.stdout


def test_check_creates_the_folders_of_the_junit_file(tmp_path):
    """As pytest's --junitxml: ``--junit reports/junit.xml`` works in a fresh clone, where reports/ is missing."""
    r = blfrun("check", str(scenario(tmp_path, "good")), "--junit", str(tmp_path / "new" / "sub" / "j.xml"),
               cwd=tmp_path)  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "new" / "sub" / "j.xml").read_text().startswith("<?xml")


@pytest.mark.slow
def test_check_130_on_sigint(tmp_path):
    r = interrupt(["check", str(scenario(tmp_path, "long", sim=LONG))], tmp_path)
    assert r.returncode == 130, (r.stdout, r.stderr)
    assert "interrupted" in r.stderr and "Traceback" not in r.stderr


# --- sweep -------------------------------------------------------------------------------------------------------


def test_sweep_0_and_2(tmp_path):
    base = scenario(tmp_path, "base")
    r = blfrun("sweep", str(base), "--grid", "controller.sigma=0,0.01", "--out", str(tmp_path / "sw"),
               "--no-report", "--executor", "serial", cwd=tmp_path)  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert "2 runs (2 executed, 0 resumed)" in r.stdout
    r = blfrun("sweep", str(base), "--grid", "controller.sigma=0,-1", "--out", str(tmp_path / "bad"),
               "--no-report", "--executor", "serial", cwd=tmp_path)  # fmt: skip
    assert r.returncode == 2 and "controller.sigma" in r.stderr and "run 1" in r.stderr


def test_sweep_130_on_sigint_keeps_finished_runs(tmp_path):
    """SIGINT once the runs are validated (validated.json written), while the first one integrates (400 s on the
    reference engine: minutes). It used to be sent 6 s after the start, which a loaded machine had not even
    reached the sweep's folder by (11 s measured): no table, no "0 executed"."""
    base = scenario(tmp_path, "base", sim=LONG)
    r = interrupt(["sweep", str(base), "--grid", "controller.sigma=0,0.01", "--out", str(tmp_path / "sw"),
                   "--no-report", "--executor", "serial"], tmp_path, after=1.0,
                  ready=tmp_path / "sw" / "validated.json")  # fmt: skip
    assert r.returncode == 130, (r.stdout, r.stderr)
    assert "interrupted" in r.stderr and "run the same command again to resume" in r.stderr
    assert "0 executed" in r.stdout and "not run yet" in r.stdout and "Traceback" not in r.stderr


# --- report, schema ----------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_report_0_and_2(tmp_path):
    assert blfrun("simulate", str(scenario(tmp_path, "ok")), "--out", str(tmp_path / "run"), "--no-report",
                  cwd=tmp_path).returncode == 0  # fmt: skip
    r = blfrun("report", str(tmp_path / "run"), cwd=tmp_path)
    assert r.returncode == 0 and (tmp_path / "run" / "report.html").is_file(), r.stderr
    r = blfrun("report", str(tmp_path), cwd=tmp_path)
    assert r.returncode == 2 and "not a run folder" in r.stderr


@pytest.mark.parametrize("args", [["schema"], ["schema", "--markdown"], ["--version"], ["--help"]])
def test_informational_commands_exit_0(tmp_path, args):
    assert blfrun(*args, cwd=tmp_path).returncode == 0


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("run")
    assert blfrun("simulate", str(scenario(tmp, "ok")), "--out", str(tmp / "run"), "--no-report",
                  cwd=tmp).returncode == 0  # fmt: skip
    return tmp / "run"


def _tamper(run_dir: Path, dest: Path, how: str) -> Path:
    import shutil

    shutil.copytree(run_dir, dest)
    summary = json.loads((dest / "summary.json").read_text())
    if how.startswith("legacy-"):  # a folder written before summary.json recorded its files
        how = how.removeprefix("legacy-")
        summary.pop("files")
        (dest / "summary.json").write_text(json.dumps(summary))
    if how == "list":
        (dest / "summary.json").write_text("[]")
    elif how == "no-scenario":
        summary.pop("scenario")
        (dest / "summary.json").write_text(json.dumps(summary))
    elif how == "check-without-status":
        summary["checks"][0].pop("status")
        (dest / "summary.json").write_text(json.dumps(summary))
    elif how == "bad-scenario":
        summary["scenario"]["controller"]["sigma"] = -1
        (dest / "summary.json").write_text(json.dumps(summary))
    elif how == "truncated":
        lines = (dest / "timeseries.csv").read_text().splitlines()
        (dest / "timeseries.csv").write_text("\n".join(lines[:3]) + "\n")
    else:  # text in the time series
        lines = (dest / "timeseries.csv").read_text().splitlines()
        lines[3] = "abc," + lines[3].split(",", 1)[1]
        (dest / "timeseries.csv").write_text("\n".join(lines) + "\n")
    return dest


@pytest.mark.parametrize(
    ("how", "needle"),
    [
        ("list", "summary.json: not a run summary"),
        ("no-scenario", "summary.json: scenario: missing"),
        ("check-without-status", "summary.json: checks.0: each check needs a name and a status"),
        ("bad-scenario", "summary.json: scenario.controller.sigma: Input should be greater than or equal to 0"),
        ("abc", "timeseries.csv: digest differs: the file was modified after the run was written"),
        ("truncated", "timeseries.csv: 11 rows expected, 2 found: the file was truncated or extended"),
        ("legacy-abc", "timeseries.csv: column 't': not numbers throughout"),
        ("legacy-truncated", "timeseries.csv: column 't': ends at 0.05 s, before the end time 0.5 s"),
    ],
)
def test_report_and_check_of_a_tampered_run_folder_exit_2(run_dir, tmp_path, how, needle):
    folder = _tamper(run_dir, tmp_path / how, how)
    for cmd in ("report", "check"):
        r = blfrun(cmd, str(folder), cwd=tmp_path)
        assert r.returncode == 2, (cmd, r.stdout, r.stderr)
        assert r.stderr.startswith("error: ") and needle in r.stderr and "Traceback" not in r.stderr, r.stderr
        assert len(r.stderr.strip().splitlines()) == 1


def test_sweep_refuses_an_absurd_worker_count(tmp_path):
    r = blfrun("sweep", str(scenario(tmp_path, "base")), "--grid", "controller.sigma=0", "--workers", "100000",
               "--out", str(tmp_path / "sw"), cwd=tmp_path)  # fmt: skip
    assert r.returncode == 2 and "--workers 100000 is more than the limit" in r.stderr
    assert not (tmp_path / "sw").exists()


@pytest.mark.slow  # the axes are tested in-process in test_sweep_spec
def test_sweep_random_and_zip_axes_from_the_command_line(tmp_path):
    r = blfrun("sweep", str(scenario(tmp_path, "base")), "--random", "n=2", "--random", "seed=3", "--random",
               "controller.sigma={low = 0.0, high = 0.1}", "--zip", "controller.kappa_z=3,4", "--zip",
               "controller.K_v=1,2", "--out", str(tmp_path / "sw"), "--no-report", "--executor", "serial",
               cwd=tmp_path)  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert "4 runs (4 executed" in r.stdout
    assert "[random]" in (tmp_path / "sw" / "sweep.toml").read_text()


def test_set_on_a_sweep_file_adds_to_its_set_table(tmp_path):
    sweep = ROOT / "scenarios" / "sweeps" / "ablation.toml"
    r = blfrun("validate", str(sweep), "--set", "simulation.duration=2.0", cwd=tmp_path)
    assert r.returncode == 0 and "(sweep " in r.stdout, r.stderr
    r = blfrun("validate", str(sweep), "--set", "simulation.duraton=2.0", cwd=tmp_path)
    assert r.returncode == 2 and "did you mean 'duration'" in r.stderr


def test_a_refused_or_invalid_ad_hoc_sweep_leaves_the_folder_s_sweep_toml_alone(tmp_path):
    base = scenario(tmp_path, "base")
    common = ("--out", str(tmp_path / "sw"), "--no-report", "--executor", "serial")
    assert blfrun("sweep", str(base), "--grid", "controller.sigma=0,0.01", *common, cwd=tmp_path).returncode == 0
    before = (tmp_path / "sw" / "sweep.toml").read_bytes()
    for grid in ("controller.sigma=0,0.04", "controller.sigma=0,-1"):  # another sweep (refused); an invalid one
        r = blfrun("sweep", str(base), "--grid", grid, *common, cwd=tmp_path)
        assert r.returncode == 2 and "Traceback" not in r.stderr, (grid, r.stderr)
        assert (tmp_path / "sw" / "sweep.toml").read_bytes() == before, grid


@pytest.mark.parametrize("kind", ["fifo", "symlink"])
def test_check_junit_and_init_refuse_a_path_that_is_not_a_regular_file(tmp_path, kind):
    """Never replaced nor written through (as root, ``--junit /dev/null`` used to replace the device)."""
    target = tmp_path / "keep.txt"
    target.write_text("mine")
    for path in (tmp_path / "j.xml", tmp_path / "init" / "paper.toml"):
        path.parent.mkdir(exist_ok=True)
        if kind == "fifo":
            os.mkfifo(path)
        else:
            path.symlink_to(target)
    r = (blfrun_process if kind == "fifo" else blfrun)("check", str(scenario(tmp_path, "good")), "--junit",
                                                       str(tmp_path / "j.xml"), cwd=tmp_path)  # fmt: skip
    assert r.returncode == 2 and "--junit" in r.stderr and "not a regular file" in r.stderr, r.stderr
    assert "good (" not in r.stdout  # refused before anything runs
    r = blfrun_process("init", "paper", str(tmp_path / "init"), "--force", cwd=tmp_path, timeout=60)  # a FIFO hung
    assert r.returncode == 2 and "paper.toml" in r.stderr and "not a regular file" in r.stderr, r.stderr
    for path in (tmp_path / "j.xml", tmp_path / "init" / "paper.toml"):
        assert (path.is_fifo() if kind == "fifo" else path.is_symlink())
    assert target.read_text() == "mine"


@pytest.mark.parametrize("how", ["fifo", pytest.param("huge", marks=pytest.mark.slow)])
def test_report_check_and_compare_refuse_a_series_that_is_a_fifo_or_huge(run_dir, tmp_path, how):
    import shutil

    folder = tmp_path / how
    shutil.copytree(run_dir, folder)
    series = folder / "timeseries.csv"
    if how == "fifo":
        series.unlink()
        os.mkfifo(series)
    else:  # sparse: 1 GiB + 1 byte costs no disk
        with open(series, "r+b") as fh:
            fh.truncate(2**30 + 1)
    for args in (["report", str(folder)], ["check", str(folder)], ["compare", str(run_dir), str(folder),
                                                                     "--out", str(tmp_path / "cmp")]):
        try:
            r = blfrun_process(*args, cwd=tmp_path, timeout=90)
        except subprocess.TimeoutExpired:
            if how == "fifo":
                os.close(os.open(series, os.O_WRONLY | os.O_NONBLOCK))
            pytest.fail(f"blfrun {args[0]} hung on a FIFO")
        assert r.returncode == 2 and "timeseries.csv" in r.stderr and "Traceback" not in r.stderr, (args, r.stderr)
        assert len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_a_failing_report_keeps_the_run_and_exits_3(tmp_path, monkeypatch, capsys):
    """`simulate X --animation` on an asymmetric box crashed in the animation with exit 2 (the bad-input code) and
    the run just simulated was thrown away: an optional output's failure keeps the run, says so, exits 3."""
    import blfrun.output.run_report
    from blfrun.app.cli import main

    def broken(*args, **kwargs):
        raise ValueError("cannot convert float NaN to integer")

    monkeypatch.setattr(blfrun.output.run_report, "render_report", broken)
    out = tmp_path / "run"
    src = tmp_path / "s.toml"
    src.write_text('name = "s"\n[simulation]\nduration = 0.3\nengine = "reference"\n')
    with pytest.raises(SystemExit) as exit_:
        main(["simulate", str(src), "--out", str(out)])
    err = capsys.readouterr().err
    assert exit_.value.code == 3, err
    assert "the report could not be drawn (ValueError: cannot convert float NaN to integer)" in err
    assert f"the run folder {out} was written without it" in err and "Traceback" not in err
    assert (out / "summary.json").is_file() and (out / "timeseries.csv").is_file()
    assert not (out / "report.html").exists() and not (out / "figures").exists()


def test_an_internal_error_is_never_the_bad_input_exit_code(tmp_path, monkeypatch, capsys):
    """A ValueError or OSError raised by blfrun's own code was exit 2, the code of bad input."""
    import blfrun.results.simulate
    from blfrun.app.cli import main

    def bug(*args, **kwargs):
        raise ValueError("an internal inconsistency")

    monkeypatch.setattr(blfrun.results.simulate, "simulate_setup", bug)
    src = tmp_path / "s.toml"
    src.write_text('name = "s"\n[simulation]\nduration = 0.3\nengine = "reference"\n')
    with pytest.raises(SystemExit) as exit_:
        main(["simulate", str(src), "--out", str(tmp_path / "run"), "--no-report"])
    err = capsys.readouterr().err
    assert exit_.value.code == 3, err
    assert "internal error, not your input: ValueError: an internal inconsistency" in err


def test_the_help_names_the_internal_error_exit_code():
    """Exit 3 (an internal error, or a report that failed after the run was written) was missing from the help's
    list of exit codes, which a user reads before docs/cli.md."""
    from typer.testing import CliRunner

    from blfrun.app.cli import app

    runner = CliRunner()
    top = " ".join(runner.invoke(app, ["--help"]).output.split())
    assert "2 bad input, 3 internal error (never your input; a run whose report failed is kept)" in top, top
    simulate = " ".join(runner.invoke(app, ["simulate", "--help"]).output.split())
    assert "3 on an internal error or when the report failed after the run was written" in simulate, simulate
