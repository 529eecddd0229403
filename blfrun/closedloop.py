"""The closed loop: robot + desired trajectory + force + admittance reference + barrier + controller.

:class:`ClosedLoop` holds the assembled pieces as plain arrays (:class:`LoopParams`) and evaluates every
signal of the loop at given times and states, vectorised over a leading batch axis. The same evaluation is
the right-hand side of the reference engine and the post-processing of every engine, so the time series a
run writes are computed by one readable implementation of the equations.

State vector: y = [q (n), q̇ (n), ζ (n), ζ̇ (n), θ̂ (p)].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from blfrun.barriers import barrier_limits, barrier_terms
from blfrun.controller import adaptation_rate, control_force, stabilizing_function
from blfrun.reference import admittance_acceleration, shape_reference
from blfrun.robots.base import Robot
from blfrun.signals import ScalarSignal, Signal

__all__ = ["LoopParams", "ClosedLoop", "DOMAIN_OK", "describe_code"]

DOMAIN_OK = 0
# Domain codes reported by the right-hand side (coordinate i is 0-based in the code).
CODE_BARRIER = 1  # 1 + i: |ξ_i| ≥ 1 or a non-positive barrier limit
CODE_BOX = 100  # 100 + i: |x_i| ≥ k_c,i
CODE_RESOLUTION = 200  # 200 + i: a barrier limit below what double precision resolves
CODE_NONFINITE = 300


def describe_code(code: int) -> tuple[str, int | None]:
    """Map a domain code to (status, 0-based coordinate or None)."""
    if CODE_BARRIER <= code < CODE_BOX:
        return "barrier-crossed", code - CODE_BARRIER
    if CODE_BOX <= code < CODE_RESOLUTION:
        return "barrier-crossed", code - CODE_BOX
    if CODE_RESOLUTION <= code < CODE_NONFINITE:
        return "precision-lost", code - CODE_RESOLUTION
    return "non-finite", None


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
    barrier: str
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
        self.t_stops = np.union1d(trajectory.breakpoints(), force.breakpoints())
        self._traj1, self._force1 = ScalarSignal(trajectory), ScalarSignal(force)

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
        ``dy`` is the right-hand side.
        """
        P, robot = self.params, self.robot
        t = np.asarray(t, dtype=float)
        y = np.asarray(y, dtype=float)
        single = t.ndim == 0 and y.ndim == 1  # one state: matmul instead of einsum, scalar signals
        mv = _matvec if single else _batch_matvec
        q, dq, zeta, dzeta, theta_hat = self.split(y)
        x = robot.fk(q) - P.origin
        J = robot.jacobian(q)
        Jinv = np.linalg.inv(J)
        dx = mv(J, dq)  # (3)
        if single:
            tf = float(t)
            xd, dxd, ddxd = self._traj1.evaluate(tf)
            f_e = self._force1.evaluate(tf)[0]
        else:
            xd, dxd, ddxd = self.trajectory.evaluate(t)
            f_e = self.force.value(t)
        ddzeta = admittance_acceleration(zeta, dzeta, f_e, P.k_m, P.k_v, P.k_k)  # (12)
        ref = shape_reference(xd + zeta, dxd + dzeta, ddxd + ddzeta, P.k_c, P.beta, P.saturation)  # (13)
        lim = barrier_limits(ref, P.barrier, P.k_const)  # (16)–(17)
        z = x - ref.x_r
        dz = dx - ref.dx_r
        bt = barrier_terms(z, lim, P.barrier)  # (20)–(22)
        stab = stabilizing_function(z, dz, ref.dx_r, ref.ddx_r, lim, P.kappa_z, P.lam, P.lam_inside)  # (24)
        v = dx - stab.alpha
        g = -bt.weight  # (33)
        # Regressor (5) with φ1 = α̇, φ2 = α through joint space: v_r = J⁻¹α, a_r = J⁻¹(α̇ − J̇ v_r).
        Jdot = robot.jacobian_dot(q, dq)
        v_r = mv(Jinv, stab.alpha)
        a_r = mv(Jinv, stab.dalpha - mv(Jdot, v_r))
        Y, y0 = robot.regressor(q, dq, v_r, a_r)
        JinvT = np.swapaxes(Jinv, -1, -2)
        psi = JinvT @ Y  # (..., n, p)
        psi0 = mv(JinvT, y0)
        psi_theta_hat = mv(psi, theta_hat) + psi0
        f = control_force(v, psi_theta_hat, g, f_e, P.K_v)  # (31)
        JT = np.swapaxes(J, -1, -2)
        tau = mv(JT, f)  # (32)
        dtheta_hat = adaptation_rate(psi, v, theta_hat, P.Gamma, P.sigma)  # (30), corrected sign
        tau_e = mv(JT, f_e)  # f_e = J^{-T} τ_e (4)
        ddq = robot.forward_dynamics(q, dq, tau + tau_e)  # (1)
        # Lyapunov function (28) with the true M_x = J^{-T} M J^{-1} and θ̃ = θ̂ − θ.
        M = robot.mass_matrix(q)
        Mx = JinvT @ M @ Jinv
        theta_tilde = theta_hat - robot.theta_true
        V1 = bt.V1.sum(axis=-1)
        V2 = V1 + 0.5 * _quad(v, Mx, single) + 0.5 * _quad(theta_tilde, self.Gamma_inv, single)
        # dV2/dt of (29) after the cancellations: Σ w(−κz − zS − z k̇/k) − vᵀK_v v − σ θ̃ᵀθ̂.
        dV2 = (
            (bt.weight * (-P.kappa_z * z - z * stab.S - z * bt.rate)).sum(axis=-1)
            - _quad(v, P.K_v, single)
            - P.sigma * (theta_tilde @ theta_hat if single else np.einsum("...i,...i->...", theta_tilde, theta_hat))
        )
        dy = np.concatenate([dq, ddq, dzeta, ddzeta, dtheta_hat], axis=-1)
        return {
            "q": q, "dq": dq, "x": x, "dx": dx, "x_d": xd, "dx_d": dxd, "x_bar_r": xd + zeta,
            "x_r": ref.x_r, "dx_r": ref.dx_r, "ddx_r": ref.ddx_r, "z": z, "k_a": lim.k_a, "k_b": lim.k_b,
            "xi": bt.xi, "alpha": stab.alpha, "dalpha": stab.dalpha, "v": v, "f_e": f_e, "f": f,
            "tau": tau, "theta_hat": theta_hat, "V_1": V1, "V_2": V2, "dV_2": dV2, "dy": dy,
            "zeta": zeta, "dzeta": dzeta,
        }  # fmt: skip

    def domain_code(self, sig: dict[str, np.ndarray]) -> int:
        """0 when a single evaluated state is inside the loop's domain, else the first violation's code."""
        P = self.params
        if not (np.all(np.isfinite(sig["x"])) and np.all(np.isfinite(sig["z"])) and np.all(np.isfinite(sig["dq"]))):
            return CODE_NONFINITE
        if P.barrier != "none":
            bad = (sig["k_a"] <= 0) | (sig["k_b"] <= 0) | ~(np.abs(sig["xi"]) < 1.0)
            if bad.any():
                return CODE_BARRIER + int(np.argmax(bad))
        out = ~(np.abs(sig["x"]) < P.k_c)
        if out.any():
            return CODE_BOX + int(np.argmax(out))
        if P.barrier == "time-varying":
            low = np.minimum(sig["k_a"], sig["k_b"]) < P.k_resolution
            if low.any():
                return CODE_RESOLUTION + int(np.argmax(low))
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
