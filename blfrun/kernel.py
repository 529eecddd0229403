"""The compiled engine: the whole closed loop of the builtin two-link arm as one numba function.

:func:`_rhs` is the right-hand side of :meth:`blfrun.closedloop.ClosedLoop.rhs` (derivative *and* domain
code) written out for n = p = 2 with explicit 2×2 algebra and no array temporaries. What each task axis does
on its own (admittance (12), saturation (13), barrier limits (16)–(17), ξ (20)–(21), α (24) with its exact
derivative, the trajectory and force signals) is :mod:`blfrun.kernel_loop`'s, shared with the URDF chain
kernel; here are the two-link's kinematics, the Slotine–Li regressor of (45) through joint space, f (31),
τ (32), the corrected adaptation law and the plant (1).

The integration algorithm is :func:`blfrun.integrate.dopri5` itself, jit-compiled here (one algorithm for
both engines). All parameters are packed into flat arrays when a set-up is integrated; many set-ups are laid
out one after the other (with offsets) so that :func:`integrate_many` integrates them in parallel with
``numba.prange``, each with its own adaptive step, and every run is bit-for-bit what :func:`integrate`
gives for it alone.

This module is also the compiled engine's entry point for every robot it supports: :func:`supports`,
:func:`integrate`, :func:`integrate_many`, :func:`rhs_function` and :func:`solve_ivp_reference` hand URDF
chains of revolute joints to :mod:`blfrun.kernel_chain`.

Compiled code is cached on disk (``cache=True``). Numba keys a cache on the file of the cached function only,
so a change of :mod:`blfrun.integrate` or :mod:`blfrun.kernel_loop` (compiled into this module's functions)
would not be seen: this module drops its cache files when the source of any of them changes
(:func:`blfrun.kernel_loop.invalidate_stale_cache`).
"""

from __future__ import annotations

from pathlib import Path

import numba
import numpy as np
from numba import njit, prange

from blfrun import integrate as _integrate_mod
from blfrun.kernel_loop import (
    BAR_CODES,
    BAR_NONE,
    BAR_TV,
    CODE_BARRIER,
    CODE_BOX,
    CODE_NONFINITE,
    CODE_RESOLUTION,
    SAT_CODES,
    axis_terms,
    axpy,
    bind_rhs,
    copy,
    invalidate_stale_cache,
    pack_signals,
    signal,
)

__all__ = ["supports", "integrate", "integrate_many", "pack", "Packed", "rhs_function", "STATE_SIZE"]

STATE_SIZE = 10  # [q (2), q̇ (2), ζ (2), ζ̇ (2), θ̂ (2)]

# --- layout of the float parameter row ------------------------------------------------------------------
_ORIGIN, _KC, _KM, _KVA, _KK = 0, 2, 4, 6, 8
_BETA = 10
_KCONST = 11
_KAPPA = 13
_KV = 15  # K_v row-major (4)
_GAMMA = 19  # Γ row-major (4)
_GINV = 23  # Γ⁻¹ row-major (4)
_SIGMA, _LAM, _KRES = 27, 28, 29
_L1, _L2, _M1, _M2 = 30, 31, 32, 33
_G = 34  # gravity (2)
_NF = 36
# --- layout of the int parameter row ----------------------------------------------------------------------
_SAT, _BAR, _LAMIN = 0, 1, 2
_NI = 3


# --- cache hygiene --------------------------------------------------------------------------------------------
_HERE = Path(__file__).resolve()
invalidate_stale_cache(
    "blfrun-kernel.sources",
    [_HERE, _HERE.with_name("kernel_loop.py"), _integrate_mod.__file__],
    ("kernel.", "integrate.dopri5_twolink"),
)


