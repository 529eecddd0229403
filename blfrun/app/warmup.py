"""Compiling ahead: on a first use, a detached process compiles the theory's batch functions into numba's cache
while the command compiles the closed loop's kernels on the other core.

Process machinery only (a double fork, signals held across it, the grandchild cut off from the terminal and the
command's files); what is compiled is the theory's (:mod:`blfrun.analysis.theory` calls the same functions with the same
argument types). Nothing happens at import.
"""

from __future__ import annotations

import os
import threading
from typing import Any

import numpy as np

from blfrun.core.modes import BarrierMode, SaturationMode
from blfrun.model.blocks.admittance import shape_reference
from blfrun.model.blocks.barriers import Barrier, barrier_limits, barrier_terms
from blfrun.runtime import interrupts

__all__ = ["compile_ahead"]


def _batch_functions() -> tuple[Any, ...]:
    from blfrun.model.blocks.admittance import _saturate_batch
    from blfrun.model.blocks.barriers import _limits_batch, _terms_batch

    return _saturate_batch, _limits_batch, _terms_batch


def _compile_batch_functions() -> None:
    """Call the theory's compiled batch functions once on a tiny sample, as
    :func:`blfrun.analysis.theory.feasible_fraction`
    and :func:`blfrun.analysis.theory.reference_envelope` call them (the same argument types, read-only flags included:
    the
    same cache entries)."""
    x = np.zeros((1, 2))
    k = np.full(2, 0.2)
    ref = shape_reference(x, x, x, k, 0.9, str(SaturationMode.SOFT))
    barrier = Barrier.of(BarrierMode.TIME_VARYING)
    lim = barrier_limits(ref, barrier, k)
    z = np.zeros((2, 2))
    barrier_terms(z, type(lim)(*(np.broadcast_to(a, z.shape) for a in lim)), barrier)


def compile_ahead() -> bool:
    """On a first use, have another process compile the theory's batch functions while this one compiles the
    kernels; True when that process was started.

    The three functions (:func:`blfrun.model.blocks.admittance.shape_reference`'s,
    :func:`blfrun.model.blocks.barriers.barrier_limits`'
    and :func:`~blfrun.model.blocks.barriers.barrier_terms`') cost ~0.6 s of compilation, after the ~6 s of the closed
    loop's
    kernels that a first use compiles on one core, and do not depend on them. When numba's cache lacks any of
    them, a detached process (forked twice: nobody waits for it) compiles them into the cache on the other core;
    the theory then loads them from there (or, if it gets there first, compiles them itself: only time is at
    stake). Nothing happens when they are cached, when this process has other threads (fork beside threads can
    deadlock) or cannot fork.
    """
    try:
        index = [f._cache._cache_file._index_path for f in _batch_functions()]
    except AttributeError:  # not cached functions, or another numba's layout: nothing to gain
        return False
    # (Python threads only: native ones, OpenBLAS's, handle a fork themselves, as the sweep's pool relies on)
    if all(os.path.exists(p) for p in index) or threading.active_count() > 1 or not hasattr(os, "fork"):
        return False
    with interrupts.held() as mask:
        pid = os.fork()
        if pid == 0:  # (the child leaves by os._exit: the block's end is the parent's)
            try:
                interrupts.defaults_in_child(mask)
                if os.fork() == 0:  # the grandchild, adopted by init: compiles, then ends without cleanup
                    try:
                        os.setsid()  # out of the terminal's process group: a Ctrl-C is the command's to handle
                        # hold none of the command's files or pipes (its output, its figure workers' pipes):
                        # whoever waits for their end must not wait for this process
                        null = os.open(os.devnull, os.O_RDWR)
                        for fd in (0, 1, 2):
                            os.dup2(null, fd)
                        os.closerange(3, os.sysconf("SC_OPEN_MAX") if hasattr(os, "sysconf") else 1024)
                        _compile_batch_functions()
                    finally:
                        os._exit(0)
            finally:
                os._exit(0)
        os.waitpid(pid, 0)  # the child ends at once (its child compiles); reaped before a held signal is raised
    return True
