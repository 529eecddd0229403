"""The task-space controller block: α (24) with its exact derivative, g (33), f (31), τ (32) and the adaptation
law (30) with σ-leakage and the sign corrected (docs/mathematics.md).

Contract: this module (with :mod:`blfrun.reference` for (12)–(13) and :mod:`blfrun.barriers` for (15)–(22)) is
the only definition of the controller. Everything is a numba-compiled function of scalars (one task axis:
:func:`axis_block`) or of small arrays written with loops (the task space: :func:`control_force`,
:func:`joint_torque`, :func:`adaptation_rate`), so that the compiled kernels of every robot call it inside their
right-hand side and the numpy path (:class:`blfrun.closedloop.ClosedLoop`) calls it through compiled loops over a
batch (:func:`axes_batch`, :func:`task_space_batch`). The robot enters only through the regressor, which the
caller evaluates.

The parameters travel in one packed layout with named fields, :class:`LoopPack` (a named tuple numba
compiles), shared by the numpy path and both compiled kernels.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from blfrun.barriers import BARRIER_CODES, limits, terms
from blfrun.modes import LambdaPlacement
from blfrun.reference import SATURATION_CODES, admittance, saturate

__all__ = [
    "LoopPack", "pack_params", "stack_packs", "run_params", "AxisTerms", "stabilizing_function", "axis_block",
    "control_force", "joint_torque", "adaptation_rate", "axes_batch", "task_space_batch", "AXIS_FIELDS",
    "LAMBDA_PLACEMENTS",
]  # fmt: skip

LAMBDA_PLACEMENTS = tuple(LambdaPlacement)


class LoopPack(NamedTuple):
    """The closed loop's parameters as numba takes them: per-axis arrays (n,), scalars, matrices.

    A batch of runs stacks every field along a leading run axis (:func:`stack_packs`); :func:`run_params` takes
    run i's pack out of it in compiled code.
    """

    origin: np.ndarray  # task-space origin in the base frame
    k_c: np.ndarray  # box half-widths
    k_m: np.ndarray  # admittance (12)
    k_v: np.ndarray
    k_k: np.ndarray
    k_const: np.ndarray  # the fixed limit of the constant barrier
    kappa_z: np.ndarray  # κ_z of (24)
    beta: float  # saturation onset (13)
    sigma: float  # σ-leakage of (30)
    lam: float  # λ of (24)
    k_resolution: float  # smallest barrier limit double precision resolves here
    saturation: int  # blfrun.reference.SATURATION_CODES
    barrier: int  # blfrun.barriers.BARRIER_CODES
    lam_inside: bool  # λ inside the root of S (24)
    K_v: np.ndarray  # (n, n) of (31)
    Gamma: np.ndarray  # (p, p) of (30)
    Gamma_inv: np.ndarray  # (p, p), for V₂ (28)
    theta_true: np.ndarray  # (p,), for θ̃ in V₂ (28)


def pack_params(params, theta_true: np.ndarray) -> LoopPack:
    """The :class:`LoopPack` of a :class:`~blfrun.closedloop.LoopParams` (and the plant's true θ, for V₂)."""
    n = len(params.k_c)

    def vec(a) -> np.ndarray:
        return np.ascontiguousarray(np.broadcast_to(np.asarray(a, dtype=float), (n,)))

    Gamma = np.ascontiguousarray(params.Gamma, dtype=float)
    return LoopPack(
        vec(params.origin), vec(params.k_c), vec(params.k_m), vec(params.k_v), vec(params.k_k),
        vec(params.k_const), vec(params.kappa_z), float(params.beta), float(params.sigma), float(params.lam),
        float(params.k_resolution), SATURATION_CODES[params.saturation], BARRIER_CODES[params.barrier],
        bool(params.lam_inside), np.ascontiguousarray(params.K_v, dtype=float), Gamma,
        np.ascontiguousarray(np.linalg.inv(Gamma)), np.ascontiguousarray(theta_true, dtype=float),
    )  # fmt: skip


def stack_packs(packs: list[LoopPack]) -> LoopPack:
    """One :class:`LoopPack` whose fields stack the runs' fields along a leading axis (same n and p)."""
    return LoopPack(*(np.ascontiguousarray(np.stack([np.asarray(v) for v in f])) for f in zip(*packs, strict=True)))


@njit(cache=True, fastmath=False, error_model="numpy")
def run_params(B, i):
    """Run ``i``'s :class:`LoopPack` out of a stacked batch ``B`` (views, no copies)."""
    return LoopPack(B.origin[i], B.k_c[i], B.k_m[i], B.k_v[i], B.k_k[i], B.k_const[i], B.kappa_z[i], B.beta[i],
                    B.sigma[i], B.lam[i], B.k_resolution[i], B.saturation[i], B.barrier[i], B.lam_inside[i],
                    B.K_v[i], B.Gamma[i], B.Gamma_inv[i], B.theta_true[i])  # fmt: skip


class AxisTerms(NamedTuple):
    """Everything the controller computes on one task axis (:func:`axis_block`)."""

    ddzeta: float  # ζ̈ (12)
    x_r: float  # shaped reference (13) and its derivatives
    dx_r: float
    ddx_r: float
    z: float  # z = x − x_r
    k_a: float  # barrier limits (16)–(17)
    k_b: float
    xi: float  # ξ (20)–(21)
    V1: float  # the axis' term of V₁ (22)
    weight: float  # ∂V₁/∂z; g = −weight (33)
    rate: float  # the active k̇/k of (23)
    alpha: float  # α (24) and α̇
    dalpha: float
    S: float  # the gain of z in α
    crossed: bool  # the barrier is violated on this axis
    unresolved: bool  # a moving limit fell below k_resolution


#: the fields of :class:`AxisTerms`, in order (rows of :func:`axes_batch`'s output)
AXIS_FIELDS = AxisTerms._fields


@njit(cache=True, fastmath=False, error_model="numpy")
def stabilizing_function(z, dz, dx_r, ddx_r, k_a, k_b, dk_a, dk_b, ddk_a, ddk_b, kappa_z, lam, lam_inside):
    """The stabilizing function α (24) and α̇ in closed form, on one axis: (α, α̇, S).

    α = −κ_z z + ẋ_r − z·S with S = sqrt((k̇_a/k_a)² + (k̇_b/k_b)² + λ) ("inside", the default, smooth when
    k̇ = 0) or S = sqrt((k̇_a/k_a)² + (k̇_b/k_b)²) + λ ("outside"). Both satisfy (25). With ż = ẋ − ẋ_r,
    α̇ = −κ_z ż + ẍ_r − ż S − z Ṡ, and d/dt(k̇/k) = k̈/k − (k̇/k)².
    """
    ra = dk_a / k_a
    rb = dk_b / k_b
    dra = ddk_a / k_a - ra * ra
    drb = ddk_b / k_b - rb * rb
    num = ra * dra + rb * drb
    if lam_inside:
        S = np.sqrt(ra * ra + rb * rb + lam)
        dS = num / S
    else:
        R = np.sqrt(ra * ra + rb * rb)
        S = R + lam
        dS = num / R if R > 0.0 else 0.0
    alpha = -kappa_z * z + dx_r - z * S  # (24)
    dalpha = -kappa_z * dz + ddx_r - dz * S - z * dS
    return alpha, dalpha, S


@njit(cache=True, fastmath=False, error_model="numpy")
def axis_block(P, i, x, dx, x_d, dx_d, ddx_d, f_e, zeta, dzeta):
    """The controller on task axis ``i``: (12), (13), (16)–(17), (20)–(22), (24), from the position x (relative
    to the task origin), its rate, the desired trajectory, the force and the admittance state; P a
    :class:`LoopPack`. Returns :class:`AxisTerms`."""
    ddzeta = admittance(zeta, dzeta, f_e, P.k_m[i], P.k_v[i], P.k_k[i])  # (12)
    x_r, dx_r, ddx_r, gap_lo, gap_up = saturate(x_d + zeta, dx_d + dzeta, ddx_d + ddzeta, P.k_c[i], P.beta,
                                                P.saturation)  # (13)  # fmt: skip
    k_a, k_b, dk_a, dk_b, ddk_a, ddk_b, bounded, moving = limits(P.barrier, dx_r, ddx_r, gap_lo, gap_up,
                                                                 P.k_const[i])  # (16)–(17)  # fmt: skip
    z = x - x_r
    dz = dx - dx_r
    xi, V1, weight, rate, crossed, unresolved = terms(bounded, moving, z, k_a, k_b, dk_a, dk_b,
                                                      P.k_resolution)  # (20)–(22)  # fmt: skip
    alpha, dalpha, S = stabilizing_function(z, dz, dx_r, ddx_r, k_a, k_b, dk_a, dk_b, ddk_a, ddk_b, P.kappa_z[i],
                                            P.lam, P.lam_inside)  # (24)  # fmt: skip
    return AxisTerms(ddzeta, x_r, dx_r, ddx_r, z, k_a, k_b, xi, V1, weight, rate, alpha, dalpha, S, crossed,
                     unresolved)  # fmt: skip


@njit(cache=True, fastmath=False, error_model="numpy")
def control_force(K_v, v, psi_theta_hat, weight, f_e, out):
    """Task-space control (31) into ``out``: f = −K_v v + ψθ̂ + g − f_e with g = −∂V₁/∂z (33)
    (ψθ̂ includes the known part of the model)."""
    n = v.shape[0]
    for a in range(n):
        s = 0.0
        for b in range(n):
            s += K_v[a, b] * v[b]
        out[a] = -s + psi_theta_hat[a] - weight[a] - f_e[a]  # (31), (33)


@njit(cache=True, fastmath=False, error_model="numpy")
def joint_torque(J, f, out):
    """The joint torque (32) into ``out``: τ = Jᵀ f."""
    n = J.shape[0]
    for j in range(J.shape[1]):
        s = 0.0
        for a in range(n):
            s += J[a, j] * f[a]
        out[j] = s  # (32)


@njit(cache=True, fastmath=False, error_model="numpy")
def adaptation_rate(Gamma, psi, v, theta_hat, sigma, scratch, out):
    """dθ̂/dt = −Γ(ψᵀ v + σ θ̂) into ``out``: (30) with the sign that makes the cross terms of (29) cancel, and
    σ-leakage. ``scratch`` is a (p,) work array."""
    n, p = psi.shape
    for c in range(p):
        s = 0.0
        for a in range(n):
            s += psi[a, c] * v[a]
        scratch[c] = s + sigma * theta_hat[c]
    for c in range(p):
        s = 0.0
        for k in range(p):
            s += Gamma[c, k] * scratch[k]
        out[c] = -s  # (30), corrected sign


# --- the numpy path: the same functions over a batch ---------------------------------------------------------------
@njit(cache=True, fastmath=False, error_model="numpy")
def axes_batch(P, x, dx, x_d, dx_d, ddx_d, f_e, zeta, dzeta, out):
    """:func:`axis_block` on every row (m, n) of the inputs into ``out`` (len(AXIS_FIELDS), m, n)."""
    m, n = x.shape
    for r in range(m):
        for i in range(n):
            a = axis_block(P, i, x[r, i], dx[r, i], x_d[r, i], dx_d[r, i], ddx_d[r, i], f_e[r, i], zeta[r, i],
                           dzeta[r, i])  # fmt: skip
            out[0, r, i] = a.ddzeta
            out[1, r, i] = a.x_r
            out[2, r, i] = a.dx_r
            out[3, r, i] = a.ddx_r
            out[4, r, i] = a.z
            out[5, r, i] = a.k_a
            out[6, r, i] = a.k_b
            out[7, r, i] = a.xi
            out[8, r, i] = a.V1
            out[9, r, i] = a.weight
            out[10, r, i] = a.rate
            out[11, r, i] = a.alpha
            out[12, r, i] = a.dalpha
            out[13, r, i] = a.S
            out[14, r, i] = a.crossed
            out[15, r, i] = a.unresolved


@njit(cache=True, fastmath=False, error_model="numpy")
def task_space_batch(P, psi, psi_theta_hat, v, weight, f_e, J, theta_hat, f, tau, dtheta_hat):
    """(31), (32), (30) on every row of a batch: ψ (m, n, p), J (m, n, n), vectors (m, n) or (m, p)."""
    m = v.shape[0]
    scratch = np.empty(theta_hat.shape[1])
    for r in range(m):
        control_force(P.K_v, v[r], psi_theta_hat[r], weight[r], f_e[r], f[r])  # (31)
        joint_torque(J[r], f[r], tau[r])  # (32)
        adaptation_rate(P.Gamma, psi[r], v[r], theta_hat[r], P.sigma, scratch, dtheta_hat[r])  # (30)
