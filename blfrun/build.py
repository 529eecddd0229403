"""Scenario → closed loop: build the robot, signals and parameters, and validate feasibility up front.

Problems that make a scenario meaningless before a single step (Assumption 1 / condition (14) broken, x(0)
outside the box (36), an unreachable initial position) are :class:`ScenarioError` s naming the key.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from blfrun.closedloop import ClosedLoop, LoopParams
from blfrun.config import per_axis
from blfrun.errors import ScenarioError
from blfrun.robots.base import Robot
from blfrun.scenario import PAPER_Q0, Scenario

__all__ = ["Setup", "build", "gain_matrix", "output_times"]


@dataclass(frozen=True)
class Setup:
    """Everything a simulation needs, resolved from a scenario."""

    scenario: Scenario
    loop: ClosedLoop
    y0: np.ndarray
    t_out: np.ndarray
    k_d: np.ndarray  # Assumption 1 bound of |x_d| over the horizon
    F_e: float  # Assumption 2 bound of ‖f_e‖
    shift: np.ndarray  # task-origin shift applied for an asymmetric box

    @property
    def robot(self) -> Robot:
        """The plant."""
        return self.loop.robot


def gain_matrix(value: float | list, size: int, key: str) -> np.ndarray:
    """A scalar, a diagonal (list) or a full matrix (list of lists) as a (size, size) array."""
    if isinstance(value, list) and value and isinstance(value[0], list):
        M = np.asarray(value, dtype=float)
        if M.shape != (size, size):
            raise ValueError(f"{key} must be {size}×{size}, got {M.shape}")
        return M
    return np.diag(per_axis(value, size, key))


def output_times(duration: float, dt: float) -> np.ndarray:
    """Output sample times 0, dt, 2dt, … ending exactly at ``duration``."""
    k = int(np.floor(duration / dt + 1e-9))
    t = np.arange(k + 1) * dt
    if duration - t[-1] > 1e-9 * dt:
        t = np.append(t, duration)
    else:
        t[-1] = duration
    return t


def _initial_joints(s: Scenario, robot: Robot, origin: np.ndarray, shift: np.ndarray) -> np.ndarray:
    init = s.initial
    if init.x is not None:
        x_abs = origin + np.asarray(init.x, dtype=float) - shift
        try:
            if s.robot.kind == "twolink":
                return robot.ik(x_abs, elbow=init.elbow)
            return robot.ik(x_abs)
        except ValueError as e:
            raise ScenarioError(s.source, "initial.x", f"inverse kinematics failed: {e}") from None
    if init.q is not None:
        return np.asarray(init.q, dtype=float)
    if s.robot.kind == "twolink":
        return np.asarray(PAPER_Q0, dtype=float)
    raise ScenarioError(s.source, "initial", "give the initial joint angles `q` or task position `x`")


def build(s: Scenario) -> Setup:
    """Assemble the closed loop of a scenario and check the hypotheses that must hold before simulating.

    Raises
    ------
    ScenarioError
        If a section cannot be built or Assumption 1, (14) or (36) fails.
    """
    src = s.source
    n = s.n
    origin, k_c, shift = s.task.resolved()
    try:
        robot = s.robot.build(s.base_dir)
    except ValueError as e:
        raise ScenarioError(src, "robot", str(e)) from None
    if robot.n != n:
        raise ScenarioError(
            src,
            "task.origin",
            f"the robot has {robot.n} joints but the task has {n} axes (m = n is required)",
        )
    try:
        trajectory = s.trajectory.build(n, s.base_dir).shifted(-shift)
    except ValueError as e:
        raise ScenarioError(src, "trajectory", str(e)) from None
    try:
        force = s.force.build(n, s.base_dir)
        F_e = float(s.force.bound(n, s.base_dir))
    except ValueError as e:
        raise ScenarioError(src, "force", str(e)) from None
    duration = s.simulation.duration
    k_d = np.asarray(s.trajectory.bound(n, duration), dtype=float)
    # bound() is relative to the given origin; after a shift use the sampled bound of the shifted signal
    if np.any(shift != 0):
        tt = np.linspace(0.0, duration, 20001)
        k_d = np.abs(trajectory.value(tt)).max(axis=0)
    beta = s.reference.beta
    # Assumption 1: |x_d| ≤ k_d < k_c; (14): β k_c > k_d when the reference is saturated.
    limit = k_c if s.reference.saturation == "none" else beta * k_c
    if np.any(k_d >= limit):
        i = int(np.argmax(k_d - limit))
        tt = np.linspace(0.0, duration, 20001)
        xd = trajectory.value(tt)[:, i]
        when = float(tt[np.argmax(np.abs(xd))])
        what = "k_c (Assumption 1)" if s.reference.saturation == "none" else "β·k_c (condition (14))"
        raise ScenarioError(
            src,
            "trajectory",
            f"|x_d,{i + 1}| reaches {k_d[i]:.6g} m (at t = {when:.4g} s), which is not below "
            f"{what} = {limit[i]:.6g} m by {k_d[i] - limit[i]:.3g} m",
        )
    q0 = _initial_joints(s, robot, origin, shift)
    x0 = robot.fk(q0) - origin
    if np.any(np.abs(x0) >= k_c):  # (36)
        i = int(np.argmax(np.abs(x0) - k_c))
        raise ScenarioError(
            src,
            "initial",
            f"x(0) = {np.round(x0 + shift, 9).tolist()} m is outside the box: |x_{i + 1}(0)| = {abs(x0[i]):.6g} "
            f"≥ k_c = {k_c[i]:.6g} (condition (36))",
        )
    dq0 = np.zeros(n) if s.initial.dq is None else np.asarray(s.initial.dq, dtype=float)
    p = robot.n_params
    c = s.controller
    th0 = np.zeros(p) if c.theta_hat_0 is None else np.asarray(c.theta_hat_0, dtype=float)
    if th0.shape != (p,):
        raise ScenarioError(
            src,
            "controller.theta_hat_0",
            f"needs {p} values ({', '.join(robot.param_names)}), got {th0.size}",
        )
    try:
        Gamma = gain_matrix(c.Gamma, p, "controller.Gamma")
        K_v = gain_matrix(c.K_v, n, "controller.K_v")
    except ValueError as e:
        raise ScenarioError(src, "controller", str(e)) from None
    for key, M in (("controller.Gamma", Gamma), ("controller.K_v", K_v)):
        if not np.allclose(M, M.T) or np.linalg.eigvalsh(0.5 * (M + M.T)).min() <= 0:
            raise ScenarioError(src, key, "must be symmetric positive definite")
    k_const = k_c - k_d if c.k_barrier is None else per_axis(c.k_barrier, n, "controller.k_barrier")
    params = LoopParams(
        origin=origin,
        k_c=k_c,
        k_m=per_axis(s.admittance.k_m, n),
        k_v=per_axis(s.admittance.k_v, n),
        k_k=per_axis(s.admittance.k_k, n),
        beta=beta,
        saturation=s.reference.saturation,
        barrier=c.barrier,
        k_const=k_const,
        kappa_z=per_axis(c.kappa_z, n),
        K_v=K_v,
        Gamma=Gamma,
        sigma=c.sigma,
        lam=c.lam,
        lam_inside=c.lambda_placement == "inside",
        k_resolution=s.simulation.k_resolution,
    )
    loop = ClosedLoop(robot, trajectory, force, params)
    y0 = loop.initial_state(q0, dq0, th0)
    return Setup(s, loop, y0, output_times(duration, s.simulation.output_dt), k_d, F_e, shift)
