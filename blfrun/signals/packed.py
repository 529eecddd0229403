"""The piecewise signals (desired trajectory, force) packed into flat arrays, and their compiled evaluation.

:func:`pack_signals` lays out any number of :class:`~blfrun.signals.piecewise.Signal` s (polynomial pieces plus
sinusoids,
:meth:`Signal.pack`) one after the other; :func:`signal` evaluates one of them, with its first two derivatives,
in compiled code. The compiled kernels call it inside their right-hand side; the numpy closed loop evaluates its
output samples through :func:`signals_batch` (the same function over many times).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

__all__ = ["SignalPack", "pack_signals", "run_signal", "signal", "signals_batch", "signal_batch"]


class SignalPack(NamedTuple):
    """One or more piecewise signals packed for :func:`signal` (see :func:`pack_signals`).

    Run r's channels are ``off[r] .. off[r+1]-1``, channel c's pieces ``ptr[c] .. ptr[c+1]-1`` (absolute indices
    into ``edges``, ``origin``, ``poly``, ``sin``).
    """

    ptr: np.ndarray
    off: np.ndarray
    edges: np.ndarray
    origin: np.ndarray
    poly: np.ndarray
    sin: np.ndarray


@njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def run_signal(S, r, t, naxes, derivs):
    """:func:`signal` of run ``r``'s channels of a :class:`SignalPack`."""
    return signal(t, S.ptr, S.off[r], S.off[r + 1], S.edges, S.origin, S.poly, S.sin, naxes, derivs)


# --- piecewise signals ------------------------------------------------------------------------------------------
@njit(cache=True, fastmath=False, inline="always")
def signal(t, ptr, c0, c1, edges, origin, poly, sin, naxes, derivs):
    """Value (and, if ``derivs``, 1st and 2nd derivative) of the channels c0..c1-1 of a packed signal.

    ``naxes`` (2 or 3) axes; returns (v0, v1, v2, d0, d1, d2, a0, a1, a2), the third axis 0 when naxes = 2.
    ``sin[k, i]`` = (A, ω, φ, cos φ, sin φ, number of polynomial coefficients in use) (see
    :func:`pack_signals`): sin(ωτ + φ) = sin(ωτ) cos φ + cos(ωτ) sin φ, so axes sharing ω cost one sine and
    one cosine.
    """
    v0 = 0.0
    v1 = 0.0
    v2 = 0.0
    d0 = 0.0
    d1 = 0.0
    d2 = 0.0
    a0 = 0.0
    a1 = 0.0
    a2 = 0.0
    for c in range(c0, c1):
        lo = ptr[c]
        hi = ptr[c + 1] - 1
        while lo < hi:  # first piece whose upper edge is above t (the last edge is +inf)
            mid = (lo + hi) >> 1
            if edges[mid] > t:
                hi = mid
            else:
                lo = mid + 1
        k = lo
        tau = t - origin[k]
        w_last = np.nan
        sb = 0.0
        cb = 0.0
        for i in range(naxes):
            p = 0.0
            dp = 0.0
            ddp = 0.0
            for d in range(int(sin[k, i, 5]) - 1, -1, -1):  # Horner for the polynomial and its derivatives
                if derivs:
                    ddp = ddp * tau + 2.0 * dp
                    dp = dp * tau + p
                p = p * tau + poly[k, i, d]
            A = sin[k, i, 0]
            if A != 0.0:
                w = sin[k, i, 1]
                if w != w_last:
                    sb = np.sin(w * tau)
                    cb = np.cos(w * tau)
                    w_last = w
                s = sb * sin[k, i, 3] + cb * sin[k, i, 4]
                p += A * s
                if derivs:
                    co = cb * sin[k, i, 3] - sb * sin[k, i, 4]
                    dp += A * w * co
                    ddp -= A * w * w * s
            if i == 0:
                v0 += p
                d0 += dp
                a0 += ddp
            elif i == 1:
                v1 += p
                d1 += dp
                a1 += ddp
            else:
                v2 += p
                d2 += dp
                a2 += ddp
    return v0, v1, v2, d0, d1, d2, a0, a1, a2


def _sinusoid_table(poly: np.ndarray, sin: np.ndarray) -> np.ndarray:
    """(A, ω, φ, cos φ, sin φ, polynomial coefficients in use) per piece and axis."""
    tab = np.zeros((*sin.shape[:2], 6))
    tab[..., :3] = sin
    tab[..., 3] = np.cos(sin[..., 2])
    tab[..., 4] = np.sin(sin[..., 2])
    nz = poly != 0.0
    tab[..., 5] = np.where(nz.any(axis=-1), poly.shape[-1] - np.argmax(nz[..., ::-1], axis=-1), 0)
    return tab


def pack_signals(signals: list, n: int) -> SignalPack:
    """Pack one signal per run (each :class:`~blfrun.signals.piecewise.Signal` of ``n`` axes) for :func:`signal`.

    Returns a :class:`SignalPack` with run r's signal as its run r.
    """
    ptrs, edges, origins, polys, sins = [], [], [], [], []
    offs = [0]
    base = 0
    for sig in signals:
        ptr, edg, ori, poly, sn = sig.pack()
        poly = poly.reshape(-1, n, poly.shape[-1])
        ptrs.append(ptr[1:] + base)  # absolute piece index ranges
        edges.append(edg)
        origins.append(ori)
        polys.append(poly)
        sins.append(_sinusoid_table(poly, sn.reshape(-1, n, 3)))
        base += len(ori)
        offs.append(offs[-1] + len(ptr) - 1)
    D = polys[0].shape[-1] if polys else 6
    return SignalPack(
        np.concatenate([np.zeros(1, np.int64), *ptrs]).astype(np.int64),
        np.asarray(offs, np.int64),
        np.ascontiguousarray(np.concatenate(edges)) if edges else np.zeros(0),
        np.ascontiguousarray(np.concatenate(origins)) if origins else np.zeros(0),
        np.ascontiguousarray(np.concatenate(polys)) if polys else np.zeros((0, n, D)),
        np.ascontiguousarray(np.concatenate(sins)) if sins else np.zeros((0, n, 6)),
    )


@njit(cache=True, fastmath=False, error_model="numpy")
def signals_batch(S, t, n, out):
    """Signal 0 (the trajectory, with two derivatives) and signal 1 (the force) of ``S`` at the times ``t`` (m,)
    into ``out`` (4, m, n): x_d, ẋ_d, ẍ_d, f_e."""
    for k in range(t.shape[0]):
        r = run_signal(S, 0, t[k], n, True)
        f = run_signal(S, 1, t[k], n, False)
        for i in range(n):
            out[0, k, i] = r[i]
            out[1, k, i] = r[3 + i]
            out[2, k, i] = r[6 + i]
            out[3, k, i] = f[i]


@njit(cache=True, fastmath=False, error_model="numpy")
def signal_batch(S, t, n, out):
    """Signal 0 of ``S`` with its two derivatives at the times ``t`` (m,) into ``out`` (3, m, n) (the compiled
    path of :meth:`blfrun.signals.piecewise.Signal.evaluate` on many times)."""
    for k in range(t.shape[0]):
        r = run_signal(S, 0, t[k], n, True)
        for i in range(n):
            out[0, k, i] = r[i]
            out[1, k, i] = r[3 + i]
            out[2, k, i] = r[6 + i]