# --- the closed loop -------------------------------------------------------------------------------------------------
@njit(cache=True, fastmath=False, error_model="numpy")
def _rhs(t, y, args, out):
    """dy/dt of the two-link closed loop into ``out``; returns the domain code (0 inside the domain).

    ``args`` = (pf, pi, traj_ptr, traj_c0, traj_c1, traj_edges, traj_origin, traj_poly, traj_sin,
    force_ptr, force_c0, force_c1, force_edges, force_origin, force_poly, force_sin).
    """
    pf, pi, tptr, tc0, tc1, tedg, tori, tpol, tsin, fptr, fc0, fc1, fedg, fori, fpol, fsin = args
    l1 = pf[_L1]
    l2 = pf[_L2]
    q0, q1 = y[0], y[1]
    w0, w1 = y[2], y[3]
    ze0, ze1 = y[4], y[5]
    dze0, dze1 = y[6], y[7]
    th0, th1 = y[8], y[9]
    s1 = np.sin(q0)
    c1 = np.cos(q0)
    s2 = np.sin(q1)
    c2 = np.cos(q1)
    s12 = s1 * c2 + c1 * s2
    c12 = c1 * c2 - s1 * s2
    # kinematics (3)
    x0 = l1 * c1 + l2 * c12 - pf[_ORIGIN]
    x1 = l1 * s1 + l2 * s12 - pf[_ORIGIN + 1]
    J00 = -l1 * s1 - l2 * s12
    J01 = -l2 * s12
    J10 = l1 * c1 + l2 * c12
    J11 = l2 * c12
    det = J00 * J11 - J01 * J10
    Ji00 = J11 / det
    Ji01 = -J01 / det
    Ji10 = -J10 / det
    Ji11 = J00 / det
    dx0 = J00 * w0 + J01 * w1
    dx1 = J10 * w0 + J11 * w1
    # desired trajectory and force
    xd0, xd1, _x2, dxd0, dxd1, _d2, ddxd0, ddxd1, _a2 = signal(t, tptr, tc0, tc1, tedg, tori, tpol, tsin, 2, True)
    fe0, fe1, _u0, _u1, _u2, _u3, _u4, _u5, _u6 = signal(t, fptr, fc0, fc1, fedg, fori, fpol, fsin, 2, False)
    # each axis: admittance (12), shaping (13), barrier limits (16)–(17), BLF terms (20)–(22), α (24)
    sat = pi[_SAT]
    bar = pi[_BAR]
    lamin = pi[_LAMIN]
    beta = pf[_BETA]
    lam = pf[_LAM]
    kc0 = pf[_KC]
    kc1 = pf[_KC + 1]
    ddze0, z0, ka0, kb0, xi0, wt0, V1_0, al0, dal0 = axis_terms(
        x0, dx0, xd0, dxd0, ddxd0, fe0, ze0, dze0, pf[_KM], pf[_KVA], pf[_KK], kc0, beta, sat, bar,
        pf[_KCONST], pf[_KAPPA], lam, lamin,
    )  # fmt: skip
    ddze1, z1, ka1, kb1, xi1, wt1, V1_1, al1, dal1 = axis_terms(
        x1, dx1, xd1, dxd1, ddxd1, fe1, ze1, dze1, pf[_KM + 1], pf[_KVA + 1], pf[_KK + 1], kc1, beta, sat, bar,
        pf[_KCONST + 1], pf[_KAPPA + 1], lam, lamin,
    )  # fmt: skip
    V1 = V1_0 + V1_1
    v0 = dx0 - al0
    v1 = dx1 - al1
    # regressor (5) through joint space: v_r = J⁻¹α, a_r = J⁻¹(α̇ − J̇ v_r)
    ww0 = w0
    ww12 = w0 + w1
    Jd00 = -l1 * c1 * ww0 - l2 * c12 * ww12
    Jd01 = -l2 * c12 * ww12
    Jd10 = -l1 * s1 * ww0 - l2 * s12 * ww12
    Jd11 = -l2 * s12 * ww12
    vr0 = Ji00 * al0 + Ji01 * al1
    vr1 = Ji10 * al0 + Ji11 * al1
    b0 = dal0 - (Jd00 * vr0 + Jd01 * vr1)
    b1 = dal1 - (Jd10 * vr0 + Jd11 * vr1)
    ar0 = Ji00 * b0 + Ji01 * b1
    ar1 = Ji10 * b0 + Ji11 * b1
    # ∂M/∂m1, ∂M/∂m2, ∂C/∂m2, ∂G/∂m1, ∂G/∂m2 of (45)
    M1_00 = l1 * l1
    Ma = l1 * l1 + l2 * l2 + 2 * l1 * l2 * c2
    Mb = l2 * l2 + l1 * l2 * c2
    Mc = l2 * l2
    h = l1 * l2 * s2
    C00 = -h * w1
    C01 = -h * (w0 + w1)
    C10 = h * w0
    g0 = pf[_G]
    g1 = pf[_G + 1]
    G1_0 = -(-l1 * s1 * g0 + l1 * c1 * g1)
    G2_0 = -(J00 * g0 + J10 * g1)
    G2_1 = -(J01 * g0 + J11 * g1)
    # joint regressor columns y1 (m1), y2 (m2)
    y1_0 = M1_00 * ar0 + G1_0
    y1_1 = 0.0
    y2_0 = Ma * ar0 + Mb * ar1 + (C00 * vr0 + C01 * vr1) + G2_0
    y2_1 = Mb * ar0 + Mc * ar1 + C10 * vr0 + G2_1
    # ψ = J⁻ᵀ Y
    ps00 = Ji00 * y1_0 + Ji10 * y1_1
    ps10 = Ji01 * y1_0 + Ji11 * y1_1
    ps01 = Ji00 * y2_0 + Ji10 * y2_1
    ps11 = Ji01 * y2_0 + Ji11 * y2_1
    pth0 = ps00 * th0 + ps01 * th1
    pth1 = ps10 * th0 + ps11 * th1
    # control (31)–(32)
    f0 = -(pf[_KV] * v0 + pf[_KV + 1] * v1) + pth0 - wt0 - fe0
    f1 = -(pf[_KV + 2] * v0 + pf[_KV + 3] * v1) + pth1 - wt1 - fe1
    tau0 = J00 * f0 + J10 * f1
    tau1 = J01 * f0 + J11 * f1
    # adaptation: dθ̂/dt = −Γ(ψᵀv + σθ̂)
    sig = pf[_SIGMA]
    u0 = ps00 * v0 + ps10 * v1 + sig * th0
    u1 = ps01 * v0 + ps11 * v1 + sig * th1
    dth0 = -(pf[_GAMMA] * u0 + pf[_GAMMA + 1] * u1)
    dth1 = -(pf[_GAMMA + 2] * u0 + pf[_GAMMA + 3] * u1)
    # plant (1): M q̈ = τ + Jᵀ f_e − C q̇ − G with the true masses
    m1 = pf[_M1]
    m2 = pf[_M2]
    te0 = J00 * fe0 + J10 * fe1
    te1 = J01 * fe0 + J11 * fe1
    M00 = m1 * M1_00 + m2 * Ma
    M01 = m2 * Mb
    M11 = m2 * Mc
    r0 = tau0 + te0 - (m2 * (C00 * w0 + C01 * w1) + (m1 * G1_0 + m2 * G2_0))
    r1 = tau1 + te1 - (m2 * (C10 * w0) + m2 * G2_1)
    detM = M00 * M11 - M01 * M01
    ddq0 = (M11 * r0 - M01 * r1) / detM
    ddq1 = (M00 * r1 - M01 * r0) / detM
    # domain, in the order of ClosedLoop.domain_code
    if not (np.isfinite(x0) and np.isfinite(x1) and np.isfinite(z0) and np.isfinite(z1)
            and np.isfinite(w0) and np.isfinite(w1)):  # fmt: skip
        return CODE_NONFINITE
    if bar != BAR_NONE:
        if ka0 <= 0.0 or kb0 <= 0.0 or not abs(xi0) < 1.0:
            return CODE_BARRIER
        if ka1 <= 0.0 or kb1 <= 0.0 or not abs(xi1) < 1.0:
            return CODE_BARRIER + 1
    if not abs(x0) < kc0:
        return CODE_BOX
    if not abs(x1) < kc1:
        return CODE_BOX + 1
    if bar == BAR_TV:
        kres = pf[_KRES]
        if min(ka0, kb0) < kres:
            return CODE_RESOLUTION
        if min(ka1, kb1) < kres:
            return CODE_RESOLUTION + 1
    # V_2 (28): only its finiteness enters the domain test. With |ξ_i| < 1 (checked above) the barrier
    # terms of V_1 are finite, so they are not evaluated here.
    jv0 = Ji00 * v0 + Ji01 * v1
    jv1 = Ji10 * v0 + Ji11 * v1
    tt0 = th0 - m1
    tt1 = th1 - m2
    V2 = (
        V1
        + 0.5 * (jv0 * (M00 * jv0 + M01 * jv1) + jv1 * (M01 * jv0 + M11 * jv1))
        + 0.5 * (tt0 * (pf[_GINV] * tt0 + pf[_GINV + 1] * tt1) + tt1 * (pf[_GINV + 2] * tt0 + pf[_GINV + 3] * tt1))
    )
    if not (np.isfinite(ddq0) and np.isfinite(ddq1) and np.isfinite(dze0) and np.isfinite(dze1)
            and np.isfinite(ddze0) and np.isfinite(ddze1) and np.isfinite(dth0) and np.isfinite(dth1)
            and np.isfinite(V2)):  # fmt: skip
        return CODE_NONFINITE
    out[0] = w0
    out[1] = w1
    out[2] = ddq0
    out[3] = ddq1
    out[4] = dze0
    out[5] = dze1
    out[6] = ddze0
    out[7] = ddze1
    out[8] = dth0
    out[9] = dth1
    return 0


