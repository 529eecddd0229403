"""The engine contract: what every engine takes (a built :class:`~blfrun.model.build.Setup`) and returns.

An engine integrates the closed loop of a set-up and returns a :class:`RawResult` — the states at the output
samples (and at the stop, if early), the logged accepted steps, how the integration ended and its counts.
Everything downstream (signals, metrics, checks, files) is computed from a ``RawResult`` by the same code,
whichever engine produced it. :func:`assemble_result` is the one way to make one from an integrator's buffers.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np

from blfrun.model.departed import HeldInputs

if TYPE_CHECKING:
    from blfrun.model.build import Setup

__all__ = ["STEP_LOG_CAPACITY", "SolverStats", "RawResult", "Engine", "assemble_result"]

STEP_LOG_CAPACITY = 400_000  # accepted steps kept for between-sample extrema (~32 MB for 10 states)


@dataclass(frozen=True)
class SolverStats:
    """Counts of one integration."""

    rhs_evaluations: int = 0
    steps_accepted: int = 0
    steps_rejected_error: int = 0
    steps_rejected_domain: int = 0
    steps_logged: int = 0
    # between-sample extrema (margins, bounds) are seen only at logged steps
    step_log_complete: bool = True

    def to_dict(self) -> dict[str, int | bool]:
        """JSON-able form (summary.json's ``solver`` section)."""
        return asdict(self)


@dataclass(frozen=True)
class RawResult:
    """States at the output samples (and at the stop, if early), the logged steps, and how the run ended."""

    t: np.ndarray  # (N,)
    y: np.ndarray  # (N, n_states)
    step_t: np.ndarray  # (L,)
    step_y: np.ndarray  # (L, n_states)
    status: int  # blfrun.sim.integrate.STATUS_*
    code: int  # domain code of the stop (blfrun.model.domain), 0 otherwise
    t_last: float
    engine: str
    stats: SolverStats
    held: HeldInputs | None = None  # sampled control only
    # an engine whose plant is not blfrun's (MuJoCo) measures the force on it: the interaction force at the end
    # effector (N + L, n) and each wall's normal contact force from its contact solver (N + L, walls), at the
    # output samples t, then at the logged steps step_t
    f_e_true: np.ndarray | None = None
    wall_forces: np.ndarray | None = None


class Engine(Protocol):
    """An integrator of set-ups. ``supports`` returns None when it can run the set-up, else the reason."""

    name: str

    def supports(self, setup: Setup) -> str | None: ...

    def integrate(self, setup: Setup, progress: Callable[[float], None] | None = None) -> RawResult: ...


def assemble_result(
    n_states: int,
    t_out: np.ndarray,
    y_out: np.ndarray,
    n_out: int,
    status: int,
    code: int,
    t_last: float,
    y_last: np.ndarray,
    logs: list[np.ndarray],
    counts: np.ndarray,
    engine: str,
    held: HeldInputs | None = None,
) -> RawResult:
    """A :class:`RawResult` from an integrator's buffers.

    ``y_out[:n_out]`` are the states at ``t_out[:n_out]``; a stop after the last output sample appends
    (``t_last``, ``y_last``). ``logs`` are (L_i, 1 + n_states) arrays of logged steps (time first); ``counts`` the
    integrator's (rhs evaluations, accepted, rejected for error, rejected for the domain).
    """
    t = t_out[:n_out]
    y = y_out[:n_out]
    if t_last > (t[-1] if len(t) else -np.inf) + 1e-15:
        t = np.append(t, t_last)
        y = np.vstack([y, y_last[None, :]])
    log = np.vstack(logs) if logs else np.zeros((0, n_states + 1))
    stats = SolverStats(
        rhs_evaluations=int(counts[0]),
        steps_accepted=int(counts[1]),
        steps_rejected_error=int(counts[2]),
        steps_rejected_domain=int(counts[3]),
        steps_logged=int(len(log)),
        step_log_complete=bool(len(log) >= int(counts[1])),
    )
    return RawResult(t, y, log[:, 0], log[:, 1:], int(status), int(code), float(t_last), engine, stats, held)
