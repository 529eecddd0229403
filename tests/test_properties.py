"""Property-based tests (hypothesis).

1. Feasible scenarios — random gains, trajectories inside βk_c, forces within a bound, starts anywhere in the box,
   a short horizon — never violate the constraint: the run is ok with a positive margin on every axis, and (when
   the checks module is present) the Theorem 1 checks pass.
2. Malformed input — junk TOML, wrong types at any key, out-of-range values — always ends with exit code 2 and one
   line without a traceback (``blfrun.app.cli.main`` in-process; a valid file may exit 0).
"""

from __future__ import annotations

import importlib.util
import math
import sys
import tomllib

import pytest
from helpers import ROOT, make_scenario
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

import blfrun

K_C, BETA = 0.15, 0.97
GAMMA = (1 - BETA) * K_C

floats = st.floats  # readability below


@st.composite
def feasible_scenarios(draw):
    """A scenario that satisfies Assumptions 1–2, (14) and (36), with K_v > ½I and σ > 0 (Theorem 1 applies).

    The admittance is at least critically damped (δ ≥ 1), so its impulse response is positive and |ζ_i| ≤ F_i/k_k;
    the force peak F_i keeps x̄_r within γ of the saturation onset (k_b ≥ γ/e, well resolved).
    """
    radius = draw(floats(0.0, 0.13))
    k_m, k_k = draw(floats(5.0, 40.0)), draw(floats(50.0, 200.0))
    delta = draw(floats(1.0, 2.0))
    room = BETA * K_C + GAMMA - radius  # > 0.0125 m
    peak = [draw(floats(-1.0, 1.0)) * room * k_k for _ in range(2)]
    return make_scenario(
        name="property",
        initial={"x": [draw(floats(-0.97, 0.97)) * K_C for _ in range(2)]},
        trajectory={
            "kind": "circle",
            "radius": radius,
            "omega": draw(floats(0.2, 1.5)),
            "phase": draw(floats(0.0, 2 * math.pi)),
        },
        force={
            "kind": "pulse",
            "amplitude": [0.5 * p for p in peak],
            "onset": draw(floats(0.0, 0.5)),
            "rise": draw(floats(0.1, 0.4)),
            "hold": draw(st.one_of(st.just(0.0), floats(0.05, 0.3))),  # a tiny hold: see the report
            "fall": draw(floats(0.1, 0.4)),
        },
        admittance={"k_m": k_m, "k_v": 2 * delta * math.sqrt(k_m * k_k), "k_k": k_k},
        controller={
            "kappa_z": draw(floats(1.0, 8.0)),
            "K_v": draw(floats(0.6, 4.0)),
            "Gamma": draw(floats(0.2, 3.0)),
            "sigma": draw(floats(1e-3, 0.1)),
            "lambda": draw(floats(0.5, 2.0)),
            "theta_hat_0": [draw(floats(0.0, 3.0)) for _ in range(2)],
        },
        simulation={"duration": draw(floats(1.0, 1.5)), "output_dt": 0.05, "engine": "reference"},
    )


HAVE_CHECKS = importlib.util.find_spec("blfrun.analysis.checks") is not None
THEOREM_CHECKS = ("theorem-1-i", "theorem-1-ii", "lyapunov-34", "lyapunov-certificate")


def assert_never_violated(s) -> None:
    run = blfrun.simulate(s)
    assert run.status == "ok", run.message
    assert min(run.metrics["min_constraint_margin"]) > 0
    assert run.metrics["max_abs_xi"] and max(run.metrics["max_abs_xi"]) < 1
    if HAVE_CHECKS:
        from blfrun.analysis.checks import check_run

        _, checks = check_run(run)
        by_name = {c.name: c for c in checks}
        for name in THEOREM_CHECKS:
            assert by_name[name].status == "passed", (name, by_name[name].to_dict())


