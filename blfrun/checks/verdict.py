"""Evaluating the registered checks on a run, the expectations of ``[checks]`` and the verdict.

The verdict (:func:`apply_expectations`) compares every status with the scenario's expectation (``[checks]
expect``; by default ``passed``, or ``not-applicable`` where a hypothesis is missing) and the run status with
``expect_status``: a run is *as expected* when every required check is. The check names of ``[checks]`` are
validated here, where the registry is known (:func:`validate_check_names`).
"""

from __future__ import annotations

import difflib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from blfrun.checks.base import Check, CheckSpec, RunView, check_names, registered
from blfrun.errors import ScenarioError
from blfrun.statuses import CheckStage, CheckStatus, RunStatus

if TYPE_CHECKING:
    from blfrun.run import Run
    from blfrun.scenario import ChecksConfig, Scenario
    from blfrun.theory import Theory

__all__ = [
    "Verdict",
    "evaluate_checks",
    "apply_expectations",
    "verdict",
    "check_run",
    "check_folder",
    "scenario_of_summary",
    "validate_check_names",
]

PASSED, FAILED, NA = CheckStatus.PASSED, CheckStatus.FAILED, CheckStatus.NOT_APPLICABLE


@dataclass
class Verdict:
    """Whether a run's required checks are as expected (summary.json's ``verdict``)."""

    as_expected: bool
    not_as_expected: list[str] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)
    required: int = 0

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form."""
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Verdict:
        """Inverse of :meth:`to_dict`."""
        names = set(cls.__dataclass_fields__)
        return cls(**{k: v for k, v in d.items() if k in names})


def validate_check_names(scenario: Scenario) -> None:
    """Every name in ``[checks] required`` and ``expect`` is a registered check.

    Raises
    ------
    ScenarioError
        Naming the file, the key and the closest check name.
    """
    cfg = scenario.checks
    names = check_names()
    entries = [("checks.required", n) for n in cfg.required or []] + [(f"checks.expect.{n}", n) for n in cfg.expect]
    for key, name in entries:
        if name not in names:
            hint = difflib.get_close_matches(name, names, n=1, cutoff=0.5)
            raise ScenarioError(
                scenario.source, key,
                f"unknown check {name!r}" + (f" (did you mean '{hint[0]}'?)" if hint else "")
                + f"; checks: {', '.join(names)}",
            )  # fmt: skip


def _stopped_early(view: RunView) -> bool:
    """The run ended before its horizon for a reason other than reaching the barrier or the box."""
    return view.status not in (RunStatus.OK, RunStatus.BARRIER_CROSSED, RunStatus.INFEASIBLE_START)


def _evaluate(spec: CheckSpec, view: RunView, th: Theory, cfg: ChecksConfig) -> Check:
    if view.status == RunStatus.INFEASIBLE_START and spec.stage == CheckStage.RUN and spec.name != "run-status":
        # nothing was integrated: the run checks have no trajectory to judge
        reason = "the run never started: its initial state is outside the barrier's domain (|ξ_i(0)| ≥ 1)"
        return Check(NA, name=spec.name, title=spec.title, stage=spec.stage, reason=reason)
    with np.errstate(all="ignore"):
        try:
            chk = spec.evaluate(view, th, cfg)
        except (KeyError, ValueError, IndexError) as e:  # a run too short or a column missing
            return Check(FAILED, name=spec.name, title=spec.title, stage=spec.stage,
                         reason=f"could not be evaluated: {type(e).__name__}: {e}")  # fmt: skip
    if chk.status == PASSED and spec.for_all_t and _stopped_early(view):
        # held on the part that ran, but Theorem 1 claims all t: not evaluated beyond the stop
        t_end = float(view.signal("t")[-1])
        chk.status = NA
        chk.reason = (f"held on [0, {t_end:.6g}] s, but the run stopped early ({view.status}) before the horizon "
                      f"{view.scenario.simulation.duration:g} s: not evaluated beyond the stop")  # fmt: skip
    return chk


def evaluate_checks(view: RunView, th: Theory) -> list[Check]:
    """Every registered check on one run, with the verdict of the scenario's ``[checks]`` section.

    Raises
    ------
    ScenarioError
        If ``[checks]`` names a check that does not exist.
    """
    validate_check_names(view.scenario)
    cfg = view.scenario.checks
    out = [_evaluate(spec, view, th, cfg) for spec in registered()]
    apply_expectations(out, cfg, view.status)
    return out


def apply_expectations(checks: list[Check], cfg: ChecksConfig, run_status: str) -> Verdict:
    """Fill in ``expected``, ``required`` and ``as_expected`` of every check; return the verdict.

    The expected status of a check is ``cfg.expect[name]`` if given, else ``not-applicable`` when the check is
    not applicable (a hypothesis is missing) and ``passed`` otherwise. ``run-status`` is as expected when the run
    status equals ``cfg.expect_status`` (unless ``expect`` names it). Only required checks decide the verdict.
    """
    for c in checks:
        c.required = cfg.required is None or c.name in cfg.required
        if c.name in cfg.expect:
            c.expected = CheckStatus(cfg.expect[c.name])
            c.as_expected = c.status == c.expected
        elif c.name == "run-status":
            c.expected = PASSED if cfg.expect_status == RunStatus.OK else FAILED
            c.as_expected = run_status == cfg.expect_status
            if cfg.expect_status != RunStatus.OK:
                c.limit = cfg.expect_status
        else:
            c.expected = NA if c.status == NA else PASSED
            c.as_expected = c.status == c.expected
    return verdict(checks)


def verdict(checks: list[Check]) -> Verdict:
    """Summary of a list of checks whose expectations are filled in."""
    return Verdict(
        as_expected=not any(c.required and not c.as_expected for c in checks),
        not_as_expected=[c.name for c in checks if c.required and not c.as_expected],
        counts={str(s): sum(c.status == s for c in checks) for s in CheckStatus},
        required=sum(c.required for c in checks),
    )


# --- entry points -----------------------------------------------------------------------------------------


def check_run(run: Run) -> tuple[Theory, list[Check]]:
    """Theory and checks of a finished run (its set-up must be attached, as :func:`blfrun.simulate` does).

    The results are also stored in the run (``run.theory``, ``run.checks``, ``run.verdict``) so that they land in
    summary.json.
    """
    from blfrun.build import build
    from blfrun.engines import ENGINE_CHOICES
    from blfrun.theory import compute_theory

    setup = run.setup if run.setup is not None else build(run.scenario)
    solver = run.solver or {}
    used = solver.get("engine")  # V₂(0) as this run's series has it: the engine that ran it, or was asked for
    used = used if used in ENGINE_CHOICES else solver.get("engine_request")
    th = compute_theory(setup, engine=used if used in ENGINE_CHOICES else None)
    checks = evaluate_checks(RunView.from_run(run), th)
    run.theory, run.checks, run.verdict, run.checks_error = th, checks, verdict(checks), None
    return th, checks


def scenario_of_summary(summary: dict, run_dir: Path) -> Scenario:
    """The scenario a run folder was simulated from (relative paths resolved as when it ran, if possible)."""
    from blfrun.scenario import scenario_from_dict

    src = (summary.get("provenance") or {}).get("scenario_file")
    base = Path(src).parent if src and Path(src).is_file() else Path(run_dir)
    return scenario_from_dict(dict(summary["scenario"]), base_dir=base, source=Path(src) if src else None)


def check_folder(run_dir: Path, recompute_theory: bool = False) -> tuple[dict, Theory, list[Check]]:
    """Re-evaluate the checks of a saved run folder from its time series.

    The theory is read from summary.json (or recomputed from the saved scenario when absent, unreadable or asked
    for). The series are read by :func:`blfrun.run.read_run`, which verifies them against what summary.json
    records of them first.

    Returns
    -------
    (summary, theory, checks)

    Raises
    ------
    BlfrunError
        A series file missing, truncated, extended or modified after the run was written (named in the message).
    """
    from blfrun.run import read_run
    from blfrun.theory import Theory, compute_theory

    summary, data, steps = read_run(run_dir)
    scenario = scenario_of_summary(summary, run_dir)
    th = None
    if "theory" in summary and not recompute_theory:
        try:
            th = Theory.from_dict(summary["theory"])
        except (TypeError, ValueError, KeyError):  # written by another version: recompute
            th = None
    if th is None:
        from blfrun.build import build

        th = compute_theory(build(scenario))
    view = RunView(scenario, summary["status"], summary.get("message", ""), summary.get("event"), data, steps)
    return summary, th, evaluate_checks(view, th)
