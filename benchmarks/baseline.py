"""The baseline of the benchmarks: the closed loop written the way a researcher writes it for solve_ivp.

A plain numpy right-hand side of the paper's closed loop (two-link arm (45), circle (46), raised-cosine
force pulse (47), admittance (12), soft saturation (13), time-varying BLF (16)–(22), α (24) with λ inside the
root and its exact derivative, g (33), f (31), τ (32), adaptation dθ̂/dt = −Γ(ψᵀv + σθ̂)), integrated with
``scipy.integrate.solve_ivp(method="RK45", rtol=1e-8, atol=1e-10)``. Nothing is precomputed beyond the
parameters, every call builds its small matrices with ``np.array`` and inverts with ``np.linalg``: the
"obvious" implementation, independent of blfrun's own code (it reads only the scenario's numbers), so it is
also a third check of the equations (``check_against_reference``).
"""

from __future__ import annotations

import math
import time

import numpy as np
from scipy.integrate import solve_ivp

__all__ = ["PaperLoop", "run_baseline", "check_against_reference"]


class PaperLoop:
    """The paper's closed loop (Section IV) with the numbers of a paper-type scenario."""

    def __init__(self, scenario) -> None:
        s = scenario
        if (s.robot.kind, s.trajectory.kind, s.force.kind) != ("twolink", "circle", "pulse"):
            raise ValueError("the baseline implements the paper's robot, circle and pulse only")
        c = s.controller
        if (s.reference.saturation, c.barrier, c.lambda_placement) != ("soft", "time-varying", "inside"):
            raise ValueError("the baseline implements soft saturation, the time-varying BLF and λ inside")
        self.l1, self.l2 = s.robot.lengths
        self.m1, self.m2 = s.robot.masses
        self.grav = np.array(s.robot.gravity, dtype=float)
        self.origin = np.array(s.task.origin, dtype=float)
        self.kc = np.broadcast_to(np.array(0.15 if s.task.k_c is None else s.task.k_c, dtype=float), (2,))
        a = s.admittance
        self.km, self.kv, self.kk = (np.broadcast_to(np.array(v, dtype=float), (2,)) for v in (a.k_m, a.k_v, a.k_k))
        self.beta = s.reference.beta
        self.kz = np.broadcast_to(np.array(c.kappa_z, dtype=float), (2,))
        self.Kv = np.array(c.K_v, dtype=float) if isinstance(c.K_v, list) and isinstance(c.K_v[0], list) \
            else np.diag(np.broadcast_to(np.array(c.K_v, dtype=float), (2,)))  # fmt: skip
        self.Gamma = np.array(c.Gamma, dtype=float) if isinstance(c.Gamma, list) and isinstance(c.Gamma[0], list) \
            else np.diag(np.broadcast_to(np.array(c.Gamma, dtype=float), (2,)))  # fmt: skip
        self.sigma, self.lam = c.sigma, c.lam
        tr = s.trajectory
        self.center = np.broadcast_to(np.array(tr.center, dtype=float), (2,))
        self.r, self.w, self.ph = tr.radius, tr.omega, tr.phase
        f = s.force
        self.fa = np.broadcast_to(np.array(f.amplitude, dtype=float), (2,))
        self.t0, self.rise, self.hold, self.fall = f.onset, f.rise, f.hold, f.fall

    def desired(self, t):
        """x_d, ẋ_d, ẍ_d of the circle (46)."""
        a = self.w * t + self.ph
        c, s = math.cos(a), math.sin(a)
        xd = self.center + self.r * np.array([c, s])
        dxd = self.r * self.w * np.array([-s, c])
        ddxd = -self.r * self.w**2 * np.array([c, s])
        return xd, dxd, ddxd

    def force(self, t):
        """The raised-cosine pulse (47)."""
        t1 = self.t0 + self.rise
        t2 = t1 + self.hold
        t3 = t2 + self.fall
        if t < self.t0 or t >= t3:
            return np.zeros(2)
        if t < t1:
            return self.fa * (1 - math.cos(math.pi * (t - self.t0) / self.rise))
        if t < t2:
            return 2 * self.fa
        return self.fa * (1 + math.cos(math.pi * (t - t2) / self.fall))

    def __call__(self, t, y):
        l1, l2, m1, m2 = self.l1, self.l2, self.m1, self.m2
        q, dq, zeta, dzeta, th = y[0:2], y[2:4], y[4:6], y[6:8], y[8:10]
        c1, s1 = np.cos(q[0]), np.sin(q[0])
        c12, s12 = np.cos(q[0] + q[1]), np.sin(q[0] + q[1])
        c2, s2 = np.cos(q[1]), np.sin(q[1])
        x = np.array([l1 * c1 + l2 * c12, l1 * s1 + l2 * s12]) - self.origin
        J = np.array([[-l1 * s1 - l2 * s12, -l2 * s12], [l1 * c1 + l2 * c12, l2 * c12]])
        w1, w12 = dq[0], dq[0] + dq[1]
        Jdot = np.array([[-l1 * c1 * w1 - l2 * c12 * w12, -l2 * c12 * w12],
                         [-l1 * s1 * w1 - l2 * s12 * w12, -l2 * s12 * w12]])  # fmt: skip
        Jinv = np.linalg.inv(J)
        dx = J @ dq
        xd, dxd, ddxd = self.desired(t)
        fe = self.force(t)
        # admittance (12)
        ddzeta = (fe - self.kv * dzeta - self.kk * zeta) / self.km
        xb, dxb, ddxb = xd + zeta, dxd + dzeta, ddxd + ddzeta
        # soft saturation (13) and the barrier limits k_a = k_c + x_r, k_b = k_c − x_r (16)–(17)
        kc, beta = self.kc, self.beta
        gam = (1 - beta) * kc
        xr, dxr, ddxr, ka, kb = (np.zeros(2) for _ in range(5))
        for i in range(2):
            if abs(xb[i]) <= beta * kc[i]:
                xr[i], dxr[i], ddxr[i] = xb[i], dxb[i], ddxb[i]
                ka[i], kb[i] = kc[i] + xr[i], kc[i] - xr[i]
            else:
                sg = np.sign(xb[i])
                e = np.exp(-(abs(xb[i]) - beta * kc[i]) / gam[i])
                xr[i] = sg * (gam[i] * (1 - e) + beta * kc[i])
                dxr[i] = e * dxb[i]
                ddxr[i] = -sg * e / gam[i] * dxb[i] ** 2 + e * ddxb[i]
                # the near face is γe away (computed directly: k_c − x_r would cancel)
                ka[i] = gam[i] * e if sg < 0 else kc[i] + xr[i]
                kb[i] = gam[i] * e if sg > 0 else kc[i] - xr[i]
        dka, dkb, ddka, ddkb = dxr, -dxr, ddxr, -ddxr
        z = x - xr
        dz = dx - dxr
        k = np.where(z > 0, kb, ka)
        xi = z / k
        # α (24) with λ inside the root, and α̇
        ra, rb = dka / ka, dkb / kb
        S = np.sqrt(ra**2 + rb**2 + self.lam)
        dS = (ra * (ddka / ka - ra**2) + rb * (ddkb / kb - rb**2)) / S
        alpha = -self.kz * z + dxr - z * S
        dalpha = -self.kz * dz + ddxr - dz * S - z * dS
        v = dx - alpha
        g = -xi / (k * (1 - xi**2))  # (33)
        # regressor (5) through joint space, θ = [m1, m2]
        vr = Jinv @ alpha
        ar = Jinv @ (dalpha - Jdot @ vr)
        M1 = np.array([[l1**2, 0.0], [0.0, 0.0]])
        M2 = np.array([[l1**2 + l2**2 + 2 * l1 * l2 * c2, l2**2 + l1 * l2 * c2], [l2**2 + l1 * l2 * c2, l2**2]])
        h = l1 * l2 * s2
        C2 = np.array([[-h * dq[1], -h * (dq[0] + dq[1])], [h * dq[0], 0.0]])
        J1 = np.array([[-l1 * s1, 0.0], [l1 * c1, 0.0]])
        G1, G2 = -J1.T @ self.grav, -J.T @ self.grav
        Y = np.column_stack([M1 @ ar + G1, M2 @ ar + C2 @ vr + G2])
        psi = Jinv.T @ Y
        f = -self.Kv @ v + psi @ th + g - fe  # (31)
        tau = J.T @ f  # (32)
        dth = -self.Gamma @ (psi.T @ v + self.sigma * th)
        # plant (1) with the true masses
        M = m1 * M1 + m2 * M2
        ddq = np.linalg.solve(M, tau + J.T @ fe - m2 * C2 @ dq - (m1 * G1 + m2 * G2))
        return np.concatenate([dq, ddq, dzeta, ddzeta, dth])