_dopri5 = njit(cache=True, fastmath=False, error_model="numpy")(
    bind_rhs(_integrate_mod.dopri5, "dopri5_twolink", _rhs, _axpy=axpy, _copy=copy)
)


# --- drivers ---------------------------------------------------------------------------------------------------------
@njit(cache=True, fastmath=False, error_model="numpy")
def _args(i, pf, pi, tptr, toff, tedg, tori, tpol, tsin, fptr, foff, fedg, fori, fpol, fsin):
    """The right-hand side's argument tuple of run ``i`` of a packed batch."""
    return (pf[i], pi[i], tptr, toff[i], toff[i + 1], tedg, tori, tpol, tsin,
            fptr, foff[i], foff[i + 1], fedg, fori, fpol, fsin)  # fmt: skip


@njit(cache=True, fastmath=False, error_model="numpy")
def _rhs_packed(t, y, pf, pi, tptr, toff, tedg, tori, tpol, tsin, fptr, foff, fedg, fori, fpol, fsin, out):
    """:func:`_rhs` of run 0 of a packed batch (the Python-callable entry point of :func:`rhs_function`)."""
    a = _args(0, pf, pi, tptr, toff, tedg, tori, tpol, tsin, fptr, foff, fedg, fori, fpol, fsin)
    return _rhs(t, y, a, out)


