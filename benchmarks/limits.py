"""The cost of each input limit, measured at the limit (docs/bad-input.md, "Costs at the limits").

Every case writes its input into a temporary folder and runs the command line on it as a user does, one
subprocess at a time; the wall and CPU times and the peak RSS of the subprocess (``wait4``'s ``ru_maxrss``) are
printed.

    python benchmarks/limits.py                     # every case (several minutes)
    python benchmarks/limits.py sum waypoints       # some: sum, waypoints, csv, sweep

* ``sum``: a ``sum`` force of ``MAX_SUM_TERMS`` sinusoids, ``validate`` and ``simulate --no-report`` of 5 s;
* ``waypoints``: a ``waypoints`` trajectory of ``MAX_WAYPOINTS`` points over 5 s, the same two commands;
* ``csv``: a force CSV of ``MAX_CSV_ROWS`` rows over 5 s, the same two commands;
* ``sweep``: ``sweep --executor serial --no-report`` of 1,000, 4,000 and 12,000 runs of 0.2 s, fresh and resumed
  with nothing left, and ``validate`` of the same files: the growth of the peak RSS a run is what
  ``spec.BYTES_PER_RUN`` must cover (the largest sweep the budget accepts is extrapolated from it).
"""

from __future__ import annotations

import itertools
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "scenarios" / "paper.toml"
FIVE_SECONDS = '[simulation]\nduration = 5.0\n'


def measure(args: list[str], cwd: Path) -> tuple[float, float, float, int]:
    """(wall seconds, CPU seconds, peak RSS in MB, exit code) of ``python -m blfrun.app.cli ARGS``."""
    t0 = time.perf_counter()
    p = subprocess.Popen([sys.executable, "-m", "blfrun.app.cli", *args], cwd=cwd, stdout=subprocess.DEVNULL,
                         stderr=subprocess.PIPE)  # fmt: skip
    _, status, usage = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t0
    p.returncode = os.waitstatus_to_exitcode(status)
    err = p.stderr.read().decode() if p.stderr else ""
    if p.returncode not in (0, 1):
        print(f"  ! exit {p.returncode}: {err.strip()[-300:]}")
    return wall, usage.ru_utime + usage.ru_stime, usage.ru_maxrss / 1024, p.returncode


def report(what: str, args: list[str], cwd: Path) -> tuple[float, float]:
    wall, cpu, rss, code = measure(args, cwd)
    print(f"  {what:<40} {wall:7.1f} s wall {cpu:7.1f} s CPU  peak RSS {rss:7.0f} MB  exit {code}", flush=True)
    return wall, rss


def scenario_case(name: str, body: str, files: dict[str, str], work: Path) -> None:
    folder = work / name
    folder.mkdir()
    for file, text in files.items():
        (folder / file).write_text(text)
    (folder / "s.toml").write_text(f'name = "limit-{name}"\n{FIVE_SECONDS}{body}')
    size = sum(p.stat().st_size for p in folder.iterdir())
    print(f"{name}: input {size / 2**20:.1f} MiB", flush=True)
    report("validate", ["validate", "s.toml"], folder)
    report("simulate --no-report (5 s)", ["simulate", "s.toml", "--out", "run", "--no-report"], folder)


def case_sum(work: Path) -> None:
    from blfrun.scenario.forces import MAX_SUM_TERMS

    terms = ", ".join(f'{{kind = "sinusoid", amplitude = [{1e-4 * (1 + k % 7):.6g}, 0.0], omega = '
                      f'{0.5 + 0.001 * k:.6g}}}' for k in range(MAX_SUM_TERMS))  # fmt: skip
    scenario_case("sum", f'[force]\nkind = "sum"\nterms = [{terms}]\n', {}, work)


def case_waypoints(work: Path) -> None:
    from blfrun.scenario.trajectories import MAX_WAYPOINTS

    n = MAX_WAYPOINTS
    times = [5.0 * k / (n - 1) for k in range(n)]
    points = [[0.1 * math.cos(0.4 * math.pi * t), 0.1 * math.sin(0.4 * math.pi * t)] for t in times]
    body = (f'[trajectory]\nkind = "waypoints"\ntimes = {json.dumps(times)}\npoints = {json.dumps(points)}\n'
            "[initial]\nx = [0.1, 0.0]\n")  # fmt: skip
    scenario_case("waypoints", body, {}, work)


def case_csv(work: Path) -> None:
    from blfrun.scenario.forces import MAX_CSV_ROWS

    n = MAX_CSV_ROWS
    rows = "".join(f"{5.0 * k / n:.8f},{0.5 * math.sin(k / 50):.6f},0\n" for k in range(n))
    scenario_case("csv", '[force]\nkind = "csv"\npath = "force.csv"\n', {"force.csv": "t,f_e_1,f_e_2\n" + rows}, work)


def case_sweep(work: Path) -> None:
    from blfrun.app.sweep import spec
    folder = work / "sweep"
    folder.mkdir()
    peaks = {}
    sizes = (1000, 4000, 12000)  # past TABLE_CHUNK (4,096 rows), whose fill is a slope below it
    for n in sizes:
        (folder / f"s{n}.toml").write_text(
            f'name = "limit-sweep-{n}"\nbase = {json.dumps(str(PAPER))}\nchecks = false\nseries = "none"\n'
            "[set]\nsimulation.duration = 0.2\nsimulation.output_dt = 0.05\n"
            f"[random]\nn = {n}\nseed = 1\ncontroller.sigma = {{ low = 1e-4, high = 0.1 }}\n"
        )  # fmt: skip
        args = ["sweep", f"s{n}.toml", "--out", f"out{n}", "--executor", "serial", "--no-report"]
        print(f"sweep of {n:,} runs:", flush=True)
        peaks["fresh", n] = report("fresh", args, folder)[1]
        peaks["resumed", n] = report("resumed, nothing left", args, folder)[1]
        peaks["validate", n] = report("validate", ["validate", f"s{n}.toml"], folder)[1]
    fit = spec.MEMORY_BUDGET // spec.BYTES_PER_RUN
    for what in ("fresh", "resumed", "validate"):
        slopes = [(peaks[what, b] - peaks[what, a]) * 2**20 / (b - a) for a, b in itertools.pairwise(sizes)]
        at_budget = peaks[what, sizes[-1]] * 2**20 + max(slopes) * (fit - sizes[-1])
        print(f"  {what}: peak RSS growth " + ", ".join(f"{x / 1e3:.1f} KB a run ({a:,} → {b:,})" for x, (a, b) in
              zip(slopes, itertools.pairwise(sizes), strict=True)) + f"; at the budget ({fit:,} runs, "
              f"BYTES_PER_RUN = {spec.BYTES_PER_RUN:,}) ≈ {at_budget / 2**30:.2f} GiB")  # fmt: skip


CASES = {"sum": case_sum, "waypoints": case_waypoints, "csv": case_csv, "sweep": case_sweep}


def main() -> None:
    names = sys.argv[1:] or list(CASES)
    with tempfile.TemporaryDirectory(prefix="blfrun-limits-") as tmp:
        for name in names:
            CASES[name](Path(tmp))


if __name__ == "__main__":
    main()
