"""Tests of blfrun.scenario.trajectories: the paper's (46), exact derivatives, continuity, bounds, validation."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import TypeAdapter, ValidationError
from scipy.interpolate import CubicSpline

from blfrun.scenario import trajectories
from blfrun.scenario.trajectories import (
    DEFAULT_TRAJECTORY,
    CircleTrajectory,
    ConstantTrajectory,
    LissajousTrajectory,
    MinJerkTrajectory,
    TrajectoryConfig,
    WaypointsTrajectory,
)

ADAPTER = TypeAdapter(TrajectoryConfig)

WAYPOINTS_2D = WaypointsTrajectory(
    times=[0.5, 1.5, 3.0, 4.0, 6.0],
    points=[[0.0, 0.0], [0.1, -0.05], [0.02, 0.08], [-0.06, 0.03], [0.01, -0.02]],
)

CASES = {
    "circle": (CircleTrajectory(), 2),
    "circle-3d": (
        CircleTrajectory(center=[0.01, -0.02, 0.03], radius=0.05, omega=-1.3, phase=0.4, plane=(2, 0)),
        3,
    ),
    "lissajous": (
        LissajousTrajectory(center=[0.01, 0.0], amplitude=[0.1, 0.05], omega=[0.7, 1.9], phase=[0, 1]),
        2,
    ),
    "lissajous-3d": (LissajousTrajectory(amplitude=[0.1, 0.05, 0.02], omega=[0.7, 1.9, 3.1], phase=0.3), 3),
    "constant": (ConstantTrajectory(point=[0.03, -0.04]), 2),
    "min-jerk": (MinJerkTrajectory(start=[0.0, -0.1], goal=[0.1, 0.05], t_start=1.0, duration=2.5), 2),
    "min-jerk-3d": (MinJerkTrajectory(start=0.02, goal=[0.1, -0.1, 0.0], t_start=0.0, duration=4.0), 3),
    "waypoints": (WAYPOINTS_2D, 2),
    "waypoints-3d": (
        WaypointsTrajectory(times=[0.0, 1.0, 2.5], points=[[0, 0, 0], [0.05, 0.1, -0.1], 0.02]),
        3,
    ),
}


def _times_away_from(breakpoints: np.ndarray, t: np.ndarray, gap: float) -> np.ndarray:
    if breakpoints.size == 0:
        return t
    dist = np.min(np.abs(t[:, None] - breakpoints[None, :]), axis=1)
    return t[dist > gap]


# --- the paper ---------------------------------------------------------------------------------------


def test_default_circle_is_equation_46():
    t = np.linspace(0.0, 60.0, 6001)
    x, dx, ddx = DEFAULT_TRAJECTORY.build(2, None).evaluate(t)
    ref = np.stack([0.14 * np.cos(0.5 * t), 0.14 * np.sin(0.5 * t)], axis=-1)
    dref = np.stack([-0.07 * np.sin(0.5 * t), 0.07 * np.cos(0.5 * t)], axis=-1)
    np.testing.assert_allclose(x, ref, rtol=0, atol=1e-15)
    np.testing.assert_allclose(dx, dref, rtol=0, atol=1e-15)
    np.testing.assert_allclose(ddx, -0.25 * ref, rtol=0, atol=1e-15)
    assert DEFAULT_TRAJECTORY == CircleTrajectory()


def test_paper_kd_is_tight():
    kd = CircleTrajectory().bound(2, 60.0)
    assert kd.shape == (2,)
    np.testing.assert_allclose(kd, [0.14, 0.14], rtol=1e-15)
    assert np.all(kd >= 0.14)  # an upper bound, and tight (Assumption 1)


def test_circle_3d_third_axis_stays_at_center():
    sig = CircleTrajectory(center=[0.0, 0.0, 0.05], plane=(0, 1)).build(3)
    t = np.linspace(0, 20, 201)
    x, dx, ddx = sig.evaluate(t)
    np.testing.assert_array_equal(x[:, 2], 0.05)
    np.testing.assert_array_equal(dx[:, 2], 0.0)
    np.testing.assert_array_equal(ddx[:, 2], 0.0)
    np.testing.assert_allclose(np.hypot(x[:, 0], x[:, 1]), 0.14, atol=1e-15)


# --- exact derivatives -------------------------------------------------------------------------------


@pytest.mark.parametrize("name", list(CASES))
def test_derivatives_match_finite_differences(name):
    cfg, n = CASES[name]
    sig = cfg.build(n, None)
    h1, h2 = 1e-4, 1e-3  # truncation O(h²) against rounding O(eps/h) and O(eps/h²)
    t = _times_away_from(sig.breakpoints(), np.linspace(-1.0, 8.0, 1801), 3 * h2)
    x, dx, ddx = sig.evaluate(t)
    fd1 = (sig.value(t + h1) - sig.value(t - h1)) / (2 * h1)
    fd2 = (sig.value(t + h2) - 2 * x + sig.value(t - h2)) / h2**2
    fd21 = (sig.evaluate(t + h1)[1] - sig.evaluate(t - h1)[1]) / (2 * h1)
    scale1 = max(np.max(np.abs(dx)), 1e-3)
    scale2 = max(np.max(np.abs(ddx)), 1e-3)
    np.testing.assert_allclose(dx, fd1, rtol=0, atol=1e-6 * scale1)
    np.testing.assert_allclose(ddx, fd21, rtol=0, atol=1e-6 * scale2)
    np.testing.assert_allclose(ddx, fd2, rtol=0, atol=1e-5 * scale2)


# --- minimum jerk ------------------------------------------------------------------------------------


def test_min_jerk_formula_and_holds():
    cfg = MinJerkTrajectory(start=[0.0, -0.1], goal=[0.1, 0.05], t_start=1.0, duration=2.5)
    sig = cfg.build(2)
    x0, x1 = np.array([0.0, -0.1]), np.array([0.1, 0.05])
    t = np.linspace(1.0, 3.5, 101)
    s = (t - 1.0) / 2.5
    ref = x0 + (x1 - x0) * (10 * s**3 - 15 * s**4 + 6 * s**5)[:, None]
    np.testing.assert_allclose(sig.value(t), ref, atol=1e-15)
    before, after = sig.evaluate(np.array([-5.0, 0.9])), sig.evaluate(np.array([3.6, 100.0]))
    np.testing.assert_array_equal(before[0], np.stack([x0, x0]))
    np.testing.assert_array_equal(after[0], np.stack([x1, x1]))
    assert not np.any(before[1:]) and not np.any(after[1:])
    assert len(sig.channels) == 1 and len(sig.channels[0].origin) == 3


@pytest.mark.parametrize("name", ["min-jerk", "min-jerk-3d"])
def test_min_jerk_is_c2_at_its_boundaries(name):
    cfg, n = CASES[name]
    sig = cfg.build(n)
    d = 1e-7
    for tb in sig.breakpoints():
        left, right = sig.evaluate(tb - d), sig.evaluate(tb + d)
        np.testing.assert_allclose(left[0], right[0], atol=1e-12)
        np.testing.assert_allclose(left[1], right[1], atol=1e-9)
        np.testing.assert_allclose(left[2], right[2], atol=1e-5)


# --- waypoints ---------------------------------------------------------------------------------------


def test_spline_passes_through_waypoints_and_matches_scipy():
    sig = WAYPOINTS_2D.build(2)
    t = np.asarray(WAYPOINTS_2D.times)
    P = np.asarray(WAYPOINTS_2D.points)
    np.testing.assert_allclose(sig.value(t), P, atol=1e-15)
    ref = CubicSpline(t, P, bc_type="clamped", axis=0)
    tt = np.linspace(t[0], t[-1], 997)[:-1]  # at t[-1] the hold piece (zero acceleration) takes over
    out = sig.evaluate(tt)
    for k in range(3):
        np.testing.assert_allclose(out[k], ref(tt, k), atol=1e-12)


def test_spline_is_at_rest_and_held_outside():
    sig = WAYPOINTS_2D.build(2)
    t0, t1 = WAYPOINTS_2D.times[0], WAYPOINTS_2D.times[-1]
    before = sig.evaluate(np.array([-3.0, t0 - 1e-3]))
    after = sig.evaluate(np.array([t1, t1 + 50.0]))
    np.testing.assert_array_equal(before[0], np.tile(WAYPOINTS_2D.points[0], (2, 1)))
    np.testing.assert_allclose(after[0], np.tile(WAYPOINTS_2D.points[-1], (2, 1)), atol=1e-15)
    assert not np.any(before[1:]) and not np.any(after[1:])
    np.testing.assert_allclose(sig.evaluate(t0)[1], 0.0, atol=1e-15)  # clamped: zero end velocities


def test_spline_continuity_at_knots():
    sig = WAYPOINTS_2D.build(2)
    d = 1e-8
    knots = np.asarray(WAYPOINTS_2D.times)
    for j, tb in enumerate(knots):
        left, right = sig.evaluate(tb - d), sig.evaluate(tb + d)
        np.testing.assert_allclose(left[0], right[0], atol=1e-9)
        np.testing.assert_allclose(left[1], right[1], atol=1e-6)
        if 0 < j < len(knots) - 1:  # C² inside; the acceleration jumps where the holds begin
            np.testing.assert_allclose(left[2], right[2], atol=1e-5)


def test_two_waypoints_scalar_points():
    sig = WaypointsTrajectory(times=[0.0, 2.0], points=[0.0, 0.1]).build(3)
    np.testing.assert_allclose(sig.value(1.0), [0.05, 0.05, 0.05], atol=1e-15)
    np.testing.assert_allclose(sig.value(2.0), [0.1, 0.1, 0.1], atol=1e-15)


# --- bounds (Assumption 1) ---------------------------------------------------------------------------


@pytest.mark.parametrize("name", list(CASES))
@pytest.mark.parametrize("duration", [0.7, 3.3, 40.0])
def test_bound_covers_sampled_max(name, duration):
    cfg, n = CASES[name]
    sig = cfg.build(n)
    rng = np.random.default_rng(0)
    t = np.concatenate([np.linspace(0.0, duration, 100003), rng.uniform(0.0, duration, 10000)])
    sampled = np.max(np.abs(sig.value(t)), axis=0)
    kd = cfg.bound(n, duration)
    assert kd.shape == (n,)
    assert np.all(kd >= sampled)
    np.testing.assert_allclose(kd, sampled, rtol=1e-6, atol=1e-15)  # and tight up to the grid's resolution


def test_bound_exact_cases():
    assert np.array_equal(ConstantTrajectory(point=[0.03, -0.04]).bound(2, 5.0), [0.03, 0.04])
    lis = LissajousTrajectory(center=[0.01, -0.02], amplitude=[0.1, 0.05], omega=1.0)
    np.testing.assert_allclose(lis.bound(2, 10.0), [0.11, 0.07], rtol=1e-15)
    np.testing.assert_allclose(lis.bound(2), [0.11, 0.07], rtol=1e-15)
    # over a short window the circle's x_2 = 0.14 sin(0.5 t) only reaches 0.14 sin(0.5)
    np.testing.assert_allclose(CircleTrajectory().bound(2, 1.0), [0.14, 0.14 * np.sin(0.5)], rtol=1e-12)
    mj = MinJerkTrajectory(start=[0.0, -0.1], goal=[0.1, 0.05], t_start=1.0, duration=2.5)
    np.testing.assert_allclose(mj.bound(2, 10.0), [0.1, 0.1], rtol=1e-12)
    np.testing.assert_allclose(mj.bound(2, 2.25), [0.05, 0.1], rtol=1e-12)  # halfway through the move
    np.testing.assert_allclose(mj.bound(2), [0.1, 0.1], rtol=1e-12)


def test_bound_sees_spline_overshoot():
    # the spline overshoots between the waypoints: the bound must exceed every |waypoint|
    cfg = WaypointsTrajectory(times=[0.0, 1.0, 2.0], points=[0.0, 0.1, 0.0])
    kd = cfg.bound(2, 2.0)
    assert np.all(kd >= 0.1)
    dense = np.max(np.abs(cfg.build(2).value(np.linspace(0, 2, 200001))), axis=0)
    np.testing.assert_allclose(kd, dense, rtol=1e-9)


def test_bound_rejects_negative_duration():
    with pytest.raises(ValueError, match="duration"):
        CircleTrajectory().bound(2, -1.0)


# --- validation --------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("cfg", "field"),
    [
        (CircleTrajectory(center=[0.0, 0.0]), "circle.center"),
        (LissajousTrajectory(amplitude=[0.1, 0.1]), "lissajous.amplitude"),
        (LissajousTrajectory(omega=[0.1, 0.2, 0.3, 0.4]), "lissajous.omega"),
        (ConstantTrajectory(point=[0.0, 0.1]), "constant.point"),
        (MinJerkTrajectory(goal=[0.0, 0.1]), "min-jerk.goal"),
        (WaypointsTrajectory(times=[0, 1], points=[[0, 0, 0], [0.1, 0.1]]), r"waypoints.points\[1\]"),
    ],
)
def test_wrong_per_axis_length_names_the_field(cfg, field):
    with pytest.raises(ValueError, match=field):
        cfg.build(3, None)


def test_circle_plane_checks():
    with pytest.raises(ValidationError, match="plane"):
        CircleTrajectory(plane=(1, 1))
    with pytest.raises(ValueError, match="circle.plane"):
        CircleTrajectory(plane=(0, 2)).build(2)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"times": [0.0, 1.0, 1.0], "points": [0, 0, 0]}, "strictly increasing"),
        ({"times": [0.0, 2.0, 1.0], "points": [0, 0, 0]}, r"times\[2\]"),
        ({"times": [0.0], "points": [0]}, "times"),
        ({"times": [0.0, 1.0, 2.0], "points": [0, 0]}, "points"),
    ],
)
def test_waypoints_validation(kwargs, match):
    with pytest.raises(ValidationError, match=match):
        WaypointsTrajectory(**kwargs)


@pytest.mark.parametrize(
    "data",
    [
        {"kind": "circle", "radius": 0.1, "radus": 0.1},
        {"kind": "circle", "radius": -0.1},
        {"kind": "min-jerk", "duration": 0.0},
        {"kind": "spiral"},
        {"radius": 0.1},
    ],
)
def test_bad_sections_rejected(data):
    with pytest.raises(ValidationError):
        ADAPTER.validate_python(data)


def test_unknown_key_is_named():
    with pytest.raises(ValidationError, match="radus"):
        ADAPTER.validate_python({"kind": "circle", "radus": 0.1})


def test_non_finite_values_rejected():
    with pytest.raises(ValueError, match="finite"):  # rejected by the model already (Section: allow_inf_nan=False)
        CircleTrajectory(center=float("nan")).build(2)


def test_union_dispatches_on_kind():
    expected = {
        "circle": CircleTrajectory,
        "lissajous": LissajousTrajectory,
        "constant": ConstantTrajectory,
        "min-jerk": MinJerkTrajectory,
        "waypoints": WaypointsTrajectory,
    }
    for kind, cls in expected.items():
        assert type(ADAPTER.validate_python({"kind": kind})) is cls


def test_models_are_frozen():
    cfg = CircleTrajectory()
    with pytest.raises(ValidationError):
        cfg.radius = 0.2  # type: ignore[misc]


def test_public_api_documented():
    for name in trajectories.__all__:
        obj = getattr(trajectories, name)
        if isinstance(obj, type):
            assert obj.__doc__ and obj.build.__doc__ and obj.bound.__doc__, name
            for field, info in obj.model_fields.items():
                assert info.description, f"{name}.{field} has no description"


def test_bound_of_a_piece_mixing_a_ramp_and_a_sinusoid_is_a_bound_not_a_sample():
    """A plugin may build a piece with a polynomial and a sinusoid (no closed form for its extrema): its k_d is
    certified by branch and bound, never the maximum of a grid that can miss the crest (here ω = 900 rad/s, ~6
    samples a period on a 20001-point grid of 40 s)."""
    from blfrun.signals.piecewise import Channel, Signal

    class Mixed(trajectories.Trajectory):
        kind: str = "mixed"

        def build(self, n, base_dir=None):
            poly, sin = Channel.empty_pieces(1, n)
            poly[0, :, 1] = 1e-3
            sin[0, :, :] = (0.05, 900.0, 0.3)
            return Signal(n, (Channel(np.zeros(0), np.zeros(1), poly, sin),))

    cfg = Mixed()
    kd = cfg.bound(2, 40.0)
    t = np.linspace(39.0, 40.0, 2_000_001)  # the ramp puts the largest crest in the last second
    dense = np.max(np.abs(cfg.build(2).value(t)), axis=0)
    assert np.all(kd >= dense)
    miss = 0.05 * 900.0**2 * (t[1] - t[0]) ** 2 / 8  # what the dense sample itself may miss, 1.3e-9 m
    assert np.all(kd - dense <= miss + 1e-10 * kd)
    assert "certified" in cfg.extremes(2, 40.0).method(0)
