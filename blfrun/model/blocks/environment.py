"""The environment block: the interaction force of elements that depend on time and the robot's state.

Contract: f_e(t, x, ẋ) = f_prescribed(t) + Σ_k f_k(t, x, ẋ). The prescribed profile (``[force]``: pulse, step,
sinusoid, CSV, …) is the state-independent case, evaluated by the caller from its packed signal as before; the
elements of ``[[environment]]`` (:mod:`blfrun.scenario.elements`) are added by :func:`environment_force`, which
stage A of :mod:`blfrun.model.stages` calls first: so the admittance model (12), the control force (31) and
τ_e = Jᵀf_e (4) all receive the same f_e, in every engine that runs the stages (numpy, compiled chain). Each element
kind is a run-time code of the packed record (fields ``env_*`` of
:func:`blfrun.model.blocks.controller.loop_dtype`), as the barrier's and the controller's are: one compiled source
for every kind. One frozen :class:`Environment` per scenario carries the elements (in the loop's task frame, the
box centre), the a-priori bound of their force over the box (Assumption 2, :meth:`Environment.bound`) and the
reasons an engine cannot run them. See docs/architecture.md, "Add an environment".
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from blfrun.core.sections import per_axis
from blfrun.runtime.jitcache import BLOCK_JIT
from blfrun.scenario.elements import MAX_ELEMENTS

__all__ = ["ELEMENT_CODES", "SPRING_CODE", "WALL_KV_CODE", "WALL_HC_CODE", "HUMAN_CODE", "Element", "Environment",
           "NO_ENVIRONMENT", "environment_force", "min_jerk", "MAX_ELEMENTS"]  # fmt: skip

#: the integer the compiled stages switch on, per element ``kind`` (a wall per contact law; 0: an unused slot)
ELEMENT_CODES = {"spring": 1, "wall/kelvin-voigt": 2, "wall/hunt-crossley": 3, "human": 4}
SPRING_CODE = ELEMENT_CODES["spring"]
WALL_KV_CODE = ELEMENT_CODES["wall/kelvin-voigt"]
WALL_HC_CODE = ELEMENT_CODES["wall/hunt-crossley"]
HUMAN_CODE = ELEMENT_CODES["human"]


def min_jerk(t, t0: float, T: float):
    """The minimum-jerk profile s(τ) = 10τ³ − 15τ⁴ + 6τ⁵ of τ = (t − t0)/T clipped to [0, 1] (Flash & Hogan 1985),
    and ds/dt: (s, ṡ). Numpy (arrays of t) and compiled (a float t) alike."""
    tau = np.minimum(np.maximum((t - t0) / T, 0.0), 1.0)
    tau2 = tau * tau
    s = tau2 * tau * (10.0 + tau * (-15.0 + 6.0 * tau))
    ds = 30.0 * tau2 * (1.0 - tau) * (1.0 - tau) / T
    return s, ds


_min_jerk = njit(**BLOCK_JIT, inline="always")(min_jerk)


@dataclass(frozen=True)
class Element:
    """One element, resolved for n task axes in the loop's frame (relative to the box centre).

    Attributes
    ----------
    kind : str
        ``spring``, ``wall/kelvin-voigt`` or ``wall/hunt-crossley`` (:data:`ELEMENT_CODES`).
    anchor : ndarray (n,)
        The spring's anchor, or a point of the wall's plane (m, the loop's frame).
    stiffness, damping : ndarray (n,)
        The spring's K (N/m) and B (N·s/m) per axis; a wall's k and b (or λ) on every entry.
    normal : ndarray (n,)
        A wall's unit normal, from the wall into free space (zeros for a spring).
    exponent : float
        Hunt–Crossley's n (1 otherwise).
    target, t_start, duration
        A human's target (m, the loop's frame; ``anchor`` is the intended path's start), when it starts to move
        (s) and for how long (s).
    """

    kind: str
    anchor: np.ndarray
    stiffness: np.ndarray
    damping: np.ndarray
    normal: np.ndarray | None = None
    exponent: float = 1.0
    target: np.ndarray | None = None
    t_start: float = 0.0
    duration: float = 1.0

    @property
    def code(self) -> int:
        return ELEMENT_CODES[self.kind]

    @property
    def wall(self) -> bool:
        return self.kind.startswith("wall/")

    def penetration(self, x: np.ndarray) -> np.ndarray:
        """A wall's penetration δ = (point − x)·n̂ at task positions (..., n) (> 0: in contact)."""
        return np.einsum("...i,i->...", self.anchor - np.asarray(x, dtype=float), self.normal)

    def intended(self, t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """A human's intended position x_h*(t) and velocity at times ``t`` (...,) → (..., n) each."""
        s, ds = min_jerk(np.asarray(t, dtype=float)[..., None], self.t_start, self.duration)
        return self.anchor + (self.target - self.anchor) * s, (self.target - self.anchor) * ds

    def force(self, x: np.ndarray, dx: np.ndarray, t: np.ndarray | float = 0.0) -> np.ndarray:
        """The element's force at task positions ``x`` and velocities ``dx`` (..., n) and times ``t`` (...,) (numpy;
        the tests' oracle and the report's): K (anchor − x) − B ẋ for a spring; max(0, F(δ, δ̇)) n̂ in contact
        (δ > 0) for a wall; K_h (x_h*(t) − x) + B_h (ẋ_h*(t) − ẋ) for a human."""
        x, dx = np.asarray(x, dtype=float), np.asarray(dx, dtype=float)
        if self.kind == "human":
            xh, dxh = self.intended(t)
            return self.stiffness * (xh - x) + self.damping * (dxh - dx)
        if not self.wall:
            return self.stiffness * (self.anchor - x) - self.damping * dx
        d = self.penetration(x)
        dd = -np.einsum("...i,i->...", dx, self.normal)
        k, b = self.stiffness[0], self.damping[0]
        with np.errstate(invalid="ignore"):
            dn = np.where(d > 0, np.maximum(d, 0.0) ** self.exponent, 0.0)
            F = k * d + b * dd if self.kind == "wall/kelvin-voigt" else k * dn + b * dn * dd
        F = np.where(d > 0, np.maximum(F, 0.0), 0.0)  # unilateral, never adhesive
        return F[..., None] * self.normal

    def settled_force(self, x_d: np.ndarray, k_k: np.ndarray) -> np.ndarray:
        """The contact force magnitude a Kelvin–Voigt wall and the admittance model (12) settle to with the
        desired position at rest at ``x_d`` (..., n) and the reference tracked: at rest ζ = f_e/k_k, so with
        x = x_d + ζ the wall and the admittance are springs in series along n̂,
        F = max(0, δ_d) k_e k_n / (k_e + k_n), δ_d = (point − x_d)·n̂, k_n = 1/Σ n̂_i²/k_k,i (the saturation (13)
        left out); NaN for a Hunt–Crossley wall (no closed form)."""
        if self.kind != "wall/kelvin-voigt":
            return np.full(np.shape(x_d)[:-1], np.nan)
        k_n = 1.0 / float(np.sum(self.normal**2 / np.asarray(k_k, dtype=float)))
        k_e = float(self.stiffness[0])
        return np.maximum(self.penetration(x_d), 0.0) * k_e * k_n / (k_e + k_n)

    def bound(self, k_c: np.ndarray) -> tuple[np.ndarray | None, str | None]:
        """A bound of |f_i| on each axis for every x in the box |x_i| < k_c,i, or (None, why there is none)."""
        if np.any(self.damping > 0):
            term = {"spring": "B·ẋ", "human": "B_h·(ẋ_h* − ẋ)", "wall/kelvin-voigt": "b·δ̇"}.get(self.kind, "λ·δⁿ·δ̇")
            return None, (f"the {self.kind.split('/')[0]}'s damping force {term} has no a-priori bound (no bound of "
                          "ẋ is known before the run)")  # fmt: skip
        if self.kind == "human":  # x_h* runs monotonically from the start to the target: between the two
            return self.stiffness * (np.maximum(np.abs(self.anchor), np.abs(self.target)) + k_c), None
        if not self.wall:
            return self.stiffness * (np.abs(self.anchor) + k_c), None
        # δ is linear in x: its largest value over the box is at a corner, (point·n̂) + Σ|n̂_i| k_c,i
        deepest = max(0.0, float(self.anchor @ self.normal + np.abs(self.normal) @ k_c))
        return self.stiffness[0] * deepest**self.exponent * np.abs(self.normal), None


def _no(n: int = 0) -> tuple[Element, ...]:
    return ()


@dataclass(frozen=True)
class Environment:
    """The scenario's environment elements (empty: the prescribed force alone, the paper's setting)."""

    elements: tuple[Element, ...] = field(default_factory=_no)

    @classmethod
    def of(cls, sections, n: int, shift: np.ndarray, x0: np.ndarray | None = None) -> Environment:
        """The environment of the ``[[environment]]`` list for n task axes; positions given from ``task.origin`` are
        moved into the loop's frame (the box centre, ``shift`` from the origin); ``x0`` (the loop's frame) is a
        human's default start.

        Raises
        ------
        ValueError
            Naming the key, when a per-axis value does not have n values.
        """
        out = []
        shift = np.asarray(shift, dtype=float)
        for k, s in enumerate(sections):
            key = f"environment[{k}]"
            if s.kind == "human":
                start = (np.zeros(n) if x0 is None else np.asarray(x0, dtype=float)) if s.start is None else \
                    per_axis(s.start, n, f"{key}.start") - shift
                out.append(Element("human", start, per_axis(s.stiffness, n, f"{key}.stiffness"),
                                   per_axis(s.damping, n, f"{key}.damping"),
                                   target=per_axis(s.target, n, f"{key}.target") - shift, t_start=s.t_start,
                                   duration=s.duration))  # fmt: skip
                continue
            if s.kind == "spring":
                out.append(Element(s.kind, per_axis(s.anchor, n, f"{key}.anchor") - shift,
                                   per_axis(s.stiffness, n, f"{key}.stiffness"),
                                   per_axis(s.damping, n, f"{key}.damping")))  # fmt: skip
                continue
            normal = per_axis(s.normal, n, f"{key}.normal")
            length = float(np.linalg.norm(normal))
            if not (length > 0.0 and np.isfinite(length)):
                raise ValueError(f"{key}.normal: the wall's normal is zero: give the direction from the wall into "
                                 "free space")  # fmt: skip
            out.append(Element(f"wall/{s.model}", per_axis(s.point, n, f"{key}.point") - shift,
                               np.full(n, s.stiffness), np.full(n, s.damping), normal / length,
                               s.exponent if s.model == "hunt-crossley" else 1.0))  # fmt: skip
        return cls(tuple(out))

    def __bool__(self) -> bool:
        return bool(self.elements)

    def breakpoints(self) -> np.ndarray:
        """Times where an element's force changes its law: a human's start and end of the intended move.

        The integration stops there (:attr:`blfrun.model.loop.ClosedLoop.t_stops`), so that the move is integrated
        as its own piece: a move much shorter than a step (its damping term B_h·ẋ_h* an impulse of B_h·(target −
        start)) would otherwise fall between the stages of one step and be missed, or caught by one engine only.
        """
        times = [t for e in self.elements if e.kind == "human" for t in (e.t_start, e.t_start + e.duration)]
        return np.unique(np.asarray(times, dtype=float))

    def force(self, x: np.ndarray, dx: np.ndarray, t: np.ndarray | float = 0.0) -> np.ndarray:
        """Σ_k f_k at task positions and velocities (..., n) in the loop's frame and times ``t`` (...,) (numpy)."""
        x = np.asarray(x, dtype=float)
        total = np.zeros(np.broadcast_shapes(x.shape, np.shape(dx)))
        for e in self.elements:
            total = total + e.force(x, dx, t)
        return total

    def bound(self, k_c: np.ndarray) -> tuple[float, str | None]:
        """F of Assumption 2 for the elements' sum over the box: (‖per-axis bounds‖, None), or (nan, why not).

        Valid while x stays in the box — which is what Theorem 1's argument keeps on the whole horizon: up to the
        first exit the force is within this bound, so the theorem's conclusion holds up to it, and by continuity
        there is no exit.
        """
        k_c = np.asarray(k_c, dtype=float)
        per_axis_bound = np.zeros_like(k_c)
        for k, e in enumerate(self.elements):
            b, why = e.bound(k_c)
            if b is None:
                return math.nan, f"environment[{k}]: {why}"
            per_axis_bound += b
        return float(np.linalg.norm(per_axis_bound)), None

    def compiled_reason(self, closed_form: bool) -> str | None:
        """Why a compiled kernel cannot run these elements, or None: every kernel runs them, through
        :func:`environment_force` (the chain kernel's stage A, the two-link kernel's closed form)."""
        return None

    def packed(self, n: int) -> dict[str, np.ndarray | int]:
        """The ``env_*`` fields of the packed record (:func:`blfrun.model.blocks.controller.loop_dtype`)."""
        kinds = np.zeros(MAX_ELEMENTS, np.int64)
        exponent, t0, T = np.ones(MAX_ELEMENTS), np.zeros(MAX_ELEMENTS), np.ones(MAX_ELEMENTS)
        anchor, K, B, normal, target = (np.zeros((MAX_ELEMENTS, n)) for _ in range(5))
        for k, e in enumerate(self.elements):
            kinds[k], anchor[k], K[k], B[k], exponent[k] = e.code, e.anchor, e.stiffness, e.damping, e.exponent
            t0[k], T[k] = e.t_start, e.duration
            if e.normal is not None:
                normal[k] = e.normal
            if e.target is not None:
                target[k] = e.target
        return {"env_count": len(self.elements), "env_kind": kinds, "env_anchor": anchor, "env_K": K, "env_B": B,
                "env_normal": normal, "env_exp": exponent, "env_target": target, "env_t0": t0, "env_T": T}


#: the default: no element (a :class:`~blfrun.model.loop.LoopParams` built without one)
NO_ENVIRONMENT = Environment()


@njit(**BLOCK_JIT, inline="always")
def environment_force(P, t, x, dx, out):
    """Add the elements' force at time ``t``, task position ``x`` and velocity ``dx`` (the loop's frame) to ``out``
    (the prescribed f_e(t), written by the caller). ``P`` is the packed record; its ``env_count`` is 0 for a
    scenario without ``[[environment]]``, and nothing is added."""
    for k in range(P.env_count):
        kind = P.env_kind[k]
        if kind == SPRING_CODE:  # a virtual spring–damper: K (anchor − x) − B ẋ
            for i in range(out.shape[0]):
                out[i] += P.env_K[k, i] * (P.env_anchor[k, i] - x[i]) - P.env_B[k, i] * dx[i]
        elif kind == HUMAN_CODE:  # a hand's impedance around its minimum-jerk path: K_h(x_h* − x) + B_h(ẋ_h* − ẋ)
            sj, dsj = _min_jerk(t, P.env_t0[k], P.env_T[k])
            for i in range(out.shape[0]):
                move = P.env_target[k, i] - P.env_anchor[k, i]
                out[i] += (P.env_K[k, i] * (P.env_anchor[k, i] + move * sj - x[i])
                           + P.env_B[k, i] * (move * dsj - dx[i]))  # fmt: skip
        elif kind == WALL_KV_CODE or kind == WALL_HC_CODE:  # unilateral contact with a plane, along n̂
            d = 0.0  # penetration δ = (point − x)·n̂ and its rate δ̇ = −ẋ·n̂
            dd = 0.0
            for i in range(out.shape[0]):
                d += (P.env_anchor[k, i] - x[i]) * P.env_normal[k, i]
                dd -= dx[i] * P.env_normal[k, i]
            if d > 0.0:
                if kind == WALL_KV_CODE:  # Kelvin–Voigt: k δ + b δ̇
                    F = P.env_K[k, 0] * d + P.env_B[k, 0] * dd
                else:  # Hunt–Crossley: k δⁿ + λ δⁿ δ̇
                    dn = d ** P.env_exp[k]
                    F = P.env_K[k, 0] * dn + P.env_B[k, 0] * dn * dd
                if F > 0.0:  # never adhesive: a wall pushes, it does not pull
                    for i in range(out.shape[0]):
                        out[i] += F * P.env_normal[k, i]
