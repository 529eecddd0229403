"""What both compiled kernels share besides the controller block and the packed signals
(:mod:`blfrun.packed_signals`): the binding of :func:`blfrun.integrate.dopri5` to a compiled right-hand side,
and the list of source files their machine code is compiled from.

The controller block itself — (12), (13), (16)–(17), (20)–(22), (24), (30)–(33) — is :mod:`blfrun.controller`
(with :mod:`blfrun.reference` and :mod:`blfrun.barriers`); the domain order is :mod:`blfrun.domain`. A kernel
is a plant block (the two-link's closed form in :mod:`blfrun.engines.twolink`, the serial chain of
:mod:`blfrun.chain_dynamics` in :mod:`blfrun.engines.chain`) composed with those functions.
"""

from __future__ import annotations

import inspect
from pathlib import Path

import numpy as np
from numba import njit

from blfrun import barriers, controller, domain, integrate, packed_signals, reference
from blfrun.jitcache import recompile

__all__ = ["bind_rhs", "axpy", "copy", "rms_scaled", "KERNEL_SOURCES"]

#: the source files compiled into every kernel (numba's cache sees only the kernel's own file)
KERNEL_SOURCES = [Path(__file__), *(Path(m.__file__) for m in (reference, barriers, controller, domain, integrate,
                                                                packed_signals))]


def bind_rhs(func, name: str, rhs, **overrides):
    """``func`` (a function whose first parameter is ``rhs``) with that parameter bound to a global ``rhs``.

    Numba cannot cache a function that receives a jitted function as a value (the dispatcher becomes a
    "dynamic global"), but it caches one that calls a jitted global. So the very source of ``func`` is
    compiled again with its first parameter removed and ``rhs`` resolved in its globals; the code keeps
    ``func``'s file name and line numbers, so numba's cache of it is keyed on (and invalidated with) that file.
    ``overrides`` replace further globals of ``func`` (compiled equivalents of its helpers).
    """
    src = inspect.getsource(func)
    head = f"def {func.__name__}(rhs, "
    if not src.startswith(head):
        raise RuntimeError(f"cannot specialise {func.__name__}: its first parameter must be `rhs`")
    return recompile(func, name, src.replace(head, f"def {name}(", 1), rhs=rhs, **overrides)


# axpy and copy are left to LLVM's inliner: numba's own inlining (inline="always") of their ~12 uses in dopri5
# cost 0.75 s of every first compile, for no measurable speed
@njit(cache=True, fastmath=False)
def axpy(y, a, x):
    """y += a·x as a loop (blfrun.integrate._axpy without numba's temporary for a·x)."""
    for i in range(y.shape[0]):
        y[i] += a * x[i]


@njit(cache=True, fastmath=False)
def copy(y, x):
    """y[:] = x as a loop (blfrun.integrate._copy without numba's shape-check error path)."""
    for i in range(y.shape[0]):
        y[i] = x[i]


@njit(cache=True, fastmath=False)
def rms_scaled(v, y, rtol, atol):
    """blfrun.integrate._rms_scaled as a loop (the initial step's scale; in order, as numba's mean sums)."""
    acc = 0.0
    for i in range(v.shape[0]):
        r = v[i] / (atol + rtol * abs(y[i]))
        acc += r * r
    return np.sqrt(acc / v.shape[0])
