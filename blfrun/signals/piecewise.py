"""Piecewise signals with exact derivatives: the one representation behind trajectories and forces.

A :class:`Signal` is a sum of *channels*. Each channel is piecewise in time; on piece k, with local time
τ = t − origin[k], every axis i holds a polynomial plus one sinusoid::

    f_i(t) = Σ_d poly[k, i, d] τ^d + A sin(ω τ + φ),   (A, ω, φ) = sin[k, i]

Circles, Lissajous curves, minimum-jerk segments, splines, raised-cosine pulses, steps and sampled data all
reduce to this form, so one evaluator (numpy here, compiled in :mod:`blfrun.signals.packed`) serves every profile,
and its first and second time derivatives are exact.
"""

from __future__ import annotations

import functools
import math
from bisect import bisect_right
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

__all__ = ["Channel", "Signal", "ScalarSignal", "MAX_DEGREE"]

MAX_DEGREE = 5  # quintic pieces (minimum-jerk) are the highest order needed
COMPILED_MIN_TIMES = 32  # from this many times on, Signal.evaluate calls the compiled evaluator
# from this many channels on (a long `sum` force), every evaluation is compiled: a Python loop over the channels
# costs ~10 µs each; fewer channels keep the numpy path, so the results of small sums are unchanged bit for bit
COMPILED_MIN_CHANNELS = 32


