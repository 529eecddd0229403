"""The ``figure-eight`` trajectory: a 1:2 Lissajous curve in a coordinate plane.

x_p = c_p + a sin(ω t + φ),  x_q = c_q + b sin(2 (ω t + φ)).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import Field

from blfrun import AxisValues, Channel, Signal, Trajectory, finite_per_axis


class FigureEightTrajectory(Trajectory):
    """Figure eight in a coordinate plane: x_p = c_p + a sin(ωt + φ), x_q = c_q + b sin(2(ωt + φ))."""

    kind: Literal["figure-eight"] = Field("figure-eight", description="Trajectory type: a figure eight (plugin).")
    center: AxisValues = Field(0.0, description="Center in m, per task axis.")
    width: float = Field(0.1, ge=0, description="Half-width a along the first plane axis (m).")
    height: float = Field(0.05, ge=0, description="Half-height b along the second plane axis (m).")
    omega: float = Field(0.5, description="Angular frequency ω of the sweep along the first axis (rad/s).")
    phase: float = Field(0.0, description="Phase φ at t = 0 s (rad).")
    plane: tuple[int, int] = Field((0, 1), description="Indices (0-based) of the two task axes of the figure.")
    speed_limit: float = Field(
        1.0, gt=0, description="Largest end-effector speed ‖ẋ(t)‖ accepted by the `peak-speed` check (m/s)."
    )

    def build(self, n: int, base_dir: Path | None = None) -> Signal:
        """One sinusoid per plane axis on a single piece (exact ẋ_d, ẍ_d)."""
        p, q = self.plane
        if p == q or not (0 <= p < n and 0 <= q < n):
            raise ValueError(f"figure-eight.plane {list(self.plane)} must name two different axes of 0..{n - 1}")
        poly, sin = Channel.empty_pieces(1, n)
        poly[0, :, 0] = finite_per_axis(self.center, n, "figure-eight.center")
        sin[0, p] = (self.width, self.omega, self.phase)
        sin[0, q] = (self.height, 2.0 * self.omega, 2.0 * self.phase)
        return Signal(n, (Channel(np.zeros(0), np.zeros(1), poly, sin),))

    def peak_speed(self) -> float:
        """max_t ‖ẋ_d(t)‖ in m/s (on a fine grid of one period)."""
        if self.omega == 0.0:
            return 0.0
        u = np.linspace(0.0, 2.0 * math.pi, 4001)
        w = abs(self.omega)
        return float(np.max(np.hypot(self.width * w * np.cos(u), 2.0 * self.height * w * np.cos(2.0 * u))))
