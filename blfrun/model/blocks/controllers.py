"""The controller kinds: one frozen :class:`Controller` per scenario (its kind, code, parameters and the reasons it
does or does not support Theorem 1 and the compiled kernels), and the task-space law of the pd controller.

Contract: a controller kind is a code of :data:`CONTROLLER_CODES`, a run-time integer of the packed parameter
record (field ``controller`` of :func:`blfrun.model.blocks.controller.loop_dtype`) that the stages of
:mod:`blfrun.model.stages` switch on, as they switch on the barrier's code: one compiled source serves every kind,
no specialisation per kind. The blf controller is :mod:`blfrun.model.blocks.controller`; the pd controller's law is
:func:`pd_force` here (stage B), with no state of its own (dθ̂/dt = 0) and no Lyapunov analysis (V₁, V₂, dV₂ are
NaN). See docs/architecture.md, "Add a controller".
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numba import njit

from blfrun.core.sections import per_axis
from blfrun.runtime.jitcache import BLOCK_JIT

__all__ = ["CONTROLLER_CODES", "BLF_CODE", "PD_CODE", "Controller", "BLF", "pd_force"]

#: the integer the compiled stages switch on, per ``controller.kind``
CONTROLLER_CODES = {"blf": 0, "pd": 1}
BLF_CODE = CONTROLLER_CODES["blf"]
PD_CODE = CONTROLLER_CODES["pd"]


def _none(n: int = 0) -> np.ndarray:
    return np.zeros(n)


@dataclass(frozen=True)
class Controller:
    """The scenario's controller, resolved once by the build (:func:`blfrun.model.build.controller_of`).

    Attributes
    ----------
    kind : str
        ``controller.kind``: ``"blf"`` (the paper's) or ``"pd"``.
    code : int
        :data:`CONTROLLER_CODES` of the kind (the packed record's ``controller``).
    K_p, K_d, f_max : ndarray (n,)
        The pd gains and force limit (``inf`` without a limit); zeros (unused) for blf.
    """

    kind: str = "blf"
    code: int = BLF_CODE
    K_p: np.ndarray = field(default_factory=_none)
    K_d: np.ndarray = field(default_factory=_none)
    f_max: np.ndarray = field(default_factory=_none)

    @classmethod
    def of(cls, section, n: int) -> Controller:
        """The controller of a ``[controller]`` section (:class:`blfrun.scenario.schema.ControllerConfig`) for n
        task axes.

        Raises
        ------
        ValueError
            Naming the key, when a pd parameter does not have n values.
        """
        if section.kind == "blf":
            return cls()
        gains = [per_axis(getattr(section, key), n, f"controller.{key}") for key in ("K_p", "K_d")]
        f_max = np.full(n, np.inf) if section.f_max is None else per_axis(section.f_max, n, "controller.f_max")
        return cls(section.kind, CONTROLLER_CODES[section.kind], *gains, f_max)

    def __str__(self) -> str:
        return self.kind

    @property
    def analysed(self) -> bool:
        """Whether the controller has the Lyapunov analysis V₁, V₂ (28), dV₂ (29) (the blf controller's)."""
        return self.code == BLF_CODE

    def theorem_reason(self) -> str | None:
        """Why Theorem 1 (and Corollary 1) does not cover this controller, or None."""
        if self.code == BLF_CODE:
            return None
        return "not applicable: Theorem 1 is about the BLF controller (controller.kind = blf)"

    def compiled_reason(self, closed_form: bool) -> str | None:
        """Why a compiled kernel cannot run this controller, or None: the chain kernel runs every kind through the
        stages (the builtin arm too, as a chain); the two-link kernel (``closed_form``) keeps its own closed-form
        composition of the blf controller."""
        if closed_form and self.code != BLF_CODE:
            return (f"the controller is {self.kind!r}: the compiled two-link kernel composes only the blf "
                    "controller (in closed form); the chain kernel runs it")  # fmt: skip
        return None


#: the default: the paper's controller (a :class:`~blfrun.model.loop.LoopParams` built without one)
BLF = Controller()


@njit(**BLOCK_JIT, inline="always")
def pd_force(K_p, K_d, f_max, x, dx, x_r, dx_r, out):
    """The pd controller's task force into ``out``: f_i = sat_{f_max,i}(K_p,i (x_r,i − x_i) + K_d,i (ẋ_r,i − ẋ_i))
    (sat clips to ±f_max,i; ``inf`` for none)."""
    for i in range(out.shape[0]):
        f = K_p[i] * (x_r[i] - x[i]) + K_d[i] * (dx_r[i] - dx[i])
        out[i] = min(max(f, -f_max[i]), f_max[i])
