"""The compiled engine for URDF robots: the closed loop of a serial chain of revolute joints as one numba function.

:func:`_rhs` is :meth:`blfrun.closedloop.ClosedLoop.rhs` (derivative and domain code) for a
:class:`~blfrun.robots.urdf.UrdfRobot` whose reduced model is a chain of revolute joints
(:meth:`UrdfRobot.chain_arrays`), with a task of n = 2 or 3 axes and p uncertain parameters. Each task axis
goes through :func:`blfrun.kernel_loop.axis_terms` (the same compiled code as the two-link kernel); the
task-space algebra around it is written with small loops over n and p: J⁻¹ (Gauss–Jordan), v_r = J⁻¹α,
a_r = J⁻¹(α̇ − J̇ v_r), the Slotine–Li regressor Y = Y_SL Φ (plus the friction columns) and y0 = Y_SL θ_known
(plus known friction), ψ = J⁻ᵀY, f (31), τ (32), the corrected adaptation law, and the true plant (1)
M q̈ = τ + Jᵀf_e − (C q̇ + G + F) from :mod:`blfrun.chain_dynamics`. The domain tests that need no dynamics
(non-finite x, z, q̇; barrier; box; resolution, in the order of :meth:`ClosedLoop.domain_code`) return before
the dynamics are evaluated; the finiteness of the derivative and of V₂ is tested last.

The task-space algebra is the one part of the controller written twice (here with loops, in
:mod:`blfrun.kernel` with explicit 2×2 algebra): the two-link's single evaluation costs ~0.2 µs and its
paper run is dominated by it, so it keeps its unrolled form; both are tested against ``ClosedLoop.rhs``.

The integrator is :func:`blfrun.integrate.dopri5`, compiled with this right-hand side (``nogil``, so that
:func:`integrate_many` runs set-ups on threads). Every array the right-hand side writes is allocated once per
run (:func:`workspace`). The compiled code is cached on disk and dropped when this module,
:mod:`blfrun.chain_dynamics`, :mod:`blfrun.kernel_loop` or :mod:`blfrun.integrate` changes.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
from numba import njit

from blfrun import chain_dynamics as _cd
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

__all__ = ["supports", "pack", "workspace", "rhs_function", "integrate", "integrate_many"]

_HERE = Path(__file__).resolve()
invalidate_stale_cache(
    "blfrun-kernel-chain.sources",
    [_HERE, _HERE.with_name("kernel_loop.py"), _HERE.with_name("chain_dynamics.py"), _integrate_mod.__file__],
    ("kernel_chain.", "integrate.dopri5_chain"),
)

# --- layout of the parameter arrays -------------------------------------------------------------------------
# per-axis rows of `ax` (K_AX, n)
_ORIGIN, _KC, _KM, _KVA, _KK, _KCONST, _KAPPA, _FV, _FC = range(9)
_K_AX = 9
# scalars `sc`
_BETA, _SIGMA, _LAM, _KRES, _EPS, _G0 = 0, 1, 2, 3, 4, 5  # _G0: base acceleration −g (3)
_N_SC = 8
# ints `ip`
_SAT, _BAR, _LAMIN, _JF, _FRIC, _NVISC, _NCOUL, _PDYN = range(8)
_N_IP = 8
FRIC_NONE, FRIC_KNOWN, FRIC_ESTIMATED = 0, 1, 2
# rows of the n-vector bank `vn`
(_Q, _DQ, _X, _DX, _XD, _DXD, _DDXD, _FE, _DDZE, _Z, _KA, _KB, _XI, _WT, _AL, _DAL, _V, _VR, _AR, _TMP, _Y0,
 _PSI0, _PTH, _F, _TAU, _BIAS, _DDQ, _JV, _ZERO, _UP, _UM, _UNIT, _COL) = range(33)  # fmt: skip
_N_VN = 33
# rows of the p-vector bank `vp`
_PU, _DTH, _TT = range(3)
_N_VP = 3


def workspace(n: int, p: int) -> tuple:
    """Every array the right-hand side writes, for a chain of n joints with p uncertain parameters."""
    return (
        np.zeros((n, 3, 3)),  # R
        np.zeros((n, 3)),  # P
        np.zeros((n, 3)),  # A
        np.zeros((n, 3)),  # W
        np.zeros((n, 3)),  # V
        np.zeros((n, n, 3)),  # AJ
        np.zeros((n, n, 3)),  # UJ
        np.zeros((n, 3)),  # WL
        np.zeros((n, 3)),  # AL
        np.zeros((n, 3)),  # CL
        np.zeros(3),  # frame position
        np.zeros((n, n)),  # J
        np.zeros((n, n)),  # J̇
        np.zeros((n, n)),  # J⁻¹
        np.zeros((n, n)),  # Gauss–Jordan scratch
        np.zeros((n, 10 * n)),  # Y(q̇ + v_r)
        np.zeros((n, 10 * n)),  # Y(q̇ − v_r)
        np.zeros((n, 10 * n)),  # Y_SL
        np.zeros((n, p)),  # Y
        np.zeros((n, p)),  # ψ
        np.zeros((n, n)),  # M
        np.zeros((n, n)),  # Cholesky factor
        np.zeros((_N_VN, n)),
        np.zeros((_N_VP, p)),
    )


# --- small dense algebra ---------------------------------------------------------------------------------------
@njit(cache=True, fastmath=False, error_model="numpy", _nrt=False)
def _invert(A, G, Ai):
    """Ai = A⁻¹ by Gauss–Jordan elimination with partial pivoting (G: scratch copy of A)."""
    n = A.shape[0]
    for i in range(n):
        for j in range(n):
            G[i, j] = A[i, j]
            Ai[i, j] = 1.0 if i == j else 0.0
    for c in range(n):
        piv = c
        for r in range(c + 1, n):
            if abs(G[r, c]) > abs(G[piv, c]):
                piv = r
        if piv != c:
            for j in range(n):
                G[c, j], G[piv, j] = G[piv, j], G[c, j]
                Ai[c, j], Ai[piv, j] = Ai[piv, j], Ai[c, j]
        d = G[c, c]
        for j in range(n):
            G[c, j] /= d
            Ai[c, j] /= d
        for r in range(n):
            if r != c:
                f = G[r, c]
                if f != 0.0:
                    for j in range(n):
                        G[r, j] -= f * G[c, j]
                        Ai[r, j] -= f * Ai[c, j]


@njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _mv(A, x, out):
    """out = A x."""
    for i in range(A.shape[0]):
        s = 0.0
        for j in range(A.shape[1]):
            s += A[i, j] * x[j]
        out[i] = s


@njit(cache=True, fastmath=False, error_model="numpy", inline="always")
def _mtv(A, x, out):
    """out = Aᵀ x."""
    for j in range(A.shape[1]):
        s = 0.0
        for i in range(A.shape[0]):
            s += A[i, j] * x[i]
        out[j] = s


# --- the closed loop ---------------------------------------------------------------------------------------------
@njit(cache=True, fastmath=False, error_model="numpy", _nrt=False)  # no allocation: see chain_dynamics._JIT
def _rhs(t, y, args, out):
    """dy/dt of the chain's closed loop into ``out``; returns the domain code (0 inside the domain).

    ``args`` = (par, rob, sig, ws): par = (ax, sc, ip, K_v, Γ, Γ⁻¹, θ_true); rob = (Rp, tp, axis, tf, rows,
    body_true, Φ, θ_known); sig = the packed trajectory and force (7 arrays/indices each); ws = :func:`workspace`.
    """
    par, rob, sig, ws = args
    ax, sc, ip, Kv, Gam, Ginv, th_true = par
    Rp, tp, axis, tf, rows, body, Phi, thk = rob
    tptr, tc0, tc1, tedg, tori, tpol, tsin, fptr, fc0, fc1, fedg, fori, fpol, fsin = sig
    R, P, A, W, V, AJ, UJ, WL, AL, CL, pf, J, Jd, Ji, G, Yp, Ym, Ysl, Y, psi, M, L, vn, vp = ws
    n = rows.shape[0]
    p = th_true.shape[0]
    q = vn[_Q]
    dq = vn[_DQ]
    for i in range(n):
        q[i] = y[i]
        dq[i] = y[n + i]
    # kinematics (3)
    _cd.placements(q, Rp, tp, axis, R, P, A)
    _cd.frame_kinematics(dq, R, P, A, ip[_JF], tf, rows, pf, J, Jd, W, V)
    x = vn[_X]
    dx = vn[_DX]
    for i in range(n):
        x[i] = pf[rows[i]] - ax[_ORIGIN, i]
    _mv(J, dq, dx)
    # desired trajectory and force
    s0, s1, s2, d0, d1, d2, a0, a1, a2 = signal(t, tptr, tc0, tc1, tedg, tori, tpol, tsin, n, True)
    f0, f1, f2, _u0, _u1, _u2, _u3, _u4, _u5 = signal(t, fptr, fc0, fc1, fedg, fori, fpol, fsin, n, False)
    xd = vn[_XD]
    dxd = vn[_DXD]
    ddxd = vn[_DDXD]
    fe = vn[_FE]
    xd[0], xd[1], dxd[0], dxd[1], ddxd[0], ddxd[1], fe[0], fe[1] = s0, s1, d0, d1, a0, a1, f0, f1
    if n > 2:
        xd[2], dxd[2], ddxd[2], fe[2] = s2, d2, a2, f2
    # each axis: admittance (12), shaping (13), barrier limits (16)–(17), BLF terms (20)–(22), α (24)
    sat = ip[_SAT]
    bar = ip[_BAR]
    V1 = 0.0
    for i in range(n):
        r = axis_terms(x[i], dx[i], xd[i], dxd[i], ddxd[i], fe[i], y[2 * n + i], y[3 * n + i], ax[_KM, i],
                       ax[_KVA, i], ax[_KK, i], ax[_KC, i], sc[_BETA], sat, bar, ax[_KCONST, i], ax[_KAPPA, i],
                       sc[_LAM], ip[_LAMIN])  # fmt: skip
        vn[_DDZE, i], vn[_Z, i], vn[_KA, i], vn[_KB, i], vn[_XI, i], vn[_WT, i], v1, vn[_AL, i], vn[_DAL, i] = r
        V1 += v1
    # the domain tests that need no dynamics, in the order of ClosedLoop.domain_code
    for i in range(n):
        if not (np.isfinite(x[i]) and np.isfinite(vn[_Z, i]) and np.isfinite(dq[i])):
            return CODE_NONFINITE
    if bar != BAR_NONE:
        for i in range(n):
            if vn[_KA, i] <= 0.0 or vn[_KB, i] <= 0.0 or not abs(vn[_XI, i]) < 1.0:
                return CODE_BARRIER + i
    for i in range(n):
        if not abs(x[i]) < ax[_KC, i]:
            return CODE_BOX + i
    if bar == BAR_TV:
        for i in range(n):
            if min(vn[_KA, i], vn[_KB, i]) < sc[_KRES]:
                return CODE_RESOLUTION + i
    # regressor (5) through joint space: v_r = J⁻¹α, a_r = J⁻¹(α̇ − J̇ v_r)
    v = vn[_V]
    for i in range(n):
        v[i] = dx[i] - vn[_AL, i]
    _invert(J, G, Ji)
    vr = vn[_VR]
    ar = vn[_AR]
    tmp = vn[_TMP]
    _mv(Ji, vn[_AL], vr)
    _mv(Jd, vr, tmp)
    for i in range(n):
        tmp[i] = vn[_DAL, i] - tmp[i]
    _mv(Ji, tmp, ar)
    g0 = sc[_G0 : _G0 + 3]
    zero = vn[_ZERO]
    _cd.pair_frames(R, P, A, AJ, UJ)
    _cd.slotine_li(dq, vr, ar, g0, R, P, A, AJ, UJ, vn[_UP], vn[_UM], zero, WL, AL, CL, Yp, Ym, Ysl)
    # Y = [Y_SL Φ, friction columns], y0 = Y_SL θ_known (+ known friction)
    pd = ip[_PDYN]
    y0 = vn[_Y0]
    nfull = Ysl.shape[1]
    for j in range(n):
        for c in range(pd):
            s = 0.0
            for k in range(nfull):
                s += Ysl[j, k] * Phi[k, c]
            Y[j, c] = s
        for c in range(pd, p):
            Y[j, c] = 0.0
        s = 0.0
        for k in range(nfull):
            s += Ysl[j, k] * thk[k]
        y0[j] = s
    fric = ip[_FRIC]
    eps = sc[_EPS]
    if fric == FRIC_KNOWN:
        for j in range(n):
            y0[j] = y0[j] + (ax[_FV, j] * dq[j] + ax[_FC, j] * np.tanh(dq[j] / eps))
    elif fric == FRIC_ESTIMATED:
        c = pd
        if ip[_NVISC] != 0:
            for j in range(n):
                Y[j, c + j] = dq[j]
            c += n
        if ip[_NCOUL] != 0:
            for j in range(n):
                Y[j, c + j] = np.tanh(dq[j] / eps)
    # ψ = J⁻ᵀ Y, ψ0 = J⁻ᵀ y0, ψθ̂ + ψ0
    th = y[4 * n : 4 * n + p]
    psi0 = vn[_PSI0]
    pth = vn[_PTH]
    for a in range(n):
        for c in range(p):
            s = 0.0
            for k in range(n):
                s += Ji[k, a] * Y[k, c]
            psi[a, c] = s
    _mtv(Ji, y0, psi0)
    for a in range(n):
        s = 0.0
        for c in range(p):
            s += psi[a, c] * th[c]
        pth[a] = s + psi0[a]
    # control (31)–(32)
    f = vn[_F]
    for a in range(n):
        s = 0.0
        for b in range(n):
            s += Kv[a, b] * v[b]
        f[a] = -s + pth[a] - vn[_WT, a] - fe[a]
    tau = vn[_TAU]
    _mtv(J, f, tau)
    # adaptation: dθ̂/dt = −Γ(ψᵀv + σθ̂)
    sig_ = sc[_SIGMA]
    pu = vp[_PU]
    dth = vp[_DTH]
    for c in range(p):
        s = 0.0
        for a in range(n):
            s += psi[a, c] * v[a]
        pu[c] = s + sig_ * th[c]
    for c in range(p):
        s = 0.0
        for k in range(p):
            s += Gam[c, k] * pu[k]
        dth[c] = -s
    # plant (1): M q̈ = τ + Jᵀ f_e − (C q̇ + G + F) with the true parameters
    bias = vn[_BIAS]
    _cd.mass_matrix(body, R, P, A, AJ, UJ, zero, vn[_UNIT], WL, AL, CL, vn[_COL], M)
    _cd.rnea(dq, zero, g0, body, R, P, A, AJ, UJ, WL, AL, CL, bias)
    _mtv(J, fe, tmp)  # τ_e = Jᵀ f_e
    for j in range(n):
        fr = ax[_FV, j] * dq[j] + ax[_FC, j] * np.tanh(dq[j] / eps) if fric != FRIC_NONE else 0.0
        tmp[j] = (tau[j] + tmp[j]) - fr - bias[j]
    ddq = vn[_DDQ]
    _cd.solve_spd(M, tmp, L, ddq)
    # V_2 (28): only its finiteness enters the domain test (the barrier terms of V_1 are finite, see above)
    jv = vn[_JV]
    _mv(Ji, v, jv)
    qm = 0.0
    for a in range(n):
        s = 0.0
        for b in range(n):
            s += M[a, b] * jv[b]
        qm += jv[a] * s
    tt = vp[_TT]
    for c in range(p):
        tt[c] = th[c] - th_true[c]
    qg = 0.0
    for c in range(p):
        s = 0.0
        for k in range(p):
            s += Ginv[c, k] * tt[k]
        qg += tt[c] * s
    V2 = V1 + 0.5 * qm + 0.5 * qg
    ok = np.isfinite(V2)
    for i in range(n):
        ok = ok and np.isfinite(ddq[i]) and np.isfinite(y[3 * n + i]) and np.isfinite(vn[_DDZE, i])
    for c in range(p):
        ok = ok and np.isfinite(dth[c])
    if not ok:
        return CODE_NONFINITE
    for i in range(n):
        out[i] = dq[i]
        out[n + i] = ddq[i]
        out[2 * n + i] = y[3 * n + i]
        out[3 * n + i] = vn[_DDZE, i]
    for c in range(p):
        out[4 * n + c] = dth[c]
    return 0


_dopri5 = njit(cache=True, fastmath=False, nogil=True)(
    bind_rhs(_integrate_mod.dopri5, "dopri5_chain", _rhs, _axpy=axpy, _copy=copy)
)


# --- packing ---------------------------------------------------------------------------------------------------------
def supports(setup) -> bool:
    """True for a plain closed loop of a :class:`~blfrun.robots.urdf.UrdfRobot` whose model is a chain of revolute
    joints (:meth:`UrdfRobot.chain_arrays`) with a task of 2 or 3 axes and no departures."""
    from blfrun.closedloop import ClosedLoop
    from blfrun.robots.urdf import UrdfRobot

    loop = setup.loop
    if type(loop) is not ClosedLoop or getattr(loop, "departures", None) is not None:
        return False
    robot = loop.robot
    return type(robot) is UrdfRobot and robot.n in (2, 3) and robot.chain_arrays() is not None


def pack(setup) -> tuple:
    """The right-hand side's ``args`` for ``setup`` (see :func:`_rhs`), with a fresh :func:`workspace`."""
    if not supports(setup):
        raise ValueError("the chain kernel supports URDF chains of revolute joints with 2 or 3 task axes only")
    loop, P, robot = setup.loop, setup.loop.params, setup.loop.robot
    c = robot.chain_arrays()
    n, p = robot.n, robot.n_params
    ax = np.zeros((_K_AX, n))
    ax[_ORIGIN] = P.origin
    ax[_KC] = P.k_c
    ax[_KM] = P.k_m
    ax[_KVA] = P.k_v
    ax[_KK] = P.k_k
    ax[_KCONST] = np.broadcast_to(np.asarray(P.k_const, float), (n,))
    ax[_KAPPA] = P.kappa_z
    ax[_FV] = c["friction_viscous"]
    ax[_FC] = c["friction_coulomb"]
    sc = np.zeros(_N_SC)
    sc[_BETA] = P.beta
    sc[_SIGMA] = P.sigma
    sc[_LAM] = P.lam
    sc[_KRES] = P.k_resolution
    sc[_EPS] = c["friction_eps"]
    sc[_G0 : _G0 + 3] = -c["gravity"]
    ip = np.zeros(_N_IP, np.int64)
    ip[_SAT] = SAT_CODES[P.saturation]
    ip[_BAR] = BAR_CODES[P.barrier]
    ip[_LAMIN] = 1 if P.lam_inside else 0
    ip[_JF] = c["frame_joint"]
    ip[_FRIC] = {"none": FRIC_NONE, "known": FRIC_KNOWN, "estimated": FRIC_ESTIMATED}[c["friction"]]
    ip[_NVISC] = 1 if "viscous" in c["friction_estimated"] else 0
    ip[_NCOUL] = 1 if "coulomb" in c["friction_estimated"] else 0
    ip[_PDYN] = c["Phi"].shape[1]

    def f64(a, shape=None):
        a = np.ascontiguousarray(a, dtype=float)
        return a.reshape(shape) if shape is not None else a

    par = (ax, sc, ip, f64(P.K_v, (n, n)), f64(P.Gamma, (p, p)), f64(loop.Gamma_inv, (p, p)), f64(robot.theta_true))
    rob = (f64(c["placement_rotation"]), f64(c["placement_translation"]), f64(c["axis"]), f64(c["frame_translation"]),
           np.ascontiguousarray(c["task_axes"], dtype=np.int64), f64(c["body_true"]), f64(c["Phi"]),
           f64(c["theta_known"]))  # fmt: skip
    tptr, toff, tedg, tori, tpol, tsin = pack_signals([loop.trajectory], n)
    fptr, foff, fedg, fori, fpol, fsin = pack_signals([loop.force], n)
    sig = (tptr, toff[0], toff[1], tedg, tori, tpol, tsin, fptr, foff[0], foff[1], fedg, fori, fpol, fsin)
    return (par, rob, sig, workspace(n, p))


