"""The constraint box in joint space: inverse kinematics over a grid of the box, solved once per process.

Both the pre-simulation validation (:func:`blfrun.model.build.check_box_regular`: reachable, regular Jacobian) and
the Theorem 1 constants (:func:`blfrun.analysis.theory.box_survey`: λ_max(M_x) and σ(J) over the box) need the joint
configurations of the same grid of the box on the branch of q(0). The grid is solved here and memoised by the
robot's description, the box and the branch, so a sweep over gains, forces or estimates solves it once.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from blfrun.plant.robot import Robot
from blfrun.runtime import memo

__all__ = ["BoxGrid", "box_grid", "default_grid", "snake_order"]


def default_grid(n: int) -> int:
    """Grid points per axis: 41 in 2-D (1681 points), 15 in 3-D (3375 points), box faces included."""
    return 41 if n <= 2 else 15


def snake_order(m: int, n: int) -> list[tuple[int, ...]]:
    """All n-tuples of range(m) in boustrophedon order: consecutive tuples are grid neighbours."""
    if n == 1:
        return [(i,) for i in range(m)]
    sub = snake_order(m, n - 1)
    out: list[tuple[int, ...]] = []
    for i in range(m):
        out.extend((i, *rest) for rest in (sub if i % 2 == 0 else sub[::-1]))
    return out


@dataclass(frozen=True)
class BoxGrid:
    """Grid points X (task coordinates, (N, n)) and their joint solutions Q ((N, n), NaN where unreachable)."""

    X: np.ndarray
    Q: np.ndarray
    per_axis: int
    method: str

    @property
    def reachable(self) -> np.ndarray:
        """Mask of the grid points with a joint solution."""
        return ~np.isnan(self.Q[:, 0])


def _twolink_grid(robot, origin: np.ndarray, X: np.ndarray, elbow_sign: float) -> np.ndarray:
    """Closed-form IK of the builtin arm over many points at once (NaN out of reach)."""
    p = origin + X
    l1, l2 = robot.l1, robot.l2
    c2 = (np.sum(p * p, axis=1) - l1 * l1 - l2 * l2) / (2 * l1 * l2)
    with np.errstate(invalid="ignore"):
        q2 = elbow_sign * np.arccos(c2)
    q1 = np.arctan2(p[:, 1], p[:, 0]) - np.arctan2(l2 * np.sin(q2), l1 + l2 * np.cos(q2))
    Q = np.stack([q1, q2], axis=1)
    Q[(c2 < -1) | (c2 > 1)] = np.nan
    return Q


def ik_branch(kind: str, q0: np.ndarray) -> tuple[float, ...]:
    """What of q(0) the box's joint solutions depend on: the builtin arm's elbow (−1 for q₂ < 0, else +1: the
    closed-form IK branch), another robot's q(0) itself (Newton is continued from it). The key of every result
    computed over the box (this grid, the regularity test, the Theorem 1 survey), so that the starts of a
    Remark 1 sweep share them."""
    if kind == "twolink":
        return (-1.0 if q0[1] < 0 else 1.0,)
    return tuple(float(v) for v in np.round(np.asarray(q0, dtype=float), 12))


def box_grid(robot: Robot, kind: str, origin: np.ndarray, k_c: np.ndarray, q0: np.ndarray, m: int) -> BoxGrid:
    """Joint solutions over an m-per-axis grid of the closed box [−k_c, k_c]ⁿ around ``origin``.

    The builtin two-link arm is solved in closed form on the elbow of q(0); other robots by Newton continued
    from the neighbouring grid point (snake order), the first point reached from x(0) by continuation.
    """
    key = (
        json.dumps(robot.describe(), sort_keys=True, default=str),
        kind,
        tuple(np.round(origin, 15)),
        tuple(np.round(k_c, 15)),
        ik_branch(kind, q0),
        int(m),
    )
    return _GRIDS.get(key, lambda: _solve(robot, kind, np.asarray(origin, float), np.asarray(k_c, float),
                                          np.asarray(q0, float), m))  # fmt: skip


_GRIDS = memo.Memo("workspace.box_grid", 32)


def _solve(robot: Robot, kind: str, origin: np.ndarray, k_c: np.ndarray, q0: np.ndarray, m: int) -> BoxGrid:
    n = robot.n
    axes = [np.linspace(-k, k, m) for k in k_c]
    order = snake_order(m, n)
    X = np.array([[axes[d][idx[d]] for d in range(n)] for idx in order])
    if kind == "twolink":
        sign = ik_branch(kind, q0)[0]
        Q = _twolink_grid(robot, origin, X, sign)
        how = f"closed-form two-link IK, {'negative' if sign < 0 else 'positive'} elbow (the branch of q(0))"
        return BoxGrid(X, Q, m, how)
    q = np.asarray(q0, dtype=float).copy()
    x0 = robot.fk(q) - origin
    for s in np.linspace(0.0, 1.0, 21)[1:]:  # continuation from x(0) to the first grid point
        try:
            q = robot.ik(origin + x0 + s * (X[0] - x0), q)
        except ValueError:
            break
    Q = np.full((len(X), n), np.nan)
    for k, x in enumerate(X):
        try:
            q = robot.ik(origin + x, q)
        except ValueError:
            continue
        if np.all(np.abs(robot.fk(q) - origin - x) < 1e-9):
            Q[k] = q
    return BoxGrid(X, Q, m, "numerical IK continued from the neighbouring grid point (branch of q(0))")
