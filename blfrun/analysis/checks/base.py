"""The check contract: :class:`Check` (an outcome), :class:`Finding` (what a check function measures), the one
registry (:func:`register`, :func:`registered`) and :class:`RunView` (the run as the checks read it).

A check is a function ``fn(view, theory, config) -> Finding`` registered with its name, title, stage (before the
run, from the scenario alone, or along the run) and applicability::

    @register("theorem-1-ii", "Theorem 1 (ii): the constraint |x_i(t)| < k_c,i", CheckStage.RUN)
    def constraint(view, th, cfg): ...

``applies(view, th)`` returns why the check is not applicable (a missing hypothesis) or None; ``for_all_t`` marks
a claim Theorem 1 makes for every t, which a run that stopped early cannot pass. The registry's order is the
order of the checks everywhere (summary.json, ``blfrun check``, the report).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields
from types import ModuleType
from typing import TYPE_CHECKING, Any

import numpy as np

from blfrun.core.files import json_default
from blfrun.core.statuses import CheckStage, CheckStatus, RunStatus
from blfrun.results.run import TimeSeries

if TYPE_CHECKING:
    import pandas as pd

    from blfrun.analysis.theory import Theory
    from blfrun.model.blocks.barriers import Barrier
    from blfrun.results.run import Run
    from blfrun.scenario.schema import ChecksConfig, Scenario

__all__ = ["Check", "Finding", "CheckSpec", "RunView", "register", "registered", "spec", "check_names"]


@dataclass
class Finding:
    """What a check function measured: its status, the worst case and where it occurred.

    Attributes
    ----------
    status : CheckStatus
    value, limit : float or str or None
        The measured worst case and the limit it is compared with (``relation`` says how it must compare).
    relation : str
        "<", "≤", ">", "≥" or "=": passing means ``value relation limit``; "expected" for ``run-status`` when the
        scenario expects a run status other than ``ok`` (the limit is that status).
    unit : str
    where : str or None
        Where and when the worst case occurred (axis, time, sample or integration step).
    t, axis : float or int or None
        The same as numbers (axis 1-based).
    reason : str or None
        Why the check is not applicable (the missing hypothesis), or why it failed beyond the value.
    detail : str
        How the value was computed, tolerances.
    data : dict
        Further numbers (per-axis values …).
    """

    status: CheckStatus
    value: float | str | None = None
    limit: float | str | None = None
    relation: str = "≤"
    unit: str = ""
    where: str | None = None
    t: float | None = None
    axis: int | None = None
    reason: str | None = None
    detail: str = ""
    data: dict[str, Any] = field(default_factory=dict)


def not_applicable(reason: str) -> Finding:
    """A finding for a check whose hypothesis is missing."""
    return Finding(CheckStatus.NOT_APPLICABLE, reason=reason)


@dataclass(kw_only=True)
class Check(Finding):
    """The outcome of one check: a :class:`Finding` with its identity (from the registry) and the expectation.

    ``expected``, ``required`` and ``as_expected`` are filled in by :func:`blfrun.analysis.checks.apply_expectations`.
    :meth:`to_dict` is an entry of summary.json's ``checks``.
    """

    name: str
    title: str
    stage: CheckStage
    expected: CheckStatus | None = None
    required: bool = True
    as_expected: bool | None = None

    @classmethod
    def of(cls, spec: CheckSpec, finding: Finding) -> Check:
        """The check ``spec`` with the outcome ``finding``."""
        return cls(name=spec.name, title=spec.title, stage=spec.stage,
                   **{f.name: getattr(finding, f.name) for f in fields(finding)})  # fmt: skip

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form (an entry of summary.json's ``checks``): the identity first, then the finding."""
        d = asdict(self)
        ordered = {k: d.pop(k) for k in ("name", "title", "stage")} | d
        return json.loads(json.dumps(ordered, default=json_default))

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Check:
        """Inverse of :meth:`to_dict`."""
        names = set(cls.__dataclass_fields__)
        c = cls(**{k: v for k, v in d.items() if k in names})
        c.status, c.stage = CheckStatus(c.status), CheckStage(c.stage)
        c.expected = None if c.expected is None else CheckStatus(c.expected)
        return c


CheckFn = Callable[["RunView", "Theory", "ChecksConfig"], Finding]
Applies = Callable[["RunView", "Theory"], "str | None"]


