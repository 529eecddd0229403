"""Scenario files: defaults are the paper, errors name the file and the key."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from helpers import ROOT, make_scenario

import blfrun
from blfrun.core.errors import ScenarioError
from blfrun.scenario.schema import scenario_hash


def write(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_paper_file_equals_the_defaults(paper):
    """paper.toml writes out every default; only the explicit q(0) and θ̂(0) differ from omitted keys."""
    explicit = make_scenario(initial={"q": [0.5236, 2.0944]}, controller={"theta_hat_0": [0.0, 0.0]})
    assert scenario_hash(paper) == scenario_hash(explicit)
    assert paper.name == "paper" and paper.controller.lam == 1.0 and paper.controller.sigma == 0.01


@pytest.mark.parametrize("path", sorted((ROOT / "scenarios").glob("*.toml")), ids=lambda p: p.stem)
def test_every_shipped_scenario_validates_and_builds(path):
    from blfrun.model.build import build

    setup = build(blfrun.load_scenario(path))
    assert setup.y0.shape == (setup.loop.n_states,)


def test_unknown_key_names_the_key_and_suggests(tmp_path):
    p = write(tmp_path, "[controller]\nsigam = 0.1\n")
    with pytest.raises(ScenarioError) as e:
        blfrun.load_scenario(p)
    assert e.value.key == "controller.sigam" and "did you mean 'sigma'" in e.value.message
    assert str(p) in str(e.value)


def test_toml_syntax_error_gives_line_and_column(tmp_path):
    p = write(tmp_path, "name = 'x'\n[controller\nsigma = 1\n")
    with pytest.raises(ScenarioError, match=r"line 2"):
        blfrun.load_scenario(p)


@pytest.mark.parametrize(
    ("text", "key"),
    [
        ("[reference]\nbeta = 1.2\n", "reference.beta"),
        ("[controller]\nsigma = -1\n", "controller.sigma"),
        ("[controller]\nkappa_z = 'fast'\n", "controller.kappa_z"),
        ("[admittance]\nk_m = [1.0, 2.0, 3.0]\n", "admittance.k_m"),
        ("[robot]\nmasses = [0.0, 1.0]\n", "robot.masses.0"),
        ("[trajectory]\nkind = 'spiral'\n", "trajectory"),
        ("[task]\nk_c = 0.1\nbox = [[-0.1, 0.1], [-0.1, 0.1]]\n", "task"),
    ],
)
def test_invalid_values_name_their_key(tmp_path, text, key):
    with pytest.raises(ScenarioError) as e:
        blfrun.load_scenario(write(tmp_path, text))
    assert e.value.key == key, e.value


def test_missing_file():
    with pytest.raises(ScenarioError, match="file not found"):
        blfrun.load_scenario("does/not/exist.toml")


def test_name_defaults_to_the_file_stem(tmp_path):
    assert blfrun.load_scenario(write(tmp_path, "", "my-run.toml")).name == "my-run"


def test_asymmetric_box_moves_the_origin():
    s = make_scenario(task={"origin": [0.0, 0.3], "box": [[-0.1, 0.2], [-0.05, 0.15]]})
    origin, k_c, shift = s.task.resolved()
    np.testing.assert_allclose(origin, [0.05, 0.35])
    np.testing.assert_allclose(k_c, [0.15, 0.1])
    np.testing.assert_allclose(shift, [0.05, 0.05])


def test_hash_changes_with_content_not_with_name():
    a, b = make_scenario(name="a"), make_scenario(name="b")
    assert scenario_hash(a) == scenario_hash(b)
    assert scenario_hash(a) != scenario_hash(make_scenario(controller={"sigma": 0.02}))


def test_lambda_is_read_from_its_toml_name(tmp_path):
    s = blfrun.load_scenario(write(tmp_path, "[controller]\nlambda = 2.5\n"))
    assert s.controller.lam == 2.5 and s.resolved_dict()["controller"]["lambda"] == 2.5


def test_scenario_reference_doc_is_in_sync():
    from blfrun.app.docgen import scenario_reference

    committed = (ROOT / "docs" / "scenario-reference.md").read_text()
    regenerate = "regenerate: BLFRUN_NO_PLUGINS=1 blfrun schema --markdown > docs/scenario-reference.md"
    assert committed == scenario_reference(plugins=False), regenerate


# --- resolved TOML, run folders, overrides, strict numbers ----------------------------------------------------


@pytest.mark.parametrize("path", sorted((ROOT / "scenarios").glob("*.toml")), ids=lambda p: p.stem)
def test_scenario_to_toml_round_trips_to_an_equal_scenario_and_hash(path, tmp_path):
    import tomllib

    from blfrun.scenario.schema import load_scenario, scenario_to_toml

    s = load_scenario(path)
    text = scenario_to_toml(s)
    data = tomllib.loads(text)
    assert data["simulation"]["duration"] == s.simulation.duration and "controller" in data  # every default
    again = path.parent / f".roundtrip-{path.stem}-{tmp_path.name}.toml"  # same folder: relative paths agree
    try:
        again.write_text(text)
        back = load_scenario(again)
    finally:
        again.unlink()
    assert back.model_dump() == s.model_dump() and scenario_hash(back) == scenario_hash(s)
    # saved elsewhere, relative file paths become absolute: the same robot and force files are read
    elsewhere = tmp_path / "x.toml"
    elsewhere.write_text(scenario_to_toml(s, tmp_path))
    moved = load_scenario(elsewhere)
    assert moved.resolved_dict()["controller"] == s.resolved_dict()["controller"]
    from blfrun.model.build import build

    np.testing.assert_array_equal(build(moved).y0, build(s).y0)


def test_a_run_folders_scenario_json_loads(tmp_path, paper):
    import json

    from blfrun.scenario.schema import load_scenario

    (tmp_path / "scenario.json").write_text(json.dumps(paper.resolved_dict()))
    for p in (tmp_path, tmp_path / "scenario.json"):
        assert scenario_hash(load_scenario(p)) == scenario_hash(paper)
    (tmp_path / "bad.json").write_text("[1, 2]")
    with pytest.raises(ScenarioError, match="a scenario JSON file holds one object"):
        load_scenario(tmp_path / "bad.json")


def test_overrides_apply_in_order_and_are_kept(tmp_path):
    from blfrun.scenario.schema import load_scenario

    paper = ROOT / "scenarios" / "paper.toml"
    s = load_scenario(paper, {"controller.sigma": 0.0, "force.kind": "none", "controller.barrier": "constant"})
    assert s.controller.sigma == 0.0 and s.force.kind == "none" and s.controller.barrier == "constant"
    assert s.overrides == {"controller.sigma": 0.0, "force.kind": "none", "controller.barrier": "constant"}
    assert s.with_base(tmp_path).overrides == s.overrides
    # a new kind drops the old kind's keys; keys given after it apply to the new kind
    step = load_scenario(paper, {"force.kind": "step", "force.time": 5.0, "force.amplitude": [1.0, 3.0]})
    assert (step.force.kind, step.force.time, tuple(step.force.amplitude)) == ("step", 5.0, (1.0, 3.0))
    # an index into a list the file leaves at its default
    assert load_scenario(paper, {"initial.q[1]": 2.0}).initial.q == [0.5236, 2.0]
    assert scenario_hash(load_scenario(paper, {"controller.sigma": 0.01})) == scenario_hash(load_scenario(paper))


@pytest.mark.parametrize(
    ("section", "value", "needle"),
    [
        ({"controller": {"sigma": True}}, "controller.sigma", "expected a number, got the boolean true"),
        ({"controller": {"sigma": "0.01"}}, "controller.sigma", "write it without quotes"),
        ({"admittance": {"k_m": [1.0, False]}}, "admittance.k_m.1", "got the boolean false"),
        ({"admittance": {"k_k": 1e300}}, "admittance.k_k", "outside the range"),
        ({"task": {"k_c": [1e-40, 0.15]}}, "task.k_c.0", "outside the range"),
        ({"task": {"origin": [1e13, 0.3]}}, "task.origin.0", "outside the range"),
        ({"simulation": {"max_steps": 2**70}}, "simulation.max_steps", "an integer of 22 digits"),
        ({"simulation": {"duration": 1e6}}, "simulation.output_dt", "output samples"),
    ],
)
def test_numbers_are_strict_and_representable(section, value, needle):
    with pytest.raises(ScenarioError) as e:
        make_scenario(**section)
    assert e.value.key == value and needle in e.value.message, e.value


def test_strings_booleans_and_zero_stay_valid_where_they_belong():
    s = make_scenario(controller={"sigma": 0, "barrier": "constant"}, departures={
        "spike": {"amplitude": [0.0, 1.0], "measured": False}, "sample_rate": 1000.0})  # fmt: skip
    assert s.controller.sigma == 0.0 and s.departures.spike.measured is False


def test_a_spelt_out_key_suggests_the_abbreviated_one():
    """``start_time`` means ``t_start`` (same words, ``time`` written ``t``), not the closer spelling ``start``."""
    from blfrun.core.sections import closest_name

    assert closest_name("start_time", ["kind", "start", "goal", "t_start", "duration"]) == "t_start"
    assert closest_name("duraton", ["kind", "start", "goal", "t_start", "duration"]) == "duration"
    assert closest_name("zzz", ["kind", "start"]) is None
    with pytest.raises(ScenarioError, match=r"trajectory.start_time: unknown key \(did you mean 't_start'\?\)"):
        blfrun.scenario_from_dict({"trajectory": {"kind": "min-jerk", "start_time": 1.0}})
