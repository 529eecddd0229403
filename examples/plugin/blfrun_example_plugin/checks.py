"""The ``peak-speed`` check: the end effector stays below the figure eight's speed limit."""

from __future__ import annotations

import numpy as np

from blfrun import CheckStage, CheckStatus, Finding, RunView, register


def _figure_eight(view: RunView, th) -> str | None:
    """Applies to scenarios whose trajectory is a figure eight (which carries the speed limit)."""
    if view.scenario.trajectory.kind != "figure-eight":
        return "the trajectory is not a figure-eight (its speed_limit is the limit)"
    return None


@register("peak-speed", "Peak end-effector speed max ‖ẋ(t)‖ ≤ trajectory.speed_limit", CheckStage.RUN,
          applies=_figure_eight)
def peak_speed(view: RunView, th, cfg) -> Finding:
    """The end-effector speed ‖ẋ(t)‖ stays below the figure eight's speed_limit (samples and steps)."""
    speed = np.linalg.norm(view.signal("dx"), axis=1)
    row = int(np.nanargmax(speed))
    where, t = view.where(row)
    limit = view.scenario.trajectory.speed_limit
    value = float(speed[row])
    return Finding(CheckStatus.PASSED if value <= limit else CheckStatus.FAILED, value, limit, "≤", "m/s",
                   where=where, t=t, detail=f"reference peak speed {view.scenario.trajectory.peak_speed():.6g} m/s")
