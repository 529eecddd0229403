"""Sweep files: grid / zip / random expansion over dotted paths, validation naming the run and the key."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import BLFRUN
from sweep_helpers import HEADER, PAPER, write_sweep

from blfrun.app.sweep.spec import build_errors, get_path, load_sweep, parse_path, set_path, sweep_from_dict
from blfrun.core.errors import ScenarioError


def test_grid_is_the_cartesian_product_first_axis_slowest(tmp_path):
    sw = load_sweep(write_sweep(tmp_path, """
[grid]
controller.sigma = [0.0, 0.01]
reference.saturation = ["soft", "hard", "none"]
"""))  # fmt: skip
    runs = sw.runs()
    assert len(sw) == len(runs) == 6
    assert [(r.scenario.controller.sigma, r.scenario.reference.saturation) for r in runs] == [
        (0.0, "soft"), (0.0, "hard"), (0.0, "none"), (0.01, "soft"), (0.01, "hard"), (0.01, "none"),
    ]  # fmt: skip
    assert runs[4].values == {"controller.sigma": 0.01, "reference.saturation": "hard"}
    assert runs[4].label == "sigma=0.01, saturation=hard"
    # the fixed overrides and the untouched base values are there in every run
    assert all(r.scenario.simulation.duration == 1.0 and r.scenario.trajectory.radius == 0.14 for r in runs)
    assert len({r.scenario.name for r in runs}) == 6


def test_zip_groups_are_lock_step_and_one_factor_of_the_product(tmp_path):
    sw = load_sweep(write_sweep(tmp_path, """
[grid]
controller.barrier = ["time-varying", "constant"]
[[zip]]
controller.kappa_z = [2.0, 4.0, 8.0]
controller.K_v = [0.6, 1.0, 2.0]
"""))  # fmt: skip
    runs = sw.runs()
    assert len(runs) == 6
    pairs = [(r.scenario.controller.kappa_z, r.scenario.controller.K_v) for r in runs]
    assert pairs[:3] == [(2.0, 0.6), (4.0, 1.0), (8.0, 2.0)] and pairs[3:] == pairs[:3]


def test_zip_axes_of_unequal_length_are_an_error(tmp_path):
    path = write_sweep(tmp_path, "[[zip]]\ncontroller.kappa_z = [2.0, 4.0]\ncontroller.K_v = [1.0]\n")
    with pytest.raises(ScenarioError, match="equal lengths") as e:
        load_sweep(path)
    assert e.value.key == "zip[0]"


def test_random_samples_are_in_range_and_reproducible_from_the_seed(tmp_path):
    body = """
[random]
n = 40
seed = {seed}
controller.theta_hat_0 = {{ low = [-1.0, 0.0], high = [3.0, 2.0] }}
controller.sigma = {{ low = 1e-4, high = 1e-1, log = true }}
reference.saturation = {{ choice = ["soft", "hard"] }}
"""
    a = load_sweep(write_sweep(tmp_path, body.format(seed=7), "a")).expand()
    b = load_sweep(write_sweep(tmp_path, body.format(seed=7), "b")).expand()
    c = load_sweep(write_sweep(tmp_path, body.format(seed=8), "c")).expand()
    assert len(a) == 40
    th = np.array([r.scenario.controller.theta_hat_0 for r in a])
    assert np.all((th >= [-1.0, 0.0]) & (th <= [3.0, 2.0])) and th.std(axis=0).min() > 0.2
    sig = np.array([r.scenario.controller.sigma for r in a])
    assert np.all((sig >= 1e-4) & (sig <= 1e-1))
    assert np.median(np.log10(sig)) == pytest.approx(-2.5, abs=0.6)  # log-uniform: half below 10^-2.5
    assert {r.scenario.reference.saturation for r in a} == {"soft", "hard"}
    assert [r.values for r in a] == [r.values for r in b]
    assert [r.values for r in a] != [r.values for r in c]


def test_more_random_samples_keep_the_earlier_ones(tmp_path):
    """Growing n only adds points (so a resumed sweep runs only the new samples)."""
    body = "[random]\nn = {n}\nseed = 3\ncontroller.sigma = {{ low = 0.0, high = 0.1 }}\n"
    few = [r.values for r in load_sweep(write_sweep(tmp_path, body.format(n=5), "few")).expand()]
    many = [r.values for r in load_sweep(write_sweep(tmp_path, body.format(n=9), "many")).expand()]
    assert many[:5] == few


def test_random_block_times_grid_and_integer_ranges(tmp_path):
    sw = load_sweep(write_sweep(tmp_path, """
