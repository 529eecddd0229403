"""CPU time of a sweep run inside a worker: units of 16 runs of ``benchmarks/sweeps/random256.toml`` executed in
this process as a pool worker executes them (:func:`blfrun.app.sweep.executors.execute_batch`: build, integrate,
post-process, 14 checks, compact series), after a warm-up; prints the 10th percentile, the median and the
minimum per run over every unit. A diagnostic beside target 9 of ``run.py`` (it leaves out the command's fixed
costs and the parent's writes): the 10th percentile is what a noisy machine lets one compare between two source
trees, run alternately (``PYTHONPATH=<tree> python benchmarks/worker_cpu.py 3``).

    python benchmarks/worker_cpu.py [repeats]
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def main() -> None:
    from blfrun.app.sweep.executors import Task, execute_batch, warm_up
    from blfrun.app.sweep.spec import load_sweep
    from blfrun.app.sweep.store import run_key

    repeats = int(sys.argv[1]) if len(sys.argv) > 1 else 3
    runs = load_sweep(HERE / "sweeps" / "random256.toml").expand()
    tasks = [Task(run_key(r.scenario), r.scenario) for r in runs]
    warm_up(tasks[0])
    execute_batch(tasks[:16])
    per_run = []
    for _ in range(repeats):
        for i in range(16, len(tasks), 16):
            t0 = time.process_time()
            execute_batch(tasks[i : i + 16])
            per_run.append((time.process_time() - t0) / 16 * 1e3)
    per_run.sort()
    print(f"CPU per sweep run: p10 {per_run[len(per_run) // 10]:.2f} ms, median {per_run[len(per_run) // 2]:.2f} ms, "
          f"min {per_run[0]:.2f} ms ({len(per_run)} units of 16)")


if __name__ == "__main__":
    main()