@dataclass(frozen=True)
class CheckSpec:
    """A registered check: identity, stage, applicability and the function that measures it."""

    name: str
    title: str
    stage: CheckStage
    fn: CheckFn
    applies: Applies | None = None
    for_all_t: bool = False

    @property
    def summary(self) -> str:
        """The first line of the check function's docstring (``blfrun check --list``)."""
        return (self.fn.__doc__ or self.title).strip().splitlines()[0]

    def evaluate(self, view: RunView, th: Theory, cfg: ChecksConfig) -> Check:
        """Run the check on one run (not applicable when ``applies`` names a missing hypothesis).

        Raises
        ------
        blfrun.core.plugins.PluginError
            A plugin's check (or the plugin code a check calls) raises, or it returns something other than a
            :class:`Finding` with a status of :class:`~blfrun.core.statuses.CheckStatus`.
        """
        from blfrun.core import plugins
        src, key = view.scenario.source, f"check {self.name!r}"
        with plugins.boundary(src, {"blfrun.checks": key}, (self.fn, *plugins.sections(view.scenario))):
            reason = None if self.applies is None else self.applies(view, th)
            plugins.returned(self.fn, "applies(view, theory)", reason, lambda r: r is None or isinstance(r, str),
                             "the reason it is not applicable (text) or None", src, key)  # fmt: skip
            finding = not_applicable(reason) if reason else self.fn(view, th, cfg)
        statuses = ", ".join(CheckStatus)
        plugins.returned(self.fn, f"{self.fn.__name__}(view, theory, config)", finding, self._valid,
                         f"a blfrun.analysis.checks.Finding with a status of blfrun.core.statuses.CheckStatus "
                         f"({statuses}), "
                         "numbers or text (UTF-8) for value and limit, text for the rest", src, key)  # fmt: skip
        check = Check.of(self, finding)
        check.status = CheckStatus(check.status)
        return check

    def _valid(self, finding: Any) -> bool:
        """Whether a plugin's finding keeps the contract (summary.json and JUnit can hold it)."""
        if not isinstance(finding, Finding) or finding.status not in set(CheckStatus):
            return False
        number_or_text = (int, float, np.number, str, type(None))
        text = (str, type(None))
        texts = [getattr(finding, k) for k in ("value", "limit", "relation", "unit", "where", "reason", "detail")]
        if not all(_printable(v) for v in texts if isinstance(v, str)):
            return False
        return (isinstance(finding.value, number_or_text) and isinstance(finding.limit, number_or_text)
                and all(isinstance(getattr(finding, k), text) for k in ("relation", "unit", "where", "reason",
                                                                        "detail"))
                and isinstance(finding.data, dict) and bool(Check.of(self, finding).to_dict()))  # fmt: skip


def _printable(text: str) -> bool:
    """Whether a terminal, summary.json and JUnit can all take ``text``: UTF-8 (a lone surrogate is not)."""
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        return False
    return True


_REGISTRY: dict[str, CheckSpec] = {}


def register(
    name: str, title: str, stage: CheckStage, *, applies: Applies | None = None, for_all_t: bool = False
) -> Callable[[CheckFn], CheckFn]:
    """Decorator: register ``fn(view, theory, config) -> Finding`` as the check ``name``.

    Parameters
    ----------
    name : str
        Identifier used in summary.json and in ``[checks] required`` / ``expect``.
    title : str
        What is checked, with the paper's equation numbers.
    stage : CheckStage
        ``PRE``: decided from the scenario before simulating; ``RUN``: along the run.
    applies : callable, optional
        ``applies(view, theory) -> reason or None``: why the check is not applicable.
    for_all_t : bool
        Theorem 1 claims it for every t: a pass on a run that stopped early becomes not-applicable.
    """

    def deco(fn: CheckFn) -> CheckFn:
        if name in _REGISTRY:
            raise ValueError(f"check {name!r} is registered twice")
        _REGISTRY[name] = CheckSpec(name, title, CheckStage(stage), fn, applies, for_all_t)
        return fn

    return deco


def _validate_plugin(p: Any) -> None:
    """A ``blfrun.checks`` entry point names a registered check function (or a module that registered some)."""
    if any(s.fn is p.obj for s in _REGISTRY.values()):
        return
    if isinstance(p.obj, ModuleType) and any(s.fn.__module__ == p.obj.__name__ for s in _REGISTRY.values()):
        return
    raise TypeError(f"{p.obj!r} is not a check registered with @blfrun.analysis.checks.register(name, title, stage)")


def _load_plugins() -> None:
    """Register the checks of the installed plugins (once; a broken one raises its PluginError every time)."""
    from blfrun.core import plugins
    plugins.load("blfrun.checks", _validate_plugin)
    plugins.raise_broken(("blfrun.checks",))


def registered(plugins: bool = True) -> tuple[CheckSpec, ...]:
    """Every registered check, in registration order: the builtin ones, then (``plugins``) the installed
    plugins' (:mod:`blfrun.core.plugins`, group ``blfrun.checks``)."""
    if plugins:
        _load_plugins()
        return tuple(_REGISTRY.values())
    return tuple(s for s in _REGISTRY.values() if s.fn.__module__.startswith("blfrun."))


def spec(name: str) -> CheckSpec:
    """The registered check ``name``, plugins included (KeyError if unknown)."""
    _load_plugins()
    return _REGISTRY[name]


def check_names(plugins: bool = True) -> tuple[str, ...]:
    """The names of every registered check, in order (see :func:`registered`)."""
    return tuple(s.name for s in registered(plugins))


# --- the run as the checks see it -------------------------------------------------------------------------


