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

The function is written in the subset of Python that numba compiles: the compiled kernels
(:mod:`blfrun.engines.twolink`, :mod:`blfrun.engines.chain`) jit-compile this very function with a compiled
right-hand side, and the reference engine calls it as plain Python with a numpy right-hand side.
"""

from __future__ import annotations

import numpy as np

__all__ = ["dopri5", "STATUS_OK", "STATUS_MAX_STEPS", "STATUS_STEP_UNDERFLOW", "STATUS_STOPPED"]

STATUS_OK = 0
STATUS_STOPPED = 1  # the right-hand side reported a domain violation that step refinement could not avoid
STATUS_MAX_STEPS = 2
STATUS_STEP_UNDERFLOW = 3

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
    (:func:`blfrun.engines.compiled_loop.rms_scaled`: numba compiles an array expression into a kernel of its own,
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
    N = y0.shape[0]
    K = t_out.shape[0]
    y_out = np.zeros((K, N))
    stats = np.zeros(5, dtype=np.int64)
    n_log_max = step_log.shape[0]
    t = t_out[0]
    t_end = t_out[K - 1]
    y = y0.copy()
    _copy(y_out[0], y)
    n_out = 1
    k = np.zeros((7, N))
    ynew = np.zeros(N)
    ystage = np.zeros(N)
    f = np.zeros(N)
    code = rhs(t, y, args, f)
    stats[0] += 1
    if code != 0:
        return y_out, n_out, STATUS_STOPPED, code, t, y, stats, 0.0
    last_code = 0
    h_min_abs = 1e-13
    # Initial step from the derivative scale (Hairer's first guess, without the second evaluation).
    if h0 <= 0.0:
        d0 = _rms_scaled(y, y, rtol, atol)
        d1 = _rms_scaled(f, y, rtol, atol)
        h = 1e-6 if (d0 < 1e-5 or d1 < 1e-5) else 0.01 * d0 / d1
    else:
        h = h0
    h = min(h, h_max)
    i_stop = 0
    n_stops = t_stops.shape[0]
    while i_stop < n_stops and t_stops[i_stop] <= t:
        i_stop += 1
    attempts = 0
    rejected = False  # the last attempt was rejected: the next accepted step may not grow (Hairer & Wanner)
    while t < t_end:
        if attempts >= max_steps:
            return y_out, n_out, STATUS_MAX_STEPS, last_code, t, y, stats, h
        attempts += 1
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
                return y_out, n_out, STATUS_STOPPED, last_code, t, y, stats, h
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
                return y_out, n_out, STATUS_STEP_UNDERFLOW, last_code, t, y, stats, h
            h = max(h * max(0.2, 0.9 * err**-0.2), h_floor)
            rejected = True
            continue
        # Accepted: dense output for the samples in (t, t + h].
        t_new = t_target if hit else t + h
        while n_out < K and t_out[n_out] <= t_new:
            th = (t_out[n_out] - t) / h
            for i in range(N):
                acc = 0.0
                for j in range(7):
                    q = 0.0
                    p = th
                    for m in range(4):
                        q += _P[j, m] * p
                        p *= th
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
                return y_out, n_out, STATUS_STOPPED, c, t, y, stats, h
        if hit and i_stop < n_stops and t_target == t_stops[i_stop]:
            i_stop += 1
        factor = 10.0 if err == 0.0 else min(10.0, 0.9 * err**-0.2)
        if rejected:
            factor = min(factor, 1.0)
            rejected = False
        # A step shortened to land on a stop says nothing about the scale: resume from the free step.
        h = min(max(h * factor, h_free) if hit else h * factor, h_max)
    return y_out, n_out, STATUS_OK, last_code, t, y, stats, h
