"""Scalar metrics of a run, from the output samples and the logged integration steps."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from blfrun.model.blocks.environment import Environment
    from blfrun.scenario.frame import TaskFrame

__all__ = ["compute_metrics", "contact_metrics"]


def _per_axis_min(a: np.ndarray) -> list[float]:
    return np.min(a, axis=0).tolist() if len(a) else []


def compute_metrics(sig: dict[str, np.ndarray], frame: TaskFrame, final: dict[str, np.ndarray]) -> dict:
    """Metrics of ``summary.json``.

    Parameters
    ----------
    sig : dict
        Signals evaluated at every output sample *and* every accepted step (time order irrelevant), so that
        extrema between samples are not missed. Positions in the task frame.
    frame : TaskFrame
        The task frame and the box [lo, hi] in it: ``max_abs_x`` is the largest |x_i| from the task origin,
        ``min_constraint_margin`` the smallest distance to a face, min(hi − x, x − lo) (k_c − |x| for a symmetric
        box, to the bit).
    final : dict
        Signals at the last state of the run.
    """
    x, z = sig["x"], sig["z"]
    return {
        "max_abs_x": np.max(np.abs(x), axis=0).tolist(),
        "min_constraint_margin": _per_axis_min(frame.margin(x)),
        "min_barrier_margin_upper": _per_axis_min(sig["k_b"] - z),
        "min_barrier_margin_lower": _per_axis_min(z + sig["k_a"]),
        "min_k_b": _per_axis_min(sig["k_b"]),
        "min_k_a": _per_axis_min(sig["k_a"]),
        "max_abs_xi": np.max(np.abs(sig["xi"]), axis=0).tolist(),
        "max_abs_z": np.max(np.abs(z), axis=0).tolist(),
        "tracking_error_final": float(np.linalg.norm(final["x"] - final["x_d"])),
        "reference_error_final": float(np.linalg.norm(final["z"])),
        "theta_hat_final": np.asarray(final["theta_hat"]).tolist(),
        "max_abs_tau": np.max(np.abs(sig["tau"]), axis=0).tolist(),
        "V2_final": float(final["V_2"]),
        "V2_max": float(np.max(sig["V_2"])),
    }


def contact_metrics(t: np.ndarray, sig: dict[str, np.ndarray], frame: TaskFrame, environment: Environment,
                    wall_forces: np.ndarray | None = None, k_k: np.ndarray | None = None) -> dict[str, list]:
    """The contact of the end effector with each wall of ``environment`` over the run (none without walls), from
    the same signals as :func:`compute_metrics` (samples and accepted steps at the times ``t``, put in time order
    here).

    Each metric is a list with one value per wall, in ``[[environment]]`` order: ``contact_max_penetration`` (m,
    the largest δ), ``contact_peak_force`` (N, the largest ‖f‖ of the wall's law at the evaluated states, or of
    ``wall_forces``, one column per wall at the times ``t``, when an engine's contact solver gave them),
    ``contact_time`` (s, the time with δ > 0, the trapezoid of the indicator), ``contact_onsets`` (contacts made;
    a start in contact is refused by build), ``contact_losses`` (contacts lost after an onset: a wall pressed on
    and held gives 1 onset and 0 or 1 loss; bouncing gives more) and, with the admittance stiffness ``k_k``,
    ``contact_force_error`` (N, the force-regulation error: the root mean square, over the evaluated states in
    contact — samples and steps alike, not weighted by time —, of the contact force minus what the wall and the
    admittance model settle to on x_d,
    :meth:`~blfrun.model.blocks.environment.Element.settled_force`; NaN without a sample in contact or for a
    Hunt–Crossley wall).
    """
    walls = [e for e in environment.elements if e.wall]
    if not walls:
        return {}
    t = np.asarray(t, dtype=float).reshape(-1)
    order = np.argsort(t, kind="stable")
    t = t[order]
    x = np.asarray(sig["x"], dtype=float)[order] - frame.centre  # the loop's (centred) frame, the elements'
    dx = np.asarray(sig["dx"], dtype=float)[order]
    names = ["contact_max_penetration", "contact_peak_force", "contact_time", "contact_onsets", "contact_losses"]
    out: dict[str, list] = {k: [] for k in names + ["contact_force_error"] * (k_k is not None)}
    x_d = None if k_k is None else np.asarray(sig["x_d"], dtype=float)[order] - frame.centre
    for k, e in enumerate(walls):
        d = e.penetration(x)
        touching = d > 0.0
        force = np.linalg.norm(e.force(x, dx), axis=-1) if wall_forces is None else wall_forces[order, k]
        contact = touching.astype(float)
        out["contact_max_penetration"].append(float(max(0.0, d.max())))
        out["contact_peak_force"].append(float(force.max()))
        out["contact_time"].append(float(np.sum(0.5 * (contact[1:] + contact[:-1]) * np.diff(t))))
        out["contact_onsets"].append(int(np.count_nonzero(touching[1:] & ~touching[:-1])))
        out["contact_losses"].append(int(np.count_nonzero(~touching[1:] & touching[:-1])))
        if x_d is not None:
            gap = (force - e.settled_force(x_d, k_k))[touching]
            out["contact_force_error"].append(float(np.sqrt(np.mean(gap**2))) if gap.size else float("nan"))
    return out
