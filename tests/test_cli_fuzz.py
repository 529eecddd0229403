"""Fuzzing the command line: random overrides (known keys, typos, hostile values) on ``blfrun validate``.

Whatever the input, the command ends with exit 0 or 2 (validate has no 1), one ``error:`` line per problem, no
traceback and no internal-error fallback, in bounded time. Runs in-process through :func:`blfrun.app.cli.main`.
"""

from __future__ import annotations

import contextlib
import io
import time

from helpers import ROOT
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from blfrun.app.cli import main
from blfrun.app.docgen import scenario_paths

PAPER = str(ROOT / "scenarios" / "paper.toml")
PATHS = scenario_paths()


def run_cli(argv: list[str]) -> tuple[int, str, float]:
    out, err = io.StringIO(), io.StringIO()
    t0 = time.perf_counter()
    code = 0  # main() returns normally after a command that succeeds
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            main(argv)
        except SystemExit as e:
            code = e.code if isinstance(e.code, int) else (0 if e.code is None else 2)
    return code, err.getvalue(), time.perf_counter() - t0


def _typo(path: str) -> st.SearchStrategy[str]:
    return st.integers(0, max(len(path) - 1, 0)).flatmap(
        lambda i: st.sampled_from(["", "x", ".", "[0]", "_"]).map(lambda c: path[:i] + c + path[i + 1:])
    )


keys = st.one_of(
    st.sampled_from(PATHS),
    st.sampled_from(PATHS).flatmap(_typo),
    st.sampled_from(PATHS).map(lambda p: p + "[1]"),
    st.text(alphabet="abcxyz._[]0-", min_size=1, max_size=20),
)
values = st.one_of(
    st.integers(-(2**70), 2**70).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(lambda f: repr(f).replace("inf", "inf").replace("nan", "nan")),
    st.sampled_from(["true", "false", '"0.01"', '"soft"', "constant", "none", "[1, 3]", "[[1, 0], [0, 1]]", "[]",
                     "{kind = \"none\"}", "{", "[1,", "1e308", "-1e308", "1e-320", "0", "-0.0", '"/dev/zero"', "é"]),
    st.lists(st.floats(-1e3, 1e3, allow_nan=False), max_size=4).map(str),
    st.text(max_size=12),
)  # fmt: skip
overrides = st.lists(st.tuples(keys, values).map(lambda kv: f"{kv[0]}={kv[1]}"), min_size=1, max_size=3)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(overrides)
def test_random_overrides_on_validate_end_cleanly(sets):
    argv = ["validate", PAPER]
    for s in sets:
        argv += ["--set", s]
    code, err, elapsed = run_cli(argv)
    assert code in (0, 2), (argv, code, err)
    assert "Traceback" not in err and "--debug for the traceback" not in err, (argv, err)
    if code == 2:
        assert err.strip() and all(line.startswith(("error: ", "Usage: ", "Try ", "")) for line in err.splitlines())
    assert elapsed < 20, (argv, elapsed)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.sampled_from(["--set", "--outt", "-S", "=", "a=b", "--grid", "simulate", "--", "-x", PAPER,
                                 "controller.sigma=0", "--engine", "compild", "--workers", "-1", "--worst=-1"]),
                min_size=1, max_size=5))  # fmt: skip
def test_random_argument_lists_are_usage_errors_or_valid(args):
    code, err, _ = run_cli(["validate", *args])
    assert code in (0, 2), (args, code, err)
    assert "Traceback" not in err and "--debug for the traceback" not in err, (args, err)
