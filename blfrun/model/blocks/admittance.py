"""Reference trajectory shaping: the admittance model (12) and the saturation (13), one task axis at a time.

ζ = x̄_r − x_d obeys k_m ζ̈ + k_v ζ̇ + k_k ζ = f_e (12); the controller tracks x_r = s(x̄_r), where s keeps
the reference inside the box. Besides x_r and its derivatives :func:`saturate` returns the distances of x_r to
the two faces of the box, computed without cancellation: in the saturated band k_b = k_c − x_r is
γ·exp(−(x̄_r − βk_c)/γ), which can be 1e-10 m while x_r ≈ 0.15 m.

Contract: :func:`admittance` and :func:`saturate` are numba-compiled scalar functions, the only definition of
(12) and (13); the compiled kernels call them per axis and the numpy path through :func:`shape_reference`,
a compiled loop over any batch shape.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from blfrun.core.modes import SaturationMode
from blfrun.runtime.jitcache import BLOCK_JIT

__all__ = [
    "ShapedReference", "admittance", "saturate", "admittance_acceleration", "shape_reference",
    "SATURATION_MODES", "SATURATION_CODES",
]  # fmt: skip

SATURATION_MODES = tuple(SaturationMode)
#: the integer a compiled function switches on, per mode (its position in :class:`SaturationMode`)
SATURATION_CODES = {m: i for i, m in enumerate(SaturationMode)}
_SOFT, _HARD, _NONE = (SATURATION_CODES[m] for m in (SaturationMode.SOFT, SaturationMode.HARD, SaturationMode.NONE))


class ShapedReference(NamedTuple):
    """x_r, ẋ_r, ẍ_r and the gaps k_c + x_r (to the lower face) and k_c − x_r (to the upper face)."""

    x_r: np.ndarray
    dx_r: np.ndarray
    ddx_r: np.ndarray
    gap_lower: np.ndarray
    gap_upper: np.ndarray


@njit(**BLOCK_JIT, inline="always")
def admittance(zeta, dzeta, f_e, k_m, k_v, k_k):
    """ζ̈ from the impedance equation (12): k_m ζ̈ + k_v ζ̇ + k_k ζ = f_e (one axis)."""
    return (f_e - k_v * dzeta - k_k * zeta) / k_m  # (12)


@njit(**BLOCK_JIT)
def saturate(xb, dxb, ddxb, k_c, beta, mode):
    """Saturation (13) of one axis and its derivatives by the chain rule.

    Parameters
    ----------
    xb, dxb, ddxb : float
        x̄_r = x_d + ζ and its first two time derivatives.
    k_c, beta : float
        Half-width of the box and the saturation onset as a fraction of k_c (0 < β < 1).
    mode : int
        :data:`SATURATION_CODES` of "soft" ((13): C¹, s'' jumps at ±βk_c), "hard" (clip at ±βk_c: x_r only
        Lipschitz, which voids Property 4) or "none" (x̄_r passes through; the reference may leave the box).

    Returns
    -------
    tuple of float
        (x_r, ẋ_r, ẍ_r, gap to the lower face k_c + x_r, gap to the upper face k_c − x_r).
    """
    if mode == _NONE:
        return xb, dxb, ddxb, k_c + xb, k_c - xb
    edge = beta * k_c
    if mode == _HARD:
        if abs(xb) <= edge:
            return xb, dxb, ddxb, k_c + xb, k_c - xb
        xr = edge if xb > edge else -edge
        return xr, 0.0, 0.0, k_c + xr, k_c - xr
    gamma = (1.0 - beta) * k_c  # γ = (1 − β) k_c
    over = abs(xb) - edge
    if over > 0.0:
        e = np.exp(-over / gamma)  # s' = e^{(βk_c − |x̄|)/γ}
        sign = 1.0 if xb > 0.0 else -1.0
        xr = sign * (gamma * (1.0 - e) + edge)  # (13) in the band
        dds = -sign * e / gamma  # s''
        dxr = e * dxb
        ddxr = dds * dxb * dxb + e * ddxb
        near = gamma * e  # the near face's distance, exactly
        if sign > 0.0:
            return xr, dxr, ddxr, k_c + xr, near
        return xr, dxr, ddxr, near, k_c - xr
    if not over <= 0.0:  # NaN: keep it flowing into the non-finite check
        return xb + over, dxb + over, ddxb + over, k_c + xb + over, k_c - xb + over
    return xb, dxb, ddxb, k_c + xb, k_c - xb  # (13) inside the linear band: x_r = x̄_r


@njit(**BLOCK_JIT)
def _saturate_batch(xb, dxb, ddxb, k_c, beta, mode, out):
    """:func:`saturate` over rows (m, n) of x̄_r with per-axis k_c (n,) into out (5, m, n)."""
    m, n = xb.shape
    for r in range(m):
        for i in range(n):
            a, b, c, d, e = saturate(xb[r, i], dxb[r, i], ddxb[r, i], k_c[i], beta, mode)
            out[0, r, i] = a
            out[1, r, i] = b
            out[2, r, i] = c
            out[3, r, i] = d
            out[4, r, i] = e


def admittance_acceleration(
    zeta: np.ndarray, dzeta: np.ndarray, f_e: np.ndarray, k_m: np.ndarray, k_v: np.ndarray, k_k: np.ndarray
) -> np.ndarray:
    """ζ̈ of (12) over arrays (broadcast): :func:`admittance` is plain arithmetic, so it runs on arrays as is."""
    return admittance.py_func(zeta, dzeta, f_e, k_m, k_v, k_k)


def shape_reference(
    x_bar: np.ndarray, dx_bar: np.ndarray, ddx_bar: np.ndarray, k_c: np.ndarray, beta: float, mode: str
) -> ShapedReference:
    """:func:`saturate` over a batch: x̄_r, ẋ̄_r, ẍ̄_r of shape (..., n), k_c of shape (n,)."""
    if mode not in SATURATION_CODES:
        raise ValueError(f"unknown saturation mode {mode!r}; expected one of {SATURATION_MODES}")
    x_bar, dx_bar, ddx_bar = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (x_bar, dx_bar, ddx_bar)))
    shape = x_bar.shape
    n = shape[-1]
    rows = [np.ascontiguousarray(a.reshape(-1, n)) for a in (x_bar, dx_bar, ddx_bar)]
    out = np.empty((5, *rows[0].shape))
    k_c = np.ascontiguousarray(np.broadcast_to(np.asarray(k_c, dtype=float), (n,)))
    _saturate_batch(*rows, k_c, float(beta), SATURATION_CODES[mode], out)
    return ShapedReference(*(o.reshape(shape) for o in out))
