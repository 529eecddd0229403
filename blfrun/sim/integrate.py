"""Adaptive Dormand–Prince 5(4) integration that rejects every step touching the outside of the domain.

The right-hand side reports, besides the derivative, whether its argument lies in the domain of the
closed loop (|ξ_i| < 1, k_a, k_b > 0, inside the box, k_b resolvable, finite). A step with any stage
outside the domain is rejected and halved, exactly like a step with too large an error, so accepted
states are always in the domain; if the step size underflows while the domain keeps being violated,
the run stops with the violation's code at the last accepted time. This doubles as event location:
the stop time is accurate to the minimum step.

What is tested are the six stage points and the end point of each step. An excursion that starts and ends
between them is not seen: under the time-varying BLF the exact solution cannot leave the domain (V_1 → ∞), so
this concerns the barrier-free ablations, where a graze shorter than a step (a few ms at rtol 1e-8) can be
missed, and the reported margins, which are minima over samples and steps.

:func:`dopri5` is a whole integration; :func:`dopri5_steps` is the same algorithm resumable: it advances a state
(:func:`dopri5_state`) by a bounded number of steps, so that a compiled integration returns to Python now and then
(where a Ctrl-C can be acted on) and gives the same result, bit for bit, however it is cut. They are written in the
subset of Python that numba compiles: the compiled kernels (:mod:`blfrun.sim.compiled.twolink_kernel`,
:mod:`blfrun.sim.compiled.chain_kernel`) jit-compile :func:`dopri5_steps` with a compiled right-hand side, and the
reference
engine calls :func:`dopri5` as plain Python with a numpy right-hand side.
"""

from __future__ import annotations

import numpy as np

__all__ = ["dopri5", "dopri5_state", "dopri5_steps", "dopri5_result", "STATUS_OK", "STATUS_MAX_STEPS",
           "STATUS_STEP_UNDERFLOW", "STATUS_STOPPED", "STATUS_RUNNING"]

STATUS_RUNNING = -1  # dopri5_steps: not finished yet
STATUS_OK = 0
STATUS_STOPPED = 1  # the right-hand side reported a domain violation that step refinement could not avoid
STATUS_MAX_STEPS = 2
STATUS_STEP_UNDERFLOW = 3

# the state of dopri5_steps (dopri5_state): the floats th, the integers ic
_TH_T, _TH_H = 0, 1
_IC_STARTED, _IC_N_OUT, _IC_I_STOP, _IC_ATTEMPTS, _IC_REJECTED, _IC_CODE, _IC_STATUS = range(7)
_IC_SIZE = 7

# Dormand–Prince 5(4) tableau (the pair of scipy's RK45) and its quartic dense output.
_C = np.array([0.0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1.0])
_A = np.array(
    [
        [0.0, 0.0, 0.0, 0.0, 0.0],
        [1 / 5, 0.0, 0.0, 0.0, 0.0],
        [3 / 40, 9 / 40, 0.0, 0.0, 0.0],
        [44 / 45, -56 / 15, 32 / 9, 0.0, 0.0],
        [19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729, 0.0],
        [9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656],
    ]
)
_B = np.array([35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84])
_E = np.array([-71 / 57600, 0.0, 71 / 16695, -71 / 1920, 17253 / 339200, -22 / 525, 1 / 40])
_P = np.array(
    [
        [1.0, -8048581381 / 2820520608, 8663915743 / 2820520608, -12715105075 / 11282082432],
        [0.0, 0.0, 0.0, 0.0],
        [0.0, 131558114200 / 32700410799, -68118460800 / 10900136933, 87487479700 / 32700410799],
        [0.0, -1754552775 / 470086768, 14199869525 / 1410260304, -10690763975 / 1880347072],
        [0.0, 127303824393 / 49829197408, -318862633887 / 49829197408, 701980252875 / 199316789632],
        [0.0, -282668133 / 205662961, 2019193451 / 616988883, -1453857185 / 822651844],
        [0.0, 40617522 / 29380423, -110615467 / 29380423, 69997945 / 29380423],
    ]
)


