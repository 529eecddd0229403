"""Barrier limits (16)–(17) and the asymmetric barrier Lyapunov function (15), (20)–(22), one task axis at a time.

Three barriers serve the ablations:

* ``time-varying`` (the paper): k_a = k_c + x_r, k_b = k_c − x_r, so −k_a < z < k_b is exactly the box.
* ``constant``: a symmetric fixed limit k_a = k_b = k (the paper's refs [11], [12]; default k_c − k_d, their
  rule for |x_d| ≤ k_d — with admittance the tracked x_r exceeds k_d, so it no longer guarantees the box).
* ``none``: no barrier; V_1 = ½ Σ z² (plain adaptive backstepping).

Contract: a barrier variant is defined in ONE place, :func:`limits` (which limits it uses, whether it bounds
the error at all, whether its limits move with the reference). Everything else — ξ, ∂V₁/∂z (:func:`terms`),
V₁ (:func:`lyapunov_term`), α (24), the domain tests of every engine — follows from what :func:`limits`
returns. All are numba-compiled scalar functions; the compiled kernels call them per axis, the numpy path
through :func:`barrier_limits` / :func:`barrier_terms` (compiled loops over a batch) or
:func:`blfrun.controller.axes_batch`. See docs/architecture.md, "Add a barrier variant".
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from blfrun.jitcache import BLOCK_JIT
from blfrun.modes import BarrierMode
from blfrun.reference import ShapedReference

__all__ = [
    "BARRIER_MODES", "BARRIER_CODES", "BarrierLimits", "BarrierTerms", "limits", "terms", "lyapunov_term",
    "barrier_flags", "barrier_limits", "barrier_terms",
]  # fmt: skip

BARRIER_MODES = tuple(BarrierMode)
#: the integer a compiled function switches on, per mode (its position in :class:`BarrierMode`)
BARRIER_CODES = {m: i for i, m in enumerate(BarrierMode)}
_TIME_VARYING = BARRIER_CODES[BarrierMode.TIME_VARYING]
_CONSTANT = BARRIER_CODES[BarrierMode.CONSTANT]
_NONE = BARRIER_CODES[BarrierMode.NONE]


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


@njit(**BLOCK_JIT)
def limits(mode, dx_r, ddx_r, gap_lower, gap_upper, k_const):
    """The barrier variant: its limits on one axis, and what kind of barrier it is.

    Parameters
    ----------
    mode : int
        :data:`BARRIER_CODES` of the variant.
    dx_r, ddx_r : float
        ẋ_r and ẍ_r of the shaped reference.
    gap_lower, gap_upper : float
        k_c + x_r and k_c − x_r (:func:`blfrun.reference.saturate`, free of cancellation).
    k_const : float
        The scenario's fixed limit (``controller.k_barrier``, default k_c − k_d).

    Returns
    -------
    tuple
        (k_a, k_b, k̇_a, k̇_b, k̈_a, k̈_b, bounded, moving): ``bounded`` is True for a barrier (V₁ of (22),
        the error must keep −k_a < z < k_b), False for none (V₁ = ½z²); ``moving`` is True when the limits
        follow the reference, so they can shrink below what double precision resolves.
    """
    if mode == _TIME_VARYING:
        # (16)–(17): k_a = k_c + x_r, k_b = k_c − x_r, hence k̇_a = ẋ_r, k̇_b = −ẋ_r
        return gap_lower, gap_upper, dx_r, -dx_r, ddx_r, -ddx_r, True, True
    if mode == _CONSTANT:
        return k_const, k_const, 0.0, 0.0, 0.0, 0.0, True, False
    # no barrier: the limits only keep (24) defined (k̇ = 0, so S = √λ or λ)
    return k_const, k_const, 0.0, 0.0, 0.0, 0.0, False, False


@njit(**BLOCK_JIT)
def terms(bounded, moving, z, k_a, k_b, dk_a, dk_b, k_res):
    """ξ, ∂V₁/∂z, the active k̇/k, and the domain flags of one axis at the error ``z``.

    Returns (ξ, weight, rate, crossed, unresolved): ``crossed`` when a barrier is violated (|ξ| ≥ 1 or a
    non-positive limit), ``unresolved`` when a moving limit fell below ``k_res``. Outside the domain the other
    values are not meaningful.
    """
    if not bounded:
        return 0.0, z, 0.0, False, False  # V₁ = ½z²: ∂V₁/∂z = z
    pos = z > 0.0  # p(z_i) of (15)
    k = k_b if pos else k_a
    dk = dk_b if pos else dk_a
    xi = z / k  # (20)–(21)
    weight = xi / (k * (1.0 - xi * xi))  # ∂V₁/∂z of (22)
    crossed = k_a <= 0.0 or k_b <= 0.0 or not abs(xi) < 1.0
    unresolved = moving and min(k_a, k_b) < k_res
    return xi, weight, dk / k, crossed, unresolved


@njit(**BLOCK_JIT)
def lyapunov_term(bounded, z, xi):
    """The axis' term of V₁ (22): ½ log 1/(1 − ξ²) for a barrier, ½z² without one.

    Only the analysis needs it (the control law uses its gradient, :func:`terms`); inside the domain it is
    finite, so the compiled kernels skip it.
    """
    if not bounded:
        return 0.5 * z * z
    return -0.5 * np.log1p(-xi * xi)  # (22)


def barrier_flags(mode: str) -> tuple[bool, bool]:
    """(bounded, moving) of a barrier variant (see :func:`limits`)."""
    if mode not in BARRIER_CODES:
        raise ValueError(f"unknown barrier {mode!r}; expected one of {BARRIER_MODES}")
    out = limits(BARRIER_CODES[mode], 0.0, 0.0, 1.0, 1.0, 1.0)
    return bool(out[6]), bool(out[7])


@njit(**BLOCK_JIT)
def _limits_batch(mode, dx_r, ddx_r, gl, gu, k_const, out):
    m, n = dx_r.shape
    for r in range(m):
        for i in range(n):
            ka, kb, dka, dkb, ddka, ddkb, _bounded, _moving = limits(mode, dx_r[r, i], ddx_r[r, i], gl[r, i],
                                                                     gu[r, i], k_const[i])  # fmt: skip
            out[0, r, i] = ka
            out[1, r, i] = kb
            out[2, r, i] = dka
            out[3, r, i] = dkb
            out[4, r, i] = ddka
            out[5, r, i] = ddkb


@njit(**BLOCK_JIT)
def _terms_batch(bounded, moving, z, ka, kb, dka, dkb, out):
    m, n = z.shape
    for r in range(m):
        for i in range(n):
            xi, weight, rate, _crossed, _unresolved = terms(bounded, moving, z[r, i], ka[r, i], kb[r, i], dka[r, i],
                                                            dkb[r, i], 0.0)  # fmt: skip
            out[0, r, i] = xi
            out[1, r, i] = lyapunov_term(bounded, z[r, i], xi)
            out[2, r, i] = weight
            out[3, r, i] = rate


def _rows(a: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    return np.ascontiguousarray(np.broadcast_to(np.asarray(a, dtype=float), shape).reshape(-1, shape[-1]))


def barrier_limits(ref: ShapedReference, mode: str, k_const: np.ndarray) -> BarrierLimits:
    """:func:`limits` over a batch.

    Parameters
    ----------
    ref : ShapedReference
        The shaped reference, (..., n) arrays.
    mode : {"time-varying", "constant", "none"}
    k_const : ndarray (n,)
        The fixed limit of the ``constant`` barrier.
    """
    if mode not in BARRIER_CODES:
        raise ValueError(f"unknown barrier {mode!r}; expected one of {BARRIER_MODES}")
    shape = np.shape(ref.x_r)
    out = np.empty((6, int(np.prod(shape[:-1], dtype=int)), shape[-1]))
    k = np.ascontiguousarray(np.broadcast_to(np.asarray(k_const, dtype=float), shape[-1:]))
    _limits_batch(BARRIER_CODES[mode], *(_rows(a, shape) for a in (ref.dx_r, ref.ddx_r, ref.gap_lower,
                                                                      ref.gap_upper)), k, out)  # fmt: skip
    return BarrierLimits(*(o.reshape(shape) for o in out))


def barrier_terms(z: np.ndarray, lim: BarrierLimits, mode: str) -> BarrierTerms:
    """:func:`terms` over a batch: ξ, V_1 terms, ∂V_1/∂z and the active k̇/k at the error ``z`` (..., n).

    Outside the barrier's domain (|ξ| ≥ 1 or a non-positive limit) the values are not meaningful;
    callers test :meth:`blfrun.closedloop.ClosedLoop.domain_code` first.
    """
    bounded, moving = barrier_flags(mode)
    shape = np.shape(z)
    out = np.empty((4, int(np.prod(shape[:-1], dtype=int)), shape[-1]))
    _terms_batch(bounded, moving, *(_rows(a, shape) for a in (z, lim.k_a, lim.k_b, lim.dk_a, lim.dk_b)), out)
    return BarrierTerms(*(o.reshape(shape) for o in out))
