"""Shared building blocks of the scenario models: the strict base class and per-axis vectors."""

from __future__ import annotations

from typing import Annotated

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

__all__ = ["Section", "AxisValues", "PositiveAxisValues", "per_axis", "finite_per_axis"]


class Section(BaseModel):
    """Base of every scenario section: unknown keys are errors, numbers are finite, instances are immutable."""

    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True, allow_inf_nan=False)


# A scalar applies to every axis; a list gives one value per task axis (its length is checked
# against the task dimension once the whole scenario is known).
AxisValues = float | list[float]
PositiveAxisValues = Annotated[float, Field(gt=0)] | list[Annotated[float, Field(gt=0)]]


def per_axis(value: float | list[float] | tuple[float, ...], n: int, name: str = "value") -> np.ndarray:
    """Broadcast a scalar or a length-n list to an (n,) float array.

    Raises
    ------
    ValueError
        If a list does not have exactly ``n`` entries.
    """
    arr = np.atleast_1d(np.asarray(value, dtype=float))
    if arr.shape == (1,):
        return np.full(n, float(arr[0]))
    if arr.shape != (n,):
        raise ValueError(f"{name} needs 1 or {n} values (one per task axis), got {arr.size}")
    return arr


def finite_per_axis(value: float | list[float], n: int, name: str) -> np.ndarray:
    """:func:`per_axis` plus a finiteness check; ``name`` names the offending field in errors."""
    arr = per_axis(value, n, name)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return arr