def _axpy(y, a, x):
    """y += a·x in place. A function of its own so that the compiled engine binds an explicit loop here
    (numba allocates a temporary for ``a * x``); the arithmetic, element by element, is the same."""
    y += a * x


def _copy(y, x):
    """y[:] = x. A function of its own so that the compiled engine binds a plain loop here (numba's slice
    assignment instantiates a shape-check error path per use, which costs ~1.2 s of compile time)."""
    y[:] = x


def _rms_scaled(v, y, rtol, atol):
    """The RMS of v / (atol + rtol·|y|). A function of its own so that the compiled engine binds a loop here
    (:func:`blfrun.sim.compiled.kernel_loop.rms_scaled`: numba compiles an array expression into a kernel of its own,
    ~0.3 s; numba's mean sums in order, as the loop does, so the compiled result is the same)."""
    return np.sqrt(np.mean((v / (atol + rtol * np.abs(y))) ** 2))


def dopri5(rhs, args, y0, t_out, t_stops, rtol, atol, h0, h_max, max_steps, step_log):
    """Integrate ``dy/dt = rhs(t, y)`` from ``t_out[0]`` to ``t_out[-1]``, sampling at ``t_out``.

    Parameters
    ----------
    rhs : callable
        ``rhs(t, y, args, out) -> int`` writes dy/dt into ``out`` and returns 0, or a positive code when
        ``y`` is outside the domain of the system at time ``t``.
    args : object
        Passed through to ``rhs``.
    y0 : ndarray (N,)
        Initial state at ``t_out[0]``; must be in the domain.
    t_out : ndarray (K,)
        Increasing output times; the first is the initial time.
    t_stops : ndarray
        Times where the right-hand side is discontinuous; steps end exactly on them.
    rtol, atol : float
        Error tolerances (error measured as the RMS of err / (atol + rtol·|y|)).
    h0 : float
        First trial step (0 picks one from the initial derivative).
    h_max : float
        Largest step.
    max_steps : int
        Budget of attempted steps.
    step_log : ndarray (L, N + 1)
        Receives [t, y] of up to L accepted steps (so that extrema between output samples, e.g. the
        closest approach to a barrier, are seen); pass a (0, N + 1) array to log nothing.

    Returns
    -------
    y_out : ndarray (K, N)
        States at the output times that were reached (rows beyond ``n_out`` are zero).
    n_out : int
        Number of output rows filled.
    status : int
        STATUS_OK, STATUS_STOPPED, STATUS_MAX_STEPS or STATUS_STEP_UNDERFLOW.
    code : int
        The last non-zero domain code reported by ``rhs`` (meaningful with STATUS_STOPPED).
    t_last : float
        Time of the last accepted state.
    y_last : ndarray (N,)
        The last accepted state.
    stats : ndarray (5,) of int64
        Right-hand-side evaluations, accepted steps, error rejections, domain rejections, logged steps.
    h : float
        The step size the integrator would try next (to resume a segmented integration).
    """
    state = dopri5_state(y0, t_out.shape[0], h0)
    dopri5_steps(rhs, args, t_out, t_stops, rtol, atol, h_max, max_steps, step_log, *state, 0)
    return dopri5_result(*state)