[grid]
controller.barrier = ["time-varying", "constant", "none"]
[random]
n = 4
simulation.max_steps = { low = 1000, high = 1003, integer = true }
"""))  # fmt: skip
    runs = sw.runs()
    assert len(runs) == 12
    steps = [r.scenario.simulation.max_steps for r in runs]
    assert set(steps) <= {1000, 1001, 1002, 1003} and steps[:4] == steps[4:8] == steps[8:]


def test_multiply_scales_the_base_value_even_a_default_one(tmp_path):
    sw = load_sweep(write_sweep(tmp_path, """
[grid]
force.amplitude = { values = [0.5, 2.0], multiply = true, name = "force_scale" }
"""))  # fmt: skip
    runs = sw.runs()
    assert [r.scenario.force.amplitude for r in runs] == [[0.5, 1.0], [2.0, 4.0]]
    assert runs[1].values == {"force_scale": 2.0}
    # an inline base without a [force] section: the default pulse (47) is scaled
    inline = sweep_from_dict({
        "name": "inline", "base": {"simulation": {"duration": 1.0}},
        "grid": {"force": {"amplitude": {"values": [3.0], "multiply": True}}},
    })  # fmt: skip
    (run,) = inline.runs()
    assert run.scenario.force.amplitude == [3.0, 6.0] and "force.amplitude:scale" in run.values


def test_indexed_paths_linspace_and_unset(tmp_path):
    sw = load_sweep(write_sweep(tmp_path, """