def run_baseline(setup, scenario, rtol: float = 1e-8, atol: float = 1e-10):
    """Integrate a set-up (built from ``scenario``: the model does not carry it) with the baseline; returns
    (solve_ivp result, wall time in s)."""
    f = PaperLoop(scenario)
    t_out = setup.t_out
    t0 = time.perf_counter()
    sol = solve_ivp(f, (t_out[0], t_out[-1]), setup.y0, method="RK45", t_eval=t_out, rtol=rtol, atol=atol)
    return sol, time.perf_counter() - t0


def check_against_reference(setup, scenario, n: int = 200, seed: int = 0) -> float:
    """Largest relative difference between the baseline and ClosedLoop.rhs on random in-domain states."""
    f = PaperLoop(scenario)
    rng = np.random.default_rng(seed)
    worst = 0.0
    out = np.zeros(len(setup.y0))
    for _ in range(n):
        t = rng.uniform(0.0, setup.t_out[-1])
        y = setup.y0 + np.r_[rng.normal(0, 0.05, 2), rng.normal(0, 0.3, 2), rng.normal(0, 0.01, 2),
                             rng.normal(0, 0.05, 2), rng.normal(1, 1, 2)]  # fmt: skip
        if setup.loop.rhs(t, y, None, out) != 0:
            continue
        d = f(t, y)
        worst = max(worst, float(np.max(np.abs(d - out)) / np.max(np.abs(out))))
    return worst