@settings(max_examples=4, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(feasible_scenarios())
def test_feasible_scenarios_never_violate_the_constraint(s):
    assert_never_violated(s)


@pytest.mark.slow
@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(feasible_scenarios())
def test_feasible_scenarios_never_violate_the_constraint_many(s):
    assert_never_violated(s)


# --- malformed input ---------------------------------------------------------------------------------------------


def cli(argv: list[str], monkeypatch, capsys) -> tuple[int, str]:
    from blfrun.app import cli as cli_module
    monkeypatch.setattr(sys, "argv", ["blfrun", *argv])
    cli_module._state["debug"] = False
    try:
        cli_module.main()
        code = 0
    except SystemExit as e:
        code = int(e.code or 0)
    return code, capsys.readouterr().err


def assert_clean(code: int, err: str, path) -> None:
    if code == 0:
        return  # the junk happened to be a valid scenario
    assert code == 2, err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1 and err.startswith("error: "), err
    assert str(path) in err


SECTIONS = [
    "robot",
    "task",
    "initial",
    "trajectory",
    "force",
    "admittance",
    "reference",
    "controller",
    "simulation",
    "departures",
]
PAPER = tomllib.loads((ROOT / "scenarios" / "paper.toml").read_text())
KEYS = [(sec, key) for sec in SECTIONS if isinstance(PAPER.get(sec), dict) for key in PAPER[sec] if key != "kind"]

junk_values = st.one_of(
    st.text(max_size=8),
    st.booleans(),
    st.integers(-(10**6), 10**6),
    st.floats(allow_nan=True, allow_infinity=True),
    st.lists(st.one_of(st.text(max_size=3), st.floats(), st.booleans()), max_size=4),
    st.dictionaries(st.text("abc", min_size=1, max_size=3), st.integers(), max_size=2),
)


def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v == math.inf else "-inf" if v == -math.inf else repr(v))
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return '"' + v.encode("unicode_escape").decode("ascii").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(e) for e in v) + "]"
    return "{" + ", ".join(f"{k} = {toml_value(e)}" for k, e in v.items()) + "}"


FAST = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


@FAST
@given(st.text(max_size=60))
def test_malformed_input_is_exit_2_without_traceback(tmp_path, monkeypatch, capsys, text):
    p = tmp_path / "junk.toml"
    p.write_bytes(text.encode("utf-8", errors="replace"))
    code, err = cli(["validate", str(p)], monkeypatch, capsys)
    assert_clean(code, err, p)


@FAST
@given(st.sampled_from(KEYS), junk_values)
def test_wrong_types_and_ranges_are_exit_2(tmp_path, monkeypatch, capsys, where, value):
    section, key = where
    p = tmp_path / "typed.toml"
    p.write_text(f"[{section}]\n{key} = {toml_value(value)}\n", encoding="utf-8")
    code, err = cli(["validate", str(p)], monkeypatch, capsys)
    assert_clean(code, err, p)


OUT_OF_RANGE = [
    ("reference", "beta", st.one_of(floats(max_value=0.0), floats(min_value=1.0, allow_infinity=False))),
    ("controller", "sigma", floats(max_value=-1e-9)),
    ("controller", "kappa_z", floats(max_value=0.0)),
    ("admittance", "k_m", floats(max_value=0.0)),
    ("simulation", "duration", floats(max_value=0.0)),
    ("trajectory", "radius", floats(min_value=0.1456, max_value=1e3)),
    ("task", "k_c", floats(max_value=0.0)),
    ("initial", "x", st.lists(floats(min_value=0.15, max_value=10.0), min_size=2, max_size=2)),
    ("departures", "sample_rate", floats(max_value=0.0)),
]


@FAST
@given(st.sampled_from(range(len(OUT_OF_RANGE))).flatmap(lambda i: st.tuples(st.just(i), OUT_OF_RANGE[i][2])))
def test_out_of_range_values_are_exit_2_naming_the_key(tmp_path, monkeypatch, capsys, case):
    i, value = case
    section, key, _ = OUT_OF_RANGE[i]
    p = tmp_path / "range.toml"
    p.write_text(f"[{section}]\n{key} = {toml_value(value)}\n", encoding="utf-8")
    code, err = cli(["validate", str(p)], monkeypatch, capsys)
    assert code == 2 and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert section in err.split(str(p), 1)[1], err


# --- the CI invariant ---------------------------------------------------------------------------------------------