initial.x = [0.0, 0.0]
[grid]
"initial.x[0]" = { linspace = [-0.1, 0.1, 3], name = "x0_1" }
"initial.x[1]" = [0.05]
""", top='unset = ["initial.q"]'))  # fmt: skip
    runs = sw.runs()
    assert [r.scenario.initial.x for r in runs] == [[-0.1, 0.05], [0.0, 0.05], [0.1, 0.05]]
    assert all(r.scenario.initial.q is None for r in runs)


def test_toml_names_are_used_for_aliased_fields(tmp_path):
    sw = load_sweep(write_sweep(tmp_path, "[grid]\ncontroller.lambda = [0.5, 2.0]\n"))
    assert [r.scenario.controller.lam for r in sw.runs()] == [0.5, 2.0]


def test_an_unknown_axis_path_names_the_run_and_the_key(tmp_path):
    path = write_sweep(tmp_path, '[grid]\ncontroller.barrier = ["constant"]\ncontroller.sigmaa = [0.0, 0.1]\n')
    with pytest.raises(ScenarioError) as e:
        load_sweep(path).runs()
    assert e.value.key == "controller.sigmaa"
    assert (
        e.value.message.startswith("run 0 (barrier=constant, sigmaa=0)") and "did you mean 'sigma'" in e.value.message
    )
    assert e.value.path == str(path)


def test_an_invalid_value_names_the_run_where_it_occurs(tmp_path):
    path = write_sweep(tmp_path, "[grid]\ncontroller.sigma = [0.01, 0.1, -1.0]\n")
    with pytest.raises(ScenarioError) as e:
        load_sweep(path).runs()
    assert e.value.key == "controller.sigma" and e.value.message.startswith("run 2 (sigma=-1)")


def test_build_time_validation_stops_the_sweep_or_records_the_point(tmp_path):
    """x(0) outside the box (36) is found before anything runs; with on_invalid = "record" it becomes a row."""
    body, top = "[grid]\ninitial.x = [[0.0, 0.0], [0.2, 0.0]]\n", 'unset = ["initial.q"]\n'
    with pytest.raises(ScenarioError) as e:
        load_sweep(write_sweep(tmp_path, body, "stop", top)).runs()
    assert e.value.key == "initial" and "run 1" in e.value.message and "outside the box" in e.value.message
    runs = load_sweep(write_sweep(tmp_path, body, "record", top + 'on_invalid = "record"\n')).runs()
    assert runs[0].invalid is None and "outside the box" in runs[1].invalid


@pytest.mark.parametrize(
    ("body", "key"),
    [
        ("[grid]\ncontroller.sigma = 0.1\n", "grid.controller.sigma"),
        ("[grid]\ncontroller.sigma = []\n", "grid.controller.sigma"),
        ("[grid]\ncontroller.sigma = { low = 0.0, high = 1.0 }\n", "grid.controller.sigma"),
        ("[random]\ncontroller.sigma = { low = 0.0, high = 1.0 }\n", "random.n"),
        ("[random]\nn = 3\ncontroller.sigma = { low = 1.0, high = 0.5 }\n", "random.controller.sigma"),
        ("[random]\nn = 3\ncontroller.sigma = { low = 0.0, high = 1.0, log = true }\n", "random.controller.sigma"),
        ("[grid]\nforce.amplitude = { values = [\"x\"], multiply = true }\n", None),
        ("[grid.controller]\nsigma = [0.0]\n[bogus]\nx = 1\n", "bogus"),
        ("[grid]\ncontroller.sigma = [0.0]\n[random]\nn = 2\ncontroller.sigma = { low = 0.0, high = 1.0 }\n",
         "controller.sigma"),
    ],
)  # fmt: skip
def test_malformed_sweep_files_name_the_key(tmp_path, body, key):
    with pytest.raises(ScenarioError) as e:
        load_sweep(write_sweep(tmp_path, body, top="max_runs = 5" if "saturation" in body else "")).runs()
    assert e.value.key == key


def test_a_missing_base_is_reported(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text('base = "nowhere.toml"\n')
    with pytest.raises(ScenarioError, match="not found") as e:
        load_sweep(path)
    assert e.value.key == "base"


def test_dotted_path_helpers():
    assert parse_path("initial.x[1]") == ["initial", "x", 1]
    with pytest.raises(ValueError):
        parse_path("initial..x")
    with pytest.raises(ValueError):
        parse_path("initial.x[a]")
    d = {"a": {"b": [1, 2]}}
    set_path(d, "a.b[1]", 5)
    set_path(d, "c.d", 1)
    assert d == {"a": {"b": [1, 5]}, "c": {"d": 1}} and get_path(d, "a.b[1]") == 5
    with pytest.raises(ValueError):
        set_path(d, "a.b[7]", 0)
    with pytest.raises(ValueError):
        set_path(d, "c.d.e", 0)


def test_the_shipped_sweeps_expand_and_validate():
    root = PAPER.parent / "sweeps"
    sweeps = {name: load_sweep(root / f"{name}.toml") for name in ("ablation", "remark1", "theta-hat")}
    runs = {name: sw.expand() for name, sw in sweeps.items()}
    assert {name: len(r) for name, r in runs.items()} == {"ablation": 54, "remark1": 2 * 31 * 31, "theta-hat": 64}
    assert build_errors([(r.index, r.scenario) for r in runs["ablation"]]) == []
    corners = [r for r in runs["remark1"] if {abs(v) for v in r.scenario.initial.x} == {0.145}]
    assert len(corners) == 8 and build_errors([(r.index, r.scenario) for r in corners]) == []


@pytest.mark.slow
def test_every_run_of_the_shipped_sweeps_passes_the_build_time_checks():
    for path in sorted((PAPER.parent / "sweeps").glob("*.toml")):
        assert all(r.invalid is None for r in load_sweep(path).runs()), path


def test_a_typo_in_a_sweep_section_gets_the_closest_key(tmp_path):
    from blfrun.app.sweep.spec import sweep_from_dict
    from blfrun.core.errors import ScenarioError

    with pytest.raises(ScenarioError) as e:
        sweep_from_dict({"name": "x", "base": {}, "gird": {"controller.sigma": [0.0, 0.01]}}, tmp_path)
    assert e.value.key == "gird" and "did you mean 'grid'" in e.value.message


@pytest.mark.parametrize(
    ("body", "key", "needle"),
    [
        ('[grid]\n"initial.x[0]" = { linspace = [-0.1, 0.1, 1000000000] }\n', "grid.initial.x[0]",
         "1,000,000,000 values, more than the 100,000 runs"),
        ("[random]\nn = 1000000000\ncontroller.sigma = { low = 0.0, high = 0.1 }\n", "random.n",
         "1,000,000,000 values"),
        ("[grid]\ncontroller.sigma = [0.0, 0.01, 0.1]\nreference.saturation = ['soft', 'hard']\n",
         "grid.reference.saturation", "the sweep reaches 6 runs at this axis, more than max_runs = 5"),
        ("[random]\nn = 3\ncontroller.sigma = { low = 0.0, high = 1e300, integer = true }\n", "random.controller.sigma",
         "1e+300 is outside the range"),
    ],
)
def test_sweep_size_is_refused_before_allocating(tmp_path, body, key, needle):
    import time

    t0 = time.perf_counter()
    with pytest.raises(ScenarioError) as e:
        load_sweep(write_sweep(tmp_path, body, top="max_runs = 5" if "saturation" in body else ""))
    assert e.value.key == key and needle in e.value.message, e.value
    assert time.perf_counter() - t0 < 5  # nothing of the 1e9 values was allocated


def test_max_runs_has_a_hard_ceiling(tmp_path):
    """``max_runs = 1e12`` let a 1e9-value linspace through to a MemoryError (exit 3) in validate and sweep."""
    import resource
    import subprocess

    def cap_memory() -> None:  # without the ceiling the child fails with a MemoryError, not the machine
        resource.setrlimit(resource.RLIMIT_AS, (3 << 30, 3 << 30))

    p = write_sweep(tmp_path, "[grid]\ncontroller.sigma = { linspace = [0.0, 1.0, 1000000000] }\n",
                    top="max_runs = 1000000000000")  # fmt: skip
    for cmd in (["validate", str(p)], ["sweep", str(p), "--out", str(tmp_path / "out"), "--no-report"]):
        r = subprocess.run([*BLFRUN, *cmd], capture_output=True, text=True, timeout=120,
                           preexec_fn=cap_memory)  # fmt: skip
        assert r.returncode == 2 and "max_runs: Input should be less than or equal to 10000000" in r.stderr, r.stderr


def test_max_runs_admits_a_sweep_of_exactly_that_size(tmp_path):
    sw = load_sweep(write_sweep(tmp_path, "[grid]\ncontroller.sigma = [0.0, 0.01, 0.1]\n"
                                "reference.saturation = ['soft', 'hard']\n", top="max_runs = 6"))  # fmt: skip
    assert len(sw) == 6


def test_a_set_kind_replaces_the_section_like_an_override(tmp_path):
    sw = load_sweep(write_sweep(tmp_path, '[grid]\ncontroller.sigma = [0.0, 0.01]\n',
                                header=HEADER.replace("[set]", '[set]\n"force.kind" = "none"')))
    assert all(r.scenario.force.kind == "none" for r in sw.runs())


def test_a_scenario_file_given_as_a_sweep_says_so(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text("[controller]\nsigma = 0.0\n")
    with pytest.raises(ScenarioError, match="this is a scenario file, not a sweep file"):
        load_sweep(p)


def test_command_line_axes_build_the_same_sweep_as_a_file(tmp_path):
    from blfrun.app.sweep.spec import split_values, sweep_from_args, sweep_to_toml

    assert split_values('0,0.01,[1, 2],{a = 1, b = 2},"x,y"') == ["0", "0.01", "[1, 2]", "{a = 1, b = 2}", '"x,y"']
    table = sweep_from_args(PAPER, ["controller.sigma=0,0.01", "reference.saturation=soft,hard",
                                    "force.amplitude=[1.0, 2.0],[2.0, 4.0]"],
                            ["trajectory.radius=0.1,0.12", "trajectory.omega=0.6,0.5"],
                            overrides={"simulation.duration": 1.0, "simulation.output_dt": 0.05})  # fmt: skip
    assert table == sweep_from_args(PAPER, ["controller.sigma=0,0.01", "reference.saturation=soft,hard",
                                            "force.amplitude=[1.0, 2.0],[2.0, 4.0]"],
                                    ["trajectory.radius=0.1,0.12", "trajectory.omega=0.6,0.5"],
                                    overrides={"simulation.duration": 1.0, "simulation.output_dt": 0.05})  # fmt: skip
    generated = tmp_path / "generated.toml"
    generated.write_text(sweep_to_toml(table))
    by_hand = write_sweep(tmp_path, """
