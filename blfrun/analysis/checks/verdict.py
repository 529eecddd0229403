"""Evaluating the registered checks on a run, the expectations of ``[checks]``, the verdict and the judgement.

The verdict (:func:`apply_expectations`) compares every status with the scenario's expectation (``[checks]
expect``; by default ``passed``, or ``not-applicable`` where a hypothesis is missing) and the run status with
``expect_status``: a run is *as expected* when every required check is. The check names of ``[checks]`` are
validated here, where the registry is known (:func:`validate_check_names`).

A run's judgement (:class:`Judgement`: Theorem 1's constants, the checks, the verdict, or why they could not be
evaluated) is a value of its own, handed beside the (frozen) :class:`~blfrun.results.run.Run` it judges:
:func:`check_run`
makes it and never changes the run.
"""

from __future__ import annotations

import difflib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from blfrun.analysis.checks.base import Check, CheckSpec, RunView, check_names, not_applicable, registered
from blfrun.analysis.checks.formatting import _get
from blfrun.core.errors import ScenarioError
from blfrun.core.plugins import PluginError
from blfrun.core.statuses import CheckStage, CheckStatus, RunStatus

if TYPE_CHECKING:
    from collections.abc import Iterator

    from blfrun.analysis.theory import Theory
    from blfrun.results.run import Run
    from blfrun.scenario.schema import ChecksConfig, Scenario

__all__ = [
    "ALWAYS_REQUIRED",
    "Verdict",
    "Judgement",
    "evaluate_checks",
    "apply_expectations",
    "verdict",
    "headline",
    "check_run",
    "judge",
    "check_folder",
    "scenario_of_summary",
    "validate_check_names",
]

PASSED, FAILED, NA = CheckStatus.PASSED, CheckStatus.FAILED, CheckStatus.NOT_APPLICABLE
NOT_EVALUATED = CheckStatus.NOT_EVALUATED

# The checks that decide every verdict, whatever ``required`` lists: how the run ended and the box itself
# (Theorem 1 (ii)). An ablation declares their outcome (``expect_status``, ``expect``) instead of dropping them.
ALWAYS_REQUIRED = ("run-status", "theorem-1-ii")


@dataclass(frozen=True)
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


def is_required(cfg: ChecksConfig, name: str) -> bool:
    """Whether the check ``name`` decides the verdict: :data:`ALWAYS_REQUIRED`, else those of ``cfg.required``
    (every check by default) that ``cfg.advisory`` does not name."""
    if name in ALWAYS_REQUIRED:
        return True
    return (cfg.required is None or name in cfg.required) and name not in cfg.advisory


@dataclass(frozen=True)
class Judgement:
    """What the checks say of one run, handed beside it (the run itself is not changed).

    ``theory, checks = judgement`` unpacks the first two (the documented form of ``blfrun.check(run)``).

    Attributes
    ----------
    theory : Theory or None
        Theorem 1's constants.
    checks : tuple of Check or None
        Every registered check, its expectation filled in.
    verdict : Verdict or None
        Whether the required checks are as expected.
    error : str or None
        Why the checks could not be evaluated (then the three above are None); summary.json's ``checks_error``.

    An empty ``Judgement()`` writes none of these into summary.json (a run written unjudged).
    """

    theory: Theory | None = None
    checks: tuple[Check, ...] | None = None
    verdict: Verdict | None = None
    error: str | None = None

    def __iter__(self) -> Iterator[Any]:
        """``theory, checks = blfrun.check(run)``."""
        return iter((self.theory, self.checks))

    def summary_entries(self) -> dict[str, Any]:
        """The entries of summary.json it makes (``theory``, ``checks``, ``verdict``, ``checks_error``), JSON-able,
        in that order; those that are None are left out."""
        out: dict[str, Any] = {}
        if self.theory is not None:
            out["theory"] = self.theory.to_dict()
        if self.checks is not None:
            out["checks"] = [c.to_dict() for c in self.checks]
        if self.verdict is not None:
            out["verdict"] = self.verdict.to_dict()
        if self.error is not None:
            out["checks_error"] = self.error
        return out


def validate_check_names(scenario: Scenario) -> None:
    """Every name in ``[checks] required``, ``advisory`` and ``expect`` is a registered check.

    Raises
    ------
    ScenarioError
        Naming the file, the key and the closest check name.
    """
    cfg = scenario.checks
    names = check_names()
    entries = ([("checks.required", n) for n in cfg.required or []] + [("checks.advisory", n) for n in cfg.advisory]
               + [(f"checks.expect.{n}", n) for n in cfg.expect])  # fmt: skip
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


def _not_evaluated(spec: CheckSpec, reason: str) -> Check:
    return Check(NOT_EVALUATED, name=spec.name, title=spec.title, stage=spec.stage, reason=reason)


