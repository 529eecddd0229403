"""Guaranteed bounds of a signal over a time window: the a-priori suprema the theory's hypotheses take over time.

Assumption 1's k_d = sup |x_d,i|, the per-axis force peaks sup |f_e,i| and the reference's extremes must be *upper
bounds* of a supremum, never the maximum of a sample that may miss the peak. :func:`signal_range` gives, per axis,
a lower bound of inf f_i and an upper bound of sup f_i over [t0, t1] for any :class:`~blfrun.signals.piecewise.Signal`:

* **exact** on every axis that one channel alone drives (constant channels, such as a task-origin shift, are
  folded in), piece by piece: a polynomial piece at its ends and real critical points, a constant plus a
  sinusoid at its ends and the crests inside — plus a rounding allowance of a few ulps;
* **certified** otherwise (sums of sinusoids of different frequencies, several varying channels, a piece mixing a
  polynomial and a sinusoid): a branch and bound on a grid (:func:`certified_range`) whose intervals are bounded
  by the linear interpolation of their ends plus M·w²/8, with M ≥ |f''| from the pieces' coefficients
  (Σ|A ω²| for sinusoids), split until every interval's bound is within ``rtol`` of the best sample.

:func:`certified_range` applies the same branch and bound to any function with a known bound on its second
derivative (the admittance response ζ of (12), which is no piecewise signal).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.polynomial import polynomial as npoly

from blfrun.signals.piecewise import COMPILED_MIN_TIMES, MAX_DEGREE, Channel, Signal

__all__ = ["AxisRange", "Curvature", "signal_range", "certified_range", "signal_derivative_bounds", "DEFAULT_RTOL",
           "scaled_norm"]  # fmt: skip

_EPS = float(np.finfo(float).eps)


def scaled_norm(v: np.ndarray) -> np.ndarray:
    """‖v‖ over the last axis, scaled by its largest entry first: the squares of a force of 1e-160 N are subnormal
    and an unscaled norm loses digits (a pulse's 2‖A‖ came out 1e-5 below its own peak, and build refused it)."""
    v = np.asarray(v, dtype=float)
    m = np.max(np.abs(v), axis=-1, keepdims=True) if v.size else np.zeros((*v.shape[:-1], 1))
    return m[..., 0] * np.linalg.norm(v / np.where(m > 0, m, 1.0), axis=-1)
DEFAULT_RTOL = 1e-10  # the certified bounds are within this fraction of the signal's scale of the true extremum
_GRID = 2049  # initial points of the branch and bound over a window
_MAX_EVALS = 4_000_000  # per axis and side: past it the bound stays rigorous, only less tight
_ROUND_POINTS = 1024  # a round of the branch and bound evaluates up to this many points at once ...
_MAX_PARTS = 16  # ... cutting each interval left into up to this many


@dataclass(frozen=True)
class AxisRange:
    """Per-axis bounds of a signal over a window: lo ≤ inf f_i, hi ≥ sup f_i.

    Attributes
    ----------
    lo, hi : ndarray, shape (n,)
        Guaranteed lower bound of the infimum and upper bound of the supremum of each axis.
    t_lo, t_hi : ndarray, shape (n,)
        Where the extremes are reached (the critical point, or the best sample of a certified bound).
    exact : ndarray of bool, shape (n,)
        True where the bounds are the analytic extrema (plus rounding), False where certified numerically.
    best_lo, best_hi : ndarray, shape (n,)
        The attained extremes (the value at ``t_lo``, ``t_hi``): hi − best_hi is what the bound adds.
    evaluations : int
        Points evaluated by the certified bounds (0 when every axis is exact).
    """

    lo: np.ndarray
    hi: np.ndarray
    t_lo: np.ndarray
    t_hi: np.ndarray
    exact: np.ndarray
    best_lo: np.ndarray
    best_hi: np.ndarray
    evaluations: int = 0

    def abs_max(self) -> np.ndarray:
        """Upper bound of sup |f_i| per axis."""
        return np.maximum(np.abs(self.lo), np.abs(self.hi))

    def t_abs_max(self) -> np.ndarray:
        """Where |f_i| reaches its bound, per axis."""
        return np.where(np.abs(self.hi) >= np.abs(self.lo), self.t_hi, self.t_lo)

    def method(self, i: int) -> str:
        """How axis ``i``'s bound of |f_i| was obtained, in words (for a check's detail)."""
        if self.exact[i]:
            return "exact extremum of the analytic pieces"
        upper = abs(self.hi[i]) >= abs(self.lo[i])
        best = abs(self.best_hi[i] if upper else self.best_lo[i])
        bound = abs(self.hi[i] if upper else self.lo[i])
        return (f"certified: best of {self.evaluations} samples {best:.10g} + interpolation bound "
                f"= {bound:.10g}")  # fmt: skip


# --- piece extrema ------------------------------------------------------------------------------------------


def _sin_extremes(A: float, w: float, ph: float, tau0: float, tau1: float) -> tuple[float, float, float, float]:
    """(min, τ_min, max, τ_max) of A sin(wτ + ph) over [tau0, tau1] (tau1 may be +inf), exact up to rounding."""
    full = not math.isfinite(tau1) or abs(w) * (tau1 - tau0) >= 2.0 * math.pi
    ends = [(A * math.sin(w * tau0 + ph), tau0)]
    if math.isfinite(tau1):
        ends.append((A * math.sin(w * tau1 + ph), tau1))
    u0, u1 = sorted((w * tau0 + ph, w * tau1 + ph)) if math.isfinite(tau1) else (w * tau0 + ph, math.inf)
    crests = []  # (value, τ) at u = π/2 + kπ inside, where sin u = ±1 exactly
    if full:
        k0 = math.ceil((u0 - math.pi / 2) / math.pi)
        ks = (k0, k0 + 1)
    else:
        ks = range(math.ceil((u0 - math.pi / 2) / math.pi), math.floor((u1 - math.pi / 2) / math.pi) + 1)
    for k in ks:
        u = math.pi / 2 + k * math.pi
        crests.append((A * (-1.0 if k % 2 else 1.0), (u - ph) / w))
    cand = ends + crests
    lo = min(cand)
    hi = max(cand)
    return lo[0], lo[1], hi[0], hi[1]


def _poly_extremes(coef: np.ndarray, tau0: float, tau1: float) -> tuple[float, float, float, float]:
    """(min, τ_min, max, τ_max) of Σ coef[d] τ^d over [tau0, tau1] from its ends and real critical points."""
    coef = np.trim_zeros(np.asarray(coef, dtype=float), "b")
    if coef.size <= 1:
        v = float(coef[0]) if coef.size else 0.0
        return v, tau0, v, tau0
    if not (math.isfinite(tau0) and math.isfinite(tau1)):
        return -math.inf, tau0, math.inf, tau0  # a non-constant polynomial on an unbounded piece
    cand = [tau0, tau1]
    deriv = np.trim_zeros(npoly.polyder(coef), "b")
    if deriv.size > 1:
        # spurious (complex) roots only add evaluation points inside the piece, which cannot overstate the extremes
        cand.extend(float(np.clip(r.real, tau0, tau1)) for r in npoly.polyroots(deriv))
    cand_a = np.asarray(cand)
    vals = npoly.polyval(cand_a, coef)
    i, j = int(np.argmin(vals)), int(np.argmax(vals))
    return float(vals[i]), float(cand_a[i]), float(vals[j]), float(cand_a[j])


def _cubic_extremes(coef: np.ndarray, tau0: np.ndarray, tau1: np.ndarray) -> tuple[np.ndarray, ...]:
    """:func:`_poly_extremes` for many pieces of degree ≤ 3 at once (coef (K, 4), finite [tau0, tau1]), with the
    rounding allowance of :func:`_poly_rounding` already applied: (lo, τ_lo, hi, τ_hi), each (K,)."""
    c1, c2, c3 = coef[:, 1], coef[:, 2], coef[:, 3]
    qa, qb, qc = 3.0 * c3, 2.0 * c2, c1  # p' = qa τ² + qb τ + qc
    with np.errstate(all="ignore"):
        disc = qb * qb - 4.0 * qa * qc
        sq = np.sqrt(np.maximum(disc, 0.0))
        q = -0.5 * (qb + np.where(qb >= 0.0, sq, -sq))
        r1 = np.where(qa != 0.0, q / qa, -qc / qb)  # a linear p' has its one root here
        r2 = np.where(q != 0.0, qc / q, np.nan)
        vertex = -qb / (2.0 * qa)  # extra points inside the piece cannot overstate the extremes
    cand = np.stack([tau0, tau1, r1, r2, vertex], axis=1)  # (K, 5)
    cand = np.where(np.isfinite(cand), np.clip(cand, tau0[:, None], tau1[:, None]), tau0[:, None])
    vals = ((c3[:, None] * cand + c2[:, None]) * cand + c1[:, None]) * cand + coef[:, :1]
    R = np.maximum(np.abs(tau0), np.abs(tau1))
    rnd = 8.0 * (MAX_DEGREE + 1) * _EPS * np.sum(np.abs(coef) * R[:, None] ** np.arange(4), axis=1)
    rnd = np.where(np.any(coef[:, 1:] != 0.0, axis=1), rnd, 0.0)
    i, j = np.argmin(vals, axis=1), np.argmax(vals, axis=1)
    rows = np.arange(len(vals))
    return vals[rows, i] - rnd, cand[rows, i], vals[rows, j] + rnd, cand[rows, j]


def _poly_rounding(coef: np.ndarray, tau0: float, tau1: float) -> float:
    """Allowance for the rounding of a polynomial's evaluation (and of its critical points) on [tau0, tau1]."""
    tmax = max(abs(tau0), abs(tau1)) if math.isfinite(tau1) else abs(tau0)
    return 8.0 * (MAX_DEGREE + 1) * _EPS * float(np.sum(np.abs(coef) * tmax ** np.arange(coef.size)))


def _stacked(channels: tuple[Channel, ...] | list[Channel], t0: float, t1: float) -> list[tuple[np.ndarray, ...]]:
    """The channels that share their piece edges stacked, restricted to the pieces that meet [t0, t1] (t1 finite):
    per group (edges (P − 1,), live (P,) bool, R (S, L), poly (S, L, n, D + 1), sin (S, L, n, 3)) with L the live
    pieces and R = max(|τ0|, |τ1|) their largest local time — one array operation for a sum of many terms."""
    by_edges: dict[bytes, list[Channel]] = {}
    for c in channels:
        by_edges.setdefault(c.edges.tobytes(), []).append(c)
    out = []
    for cs in by_edges.values():
        edges = cs[0].edges
        lo = np.concatenate([[-math.inf], edges])
        hi = np.concatenate([edges, [math.inf]])
        live = (hi > t0) & (lo <= t1)
        origin = np.stack([c.origin[live] for c in cs])  # (S, L)
        R = np.maximum(np.abs(np.maximum(lo[live], t0) - origin), np.abs(np.minimum(hi[live], t1) - origin))
        out.append((edges, live, R, np.stack([c.poly[live] for c in cs]), np.stack([c.sin[live] for c in cs])))
    return out


def _stack_derivative_bounds(R: np.ndarray, poly: np.ndarray, sin: np.ndarray) -> tuple[np.ndarray, ...]:
    """Per source and live piece (arrays of :func:`_stacked`): bounds of |f|, |f'|, |f''| and |poly''|, |A|, |A ω²|,
    each (S, L, n)."""
    R = R[..., None, None]
    d = np.arange(MAX_DEGREE + 1)
    c = np.abs(poly)
    A = np.abs(sin[..., 0])
    w = np.abs(sin[..., 1])
    with np.errstate(invalid="ignore", over="ignore"):
        v = np.sum(c * R**d, axis=-1)
        d1 = np.sum(c[..., 1:] * d[1:] * R ** (d[1:] - 1), axis=-1)
        poly2 = np.sum(c[..., 2:] * d[2:] * (d[2:] - 1) * R ** (d[2:] - 2), axis=-1)
        Aw2 = A * w * w
    return v + A, d1 + A * w, poly2 + Aw2, poly2, A, Aw2


def signal_derivative_bounds(signal: Signal, t0: float, t1: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-axis bounds of |f|, |f'| and |f''| over [t0, t1] (t1 finite), summed over the channels of ``signal``.

    A polynomial piece on local times [τ0, τ1]: Σ d(d−1)…|c_d| R^(d−k) with R = max(|τ0|, |τ1|); a sinusoid: |A|,
    |A ω|, |A ω²|; per channel the largest over its pieces that meet the window. The channels sharing their piece
    edges are bounded in one array operation (a sum of many terms).

    Returns
    -------
    value, rate, curvature : ndarray, shape (n,)
        The bounds of |f|, |f'| and |f''|.
    """
    out = [np.zeros(signal.n) for _ in range(3)]
    for _, _, R, poly, sin in _stacked(signal.channels, t0, t1):
        for acc, x in zip(out, _stack_derivative_bounds(R, poly, sin)[:3], strict=True):
            acc += np.max(x, axis=1, initial=0.0).sum(axis=0)
    return out[0], out[1], out[2]


_FEW_SOURCES = 8  # up to this many sources in a group, Curvature.slack sums them directly


@dataclass(frozen=True)
class Curvature:
    """What linear interpolation between the ends of an interval may miss, per axis and where the interval lies.

    f = g + Σ_k r_k with |g''| ≤ M and sinusoids r_k of amplitude A_k and frequency ω_k, per piece of each source:
    on an interval of width w inside one piece of every source, |f − interp f| ≤ Σ (M w²/8 + min(A_k ω_k² w²/8,
    2A_k)) — each sinusoid counts as smooth or, where it is too fast for the interval, as a bounded wiggle
    (|r − interp r| ≤ 2A). A force at 1e12 rad/s thus costs nothing, nor does a piece held constant.

    ``groups``: sources sharing their piece edges, each (edges (P − 1,), M, A, Aω²) with arrays (S, P, n).
    """

    n: int
    groups: tuple[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray], ...] = ()

    @functools.cached_property
    def _sorted(self) -> tuple[tuple[np.ndarray, ...] | None, ...]:
        """Per group of many sources: (ΣM, thresholds, prefix Σ2A, suffix ΣAω²), the sources of each piece and
        axis sorted by the threshold 2A/(Aω²) = 2/ω² of w²/8 past which a sinusoid counts as a wiggle (there
        A ω² w²/8 ≥ 2A): the sum of the min() of :meth:`slack` is then a prefix of 2A plus a suffix of Aω² w²/8,
        the split found by bisection (a sum of 1000 sinusoids costs ~log₂ 1000 lookups an interval, not 1000).
        The other groups: None. Cached on this frozen object, made once per bound."""
        out = []
        for _, M, A, Aw2 in self.groups:
            if M.shape[0] <= _FEW_SOURCES:
                out.append(None)
                continue
            with np.errstate(divide="ignore", invalid="ignore"):
                theta = np.where(Aw2 > 0.0, 2.0 * A / Aw2, math.inf)
            order = np.argsort(theta, axis=0, kind="stable")
            two_a = np.take_along_axis(2.0 * A, order, axis=0)
            aw2 = np.take_along_axis(Aw2, order, axis=0)
            z = np.zeros((1, *M.shape[1:]))
            prefix = np.concatenate([z, np.cumsum(two_a, axis=0)])  # (S + 1, P, n): Σ of the first j
            suffix = np.concatenate([np.cumsum(aw2[::-1], axis=0)[::-1], z])  # Σ from j on
            out.append((M.sum(axis=0), np.take_along_axis(theta, order, axis=0), prefix, suffix))
        return tuple(out)

    def slack(self, a: np.ndarray, w: np.ndarray, i: int) -> np.ndarray:
        """The bound of |f_i − interp f_i| on the intervals [a, a + w] (each inside one piece of every source)."""
        w2 = np.asarray(w, dtype=float) ** 2 / 8.0
        out = np.zeros_like(w2)
        for (edges, M, A, Aw2), fast in zip(self.groups, self._sorted, strict=True):
            k = np.searchsorted(edges, a, side="right")
            if fast is None:
                m, amp, aw2 = M[:, k, i], A[:, k, i], Aw2[:, k, i]  # (S, W)
                out += np.sum(m * w2 + np.minimum(aw2 * w2, 2.0 * amp), axis=0)
                continue
            m_sum, theta, prefix, suffix = fast
            S = theta.shape[0]
            lo, hi = np.zeros(w2.shape, dtype=np.intp), np.full(w2.shape, S, dtype=np.intp)
            while np.any(lo < hi):  # lo = the number of sources whose threshold is ≤ w²/8 (wiggles at this width)
                mid = (lo + hi) // 2
                go = lo < hi
                below = theta[np.minimum(mid, S - 1), k, i] <= w2
                lo = np.where(go & below, mid + 1, lo)
                hi = np.where(go & ~below, mid, hi)
            out += m_sum[k, i] * w2 + prefix[lo, k, i] + suffix[lo, k, i] * w2
        return out

    def __add__(self, other: Curvature) -> Curvature:
        return Curvature(self.n, self.groups + other.groups)

    @classmethod
    def smooth(cls, M: np.ndarray, edges: np.ndarray | None = None) -> Curvature:
        """|f''| ≤ M: (n,) everywhere, or (P, n) per piece between ``edges`` (P − 1,)."""
        M = np.atleast_2d(np.asarray(M, dtype=float))
        e = np.zeros(0) if edges is None else np.asarray(edges, dtype=float)
        z = np.zeros_like(M)[None]
        return cls(M.shape[1], ((e, M[None], z, z),))

    @classmethod
    def of(cls, signal: Signal, t0: float, t1: float) -> Curvature:
        """From the pieces of every channel of ``signal`` that meet [t0, t1] (t1 finite); channels with the same
        piece edges form one group (a sum of many windowed terms costs one lookup). A piece outside the window
        counts nothing."""
        groups = []
        for edges, live, R, poly, sin in _stacked(signal.channels, t0, t1):
            S, n = poly.shape[0], signal.n
            full = [np.zeros((S, live.size, n)) for _ in range(3)]
            for arr, x in zip(full, _stack_derivative_bounds(R, poly, sin)[3:], strict=True):
                arr[:, live] = x
            groups.append((edges, *full))
        return cls(signal.n, tuple(groups))


# --- certified bounds ---------------------------------------------------------------------------------------


def _first_grid(t0: float, t1: float, breaks: np.ndarray | None, grid: int) -> tuple[np.ndarray, np.ndarray]:
    """The first grid of :func:`certified_range`: ``grid`` uniform points, every break and the float just below it,
    and the flags of the intervals [below, break] (a jump: bounded with |f'| ≤ L over one ulp)."""
    brk = np.zeros(0) if breaks is None else np.asarray(breaks, dtype=float)
    brk = brk[(brk > t0) & (brk <= t1)]
    times = np.unique(np.concatenate([np.linspace(t0, t1, max(int(grid), 2)), brk, np.nextafter(brk, -np.inf)]))
    times = times[(times >= t0) & (times <= t1)]
    jump_at = np.zeros(times.size, dtype=bool)  # interval [times[j], times[j+1]] spans a break
    if brk.size:
        jump_at[:-1] = np.isin(times[1:], brk) & (np.nextafter(times[1:], -np.inf) == times[:-1])
    return times, jump_at


def certified_range(
    fun: Callable[[np.ndarray], np.ndarray],
    n: int,
    t0: float,
    t1: float,
    curvature: Curvature | tuple[Curvature, ...],
    L: np.ndarray | None = None,
    breaks: np.ndarray | None = None,
    rtol: float = DEFAULT_RTOL,
    rounding: np.ndarray | None = None,
    grid: int = _GRID,
    atol: float = 0.0,
) -> AxisRange:
    """Guaranteed bounds of inf and sup over [t0, t1] of every column of ``fun(t) -> (len(t), n)``.

    ``fun`` is right-continuous at each break and smooth between them: C¹ with |f_i'| ≤ ``L``, and on an interval
    [a, a + w] inside one piece, |f_i − interp f_i| ≤ ``curvature.slack(a, w, i)`` (:class:`Curvature`; a tuple
    gives the columns' curvatures in turn, over n/len columns each); a break's left limit is taken at the float
    just below it (within L·ulp). A branch and bound, on every column and both sides at once (one evaluation of
    ``fun`` per round): each interval [a, b] of the first grid (``grid`` points, the breaks) is bounded by
    max(f(a), f(b)) + slack, and cut (in two, or in up to 16 once few are left) while that exceeds the best sample
    by more than tol = ``atol`` + ``rtol`` · (the column's largest |f| on the first grid) — until none does, or
    :data:`_MAX_EVALS` points were evaluated (the bounds stay rigorous, only less tight). So sup f_i ≤ hi_i ≤
    sup f_i + tol + ``rounding``_i (the absolute allowance for the rounding of ``fun``), and likewise for the
    infimum.
    """
    curvs = curvature if isinstance(curvature, tuple) else (curvature,)
    per = curvs[0].n

    def slack(a: np.ndarray, w: np.ndarray, col: int) -> np.ndarray:
        return curvs[col // per].slack(a, w, col % per)

    L = np.zeros(n) if L is None else np.broadcast_to(np.asarray(L, dtype=float), (n,))
    rnd = np.zeros(n) if rounding is None else np.broadcast_to(np.asarray(rounding, dtype=float), (n,))
    times, jump_at = _first_grid(t0, t1, breaks, grid)
    vals = np.asarray(fun(times), dtype=float).reshape(times.size, n)
    evals = times.size
    C = 2 * n  # column c of the search: axis c % n, side +1 (sup) for c < n, −1 (inf) for c ≥ n
    sign = np.repeat([1.0, -1.0], n)
    axis = np.tile(np.arange(n), 2)
    sv = vals[:, axis] * sign  # (N, C)
    finite = np.all(np.isfinite(sv), axis=0)
    j = np.argmax(np.where(np.isfinite(sv), sv, -np.inf), axis=0)
    best, t_best = sv[j, np.arange(C)], times[j]
    tol = atol + rtol * np.max(np.where(np.isfinite(sv), np.abs(sv), 0.0), axis=0)
    done = np.where(finite, -np.inf, np.inf)
    N = times.size - 1
    cols = np.repeat(np.flatnonzero(finite), N)
    a, b = np.tile(times[:-1], finite.sum()), np.tile(times[1:], finite.sum())
    fa = sv[:-1][:, finite].T.reshape(-1)
    fb = sv[1:][:, finite].T.reshape(-1)
    jump = np.tile(jump_at[:-1], finite.sum())
    min_w = 4.0 * _EPS * max(abs(t0), abs(t1), 1.0)
    while a.size:
        w = b - a
        gap = np.empty_like(w)
        ax = axis[cols]
        for i in np.unique(ax):  # the sup and inf of an axis share their slack: one call for both
            k = ax == i
            gap[k] = np.where(jump[k], L[i] * w[k], slack(a[k], w[k], int(i)))
        ub = np.maximum(fa, fb) + gap
        split = (ub > best[cols] + tol[cols]) & ~jump & (w > min_w)
        np.maximum.at(done, cols[~split], ub[~split])
        if not split.any():
            break
        a, b, fa, fb, cols, ub = a[split], b[split], fa[split], fb[split], cols[split], ub[split]
        # few intervals left (near the extremes): cut each into up to 16, not 2 — a round costs the same for 14
        # points or 1000, and each one cuts the slack (∝ w²) by K², not 4 (the paper's envelope: 14 rounds → 5)
        K = int(np.clip(_ROUND_POINTS // a.size, 2, _MAX_PARTS))
        if evals + a.size * (K - 1) > _MAX_EVALS:
            K = 2
        if evals + a.size > _MAX_EVALS:
            np.maximum.at(done, cols, ub)
            break
        frac = np.arange(1, K) / K
        m = np.clip(a[:, None] + (b - a)[:, None] * frac, a[:, None], b[:, None])  # (S, K − 1), inside [a, b]
        mc = np.repeat(cols, K - 1)
        fm = np.asarray(fun(m.reshape(-1)), dtype=float).reshape(m.size, n)[np.arange(m.size), axis[mc]] * sign[mc]
        evals += m.size
        bad = ~np.isfinite(fm)
        if bad.any():  # a column that turns non-finite has no bound
            np.maximum.at(done, mc[bad], np.inf)
            keep = ~np.isin(cols, mc[bad])
            a, b, fa, fb, cols, m = (x[keep] for x in (a, b, fa, fb, cols, m))
            fm = fm.reshape(-1, K - 1)[keep].reshape(-1)
            mc = np.repeat(cols, K - 1)
        order = np.lexsort((-fm, mc))  # per column, its largest new sample first
        first = order[np.r_[True, mc[order][1:] != mc[order][:-1]]] if order.size else order
        mf = m.reshape(-1)
        better = fm[first] > best[mc[first]]
        best[mc[first][better]], t_best[mc[first][better]] = fm[first][better], mf[first][better]
        pts = np.concatenate([a[:, None], m, b[:, None]], axis=1)  # (S, K + 1): each interval's K parts
        val = np.concatenate([fa[:, None], fm.reshape(-1, K - 1), fb[:, None]], axis=1)
        a, b = pts[:, :-1].reshape(-1), pts[:, 1:].reshape(-1)
        fa, fb = val[:, :-1].reshape(-1), val[:, 1:].reshape(-1)
        cols = np.repeat(cols, K)
        jump = np.zeros(a.size, dtype=bool)
    bound = np.maximum(done, best) + np.tile(rnd, 2)
    return AxisRange(lo=-bound[n:], hi=bound[:n], t_lo=t_best[n:], t_hi=t_best[:n], exact=np.zeros(n, dtype=bool),
                     best_lo=-best[n:], best_hi=best[:n], evaluations=int(evals))  # fmt: skip


# --- signals ------------------------------------------------------------------------------------------------


def _is_constant(c: Channel) -> bool:
    # A and ω tested apart: their product underflows to 0 for a subnormal A, and the sinusoid is not constant
    return len(c.origin) == 1 and not np.any(c.poly[0, :, 1:]) and not np.any((c.sin[0, :, 0] != 0)
                                                                              & (c.sin[0, :, 1] != 0))


def _batched(signal: Signal) -> Callable[[np.ndarray], np.ndarray]:
    """``signal.value`` with the last rounds of a branch and bound (a few intervals left) padded to the compiled
    evaluator's batch size: numpy's evaluation loops over the channels, 10× slower for a sum of many terms."""

    def value(t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        if 0 < t.size < COMPILED_MIN_TIMES:
            return signal.value(np.resize(t, COMPILED_MIN_TIMES))[: t.size]
        return signal.value(t)

    return value


def signal_range(signal: Signal, t0: float, t1: float, rtol: float = DEFAULT_RTOL) -> AxisRange:
    """Per-axis guaranteed bounds lo ≤ inf f_i and hi ≥ sup f_i of ``signal`` over [t0, t1] (t1 may be +inf).

    Exact (analytic extrema plus a few ulps) on each axis that one varying channel drives, piece by piece, when
    its pieces are a polynomial or a constant plus a sinusoid; certified by :func:`certified_range` (within ``rtol``
    of the signal's scale) otherwise. A certified bound needs a finite window.
    """
    n = signal.n
    const = [c for c in signal.channels if _is_constant(c)]
    varying = [c for c in signal.channels if not _is_constant(c)]
    offset = np.zeros(n)
    for c in const:
        offset += c.poly[0, :, 0] + c.sin[0, :, 0] * np.sin(c.sin[0, :, 2])
    # one constant channel without a sinusoid is exact alone; a sum of several (or A sin φ) is rounded, and so is
    # a constant added to a varying channel (a shifted trajectory): a few ulps of the terms' sizes
    off_mag = sum((np.abs(c.poly[0, :, 0]) + np.abs(c.sin[0, :, 0]) for c in const), np.zeros(n))
    rounded = len(const) > 1 or any(np.any(c.sin[0, :, 0]) for c in const)
    off_round = 4.0 * _EPS * off_mag if rounded else np.zeros(n)
    lo, hi = np.full(n, math.inf), np.full(n, -math.inf)
    t_lo, t_hi = np.full(n, t0), np.full(n, t0)
    exact = np.ones(n, dtype=bool)
    # an axis is analytic when at most one varying channel moves it and each of that channel's pieces is analytic
    drivers = [[c for c in varying if np.any(c.poly[:, i]) or np.any(c.sin[:, i, 0])] for i in range(n)]
    for i in range(n):
        if not drivers[i]:
            lo[i], hi[i] = offset[i] - off_round[i], offset[i] + off_round[i]
            continue
        if len(drivers[i]) > 1:
            exact[i] = False
            continue
        ch = drivers[i][0]
        edge_lo = np.concatenate([[-math.inf], ch.edges])
        edge_hi = np.concatenate([ch.edges, [math.inf]])
        live = np.nonzero((edge_hi > t0) & (edge_lo <= t1))[0]
        # pieces that are polynomials of degree ≤ 3 on a finite span (splines, samples, holds): all at once
        A_live, w_live = ch.sin[live, i, 0], ch.sin[live, i, 1]
        cubic = ((A_live == 0.0) | (w_live == 0.0)) & ~np.any(ch.poly[live, i, 4:], axis=1)
        cubic &= np.isfinite(np.minimum(edge_hi[live], t1))
        if cubic.any():
            kk = live[cubic]
            coef = ch.poly[kk, i, :4].copy()
            coef[:, 0] += offset[i] + ch.sin[kk, i, 0] * np.sin(ch.sin[kk, i, 2])
            tau0 = np.maximum(edge_lo[kk], t0) - ch.origin[kk]
            tau1 = np.minimum(edge_hi[kk], t1) - ch.origin[kk]
            v_lo, s_lo, v_hi, s_hi = _cubic_extremes(coef, tau0, tau1)
            r = off_round[i] + (4.0 * _EPS * (off_mag[i] + np.abs(ch.poly[kk, i, 0])) if off_mag[i] else 0.0)
            v_lo, v_hi = v_lo - r, v_hi + r
            j_lo, j_hi = int(np.argmin(v_lo)), int(np.argmax(v_hi))
            lo[i], t_lo[i] = v_lo[j_lo], s_lo[j_lo] + ch.origin[kk[j_lo]]
            hi[i], t_hi[i] = v_hi[j_hi], s_hi[j_hi] + ch.origin[kk[j_hi]]
        for k in live[~cubic]:
            a, b = max(edge_lo[k], t0), min(edge_hi[k], t1)
            tau0, tau1 = a - ch.origin[k], b - ch.origin[k]
            coef = ch.poly[k, i].copy()
            coef[0] += offset[i]
            A, w, ph = (float(v) for v in ch.sin[k, i])
            if A == 0.0 or w == 0.0:
                coef[0] += A * math.sin(ph)
                p_lo, s_lo, p_hi, s_hi = _poly_extremes(coef, tau0, tau1)
                r = _poly_rounding(coef, tau0, tau1) if np.any(coef[1:]) else 0.0
            elif not np.any(coef[1:]):
                p_lo, s_lo, p_hi, s_hi = _sin_extremes(A, w, ph, tau0, tau1)
                # at a crest the value is ±A exactly (one rounding of the sum); at an end of the piece the
                # argument wτ + φ is rounded too: allow |A| eps (|wτ| + |φ| + 2) there
                tmax = max(abs(tau0), abs(tau1)) if math.isfinite(tau1) else abs(tau0)
                r_end = 4.0 * _EPS * (abs(coef[0]) + abs(A) * (abs(w) * tmax + abs(ph) + 2.0))
                r_crest = 2.0 * _EPS * (abs(coef[0]) + abs(A))
                r_lo = r_crest if p_lo == -abs(A) else r_end
                r_hi = r_crest if p_hi == abs(A) else r_end
                p_lo, p_hi = p_lo + coef[0] - r_lo, p_hi + coef[0] + r_hi
                r = 0.0
            else:
                exact[i] = False  # a polynomial plus a sinusoid on one piece: certified below
                break
            r += off_round[i] + (4.0 * _EPS * (off_mag[i] + abs(ch.poly[k, i, 0])) if off_mag[i] else 0.0)
            if p_lo - r < lo[i]:
                lo[i], t_lo[i] = p_lo - r, s_lo + ch.origin[k]
            if p_hi + r > hi[i]:
                hi[i], t_hi[i] = p_hi + r, s_hi + ch.origin[k]
    best_lo, best_hi = lo.copy(), hi.copy()
    evals = 0
    if not exact.all():
        if not math.isfinite(t1):
            raise ValueError("a certified bound of a signal needs a finite time window")
        V, L, _ = signal_derivative_bounds(signal, t0, t1)
        rounding = (16.0 * (MAX_DEGREE + 1) + len(signal.channels)) * _EPS * V * (1.0 + abs(t1))
        curv = Curvature.of(signal, t0, t1)
        cert = certified_range(_batched(signal), n, t0, t1, curv, L, signal.breakpoints(), rtol, rounding)
        pick = ~exact
        for name, arr in (("lo", lo), ("hi", hi), ("t_lo", t_lo), ("t_hi", t_hi), ("best_lo", best_lo),
                          ("best_hi", best_hi)):  # fmt: skip
            arr[pick] = getattr(cert, name)[pick]
        evals = cert.evaluations
    return AxisRange(lo, hi, t_lo, t_hi, exact, best_lo, best_hi, evals)
