"""The robot interface the closed loop is written against.

A robot is a non-redundant manipulator whose task variable is the end-effector position (m = n).
All array methods accept a leading batch shape ``(...)`` and return arrays with the same leading shape.
The *plant* methods use the true parameters; the *controller* sees the robot only through
:meth:`Robot.regressor`, which is linear in the uncertain parameters θ_u (Property 3, (5)).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from pathlib import Path

import numpy as np

from blfrun.core.sections import Section

__all__ = ["Robot", "RobotSection"]


class Robot(ABC):
    """Abstract manipulator: kinematics, true dynamics, and the linear-in-parameters regressor.

    Attributes
    ----------
    n : int
        Number of joints, equal to the task dimension.
    param_names : list of str
        Names of the uncertain parameters θ_u, in order.
    theta_true : ndarray, shape (p,)
        True values of θ_u (what the plant uses; the controller estimates them).
    """

    n: int
    param_names: list[str]
    theta_true: np.ndarray

    @property
    def n_params(self) -> int:
        """Number of uncertain parameters p."""
        return len(self.param_names)

    # --- kinematics (3) -------------------------------------------------------------------------
    @abstractmethod
    def fk(self, q: np.ndarray) -> np.ndarray:
        """End-effector position Ω(q) in the base frame, shape (..., n)."""

    @abstractmethod
    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """Task Jacobian J(q) = ∂Ω/∂q, shape (..., n, n)."""

    @abstractmethod
    def jacobian_dot(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """Time derivative J̇(q, q̇), shape (..., n, n)."""

    @abstractmethod
    def ik(self, x: np.ndarray, q_guess: np.ndarray | None = None) -> np.ndarray:
        """Joints reaching the base-frame position ``x`` (n,); ValueError if unreachable."""

    # --- true dynamics (1) ----------------------------------------------------------------------
    @abstractmethod
    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """True joint inertia M(q), shape (..., n, n)."""

    @abstractmethod
    def coriolis_matrix(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """True Christoffel-consistent C(q, q̇) (so that Ṁ − 2C is skew, Property 2), shape (..., n, n)."""

    @abstractmethod
    def gravity(self, q: np.ndarray) -> np.ndarray:
        """True gravity torque G(q), shape (..., n)."""

    def friction(self, dq: np.ndarray) -> np.ndarray:
        """True joint friction F(q̇), shape (..., n); frictionless by default."""
        return np.zeros_like(dq)

    def forward_dynamics(self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """Joint acceleration of (1): q̈ = M⁻¹ (τ − C q̇ − G − F), shape (..., n)."""
        M = self.mass_matrix(q)
        bias = (
            np.einsum("...ij,...j->...i", self.coriolis_matrix(q, dq), dq)
            + self.gravity(q)
            + self.friction(dq)
        )
        return np.linalg.solve(M, (tau - bias)[..., None])[..., 0]

    # --- controller's model (5) -----------------------------------------------------------------
    @abstractmethod
    def regressor(
        self, q: np.ndarray, dq: np.ndarray, v_r: np.ndarray, a_r: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Slotine–Li joint regressor.

        Returns ``(Y, y0)`` with ``Y @ θ_u + y0 = M(q) a_r + C(q, q̇) v_r + G(q) + F(q̇)`` evaluated with
        the parameters θ_u; ``y0`` is the part the controller knows exactly (zero if all is uncertain).

        Returns
        -------
        Y : ndarray, shape (..., n, p)
        y0 : ndarray, shape (..., n)
        """

    def actuation_limits(self) -> dict[str, list[tuple[float, str, str] | None]]:
        """The robot's own physical limits, per joint, for the ``actuation-sanity`` check.

        Returns
        -------
        dict
            ``{"tau": [...], "dq": [...]}`` (either may be absent): one entry per joint in the controller's joint
            order, ``(limit, unit, where it comes from)`` or None where the robot gives no limit for that joint.
            The default is ``{}``: no limits (the check falls back to ``checks.limits`` and its generic defaults).
        """
        return {}

    def describe(self) -> dict:
        """A JSON-able description of the model for provenance."""
        return {"class": type(self).__name__, "n": self.n, "param_names": list(self.param_names)}


class RobotSection(Section):
    """Base of the ``[robot]`` scenario sections (builtin and plugin): a ``kind`` literal and :meth:`build`."""

    def build(self, base_dir: Path) -> Robot:  # pragma: no cover - abstract
        """The :class:`Robot` this section describes; relative paths are resolved against ``base_dir``.

        Raises
        ------
        ValueError
            Saying what is wrong with the section (reported under the key ``robot``).
        """
        raise NotImplementedError
