"""Run one scenario: build, integrate, evaluate every signal, and classify how the run ended.

Progress: ``progress`` is a callable receiving the fraction of simulated time done, or ``True`` for a
``tqdm.auto`` bar (a widget in Jupyter, a text bar in a terminal; nothing when tqdm is not installed: the run is
the same either way). The fraction is reported by the numpy engines while they integrate and, for every engine,
once at the end (the time reached over the horizon: below 1 when the run stopped early).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import numpy as np

from blfrun.build import Setup, build
from blfrun.closedloop import DOMAIN_OK, describe_code
from blfrun.departures import departed_signals
from blfrun.engines import RawResult, SolverStats, integrate_setup
from blfrun.integrate import STATUS_MAX_STEPS, STATUS_OK, STATUS_STEP_UNDERFLOW, STATUS_STOPPED
from blfrun.metrics import compute_metrics
from blfrun.modes import BarrierMode
from blfrun.run import Run, provenance, signals_frame
from blfrun.scenario import Scenario
from blfrun.statuses import RunStatus

__all__ = ["simulate", "simulate_setup", "classify", "ProgressLike"]

ProgressLike = bool | Callable[[float], None] | None
"""What ``simulate(progress=...)`` accepts: a callable of the fraction done, True (a tqdm bar), or None/False."""


@contextmanager
def _progress_callback(
    progress: ProgressLike, label: str, duration: float
) -> Iterator[Callable[[float], None] | None]:
    """The callable behind ``progress``; with ``True``, a ``tqdm.auto`` bar in simulated seconds, closed on exit."""
    if progress is None or progress is False:
        yield None
        return
    if progress is not True:
        yield progress
        return
    try:
        from tqdm.auto import tqdm
    except ImportError:  # tqdm is optional (the `notebook` extra): no bar, same run
        yield None
        return
    bar = tqdm(total=duration, desc=label, bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.4g}/{total:.4g} s "
               "[{elapsed}<{remaining}]", leave=True)  # fmt: skip

    def update(fraction: float) -> None:
        bar.update(min(max(fraction, 0.0), 1.0) * duration - bar.n)

    try:
        yield update
    finally:
        bar.close()


def _closing_barrier(setup: Setup, raw: RawResult) -> tuple[int, float] | None:
    """(axis, limit) when the last state sits on a collapsing barrier (limit ≪ k_c or |ξ| ≈ 1)."""
    if setup.scenario.controller.barrier == BarrierMode.NONE:
        return None
    with np.errstate(all="ignore"):
        sig = setup.loop.evaluate(raw.t_last, raw.y[-1])
    k = np.minimum(sig["k_a"], sig["k_b"])
    tight = (k < 1e-6 * setup.loop.params.k_c) | (np.abs(sig["xi"]) > 1.0 - 1e-9)
    if not tight.any():
        return None
    i = int(np.argmax(tight))
    return i, float(k[i])


def classify(setup: Setup, raw: RawResult) -> tuple[RunStatus, str, dict | None]:
    """(status, message, event) of an integration result."""
    sim = setup.scenario.simulation
    t = raw.t_last
    if raw.status == STATUS_OK:
        return RunStatus.OK, f"reached t = {t:g} s", None
    if raw.status == STATUS_MAX_STEPS:
        return RunStatus.SOLVER_FAILED, f"step budget of {sim.max_steps} attempts exhausted at t = {t:.9g} s", {
            "time": t, "coordinate": None, "kind": "max-steps"}  # fmt: skip
    if raw.status == STATUS_STEP_UNDERFLOW:
        closing = _closing_barrier(setup, raw)
        if closing is not None:
            i, k = closing
            return RunStatus.BARRIER_CROSSED, (
                f"the barrier on axis {i + 1} closed (min(k_a, k_b) = {k:.3g} m, |ξ| → 1) at t = {t:.9g} s: "
                "the error cannot stay inside it and the step size underflowed there"
            ), {"time": t, "coordinate": i + 1, "kind": "barrier-collapse"}
        return RunStatus.SOLVER_FAILED, f"step size underflow (error control) at t = {t:.9g} s", {
            "time": t, "coordinate": None, "kind": "step-underflow"}  # fmt: skip
    assert raw.status == STATUS_STOPPED
    code_status, i = describe_code(raw.code)
    status = RunStatus(code_status)
    coord = None if i is None else i + 1
    if status == RunStatus.BARRIER_CROSSED:
        from blfrun.closedloop import CODE_BOX

        box = raw.code >= CODE_BOX
        what = (
            f"the end-effector reaches the box face on axis {coord}"
            if box
            else f"the error z_{coord} reaches its barrier (|ξ_{coord}| → 1 or a barrier limit → 0)"
        )
        msg = f"{what} at t = {t:.9g} s; integration cannot continue inside the domain"
        kind = "box" if box else "barrier"
    elif status == RunStatus.PRECISION_LOST:
        msg = (
            f"barrier limit on axis {coord} fell below k_resolution = {sim.k_resolution:g} m at t = {t:.9g} s: "
            "double precision no longer resolves the error z (the reference is too deep in the saturation band)"
        )
        kind = "resolution"
    else:
        msg = f"non-finite value in the closed loop at t = {t:.9g} s"
        kind = "non-finite"
    if t == 0.0 and raw.stats.steps_accepted == 0 and status == RunStatus.BARRIER_CROSSED:
        status = RunStatus.INFEASIBLE_START
        msg = (
            f"the initial error violates the {setup.scenario.controller.barrier} barrier on axis {coord} "
            "(|ξ_i(0)| ≥ 1): this start is outside the barrier's set of feasible initial positions"
        )
    return status, msg, {"time": t, "coordinate": coord, "kind": kind}


def simulate_setup(setup: Setup, engine: str | None = None, progress: ProgressLike = None) -> Run:
    """Simulate an already built set-up (see :func:`simulate`)."""
    s = setup.scenario
    loop = setup.loop
    t0 = time.perf_counter()
    with np.errstate(all="ignore"):
        sig0 = loop.evaluate(0.0, setup.y0)
    code0 = loop.domain_code(sig0)
    t_end = float(setup.t_out[-1])
    with _progress_callback(progress, f"simulating {s.name}", t_end) as report:
        if code0 != DOMAIN_OK:
            raw = RawResult(setup.t_out[:1], setup.y0[None, :], np.zeros(0), np.zeros((0, len(setup.y0))),
                            STATUS_STOPPED, code0, 0.0, "none", SolverStats(rhs_evaluations=1))  # fmt: skip
        else:
            raw = integrate_setup(setup, engine or s.simulation.engine, report)
        if report is not None:  # the compiled engine reports nothing while it runs
            report(raw.t_last / t_end if t_end > 0 else 1.0)
    t_int = time.perf_counter() - t0
    status, message, event = classify(setup, raw)
    with np.errstate(all="ignore"):  # a sampled run's tau, f, f_e are the held inputs of raw.held
        sig = departed_signals(setup, raw)
        step_sig = departed_signals(setup, raw, steps=True)
    data = signals_frame(raw.t, sig)
    steps = signals_frame(raw.step_t, step_sig)
    both = {k: np.concatenate([sig[k], step_sig[k]]) for k in sig}
    final = {k: v[-1] for k, v in sig.items()}
    metrics = compute_metrics(both, loop.params.k_c, final)
    wall = time.perf_counter() - t0
    metrics.update(rhs_evaluations=raw.stats.rhs_evaluations, wall_time_s=wall)
    solver = {"engine": raw.engine, **raw.stats.to_dict(), "integration_time_s": t_int, "wall_time_s": wall,
              "t_end": raw.t_last}  # fmt: skip
    if raw.engine == "reference" and (engine or s.simulation.engine) == "auto":
        from blfrun.engines.compiled import COMPILED

        solver["engine_note"] = f"auto fell back to the reference engine: {COMPILED.supports(setup)}"
    run = Run(s, status, message, event, data, steps, metrics, solver, provenance(s), setup=setup)
    if s.departures.active:
        from blfrun.departures_report import run_report

        run.departures = run_report(setup, run, raw.held)
    return run


def simulate(scenario: Scenario, engine: str | None = None, progress: ProgressLike = None) -> Run:
    """Simulate a scenario.

    Parameters
    ----------
    scenario : Scenario
        A validated scenario (:func:`blfrun.load_scenario`).
    engine : {"auto", "compiled", "reference"}, optional
        Overrides ``simulation.engine``.
    progress : callable or bool, optional
        A callable receives the fraction of simulated time done (during the run with the numpy engines, and
        once at the end with every engine); ``True`` shows a ``tqdm.auto`` bar (a widget in Jupyter), or
        nothing when tqdm is not installed (``pip install 'blfrun[notebook]'``).

    Returns
    -------
    Run
        Whatever happened: a barrier crossing, a loss of precision or a solver failure is a status of the
        run, not an exception.

    Raises
    ------
    ScenarioError
        If the scenario's hypotheses fail before simulating (see :func:`blfrun.build.build`).
    """
    return simulate_setup(build(scenario), engine, progress)
