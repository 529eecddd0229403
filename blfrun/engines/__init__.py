"""Simulation engines: integrate a :class:`~blfrun.build.Setup` and return a :class:`~blfrun.engines.base.RawResult`.

Every engine follows :class:`~blfrun.engines.base.Engine`: a ``name``, ``supports(setup) -> str | None`` (None
when it can run the set-up, else the reason) and ``integrate(setup, progress) -> RawResult``. :data:`ENGINES` is
the one ordered list of them; ``engine = "auto"`` takes the first that supports the set-up
(:func:`select_engine`). Everything downstream (signals, metrics, checks, files) is computed from the
``RawResult`` by the same code, whichever engine produced it.

* ``sampled`` — the controller sampled with a zero-order hold ([departures] with a sample rate);
* ``compiled`` — :mod:`blfrun.engines.compiled`: the builtin two-link arm and URDF serial chains of revolute
  joints, no [departures];
* ``reference`` — :mod:`blfrun.engines.reference`: any robot, the numpy closed loop.
"""

from __future__ import annotations

from collections.abc import Callable

from blfrun.build import Setup
from blfrun.engines.base import STEP_LOG_CAPACITY, Engine, RawResult, SolverStats
from blfrun.engines.compiled import COMPILED
from blfrun.engines.reference import REFERENCE, integrate_reference
from blfrun.engines.sampled import SAMPLED

__all__ = ["ENGINES", "ENGINE_CHOICES", "select_engine", "integrate_setup", "integrate_reference", "RawResult",
           "SolverStats", "STEP_LOG_CAPACITY"]  # fmt: skip


#: every engine, in the order ``auto`` tries them
ENGINES: tuple[Engine, ...] = (
    SAMPLED,
    COMPILED,
    REFERENCE,
)

#: what ``simulation.engine`` may ask for, and the engines each request accepts, in order: ``reference`` asks for
#: the numpy path, which for sampled control is the sampled engine (it has no continuous-time alternative)
ENGINE_CHOICES: dict[str, tuple[str, ...]] = {
    "auto": tuple(e.name for e in ENGINES),
    "compiled": ("compiled",),
    "reference": ("sampled", "reference"),
    "sampled": ("sampled",),
}


def select_engine(setup: Setup, engine: str = "auto") -> Engine:
    """The engine that integrates ``setup`` for the request ``engine`` (a key of :data:`ENGINE_CHOICES`).

    Raises
    ------
    ValueError
        If ``engine`` is unknown, or no engine it accepts supports the set-up (the message gives the reason).
    """
    if engine not in ENGINE_CHOICES:
        raise ValueError(f"unknown engine {engine!r}; expected one of {', '.join(ENGINE_CHOICES)}")
    by_name = {e.name: e for e in ENGINES}
    reasons = []
    for name in ENGINE_CHOICES[engine]:
        why = by_name[name].supports(setup)
        if why is None:
            return by_name[name]
        reasons.append(why)
    hint = "" if engine == "auto" else "; use engine = 'auto'"
    raise ValueError(f"engine {engine!r}: {reasons[-1]}{hint}")


def integrate_setup(
    setup: Setup, engine: str = "auto", progress: Callable[[float], None] | None = None
) -> RawResult:
    """Integrate a set-up with the requested engine (:func:`select_engine`).

    Parameters
    ----------
    setup : Setup
    engine : {"auto", "compiled", "reference", "sampled"}
        ``auto`` uses the first engine of :data:`ENGINES` that supports the set-up.
    progress : callable, optional
        Called with the fraction of simulated time done (the numpy engines only: the compiled one is fast).
    """
    return select_engine(setup, engine).integrate(setup, progress)
