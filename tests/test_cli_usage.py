"""Usage errors of the command line: exit 2, the usage line, a "did you mean"; help and completion."""

from __future__ import annotations

import os
import shlex
import subprocess
import sys
import time
from pathlib import Path

import pytest
from helpers import BLFRUN, ROOT, cli_in_process

PAPER = str(ROOT / "scenarios" / "paper.toml")


def blfrun(*args: str, cwd: Path | None = None, env: dict | None = None) -> subprocess.CompletedProcess:
    """The command run by the command line's main in this process (helpers.cli_in_process); with ``env`` (shell
    completion reads its request from the environment) as the console script."""
    if env is None:
        return cli_in_process(*args, cwd=cwd)
    return subprocess.run([*BLFRUN, *args], capture_output=True, text=True, cwd=cwd, timeout=120,
                          env={**os.environ, **env})  # fmt: skip


def assert_usage_error(r: subprocess.CompletedProcess, command: str, *needles: str) -> None:
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    assert "Traceback" not in r.stderr and "NoSuchOption" not in r.stderr
    assert r.stderr.startswith(f"Usage: blfrun {command}".rstrip()), r.stderr
    assert f"Try 'blfrun {command} --help' for help.".replace("  ", " ") in r.stderr, r.stderr
    lines = r.stderr.strip().splitlines()
    assert lines[-1].startswith("error: "), r.stderr
    for needle in needles:
        assert needle in r.stderr, (needle, r.stderr)


@pytest.mark.parametrize(
    ("command", "args", "needle"),
    [
        ("simulate", [PAPER, "--outt", "x"], "No such option: --outt (did you mean --out?)"),
        ("validate", [PAPER, "--sett", "a=1"], "No such option: --sett (did you mean --set?)"),
        ("sweep", [PAPER, "--gird", "a=1"], "No such option: --gird (did you mean --grid?)"),
        ("check", [PAPER, "--juni", "j.xml"], "No such option: --juni (did you mean --junit?)"),
        ("report", ["x", "--animatoin"], "No such option: --animatoin (did you mean --animation"),
        ("schema", ["--markdwn"], "No such option: --markdwn (did you mean --markdown?)"),
    ],
)
def test_an_unknown_option_suggests_the_closest(command, args, needle):
    assert_usage_error(blfrun(command, *args), command, needle)


def test_an_unknown_command_suggests_the_closest():
    assert_usage_error(blfrun("simulat", PAPER), "", "No such command 'simulat'. Did you mean 'simulate'?")


@pytest.mark.parametrize(
    ("command", "args", "needle"),
    [
        ("simulate", ["--no-report"], "Missing argument 'SCENARIO [PATH=VALUE]...'"),
        ("validate", ["--set", "a=1"], "Missing argument 'SCENARIO... [PATH=VALUE]...'"),
        ("sweep", ["--no-report"], "Missing argument 'SWEEP|SCENARIO [PATH=VALUE]...'"),
        ("report", ["--no-animation"], "Missing argument 'RUN_DIR'"),
        ("check", ["--engine", "auto"], "give at least one scenario file or run folder"),
    ],
)
def test_a_missing_argument_names_it(command, args, needle):
    assert_usage_error(blfrun(command, *args), command, needle)


@pytest.mark.parametrize(
    ("command", "args", "needle"),
    [
        ("simulate", [PAPER, "--engine", "compild"], "'--engine': 'compild' is not one of auto, compiled, reference, "
                                                     "mujoco (did you mean 'compiled'?)"),  # fmt: skip
        ("check", [PAPER, "--engine", "refrence"], "(did you mean 'reference'?)"),
        ("sweep", [PAPER, "--workers", "x"], "Invalid value for '--workers'"),
        ("sweep", [PAPER, "--workers", "0"], "Invalid value for '--workers'"),
        ("sweep", [PAPER, "--worst=-1"], "Invalid value for '--worst'"),
        ("sweep", [PAPER, "--executor", "daks"], "(did you mean 'dask'?)"),
        ("simulate", [PAPER, "--set", "controller.sigma"], "an override is PATH=VALUE, e.g. controller.sigma=0.05"),
        ("simulate", [PAPER, PAPER], "one scenario at a time (got 2)"),
        ("sweep", [PAPER, "--grid", "controller.sigma"], "write --grid PATH=V1,V2,..."),
        ("sweep", [str(ROOT / "scenarios" / "sweeps" / "ablation.toml"), "--grid", "controller.sigma=0,1"],
         "is a sweep file: write its axes into the file"),
        # an option without its value: the parser raises before the command's context exists
        ("simulate", [PAPER, "--out"], "Option '--out' requires an argument"),
        ("check", [PAPER, "--junit"], "Option '--junit' requires an argument"),
        ("sweep", [PAPER, "--workers"], "Option '--workers' requires an argument"),
    ],
)
def test_a_bad_value_is_a_usage_error(command, args, needle):
    assert_usage_error(blfrun(command, *args), command, needle)


