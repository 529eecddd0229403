"""The cost of one call of the public controller step (``blfrun.controller_step(scenario).step(t, q, q̇, f)``),
what a user's own 1 kHz loop (or the MuJoCo engine) pays per sample, and of a MuJoCo run that uses it.

    python benchmarks/controller_step.py

Prints the median and the 95th percentile of a call over 20 rounds of 2,000 calls (the compiled kernel) and of 200
calls (the numpy closed loop), on states along the paper's start, after a warm-up call (the kernel loaded from
numba's cache), and the wall time of ``blfrun.simulate`` of ``scenarios/mujoco-wall.toml`` when MuJoCo is installed.
"""

from __future__ import annotations

import importlib.util
import time
from pathlib import Path

import numpy as np

import blfrun
from blfrun.model.build import build
from blfrun.sim.controller_step import ControllerStep

ROOT = Path(blfrun.__file__).resolve().parents[1]


def per_call(ctl: ControllerStep, calls: int, rounds: int) -> np.ndarray:
    """Seconds per call of ``ctl.step`` in each round."""
    q0 = np.array([0.5236, 2.0944])
    dq, f = np.array([0.01, -0.02]), np.array([0.1, 0.2])
    out = []
    t = 0.0
    for _ in range(rounds):
        ctl.reset()
        start = time.perf_counter()
        for k in range(calls):
            ctl.step(t + k * 1e-3, q0, dq, f)
        out.append((time.perf_counter() - start) / calls)
    return np.array(out)


def main() -> None:
    setup = build(blfrun.load_scenario(ROOT / "scenarios" / "paper.toml"))
    for compiled, calls in ((True, 2000), (False, 200)):
        ctl = ControllerStep(setup, compiled=compiled)
        ctl.step(0.0, np.array([0.5236, 2.0944]), np.zeros(2), np.zeros(2))  # load the kernel / warm up
        s = per_call(ctl, calls, 20) * 1e6
        print(f"step ({ctl.engine:9s}): median {np.median(s):8.1f} µs, 95th percentile {np.percentile(s, 95):8.1f} µs "
              f"per call ({calls} calls × 20 rounds)")  # fmt: skip
    if importlib.util.find_spec("mujoco") is not None:
        scenario = blfrun.load_scenario(ROOT / "scenarios" / "mujoco-wall.toml")
        start = time.perf_counter()
        run = blfrun.simulate(scenario)
        print(f"blfrun.simulate(mujoco-wall): {time.perf_counter() - start:.2f} s wall "
              f"({run.solver['steps_accepted']} MuJoCo steps, {run.status})")  # fmt: skip


if __name__ == "__main__":
    main()
