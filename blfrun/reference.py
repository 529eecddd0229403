"""Reference trajectory shaping: the admittance model (12) and the saturation (13).

ζ = x̄_r − x_d obeys k_m ζ̈ + k_v ζ̇ + k_k ζ = f_e (12); the controller tracks x_r = s(x̄_r), where s keeps
the reference inside the box. Besides x_r and its derivatives this module returns the distances of x_r to
the two faces of the box, computed without cancellation: in the saturated band k_b = k_c − x_r is
γ·exp(−(x̄_r − βk_c)/γ), which can be 1e-10 m while x_r ≈ 0.15 m.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["ShapedReference", "admittance_acceleration", "shape_reference", "SATURATION_MODES"]

SATURATION_MODES = ("soft", "hard", "none")


class ShapedReference(NamedTuple):
    """x_r, ẋ_r, ẍ_r and the gaps k_c + x_r (to the lower face) and k_c − x_r (to the upper face)."""

    x_r: np.ndarray
    dx_r: np.ndarray
    ddx_r: np.ndarray
    gap_lower: np.ndarray
    gap_upper: np.ndarray


def admittance_acceleration(
    zeta: np.ndarray, dzeta: np.ndarray, f_e: np.ndarray, k_m: np.ndarray, k_v: np.ndarray, k_k: np.ndarray
) -> np.ndarray:
    """ζ̈ from the impedance equation (12): k_m ζ̈ + k_v ζ̇ + k_k ζ = f_e."""
    return (f_e - k_v * dzeta - k_k * zeta) / k_m


def shape_reference(
    x_bar: np.ndarray, dx_bar: np.ndarray, ddx_bar: np.ndarray, k_c: np.ndarray, beta: float, mode: str
) -> ShapedReference:
    """Saturate x̄_r into the box and differentiate through the saturation by the chain rule.

    Parameters
    ----------
    x_bar, dx_bar, ddx_bar : ndarray (..., n)
        The admittance output x̄_r = x_d + ζ and its first two time derivatives.
    k_c : ndarray (n,)
        Half-widths of the box.
    beta : float
        Saturation onset as a fraction of k_c (0 < β < 1).
    mode : {"soft", "hard", "none"}
        "soft" is (13) (C¹, s'' jumps at ±βk_c); "hard" clips at ±βk_c (x_r only Lipschitz, which voids
        Property 4); "none" passes x̄_r through (the reference may leave the box).
    """
    if mode == "none":
        return ShapedReference(x_bar, dx_bar, ddx_bar, k_c + x_bar, k_c - x_bar)
    edge = beta * k_c
    if mode == "hard":
        inside = np.abs(x_bar) <= edge
        x_r = np.clip(x_bar, -edge, edge)
        return ShapedReference(
            x_r, np.where(inside, dx_bar, 0.0), np.where(inside, ddx_bar, 0.0), k_c + x_r, k_c - x_r
        )
    if mode != "soft":
        raise ValueError(f"unknown saturation mode {mode!r}; expected one of {SATURATION_MODES}")
    gamma = (1.0 - beta) * k_c  # γ = (1 − β) k_c
    over = np.maximum(np.abs(x_bar) - edge, 0.0)
    e = np.exp(-over / gamma)  # e^{(βk_c − |x̄|)/γ}, 1 inside the linear band
    sign = np.sign(x_bar)
    sat = over > 0.0
    # (13): x_r = sign·(γ(1 − e) + βk_c) in the band, x̄_r inside it
    x_r = np.where(sat, sign * (gamma * (1.0 - e) + edge), x_bar)
    ds = e  # s'
    dds = np.where(sat, -sign * e / gamma, 0.0)  # s''
    dx_r = ds * dx_bar
    ddx_r = dds * dx_bar**2 + ds * ddx_bar
    # Distances to the faces; the near face's distance is γe exactly.
    near = gamma * e
    gap_upper = np.where(sat & (sign > 0), near, k_c - x_r)
    gap_lower = np.where(sat & (sign < 0), near, k_c + x_r)
    return ShapedReference(x_r, dx_r, ddx_r, gap_lower, gap_upper)
