"""Tests of blfrun.signals.bounds: every kind's bound of its signal over a window is ≥ the true supremum and tight.

Each bound is compared with a dense sample (10⁶ points plus the breakpoints): it must never be below the sample's
extreme, and must be within a tolerance of it (the sample's own miss, A ω² h²/8 ≈ 1e-10 relative, included).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from blfrun.scenario.forces import ConstantForce as ConstantF
from blfrun.scenario.forces import CsvForce, NoForce, PulseForce, SinusoidForce, StepForce, SumForce
from blfrun.scenario.trajectories import (
    CircleTrajectory,
    ConstantTrajectory,
    LissajousTrajectory,
    MinJerkTrajectory,
    Trajectory,
    WaypointsTrajectory,
)
from blfrun.signals.bounds import Curvature, certified_range, signal_range
from blfrun.signals.piecewise import Channel, Signal

T = 23.7  # not a multiple of any period below


def dense(signal: Signal, t1: float, points: int = 1_000_001) -> tuple[np.ndarray, np.ndarray]:
    """(min, max) per axis on a dense grid plus the breakpoints and the floats just below them."""
    bp = signal.breakpoints()
    bp = bp[(bp > 0) & (bp <= t1)]
    t = np.concatenate([np.linspace(0.0, t1, points), bp, np.nextafter(bp, -np.inf)])
    v = signal.value(t)
    return v.min(axis=0), v.max(axis=0)


def assert_tight(signal: Signal, rng_, t1: float, rtol: float) -> None:
    lo, hi = dense(signal, t1)
    assert np.all(rng_.hi >= hi) and np.all(rng_.lo <= lo)
    scale = np.maximum(np.abs(lo), np.abs(hi)) + 1e-6  # an axis at 0 (a constant minus its shift) to 1e-15 m
    assert np.all((rng_.hi - hi) / scale <= rtol) and np.all((lo - rng_.lo) / scale <= rtol)


class MixedPiece(Trajectory):
    """A plugin-like trajectory: a ramp plus a sinusoid on one piece (no closed form for its extrema)."""

    kind: str = "mixed"

    def build(self, n: int, base_dir: Path | None = None) -> Signal:
        poly, sin = Channel.empty_pieces(1, n)
        poly[0, :, 1] = 0.004
        sin[0, :, :] = (0.05, 2.3, 0.4)
        return Signal(n, (Channel(np.zeros(0), np.zeros(1), poly, sin),))


TRAJECTORIES = {
    "circle": (CircleTrajectory(center=[0.01, -0.02], radius=0.13, omega=0.77, phase=0.3), True),
    "lissajous": (LissajousTrajectory(center=[0.02, 0.0], amplitude=[0.1, 0.07], omega=[1.3, 2.9], phase=[1, 2]), True),
    "constant": (ConstantTrajectory(point=[0.03, -0.04]), True),
    "min-jerk": (MinJerkTrajectory(start=[0.0, -0.1], goal=[0.1, 0.05], t_start=1.0, duration=2.5), True),
    "waypoints": (
        WaypointsTrajectory(
            times=[0.5, 1.5, 3.0, 4.0, 6.0], points=[[0, 0], [0.1, -0.05], [0.02, 0.08], [-0.06, 0.03], [0.01, -0.02]]
        ),
        True,
    ),  # fmt: skip
    "plugin (ramp + sinusoid on one piece)": (MixedPiece(), False),
}


@pytest.mark.parametrize("name", list(TRAJECTORIES))
def test_trajectory_bounds_cover_a_dense_sample_and_are_tight(name):
    cfg, exact = TRAJECTORIES[name]
    shift = np.array([0.03, -0.01])  # an asymmetric box's shift: the signed sides both matter
    r = cfg.extremes(2, T, shift)
    assert bool(r.exact.all()) is exact
    assert_tight(cfg.build(2).shifted(-shift), r, T, 1e-9)
    assert ("exact extremum" in r.method(0)) is exact and (exact or "certified" in r.method(0))


def _csv(tmp_path: Path) -> CsvForce:
    t = np.linspace(0.0, 20.0, 4001)
    f = np.stack([np.sin(1.7 * t) + 0.3 * np.cos(11 * t), np.exp(-0.1 * t) * np.cos(3 * t)], axis=1)
    path = tmp_path / "f.csv"
    path.write_text(
        "t,f_e_1,f_e_2\n"
        + "\n".join(f"{float(a)!r},{float(b)!r},{float(c)!r}" for a, b, c in zip(t, *f.T, strict=True))
    )
    return CsvForce(path=str(path))


FORCES = {
    "pulse": (PulseForce(), True),
    "step": (StepForce(time=3.0, amplitude=[-1.0, 2.0], duration=4.0), True),
    "constant": (ConstantF(amplitude=[0.3, -0.4]), True),
    "sinusoid": (SinusoidForce(amplitude=[1.0, 0.5], omega=[2.0, 3.0], offset=[0.2, -0.1], start=1.0, stop=17.0), True),
    "sum of different frequencies": (
        SumForce(
            terms=[
                SinusoidForce(amplitude=[1.0, 0.4], omega=1.0),
                SinusoidForce(amplitude=[0.5, 0.3], omega=2.7, phase=1.0),
                PulseForce(onset=2.0),
            ]
        ),
        False,
    ),  # fmt: skip
    "csv": (None, True),
    "none": (NoForce(), True),
}


@pytest.mark.parametrize("name", list(FORCES))
def test_force_bounds_cover_a_dense_sample_and_are_tight(name, tmp_path):
    cfg, exact = FORCES[name]
    cfg = _csv(tmp_path) if cfg is None else cfg
    sig = cfg.build(2, tmp_path)
    r = signal_range(sig, 0.0, T)
    assert bool(r.exact.all()) is exact
    assert_tight(sig, r, T, 1e-9)
    # Assumption 2's F_e is a bound of the norm: never below the norm of the per-axis extremes' samples
    assert cfg.bound(2, tmp_path) >= np.max(np.linalg.norm(sig.value(np.linspace(0, T, 100001)), axis=1))


def test_a_sinusoid_too_fast_for_the_grid_is_bounded_without_resolving_it():
    """ω = 1e9 rad/s on top of a slow sinusoid: the branch and bound counts the fast one as a wiggle of ±2A
    until the intervals near the crests are short enough to resolve it."""
    sig = SumForce(terms=[SinusoidForce(amplitude=1.0, omega=0.5), SinusoidForce(amplitude=1e-9, omega=1e9)]).build(2)
    r = signal_range(sig, 0.0, T)
    assert not r.exact.any() and r.evaluations < 2_000_000
    assert np.all(r.hi >= 1.0) and np.all(r.hi <= 1.0 + 3e-9)


def test_certified_range_of_a_function_with_known_curvature():
    """e^{−t/5} sin(3t): |f''| ≤ 9 + 6/5 + 1/25; the bounds enclose the extremes found by a fine search."""

    def f(t):
        return (np.exp(-t / 5) * np.sin(3 * t))[..., None]

    r = certified_range(f, 1, 0.0, 10.0, Curvature.smooth(np.array([9 + 1.2 + 0.04])), np.array([3.2]))
    t = np.linspace(0, 10, 2_000_001)
    v = f(t)[:, 0]
    assert v.max() <= r.hi[0] <= v.max() + 1e-9 and v.min() - 1e-9 <= r.lo[0] <= v.min()


SINUSOIDS = st.fixed_dictionaries({
    "center": st.floats(-0.05, 0.05), "amplitude": st.floats(0.0, 0.2), "omega": st.floats(-400.0, 400.0),
    "phase": st.floats(-10.0, 10.0), "duration": st.floats(0.01, 60.0), "shift": st.floats(-0.05, 0.05),
})  # fmt: skip


@settings(max_examples=5, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(SINUSOIDS)
def test_property_a_lissajous_axis_bound_is_above_every_sample(p):
    """Random sinusoids (a lissajous axis, a sinusoid force): the bound is ≥ the max of 10⁶ samples, and the
    signed extremes enclose the samples (an asymmetric box's shift included). A few examples here, more in
    :func:`test_property_many_sinusoids` (slow)."""
    _sinusoid_bound_holds(**p)


@pytest.mark.slow
@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(SINUSOIDS)
def test_property_many_sinusoids(p):
    """:func:`test_property_a_lissajous_axis_bound_is_above_every_sample` on 100 examples (10⁶ samples each, ~0.25 s
    an example)."""
    _sinusoid_bound_holds(**p)


def _sinusoid_bound_holds(center, amplitude, omega, phase, duration, shift):
    cfg = LissajousTrajectory(center=[center, 0.0], amplitude=[amplitude, 0.0], omega=[omega, 0.0],
                              phase=[phase, 0.0])  # fmt: skip
    r = cfg.extremes(2, duration, np.array([shift, 0.0]))
    lo, hi = dense(cfg.build(2).shifted(-np.array([shift, 0.0])), duration)
    assert r.hi[0] >= hi[0] and r.lo[0] <= lo[0]
    assert r.abs_max()[0] >= max(abs(lo[0]), abs(hi[0]))
    # and tight: within the dense sample's own miss A(ω h)²/8 (h = duration/10⁶) and a few ulps
    miss = amplitude * (omega * duration / 1e6) ** 2 / 8 + 1e-15
    assert r.hi[0] - hi[0] <= miss + 1e-12 * (abs(hi[0]) + amplitude) + 1e-15
    f = SinusoidForce(amplitude=[amplitude, 0.0], omega=[omega, 0.0], phase=[phase, 0.0]).build(2)
    fr = signal_range(f, 0.0, duration)
    flo, fhi = dense(f, duration, 200_001)
    assert fr.hi[0] >= fhi[0] and fr.lo[0] <= flo[0] and fr.exact.all()


def test_an_unbounded_window_of_a_moving_polynomial_is_infinite():
    sig = MinJerkTrajectory().build(2)
    assert np.all(np.isfinite(signal_range(sig, 0.0, math.inf).hi))  # held constant after the move
    ramp = MixedPiece().build(2)
    with pytest.raises(ValueError, match="finite time window"):
        signal_range(ramp, 0.0, math.inf)


# --- negative controls: a signal whose crest falls between the samples of a 20,001-point grid ---------------

H = 40.0 / 20000  # the spacing of the sample k_d was once taken from
W = 2 * math.pi / (400 * H)  # a period of 400 spacings
PH = math.pi / 2 - W * 0.5 * H  # every crest halfway between two samples


def _sinusoid_channel(amplitude: float) -> Channel:
    poly, sin = Channel.empty_pieces(1, 1)
    sin[0, 0] = (amplitude, W, PH)
    return Channel(np.zeros(0), np.zeros(1), poly, sin)


@pytest.mark.parametrize(
    "channels, exact",
    [((0.1455,), True), ((0.1, 0.0455), False)],  # one sinusoid: its crests; two channels in phase: certified
    ids=["exact", "certified"],
)
def test_a_sample_maximum_misses_the_crest_and_the_bound_does_not(channels, exact):
    """The true sup is ΣA (the crests at t = (π/2 − φ)/ω + 2πk/ω). The 20,001-point sample's max is A cos(π/400),
    4.5e-6 below it: a sample maximum would fail the first assertion. The bound is ≥ ΣA and within its tolerance
    (rtol 1e-10 of the scale for a certified bound, a few ulps for an exact one)."""
    sig = Signal(1, tuple(_sinusoid_channel(a) for a in channels))
    true_sup = sum(channels)
    sampled = float(sig.value(np.linspace(0.0, 40.0, 20001)).max())
    assert sampled < true_sup - 4e-6  # the negative control: a sample is not a bound
    r = signal_range(sig, 0.0, 40.0)
    assert bool(r.exact[0]) is exact
    assert r.hi[0] >= true_sup and r.abs_max()[0] >= true_sup
    assert r.hi[0] - true_sup <= (1e-10 if not exact else 1e-15) * true_sup + 1e-15
    assert r.lo[0] <= -true_sup and -true_sup - r.lo[0] <= (1e-10 if not exact else 1e-15) * true_sup + 1e-15


def test_certified_range_is_a_bound_where_its_first_grid_misses_the_peak():
    """A narrow bump f = exp(−((t − c)/s)²) with c between two points of the first grid (grid = 3, spacing 5):
    the best first sample is ~0; the branch and bound halves until it finds the peak 1 (|f''| ≤ 2/s²), to the
    absolute tolerance asked (the first grid gives no scale for a relative one; the flat tails, bounded by the
    same global |f''|, take ~10⁵ halvings at 1e-6)."""
    c, s_ = 2.6180339887, 0.05

    def f(t):
        return np.exp(-(((t - c) / s_) ** 2))[..., None]

    r = certified_range(f, 1, 0.0, 10.0, Curvature.smooth(np.array([2.0 / s_**2])), np.array([1.0 / s_]), grid=3,
                        atol=1e-6)
    assert float(f(np.linspace(0.0, 10.0, 3)).max()) < 1e-100  # the first grid alone sees nothing
    assert 1.0 <= r.hi[0] <= 1.0 + 1e-6 and abs(r.t_hi[0] - c) < 1e-3
    assert r.evaluations < 1_000_000


def test_the_fast_slack_of_many_sources_equals_the_direct_sum():
    """:meth:`Curvature.slack` of a group of more than a few sources (a sum of many sinusoids) takes its
    prefix/suffix sums: the same as Σ (M w²/8 + min(A ω² w²/8, 2A)) source by source, for every width."""
    rng = np.random.default_rng(3)
    terms = [SinusoidForce(amplitude=[float(a), float(b)], omega=float(w)) for a, b, w in
             zip(rng.uniform(0, 1, 40), rng.uniform(0, 1, 40), 10.0 ** rng.uniform(-2, 4, 40), strict=True)]
    sig = SumForce(terms=[*terms, PulseForce(onset=2.0)]).build(2)
    curv = Curvature.of(sig, 0.0, T)
    a = rng.uniform(0.0, T, 2000)
    w = 10.0 ** rng.uniform(-8, 1, 2000)
    for i in range(2):
        direct = np.zeros_like(w)
        for edges, M, A, Aw2 in curv.groups:
            k = np.searchsorted(edges, a, side="right")
            w2 = w**2 / 8
            direct += np.sum(M[:, k, i] * w2 + np.minimum(Aw2[:, k, i] * w2, 2.0 * A[:, k, i]), axis=0)
        np.testing.assert_allclose(curv.slack(a, w, i), direct, rtol=1e-13, atol=0.0)


def test_a_subnormal_amplitude_is_a_sinusoid_not_a_constant():
    """A·ω underflows to 0 for A = 5e-324: the channel was taken as the constant A sin φ = 0 and its bound, 0, fell
    below the samples (a falsifying example of the slow property test)."""
    f = SinusoidForce(amplitude=[5e-324, 0.0], omega=[0.5, 0.0], phase=[0.0, 0.0]).build(2)
    r = signal_range(f, 0.0, 2.0)
    lo, hi = dense(f, 2.0, 2001)
    assert r.hi[0] >= hi[0] == 5e-324 and r.lo[0] <= lo[0]