def test_help_shows_flags_without_a_type_and_arguments_by_their_metavar():
    for command, usage in [("simulate", "Usage: blfrun simulate [OPTIONS] SCENARIO [PATH=VALUE]..."),
                           ("validate", "Usage: blfrun validate [OPTIONS] SCENARIO... [PATH=VALUE]..."),
                           ("sweep", "Usage: blfrun sweep [OPTIONS] SWEEP|SCENARIO [PATH=VALUE]..."),
                           ("report", "Usage: blfrun report [OPTIONS] RUN_DIR"),
                           ("check", "Usage: blfrun check [OPTIONS] [SCENARIO_OR_RUN_DIR... [PATH=VALUE]...]"),
                           ]:  # fmt: skip
        r = blfrun(command, "--help")
        assert r.returncode == 0, r.stderr
        assert r.stdout.startswith(usage + "\n"), r.stdout
        assert "<bool>" not in r.stdout and "<list" not in r.stdout and "{" not in r.stdout.splitlines()[0]
        assert "Exit" in r.stdout  # every command documents its exit codes
    assert "--set PATH=VALUE" in blfrun("simulate", "--help").stdout
    assert "--out SWEEP_DIR" in blfrun("sweep", "--help").stdout


def test_help_is_fast():
    blfrun("--help")  # warm the file cache
    t0 = time.perf_counter()
    r = blfrun("--help")
    elapsed = time.perf_counter() - t0
    assert r.returncode == 0 and "simulate" in r.stdout
    assert elapsed < 0.5 + 0.3, elapsed  # 0.5 s budget; the interpreter start is ≈ 0.05 s of it (slack for CI load)


def test_shell_completion_script_and_completions(tmp_path):
    # typer detects the shell from the process's ancestors (the argument is not used): run it from a bash, as a user
    # does, so the test does not depend on what started pytest (a detached job has no shell above it)
    cmd = f"{shlex.quote(sys.executable)} -m blfrun.app.cli --show-completion bash; exit $?"
    r = subprocess.run(["bash", "-c", cmd],
                       capture_output=True, text=True, timeout=120)  # fmt: skip
    assert r.returncode == 0 and "_blfrun_completion" in r.stdout and "complete " in r.stdout, r.stderr
    assert "--install-completion" in blfrun("--help").stdout

    def complete(line: str, cwd: Path) -> list[str]:
        words = line.split()
        r = blfrun(cwd=cwd, env={"_BLFRUN_COMPLETE": "complete_bash", "COMP_WORDS": line,
                                 "COMP_CWORD": str(len(words) - 1)})  # fmt: skip
        assert r.returncode == 0, r.stderr
        return r.stdout.split()

    (tmp_path / "scen").mkdir()
    (tmp_path / "scen" / "a.toml").write_text("")
    (tmp_path / "scen" / "notes.txt").write_text("")
    assert complete("blfrun simulate sc", tmp_path) == ["scen/"]
    assert complete("blfrun simulate scen/", tmp_path) == ["scen/a.toml"]
    assert "controller.sigma=" in complete("blfrun simulate a.toml --set controller.si", tmp_path)


@pytest.mark.parametrize(("command", "missing"), [("simulate", "SCENARIO"), ("report", "RUN_DIR")])
def test_a_command_without_its_argument_says_what_is_missing(command, missing):
    """`blfrun simulate` printed the whole help without saying what was missing (exit 0 for an unusable call)."""
    r = blfrun(command)
    assert r.returncode == 2 and f"Usage: blfrun {command} [OPTIONS] {missing}" in r.stderr, r.stderr
    assert r.stderr.rstrip().splitlines()[-1] == f"error: missing {missing}", r.stderr
    top = blfrun()  # blfrun alone: its help, nothing missing
    assert "Commands" in top.stdout + top.stderr and "error: missing" not in top.stdout + top.stderr