STATUSES = ("ok", "barrier-crossed", "precision-lost", "solver-failed", "infeasible-start")
CHECK_STATUSES = ("passed", "failed", "not-applicable", "not-evaluated")


@st.composite
def ci_scenarios(draw) -> dict:
    """Scenarios (as TOML sections) that reach every run status quickly, with random [checks] declarations."""
    from blfrun.analysis.checks import CHECK_NAMES

    sections = {
        "initial": {"x": [draw(floats(-0.9, 0.9)) * K_C, draw(floats(-0.9, 0.9)) * K_C]},
        "controller": {"barrier": draw(st.sampled_from(["time-varying", "constant", "none"])),
                       "sigma": draw(st.sampled_from([0.0, 0.01]))},
        "force": {"kind": "step", "time": 0.2, "amplitude": [draw(floats(-40.0, 40.0)), draw(floats(-40.0, 40.0))]},
        "simulation": {"duration": 1.5, "output_dt": 0.05,
                       **({"max_steps": draw(st.integers(5, 300))} if draw(st.booleans()) else {})},
    }  # fmt: skip
    checks: dict = {}
    if draw(st.booleans()):
        checks["required"] = draw(st.lists(st.sampled_from(CHECK_NAMES), min_size=1, max_size=4, unique=True))
    if draw(st.booleans()):
        checks["expect_status"] = draw(st.sampled_from(STATUSES))
    expect = draw(st.dictionaries(st.sampled_from(CHECK_NAMES), st.sampled_from(CHECK_STATUSES), max_size=4))
    if expect:
        checks["expect"] = expect
    if checks:
        sections["checks"] = checks
    return sections


def assert_ci_invariant(sections: dict, tmp_path, monkeypatch, capsys) -> None:
    import re
    import xml.etree.ElementTree as ET

    body = 'name = "ci-invariant"\n' + "".join(
        f"[{sec}]\n" + "".join(f"{k} = {toml_value(v)}\n" for k, v in vals.items() if not isinstance(v, dict))
        for sec, vals in sections.items()
    )
    if expect := sections.get("checks", {}).get("expect"):
        body += "[checks.expect]\n" + "".join(f'"{k}" = "{v}"\n' for k, v in expect.items())
    (p := tmp_path / "ci.toml").write_text(body)
    junit = tmp_path / "ci.xml"
    junit.unlink(missing_ok=True)
    code, err = cli(["check", str(p), "--junit", str(junit)], monkeypatch, capsys)
    event(f"exit {code}")
    if code != 0:
        assert code in (1, 2), err
        return
    # exit 0: every bad outcome was declared exactly
    suite = ET.parse(junit).getroot().find("testsuite")
    run_status = {q.get("name"): q.get("value") for q in suite.iter("property")}["run_status"]
    status = {c.get("name"): re.search(r"status (\S+)", c.find("system-out").text).group(1)
              for c in suite.iter("testcase")}  # fmt: skip
    cfg = sections.get("checks", {})
    declared_status, declared = cfg.get("expect_status", "ok"), cfg.get("expect", {})
    required = cfg.get("required") or list(status)
    if run_status != "ok":  # did not finish, or left the box
        assert declared_status == run_status, (run_status, body)
    if status["theorem-1-ii"] != "passed":
        assert declared.get("theorem-1-ii") == status["theorem-1-ii"], (status, body)
    for name in required:
        if status[name] in ("failed", "not-evaluated"):
            assert declared.get(name) == status[name], (name, status, body)


@settings(max_examples=6, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])  # fmt: skip
@given(ci_scenarios())
def test_ci_is_never_green_on_an_undeclared_bad_outcome(tmp_path, monkeypatch, capsys, sections):
    assert_ci_invariant(sections, tmp_path, monkeypatch, capsys)


@pytest.mark.slow
@settings(max_examples=60, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])  # fmt: skip
@given(ci_scenarios())
def test_ci_is_never_green_on_an_undeclared_bad_outcome_many(tmp_path, monkeypatch, capsys, sections):
    assert_ci_invariant(sections, tmp_path, monkeypatch, capsys)
