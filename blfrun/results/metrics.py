"""Scalar metrics of a run, from the output samples and the logged integration steps."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from blfrun.scenario.frame import TaskFrame

__all__ = ["compute_metrics"]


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
