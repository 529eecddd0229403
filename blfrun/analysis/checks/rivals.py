"""The rival controllers' own guarantees, each a check of its controller kind (not applicable to the others):
``ppc-funnels`` for the prescribed-performance controller (docs/controllers.md)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from blfrun.analysis.checks.base import Finding, RunView, argworst, register
from blfrun.analysis.checks.theorem import event_where
from blfrun.core.statuses import CheckStage, CheckStatus, RunStatus

if TYPE_CHECKING:
    from blfrun.analysis.theory import Theory
    from blfrun.scenario.schema import ChecksConfig

__all__ = ["ppc_funnels"]


def _ppc(view: RunView, th: Theory) -> str | None:
    kind = view.scenario.controller.kind
    if kind != "ppc":
        return f"the funnels are the ppc controller's; the controller is '{kind}'"
    rate = view.scenario.departures.sample_rate
    if rate is not None:
        # the continuous argument of ppc_funnels (the funnels are the integrator's domain) fails between samples
        return (f"the controller is sampled (departures.sample_rate = {rate:g} Hz, zero-order hold on τ): the "
                "funnels are the law's domain only at its samples, e₂ = ẋ − v_d is not recorded between them, and "
                "the guarantee (Bechlioulis & Rovithakis 2014) is proved for continuous-time control; the box "
                "itself is checked by theorem-1-ii")  # fmt: skip
    return None


@register("ppc-funnels", "PPC: e₁ = x − x_r and e₂ = ẋ − v_d inside their prescribed-performance funnels",
          CheckStage.RUN, applies=_ppc, for_all_t=True)  # fmt: skip
def ppc_funnels(view: RunView, th: Theory, cfg: ChecksConfig) -> Finding:
    """PPC's guarantee (Bechlioulis & Rovithakis 2014): both errors stay inside their funnels for all t, given
    that they start inside (build refuses a start outside) and that the actuation is unbounded.

    The funnels are the domain of the ppc law (ε = ln((1 + ξ)/(1 − ξ)) has no value outside), so the integrator
    never accepts a step that leaves them: the guarantee held over the run when it reached its horizon, and was
    broken where the run stopped with ``barrier-crossed`` (the integrator could not stay inside). The value is
    max |ξ₁| over the samples and steps (ξ₁ = e₁/ρ̄ or e₁/ρ̲, the position funnel's; 1 is its edge).
    """
    xi = np.abs(view.signal("xi"))
    r, c = argworst(xi)
    value = float(xi[r, c]) if c is not None else float("nan")
    where, t = view.where(r, c) if c is not None else (None, None)
    if view.status == RunStatus.BARRIER_CROSSED:
        return Finding(CheckStatus.FAILED, 1.0, 1.0, "<", "", where=event_where(view.event or {}),
                       t=(view.event or {}).get("time"),
                       reason="the run stopped where the integrator could not stay inside the funnels: the law's "
                       "gains grow as ln(1/(1 − |ξ|)) at the edge, a guarantee that presumes unbounded actuation",
                       detail=view.message)  # fmt: skip
    return Finding(
        CheckStatus.PASSED if value < 1.0 else CheckStatus.FAILED, value, 1.0, "<", "", where=where, t=t,
        axis=None if c is None else c + 1,
        detail="the funnels are the law's domain: every accepted integration step stayed inside them; the value is "
        "max |ξ₁| of the position funnel over samples and steps",
    )  # fmt: skip