@njit(cache=True, fastmath=False, error_model="numpy")
def _run(i, pf, pi, tptr, toff, tedg, tori, tpol, tsin, fptr, foff, fedg, fori, fpol, fsin,
         y0, t_out, o_off, stops, s_off, tol, max_steps, step_log,
         y_all, n_out, status, code, t_last, y_last, stats):  # fmt: skip
    """Integrate run ``i`` of a packed batch and store its results in row/slice ``i`` of the outputs."""
    a = _args(i, pf, pi, tptr, toff, tedg, tori, tpol, tsin, fptr, foff, fedg, fori, fpol, fsin)
    t_i = t_out[o_off[i] : o_off[i + 1]]
    y_i, n_i, st, cd, tl, yl, sts, _h = _dopri5(
        a, y0[i], t_i, stops[s_off[i] : s_off[i + 1]], tol[i, 0], tol[i, 1], 0.0, tol[i, 2],
        max_steps[i], step_log,
    )  # fmt: skip
    y_all[o_off[i] : o_off[i] + n_i, :] = y_i[:n_i]
    n_out[i] = n_i
    status[i] = st
    code[i] = cd
    t_last[i] = tl
    y_last[i, :] = yl
    stats[i, :] = sts


@njit(cache=True, fastmath=False, parallel=True)
def _run_many(pf, pi, tptr, toff, tedg, tori, tpol, tsin, fptr, foff, fedg, fori, fpol, fsin,
              y0, t_out, o_off, stops, s_off, tol, max_steps, step_logs,
              y_all, n_out, status, code, t_last, y_last, stats):  # fmt: skip
    """:func:`_run` for every run of a packed batch, in parallel (one adaptive integration per run)."""
    R = pf.shape[0]
    for i in prange(R):
        _run(i, pf, pi, tptr, toff, tedg, tori, tpol, tsin, fptr, foff, fedg, fori, fpol, fsin,
             y0, t_out, o_off, stops, s_off, tol, max_steps, step_logs[i],
             y_all, n_out, status, code, t_last, y_last, stats)  # fmt: skip


