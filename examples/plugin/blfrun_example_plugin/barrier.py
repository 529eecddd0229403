"""The ``scaled`` barrier: the paper's time-varying limits (16)–(17) scaled by ρ ∈ (0, 1].

k_a = ρ(k_c + x_r), k_b = ρ(k_c − x_r), so k̇_a = ρẋ_r, k̇_b = −ρẋ_r, k̈_a = ρẍ_r, k̈_b = −ρẍ_r. The limits stay
within the box gaps (ρ ≤ 1) and positive (ρ > 0, the soft saturation keeps the gaps ≥ (1 − β)k_c), so the proof
of Theorem 1 holds unchanged and it guarantees |x_i| < k_c,i − (1 − ρ)·(gap): the error is held in a band ρ times
as wide as the paper's. ρ = 1 is the paper's barrier.
"""

from __future__ import annotations

from typing import Literal

from numba import njit
from pydantic import Field

from blfrun import BarrierSection


@njit(cache=True, error_model="numpy")
def scaled_limits(dx_r, ddx_r, gap_lower, gap_upper, k_const, params):
    """(k_a, k_b, k̇_a, k̇_b, k̈_a, k̈_b, bounded, moving) of the scaled barrier; ``params[0]`` is ρ."""
    rho = params[0]
    return rho * gap_lower, rho * gap_upper, rho * dx_r, -rho * dx_r, rho * ddx_r, -rho * ddx_r, True, True


class ScaledBarrier(BarrierSection):
    """The paper's time-varying barrier (16)–(17) scaled by ρ: k_a = ρ(k_c + x_r), k_b = ρ(k_c − x_r) (plugin)."""

    kind: Literal["scaled"] = Field("scaled", description="Barrier type: the scaled time-varying barrier (plugin).")
    rho: float = Field(0.8, gt=0, le=1, description="Scale ρ of the box gaps, 0 < ρ ≤ 1 (1: the paper's barrier).")

    limits = scaled_limits
    within_box_gaps = True  # ρ ≤ 1: k_a ≤ k_c + x_r, k_b ≤ k_c − x_r
