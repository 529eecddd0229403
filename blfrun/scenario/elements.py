"""The ``[[environment]]`` list of the scenario format (its elements): forces on the end effector that depend on time
*and* the robot's state, summed with the prescribed ``[force]`` profile.

Only the schema lives here; the block the closed loop evaluates is :mod:`blfrun.model.blocks.environment`. The
first element kind is a virtual spring–damper to an anchor (a hand holding the end effector)::

    [[environment]]
    kind = "spring"
    anchor = [0.05, 0.0]           # m, task frame (from task.origin)
    stiffness = [200.0, 200.0]     # N/m per axis
    damping = 0.0                  # N·s/m per axis (0: an a-priori bound of f_e exists, see docs/theory.md)

f_e = K (anchor − x) − B ẋ on each axis. Without the list the force is the prescribed profile alone, as before.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field

from blfrun.core.sections import AxisValues, Section

__all__ = ["SpringElement", "EnvironmentElement", "MAX_ELEMENTS", "MAX_STIFFNESS"]

#: the most elements one scenario may list (the packed record holds this many)
MAX_ELEMENTS = 4
#: the stiffest element accepted (N/m): stiffer contact is a different time scale than the loop's (issue-sized
#: steps of 1e-7 s), and beyond what interaction studies use
MAX_STIFFNESS = 1e6

_Stiffness = Annotated[float, Field(ge=0, le=MAX_STIFFNESS)]
_Damping = Annotated[float, Field(ge=0, le=1e5)]


class SpringElement(Section):
    """A virtual spring–damper from the end effector to a fixed anchor: f_e = K (anchor − x) − B ẋ per axis."""

    kind: Literal["spring"] = "spring"
    anchor: AxisValues = Field(0.0, description="The anchor in the task frame, from task.origin (m), per axis.")
    stiffness: _Stiffness | list[_Stiffness] = Field(
        description="Stiffness K per axis (N/m), 0 to 1e6."
    )
    damping: _Damping | list[_Damping] = Field(
        0.0, description="Damping B per axis (N·s/m); 0 keeps an a-priori bound of f_e over the box (Theorem 1)."
    )


#: an element of ``[[environment]]`` (one kind so far; a union by ``kind`` as kinds are added)
EnvironmentElement = SpringElement
