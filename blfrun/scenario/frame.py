"""The task frame: the one coordinate frame of every position a user writes or reads.

A scenario's positions (``initial.x``, the trajectory, ``task.box``) are relative to ``task.origin`` in the
robot's base frame. The closed loop works in the paper's form, a box ±k_c symmetric about its centre: an
asymmetric ``task.box = [[lo, hi], …]`` is resolved by moving the loop's origin to the box centre
(:meth:`blfrun.scenario.schema.TaskConfig.resolved`). That centred frame stays inside the model (the closed loop,
the barrier, the saturation, the theory's bounds). Every position that leaves it — the time series, the metrics,
the messages, the checks, the figures, the report, the animation — is in the task frame, converted once where the
run's signals are made (:func:`blfrun.results.simulate.run_from_raw`) and, for the theory's positions, once where
the theory is made. summary.json states the frame (``frame``: :meth:`TaskFrame.to_dict`); docs/report.md,
"Coordinate frame".
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["TaskFrame", "POSITION_STEMS", "FRAME_KEY"]

#: the per-axis series stems that are positions (the rest — velocities, z = x − x_r, k_a, k_b, forces — are the
#: same in either frame)
POSITION_STEMS = ("x", "x_d", "x_bar_r", "x_r")

#: the key of summary.json stating the frame of its positions and of the series files
FRAME_KEY = "frame"


@dataclass(frozen=True)
class TaskFrame:
    """The task frame and the box in it.

    Attributes
    ----------
    origin : ndarray (n,)
        The task origin x = 0 in the robot's base frame (``task.origin`` as given).
    lo, hi : ndarray (n,)
        The box per axis in the task frame: ``task.box`` as given, or ±k_c.
    centre : ndarray (n,)
        The box centre in the task frame: the origin of the closed loop's centred frame (0 for a symmetric
        box; :meth:`to_task` adds it to a centred position).
    """

    origin: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    centre: np.ndarray

    @classmethod
    def of_box(cls, origin: Any, box: Any = None, k_c: Any = None) -> TaskFrame:
        """The frame of a task section's values: ``box`` as [lo, hi] per axis, or the half-widths ``k_c``.

        The centre is ``box.mean(axis=1)``, the shift :meth:`blfrun.scenario.schema.TaskConfig.resolved` moves the
        loop's origin by (the same float)."""
        origin = np.asarray(origin, dtype=float)
        if box is not None:
            b = np.asarray(box, dtype=float).reshape(len(origin), 2)
            return cls(origin, b[:, 0].copy(), b[:, 1].copy(), b.mean(axis=1))
        half = np.asarray(k_c, dtype=float) * np.ones(len(origin))
        return cls(origin, -half, half.copy(), np.zeros(len(origin)))

    @classmethod
    def of_summary(cls, summary: dict[str, Any], n: int | None = None) -> TaskFrame | None:
        """The frame of a run folder's summary.json: its ``frame`` entry, else its resolved scenario's task (a
        folder written before the entry); None when neither says (a foreign or a broken summary)."""
        f = summary.get(FRAME_KEY)
        if isinstance(f, dict) and f.get("box") is not None:
            return cls.of_box(f.get("origin") or [0.0] * len(f["box"]), f["box"])
        task = (summary.get("scenario") or {}).get("task") or {}
        origin = task.get("origin")
        if origin is None and n is None:
            return None
        origin = origin if origin is not None else [0.0] * int(n or 0)
        if task.get("box") is not None:
            return cls.of_box(origin, task["box"])
        return cls.of_box(origin, k_c=0.15 if task.get("k_c") is None else task["k_c"])

    @property
    def n(self) -> int:
        """The task dimension."""
        return len(self.origin)

    @property
    def k_c(self) -> np.ndarray:
        """The half-widths of the box."""
        return 0.5 * (self.hi - self.lo)

    @property
    def symmetric(self) -> bool:
        """Whether the box is centred on the task origin (the task frame is the loop's own: nothing converted)."""
        return not np.any(self.centre != 0)

    @property
    def box(self) -> np.ndarray:
        """The box as (n, 2) rows [lo, hi]."""
        return np.stack([self.lo, self.hi], axis=1)

    def to_task(self, x_centred: Any) -> np.ndarray:
        """A position (…, n) of the loop's centred frame in the task frame (unchanged for a symmetric box)."""
        x = np.asarray(x_centred, dtype=float)
        return x if self.symmetric else x + self.centre

    def margin(self, x: Any) -> np.ndarray:
        """The distance of task-frame positions (…, n) to the box faces, min(hi − x, x − lo) per axis (negative
        outside). For a symmetric box this is k_c − |x| to the last bit."""
        x = np.asarray(x, dtype=float)
        return np.minimum(self.hi - x, x - self.lo)

    def to_dict(self) -> dict[str, Any]:
        """summary.json's ``frame``: what the positions of the run folder are relative to."""
        return {
            "positions": "task frame: relative to the task origin, in the robot's base frame axes (m)",
            "origin": self.origin.tolist(),
            "box": self.box.tolist(),
            "centre": self.centre.tolist(),
        }

    def describe(self) -> str:
        """One line for the report and the command line: the origin and the box."""
        box = " × ".join(f"[{lo:.6g}, {hi:.6g}]" for lo, hi in zip(self.lo, self.hi, strict=True))
        origin = ", ".join(f"{v:.6g}" for v in self.origin)
        return f"positions relative to the task origin [{origin}] m (base frame); box {box} m"