def dopri5_state(y0, K, h0):
    """The state of an integration by :func:`dopri5_steps` before its first step, from ``y0`` with ``K`` output
    times and the first trial step ``h0`` (0: picked from the initial derivative).

    Returns the tuple ``(y_out, y, f, stats, th, ic)`` that :func:`dopri5_steps` advances in place: the outputs
    (K, N), the last accepted state, its derivative (first same as last), the counts of :func:`dopri5`, the
    floats ``th`` = [t, h] (the time of ``y``, the next trial step) and the integers ``ic`` (indexed by ``_IC_*``:
    started, outputs filled, next stop, attempts, last rejected, last domain code, status).
    """
    N = y0.shape[0]
    th = np.zeros(2)
    th[_TH_H] = h0
    ic = np.zeros(_IC_SIZE, dtype=np.int64)
    ic[_IC_N_OUT] = 1
    ic[_IC_STATUS] = STATUS_RUNNING
    return np.zeros((K, N)), y0.copy(), np.zeros(N), np.zeros(5, dtype=np.int64), th, ic


def dopri5_result(y_out, y, f, stats, th, ic):
    """What :func:`dopri5` returns, from a state of :func:`dopri5_state` that :func:`dopri5_steps` finished."""
    return y_out, ic[_IC_N_OUT], ic[_IC_STATUS], ic[_IC_CODE], th[_TH_T], y, stats, th[_TH_H]


