"""Right-hand-side evaluations, steps and rejections of the shipped scenarios' runs (counts: noise-free, unlike wall
times), and the largest distance of the run's end effector from a DOP853 reference (rtol 1e-10) of the same
equations, for the source tree this file is in (or the one on ``PYTHONPATH``).

    python benchmarks/rhs_counts.py                  # the shipped scenarios, and the issue's accuracy cases
    python benchmarks/rhs_counts.py --no-reference   # counts only (the DOP853 references take minutes)

Run it for two trees (``PYTHONPATH=<worktree> python <worktree>/benchmarks/rhs_counts.py``) to compare step-size
controllers or methods: counts do not depend on the machine's load.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

import blfrun
from blfrun.model.build import build
from blfrun.sim.compiled import kernels

ROOT = Path(blfrun.__file__).resolve().parents[1]

#: the issue's accuracy cases (issue 26: the paper, the corner start, the force ×2, θ̂(0) = θ) besides the scenarios
CASES = {
    "paper": ("paper", {}),
    "corner-start": ("corner-start", {}),
    "force x2": ("paper", {"force.amplitude": [20.0, 40.0]}),
    "theta_hat(0) = theta": ("paper", {"controller.theta_hat_0": [1.0, 1.0]}),
}


def main() -> None:
    reference = "--no-reference" not in sys.argv
    cases = dict(CASES)
    for p in sorted((ROOT / "scenarios").glob("*.toml")):
        cases.setdefault(p.stem, (p.stem, {}))
    print(f"{'case':24s} {'rhs evals':>10s} {'accepted':>9s} {'err rej':>8s} {'dom rej':>8s} "
          f"{'max |x - x_DOP853| (m)':>24s}")  # fmt: skip
    total = 0
    for label, (name, overrides) in cases.items():
        try:
            setup = build(blfrun.load_scenario(ROOT / "scenarios" / f"{name}.toml", overrides))
        except Exception as e:  # noqa: BLE001 - a scenario this engine does not take is listed, not fatal
            print(f"{label:24s} not built: {e}")
            continue
        if kernels.kernel_of(setup) is None:
            print(f"{label:24s} (not on the compiled kernels)")
            continue
        raw = kernels.integrate(setup)
        st = raw.stats
        evals, acc, rej, dom = st.rhs_evaluations, st.steps_accepted, st.steps_rejected_error, st.steps_rejected_domain
        total += evals
        dev = ""
        if reference and raw.status == 0:
            Y = kernels.solve_ivp_reference(setup)
            q = setup.loop.robot
            dev = f"{float(np.nanmax(np.abs(q.fk(raw.y[:, :q.n]) - q.fk(Y[:, :q.n])))):.2e}"
        print(f"{label:24s} {evals:10d} {acc:9d} {rej:8d} {dom:8d} {dev:>24s}")
    print(f"{'total':24s} {total:10d}")


if __name__ == "__main__":
    main()
