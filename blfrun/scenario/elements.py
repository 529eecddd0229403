"""The ``[[environment]]`` list of the scenario format (its elements): forces on the end effector that depend on time
*and* the robot's state, summed with the prescribed ``[force]`` profile.

Only the schema lives here; the block the closed loop evaluates is :mod:`blfrun.model.blocks.environment`. The
element kinds are a virtual spring–damper to an anchor (a hand holding the end effector) and a wall with
unilateral contact::

    [[environment]]
    kind = "spring"
    anchor = [0.05, 0.0]           # m, task frame (from task.origin)
    stiffness = [200.0, 200.0]     # N/m per axis
    damping = 0.0                  # N·s/m per axis (0: an a-priori bound of f_e exists, docs/environment.md)

    [[environment]]
    kind = "wall"
    point = [0.1, 0.0]             # m, a point of the plane (task frame)
    normal = [-1.0, 0.0]           # from the wall into free space
    stiffness = 5000.0             # N/m
    damping = 0.0                  # N·s/m

    [[environment]]
    kind = "human"                 # a person's hand pulling along a minimum-jerk path to a target
    target = [0.3, 0.0]            # m, task frame (outside the box: the barrier must hold)
    t_start = 1.0                  # s
    duration = 2.0                 # s

f_e = K (anchor − x) − B ẋ on each axis for a spring; max(0, k δ + b δ̇) n̂ for a wall penetrated by δ > 0;
K_h (x_h*(t) − x) + B_h (ẋ_h*(t) − ẋ) for a human hand.
Without the list the force is the prescribed profile alone, as before.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field

from blfrun.core.sections import AxisValues, Section

__all__ = ["SpringElement", "WallElement", "HumanElement", "EnvironmentElement", "HUMAN_STIFFNESS", "HUMAN_DAMPING",
           "MAX_ELEMENTS", "MAX_STIFFNESS", "MIN_WALL_STIFFNESS", "WALL_MODELS"]  # fmt: skip

#: the contact laws of a wall
WALL_MODELS = ("kelvin-voigt", "hunt-crossley")

#: the most elements one scenario may list (the packed record holds this many)
MAX_ELEMENTS = 4
#: the stiffest element accepted (N/m): beyond what interaction studies use, and stiffer contact needs steps far
#: below the loop's own time scales
MAX_STIFFNESS = 1e6
#: the softest wall accepted (N/m): softer is a spring, not a surface
MIN_WALL_STIFFNESS = 1e2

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


class WallElement(Section):
    """A plane the end effector may press on, with unilateral contact: for a penetration δ = (point − x)·n̂ > 0
    (n̂ the unit normal, pointing from the wall into free space), f_e = max(0, F) n̂ with F = k δ + b δ̇
    (Kelvin–Voigt) or F = k δⁿ + λ δⁿ δ̇ (Hunt–Crossley); never adhesive (F < 0 gives no force), 0 out of contact."""

    kind: Literal["wall"] = "wall"
    point: AxisValues = Field(description="A point of the wall's plane in the task frame, from task.origin (m).")
    normal: AxisValues = Field(description="The plane's normal, pointing from the wall into free space (any length "
                               "but 0).")
    stiffness: Annotated[float, Field(ge=MIN_WALL_STIFFNESS, le=MAX_STIFFNESS)] = Field(
        description="Contact stiffness k (N/m; N/mⁿ for hunt-crossley), 1e2 to 1e6."
    )
    damping: _Damping = Field(
        0.0, description="Contact damping: b (N·s/m) for kelvin-voigt, λ (s/m) for hunt-crossley; 0 keeps an "
        "a-priori bound of f_e over the box (Theorem 1).",
    )
    model: Literal["kelvin-voigt", "hunt-crossley"] = Field("kelvin-voigt", description="The contact law.")
    exponent: Annotated[float, Field(ge=1.0, le=3.0)] = Field(
        1.5, description="Hunt–Crossley's exponent n (1.5: Hertzian contact); unused by kelvin-voigt."
    )


#: the human arm's defaults (docs/environment.md, "A person's hand")
HUMAN_STIFFNESS = 550.0
HUMAN_DAMPING = 23.0


class HumanElement(Section):
    """A person's hand on the end effector, modelled as an impedance around the motion they intend:
    f_h = K_h (x_h*(t) − x) + B_h (ẋ_h*(t) − ẋ), x_h* a minimum-jerk path (Flash & Hogan, J. Neurosci. 1985) from
    ``start`` to ``target`` over [t_start, t_start + duration], held at its ends."""

    kind: Literal["human"] = "human"
    target: AxisValues = Field(description="Where the person moves the hand (m, task frame); may lie outside the box.")
    start: AxisValues | None = Field(None, description="Where the intended path starts (m, task frame); default x(0).")
    t_start: float = Field(0.0, ge=0, description="When the person starts to move (s).")
    duration: float = Field(2.0, gt=0, le=1e4, description="How long the intended minimum-jerk move lasts (s).")
    stiffness: _Stiffness | list[_Stiffness] = Field(
        HUMAN_STIFFNESS, description="The hand's stiffness K_h per axis (N/m)."
    )
    damping: _Damping | list[_Damping] = Field(
        HUMAN_DAMPING, description="The hand's damping B_h per axis (N·s/m); 0 keeps an a-priori bound of f_e."
    )


#: an element of ``[[environment]]``, by ``kind``
EnvironmentElement = Annotated[SpringElement | WallElement | HumanElement, Field(discriminator="kind")]