def dopri5_steps(rhs, args, t_out, t_stops, rtol, atol, h_max, max_steps, step_log, y_out, y, f, stats, th, ic,
                 budget):  # fmt: skip
    """Advance the integration of :func:`dopri5` held in the state ``y_out … ic`` (:func:`dopri5_state`) by at
    most ``budget`` attempted steps (0: to the end), in place.

    The compiled kernels call this in chunks of a bounded duration, so that the Python side can act on a
    signal between them (:func:`blfrun.sim.compiled.kernel_loop.integrate_in_chunks`). Everything an attempt
    depends on is in the state, so the integration is the same, bit for bit, however it is cut into chunks.
    Returns the status: STATUS_RUNNING while the integration is not finished, else that of :func:`dopri5`.
    """
    if ic[_IC_STATUS] != STATUS_RUNNING:
        return ic[_IC_STATUS]
    N = y.shape[0]
    K = t_out.shape[0]
    n_log_max = step_log.shape[0]
    t_end = t_out[K - 1]
    h_min_abs = 1e-13
    n_stops = t_stops.shape[0]
    if ic[_IC_STARTED] == 0:
        ic[_IC_STARTED] = 1
        t = t_out[0]
        th[_TH_T] = t
        _copy(y_out[0], y)
        code = rhs(t, y, args, f)
        stats[0] += 1
        if code != 0:
            th[_TH_H] = 0.0
            ic[_IC_CODE] = code
            ic[_IC_STATUS] = STATUS_STOPPED
            return STATUS_STOPPED
        # Initial step from the derivative scale (Hairer's first guess, without the second evaluation).
        h0 = th[_TH_H]
        if h0 <= 0.0:
            d0 = _rms_scaled(y, y, rtol, atol)
            d1 = _rms_scaled(f, y, rtol, atol)
            h = 1e-6 if (d0 < 1e-5 or d1 < 1e-5) else 0.01 * d0 / d1
        else:
            h = h0
        th[_TH_H] = min(h, h_max)
        i_stop = 0
        while i_stop < n_stops and t_stops[i_stop] <= t:
            i_stop += 1
        ic[_IC_I_STOP] = i_stop
    t = th[_TH_T]
    h = th[_TH_H]
    n_out = ic[_IC_N_OUT]
    i_stop = ic[_IC_I_STOP]
    attempts = ic[_IC_ATTEMPTS]
    rejected = ic[_IC_REJECTED] != 0  # the last attempt was rejected: the next accepted step may not grow
    last_code = ic[_IC_CODE]
    k = np.zeros((7, N))
    ynew = np.zeros(N)
    ystage = np.zeros(N)
    status = STATUS_RUNNING
    n_here = 0
    while t < t_end:
        if budget > 0 and n_here >= budget:
            break
        if attempts >= max_steps:
            status = STATUS_MAX_STEPS
            break
        attempts += 1
        n_here += 1
        t_target = t_end
        if i_stop < n_stops and t_stops[i_stop] < t_target:
            t_target = t_stops[i_stop]
        hit = False
        h_free = h
        if t + h >= t_target - 4e-16 * abs(t_target):  # within rounding of the target: land on it
            h = t_target - t
            hit = True
        h_floor = h_min_abs * max(1.0, abs(t))
        # A step ending on a discontinuity evaluates its end stages just left of it (the left limit).
        t_end_stage = np.nextafter(t_target, -np.inf) if hit else t + h
        # Stages.
        _copy(k[0], f)
        bad = 0
        for s in range(1, 6):
            _copy(ystage, y)
            for j in range(s):
                if _A[s, j] != 0.0:
                    _axpy(ystage, h * _A[s, j], k[j])
            c = rhs(t_end_stage if _C[s] == 1.0 else t + _C[s] * h, ystage, args, k[s])
            stats[0] += 1
            if c != 0:
                bad = c
                break
        if bad == 0:
            _copy(ynew, y)
            for j in range(6):
                if _B[j] != 0.0:
                    _axpy(ynew, h * _B[j], k[j])
            c = rhs(t_end_stage, ynew, args, k[6])
            stats[0] += 1
            if c != 0:
                bad = c
        if bad != 0:
            stats[3] += 1
            last_code = bad
            if h <= h_floor:
                status = STATUS_STOPPED
                break
            h = max(0.5 * h, h_floor)
            rejected = True
            continue
        # Error estimate of the embedded 4th-order solution.
        err2 = 0.0
        for i in range(N):
            e = 0.0
            for j in range(7):
                e += _E[j] * k[j, i]
            sc = atol + rtol * max(abs(y[i]), abs(ynew[i]))
            r = h * e / sc
            err2 += r * r
        err = np.sqrt(err2 / N)
        if not np.isfinite(err):
            err = 1e10
        if err > 1.0:
            stats[2] += 1
            if h <= h_floor:
                status = STATUS_STEP_UNDERFLOW
                break
            h = max(h * max(0.2, 0.9 * err**-0.2), h_floor)
            rejected = True
            continue
        # Accepted: dense output for the samples in (t, t + h].
        t_new = t_target if hit else t + h
        while n_out < K and t_out[n_out] <= t_new:
            u = (t_out[n_out] - t) / h
            for i in range(N):
                acc = 0.0
                for j in range(7):
                    q = 0.0
                    p = u
                    for m in range(4):
                        q += _P[j, m] * p
                        p *= u
                    acc += k[j, i] * q
                y_out[n_out, i] = y[i] + h * acc
            n_out += 1
        stats[1] += 1
        t = t_new
        _copy(y, ynew)
        if stats[4] < n_log_max:
            step_log[stats[4], 0] = t
            _copy(step_log[stats[4], 1:], y)
            stats[4] += 1
        _copy(f, k[6])
        if hit and t < t_end:  # right of a discontinuity the derivative differs: re-evaluate, no FSAL
            c = rhs(t, y, args, f)
            stats[0] += 1
            if c != 0:
                last_code = c
                status = STATUS_STOPPED
                break
        if hit and i_stop < n_stops and t_target == t_stops[i_stop]:
            i_stop += 1
        factor = 10.0 if err == 0.0 else min(10.0, 0.9 * err**-0.2)
        if rejected:
            factor = min(factor, 1.0)
            rejected = False
        # A step shortened to land on a stop says nothing about the scale: resume from the free step.
        h = min(max(h * factor, h_free) if hit else h * factor, h_max)
    if status == STATUS_RUNNING and not t < t_end:
        status = STATUS_OK
    th[_TH_T] = t
    th[_TH_H] = h
    ic[_IC_N_OUT] = n_out
    ic[_IC_I_STOP] = i_stop
    ic[_IC_ATTEMPTS] = attempts
    ic[_IC_REJECTED] = 1 if rejected else 0
    ic[_IC_CODE] = last_code
    ic[_IC_STATUS] = status
    return status