[grid]
controller.sigma = [0, 0.01]
reference.saturation = ["soft", "hard"]
force.amplitude = [[1.0, 2.0], [2.0, 4.0]]
[[zip]]
trajectory.radius = [0.1, 0.12]
trajectory.omega = [0.6, 0.5]
""", name=table["name"])  # fmt: skip
    a, b = load_sweep(generated), load_sweep(by_hand)
    assert len(a) == len(b) == 16
    assert [(x.path, x.values, x.block) for x in a.axes] == [(x.path, x.values, x.block) for x in b.axes]
    assert [r.scenario.resolved_dict() for r in a.expand()] == [r.scenario.resolved_dict() for r in b.expand()]


@pytest.mark.parametrize("arg", ["controller.sigma", "=0,1", "controller.sigma="])
def test_a_malformed_command_line_axis_says_how_to_write_it(arg):
    from blfrun.app.sweep.spec import sweep_from_args

    with pytest.raises(ValueError, match="write --grid PATH=V1,V2"):
        sweep_from_args(PAPER, [arg])


@pytest.mark.slow
def test_a_sweep_beyond_the_memory_budget_is_refused_with_one_line_before_anything_is_drawn(tmp_path):
    """``random n = 10M`` under ``max_runs = 10M`` passed 5.5 GB drawing and expanding, then exit 3 (SystemError)."""
    import resource
    import subprocess

    def cap_memory() -> None:  # without the estimate the child fails for want of memory, not the machine
        resource.setrlimit(resource.RLIMIT_AS, (3 << 30, 3 << 30))

    cases = [
        ("[random]\nn = 10000000\ncontroller.theta_hat_0 = { low = [-2.0, -2.0], high = [6.0, 6.0] }\n", "random.n",
         ["validate", "sweep"]),
        ('[grid]\ncontroller.sigma = [0.0, 0.01]\n"initial.x[0]" = { linspace = [-0.1, 0.1, 5000000] }\n',
         "grid.initial.x[0]", ["validate"]),
    ]  # fmt: skip
    for k, (body, key, commands) in enumerate(cases):
        p = write_sweep(tmp_path, body, name=f"big{k}", top="max_runs = 10000000")
        for command in commands:
            cmd = [command, str(p)] + (["--out", str(tmp_path / "out"), "--no-report"] if command == "sweep" else [])
            r = subprocess.run([*BLFRUN, *cmd], capture_output=True, text=True,
                               timeout=120, preexec_fn=cap_memory)  # fmt: skip
            lines = r.stderr.strip().splitlines()
            assert r.returncode == 2 and len(lines) == 1, r.stderr[-2000:]
            assert lines[0].startswith(f"error: {p}: {key}: the sweep reaches 10,000,000 runs at this axis, ≈ ")
            assert "GiB of memory" in lines[0] and "split the sweep" in lines[0], lines[0]
        assert not (tmp_path / "out").exists()


def test_the_expansion_streams_and_any_point_is_computed_directly(tmp_path):
    from blfrun.app.sweep import spec
    sw = load_sweep(write_sweep(tmp_path, """
