"""A new barrier variant is one edit, and the engines cannot disagree on it (docs/architecture.md's recipe).

The test follows the recipe "Add a barrier variant" on a copy of the package: it names a toy variant in
:class:`blfrun.core.modes.BarrierMode` and gives it a branch in :func:`blfrun.model.blocks.barriers.limits` — nothing
else — then,
in a fresh interpreter with an empty numba cache, runs the paper's set-up under that barrier on the numpy path
(``ClosedLoop.rhs``, the reference engine) and on the compiled two-link kernel. The domain codes must agree and
the derivatives the controller drives (ζ̇, ζ̈, dθ̂/dt) to 1e-12 relative — in units of the factor 1/(1 − ξ²) by
which the BLF amplifies rounding, as in test_twolink_kernel (measured: ζ̈ identical, dθ̂/dt 7e-14); q̈ also
passes through the two plant blocks (closed form and numpy, 2e-12 measured) and is held to 1e-11. The two
engines' runs must follow each other, and the variant must change the loop (a silent fallback to another
barrier would fail).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import pytest
from helpers import ROOT

TOY_BRANCH = '''    if mode == _TOY:
        # toy variant: halfway between the time-varying limits and the constant one
        return (0.5 * (gap_lower + k_const), 0.5 * (gap_upper + k_const), 0.5 * dx_r, -0.5 * dx_r, 0.5 * ddx_r,
                -0.5 * ddx_r, True, True)
'''

SCRIPT = r'''
import dataclasses, json, sys
import numpy as np
import blfrun
from blfrun.model.build import build
from blfrun.model.loop import ClosedLoop
from blfrun.sim.engines import integrate_reference
from blfrun.sim.compiled import kernels as compiled
assert "toy" in blfrun.model.blocks.barriers.BARRIER_CODES
sc = blfrun.load_scenario(sys.argv[1])
sc = sc.model_copy(update={"simulation": sc.simulation.model_copy(update={"duration": 3.0, "rtol": 1e-10,
                                                                         "atol": 1e-12})})
base = build(sc)
old = base.loop
toy = blfrun.model.blocks.barriers.Barrier.of("toy")
loop = ClosedLoop(old.robot, old.trajectory, old.force, dataclasses.replace(old.params, barrier=toy))
setup = dataclasses.replace(base, loop=loop)
f = compiled.rhs_function(setup)
run = compiled.integrate(setup)
rng = np.random.default_rng(0)
states = [(t, y) for t, y in zip(run.t, run.y)]
states += [(rng.uniform(0, 3), setup.y0 + rng.normal(size=10) * np.r_[[0.05] * 2, [0.3] * 2, [0.01] * 4, [1.0] * 2])
           for _ in range(200)]
a, b = np.zeros(10), np.zeros(10)
worst, worst_plant, inside, codes, mismatched = 0.0, 0.0, 0, set(), 0
for t, y in states:
    ca, cb = f(t, y, None, a), loop.rhs(t, y, None, b)
    codes.add(int(cb))
    if ca != cb:
        mismatched += 1
        continue
    if cb == 0:
        inside += 1
        # relative, in units of the factor 1/(1 − ξ²) by which the BLF terms amplify the plant blocks' rounding
        xi = np.max(np.abs(loop.evaluate(t, y)["xi"]))
        rel = [float(np.max(np.abs(a[k:k + 2] - b[k:k + 2])) / np.max(np.abs(b[k:k + 2]))) * (1.0 - xi * xi)
               for k in (4, 6, 8, 2)]  # ζ̇, ζ̈, dθ̂/dt: the controller's; q̈: the plant's
        worst, worst_plant = max(worst, *rel[:3]), max(worst_plant, rel[3])
ref = integrate_reference(setup)
x = lambda Y: setup.robot.fk(Y[:, :2])
sig, sig_tv = loop.evaluate(run.t, run.y), old.evaluate(run.t, run.y)
print(json.dumps({
    "status": [run.status, ref.status], "mismatched_codes": mismatched, "inside": inside, "codes": sorted(codes),
    "worst_rel": worst, "worst_rel_plant": worst_plant,
    "run_dx": float(np.abs(x(run.y) - x(ref.y)).max()) if len(run.t) == len(ref.t) else None,
    "k_a_change": float(np.abs(sig["k_a"] - sig_tv["k_a"]).max()),
}))
'''


def _apply_recipe(pkg) -> None:
    modes = pkg / "core" / "modes.py"
    text = modes.read_text()
    anchor = '    CONSTANT = "constant"\n'
    assert text.count(anchor) == 1
    modes.write_text(text.replace(anchor, anchor + '    TOY = "toy"\n'))
    barriers = pkg / "model" / "blocks" / "barriers.py"
    text = barriers.read_text()
    code_anchor = "_NONE = BARRIER_CODES[BarrierMode.NONE]\n"
    branch_anchor = "    if mode == _CONSTANT:\n"
    assert text.count(code_anchor) == 1 and text.count(branch_anchor) == 1
    text = text.replace(code_anchor, code_anchor + "_TOY = BARRIER_CODES[BarrierMode.TOY]\n")
    barriers.write_text(text.replace(branch_anchor, TOY_BRANCH + branch_anchor))


@pytest.mark.slow
def test_a_toy_barrier_variant_runs_identically_on_the_numpy_and_compiled_engines(tmp_path):
    pkg = tmp_path / "blfrun"
    shutil.copytree(ROOT / "blfrun", pkg, ignore=shutil.ignore_patterns("__pycache__"))
    _apply_recipe(pkg)
    env = {**os.environ, "PYTHONPATH": str(tmp_path), "NUMBA_CACHE_DIR": str(tmp_path / "numba-cache")}
    p = subprocess.run([sys.executable, "-c", SCRIPT, str(ROOT / "scenarios" / "paper.toml")], env=env,
                       capture_output=True, text=True, cwd=tmp_path)  # fmt: skip
    assert p.returncode == 0, p.stderr[-3000:]
    r = json.loads(p.stdout.strip().splitlines()[-1])
    assert r["status"] == [0, 0]
    assert r["mismatched_codes"] == 0 and r["inside"] >= 250 and len(r["codes"]) >= 2, r
    assert r["worst_rel"] <= 1e-12, r
    assert r["worst_rel_plant"] <= 1e-11, r  # q̈: the closed-form 2×2 dynamics vs numpy's solve of M
    assert r["run_dx"] is not None and r["run_dx"] <= 1e-8, r
    assert r["k_a_change"] > 1e-3, r  # the variant is in force, not a fallback to the paper's barrier
