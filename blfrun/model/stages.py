"""The closed loop's composition, written once: three compiled stages around the plant block's calls.

A closed loop evaluates, at a time t and a state y = [q (n), q̇ (n), ζ (n), ζ̇ (n), θ̂ (p)]:

1. the plant's kinematics: x (relative to the task origin), ẋ = J q̇ (3), J, J⁻¹, J̇; the desired trajectory and the
   prescribed force f_e(t) — the caller's;
2. **stage A** (:func:`stage_a`): the environment block's force added to f_e
   (:func:`blfrun.model.blocks.environment.environment_force`: f_e(t, x, ẋ)), the controller on every task axis
   (:func:`blfrun.model.blocks.controller.axis_block`: (12), (13), (16)–(17), (20)–(22), (24)), the domain flags
   and code of tests 1–4
   (:func:`blfrun.model.domain.first_violation`),
   v = ẋ − α, and the regressor's arguments v_r = J⁻¹α, a_r = J⁻¹(α̇ − J̇ v_r);
3. the plant's regressor Y, y₀ at (q, q̇, v_r, a_r) (5) — the caller's;
4. **stage B** (:func:`stage_b`): ψ = J⁻ᵀY, ψθ̂ + ψ₀, f (31), τ (32), dθ̂/dt (30), τ_e = Jᵀf_e (4) and the joint torque
   τ + τ_e the plant receives;
5. the plant's dynamics: M and q̈ from (1) — the caller's;
6. **stage C** (:func:`stage_c`): V₂ (28), dV₂ (29), the finiteness test 5, the derivative dy; and
   :func:`store_row`, the written signals of the state (a row of :func:`blfrun.model.layout.series_columns`).

The stages read and write one *n-vector bank* (an array (len(VEC_ROWS), n), its rows named by :data:`VEC`) and
one *p-vector bank* ((len(P_ROWS), p), rows :data:`PV`), the names of every quantity of the composition (what
Pinocchio's ``Data`` is to its algorithms), and take the matrices (J, J⁻¹, J̇, Y, ψ, M) as arguments. Each is a
plain numba function of one state with no allocation (``_nrt=False``): the two-link kernel
(:mod:`blfrun.sim.compiled.twolink_kernel`, closed-form plant) and the chain kernel
(:mod:`blfrun.sim.compiled.chain_kernel`, compiled RNEA)
call them inside their right-hand side, and the numpy engine (:class:`blfrun.model.loop.ClosedLoop`, any Python
robot) calls them over its batch of states through the compiled loops :func:`batch_a`, :func:`batch_b`,
:func:`batch_c`. So the numbers a run writes come from one source whichever engine integrated it. See
docs/architecture.md, "The closed loop in three stages".
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from blfrun.model import domain
from blfrun.model.blocks import admittance as reference
from blfrun.model.blocks import barriers, controller, controllers, environment
from blfrun.model.blocks.barriers import Barrier, lyapunov_term
from blfrun.model.blocks.controller import adaptation_rate, axis_block, axis_limits, control_force, joint_torque
from blfrun.model.blocks.controllers import BLF_CODE, PD_CODE, PPC_CODE, pd_force, ppc_axis
from blfrun.model.blocks.environment import environment_force
from blfrun.model.domain import CODE_NONFINITE, first_violation
from blfrun.model.layout import SERIES, STEM_ID
from blfrun.runtime import memo
from blfrun.runtime.jitcache import BLOCK_JIT, UNCACHED_BLOCK_JIT, recompile, register_cache_sources
from blfrun.scenario.barrier_plugins import BarrierSection

__all__ = ["VEC_ROWS", "P_ROWS", "VEC", "PV", "stage_a", "stage_b", "stage_c", "store_row", "batch_a", "batch_b",
           "batch_c", "batch_a_of", "matvec",
           "matvec_t"]  # fmt: skip

# the batch loops here call the functions of the controller block (and what it calls)
register_cache_sources("blfrun-loop_stages.sources",
                       [__file__, controller.__file__, controllers.__file__, environment.__file__, reference.__file__,
                        barriers.__file__, domain.__file__],
                       ("stages.",))  # fmt: skip

#: The rows of the n-vector bank: every per-axis (or per-joint) quantity of the composition, in stage order.
VEC_ROWS = (
    # written by the caller before stage A: the plant's kinematics (3), the desired trajectory, the force
    "x", "dx", "x_d", "dx_d", "ddx_d", "f_e",
    # stage A, per axis (blfrun.model.blocks.controller.AxisTerms), the domain flags (1.0 = True) and V₁'s term (22)
    "ddzeta", "x_r", "dx_r", "ddx_r", "z", "k_a", "k_b", "xi", "weight", "rate", "alpha", "dalpha", "S",
    "crossed", "outside", "unresolved", "V1_term",
    # stage A: v and the regressor's arguments (a scratch row for J̇ v_r)
    "v", "v_r", "a_r", "scratch",
    # y₀ (the known part of the regressor, written by the caller), then stage B
    "y0", "psi0", "psi_theta_hat", "f", "tau", "tau_e", "tau_total",
    # q̈ (written by the caller's dynamics), then stage C (J⁻¹v)
    "ddq", "jv",
)  # fmt: skip
#: The rows of the p-vector bank.
P_ROWS = ("scratch", "dtheta_hat", "theta_tilde")

VecRows = NamedTuple("VecRows", [(name, int) for name in VEC_ROWS])
PRows = NamedTuple("PRows", [(name, int) for name in P_ROWS])
#: the row index of each name of :data:`VEC_ROWS` (``vec[VEC.alpha]``); a constant of the compiled code
VEC = VecRows(*range(len(VEC_ROWS)))
#: the row index of each name of :data:`P_ROWS`
PV = PRows(*range(len(P_ROWS)))

# store_row writes the stems of SERIES in this order (checked here, so that a change of the layout fails loudly)
_STORED = ("q", "dq", "x", "dx", "x_d", "x_bar_r", "x_r", "dx_r", "z", "k_a", "k_b", "xi", "alpha", "dalpha", "v",
           "f_e", "f", "tau", "theta_hat", "V_1", "V_2", "dV_2")  # fmt: skip
assert tuple(stem for stem, _kind in SERIES) == _STORED, "blfrun.model.layout.SERIES changed: update store_row"
# the n-vector rows written for the stems x … tau, in SERIES order (x_bar_r = x_d + ζ, by its own line)
_ROW_STEMS = (VEC.x, VEC.dx, VEC.x_d, -1, VEC.x_r, VEC.dx_r, VEC.z, VEC.k_a, VEC.k_b, VEC.xi, VEC.alpha, VEC.dalpha,
              VEC.v, VEC.f_e, VEC.f, VEC.tau)  # fmt: skip
_V_1, _V_2, _DV_2, _THETA = STEM_ID["V_1"], STEM_ID["V_2"], STEM_ID["dV_2"], STEM_ID["theta_hat"]


@njit(**BLOCK_JIT, inline="always")
def matvec(A, x, out):
    """out = A x (in order: the sums of the closed forms these loops replace)."""
    for i in range(A.shape[0]):
        s = 0.0
        for j in range(A.shape[1]):
            s += A[i, j] * x[j]
        out[i] = s


@njit(**BLOCK_JIT, inline="always")
def matvec_t(A, x, out):
    """out = Aᵀ x."""
    for j in range(A.shape[1]):
        s = 0.0
        for i in range(A.shape[0]):
            s += A[i, j] * x[i]
        out[j] = s


# --- the stages --------------------------------------------------------------------------------------------------
@njit(**BLOCK_JIT)
def stage_a(P, t, y, vec, Jinv, Jdot, analysis):
    """Stage A: the environment's force, the controller on every axis, the domain tests 1–4, v, v_r and a_r;
    returns the domain code.

    Parameters
    ----------
    P : record of :func:`blfrun.model.blocks.controller.loop_dtype`
    t : float
        The time.
    y : ndarray (4n + p,)
        The state.
    vec : ndarray (len(VEC_ROWS), n)
        The n-vector bank, with the rows ``x``, ``dx``, ``x_d``, ``dx_d``, ``ddx_d`` and ``f_e`` (the prescribed
        force) written; the environment block adds its elements' force to ``f_e`` here.
    Jinv, Jdot : ndarray (n, n)
        J⁻¹ and J̇ at (q, q̇).
    analysis : bool
        Also write V₁'s term (22) of each axis (row ``V1_term``): the written signals need it, the derivative not.
    """
    n = vec.shape[1]
    environment_force(P, t, vec[VEC.x], vec[VEC.dx], vec[VEC.f_e])  # f_e(t, x, ẋ): what (12), (31) and (4) receive
    finite = True
    barrier = P.controller == BLF_CODE  # the barrier's domain tests are the blf controller's
    for i in range(n):
        a = axis_block(P, i, vec[VEC.x, i], vec[VEC.dx, i], vec[VEC.x_d, i], vec[VEC.dx_d, i], vec[VEC.ddx_d, i],
                       vec[VEC.f_e, i], y[2 * n + i], y[3 * n + i])  # fmt: skip
        vec[VEC.ddzeta, i] = a.ddzeta
        vec[VEC.x_r, i] = a.x_r
        vec[VEC.dx_r, i] = a.dx_r
        vec[VEC.ddx_r, i] = a.ddx_r
        vec[VEC.z, i] = a.z
        vec[VEC.k_a, i] = a.k_a
        vec[VEC.k_b, i] = a.k_b
        vec[VEC.xi, i] = a.xi
        vec[VEC.weight, i] = a.weight
        vec[VEC.rate, i] = a.rate
        vec[VEC.alpha, i] = a.alpha
        vec[VEC.dalpha, i] = a.dalpha
        vec[VEC.S, i] = a.S
        vec[VEC.crossed, i] = a.crossed and barrier
        vec[VEC.outside, i] = not abs(vec[VEC.x, i]) < P.k_c[i]
        vec[VEC.unresolved, i] = a.unresolved and barrier
        finite = finite and np.isfinite(vec[VEC.x, i]) and np.isfinite(a.z) and np.isfinite(y[n + i])
        if P.controller == PPC_CODE:  # its funnels are its barriers: their limits and ξ₁ in the rows of the BLF's
            f, xi1, lower, upper, _xi2, inside = ppc_axis(P.ppc, i, t, P.k_c[i], vec[VEC.x, i], vec[VEC.dx, i],
                                                          a.x_r, a.dx_r)  # fmt: skip
            vec[VEC.f, i] = f  # stage B keeps it
            vec[VEC.xi, i] = xi1
            vec[VEC.k_a, i] = lower
            vec[VEC.k_b, i] = upper
            vec[VEC.crossed, i] = not inside  # a funnel left: the domain test of the barrier (code 1)
    if analysis:
        bounded = axis_limits(P, n - n, 0.0, 0.0, 1.0, 1.0)[6]  # (n - n: an int64 0, not a literal's specialisation)
        for i in range(n):
            vec[VEC.V1_term, i] = lyapunov_term(bounded, vec[VEC.z, i], vec[VEC.xi, i])
    code = first_violation(finite, vec[VEC.crossed], vec[VEC.outside], vec[VEC.unresolved])  # tests 1–4
    v = vec[VEC.v]
    for i in range(n):
        v[i] = vec[VEC.dx, i] - vec[VEC.alpha, i]
    # regressor (5) with φ1 = α̇, φ2 = α through joint space: v_r = J⁻¹α, a_r = J⁻¹(α̇ − J̇ v_r)
    tmp = vec[VEC.scratch]
    matvec(Jinv, vec[VEC.alpha], vec[VEC.v_r])
    matvec(Jdot, vec[VEC.v_r], tmp)
    for i in range(n):
        tmp[i] = vec[VEC.dalpha, i] - tmp[i]
    matvec(Jinv, tmp, vec[VEC.a_r])
    return code


@njit(**BLOCK_JIT)
def stage_b(P, y, vec, pv, J, Jinv, Y, psi):
    """Stage B: ψ = J⁻ᵀY into ``psi``, ψθ̂ + ψ₀, f (31), τ (32), dθ̂/dt (30) (row ``dtheta_hat`` of ``pv``),
    τ_e = Jᵀ f_e (4) and the joint torque τ + τ_e (row ``tau_total``), from the regressor ``Y`` (n, p) and the
    row ``y0`` the caller wrote at (q, q̇, v_r, a_r)."""
    n, p = Y.shape
    th = y[4 * n : 4 * n + p]
    for a in range(n):
        for c in range(p):
            s = 0.0
            for k in range(n):
                s += Jinv[k, a] * Y[k, c]
            psi[a, c] = s
    psi0 = vec[VEC.psi0]
    pth = vec[VEC.psi_theta_hat]
    matvec_t(Jinv, vec[VEC.y0], psi0)
    for a in range(n):
        s = 0.0
        for c in range(p):
            s += psi[a, c] * th[c]
        pth[a] = s + psi0[a]
    # the controller, task space: the kind of the record (a run-time code: one compiled source for every kind)
    if P.controller == PD_CODE or P.controller == PPC_CODE:  # no adaptation
        if P.controller == PD_CODE:  # the saturated PD on x_r; the ppc's f is stage A's (its funnels need t)
            pd_force(P.K_p, P.K_d, P.f_max, vec[VEC.x], vec[VEC.dx], vec[VEC.x_r], vec[VEC.dx_r], vec[VEC.f])
        for c in range(p):
            pv[PV.dtheta_hat, c] = 0.0
    else:  # the blf controller: (31), (30)
        control_force(P.K_v, vec[VEC.v], pth, vec[VEC.weight], vec[VEC.f_e], vec[VEC.f])
        adaptation_rate(P.Gamma, psi, vec[VEC.v], th, P.sigma, pv[PV.scratch], pv[PV.dtheta_hat])
    joint_torque(J, vec[VEC.f], vec[VEC.tau])  # (32)
    matvec_t(J, vec[VEC.f_e], vec[VEC.tau_e])  # f_e = J⁻ᵀ τ_e (4)
    for j in range(n):
        vec[VEC.tau_total, j] = vec[VEC.tau, j] + vec[VEC.tau_e, j]


@njit(**BLOCK_JIT)
def stage_c(P, y, vec, pv, Jinv, M, code, always, analysis, out):
    """Stage C: V₂ (28) with the true M (and, with ``analysis``, V₁ and dV₂ of (29)), the finiteness test 5 and
    dy = [q̇, q̈, ζ̇, ζ̈, dθ̂/dt] into ``out``, from the row ``ddq`` the caller's dynamics wrote.

    ``code`` is stage A's: the derivative is written when the state is inside the domain, or ``always`` (the
    numpy engine's evaluation writes every state's). Returns (code, V₁, V₂, dV₂): stage A's code if not 0, else
    0 or :data:`~blfrun.model.domain.CODE_NONFINITE`; V₁ and dV₂ are 0 without ``analysis``; all three are NaN
    for a controller other than blf (the record's ``controller``), whose test 5 leaves V₂ out.
    """
    n = vec.shape[1]
    p = pv.shape[1]
    th = y[4 * n : 4 * n + p]
    analysed = P.controller == BLF_CODE  # V₁, V₂, dV₂ are the blf controller's analysis: NaN for the others
    V1 = np.nan
    V2 = np.nan
    dV2 = np.nan
    if analysed:
        # V₂ (28) = V₁ + ½ vᵀM_x v + ½ θ̃ᵀΓ⁻¹θ̃ with M_x = J⁻ᵀMJ⁻¹ and θ̃ = θ̂ − θ
        jv = vec[VEC.jv]
        matvec(Jinv, vec[VEC.v], jv)
        qm = 0.0
        for a in range(n):
            s = 0.0
            for b in range(n):
                s += M[a, b] * jv[b]
            qm += jv[a] * s
        tt = pv[PV.theta_tilde]
        for c in range(p):
            tt[c] = th[c] - P.theta_true[c]
        qg = 0.0
        for c in range(p):
            s = 0.0
            for k in range(p):
                s += P.Gamma_inv[c, k] * tt[k]
            qg += tt[c] * s
        V2 = 0.5 * qm + 0.5 * qg  # only its finiteness enters test 5: with tests 1–4 passed V₁ is finite
        V1 = 0.0
        dV2 = 0.0
        if analysis:
            # dV₂/dt of (29) after the cancellations: Σ w(−κz − zS − z k̇/k) − vᵀK_v v − σ θ̃ᵀθ̂
            v = vec[VEC.v]
            K = P.K_v
            wz = 0.0
            for i in range(n):
                z = vec[VEC.z, i]
                wz += vec[VEC.weight, i] * (-P.kappa_z[i] * z - z * vec[VEC.S, i] - z * vec[VEC.rate, i])
                V1 += vec[VEC.V1_term, i]
            kv = 0.0
            for a in range(n):
                s = 0.0
                for b in range(n):
                    s += K[a, b] * v[b]
                kv += v[a] * s
            tth = 0.0
            for c in range(p):
                tth += tt[c] * th[c]
            dV2 = wz - kv - P.sigma * tth
    if code == 0:
        ok = np.isfinite(V2) or not analysed
        for i in range(n):
            ok = ok and np.isfinite(vec[VEC.ddq, i]) and np.isfinite(y[3 * n + i]) and np.isfinite(vec[VEC.ddzeta, i])
        for c in range(p):
            ok = ok and np.isfinite(pv[PV.dtheta_hat, c])
        if not ok:
            code = CODE_NONFINITE
    if code == 0 or always:
        for i in range(n):
            out[i] = y[n + i]
            out[n + i] = vec[VEC.ddq, i]
            out[2 * n + i] = y[3 * n + i]
            out[3 * n + i] = vec[VEC.ddzeta, i]
        for c in range(p):
            out[4 * n + c] = pv[PV.dtheta_hat, c]
    return code, V1, V1 + V2, dV2


@njit(**BLOCK_JIT)
def store_row(row, cols, t, y, vec, V1, V2, dV2):
    """The written signals of one state into ``row`` (a row of :func:`blfrun.model.layout.series_columns`, ``cols``
    its :func:`~blfrun.model.layout.stem_offsets`), from the banks after stage C with ``analysis``."""
    n = vec.shape[1]
    p = cols[_THETA + 1] - cols[_THETA]
    row[0] = t
    for i in range(n):
        row[cols[0] + i] = y[i]  # q, q̇
        row[cols[1] + i] = y[n + i]
        row[cols[5] + i] = vec[VEC.x_d, i] + y[2 * n + i]  # x̄_r = x_d + ζ
    for k in range(len(_ROW_STEMS)):
        r = _ROW_STEMS[k]
        if r >= 0:
            for i in range(n):
                row[cols[2 + k] + i] = vec[r, i]
    for c in range(p):
        row[cols[_THETA] + c] = y[4 * n + c]
    row[cols[_V_1]] = V1
    row[cols[_V_2]] = V2  # (28)
    row[cols[_DV_2]] = dV2


# --- the numpy engine: the same stages over a batch of states -------------------------------------------------------
@njit(**BLOCK_JIT)
def batch_a(packed, t, y, vec, Jinv, Jdot, code):
    """:func:`stage_a` (with the analysis) on every state of a batch: t (m,), y (m, 4n + p), vec (m, len(VEC_ROWS), n),
    J⁻¹ and J̇ (m, n, n), the codes into ``code`` (m,); ``packed`` is a (1,) array of
    :func:`blfrun.model.blocks.controller.loop_dtype`."""
    P = packed[0]
    yes = y.shape[0] > 0  # True, as a run-time bool: a literal True would compile a specialisation of its own
    for r in range(y.shape[0]):
        code[r] = stage_a(P, t[r], y[r], vec[r], Jinv[r], Jdot[r], yes)


@njit(**BLOCK_JIT)
def batch_b(packed, y, vec, pv, J, Jinv, Y, psi):
    """:func:`stage_b` on every state of a batch (pv (m, len(P_ROWS), p), J (m, n, n), Y and ψ (m, n, p))."""
    P = packed[0]
    for r in range(y.shape[0]):
        stage_b(P, y[r], vec[r], pv[r], J[r], Jinv[r], Y[r], psi[r])


@njit(**BLOCK_JIT)
def batch_c(packed, y, vec, pv, Jinv, M, code, dy, lyapunov):
    """:func:`stage_c` (the analysis, every state's derivative) on every state of a batch: M (m, n, n), dy
    (m, 4n + p), V₁, V₂, dV₂ into ``lyapunov`` (3, m), the final codes into ``code``."""
    P = packed[0]
    yes = y.shape[0] > 0  # (a run-time bool: see batch_a)
    for r in range(y.shape[0]):
        c, V1, V2, dV2 = stage_c(P, y[r], vec[r], pv[r], Jinv[r], M[r], code[r], yes, yes, dy[r])
        code[r] = c
        lyapunov[0, r] = V1
        lyapunov[1, r] = V2
        lyapunov[2, r] = dV2


def batch_a_of(barrier: Barrier):
    """:func:`batch_a` for ``barrier``: the cached compiled one for a builtin barrier; for a plugin barrier the
    same source compiled with the plugin's ``limits`` in place of :func:`blfrun.model.blocks.controller.axis_limits`
    (through
    :func:`stage_a` and :func:`~blfrun.model.blocks.controller.axis_block`), once per plugin class and process. Not
    cached on
    disk: numba's cache would not see a change of the plugin's function."""
    if barrier.model is None:
        return batch_a
    return _plugin_batch_a(barrier.model)


@memo.function("loop_stages.plugin_batch_a", 64)
def _plugin_batch_a(model: type[BarrierSection]):
    plugin_limits = barriers.plugin_limits(model)

    @njit(**UNCACHED_BLOCK_JIT)
    def limits(P, i, dx_r, ddx_r, gap_lo, gap_up):
        return plugin_limits(dx_r, ddx_r, gap_lo, gap_up, P.k_const[i], P.barrier_params)

    block = recompile(axis_block, "axis_block", axis_limits=limits, BLOCK_JIT=UNCACHED_BLOCK_JIT)
    stage = recompile(stage_a, "stage_a", axis_block=block, axis_limits=limits, BLOCK_JIT=UNCACHED_BLOCK_JIT)
    return recompile(batch_a, "batch_a", stage_a=stage, BLOCK_JIT=UNCACHED_BLOCK_JIT)
