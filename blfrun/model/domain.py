"""Domain codes of the closed loop, in one place for every engine.

The right-hand side of every engine returns 0 inside the domain of the closed loop, else the code of the first
violation, tested in this order (the order is part of the contract: the compiled kernels and the numpy loop
test in the same order, so they stop with the same code):

1. non-finite position, error or joint velocity → :data:`CODE_NONFINITE`
2. barrier (|ξ_i| ≥ 1 or a non-positive limit, unless there is no barrier) → ``CODE_BARRIER + i``
3. box (|x_i| ≥ k_c,i) → ``CODE_BOX + i``
4. resolution (time-varying barrier: min(k_a, k_b) below what double precision resolves) → ``CODE_RESOLUTION + i``
5. non-finite derivative or V_2 → :data:`CODE_NONFINITE`

i is the 0-based task axis. Tests 1–4 need no dynamics (compiled kernels return before evaluating them);
:func:`first_violation` applies them in this order and is the one implementation of it, called by the numpy
loop and by both compiled kernels.
"""

from __future__ import annotations

from numba import njit

from blfrun.core.statuses import RunStatus
from blfrun.runtime.jitcache import BLOCK_JIT

__all__ = ["DOMAIN_OK", "CODE_BARRIER", "CODE_BOX", "CODE_RESOLUTION", "CODE_NONFINITE", "describe_code",
           "violation_text", "first_violation"]  # fmt: skip

DOMAIN_OK = 0
CODE_BARRIER = 1  # 1 + i: |ξ_i| ≥ 1 or a non-positive barrier limit
CODE_BOX = 100  # 100 + i: |x_i| ≥ k_c,i
CODE_RESOLUTION = 200  # 200 + i: a barrier limit below what double precision resolves
CODE_NONFINITE = 300


def describe_code(code: int) -> tuple[RunStatus, int | None]:
    """Map a domain code to (run status, 0-based coordinate or None)."""
    if CODE_BARRIER <= code < CODE_BOX:
        return RunStatus.BARRIER_CROSSED, code - CODE_BARRIER
    if CODE_BOX <= code < CODE_RESOLUTION:
        return RunStatus.BARRIER_CROSSED, code - CODE_BOX
    if CODE_RESOLUTION <= code < CODE_NONFINITE:
        return RunStatus.PRECISION_LOST, code - CODE_RESOLUTION
    return RunStatus.NON_FINITE, None


def violation_text(code: int) -> str:
    """What a domain code says, in words (for a message)."""
    status, i = describe_code(code)
    if status == RunStatus.BARRIER_CROSSED and code >= CODE_BOX:
        return f"the end effector is outside the box on axis {i + 1}"
    if status == RunStatus.BARRIER_CROSSED:
        return f"the error z_{i + 1} is at its barrier (|ξ_{i + 1}| ≥ 1 or a barrier limit ≤ 0)"
    if status == RunStatus.PRECISION_LOST:
        return f"a barrier limit on axis {i + 1} is below what double precision resolves"
    return "a value is not finite"


@njit(**BLOCK_JIT, inline="always")
def first_violation(finite, crossed, outside, unresolved):
    """The code of the first violation among tests 1–4, or :data:`DOMAIN_OK`.

    Parameters
    ----------
    finite : bool
        Position, error and joint velocity are finite on every axis.
    crossed, outside, unresolved : ndarray of bool (n,)
        Per axis: the barrier is violated (:func:`blfrun.model.blocks.barriers.terms`), |x_i| ≥ k_c,i, a moving limit
        fell
        below the resolution.
    """
    if not finite:
        return CODE_NONFINITE
    for i in range(crossed.shape[0]):
        if crossed[i]:
            return CODE_BARRIER + i
    for i in range(outside.shape[0]):
        if outside[i]:
            return CODE_BOX + i
    for i in range(unresolved.shape[0]):
        if unresolved[i]:
            return CODE_RESOLUTION + i
    return DOMAIN_OK
