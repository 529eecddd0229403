"""The robot-independent part of the compiled closed loop, shared by both compiled kernels.

:mod:`blfrun.kernel` (the builtin two-link arm, explicit 2×2 algebra) and :mod:`blfrun.kernel_chain` (a URDF
chain of revolute joints, n = 2 or 3) differ only in the robot and in the task-space matrix algebra around
it. What each task axis does on its own is here, once: the packed piecewise signals (:func:`signal`), the
saturation (13) (:func:`shape`) and, in :func:`axis_terms`, the admittance (12), the barrier limits
(16)–(17), ξ and the BLF weight (20)–(22) and α (24) with its exact derivative. Also here: the cache
hygiene and the binding of :func:`blfrun.integrate.dopri5` to a compiled right-hand side that both kernels
use, and the packing of the signals.

Numba keys a cache on the file of the cached function only, so a kernel whose functions call these (or
compile :mod:`blfrun.integrate`) drops its own cache files when any of its source files changes
(:func:`invalidate_stale_cache`).
"""

from __future__ import annotations

import hashlib
import inspect
from pathlib import Path

import numba
import numpy as np
from numba import njit

__all__ = [
    "invalidate_stale_cache", "bind_rhs", "axpy", "signal", "shape", "axis_terms", "pack_signals",
    "SAT_CODES", "BAR_CODES", "SAT_SOFT", "SAT_HARD", "SAT_NONE", "BAR_TV", "BAR_CONST", "BAR_NONE",
]  # fmt: skip

SAT_SOFT, SAT_HARD, SAT_NONE = 0, 1, 2
BAR_TV, BAR_CONST, BAR_NONE = 0, 1, 2
SAT_CODES = {"soft": SAT_SOFT, "hard": SAT_HARD, "none": SAT_NONE}
BAR_CODES = {"time-varying": BAR_TV, "constant": BAR_CONST, "none": BAR_NONE}

# domain codes (blfrun.closedloop)
CODE_BARRIER, CODE_BOX, CODE_RESOLUTION, CODE_NONFINITE = 1, 100, 200, 300


# --- cache hygiene and binding ----------------------------------------------------------------------------------
def invalidate_stale_cache(stamp: str, sources: list[str | Path], prefixes: tuple[str, ...]) -> None:
    """Remove the numba cache files starting with ``prefixes`` when any of ``sources`` changed.

    ``stamp`` names the file (in the cache folder) that records the digest of the sources; the cache folder is
    numba's ``NUMBA_CACHE_DIR`` or the ``__pycache__`` beside this module.
    """
    paths = [Path(p).resolve() for p in sources]
    try:
        digest = hashlib.sha256(b"".join(p.read_bytes() for p in paths)).hexdigest()
    except OSError:
        return
    here = Path(__file__).resolve()
    cache_dir = Path(numba.config.CACHE_DIR) if numba.config.CACHE_DIR else here.parent / "__pycache__"
    stamp_file = cache_dir / stamp
    try:
        if stamp_file.is_file() and stamp_file.read_text() == digest:
            return
        for p in cache_dir.glob("*.nb[ic]"):
            if p.name.startswith(prefixes):
                p.unlink(missing_ok=True)
        cache_dir.mkdir(parents=True, exist_ok=True)
        stamp_file.write_text(digest)
    except OSError:  # read-only installation: numba falls back to its own cache location
        pass


def bind_rhs(func, name: str, rhs, **overrides):
    """``func`` (a function whose first parameter is ``rhs``) with that parameter bound to a global ``rhs``.

    Numba cannot cache a function that receives a jitted function as a value (the dispatcher becomes a
    "dynamic global"), but it caches one that calls a jitted global. So the very source of ``func`` is
    compiled again with its first parameter removed and ``rhs`` resolved in its globals; the code keeps
    ``func``'s file name and line numbers, so numba's cache of it is keyed on (and invalidated with) that file.
    ``overrides`` replace further globals of ``func`` (compiled equivalents of its helpers).
    """
    lines, first = inspect.getsourcelines(func)
    src = "".join(lines)
    head = f"def {func.__name__}(rhs, "
    if not src.startswith(head):
        raise RuntimeError(f"cannot specialise {func.__name__}: its first parameter must be `rhs`")
    src = src.replace(head, f"def {name}(", 1)
    ns = dict(func.__globals__)
    ns["rhs"] = rhs
    ns.update(overrides)
    exec(compile("\n" * (first - 1) + src, func.__code__.co_filename, "exec"), ns)
    return ns[name]


@njit(cache=True, fastmath=False, inline="always")
def axpy(y, a, x):
    """y += a·x as a loop (blfrun.integrate._axpy without numba's temporary for a·x)."""
    for i in range(y.shape[0]):
        y[i] += a * x[i]


@njit(cache=True, fastmath=False, inline="always")
def copy(y, x):
    """y[:] = x as a loop (blfrun.integrate._copy without numba's shape-check error path)."""
    for i in range(y.shape[0]):
        y[i] = x[i]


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


