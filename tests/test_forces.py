"""Tests of blfrun.scenario.forces: the paper's (47), continuity, sums, CSV data, bounds, validation."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from pydantic import TypeAdapter, ValidationError

from blfrun.scenario import forces
from blfrun.scenario.forces import (
    DEFAULT_FORCE,
    ConstantForce,
    CsvForce,
    ForceConfig,
    NoForce,
    PulseForce,
    SinusoidForce,
    StepForce,
    SumForce,
)
from blfrun.signals.piecewise import ScalarSignal

ADAPTER = TypeAdapter(ForceConfig)


def paper_47(t: np.ndarray, a=(1.0, 2.0)) -> np.ndarray:
    """(47) exactly as printed."""
    a = np.asarray(a)
    t = np.asarray(t)[:, None]
    return np.where(
        (t >= 10) & (t < 11),
        a * (1 - np.cos(np.pi * t)),
        np.where((t >= 11) & (t < 20), 2 * a, np.where((t >= 20) & (t < 21), a * (1 + np.cos(np.pi * t)), 0.0)),
    )


def write_csv(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


# --- the paper ---------------------------------------------------------------------------------------


def test_default_pulse_is_equation_47():
    t = np.concatenate([np.linspace(0.0, 30.0, 30001), [10.0, 11.0, 20.0, 21.0, 10.5, 20.5]])
    f = DEFAULT_FORCE.build(2, None).value(t)
    np.testing.assert_allclose(f, paper_47(t), rtol=0, atol=1e-13)
    assert DEFAULT_FORCE == PulseForce()
    np.testing.assert_array_equal(PulseForce().build(2).value(np.array([9.999, 21.0, 25.0])), 0.0)
    np.testing.assert_allclose(PulseForce().build(2).value(15.0), [2.0, 4.0], rtol=0, atol=0)


def test_paper_Fe_is_tight():
    Fe = PulseForce().bound(2)
    assert Fe == pytest.approx(2.0 * math.sqrt(1.0**2 + 2.0**2), rel=1e-15)
    sampled = np.max(np.linalg.norm(PulseForce().build(2).value(np.linspace(0, 30, 30001)), axis=1))
    assert Fe >= sampled and Fe == pytest.approx(sampled, rel=1e-12)


@pytest.mark.parametrize(
    "cfg",
    [
        PulseForce(),
        PulseForce(amplitude=[0.5, -1.0, 3.0], onset=2.0, rise=0.3, hold=0.0, fall=2.5),
        PulseForce(amplitude=1.5, onset=0.0, rise=2.0, hold=1.0, fall=0.1),
    ],
)
def test_pulse_is_continuous_at_every_boundary(cfg):
    n = 3 if isinstance(cfg.amplitude, list) and len(cfg.amplitude) == 3 else 2
    sig = cfg.build(n)
    a = np.abs(np.broadcast_to(cfg.amplitude, (n,)))
    d = 1e-9
    edges = sig.breakpoints()
    assert len(edges) == (3 if cfg.hold == 0 else 4)
    for tb in edges:
        left, right = sig.value(tb - d), sig.value(tb + d)
        np.testing.assert_allclose(left, right, rtol=0, atol=1e-7 * a.max())
        np.testing.assert_allclose(sig.value(tb), left, rtol=0, atol=1e-7 * a.max())


def test_pulse_general_formula():
    cfg = PulseForce(amplitude=[0.5, -1.0], onset=2.0, rise=0.4, hold=3.0, fall=1.5)
    a = np.array([0.5, -1.0])
    t = np.linspace(0.0, 10.0, 5001)[:, None]
    t2 = 2.0 + 0.4 + 3.0
    ref = np.select(
        [t < 2.0, t < 2.4, t < t2, t < t2 + 1.5],
        [
            0 * a,
            a * (1 - np.cos(np.pi * (t - 2.0) / 0.4)),
            2 * a + 0 * t,
            a * (1 + np.cos(np.pi * (t - t2) / 1.5)),
        ],
        0 * a,
    )
    np.testing.assert_allclose(cfg.build(2).value(t[:, 0]), ref, rtol=0, atol=1e-14)
    assert cfg.bound(2) == pytest.approx(2 * np.linalg.norm(a), rel=1e-15)


# --- the other kinds ---------------------------------------------------------------------------------


def test_step_and_constant():
    t = np.array([-1.0, 4.999, 5.0, 6.0, 6.999, 7.0, 100.0])
    forever = StepForce(time=5.0, amplitude=[1.0, -2.0]).build(2).value(t)
    np.testing.assert_array_equal(forever, [[0, 0], [0, 0]] + [[1, -2]] * 5)
    pulse = StepForce(time=5.0, amplitude=[1.0, -2.0], duration=2.0).build(2).value(t)
    np.testing.assert_array_equal(pulse, [[0, 0], [0, 0]] + [[1, -2]] * 3 + [[0, 0]] * 2)
    assert StepForce(amplitude=[3.0, 4.0]).bound(2) == 5.0
    np.testing.assert_array_equal(
        ConstantForce(amplitude=[0.5, 1.0, 2.0]).build(3).value(t), np.tile([0.5, 1, 2], (7, 1))
    )
    assert ConstantForce(amplitude=-2.0).bound(3) == pytest.approx(2.0 * math.sqrt(3.0), rel=1e-15)


def test_sinusoid_window():
    cfg = SinusoidForce(
        amplitude=[1.0, 0.5], omega=[2.0, 3.0], phase=[0.1, -0.2], offset=[0.2, -0.1], start=1.0, stop=4.0
    )
    t = np.linspace(-2.0, 8.0, 2001)
    on = ((t >= 1.0) & (t < 4.0))[:, None]
    ref = np.where(
        on,
        np.array([0.2, -0.1]) + np.array([1.0, 0.5]) * np.sin(np.array([2.0, 3.0]) * t[:, None] + [0.1, -0.2]),
        0,
    )
    np.testing.assert_allclose(cfg.build(2).value(t), ref, rtol=0, atol=1e-14)
    always = SinusoidForce(amplitude=1.0, omega=1.0).build(2).value(t)
    np.testing.assert_allclose(always, np.tile(np.sin(t)[:, None], (1, 2)), atol=1e-15)
    assert cfg.bound(2) == pytest.approx(math.hypot(1.2, 0.6), rel=1e-15)
    open_ended = SinusoidForce(amplitude=1.0, start=2.0).build(2).value(np.array([1.0, 3.0]))
    np.testing.assert_allclose(open_ended, [[0, 0], [np.sin(3.0)] * 2], atol=1e-15)


def test_none_is_zero():
    sig = NoForce().build(3, None)
    assert sig.channels == () and sig.n == 3
    np.testing.assert_array_equal(sig.value(np.linspace(0, 10, 11)), 0.0)
    assert NoForce().bound(3) == 0.0


def test_sum_equals_sum_of_parts():
    parts = [
        PulseForce(),
        StepForce(time=3.0, amplitude=[0.5, -0.5], duration=4.0),
        SinusoidForce(amplitude=[0.2, 0.1], omega=5.0, start=12.0, stop=18.0),
    ]
    total = SumForce(terms=[parts[0], SumForce(terms=parts[1:]), NoForce()])
    t = np.linspace(0.0, 30.0, 3001)
    expected = sum(p.build(2).value(t) for p in parts)
    np.testing.assert_allclose(total.build(2).value(t), expected, rtol=0, atol=1e-15)
    assert total.bound(2) == pytest.approx(sum(p.bound(2) for p in parts), rel=1e-15)
    assert np.max(np.linalg.norm(total.build(2).value(t), axis=1)) <= total.bound(2)
    assert SumForce().build(2).channels == () and SumForce().bound(2) == 0.0


def test_sum_parses_recursively():
    cfg = ADAPTER.validate_python(
        {
            "kind": "sum",
            "terms": [{"kind": "pulse"}, {"kind": "sum", "terms": [{"kind": "constant", "amplitude": 1}]}],
        }
    )
    assert isinstance(cfg, SumForce) and isinstance(cfg.terms[0], PulseForce)
    assert isinstance(cfg.terms[1], SumForce) and isinstance(cfg.terms[1].terms[0], ConstantForce)
    with pytest.raises(ValidationError, match="amplitud"):
        ADAPTER.validate_python({"kind": "sum", "terms": [{"kind": "constant", "amplitud": 1}]})


# --- CSV -----------------------------------------------------------------------------------------------


def test_csv_matches_numpy_interp(tmp_path):
    write_csv(
        tmp_path / "f.csv",
        "t, f_e_1, f_e_2, extra\n0.0, 0.0, 1.0, x\n0.5, 2.0, -1.0, x\n\n"
        "# comment\n2.0, 1.0, 0.0, x\n3.5, -1.5, 4.0, x\n",
    )
    cfg = CsvForce(path="f.csv", scale=2.0)
    sig = cfg.build(2, tmp_path)
    ts = np.array([0.0, 0.5, 2.0, 3.5])
    F = 2.0 * np.array([[0.0, 1.0], [2.0, -1.0], [1.0, 0.0], [-1.5, 4.0]])
    t = np.linspace(-1.0, 5.0, 6001)
    ref = np.stack([np.interp(t, ts, F[:, i]) for i in range(2)], axis=-1)
    np.testing.assert_allclose(sig.value(t), ref, rtol=0, atol=1e-14)
    np.testing.assert_allclose(sig.value(ts), F, rtol=0, atol=1e-14)
    assert cfg.bound(2, tmp_path) == pytest.approx(np.max(np.linalg.norm(F, axis=1)), rel=1e-15)
    assert cfg.bound(2, tmp_path) >= np.max(np.linalg.norm(sig.value(t), axis=1))


def test_csv_custom_columns_absolute_path_and_single_row(tmp_path):
    p = write_csv(tmp_path / "g.csv", "time,fx,fy,fz\n1.0,1,2,3\n")
    cfg = CsvForce(path=str(p), time_column="time", columns=["fz", "fx", "fy"])
    np.testing.assert_array_equal(cfg.build(3, Path("/nonexistent")).value(np.array([0.0, 5.0])), [[3, 1, 2]] * 2)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("t,f_e_1\n0,1\n1,2\n", "no column 'f_e_2'"),
        ("time,f_e_1,f_e_2\n0,1,2\n", "no column 't'"),
        ("t,f_e_1,f_e_2\n0,1,2\n1,abc,2\n", r"line 3, column 'f_e_1': 'abc'"),
        ("t,f_e_1,f_e_2\n0,1,2\n1,1\n", r"line 3, column 'f_e_2'"),
        ("t,f_e_1,f_e_2\n0,1,nan\n", "not a finite number"),
        ("t,f_e_1,f_e_2\n0,1,2\n1,1,2\n1,1,2\n", r"line 4: times must be strictly increasing"),
        ("t,f_e_1,f_e_2\n0,1,2\n2,1,2\n1,1,2\n", "strictly increasing"),
        ("t,f_e_1,f_e_2\n", "no data rows"),
        ("", "empty"),
    ],
)
def test_csv_bad_data_names_file(tmp_path, text, match):
    write_csv(tmp_path / "bad.csv", text)
    cfg = CsvForce(path="bad.csv")
    for call in (cfg.build, cfg.bound):
        with pytest.raises(ValueError, match=match) as err:
            call(2, tmp_path)
        assert "bad.csv" in str(err.value)


def test_csv_missing_file(tmp_path):
    with pytest.raises(ValueError, match="missing.csv"):
        CsvForce(path="missing.csv").build(2, tmp_path)


def test_csv_column_count_must_match(tmp_path):
    write_csv(tmp_path / "f.csv", "t,a\n0,1\n")
    with pytest.raises(ValueError, match="csv.columns"):
        CsvForce(path="f.csv", columns=["a"]).build(2, tmp_path)


# --- bounds (Assumption 2) -----------------------------------------------------------------------------


@pytest.mark.parametrize(
    "cfg",
    [
        PulseForce(amplitude=[0.5, -1.0], onset=1.0, rise=0.7, hold=0.0, fall=0.3),
        StepForce(time=1.0, amplitude=[-1.0, 2.0], duration=1.0),
        ConstantForce(amplitude=[0.3, 0.4]),
        SinusoidForce(amplitude=[1.0, 0.5], omega=[2.0, 3.0], offset=[0.2, -0.1]),
        SumForce(terms=[PulseForce(), SinusoidForce(amplitude=0.3, omega=7.0)]),
        NoForce(),
    ],
)
def test_bound_covers_sampled_max(cfg):
    t = np.linspace(-5.0, 40.0, 90001)
    sampled = np.max(np.linalg.norm(cfg.build(2).value(t), axis=1))
    assert cfg.bound(2) >= sampled


# --- validation ------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("cfg", "field"),
    [
        (PulseForce(), "pulse.amplitude"),
        (StepForce(amplitude=[1.0, 2.0]), "step.amplitude"),
        (ConstantForce(amplitude=[1.0, 2.0]), "constant.amplitude"),
        (SinusoidForce(omega=[1.0, 2.0]), "sinusoid.omega"),
        (SinusoidForce(offset=[1.0, 2.0, 3.0, 4.0]), "sinusoid.offset"),
        (SumForce(terms=[ConstantForce(), PulseForce()]), "pulse.amplitude"),
    ],
)
@pytest.mark.parametrize("method", ["build", "bound"])
def test_wrong_per_axis_length_names_the_field(cfg, field, method):
    with pytest.raises(ValueError, match=field):
        getattr(cfg, method)(3, None)


@pytest.mark.parametrize(
    "data",
    [
        {"kind": "pulse", "amplitude": [1, 2], "onsett": 3},
        {"kind": "pulse", "rise": 0.0},
        {"kind": "pulse", "hold": -1.0},
        {"kind": "step", "duration": 0.0},
        {"kind": "sinusoid", "start": 2.0, "stop": 2.0},
        {"kind": "csv"},
        {"kind": "none", "amplitude": 1.0},
        {"kind": "gust"},
        {"amplitude": 1.0},
    ],
)
def test_bad_sections_rejected(data):
    with pytest.raises(ValidationError):
        ADAPTER.validate_python(data)


def test_unknown_key_is_named():
    with pytest.raises(ValidationError, match="onsett"):
        ADAPTER.validate_python({"kind": "pulse", "onsett": 3})


def test_union_dispatches_on_kind():
    expected = {
        "pulse": PulseForce,
        "step": StepForce,
        "constant": ConstantForce,
        "sinusoid": SinusoidForce,
        "sum": SumForce,
        "none": NoForce,
    }
    for kind, cls in expected.items():
        assert type(ADAPTER.validate_python({"kind": kind})) is cls
    assert type(ADAPTER.validate_python({"kind": "csv", "path": "x.csv"})) is CsvForce


def test_public_api_documented():
    for name in forces.__all__:
        obj = getattr(forces, name)
        if isinstance(obj, type):
            assert obj.__doc__ and obj.build.__doc__ and obj.bound.__doc__, name
            for field, info in obj.model_fields.items():
                assert info.description, f"{name}.{field} has no description"


# --- scale ---------------------------------------------------------------------------------------------


def _python_calls(fn) -> int:
    """How many Python function calls (generator resumptions included) ``fn()`` makes: an operation count."""
    import sys

    count = 0

    def prof(frame, event, arg):
        nonlocal count
        count += event == "call"

    sys.setprofile(prof)
    try:
        fn()
    finally:
        sys.setprofile(None)
    return count


def test_a_sum_is_built_in_time_linear_in_its_terms():
    # was quadratic: each `+` copied and re-checked every channel so far (20,000 terms took 92 s to validate)
    def cost(m: int) -> int:
        f = SumForce(terms=[ConstantForce(amplitude=[0.1 * k, 0.0]) for k in range(m)])
        return _python_calls(lambda: f.build(2))

    small, large = cost(300), cost(1200)
    assert large < 5 * small, (small, large)  # linear: ≈ 4×; the old build took ≈ 12× here


def test_a_long_sum_is_evaluated_compiled_to_rounding_and_a_short_one_as_before():
    rng = np.random.default_rng(3)
    terms = [SinusoidForce(amplitude=[float(a), float(b)], omega=float(w), phase=float(p))
             for a, b, w, p in rng.random((40, 4)) * [1.0, 1.0, 10.0, 3.0]]  # fmt: skip
    t = np.array([0.0, 0.3, 1.7, 2.5, 9.0])
    for m in (3, 40):  # 3 channels: the numpy path, bit for bit; 40: the compiled evaluator of the kernels
        sig = SumForce(terms=terms[:m]).build(2)
        assert len(sig.channels) == m
        parts = sum(c.evaluate(t) for c in sig.channels)
        got = sig.evaluate(t)
        scalar = np.stack([np.stack(ScalarSignal(sig).evaluate(float(x))) for x in t], axis=1)
        if m == 3:
            assert np.array_equal(got, parts) and np.array_equal(sig.value(t), parts[0])
        scale = np.max(np.abs(parts), axis=1, keepdims=True)
        assert np.max(np.abs(got - parts) / scale) <= 1e-12
        assert np.max(np.abs(scalar - parts) / scale) <= 1e-12