def _evaluate(spec: CheckSpec, view: RunView, th: Theory, cfg: ChecksConfig) -> Check:
    # Not applicable (a hypothesis is missing) is a fact about the scenario; not evaluated (nothing, or not all of
    # the claim, could be judged) is a fact about the run, and is never as expected unless declared so.
    if view.status == RunStatus.INFEASIBLE_START and spec.stage == CheckStage.RUN and spec.name != "run-status":
        missing = None if spec.applies is None else spec.applies(view, th)
        if missing:
            return Check.of(spec, not_applicable(missing))
        why = view.message or "its initial state is outside the domain"
        return _not_evaluated(spec, f"the run never started ({why}), so there is no trajectory to judge")
    with np.errstate(all="ignore"):
        try:
            chk = spec.evaluate(view, th, cfg)
        except (KeyError, ValueError, IndexError) as e:  # a run too short or a column missing
            return _not_evaluated(spec, f"could not be evaluated: {type(e).__name__}: {e}")
    if chk.status == PASSED and spec.for_all_t and _stopped_early(view):
        # held on the part that ran, but Theorem 1 claims all t: not evaluated beyond the stop
        t_end = float(view.signal("t")[-1])
        chk.status = NOT_EVALUATED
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
    # what the verdict is judged by, taken before any check runs: a plugin's check gets the view and the
    # configuration, and whatever it changes there cannot change the run status or an expectation
    judged_by, status = cfg.model_copy(deep=True), str(view.status)
    out = [_evaluate(spec, view, th, cfg) for spec in registered()]
    apply_expectations(out, judged_by, status)
    return out


def apply_expectations(checks: list[Check], cfg: ChecksConfig, run_status: str) -> Verdict:
    """Fill in ``expected``, ``required`` and ``as_expected`` of every check; return the verdict.

    The expected status of a check is ``cfg.expect[name]`` if given, else ``not-applicable`` when the check is
    not applicable (a hypothesis is missing) and ``passed`` otherwise: a ``not-evaluated`` check is as expected
    only when ``expect`` declares exactly that. ``run-status`` is as expected when the run status equals
    ``cfg.expect_status`` (the scenario refuses it in ``expect``). The required checks decide the verdict
    (:func:`is_required`).
    """
    for c in checks:
        c.required = is_required(cfg, c.name)
        if c.name in cfg.expect:
            c.expected = CheckStatus(cfg.expect[c.name])
            c.as_expected = c.status == c.expected
        elif c.name == "run-status":
            c.expected = PASSED if cfg.expect_status == RunStatus.OK else FAILED
            c.as_expected = run_status == cfg.expect_status
            if cfg.expect_status != RunStatus.OK:  # "failed  barrier-crossed  expected barrier-crossed"
                c.relation, c.limit = "expected", cfg.expect_status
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


THEOREM_CHECKS = ("theorem-1-i", "theorem-1-ii", "theorem-1-iii", "lyapunov-34", "lyapunov-certificate")
# the checks of Theorem 1's hypotheses (a priori): "verified" needs each to hold (or not to apply), required or not
HYPOTHESIS_CHECKS = ("assumption-1", "initial-in-box", "jacobian-nonsingular", "barrier-resolution")


def headline(checks: list[Check] | list[dict]) -> str:
    """The verdict in one line, separating what a green can mean.

    *NOT as expected: …* (a required check is not as expected), else *as expected:* and one of *the run failed what
    it was declared to fail (…)* (an ablation: a required check expected to fail or not to be evaluated, or a run
    status other than ok), *Theorem 1 verified* (its hypotheses hold and its checks passed over the whole horizon),
    *Theorem 1 not applicable (the missing hypotheses)*, *Theorem 1 not verified* (a hypothesis check of
    :data:`HYPOTHESIS_CHECKS` failed or was not evaluated without being required). The counts of each status go
    beside it (:func:`format_counts`).
    """
    required = [c for c in checks if _get(c, "required") is not False]
    bad = [_get(c, "name") for c in required if not _get(c, "as_expected")]
    if bad:
        return "NOT as expected: " + ", ".join(bad)
    declared = [c for c in required if str(_get(c, "expected")) in (FAILED, NOT_EVALUATED)]
    if declared:
        what = [f"run {_get(c, 'value')}" if _get(c, "name") == "run-status"
                else f"{_get(c, 'name')} {_get(c, 'status')}" for c in declared]  # fmt: skip
        return "as expected: the run failed what it was declared to fail (" + ", ".join(what) + ")"
    by_name = {_get(c, "name"): c for c in checks}
    t1 = by_name.get("theorem-1-i")
    if t1 is not None and str(_get(t1, "status")) == NA:
        cor = by_name.get("corollary-1")
        rest = ("Corollary 1 verified" if cor is not None and str(_get(cor, "status")) == PASSED
                else "the required checks as expected")  # fmt: skip
        return f"as expected: Theorem 1 not applicable ({_get(t1, 'reason')}); {rest}"
    unmet = [f"{n} {_get(by_name[n], 'status')}" for n in HYPOTHESIS_CHECKS
             if n in by_name and str(_get(by_name[n], "status")) not in (PASSED, NA)]  # fmt: skip
    if unmet:  # not required (else the verdict says NOT as expected): a green, but not the theorem's
        return f"as expected: Theorem 1 not verified (a hypothesis check did not pass: {', '.join(unmet)}); " \
               "the required checks as expected"
    if all(str(_get(by_name[n], "status")) == PASSED for n in THEOREM_CHECKS if n in by_name):
        return "as expected: Theorem 1 verified (its hypotheses hold and its checks passed over the whole horizon)"
    return "as expected"


