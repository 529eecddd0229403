"""Compile blfrun's kernels into numba's on-disk cache once, before the test workers start (``conftest.py``).

With an empty cache (a fresh clone, CI) each of the two xdist workers compiled whatever its first tests needed —
often the same kernel at the same moment in both (~10–15 s each for the two-link kernel, the chain kernel and the
chain functions), and which tests paid for it changed from run to run. Here each part is compiled once, the two
parts in parallel processes; the workers then load them. Nothing is asserted: a failure here only means the tests
compile what they need themselves (and then report any error where it belongs).

    python tests/precompile.py twolink | chain
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

import blfrun
from blfrun.model.build import build
from blfrun.sim.compiled import kernels

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"
SHORT = {"simulation.duration": 0.3, "simulation.output_dt": 0.05}


def _through_every_entry(name: str, numpy_rhs: bool) -> None:
    """A short run of a shipped scenario (kernel, outputs, theory, checks), the compiled right-hand side called as
    the tests call it, and with ``numpy_rhs`` the numpy path's (its compiled stages are the same for every kernel:
    compiled by one part only)."""
    scenario = blfrun.load_scenario(SCENARIOS / f"{name}.toml", SHORT)
    blfrun.check_run(blfrun.simulate(scenario))
    setup = build(scenario)
    out = np.zeros(len(setup.y0))
    kernels.rhs_function(setup)(0.1, setup.y0, None, out)
    if numpy_rhs:
        setup.loop.rhs(0.1, setup.y0, None, out)


def twolink() -> None:  # ~34 s of one core from an empty cache, the numpy stages ~16 s of it
    _through_every_entry("paper", numpy_rhs=True)
    blfrun.controller_step(blfrun.load_scenario(SCENARIOS / "paper.toml"))  # the step API's call: ~1 s


def chain() -> None:
    from blfrun.plant import chain_dynamics
    from blfrun.plant.urdf import UrdfRobot

    _through_every_entry("arm3", numpy_rhs=False)  # the chain kernel: ~29 s
    r = UrdfRobot(SCENARIOS / "robots" / "arm3.urdf", "ee", [0, 1, 2])  # the chain functions one by one
    c, n = r.chain_arrays(), r.n
    v = np.zeros(n)
    chain_dynamics.evaluate(v, v, v, v, v, c["placement_rotation"], c["placement_translation"], c["axis"],
                            c["frame_joint"], c["frame_translation"], c["task_axes"], -c["gravity"], c["body_true"],
                            np.zeros(3), np.zeros((n, n)), np.zeros((n, n)), np.zeros((n, 10 * n)),
                            np.zeros((n, n)), np.zeros(n), np.zeros(n))  # fmt: skip


if __name__ == "__main__":
    {"twolink": twolink, "chain": chain}[sys.argv[1]]()
