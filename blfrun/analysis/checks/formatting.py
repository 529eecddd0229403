"""Checks as text: the measured value and the limit ("≤ 1", "≥ 1e-13 m"), for the CLI, JUnit and the report."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from blfrun.core.statuses import CheckStatus

if TYPE_CHECKING:
    from blfrun.analysis.checks.base import Check

__all__ = ["format_value", "format_limit", "vec", "format_counts"]


def vec(v: Any) -> str:
    """A vector as "[a, b]" with 4 significant digits."""
    a = np.atleast_1d(np.asarray(v, dtype=float))
    return "[" + ", ".join(f"{x:.4g}" for x in a) + "]"


def _get(c: Check | dict, key: str) -> Any:
    return c.get(key) if isinstance(c, dict) else getattr(c, key)


def format_value(c: Check | dict) -> str:
    """The measured value as text."""
    v, unit = _get(c, "value"), _get(c, "unit") or ""
    if v is None:
        return "—"
    if isinstance(v, str):
        return v
    return f"{v:.6g}" + (f" {unit}" if unit else "")


def format_limit(c: Check | dict) -> str:
    """The relation and the limit as text ("≤ 1", "≥ 1e-13 m")."""
    lim = _get(c, "limit")
    if lim is None:
        return "—"
    unit = _get(c, "unit") or ""
    text = lim if isinstance(lim, str) else f"{lim:.6g}" + (f" {unit}" if unit else "")
    return f"{_get(c, 'relation')} {text}"


def format_counts(checks: list[Check] | list[dict]) -> str:
    """How many checks have each status: "7 passed, 1 failed, 4 not applicable, 2 not evaluated" (a status none
    has is left out, except passed and failed)."""
    counts = {s: sum(str(_get(c, "status")) == s for c in checks) for s in CheckStatus}
    return ", ".join(f"{n} {str(s).replace('-', ' ')}" for s, n in counts.items()
                     if n or s in (CheckStatus.PASSED, CheckStatus.FAILED))  # fmt: skip