[grid]
controller.sigma = [0.0, 0.01, 0.02]
[[zip]]
trajectory.radius = [0.10, 0.12]
trajectory.omega = [0.6, 0.5]
[random]
n = 4
controller.lambda = { low = 0.5, high = 2.0 }
"""))  # fmt: skip
    points = list(sw.points())
    assert len(points) == len(sw) == 24
    assert [sw.point(i) for i in range(24)] == points
    runs = sw.iter_expand()
    assert not isinstance(runs, list)
    first = next(runs)
    assert first.index == 0 and first.values == points[0] and first.label == sw.label(points[0])
    expanded = sw.expand()
    assert [r.scenario.resolved_dict() for r in [first, *runs]] == [r.scenario.resolved_dict() for r in expanded]
    for i in (0, 13, 23):  # one run on its own, as a resumed sweep's report expands its worst runs again
        assert sw.run_spec(i).scenario.resolved_dict() == expanded[i].scenario.resolved_dict()
        assert (sw.run_spec(i).label, sw.run_spec(i).scenario.name) == (expanded[i].label, expanded[i].scenario.name)
    with pytest.raises(IndexError):
        sw.point(24)
    # at the budget: a sweep is taken up to it, refused one run beyond it (the estimate is linear in the runs)
    fit = spec.MEMORY_BUDGET // spec.BYTES_PER_RUN
    body = "[random]\nn = {n}\ncontroller.sigma = {{ low = 0.0, high = 0.1 }}\n"
    with pytest.raises(ScenarioError, match="GiB of memory"):
        load_sweep(write_sweep(tmp_path, body.format(n=fit + 1), name="over", top="max_runs = 10000000"))
    big = load_sweep(write_sweep(tmp_path, f"[grid]\ncontroller.sigma = {{ linspace = [0.0, 0.1, {fit}] }}\n",
                                 name="fit", top="max_runs = 10000000"))  # fmt: skip
    assert len(big) == fit and next(big.iter_expand()).index == 0  # the first run without expanding the others
