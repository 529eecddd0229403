"""Dotted paths, ``PATH=VALUE`` overrides and the TOML writer (blfrun.scenario.overrides)."""

from __future__ import annotations

import tomllib

import pytest
from hypothesis import given
from hypothesis import strategies as st

from blfrun.scenario.overrides import apply_overrides, dumps_toml, parse_override, parse_value, toml_value


@pytest.mark.parametrize(
    ("text", "value"),
    [("0.05", 0.05), ("0", 0), ("[1, 3]", [1, 3]), ("true", True), ('"soft"', "soft"), ("soft", "soft"),
     ("constant", "constant"), ("time-varying", "time-varying"), ('{kind = "none"}', {"kind": "none"}),
     ("[1,", "[1,"), ("", ""), ("1e-3", 0.001)],
)  # fmt: skip
def test_values_are_toml_with_a_bare_string_fallback(text, value):
    assert parse_value(text) == value


def test_parse_override_splits_at_the_first_equals_sign():
    assert parse_override("controller.sigma=0.05") == ("controller.sigma", 0.05)
    assert parse_override(" description = a=b ") == ("description", "a=b")
    for bad in ("controller.sigma", "=1", "a..b=1", "x[=1"):
        with pytest.raises(ValueError):
            parse_override(bad)


def test_a_new_kind_replaces_its_section_and_later_keys_apply_on_top():
    data = {"force": {"kind": "pulse", "amplitude": [1.0, 2.0], "onset": 10.0}, "controller": {"sigma": 0.01}}
    out = apply_overrides(data, {"force.kind": "step", "force.time": 5.0, "controller.sigma": 0.0})
    assert out == {"force": {"kind": "step", "time": 5.0}, "controller": {"sigma": 0.0}}
    assert data["force"]["onset"] == 10.0  # the input is not modified
    # the same kind keeps the keys; a section without `kind` has the default kind (pulse for the force)
    assert apply_overrides(data, {"force.kind": "pulse"})["force"]["onset"] == 10.0
    assert apply_overrides({"force": {"onset": 1.0}}, {"force.kind": "none"}) == {"force": {"kind": "none"}}
    assert apply_overrides({}, {"initial.q[1]": 2.0}, {"initial": {"q": [0.5, 2.1]}}) == {"initial": {"q": [0.5, 2.0]}}


def test_dumps_toml_round_trips_nested_tables_and_inline_arrays():
    data = {"name": 'a "q" é\n', "base": "/x/y.toml", "n": -3, "x": -0.0, "tiny": 5e-324,
            "grid": {"controller.sigma": [0, 0.01], "force.amplitude": [[1.0, 2.0], [2.0, 4.0]]},
            "zip": [{"a": [1, 2], "b": [3, 4]}], "empty": {}, "skip": None,
            "checks": {"expect": {}, "limits": {"dq": 100.0}, "required": None}}  # fmt: skip
    text = dumps_toml(data)
    back = tomllib.loads(text)
    data.pop("skip")
    data["checks"].pop("required")
    assert back == data
    assert 'controller.sigma" = [0, 0.01]' in text and "[checks.limits]" in text
    with pytest.raises(ValueError):
        toml_value(float("nan"))


@given(st.recursive(
    st.one_of(st.booleans(), st.integers(-(2**63), 2**63 - 1), st.floats(allow_nan=False, allow_infinity=False),
              st.text(max_size=8)),
    lambda children: st.lists(children, max_size=3) | st.dictionaries(st.text(max_size=5), children, max_size=3),
    max_leaves=10,
))  # fmt: skip
def test_toml_value_round_trips_bit_for_bit(value):
    assert tomllib.loads(f"v = {toml_value(value)}")["v"] == value