def pack_signals(signals: list, n: int) -> tuple:
    """Pack one signal per run (each :class:`~blfrun.signals.Signal` of ``n`` axes) for :func:`signal`.

    Returns ``(ptr, off, edges, origin, poly, sin)``: run r's channels are ``off[r] .. off[r+1]-1``, channel c's
    pieces ``ptr[c] .. ptr[c+1]-1`` (absolute indices into ``edges``, ``origin``, ``poly``, ``sin``).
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
    return (
        np.concatenate([np.zeros(1, np.int64), *ptrs]).astype(np.int64),
        np.asarray(offs, np.int64),
        np.ascontiguousarray(np.concatenate(edges)) if edges else np.zeros(0),
        np.ascontiguousarray(np.concatenate(origins)) if origins else np.zeros(0),
        np.ascontiguousarray(np.concatenate(polys)) if polys else np.zeros((0, n, D)),
        np.ascontiguousarray(np.concatenate(sins)) if sins else np.zeros((0, n, 6)),
    )


# --- one task axis ------------------------------------------------------------------------------------------------
@njit(cache=True, fastmath=False)
def shape(xb, dxb, ddxb, k_c, beta, mode):
    """Saturation (13) of one axis: (x_r, ẋ_r, ẍ_r, gap to the lower face, gap to the upper face)."""
    if mode == SAT_NONE:
        return xb, dxb, ddxb, k_c + xb, k_c - xb
    edge = beta * k_c
    if mode == SAT_HARD:
        if abs(xb) <= edge:
            return xb, dxb, ddxb, k_c + xb, k_c - xb
        xr = edge if xb > edge else -edge
        return xr, 0.0, 0.0, k_c + xr, k_c - xr
    gamma = (1.0 - beta) * k_c
    over = abs(xb) - edge
    if over > 0.0:
        e = np.exp(-over / gamma)
        sign = 1.0 if xb > 0.0 else -1.0
        xr = sign * (gamma * (1.0 - e) + edge)
        dds = -sign * e / gamma
        dxr = e * dxb
        ddxr = dds * dxb * dxb + e * ddxb
        near = gamma * e
        if sign > 0.0:
            return xr, dxr, ddxr, k_c + xr, near
        return xr, dxr, ddxr, near, k_c - xr
    if not over <= 0.0:  # NaN: keep it flowing into the non-finite check
        return xb + over, dxb + over, ddxb + over, k_c + xb + over, k_c - xb + over
    return xb, dxb, ddxb, k_c + xb, k_c - xb


@njit(cache=True, fastmath=False, error_model="numpy")
def axis_terms(x, dx, xd, dxd, ddxd, fe, ze, dze, k_m, k_va, k_k, k_c, beta, sat, bar, k_const, kappa, lam,
               lam_in):  # fmt: skip
    """Everything the controller computes on one task axis, from the position x (relative to the task origin).

    Returns (ζ̈ (12), z, k_a, k_b, ξ, w, V₁ term, α, α̇): ``w`` = ξ/(k(1 − ξ²)) is the BLF weight (g = −w,
    (33)), the V₁ term is ½z² without a barrier and 0 otherwise (with |ξ| < 1, which the domain test
    requires, the barrier terms are finite and only V's finiteness is used). ``lam_in`` places λ inside the
    root of (24).
    """
    ddze = (fe - k_va * dze - k_k * ze) / k_m  # (12)
    xr, dxr, ddxr, gl, gu = shape(xd + ze, dxd + dze, ddxd + ddze, k_c, beta, sat)  # (13)
    if bar == BAR_TV:  # (16)–(17)
        ka, kb, dka, dkb, ddka, ddkb = gl, gu, dxr, -dxr, ddxr, -ddxr
    else:
        ka = k_const
        kb = ka
        dka = dkb = ddka = ddkb = 0.0
    z = x - xr
    dz = dx - dxr
    if bar == BAR_NONE:  # (20)–(22)
        xi = 0.0
        v1 = 0.5 * z * z
        wt = z
    else:
        k = kb if z > 0.0 else ka
        xi = z / k
        v1 = 0.0
        wt = xi / (k * (1.0 - xi * xi))
    # stabilizing function (24) and its exact derivative
    ra = dka / ka
    rb = dkb / kb
    dra = ddka / ka - ra * ra
    drb = ddkb / kb - rb * rb
    num = ra * dra + rb * drb
    if lam_in != 0:
        S = np.sqrt(ra * ra + rb * rb + lam)
        dS = num / S
    else:
        R = np.sqrt(ra * ra + rb * rb)
        S = R + lam
        dS = num / R if R > 0.0 else 0.0
    al = -kappa * z + dxr - z * S
    dal = -kappa * dz + ddxr - dz * S - z * dS
    return ddze, z, ka, kb, xi, wt, v1, al, dal
