"""How a run ended and what a check found, defined once as ``StrEnum`` s (equal to their strings in files)."""

from __future__ import annotations

from enum import StrEnum

__all__ = ["RunStatus", "CheckStatus", "CheckStage"]


class RunStatus(StrEnum):
    """The status of a finished run (``summary.json``'s ``status``)."""

    OK = "ok"
    BARRIER_CROSSED = "barrier-crossed"
    PRECISION_LOST = "precision-lost"
    NON_FINITE = "non-finite"
    SOLVER_FAILED = "solver-failed"
    INFEASIBLE_START = "infeasible-start"


class CheckStatus(StrEnum):
    """The outcome of one check."""

    PASSED = "passed"
    FAILED = "failed"
    NOT_APPLICABLE = "not-applicable"  # a hypothesis of the check is missing: a fact about the scenario
    NOT_EVALUATED = "not-evaluated"  # the check could not be judged (the run stopped early, data missing)


class CheckStage(StrEnum):
    """When a check is decided: from the scenario before simulating, or along the run."""

    PRE = "pre"
    RUN = "run"