@dataclass
class RunView:
    """What the checks read from a run: its scenario (the record of what ran: a plugin's check reads its own
    section there), its barrier, how it ended, and its time series.

    ``series`` is the run's own :class:`blfrun.results.run.TimeSeries` (:meth:`from_run`: the same object, its
    cached arrays shared) or the one of a run folder's frames (:meth:`of_frames`); the view keeps no series of
    its own. :meth:`signal` reads the samples and the accepted integration steps merged in time order.
    ``barrier`` is the model's (:attr:`blfrun.model.build.Setup.barrier`), or, for a run folder read back, the
    build's :func:`~blfrun.model.build.barrier_of` its scenario.
    """

    scenario: Scenario
    status: RunStatus
    message: str
    event: dict | None
    series: TimeSeries = field(repr=False)
    barrier: Barrier | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        self.status = RunStatus(self.status)
        if self.barrier is None:
            from blfrun.model.build import barrier_of

            self.barrier = barrier_of(self.scenario)

    @classmethod
    def from_run(cls, run: Run) -> RunView:
        """The view of a finished :class:`~blfrun.results.run.Run` (sharing its series and its model's barrier)."""
        barrier = None if run.setup is None else run.setup.barrier
        return cls(run.scenario, run.status, run.message, run.event, run.series, barrier)

    @classmethod
    def of_frames(cls, scenario: Scenario, status: RunStatus | str, message: str, event: dict | None,
                  data: pd.DataFrame, steps: pd.DataFrame) -> RunView:  # fmt: skip
        """The view of a run's two frames (a run folder read back: :func:`blfrun.results.run.read_run`)."""
        return cls(scenario, RunStatus(status), message, event, TimeSeries(data, steps))

    @property
    def data(self) -> pd.DataFrame:
        """The output samples as a DataFrame (the series' export format)."""
        return self.series.data

    @property
    def steps(self) -> pd.DataFrame:
        """The accepted integration steps as a DataFrame."""
        return self.series.steps

    @property
    def n(self) -> int:
        """Task dimension."""
        return self.scenario.n

    @property
    def t_end(self) -> float:
        """Last simulated time."""
        return float(self.series.signal("t")[-1]) if self.series.n_samples else 0.0

    def signal(self, name: str) -> np.ndarray:
        """A signal over the samples and steps in time order: (N, n) per axis, (N,) scalar."""
        return self.series.signal(name, steps=True)

    def where(self, row: int, axis: int | None = None) -> tuple[str, float]:
        """An 'axis i at t = … s (integration step)' description of a row of the merged series, and its time."""
        t = float(self.signal("t")[row])
        what = "integration step" if self.series.is_step()[row] else "output sample"
        ax = f"axis {axis + 1} " if axis is not None else ""
        return f"{ax}at t = {t:.9g} s ({what})", t

    def crossing(self) -> tuple[bool, str | None, float | None, int | None]:
        """Whether the run stopped because the state reached the box face or the barrier (kind, time, axis)."""
        ev = self.event or {}
        kind = ev.get("kind")
        stopped = self.status in (RunStatus.BARRIER_CROSSED, RunStatus.INFEASIBLE_START)
        if stopped and kind in ("box", "barrier", "barrier-collapse"):
            axis = ev.get("coordinate")
            return True, kind, ev.get("time"), None if axis is None else int(axis) - 1
        return False, None, None, None


def argworst(a: np.ndarray, largest: bool = True) -> tuple[int, int | None]:
    """(row, column) of the largest (or smallest) entry of a 1-D or 2-D array, NaN-safe: the first in row-major
    order, as ``np.nanargmax`` (``nanargmin``) of the array finds it.

    Without a NaN the entry is found column by column, without numpy's NaN-free copy of the whole array (and,
    for the column-major signals of a run, without its row-major copy): the per-column winners, then among the
    columns holding the extreme the one whose winner comes first in row-major order.
    """
    a = np.asarray(a, dtype=float)
    pick = np.argmax if largest else np.argmin
    if a.ndim == 1:
        i = int(pick(a))
        if a[i] != a[i]:  # a NaN is somewhere (argmax and argmin stop at the first)
            i = int(np.nanargmax(a) if largest else np.nanargmin(a))
        return i, None
    if a.ndim == 2 and a.size:
        rows = pick(a, axis=0)
        vals = a[rows, np.arange(a.shape[1])]
        if not np.isnan(vals).any():
            extreme = vals.max() if largest else vals.min()
            c = min(np.flatnonzero(vals == extreme).tolist(), key=lambda j: (int(rows[j]), j))
            return int(rows[c]), int(c)
    flat = np.nanargmax(a) if largest else np.nanargmin(a)
    r, c = np.unravel_index(int(flat), a.shape)
    return int(r), int(c)


def theorem_applies(view: RunView, th: Theory) -> str | None:
    """Why Theorem 1 does not apply to the scenario (its missing hypotheses), or None."""
    if th.applicable:
        return None
    return "; ".join(th.missing) or "μ ≤ 0 or V_2(0) undefined"