# --- packing ----------------------------------------------------------------------------------------------------------
def _is_twolink(setup) -> bool:
    from blfrun.robots.twolink import TwoLink

    return type(setup.loop.robot) is TwoLink


def _chain(setup):
    """:mod:`blfrun.kernel_chain` if it integrates ``setup`` (a URDF chain of revolute joints), else None."""
    from blfrun import kernel_chain

    return kernel_chain if kernel_chain.supports(setup) else None


def supports(setup) -> bool:
    """True when the compiled engine can integrate ``setup``: the builtin two-link robot, or a URDF chain of
    revolute joints with a task of 2 or 3 axes (:func:`blfrun.kernel_chain.supports`); no departures."""
    if getattr(setup.loop, "departures", None) is not None:
        return False
    return _is_twolink(setup) or _chain(setup) is not None


class Packed:
    """Flat arrays describing a batch of two-link set-ups (see :func:`pack`)."""

    def __init__(self, setups) -> None:
        R = len(setups)
        pf = np.zeros((R, _NF))
        pi = np.zeros((R, _NI), np.int64)
        tol = np.zeros((R, 3))
        max_steps = np.zeros(R, np.int64)
        y0 = np.zeros((R, STATE_SIZE))
        t_outs, stops = [], []
        for r, s in enumerate(setups):
            if not (_is_twolink(s) and getattr(s.loop, "departures", None) is None):
                raise ValueError("the two-link kernel supports the builtin two-link robot only")
            loop, P, robot = s.loop, s.loop.params, s.loop.robot
            pf[r, _ORIGIN : _ORIGIN + 2] = P.origin
            pf[r, _KC : _KC + 2] = P.k_c
            pf[r, _KM : _KM + 2] = P.k_m
            pf[r, _KVA : _KVA + 2] = P.k_v
            pf[r, _KK : _KK + 2] = P.k_k
            pf[r, _BETA] = P.beta
            pf[r, _KCONST : _KCONST + 2] = np.broadcast_to(np.asarray(P.k_const, float), (2,))
            pf[r, _KAPPA : _KAPPA + 2] = P.kappa_z
            pf[r, _KV : _KV + 4] = np.asarray(P.K_v, float).reshape(4)
            pf[r, _GAMMA : _GAMMA + 4] = np.asarray(P.Gamma, float).reshape(4)
            pf[r, _GINV : _GINV + 4] = np.asarray(loop.Gamma_inv, float).reshape(4)
            pf[r, _SIGMA] = P.sigma
            pf[r, _LAM] = P.lam
            pf[r, _KRES] = P.k_resolution
            pf[r, _L1], pf[r, _L2] = robot.l1, robot.l2
            pf[r, _M1], pf[r, _M2] = robot.theta_true
            pf[r, _G : _G + 2] = robot.g
            pi[r, _SAT] = SAT_CODES[P.saturation]
            pi[r, _BAR] = BAR_CODES[P.barrier]
            pi[r, _LAMIN] = 1 if P.lam_inside else 0
            sim = s.scenario.simulation
            tol[r] = (sim.rtol, sim.atol, sim.max_step)
            max_steps[r] = sim.max_steps
            y0[r] = s.y0
            t_outs.append(np.asarray(s.t_out, float))
            stops.append(np.asarray(loop.t_stops, float))
        self.R = R
        self.pf, self.pi, self.tol, self.max_steps, self.y0 = pf, pi, tol, max_steps, y0
        self.signals = (*pack_signals([s.loop.trajectory for s in setups], 2),
                        *pack_signals([s.loop.force for s in setups], 2))  # fmt: skip
        self.t_outs = t_outs
        self.t_out = np.concatenate(t_outs)
        self.o_off = np.concatenate([[0], np.cumsum([len(t) for t in t_outs])]).astype(np.int64)
        self.stops = np.concatenate(stops) if stops else np.zeros(0)
        self.s_off = np.concatenate([[0], np.cumsum([len(s) for s in stops])]).astype(np.int64)

    def params(self) -> tuple:
        """(pf, pi, tptr, toff, tedg, tori, tpol, tsin, fptr, foff, fedg, fori, fpol, fsin)."""
        return (self.pf, self.pi, *self.signals)


