"""The engine list and the one function that picks an engine (blfrun.engines)."""

from __future__ import annotations

import pytest
from helpers import make_scenario

from blfrun.build import build
from blfrun.engines import ENGINE_CHOICES, ENGINES, integrate_setup, select_engine


def test_engines_are_named_once_and_every_choice_names_engines():
    names = [e.name for e in ENGINES]
    assert len(set(names)) == len(names) and names[-1] == "reference"  # the reference engine runs anything else
    assert all(callable(e.supports) and callable(e.integrate) for e in ENGINES)
    assert all(set(c) <= set(names) for c in ENGINE_CHOICES.values())


def test_auto_takes_the_first_engine_that_supports_the_setup():
    paper = build(make_scenario(simulation={"duration": 0.2}))
    assert select_engine(paper).name == "compiled"
    assert select_engine(paper, "reference").name == "reference"
    unsampled = build(make_scenario(departures={"force_bias": 0.1}, simulation={"duration": 0.2}))
    assert select_engine(unsampled).name == "reference"
    sampled = build(make_scenario(departures={"sample_rate": 100.0}, simulation={"duration": 0.2}))
    # sampled control has no continuous-time alternative: "reference" (the numpy path) is the sampled engine
    assert select_engine(sampled).name == select_engine(sampled, "reference").name == "sampled"
    assert select_engine(sampled, "sampled").name == "sampled"
    with pytest.raises(ValueError, match="runs scenarios with departures.sample_rate"):
        select_engine(paper, "sampled")


def test_an_engine_that_cannot_run_the_setup_says_why():
    setup = build(make_scenario(departures={"force_bias": 0.1}, simulation={"duration": 0.2}))
    with pytest.raises(ValueError, match=r"engine 'compiled': the compiled engine does not model \[departures\]"):
        integrate_setup(setup, "compiled")
    with pytest.raises(ValueError, match="unknown engine 'fast'"):
        select_engine(setup, "fast")
