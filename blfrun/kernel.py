"""Compatibility alias of :mod:`blfrun.engines.compiled` (the compiled engine moved to ``blfrun/engines/``).

``integrate`` and ``integrate_many`` now return :class:`~blfrun.engines.base.RawResult` s (no 9-tuples);
``supports`` keeps its old boolean answer (``COMPILED.supports`` gives the reason).
"""

from __future__ import annotations

from blfrun.engines.compiled import COMPILED, integrate, integrate_many, rhs_function, solve_ivp_reference

__all__ = ["supports", "integrate", "integrate_many", "rhs_function", "solve_ivp_reference"]


def supports(setup) -> bool:
    """True when the compiled engine integrates ``setup``."""
    return COMPILED.supports(setup) is None
