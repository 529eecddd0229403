"""The closed loop: robot (plant block) + desired trajectory + force + the controller block.

:class:`ClosedLoop` holds the assembled pieces as plain arrays (:class:`LoopParams`, and their packed form
:func:`~blfrun.controller.pack_params`) and evaluates every signal of the loop at given times and states,
vectorised over a leading batch axis. The controller's equations are not written here: the per-axis block
(12), (13), (16)–(17), (20)–(22), (24), (33) and the task space (30)–(32) are the compiled functions of
:mod:`blfrun.controller`, which the compiled kernels call too, run here over the batch
(:func:`~blfrun.controller.axes_batch`, :func:`~blfrun.controller.task_space_batch`). What is numpy here is
the plant block (the :class:`~blfrun.robots.base.Robot`: kinematics, regressor, dynamics, any robot) and the
Lyapunov analysis V₂ (28), V̇₂ (29). The same evaluation is the right-hand side of the reference engine and
the post-processing of every engine, so the time series a run writes are computed by the controller's one
implementation.

State vector: y = [q (n), q̇ (n), ζ (n), ζ̇ (n), θ̂ (p)].
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from blfrun import memo
from blfrun.controller import BATCH_FIELDS, axes_batch_of, pack_params, task_space_batch
from blfrun.domain import (
    CODE_BARRIER,
    CODE_BOX,
    CODE_NONFINITE,
    CODE_RESOLUTION,
    DOMAIN_OK,
    describe_code,
    first_violation,
)
from blfrun.packed_signals import SignalPack, pack_signals, signals_batch
from blfrun.robots.base import Robot
from blfrun.signals import ScalarSignal, Signal

if TYPE_CHECKING:
    from blfrun.barriers import Barrier

# the domain codes are blfrun.domain's; re-exported for the modules that import them from here
__all__ = ["LoopParams", "ClosedLoop", "DOMAIN_OK", "CODE_BARRIER", "CODE_BOX", "CODE_RESOLUTION",
           "CODE_NONFINITE", "describe_code"]  # fmt: skip


def _matvec(A: np.ndarray, x: np.ndarray) -> np.ndarray:
    """A x for one matrix and one vector."""
    return A @ x


def _batch_matvec(A: np.ndarray, x: np.ndarray) -> np.ndarray:
    """A x over matching leading batch axes."""
    return np.einsum("...ij,...j->...i", A, x)


def _quad(x: np.ndarray, A: np.ndarray, single: bool) -> np.ndarray:
    """xᵀ A x (A batched or one matrix)."""
    if single:
        return x @ A @ x
    return np.einsum("...i,...ij,...j->...", x, A, x)


def _rows(a: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """``a`` broadcast to ``shape`` as a C-contiguous, writeable float array. (Writeable: numba types a read-only
    array — a broadcast view — apart, and the compiled loops would be compiled twice, 0.7 s on a first use.)"""
    r = np.ascontiguousarray(np.broadcast_to(np.asarray(a, dtype=float), shape), dtype=float)
    return r if r.flags.writeable else r.copy()


@dataclass(frozen=True)
class LoopParams:
    """Numerical parameters of the closed loop (all SI, per task axis unless noted)."""

    origin: np.ndarray  # task-space origin in the base frame
    k_c: np.ndarray  # box half-widths
    k_m: np.ndarray
    k_v: np.ndarray
    k_k: np.ndarray  # admittance (12)
    beta: float
    saturation: str
    barrier: Barrier  # a builtin mode or a plugin's, resolved once by the build
    k_const: np.ndarray  # fixed limit of the constant barrier
    kappa_z: np.ndarray
    K_v: np.ndarray  # (n, n)
    Gamma: np.ndarray  # (p, p)
    sigma: float
    lam: float
    lam_inside: bool
    k_resolution: float  # smallest barrier limit double precision resolves here


class ClosedLoop:
    """The assembled closed loop of (1), (12), (13), (24), (30)–(33).

    Parameters
    ----------
    robot : Robot
        Plant (true parameters) and regressor.
    trajectory : Signal
        Desired trajectory x_d(t) in task coordinates.
    force : Signal
        Interaction force f_e(t) in task space.
    params : LoopParams
    """

    def __init__(self, robot: Robot, trajectory: Signal, force: Signal, params: LoopParams) -> None:
        self.robot, self.trajectory, self.force, self.params = robot, trajectory, force, params
        self.n, self.p = robot.n, robot.n_params
        self.Gamma_inv = np.linalg.inv(params.Gamma)
        self.pack = pack_params(params, robot.theta_true)  # the controller's parameters as the compiled code takes them
        self._axes_batch = axes_batch_of(params.barrier)  # the controller block with the barrier's limits
        self.t_stops = np.union1d(trajectory.breakpoints(), force.breakpoints())
        self._scalar: tuple[object, object, ScalarSignal, ScalarSignal] | None = None
        self._packed: tuple[object, object, SignalPack] | None = None
        self._evaluated = memo.Memo("ClosedLoop.evaluate", 1)  # the last single-state evaluation (see evaluate)

    # The evaluators of the trajectory and the force are rebuilt when either signal object was replaced (a copy
    # of the loop with a shifted force, as the sampled controller's measured force).
    def _scalar_signals(self) -> tuple[ScalarSignal, ScalarSignal]:
        """The trajectory and the force for the single-state fast path."""
        if self._scalar is None or self._scalar[0] is not self.trajectory or self._scalar[1] is not self.force:
            self._scalar = (self.trajectory, self.force, ScalarSignal(self.trajectory), ScalarSignal(self.force))
        return self._scalar[2], self._scalar[3]

    def _signal_pack(self) -> SignalPack:
        """The trajectory (signal 0) and force (signal 1) packed for compiled evaluation."""
        if self._packed is None or self._packed[0] is not self.trajectory or self._packed[1] is not self.force:
            self._packed = (self.trajectory, self.force, pack_signals([self.trajectory, self.force], self.n))
        return self._packed[2]

    # --- state layout ------------------------------------------------------------------------------
    @property
    def n_states(self) -> int:
        """Length of the state vector."""
        return 4 * self.n + self.p

    def split(self, y: np.ndarray) -> tuple[np.ndarray, ...]:
        """(q, q̇, ζ, ζ̇, θ̂) views of a state array (..., n_states)."""
        n = self.n
        return y[..., :n], y[..., n : 2 * n], y[..., 2 * n : 3 * n], y[..., 3 * n : 4 * n], y[..., 4 * n :]

    def initial_state(self, q0: np.ndarray, dq0: np.ndarray, theta_hat0: np.ndarray) -> np.ndarray:
        """State at t = 0 with ζ(0) = ζ̇(0) = 0 as (12) requires."""
        zero = np.zeros(self.n)
        return np.concatenate([q0, dq0, zero, zero, theta_hat0]).astype(float)

    # --- evaluation ----------------------------------------------------------------------------------
    def evaluate(self, t: np.ndarray | float, y: np.ndarray) -> dict[str, np.ndarray]:
        """Every signal of the loop at times ``t`` (shape (...)) and states ``y`` (shape (..., n_states)).

        Returns a dict of arrays keyed by the time-series column stems (``x``, ``z``, ``tau``, ``V_2`` …);
        ``dy`` is the right-hand side. Treat it as read-only: the last single-state evaluation is kept and
        returned again for the same time and state (the start test and the theory both evaluate the initial
        state).
        """
        t = np.asarray(t, dtype=float)
        y = np.asarray(y, dtype=float)
        single = t.ndim == 0 and y.ndim == 1  # one state: matmul instead of einsum, scalar signals
        if single:
            key = (float(t), y.tobytes(), memo.Identity(self.trajectory), memo.Identity(self.force))
            return self._evaluated.get(key, lambda: self._evaluate(t, y, single))
        return self._evaluate(t, y, single)

    def _evaluate(self, t: np.ndarray, y: np.ndarray, single: bool) -> dict[str, np.ndarray]:
        P, robot = self.params, self.robot
        mv = _matvec if single else _batch_matvec
        q, dq, zeta, dzeta, theta_hat = self.split(y)
        x = robot.fk(q) - P.origin
        J = robot.jacobian(q)
        Jinv = np.linalg.inv(J)
        dx = mv(J, dq)  # (3)
        if single:
            tf = float(t)
            traj1, force1 = self._scalar_signals()
            xd, dxd, ddxd = traj1.evaluate(tf)
            f_e = force1.evaluate(tf)[0]
        else:  # the compiled evaluation of the packed signals, over the flattened times
            sg = np.empty((4, t.size, self.n))
            signals_batch(self._signal_pack(), np.ascontiguousarray(t.reshape(-1)), self.n, sg)
            xd, dxd, ddxd, f_e = (a.reshape(*t.shape, self.n) for a in sg)
        # the controller block, per axis: (12), (13), (16)–(17), (20)–(22), (24), (33)
        batch, n, p = np.shape(x)[:-1], self.n, self.p
        m = int(np.prod(batch, dtype=int))

        def flat(a: np.ndarray, *tail: int) -> np.ndarray:  # (m, *tail) rows for the compiled loops
            return _rows(a, (*batch, *tail)).reshape(m, *tail)

        ax_out = np.empty((len(BATCH_FIELDS), m, n))
        self._axes_batch(self.pack, *(flat(a, n) for a in (x, dx, xd, dxd, ddxd, f_e, zeta, dzeta)), ax_out)
        ax = {k: ax_out[i].reshape(*batch, n) for i, k in enumerate(BATCH_FIELDS)}
        z, alpha, dalpha = ax["z"], ax["alpha"], ax["dalpha"]
        v = dx - alpha
        # Regressor (5) with φ1 = α̇, φ2 = α through joint space: v_r = J⁻¹α, a_r = J⁻¹(α̇ − J̇ v_r).
        Jdot = robot.jacobian_dot(q, dq)
        v_r = mv(Jinv, alpha)
        a_r = mv(Jinv, dalpha - mv(Jdot, v_r))
        Y, y0 = robot.regressor(q, dq, v_r, a_r)
        JinvT = np.swapaxes(Jinv, -1, -2)
        psi = JinvT @ Y  # (..., n, p)
        psi0 = mv(JinvT, y0)
        psi_theta_hat = mv(psi, theta_hat) + psi0
        # the controller block, task space: f (31), τ (32), dθ̂/dt (30)
        f, tau, dtheta_hat = (np.empty((m, k)) for k in (n, n, p))
        task_space_batch(self.pack, flat(psi, n, p), flat(psi_theta_hat, n), flat(v, n), flat(ax["weight"], n),
                         flat(f_e, n), flat(J, n, n), flat(theta_hat, p), np.empty(p), f, tau, dtheta_hat)  # fmt: skip
        f, tau, dtheta_hat = f.reshape(*batch, n), tau.reshape(*batch, n), dtheta_hat.reshape(*batch, p)
        JT = np.swapaxes(J, -1, -2)
        tau_e = mv(JT, f_e)  # f_e = J^{-T} τ_e (4)
        ddq = robot.forward_dynamics(q, dq, tau + tau_e)  # (1)
        # Lyapunov function (28) with the true M_x = J^{-T} M J^{-1} and θ̃ = θ̂ − θ.
        M = robot.mass_matrix(q)
        Mx = JinvT @ M @ Jinv
        theta_tilde = theta_hat - robot.theta_true
        V1 = ax["V1"].sum(axis=-1)
        V2 = V1 + 0.5 * _quad(v, Mx, single) + 0.5 * _quad(theta_tilde, self.Gamma_inv, single)
        # dV2/dt of (29) after the cancellations: Σ w(−κz − zS − z k̇/k) − vᵀK_v v − σ θ̃ᵀθ̂.
        dV2 = (
            (ax["weight"] * (-P.kappa_z * z - z * ax["S"] - z * ax["rate"])).sum(axis=-1)
            - _quad(v, P.K_v, single)
            - P.sigma * (theta_tilde @ theta_hat if single else np.einsum("...i,...i->...", theta_tilde, theta_hat))
        )
        dy = np.concatenate([dq, ddq, dzeta, ax["ddzeta"], dtheta_hat], axis=-1)
        return {
            "q": q, "dq": dq, "x": x, "dx": dx, "x_d": xd, "dx_d": dxd, "x_bar_r": xd + zeta,
            "x_r": ax["x_r"], "dx_r": ax["dx_r"], "ddx_r": ax["ddx_r"], "z": z, "k_a": ax["k_a"],
            "k_b": ax["k_b"], "xi": ax["xi"], "alpha": alpha, "dalpha": dalpha, "v": v, "f_e": f_e, "f": f,
            "tau": tau, "theta_hat": theta_hat, "V_1": V1, "V_2": V2, "dV_2": dV2, "dy": dy,
            "zeta": zeta, "dzeta": dzeta, "barrier_crossed": ax["crossed"] != 0.0,
            "barrier_unresolved": ax["unresolved"] != 0.0,
        }  # fmt: skip

    def domain_code(self, sig: dict[str, np.ndarray]) -> int:
        """0 when a single evaluated state is inside the loop's domain, else the first violation's code, in the
        order of :mod:`blfrun.domain` (the barrier flags are :func:`blfrun.barriers.terms`')."""
        finite = bool(all(np.all(np.isfinite(sig[k])) for k in ("x", "z", "dq")))
        outside = ~(np.abs(sig["x"]) < self.params.k_c)
        code = first_violation(finite, *(np.atleast_1d(a) for a in (sig["barrier_crossed"], outside,
                                                                      sig["barrier_unresolved"])))  # fmt: skip
        if code != DOMAIN_OK:
            return int(code)
        if not np.all(np.isfinite(sig["dy"])) or not np.isfinite(sig["V_2"]):
            return CODE_NONFINITE
        return DOMAIN_OK

    def rhs(self, t: float, y: np.ndarray, args: object, out: np.ndarray) -> int:
        """Right-hand side in the calling convention of :func:`blfrun.integrate.dopri5`."""
        with np.errstate(all="ignore"):
            sig = self.evaluate(t, y)
        code = self.domain_code(sig)
        if code == DOMAIN_OK:
            out[:] = sig["dy"]
        return code
