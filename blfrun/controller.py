"""The adaptive BLF backstepping controller: α (24) with its exact derivative, g (33), f (31), τ (32)
and the adaptation law (30) with the sign corrected (DESIGN.md §3).

Everything here is a pure function of arrays with a leading batch shape; the robot enters only through the
regressor, which the caller evaluates.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from blfrun.barriers import BarrierLimits

__all__ = ["Stabilizer", "stabilizing_function", "control_force", "adaptation_rate", "LAMBDA_PLACEMENTS"]

LAMBDA_PLACEMENTS = ("inside", "outside")


class Stabilizer(NamedTuple):
    """α of (24), its exact time derivative α̇, and the gain S multiplying z in α."""

    alpha: np.ndarray
    dalpha: np.ndarray
    S: np.ndarray


def stabilizing_function(
    z: np.ndarray,
    dz: np.ndarray,
    dx_r: np.ndarray,
    ddx_r: np.ndarray,
    lim: BarrierLimits,
    kappa_z: np.ndarray,
    lam: float,
    lam_inside: bool,
) -> Stabilizer:
    """The stabilizing function α (24) and α̇ in closed form.

    α = −κ_z z + ẋ_r − z·S with S = sqrt((k̇_a/k_a)² + (k̇_b/k_b)² + λ) ("inside", the default, smooth when
    k̇ = 0) or S = sqrt((k̇_a/k_a)² + (k̇_b/k_b)²) + λ ("outside"). Both satisfy (25). With ż = ẋ − ẋ_r,
    α̇ = −κ_z ż + ẍ_r − ż S − z Ṡ, and d/dt(k̇/k) = k̈/k − (k̇/k)².
    """
    ra, rb = lim.dk_a / lim.k_a, lim.dk_b / lim.k_b
    dra = lim.ddk_a / lim.k_a - ra * ra
    drb = lim.ddk_b / lim.k_b - rb * rb
    num = ra * dra + rb * drb
    if lam_inside:
        S = np.sqrt(ra * ra + rb * rb + lam)
        dS = num / S
    else:
        R = np.sqrt(ra * ra + rb * rb)
        S = R + lam
        dS = np.where(R > 0.0, num / np.where(R > 0.0, R, 1.0), 0.0)
    alpha = -kappa_z * z + dx_r - z * S  # (24)
    dalpha = -kappa_z * dz + ddx_r - dz * S - z * dS
    return Stabilizer(alpha, dalpha, S)


def control_force(
    v: np.ndarray, psi_theta_hat: np.ndarray, g: np.ndarray, f_e: np.ndarray, K_v: np.ndarray
) -> np.ndarray:
    """Task-space control (31): f = −K_v v + ψθ̂ + g − f_e (ψθ̂ includes the known part of the model)."""
    return -np.einsum("ij,...j->...i", K_v, v) + psi_theta_hat + g - f_e


def adaptation_rate(psi: np.ndarray, v: np.ndarray, theta_hat: np.ndarray, Gamma: np.ndarray, sigma: float):
    """dθ̂/dt = −Γ(ψᵀ v + σ θ̂): (30) with the sign that makes the cross terms of (29) cancel."""
    return -np.einsum("ij,...j->...i", Gamma, np.einsum("...ki,...k->...i", psi, v) + sigma * theta_hat)
