"""What the departures of a scenario mean for Theorem 1, a priori and after a run (the summary's section).

:func:`describe` lists the active departures of a scenario and says which void Theorem 1: all but a *measured*
spike (a bounded force the controller measures is just a larger F_e: Assumption 2 still holds, with the F_e of
the set-up raised accordingly). A torque limit voids it only if the run reaches the limit (``engaged``, known
after the run: :func:`run_report`). :func:`theorem_rule` is the hypothesis rule that :mod:`blfrun.analysis.theory` asks
for explicitly (it is not registered anywhere by importing this module).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from blfrun.core.sections import Section
from blfrun.model.departed import measured_extra

if TYPE_CHECKING:
    from blfrun.model.build import Setup
    from blfrun.model.departed import HeldInputs
    from blfrun.results.run import TimeSeries
    from blfrun.scenario.departures import DeparturesConfig

__all__ = ["describe", "run_report", "theorem_rule"]


def _fmt(a: Any) -> str:
    a = np.atleast_1d(np.asarray(a, dtype=float))
    return f"{a[0]:g}" if np.all(a == a[0]) else "[" + ", ".join(f"{v:g}" for v in a) + "]"


def describe(d: DeparturesConfig) -> list[dict[str, Any]]:
    """The active departures of a scenario's ``[departures]`` section, a priori (before any run).

    Returns
    -------
    list of dict
        One entry per active departure, in a fixed order (``sample_rate``, ``noise``, ``force_bias``,
        ``friction``, ``torque_limit``, ``spike``), each with ``name``, ``setting`` (the scenario's table or value,
        as JSON), ``summary`` (one line), ``voids_theorem1`` (bool; for ``torque_limit`` true a priori, settled by
        :func:`run_report`) and ``reason`` (why it voids Theorem 1, or why it does not).
    """
    if not d.active:
        return []
    out: list[dict[str, Any]] = []

    def add(name: str, summary: str, voids: bool, reason: str) -> None:
        value = getattr(d, name)
        setting = value.model_dump(mode="json") if isinstance(value, Section) else value
        out.append({"name": name, "setting": setting, "summary": summary, "voids_theorem1": voids, "reason": reason})

    if d.sample_rate is not None:
        add(
            "sample_rate",
            f"controller at {d.sample_rate:g} Hz with zero-order hold on τ",
            True,
            "Theorem 1 is proved for continuous-time control; a sampled controller with zero-order hold is not "
            "covered (V_2 jumps at the samples and (29) does not hold between them)",
        )
    if d.noise is not None:
        nz = d.noise
        add(
            "noise",
            f"sensor noise (std) x {_fmt(nz.x)} m, ẋ {_fmt(nz.dx)} m/s, f_e {_fmt(nz.f_e)} N, seed {nz.seed}",
            True,
            "the controller uses noisy x, ẋ and f_e; Theorem 1 assumes exact measurements (f_e cancels "
            "exactly in (31) and z, v are the true errors)",
        )
    if d.force_bias is not None:
        add(
            "force_bias",
            f"bias {_fmt(d.force_bias)} N on the measured f_e",
            True,
            "the bias is not cancelled in (31): a persistent unmodelled force the proof of (34) has no term for",
        )
    if d.friction is not None:
        fr = d.friction
        add(
            "friction",
            f"unmodelled joint friction: viscous {_fmt(fr.viscous)} N·m·s/rad, Coulomb {_fmt(fr.coulomb)} N·m",
            True,
            "the plant's friction is outside the controller's regressor, so Property 3 (5) does not hold",
        )
    if d.torque_limit is not None:
        add(
            "torque_limit",
            f"actuator limits |τ| ≤ {_fmt(d.torque_limit)} N·m",
            True,
            "where the commanded torque exceeds a limit, the plant receives less than (32) and the cancellations "
            "of (29) fail (Theorem 1 holds only while the limits are not reached)",
        )
    if d.spike is not None:
        sp = d.spike
        peak = float(np.linalg.norm(np.atleast_1d(np.asarray(sp.amplitude, dtype=float))))
        what = "measured" if sp.measured else "unmeasured"
        reason = (
            "a bounded force the controller measures is cancelled in (31) and shapes x_r like any other: "
            "Assumption 2 holds with F_e raised by the spike's peak, so Theorem 1 still applies"
            if sp.measured
            else "an unmeasured force is a disturbance the controller cannot cancel; (29)–(34) have no term for it"
        )
        add(
            "spike",
            f"{what} force spike, peak {peak:.4g} N at t = {sp.time + sp.duration / 2:g} s ({sp.duration:g} s long)",
            not sp.measured,
            reason,
        )
    return out


def run_report(setup: Setup, series: TimeSeries, event: dict | None, held: HeldInputs | None = None
               ) -> list[dict[str, Any]]:  # fmt: skip
    """:func:`describe` completed with what the run showed (for ``run.departures``): its ``series`` and the
    ``event`` it stopped at (made before the :class:`~blfrun.results.run.Run`, which is frozen).

    Adds to ``torque_limit``: ``engaged`` (did the commanded τ exceed a limit at any output sample or step),
    ``max_abs_tau_commanded`` (per joint) and ``voids_theorem1 = engaged``; to ``spike``: ``peak`` (N) and
    ``F_e`` (the profile's bound it exceeds); to ``sample_rate``: ``samples`` (how many the run took) and
    ``stopped_at_sample`` (the run ended because the controller, evaluating what it *measured* at a sample, left its
    domain, e.g. a noisy |ξ| ≥ 1, rather than the true state reaching the box face between samples).
    ``held`` is the sampled engine's ``RawResult.held`` (its rows are the samples taken; None: none or
    continuous control).
    """
    out = describe(setup.departures)
    loop = setup.loop
    for entry in out:
        if entry["name"] == "torque_limit":
            tau = np.atleast_2d(series.signal("tau", steps=True)).reshape(-1, loop.n)
            top = np.max(np.abs(tau), axis=0) if len(tau) else np.zeros(loop.n)
            engaged = bool(np.any(top > loop.departures.actuator.torque_limit))
            entry.update(engaged=engaged, max_abs_tau_commanded=top.tolist(), voids_theorem1=engaged)
        elif entry["name"] == "spike":
            entry.update(peak=loop.departures.spike_peak, F_e=setup.F_e - measured_extra(loop.departures))
        elif entry["name"] == "sample_rate":
            rate, ev = loop.departures.sample_rate, event or {}
            at_sample = ev.get("kind") in ("barrier", "resolution", "non-finite") and abs(
                ev["time"] * rate - round(ev["time"] * rate)
            ) < 1e-6 * max(1.0, ev["time"] * rate)
            entry.update(samples=0 if held is None else len(held.t), stopped_at_sample=bool(at_sample))
    return out


def theorem_rule(setup: Setup) -> str | None:
    """Why the model's departures void Theorem 1 (asked for by :mod:`blfrun.analysis.theory`), or None."""
    reasons = [f"{d['summary']}: {d['reason']}" for d in describe(setup.departures) if d["voids_theorem1"]]
    return "; ".join(reasons) or None