def rhs_function(setup):
    """The compiled right-hand side of ``setup`` as a Python callable ``f(t, y, args, out) -> code``
    (the calling convention of :meth:`blfrun.closedloop.ClosedLoop.rhs`; ``args`` is ignored)."""
    args = pack(setup)

    def f(t, y, _args, out):
        return _rhs(float(t), np.ascontiguousarray(y, dtype=float), args, out)  # the overload dopri5 uses

    return f


# --- integration ------------------------------------------------------------------------------------------------------
def integrate(setup) -> tuple:
    """Integrate a chain set-up with the compiled kernel; returns the tuple of :func:`blfrun.kernel.integrate`."""
    from blfrun.engines.base import STEP_LOG_CAPACITY

    args = pack(setup)
    sim = setup.scenario.simulation
    N = setup.loop.n_states
    t_out = np.asarray(setup.t_out, float)
    stops = np.asarray(setup.loop.t_stops, float)
    step_log = np.empty((STEP_LOG_CAPACITY, N + 1))  # only the rows written become resident
    y_out, n_out, status, code, t_last, y_last, stats, _h = _dopri5(
        args, np.asarray(setup.y0, float).copy(), t_out, stops, sim.rtol, sim.atol, 0.0, sim.max_step,
        sim.max_steps, step_log,
    )  # fmt: skip
    return (t_out, y_out, int(n_out), int(status), int(code), float(t_last), y_last,
            [step_log[: int(stats[4])].copy()], stats[:4].copy())  # fmt: skip


def integrate_many(setups, workers: int | None = None) -> list[tuple]:
    """:func:`integrate` for each set-up, on ``workers`` threads (the compiled integrator releases the GIL)."""
    setups = list(setups)
    if len(setups) <= 1 or workers == 1:
        return [integrate(s) for s in setups]
    import os

    with ThreadPoolExecutor(max_workers=workers or os.cpu_count() or 1) as pool:
        return list(pool.map(integrate, setups))
