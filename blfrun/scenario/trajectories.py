"""Desired trajectories x_d(t): scenario models that build exact piecewise signals.

Every model is a strict, frozen pydantic section with a ``kind`` discriminator; :data:`TrajectoryConfig` is
their discriminated union. ``build(n, base_dir)`` turns a model into a :class:`blfrun.signals.piecewise.Signal` over
``n`` task axes whose :meth:`~blfrun.signals.piecewise.Signal.evaluate` gives x_d, ẋ_d and ẍ_d in closed form (the
controller needs all three, (13)–(24)). ``bound(n, duration)`` gives the per-axis constant k_d of
Assumption 1, |x_d,i(t)| ≤ k_d,i on [0, duration], a guaranteed bound (``extremes``: the signed ones).

Units: positions in m (task coordinates, relative to the task-space origin), times in s, angular
frequencies in rad/s, phases in rad.

The scenario loader uses :data:`DEFAULT_TRAJECTORY` (``CircleTrajectory()``, the paper's (46)) when a
scenario has no trajectory section.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Any, Literal, Union

import numpy as np
from pydantic import Field, field_validator, model_validator

from blfrun.core.sections import AxisValues, FieldValueError, Section
from blfrun.core.sections import finite_per_axis as _axis
from blfrun.signals.bounds import AxisRange, signal_range
from blfrun.signals.piecewise import Channel, Signal

__all__ = [
    "Trajectory",
    "CircleTrajectory",
    "LissajousTrajectory",
    "ConstantTrajectory",
    "MinJerkTrajectory",
    "WaypointsTrajectory",
    "TrajectoryConfig",
    "MAX_WAYPOINTS",
    "DEFAULT_TRAJECTORY",
]

# Waypoints of a trajectory: each is a spline piece and a stop of the integration (a step and a row of steps.csv at
# least); at the limit 4.4 s CPU to validate, 8.6 s to simulate 5 s (`python benchmarks/limits.py waypoints`)
MAX_WAYPOINTS = 50_000


# --- helpers ----------------------------------------------------------------------------------------



def _single_piece(n: int) -> tuple[np.ndarray, np.ndarray]:
    return Channel.empty_pieces(1, n)


def _signal(channel: Channel) -> Signal:
    return Signal(channel.n, (channel,))


def _bound_window(duration: float | None) -> tuple[float, float]:
    if duration is None:
        return 0.0, math.inf
    if not duration >= 0:
        raise ValueError(f"duration must be a non-negative number of seconds, got {duration!r}")
    return 0.0, float(duration)


# --- models -----------------------------------------------------------------------------------------


class Trajectory(Section):
    """Base of the trajectory models (builtin and plugin): a ``kind`` literal, :meth:`build` and :meth:`bound`."""

    def build(self, n: int, base_dir: Path | None = None) -> Signal:  # pragma: no cover - abstract
        """Desired trajectory as a piecewise signal over ``n`` task axes.

        Parameters
        ----------
        n : int
            Task dimension (2 or 3).
        base_dir : Path, optional
            Folder of the scenario file (unused by the analytic trajectories).

        Returns
        -------
        Signal
            x_d(t) in m; ``evaluate`` also gives ẋ_d (m/s) and ẍ_d (m/s²).
        """
        raise NotImplementedError

    def bound(self, n: int, duration: float | None = None) -> np.ndarray:
        """Per-axis upper bound k_d (m, shape (n,)) of |x_d,i(t)| over t ∈ [0, duration] (Assumption 1): the bound
        of |x_d,i| that :meth:`extremes` gives (same ``n`` and ``duration``), guaranteed ≥ sup |x_d,i|."""
        return self.extremes(n, duration).abs_max()

    def extremes(self, n: int, duration: float | None = None, shift: np.ndarray | None = None) -> AxisRange:
        """Guaranteed per-axis bounds of x_d,i(t) − shift_i over t ∈ [0, duration] (:func:`signal_range`).

        Exact extrema of the analytic pieces (ends and critical points of a polynomial, crests of a sinusoid)
        plus a rounding allowance of a few ulps; a bound certified by branch and bound where no closed form
        exists (a piece mixing a polynomial and a sinusoid, as a plugin may build). Never a sample maximum.

        Parameters
        ----------
        n : int
            Task dimension.
        duration : float, optional
            End of the time window in s; ``None`` means all t ≥ 0.
        shift : ndarray, optional
            Subtracted from x_d (the task-origin shift of an asymmetric box); default none.

        Returns
        -------
        AxisRange
            The signed bounds (an asymmetric box needs both sides), where they are reached and how.
        """
        t0, t1 = _bound_window(duration)
        signal = self.build(n)
        if shift is not None and np.any(shift != 0):
            signal = signal.shifted(-np.asarray(shift, dtype=float))
        return signal_range(signal, t0, t1)


class CircleTrajectory(Trajectory):
    """Circle in a coordinate plane: x_p = c_p + r cos(ω t + φ), x_q = c_q + r sin(ω t + φ).

    The defaults are the paper's (46): x_d1 = 0.14 cos(0.5 t), x_d2 = 0.14 sin(0.5 t). Axes outside the
    plane stay at their center coordinate. A negative ω runs the circle clockwise.
    """

    kind: Literal["circle"] = Field("circle", description="Trajectory type: a circle in a coordinate plane.")
    center: AxisValues = Field(
        0.0, description="Circle center in m, per task axis (scalar = same on every axis); paper: [0, 0]."
    )
    radius: float = Field(0.14, ge=0, description="Radius r in m; paper (46): 0.14.")
    omega: float = Field(0.5, description="Angular frequency ω in rad/s (negative = clockwise); paper: 0.5.")
    phase: float = Field(0.0, description="Phase φ in rad at t = 0 s; paper: 0.")
    plane: tuple[int, int] = Field(
        (0, 1),
        description="Indices (0-based) of the two task axes spanning the circle: x_p gets the cosine, "
        "x_q the sine. Only matters for n = 3.",
    )

    @field_validator("plane")
    @classmethod
    def _check_plane(cls, v: tuple[int, int]) -> tuple[int, int]:
        if v[0] == v[1] or min(v) < 0:
            raise ValueError(f"plane must name two different non-negative axis indices, got {list(v)}")
        return v

    def build(self, n: int, base_dir: Path | None = None) -> Signal:
        """Circle (46) as a single-piece signal; see :meth:`Trajectory.build`."""
        c = _axis(self.center, n, "circle.center")
        p, q = self.plane
        if max(p, q) >= n:
            raise ValueError(f"circle.plane {list(self.plane)} names an axis ≥ n = {n}")
        poly, sin = _single_piece(n)
        poly[0, :, 0] = c
        # (46): r cos(ωt + φ) = r sin(ωt + φ + π/2)
        sin[0, p] = (self.radius, self.omega, self.phase + math.pi / 2)
        sin[0, q] = (self.radius, self.omega, self.phase)
        return _signal(Channel(np.zeros(0), np.zeros(1), poly, sin))


class LissajousTrajectory(Trajectory):
    """Lissajous curve: x_i = c_i + A_i sin(ω_i t + φ_i) on every axis i."""

    kind: Literal["lissajous"] = Field("lissajous", description="Trajectory type: a Lissajous curve.")
    center: AxisValues = Field(0.0, description="Center c in m, per task axis.")
    amplitude: AxisValues = Field(0.1, description="Amplitude A in m, per task axis.")
    omega: AxisValues = Field(0.5, description="Angular frequency ω in rad/s, per task axis.")
    phase: AxisValues = Field(0.0, description="Phase φ in rad at t = 0 s, per task axis.")

    def build(self, n: int, base_dir: Path | None = None) -> Signal:
        """Single-piece signal; see :meth:`Trajectory.build`."""
        poly, sin = _single_piece(n)
        poly[0, :, 0] = _axis(self.center, n, "lissajous.center")
        sin[0, :, 0] = _axis(self.amplitude, n, "lissajous.amplitude")
        sin[0, :, 1] = _axis(self.omega, n, "lissajous.omega")
        sin[0, :, 2] = _axis(self.phase, n, "lissajous.phase")
        return _signal(Channel(np.zeros(0), np.zeros(1), poly, sin))


class ConstantTrajectory(Trajectory):
    """A fixed set point x_d = p (regulation)."""

    kind: Literal["constant"] = Field("constant", description="Trajectory type: a constant set point.")
    point: AxisValues = Field(0.0, description="Set point p in m, per task axis.")

    def build(self, n: int, base_dir: Path | None = None) -> Signal:
        """Single constant piece; see :meth:`Trajectory.build`."""
        poly, sin = _single_piece(n)
        poly[0, :, 0] = _axis(self.point, n, "constant.point")
        return _signal(Channel(np.zeros(0), np.zeros(1), poly, sin))


class MinJerkTrajectory(Trajectory):
    """Minimum-jerk point-to-point move, held constant before and after.

    With s = (t − t_start)/T ∈ [0, 1]: x = x_0 + (x_1 − x_0)(10 s³ − 15 s⁴ + 6 s⁵); velocity and
    acceleration vanish at both ends, so x_d is C² (three pieces).
    """

    kind: Literal["min-jerk"] = Field("min-jerk", description="Trajectory type: minimum-jerk move.")
    start: AxisValues = Field(0.0, description="Start point x_0 in m, per task axis.")
    goal: AxisValues = Field(0.1, description="Goal point x_1 in m, per task axis.")
    t_start: float = Field(0.0, description="Time in s at which the move starts.")
    duration: float = Field(2.0, gt=0, description="Duration T of the move in s.")

    def build(self, n: int, base_dir: Path | None = None) -> Signal:
        """Three pieces: hold x_0, quintic blend, hold x_1; see :meth:`Trajectory.build`."""
        x0 = _axis(self.start, n, "min-jerk.start")
        x1 = _axis(self.goal, n, "min-jerk.goal")
        T, ts = self.duration, self.t_start
        d = x1 - x0
        poly, sin = Channel.empty_pieces(3, n)
        poly[0, :, 0] = x0
        poly[1, :, 0] = x0
        poly[1, :, 3] = 10.0 * d / T**3
        poly[1, :, 4] = -15.0 * d / T**4
        poly[1, :, 5] = 6.0 * d / T**5
        poly[2, :, 0] = x1
        return _signal(Channel(np.array([ts, ts + T]), np.array([ts, ts, ts + T]), poly, sin))


class WaypointsTrajectory(Trajectory):
    """C² cubic spline through timed waypoints, at rest at both ends and held outside [t_0, t_last].

    Uses scipy's ``CubicSpline(bc_type="clamped")`` (zero end velocities). ẍ_d is continuous at the
    interior knots but jumps at the first and last waypoint time (where the hold begins).
    """

    kind: Literal["waypoints"] = Field("waypoints", description="Trajectory type: clamped cubic spline.")
    times: list[float] = Field(
        default_factory=lambda: [0.0, 2.0],
        min_length=2,
        description="Waypoint times in s, strictly increasing, at least 2.",
    )
    points: list[AxisValues] = Field(
        default_factory=lambda: [0.0, 0.1],
        min_length=2,
        description="Waypoint positions in m, one per time; each a per-axis list (or scalar for all axes).",
    )

    @model_validator(mode="before")
    @classmethod
    def _bounded(cls, data: Any) -> Any:
        """The resource limit, before the waypoints are validated one by one: at most :data:`MAX_WAYPOINTS`."""
        for field in ("times", "points"):
            value = data.get(field) if isinstance(data, dict) else None
            if isinstance(value, list) and len(value) > MAX_WAYPOINTS:
                raise FieldValueError(field, f"{len(value):,} waypoints, more than the {MAX_WAYPOINTS:,} accepted: "
                                      "each is a spline piece and a stop of the integration; thin them out or "
                                      "resample the path")  # fmt: skip
        return data

    @model_validator(mode="after")
    def _check_shapes(self) -> WaypointsTrajectory:
        t = np.asarray(self.times, dtype=float)
        if not np.all(np.isfinite(t)):
            raise ValueError("waypoints.times must be finite")
        bad = np.nonzero(np.diff(t) <= 0)[0]
        if bad.size:
            j = int(bad[0]) + 1
            raise ValueError(
                "waypoints.times must be strictly increasing: "
                f"times[{j}] = {t[j]} ≤ times[{j - 1}] = {t[j - 1]}"
            )
        if len(self.points) != len(self.times):
            raise ValueError(
                f"waypoints.points has {len(self.points)} entries but waypoints.times has {len(self.times)}"
            )
        return self

    def build(self, n: int, base_dir: Path | None = None) -> Signal:
        """Hold, one cubic piece per interval, hold; see :meth:`Trajectory.build`."""
        t = np.asarray(self.times, dtype=float)
        P = np.stack([_axis(p, n, f"waypoints.points[{j}]") for j, p in enumerate(self.points)])
        from scipy.interpolate import CubicSpline  # lazily: scipy.interpolate costs 0.2 s to import

        spline = CubicSpline(t, P, bc_type="clamped", axis=0)
        m = t.size
        poly, sin = Channel.empty_pieces(m + 1, n)
        poly[0, :, 0] = P[0]
        # spline.c has shape (4, m - 1, n), descending powers of the local time τ = t − t_k
        for d in range(4):
            poly[1:m, :, d] = spline.c[3 - d]
        poly[m, :, 0] = P[-1]
        origin = np.concatenate([[t[0]], t])
        return _signal(Channel(t.copy(), origin, poly, sin))


TrajectoryConfig = Annotated[
    Union[  # noqa: UP007 - discriminated union of the trajectory models
        CircleTrajectory,
        LissajousTrajectory,
        ConstantTrajectory,
        MinJerkTrajectory,
        WaypointsTrajectory,
    ],
    Field(discriminator="kind"),
]
"""Any trajectory model, selected by its ``kind`` field."""

DEFAULT_TRAJECTORY = CircleTrajectory()
"""The paper's desired trajectory (46), used when a scenario has no trajectory section."""
