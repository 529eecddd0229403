"""Barrier limits (16)–(17) and the asymmetric barrier Lyapunov function (15)/(22).

Three barriers serve the ablations:

* ``time-varying`` (the paper): k_a = k_c + x_r, k_b = k_c − x_r, so −k_a < z < k_b is exactly the box.
* ``constant``: a symmetric fixed limit k_a = k_b = k (the paper's refs [11], [12]; default k_c − k_d, their
  rule for |x_d| ≤ k_d — with admittance the tracked x_r exceeds k_d, so it no longer guarantees the box).
* ``none``: no barrier; V_1 = ½ Σ z² (plain adaptive backstepping).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from blfrun.reference import ShapedReference

__all__ = ["BARRIER_MODES", "BarrierLimits", "BarrierTerms", "barrier_limits", "barrier_terms"]

BARRIER_MODES = ("time-varying", "constant", "none")


class BarrierLimits(NamedTuple):
    """k_a, k_b and their first two time derivatives, each (..., n)."""

    k_a: np.ndarray
    k_b: np.ndarray
    dk_a: np.ndarray
    dk_b: np.ndarray
    ddk_a: np.ndarray
    ddk_b: np.ndarray


class BarrierTerms(NamedTuple):
    """Per-axis quantities of the BLF at the current error.

    ``xi`` is ξ of (20)–(21); ``V1`` the per-axis terms of (22); ``weight`` ∂V_1/∂z_i = ξ/(k(1 − ξ²)) with
    k the active limit (k_b for z > 0, k_a otherwise), which appears in (23), (26) and g (33);
    ``rate`` the active k̇/k, so that (23) reads V̇_1 = Σ weight·(ż − z·rate).
    """

    xi: np.ndarray
    V1: np.ndarray
    weight: np.ndarray
    rate: np.ndarray


def barrier_limits(ref: ShapedReference, mode: str, k_const: np.ndarray) -> BarrierLimits:
    """Barrier limits for the chosen barrier type.

    Parameters
    ----------
    ref : ShapedReference
        The shaped reference (its gaps are the time-varying limits).
    mode : {"time-varying", "constant", "none"}
    k_const : ndarray (n,)
        The fixed limit of the ``constant`` barrier (ignored otherwise).
    """
    if mode == "time-varying":
        # (16)–(17) and their derivatives: k̇_a = ẋ_r, k̇_b = −ẋ_r
        return BarrierLimits(ref.gap_lower, ref.gap_upper, ref.dx_r, -ref.dx_r, ref.ddx_r, -ref.ddx_r)
    if mode in ("constant", "none"):
        k = np.broadcast_to(np.asarray(k_const, dtype=float), np.shape(ref.x_r))
        zero = np.zeros_like(k)
        return BarrierLimits(k, k, zero, zero, zero, zero)
    raise ValueError(f"unknown barrier {mode!r}; expected one of {BARRIER_MODES}")


def barrier_terms(z: np.ndarray, lim: BarrierLimits, mode: str) -> BarrierTerms:
    """ξ, V_1 terms, ∂V_1/∂z and the active k̇/k at the error ``z``.

    Outside the barrier's domain (|ξ| ≥ 1 or a non-positive limit) the values are not meaningful;
    callers test :func:`blfrun.closedloop.domain_code` first.
    """
    if mode == "none":
        zero = np.zeros_like(z)
        return BarrierTerms(zero, 0.5 * z * z, z, zero)
    pos = z > 0.0  # p(z_i) of (15)
    k = np.where(pos, lim.k_b, lim.k_a)
    dk = np.where(pos, lim.dk_b, lim.dk_a)
    xi = z / k  # (20)–(21)
    one_m = 1.0 - xi * xi
    V1 = -0.5 * np.log1p(-xi * xi)  # (22): ½ log 1/(1 − ξ²)
    return BarrierTerms(xi, V1, xi / (k * one_m), dk / k)
