"""Simulation engines: integrate a :class:`~blfrun.model.build.Setup` and return a
:class:`~blfrun.sim.protocol.RawResult`.

Every engine follows :class:`~blfrun.sim.protocol.Engine`: a ``name``, ``supports(setup) -> str | None`` (None
when it can run the set-up, else the reason) and ``integrate(setup, progress) -> RawResult``. :data:`ENGINES` is
the one ordered list of them; ``engine = "auto"`` takes the first that supports the set-up
(:func:`select_engine`). Everything downstream (signals, metrics, checks, files) is computed from the
``RawResult`` by the same code, whichever engine produced it.

* ``sampled`` — the controller sampled with a zero-order hold ([departures] with a sample rate);
* ``compiled`` — :mod:`blfrun.sim.compiled.kernels`: the builtin two-link arm and URDF serial chains of revolute
  joints, no [departures];
* ``reference`` — :mod:`blfrun.sim.numpy_engine`: any robot, the numpy closed loop;
* ``mujoco`` — :mod:`blfrun.sim.mujoco_engine`: MuJoCo's simulation of the builtin arm under the sampled
  controller (the extra ``blfrun[mujoco]``), only when asked for.
"""

from __future__ import annotations

from collections.abc import Callable

from blfrun.model.build import Setup
from blfrun.sim.compiled import twolink_kernel
from blfrun.sim.compiled.kernels import COMPILED, kernel_of
from blfrun.sim.mujoco_engine import MUJOCO
from blfrun.sim.numpy_engine import REFERENCE, integrate_reference
from blfrun.sim.protocol import STEP_LOG_CAPACITY, Engine, RawResult, SolverStats
from blfrun.sim.sampled import SAMPLED

__all__ = ["ENGINES", "ENGINE_CHOICES", "select_engine", "integrate_setup", "integrate_reference", "evaluates",
           "start_code", "RawResult", "SolverStats", "STEP_LOG_CAPACITY"]  # fmt: skip


#: every engine, in the order ``auto`` tries them
ENGINES: tuple[Engine, ...] = (
    SAMPLED,
    COMPILED,
    REFERENCE,
    MUJOCO,
)

#: what ``simulation.engine`` may ask for, and the engines each request accepts, in order: ``reference`` asks for
#: the numpy path, which for sampled control is the sampled engine (it has no continuous-time alternative)
ENGINE_CHOICES: dict[str, tuple[str, ...]] = {
    "auto": tuple(e.name for e in ENGINES if e is not MUJOCO),  # MuJoCo is an independent plant: asked for
    "compiled": ("compiled",),
    "reference": ("sampled", "reference"),
    "sampled": ("sampled",),
    "mujoco": ("mujoco",),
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
    hint = "" if engine in ("auto", "mujoco") else "; use engine = 'auto'"  # (auto does not run MuJoCo)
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


def start_code(setup: Setup, engine: str | None = None) -> int | None:
    """The domain code of the initial state (0 inside the domain) by the compiled kernel's right-hand side — the
    evaluation an integration starts with — or None unless :func:`evaluates` (then the numpy closed loop tests
    the start)."""
    return twolink_kernel.start_code(setup) if evaluates(setup, engine) else None


def evaluates(setup: Setup, engine: str | None = None) -> bool:
    """Whether ``setup`` runs on the compiled engine for the request ``engine`` (default ``simulation.engine``)
    with a kernel that has a compiled output evaluation: then its single states (the start, V₂(0)) are evaluated
    by that kernel too; a run on another engine never needs the compiled kernel."""
    if kernel_of(setup) is not twolink_kernel:
        return False
    try:
        return select_engine(setup, engine or setup.simulation.engine) is COMPILED
    except ValueError:  # no engine of the request runs it: simulate_setup says so
        return False