def pack(setups) -> Packed:
    """Pack one set-up or a list of set-ups into the flat arrays of the compiled kernel."""
    return Packed(setups if isinstance(setups, list | tuple) else [setups])


def rhs_function(setup):
    """The compiled right-hand side of ``setup`` as a Python callable ``f(t, y, args, out) -> code``.

    Same calling convention as :meth:`blfrun.closedloop.ClosedLoop.rhs` (``args`` is ignored), so it can be
    passed to :func:`blfrun.integrate.dopri5` or wrapped for :func:`scipy.integrate.solve_ivp`.
    """
    chain = None if _is_twolink(setup) else _chain(setup)
    if chain is not None:
        return chain.rhs_function(setup)
    params = pack(setup).params()

    def f(t, y, args, out):
        return _rhs_packed(float(t), y, *params, out)

    return f


# --- integration ------------------------------------------------------------------------------------------------------
def _allocate(pk: Packed):
    R = pk.R
    N = STATE_SIZE
    return (
        np.zeros((len(pk.t_out), N)),
        np.zeros(R, np.int64),
        np.zeros(R, np.int64),
        np.zeros(R, np.int64),
        np.zeros(R),
        np.zeros((R, N)),
        np.zeros((R, 5), np.int64),
    )


def _results(pk: Packed, outs, logs) -> list[tuple]:
    y_all, n_out, status, code, t_last, y_last, stats = outs
    res = []
    for i in range(pk.R):
        a, b = pk.o_off[i], pk.o_off[i + 1]
        y_i = y_all[a:b].copy()
        res.append((pk.t_outs[i], y_i, int(n_out[i]), int(status[i]), int(code[i]), float(t_last[i]),
                    y_last[i].copy(), [logs[i]], stats[i, :4].copy()))  # fmt: skip
    return res


def _log_capacity() -> int:
    from blfrun.engines.base import STEP_LOG_CAPACITY

    return STEP_LOG_CAPACITY


def integrate(setup) -> tuple:
    """Integrate a set-up with the compiled kernel (the two-link's here, a URDF chain's in :mod:`blfrun.kernel_chain`).

    Returns
    -------
    tuple
        ``(t_out, y_out, n_out, status, code, t_last, y_last, logs, stats)`` as
        :func:`blfrun.engines.base.assemble_result` takes it (after
        ``n_states``): ``logs`` is a one-element list with the (L, 11) array of
        logged accepted steps [t, y], ``stats`` the rhs evaluations, accepted, error- and domain-rejected steps.
    """
    chain = None if _is_twolink(setup) else _chain(setup)
    if chain is not None:
        return chain.integrate(setup)
    pk = pack(setup)
    pf, pi, tptr, toff, tedg, tori, tpol, tsin, fptr, foff, fedg, fori, fpol, fsin = pk.params()
    args = (pf[0], pi[0], tptr, toff[0], toff[1], tedg, tori, tpol, tsin,
            fptr, foff[0], foff[1], fedg, fori, fpol, fsin)  # what _args(0, ...) builds in compiled code
    step_log = np.empty((_log_capacity(), STATE_SIZE + 1))  # only the rows written become resident
    # _dopri5 is called from Python (not through _run) so that a first use compiles one function level less
    y_out, n_out, status, code, t_last, y_last, stats, _h = _dopri5(
        args, pk.y0[0], pk.t_out, pk.stops, pk.tol[0, 0], pk.tol[0, 1], 0.0, pk.tol[0, 2], pk.max_steps[0], step_log
    )
    return (pk.t_outs[0], y_out, int(n_out), int(status), int(code), float(t_last), y_last,
            [step_log[: int(stats[4])].copy()], stats[:4].copy())  # fmt: skip


