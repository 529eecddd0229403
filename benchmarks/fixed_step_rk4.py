"""Measure what a fixed-step integrator does in the paper's force phase (cited in docs/mathematics.md).

Integrates the paper scenario adaptively to t = 9 s, then with classical RK4 at h = 1 ms (no domain test)
and reports the first sample whose state lies outside the barrier domain |ξ_i| < 1.
Run: python benchmarks/fixed_step_rk4.py   (≈ 30 s, reference engine)
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

import blfrun
from blfrun.model.build import build
from blfrun.scenario.schema import scenario_from_dict
from blfrun.sim.engines import integrate_reference

ROOT = Path(__file__).resolve().parents[1]


def main(h: float = 1e-3, t_end: float = 22.0) -> None:
    s = blfrun.load_scenario(ROOT / "scenarios" / "paper.toml")
    loop = build(s).loop
    head = build(scenario_from_dict({**s.model_dump(by_alias=True), "simulation": {"duration": 9.0}}, s.base_dir))
    y, t = integrate_reference(head).y[-1].copy(), 9.0
    with np.errstate(all="ignore"):
        while t < t_end:
            sig = loop.evaluate(t, y)
            if loop.domain_code(sig):
                print(f"h = {h:g} s: left the barrier domain unseen at t = {t:.3f} s: xi = {sig['xi']}, "
                      f"k_b = {sig['k_b']}, z = {sig['z']}")  # fmt: skip
                return
            k1 = sig["dy"]
            k2 = loop.evaluate(t + h / 2, y + h / 2 * k1)["dy"]
            k3 = loop.evaluate(t + h / 2, y + h / 2 * k2)["dy"]
            k4 = loop.evaluate(t + h, y + h * k3)["dy"]
            y, t = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4), t + h
    print(f"h = {h:g} s: stayed inside the domain until t = {t_end} s")


if __name__ == "__main__":
    main()