# --- entry points -----------------------------------------------------------------------------------------


def check_run(run: Run) -> Judgement:
    """The judgement of a finished run: Theorem 1's constants, the checks and their verdict.

    The run is not changed (it is frozen); the judgement is handed beside it, to :func:`blfrun.results.run.write_run`
    and :func:`blfrun.output.publish.publish_run` (``judgement=``), which write it into summary.json.
    ``theory, checks = check_run(run)`` unpacks it. The run's set-up is used when it has one (as
    :func:`blfrun.simulate` leaves it), else the scenario is built again.

    Raises
    ------
    ScenarioError
        If ``[checks]`` names a check that does not exist.
    """
    from blfrun.analysis.theory import compute_theory
    from blfrun.model.build import build
    from blfrun.sim.engines import ENGINE_CHOICES

    setup = run.setup if run.setup is not None else build(run.scenario)
    solver = run.solver or {}
    used = solver.get("engine")  # V₂(0) as this run's series has it: the engine that ran it, or was asked for
    used = used if used in ENGINE_CHOICES else solver.get("engine_request")
    th = compute_theory(setup, engine=used if used in ENGINE_CHOICES else None)
    checks = evaluate_checks(RunView.from_run(run), th)
    return Judgement(th, tuple(checks), verdict(checks))


def judge(run: Run) -> Judgement:
    """:func:`check_run`, or, when the checks cannot be evaluated, a judgement saying why (``error``): what the
    writers of a run folder use when they are given no judgement, so that the run's results are still written.

    Raises
    ------
    PluginError
        A broken plugin (a one-line error, exit 2 on the command line), not a run whose checks failed.
    """
    try:
        return check_run(run)
    except PluginError:
        raise
    except Exception as e:  # noqa: BLE001 - the run's results are still written; the error is reported
        return Judgement(error=f"{type(e).__name__}: {e}")


def scenario_of_summary(summary: dict, run_dir: Path) -> Scenario:
    """The scenario a run folder was simulated from (relative paths resolved as when it ran, if possible)."""
    from blfrun.scenario.schema import scenario_from_dict

    src = (summary.get("provenance") or {}).get("scenario_file")
    base = Path(src).parent if src and Path(src).is_file() else Path(run_dir)
    return scenario_from_dict(dict(summary["scenario"]), base_dir=base, source=Path(src) if src else None)


def check_folder(run_dir: Path, recompute_theory: bool = False) -> tuple[dict, Theory, list[Check]]:
    """Re-evaluate the checks of a saved run folder from its time series.

    The theory is read from summary.json (or recomputed from the saved scenario when absent, unreadable or asked
    for). The series are read by :func:`blfrun.results.run.read_run`, which verifies them against what summary.json
    records of them first.

    Returns
    -------
    (summary, theory, checks)

    Raises
    ------
    BlfrunError
        A series file missing, truncated, extended or modified after the run was written (named in the message).
    """
    from blfrun.analysis.theory import Theory, compute_theory
    from blfrun.results.run import read_run

    summary, data, steps = read_run(run_dir)
    scenario = scenario_of_summary(summary, run_dir)
    th = None
    if "theory" in summary and not recompute_theory:
        try:
            th = Theory.from_dict(summary["theory"])
        except (TypeError, ValueError, KeyError):  # written by another version: recompute
            th = None
    if th is None:
        from blfrun.model.build import build

        th = compute_theory(build(scenario))
    elif th.box_bounds is None:  # a summary written before the frame: its series are read in the task frame
        from dataclasses import replace

        from blfrun.scenario.frame import TaskFrame

        frame = TaskFrame.of_summary(summary)
        th = th if frame is None else replace(th, box_bounds=frame.box.tolist())
    view = RunView.of_frames(scenario, summary["status"], summary.get("message", ""), summary.get("event"), data, steps)
    return summary, th, evaluate_checks(view, th)
