"""What the a-priori suprema over time cost: ``build`` (k_d of Assumption 1, F_e) and the reference envelope (x̄_r,
ζ and the force peaks), in this process, for the blfrun that ``PYTHONPATH`` selects.

    PYTHONPATH=$PWD python benchmarks/bounds_cost.py scenarios/paper.toml scenarios/lissajous.toml
    PYTHONPATH=/path/to/other/tree python benchmarks/bounds_cost.py scenarios/paper.toml   # the same, another tree

Each figure is the best of ``--repeat`` (5) calls, after one warm-up (numba's cache loaded, the kernels compiled),
with the build's memo of the trajectory's bound cleared before each call and the envelope computed without its
memo: the cost a run of a sweep pays the first time it meets a trajectory or a force.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import blfrun
from blfrun.analysis import theory
from blfrun.model import build as build_module


def _clear_memos() -> None:
    for name in ("_range_of", "_bound_of"):  # this tree's memo of a trajectory's bound, or an earlier tree's
        memo = getattr(build_module, name, None)
        if memo is not None:
            memo.cache_clear()


def best_of(fun, repeat: int) -> float:
    """The shortest of ``repeat`` timed calls of ``fun`` (seconds)."""
    out = float("inf")
    for _ in range(repeat):
        _clear_memos()
        t0 = time.perf_counter()
        fun()
        out = min(out, time.perf_counter() - t0)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scenarios", nargs="+", type=Path)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    print(f"blfrun from {Path(blfrun.__file__).parent.parent}")
    for path in args.scenarios:
        s = blfrun.load_scenario(path)
        setup = build_module.build(s)
        theory._reference_envelope(setup, None)  # warm-up
        t_build = best_of(lambda s=s: build_module.build(s), args.repeat)
        t_env = best_of(lambda setup=setup: theory._reference_envelope(setup, None), args.repeat)
        print(f"{path.name:24s} build {1e3 * t_build:8.2f} ms   reference envelope {1e3 * t_env:8.2f} ms")


if __name__ == "__main__":
    main()
