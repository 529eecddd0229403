"""The engine list and the one function that picks an engine (blfrun.sim.engines)."""

from __future__ import annotations

import pytest
from helpers import make_scenario

from blfrun.model.build import build
from blfrun.sim.engines import ENGINE_CHOICES, ENGINES, integrate_setup, select_engine


def test_engines_are_named_once_and_every_choice_names_engines():
    names = [e.name for e in ENGINES]
    # the reference engine runs anything else: the last that auto tries (MuJoCo, after it, only when asked for)
    assert len(set(names)) == len(names) and ENGINE_CHOICES["auto"][-1] == "reference"
    assert "mujoco" in names and "mujoco" not in ENGINE_CHOICES["auto"]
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


@pytest.mark.parametrize("name, overrides", [
    ("paper", {}),  # through the force pulse's discontinuities
    ("ablation-constant-barrier", {}),  # stops at the barrier after domain rejections
    ("paper", {"simulation.max_steps": 500}),  # runs out of steps
    ("arm3", {"simulation.duration": 4.0}),  # the chain kernel
])  # fmt: skip
def test_a_compiled_run_in_chunks_equals_one_call_bit_for_bit(monkeypatch, name, overrides):
    """The compiled kernels integrate in chunks (blfrun.sim.compiled.kernel_loop.integrate_in_chunks) so that a
    signal is acted on between them; the state carries everything, so the result does not depend on the cuts."""
    import numpy as np
    from helpers import ROOT

    import blfrun
    from blfrun.sim.compiled import kernel_loop as compiled_loop
    from blfrun.sim.compiled import kernels as compiled
    s = build(blfrun.load_scenario(ROOT / "scenarios" / f"{name}.toml", overrides=overrides))
    monkeypatch.setattr(compiled_loop, "_FIRST_CHUNK", 0)  # a budget of 0: the whole integration in one call
    calls: list[float] = []
    one = compiled.integrate(s, calls.append)
    assert calls == []  # progress is reported between chunks: there were none
    monkeypatch.setattr(compiled_loop, "_FIRST_CHUNK", 7)
    monkeypatch.setattr(compiled_loop, "CHUNK_SECONDS", 0.0)  # then the smallest chunks, 64 steps
    many = compiled.integrate(s, calls.append)
    assert len(calls) > 5 and calls == sorted(calls) and 0 < calls[0] and calls[-1] < 1
    for field in ("t", "y", "step_t", "step_y"):
        assert np.array_equal(getattr(many, field), getattr(one, field)), field
    assert (many.status, many.code, many.t_last, many.stats) == (one.status, one.code, one.t_last, one.stats)