@dataclass(frozen=True)
class Channel:
    """One piecewise channel.

    Attributes
    ----------
    edges : ndarray, shape (P - 1,)
        Interior piece boundaries, strictly increasing; piece k covers [edges[k-1], edges[k]),
        the first piece extends to −∞ and the last to +∞.
    origin : ndarray, shape (P,)
        Local time origin of each piece.
    poly : ndarray, shape (P, n, MAX_DEGREE + 1)
        Polynomial coefficients in ascending powers of τ.
    sin : ndarray, shape (P, n, 3)
        Amplitude, angular frequency (rad/s) and phase (rad) of the sinusoid of each piece and axis.
    """

    edges: np.ndarray
    origin: np.ndarray
    poly: np.ndarray
    sin: np.ndarray

    def __post_init__(self) -> None:
        P = self.poly.shape[0]
        shapes_ok = self.edges.shape == (P - 1,) and self.origin.shape == (P,)
        if not shapes_ok or self.sin.shape[:2] != self.poly.shape[:2]:
            raise ValueError("inconsistent channel arrays")
        if self.poly.shape[2] != MAX_DEGREE + 1 or self.sin.shape[2] != 3:
            raise ValueError("channel arrays have the wrong trailing size")
        if np.any(np.diff(self.edges) <= 0):
            raise ValueError("channel edges must be strictly increasing")

    @property
    def n(self) -> int:
        """Number of axes."""
        return self.poly.shape[1]

    @staticmethod
    def empty_pieces(n_pieces: int, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Zero ``poly`` and ``sin`` arrays for ``n_pieces`` pieces over ``n`` axes."""
        return np.zeros((n_pieces, n, MAX_DEGREE + 1)), np.zeros((n_pieces, n, 3))

    def evaluate(self, t: np.ndarray) -> np.ndarray:
        """Value and first two derivatives at times ``t``; returns shape (3, *t.shape, n)."""
        t = np.asarray(t, dtype=float)
        k = np.searchsorted(self.edges, t, side="right")
        tau = t - self.origin[k]
        c = self.poly[k]  # (..., n, D+1)
        powers = tau[..., None] ** np.arange(MAX_DEGREE + 1)  # (..., D+1)
        d = np.arange(MAX_DEGREE + 1)
        val = np.einsum("...id,...d->...i", c, powers)
        # d/dτ Σ c_d τ^d = Σ d c_d τ^(d-1)
        d1 = np.einsum("...id,...d->...i", c[..., 1:] * d[1:], powers[..., :-1])
        d2 = np.einsum("...id,...d->...i", c[..., 2:] * (d[2:] * (d[2:] - 1)), powers[..., :-2])
        A, w, ph = (self.sin[k][..., j] for j in range(3))
        arg = w * tau[..., None] + ph
        s, co = np.sin(arg), np.cos(arg)
        val = val + A * s
        d1 = d1 + A * w * co
        d2 = d2 - A * w * w * s
        return np.stack([val, d1, d2])


@dataclass(frozen=True)
class Signal:
    """A sum of channels over ``n`` axes; the zero signal has no channels."""

    n: int
    channels: tuple[Channel, ...] = ()

    def __post_init__(self) -> None:
        if any(c.n != self.n for c in self.channels):
            raise ValueError("all channels of a signal must have the same number of axes")

    def __add__(self, other: Signal) -> Signal:
        return Signal.total(self.n, (self, other))

    @staticmethod
    def total(n: int, signals: Iterable[Signal]) -> Signal:
        """The sum of ``signals`` over ``n`` axes, built once.

        Linear in the number of channels; adding the terms one at a time (``a + b + …``) copies and checks
        every channel at each step, which is quadratic in the number of terms.

        Raises
        ------
        ValueError
            If a signal has another number of axes.
        """
        channels: list[Channel] = []
        for s in signals:
            if s.n != n:
                raise ValueError("cannot add signals over different numbers of axes")
            channels.extend(s.channels)
        return Signal(n, tuple(channels))

    def shifted(self, offset: np.ndarray) -> Signal:
        """The signal plus a constant vector (used to move the task origin)."""
        poly, sin = Channel.empty_pieces(1, self.n)
        poly[0, :, 0] = offset
        return self + Signal(self.n, (Channel(np.zeros(0), np.zeros(1), poly, sin),))

    def evaluate(self, t: np.ndarray | float) -> np.ndarray:
        """Value, first and second derivative at ``t``: shape (3, *t.shape, n).

        Many times, or a signal of many channels, over 2 or 3 axes are evaluated by the compiled evaluator of
        the kernels (:func:`blfrun.signals.packed.signal_batch`, Horner's scheme; the same values to rounding),
        a few times of a few channels here in numpy.
        """
        t = np.asarray(t, dtype=float)
        many = t.size >= COMPILED_MIN_TIMES or len(self.channels) >= COMPILED_MIN_CHANNELS
        if many and 2 <= self.n <= 3 and self.channels:
            from blfrun.signals.packed import signal_batch

            out = np.empty((3, t.size, self.n))
            signal_batch(self._packed, np.ascontiguousarray(t.reshape(-1)), self.n, out)
            return out.reshape(3, *t.shape, self.n)
        out = np.zeros((3, *t.shape, self.n))
        for c in self.channels:
            out += c.evaluate(t)
        return out

    @functools.cached_property
    def _packed(self):  # the SignalPack of this signal alone (cached: a signal is immutable)
        from blfrun.signals.packed import pack_signals

        return pack_signals([self], self.n)

    def value(self, t: np.ndarray | float) -> np.ndarray:
        """Value only, shape (*t.shape, n)."""
        return self.evaluate(t)[0]

    def breakpoints(self) -> np.ndarray:
        """All piece boundaries of all channels, sorted (where derivatives may jump)."""
        if not self.channels:
            return np.zeros(0)
        return np.unique(np.concatenate([c.edges for c in self.channels]))

    def pack(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Flat arrays for the compiled kernel.

        Returns
        -------
        chan_ptr : int64 (C + 1,)
            Piece index range [chan_ptr[c], chan_ptr[c+1]) of channel c.
        edges : float (total pieces,)
            For each piece, its *upper* edge (+inf for the last piece of a channel).
        origin, poly, sin
            Concatenated piece arrays.
        """
        ptr = [0]
        edges, origin, poly, sin = [], [], [], []
        for c in self.channels:
            ptr.append(ptr[-1] + len(c.origin))
            edges.append(np.append(c.edges, np.inf))
            origin.append(c.origin)
            poly.append(c.poly)
            sin.append(c.sin)
        if not self.channels:
            D = MAX_DEGREE + 1
            return (np.zeros(1, np.int64), np.zeros(0), np.zeros(0), np.zeros((0, self.n, D)), np.zeros((0, self.n, 3)))
        return (
            np.asarray(ptr, np.int64),
            np.concatenate(edges),
            np.concatenate(origin),
            np.concatenate(poly),
            np.concatenate(sin),
        )


class ScalarSignal:
    """A :class:`~blfrun.signals.piecewise.Signal` evaluated at one time with plain floats (the single-state fast path).

    Same pieces and formulas as :meth:`Signal.evaluate` (Horner instead of a power table; only the nonzero
    polynomial coefficients and sinusoids), without numpy's per-call overhead on arrays of 2–3 elements.
    """

    def __init__(self, signal: Signal) -> None:
        self.n = signal.n
        self.channels = []
        # a signal of many channels is evaluated compiled (a Python loop over them would cost ~10 µs each)
        self._compiled = signal if len(signal.channels) >= COMPILED_MIN_CHANNELS and 2 <= signal.n <= 3 else None
        if self._compiled is not None:
            return
        for c in signal.channels:
            pieces = []
            for k in range(len(c.origin)):
                axes = []
                for i in range(self.n):
                    nz = np.nonzero(c.poly[k, i])[0]
                    coef = tuple(float(v) for v in c.poly[k, i, : nz[-1] + 1][::-1]) if len(nz) else ()
                    A, w, ph = (float(v) for v in c.sin[k, i])
                    axes.append((coef, A, w, ph))
                pieces.append((float(c.origin[k]), axes))
            self.channels.append((c.edges.tolist(), pieces))

    def evaluate(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Value, first and second derivative at the time ``t``, each (n,)."""
        if self._compiled is not None:
            v, d1, d2 = self._compiled.evaluate(np.array([float(t)]))[:, 0]
            return v, d1, d2
        n = self.n
        v, d1, d2 = [0.0] * n, [0.0] * n, [0.0] * n
        for edges, pieces in self.channels:
            org, axes = pieces[bisect_right(edges, t)]
            tau = t - org
            for i, (coef, A, w, ph) in enumerate(axes):
                p = dp = ddp = 0.0
                for cf in coef:  # highest power first
                    ddp = ddp * tau + 2.0 * dp
                    dp = dp * tau + p
                    p = p * tau + cf
                if A != 0.0:
                    arg = w * tau + ph
                    sn = math.sin(arg)
                    p += A * sn
                    dp += A * w * math.cos(arg)
                    ddp -= A * w * w * sn
                v[i] += p
                d1[i] += dp
                d2[i] += ddp
        return np.array(v), np.array(d1), np.array(d2)