def integrate_many(setups, workers: int | None = None, batch_log_rows: int = 65_536) -> list[tuple]:
    """Integrate many set-ups in parallel: two-link ones with ``numba.prange`` over runs, URDF chains on threads
    (:func:`blfrun.kernel_chain.integrate_many`).

    Parameters
    ----------
    setups : sequence of Setup
    workers : int, optional
        Threads to use (default: numba's default, the number of cores).
    batch_log_rows : int
        Step-log rows reserved per run inside the parallel loop; a run that logs more is integrated again
        on its own with the full :data:`blfrun.engines.STEP_LOG_CAPACITY` (the integration is deterministic,
        so the result is the same).

    Returns
    -------
    list of tuple
        One :func:`integrate` tuple per set-up, in order, each identical to ``integrate(setup)``.
    """
    setups = list(setups)
    if not setups:
        return []
    twolink = [i for i, s in enumerate(setups) if _is_twolink(s)]
    if len(twolink) < len(setups):  # URDF chains (or a mix)
        from blfrun import kernel_chain

        others = sorted(set(range(len(setups))) - set(twolink))
        res: list = [None] * len(setups)
        for i, r in zip(others, kernel_chain.integrate_many([setups[i] for i in others], workers), strict=True):
            res[i] = r
        if twolink:
            for i, r in zip(twolink, integrate_many([setups[i] for i in twolink], workers, batch_log_rows),
                            strict=True):  # fmt: skip
                res[i] = r
        return res
    cap = _log_capacity()
    rows = min(batch_log_rows, cap)
    pk = pack(setups)
    outs = _allocate(pk)
    logs_buf = np.empty((pk.R, rows, STATE_SIZE + 1))  # virtual until written
    previous = numba.get_num_threads()
    if workers is not None:
        numba.set_num_threads(max(1, min(int(workers), numba.config.NUMBA_NUM_THREADS)))
    try:
        _run_many(*pk.params(), pk.y0, pk.t_out, pk.o_off, pk.stops, pk.s_off, pk.tol, pk.max_steps,
                  logs_buf, *outs)  # fmt: skip
    finally:
        numba.set_num_threads(previous)
    stats = outs[6]
    logs = [logs_buf[i, : int(stats[i, 4])].copy() for i in range(pk.R)]
    del logs_buf
    res = _results(pk, outs, logs)
    for i in range(pk.R):
        if stats[i, 4] >= rows and rows < cap and stats[i, 1] > rows:
            res[i] = integrate(setups[i])  # the log overflowed the batch buffer
    return res


def solve_ivp_reference(setup, method: str = "DOP853", rtol: float = 1e-10, atol: float = 1e-12) -> np.ndarray:
    """States at ``setup.t_out`` from :func:`scipy.integrate.solve_ivp` over the compiled right-hand side.

    The independent accuracy reference of the compiled engine (issue 2): a different integrator (DOP853 by
    default, at tight tolerances), run piecewise between the loop's discontinuities ``t_stops`` (each piece
    starting from the state the previous one reached). A stage outside the domain returns NaN, which makes
    scipy shrink the step. Returns an array (len(t_out), number of states); rows past a failure are NaN.
    """
    from scipy.integrate import solve_ivp

    f = rhs_function(setup)
    N = len(setup.y0)
    out = np.zeros(N)

    def fun(t, y):
        if f(t, y, None, out) != 0:
            return np.full(N, np.nan)
        return out.copy()

    t_out = np.asarray(setup.t_out, float)
    t0, t1 = t_out[0], t_out[-1]
    stops = [t for t in np.asarray(setup.loop.t_stops, float) if t0 < t < t1]
    bounds = [t0, *stops, t1]
    Y = np.full((len(t_out), N), np.nan)
    Y[0] = setup.y0
    y = np.asarray(setup.y0, float)
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        sel = np.nonzero((t_out > a) & (t_out <= b))[0]
        t_eval = np.union1d(t_out[sel], [b])
        sol = solve_ivp(fun, (a, b), y, method=method, rtol=rtol, atol=atol, t_eval=t_eval)
        if sol.status != 0:
            break
        Y[sel] = sol.y.T[np.searchsorted(t_eval, t_out[sel])]
        y = sol.y[:, -1]
    return Y
