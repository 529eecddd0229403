"""Cost of running the compiled kernels in chunks (issue 27: a Ctrl-C is acted on between them): the kernel alone,
``blfrun.sim.compiled.kernels.integrate``, as it runs (chunks of ~50 ms, ``compiled_loop.CHUNK_SECONDS``) and in one
call (``compiled_loop._FIRST_CHUNK = 0``: the whole integration in the first call, what the kernel did before),
alternately in this process so that both see the same machine at the same moments; prints the medians and the
minima. The results are identical (tested: ``tests/test_engines.py::test_a_compiled_run_in_chunks_equals_…``).

    python benchmarks/chunks.py [pairs]
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent.parent

CASES = [("paper 40 s", "paper", {}), ("paper 2000 s", "paper", {"simulation.duration": 2000.0,
                                                                   "simulation.output_dt": 0.1}),
         ("arm3 40 s", "arm3", {})]  # fmt: skip


def main() -> None:
    import blfrun
    from blfrun.model.build import build
    from blfrun.sim.compiled import kernel_loop as compiled_loop
    from blfrun.sim.compiled import kernels as compiled
    pairs = int(sys.argv[1]) if len(sys.argv) > 1 else 5
    first = compiled_loop._FIRST_CHUNK
    for label, name, overrides in CASES:
        setup = build(blfrun.load_scenario(HERE / "scenarios" / f"{name}.toml", overrides=overrides))
        compiled.integrate(setup)  # warm: compiled or loaded from the cache
        times: dict[str, list[float]] = {"chunks": [], "one call": []}
        calls = 0
        for _ in range(pairs):
            for mode in times:
                compiled_loop._FIRST_CHUNK = first if mode == "chunks" else 0
                seen: list[float] = []
                t0 = time.perf_counter()
                compiled.integrate(setup, seen.append)
                times[mode].append(time.perf_counter() - t0)
                calls = len(seen) + 1 if mode == "chunks" else calls
        compiled_loop._FIRST_CHUNK = first
        c, o = times["chunks"], times["one call"]
        print(f"{label:13s} chunks median {statistics.median(c) * 1e3:8.2f} ms (min {min(c) * 1e3:8.2f}, {calls} calls)"
              f" | one call median {statistics.median(o) * 1e3:8.2f} ms (min {min(o) * 1e3:8.2f})"
              f" | ratio of medians {statistics.median(c) / statistics.median(o):.3f}")


if __name__ == "__main__":
    main()
