"""Speed benchmarks of issue 6: prints a table (target, baseline, blfrun, ratio, max deviation) and exits 1
when a target is missed.

    python benchmarks/run.py            # every target (several minutes)
    python benchmarks/run.py 7 9        # selected targets

Targets (all ratios measured in this process, against benchmarks/baseline.py on the same machine).

The user paths (issue 11), end to end, each as a ratio to the baseline's time for the same simulated work:

7. ``blfrun.simulate(scenario)`` (the library call, warm: load, build, integrate, signals, metrics) ≥ 800×;
8. ``blfrun simulate scenarios/paper.toml`` on the command line (subprocess, warm cache), with and without the
   report (≤ 1 s with it);
9. ``blfrun sweep benchmarks/sweeps/random256.toml --no-report``: 256 paper runs with random θ̂(0) and force
   amplitude, checks included, ≥ 100 runs/s on 2 cores (≥ 700×);
10. the Remark 1 sweep (scenarios/sweeps/remark1.toml, 1922 runs of 12 s) with its report, ≤ 15 s;
11. peak RSS over ``benchmarks/sweeps/memory2000.toml`` (2000 runs, results on disk): flat, ≤ 50 MB growth.

The kernel alone (secondary rows):

1. single warm paper run ≥ 300× the baseline (stretch 800×), within 1e-6 m of DOP853 (rtol 1e-10) in x;
2. 256 paper runs, force scale in [0, 3], in ≤ 3 s wall on 2 cores and ≥ 1000× the baseline's sequential
   throughput (baseline timed on a few runs and extrapolated);
3. first use: ``blfrun simulate`` with an empty numba cache ≤ 10 s, warm without the report ≤ 1.5 s;
4. URDF 3-joint arm (scenarios/arm3.toml), compiled chain kernel, ≥ 20× real time (40 s simulated in ≤ 2 s);
5. start-up: ``blfrun --help`` ≤ 0.5 s, ``blfrun validate scenarios/paper.toml`` ≤ 1 s;
6. memory: RSS stays flat over a 1000-run sweep in batches of integrate_many.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))

import baseline  # noqa: E402

import blfrun  # noqa: E402
from blfrun.model.build import build  # noqa: E402
from blfrun.sim.compiled import kernels as kernel  # noqa: E402

PAPER = ROOT / "scenarios" / "paper.toml"
ROWS: list[tuple[str, str, str, str, str, bool]] = []  # target, baseline, blfrun, ratio, deviation, met


def row(target, base, ours, ratio, dev, met):
    ROWS.append((target, base, ours, ratio, dev, bool(met)))
    print(f"  {'ok  ' if met else 'MISS'} {target}: baseline {base} | blfrun {ours} | {ratio} | {dev}", flush=True)


def best_of(fn, n):
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def x_of(setup, Y):
    return setup.robot.fk(np.asarray(Y)[:, :2]) - setup.loop.params.origin


def scaled(scale: float):
    sc = blfrun.load_scenario(PAPER)
    f = sc.force.model_copy(update={"amplitude": [scale * 1.0, scale * 2.0]})
    return sc.model_copy(update={"force": f})


def cli(*args, env=None, n=1):
    exe = Path(sys.executable).with_name("blfrun")
    cmd = [str(exe), *args] if exe.exists() else [sys.executable, "-m", "blfrun.app.cli", *args]
    best = np.inf
    for _ in range(n):
        t0 = time.perf_counter()
        p = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
        best = min(best, time.perf_counter() - t0)
        if p.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)} failed ({p.returncode}): {p.stderr[-2000:]}")
    return best


# --- targets ---------------------------------------------------------------------------------------------------
def target1():
    sc = blfrun.load_scenario(PAPER)
    s = build(sc)
    kernel.integrate(s)  # warm (compiles or loads the cache)
    t_ours = best_of(lambda: kernel.integrate(s), 15)
    out = kernel.integrate(s)
    sol, t_base = baseline.run_baseline(s, sc)
    t_base = min(t_base, baseline.run_baseline(s, sc)[1])  # best of two, like blfrun's best of 15
    ref = kernel.solve_ivp_reference(s, "DOP853", 1e-10, 1e-12)
    xr = x_of(s, ref)
    dev_ours = np.abs(x_of(s, out.y) - xr).max()
    dev_base = np.abs(x_of(s, sol.y.T) - xr).max()
    ratio = t_base / t_ours
    st = list(out.stats.to_dict().values())  # rhs evaluations, accepted, rejected (error, domain)
    print(f"    rhs evaluations {st[0]}, accepted {st[1]}, rejected (error) {st[2]}, rejected (domain) {st[3]}; "
          f"baseline nfev {sol.nfev}; baseline rhs check vs ClosedLoop {baseline.check_against_reference(s, sc):.1e}")
    t_sim = best_of(lambda: blfrun.simulate(blfrun.load_scenario(PAPER)), 3)
    print(f"    whole blfrun.simulate (load, build, integrate, signals, metrics): {t_sim * 1e3:.0f} ms")
    row("1 single paper run (warm)", f"{t_base:.2f} s (dev {dev_base:.1e} m)", f"{t_ours * 1e3:.1f} ms",
        f"{ratio:.0f}× (≥300, stretch 800)", f"{dev_ours:.1e} m (≤1e-6)", ratio >= 300 and dev_ours <= 1e-6)
    return t_base


def target2(t_base_single=None):
    scales = np.linspace(0.0, 3.0, 256)
    t0 = time.perf_counter()
    scenarios = [scaled(a) for a in scales]
    setups = [build(x) for x in scenarios]
    t_build = time.perf_counter() - t0
    kernel.integrate_many(setups[:2], workers=2)  # warm the parallel kernel
    t0 = time.perf_counter()
    res = kernel.integrate_many(setups, workers=2)
    t_ours = time.perf_counter() - t0
    from blfrun.model.domain import describe_code

    counts: dict[str, int] = {}
    for r in res:
        key = "ok" if r.status == 0 else (describe_code(r.code)[0] if r.status == 1 else f"solver-status-{r.status}")
        counts[key] = counts.get(key, 0) + 1
    # baseline: a few runs, extrapolated to 256
    probe = [0, 128, 255]
    t_probe = [baseline.run_baseline(setups[i], scenarios[i])[1] for i in probe]
    t_base = float(np.mean(t_probe)) * len(scales)
    # accuracy of a few runs against DOP853, up to where each run ended
    devs = []
    for i in (32, 64, 128, 170, 255):
        s, r = setups[i], res[i]
        ref = kernel.solve_ivp_reference(s, "DOP853", 1e-10, 1e-12)
        n = len(r.t)
        ok = np.all(np.isfinite(ref[:n]), axis=1)
        d = np.abs(x_of(s, r.y[:n][ok]) - x_of(s, ref[:n][ok])).max(axis=1)
        devs.append(d.max())
        print(f"    scale {scales[i]:.2f}: status {r.status}, t_end {r.t_last:.3f} s, "
              f"max |Δx| vs DOP853 {d.max():.1e} m at t = {s.t_out[:n][ok][np.argmax(d)]:.2f} s "
              f"(DOP853 finite up to {s.t_out[:n][ok][-1]:.2f} s)")
    ratio = t_base / t_ours
    print(f"    statuses: {counts}; building the 256 set-ups took {t_build:.2f} s (not in the time); "
          f"baseline per run {', '.join(f'{t:.2f}' for t in t_probe)} s at scales {scales[probe].round(2).tolist()}")
    row("2 sweep 256 runs, 2 threads", f"{t_base:.0f} s (extrapolated from 3 runs)", f"{t_ours:.2f} s",
        f"{ratio:.0f}× (≥1000), wall ≤3 s", f"{max(devs):.1e} m (worst of 5 runs)", ratio >= 1000 and t_ours <= 3.0
        and max(devs) <= 1e-6)  # fmt: skip


def target3():
    with tempfile.TemporaryDirectory() as tmp:
        env = {**os.environ, "NUMBA_CACHE_DIR": str(Path(tmp) / "numba-cache")}
        t_cold = cli("simulate", str(PAPER), "--out", str(Path(tmp) / "cold"), env=env)
        t_warm_report = cli("simulate", str(PAPER), "--out", str(Path(tmp) / "warm"), "--force", env=env)
        t_warm = cli("simulate", str(PAPER), "--out", str(Path(tmp) / "warm2"), "--no-report", env=env, n=3)
    row("3 first use (empty numba cache)", "-", f"{t_cold:.2f} s", "-", "with report, ≤10 s", t_cold <= 10)
    row("3 warm CLI run, --no-report", "-", f"{t_warm:.2f} s", "-", f"≤1.5 s (with report {t_warm_report:.2f} s)",
        t_warm <= 1.5)


def target4():
    """arm3 on the compiled chain kernel: warm run, its accuracy, the reference engine, the CLI cold and warm."""
    from blfrun.sim.engines import integrate_reference

    arm3 = ROOT / "scenarios" / "arm3.toml"
    sc = blfrun.load_scenario(arm3)
    s = build(sc)
    t0 = time.perf_counter()
    kernel.integrate(s)  # warm (compiles or loads the cache)
    t_first = time.perf_counter() - t0
    t_ours = best_of(lambda: kernel.integrate(s), 5)
    out = kernel.integrate(s)
    st = list(out.stats.to_dict().values())  # rhs evaluations, accepted, rejected (error, domain)
    rtf = out.t_last / t_ours
    ref = kernel.solve_ivp_reference(s, "DOP853", 1e-10, 1e-12)
    dev = np.abs(s.robot.fk(out.y[:, :3]) - s.robot.fk(ref[:, :3])).max()
    # the reference engine (Python + Pinocchio) over the first 4 s, extrapolated per evaluation to the 40 s run
    s4 = build(sc.model_copy(update={"simulation": sc.simulation.model_copy(update={"duration": 4.0})}))
    t0 = time.perf_counter()
    raw = integrate_reference(s4)
    t_ref4 = time.perf_counter() - t0
    us_ref = t_ref4 / raw.stats.rhs_evaluations
    t_ref = us_ref * st[0]
    with tempfile.TemporaryDirectory() as tmp:
        env = {**os.environ, "NUMBA_CACHE_DIR": str(Path(tmp) / "numba-cache")}
        t_cold = cli("simulate", str(arm3), "--out", str(Path(tmp) / "cold"), "--no-report", env=env)
        t_warm = cli("simulate", str(arm3), "--out", str(Path(tmp) / "warm"), "--no-report", env=env, n=3)
    print(f"    arm3: status {out.status}, t_end {out.t_last}, rhs evaluations {st[0]}, accepted {st[1]}, rejected "
          f"(error) {st[2]}, (domain) {st[3]}; {t_ours / st[0] * 1e6:.2f} µs per evaluation compiled, "
          f"{us_ref * 1e6:.0f} µs "
          f"reference engine; first kernel.integrate in this process {t_first:.2f} s; CLI simulate --no-report "
          f"{t_cold:.2f} s with an empty numba cache, {t_warm:.2f} s warm")  # fmt: skip
    row("4 URDF arm3 40 s, compiled chain kernel", f"{t_ref:.1f} s reference engine (extrapolated from 4 s)",
        f"{t_ours:.2f} s", f"{rtf:.0f}× real time (≥20)", f"{dev:.1e} m vs DOP853", rtf >= 20)  # fmt: skip


def target5():
    t_help = cli("--help", n=3)
    t_val = cli("validate", str(PAPER), n=3)
    row("5 blfrun --help", "-", f"{t_help:.2f} s", "-", "≤0.5 s", t_help <= 0.5)
    row("5 blfrun validate paper.toml", "-", f"{t_val:.2f} s", "-", "≤1 s", t_val <= 1.0)


def _rss_mb():
    with open("/proc/self/status") as f:
        d = dict(line.split(":", 1) for line in f)
    return int(d["VmRSS"].split()[0]) / 1024, int(d["VmHWM"].split()[0]) / 1024


def target6():
    """Run in a fresh process, so that the peak RSS is the sweep's own (not an earlier target's)."""
    import json

    p = subprocess.run([sys.executable, __file__, "--memory-child"], cwd=ROOT, capture_output=True, text=True)
    line = next((ln for ln in p.stdout.splitlines() if ln.startswith("{")), None)
    if p.returncode != 0 or line is None:
        raise RuntimeError(f"memory benchmark failed: {p.stderr[-2000:]}")
    r = json.loads(line)
    print(f"    RSS after each batch of {r['batch']} (MB): {', '.join(f'{c:.0f}' for c in r['current'])}; "
          f"peak {r['peak'][-1]:.0f} MB; {r['n_runs']} runs (build + integrate) in {r['wall']:.1f} s")
    growth = r["peak"][-1] - r["peak"][1]
    row(f"6 memory, {r['n_runs']}-run sweep", "-", f"peak RSS {r['peak'][1]:.0f} → {r['peak'][-1]:.0f} MB "
        f"(batch 2 → {len(r['peak'])})", "-", "flat (≤ 50 MB growth)", growth <= 50)


def memory_child(n_runs=1000, batch=64):
    scales = np.linspace(0.0, 3.0, n_runs)
    rss = []
    t0 = time.perf_counter()
    for a in range(0, n_runs, batch):
        setups = [build(scaled(x)) for x in scales[a : a + batch]]
        res = kernel.integrate_many(setups, workers=2)
        # stand-in for streaming to disk: keep only a summary of each run
        _ = [(r.status, r.t_last, float(np.abs(r.y[:, :2]).max())) for r in res]
        del res, setups
        rss.append(_rss_mb())
    import json

    wall = time.perf_counter() - t0
    print(json.dumps({"batch": batch, "n_runs": n_runs, "wall": wall, "current": [r[0] for r in rss],
                      "peak": [r[1] for r in rss]}))  # fmt: skip


# --- the user paths (issue 11) --------------------------------------------------------------------------------
RANDOM256 = HERE / "sweeps" / "random256.toml"
MEMORY2000 = HERE / "sweeps" / "memory2000.toml"
REMARK1 = ROOT / "scenarios" / "sweeps" / "remark1.toml"
_BASE: dict[str, float] = {}


def paper_baseline() -> float:
    """The baseline's time for the paper run (best of two), measured once in this process."""
    if "paper" not in _BASE:
        sc = blfrun.load_scenario(PAPER)
        s = build(sc)
        _BASE["paper"] = min(baseline.run_baseline(s, sc)[1] for _ in range(2))
    return _BASE["paper"]


def sweep_baseline(sweep_file: Path, probes: int = 3) -> float:
    """The baseline's time for every run of a sweep, extrapolated from ``probes`` runs spread over the runs it
    implements (the paper's controller: the time-varying barrier; a run of the constant barrier costs as much)."""
    from blfrun.app.sweep.spec import load_sweep

    runs = load_sweep(sweep_file).expand()
    usable = [r for r in runs if r.scenario.controller.barrier == "time-varying"]
    idx = np.linspace(0, len(usable) - 1, probes).astype(int)
    times = [baseline.run_baseline(build(usable[i].scenario), usable[i].scenario)[1] for i in idx]
    return float(np.mean(times)) * len(runs)


def target7():
    sc = blfrun.load_scenario(PAPER)
    blfrun.simulate(sc)  # warm
    t_ours = best_of(lambda: blfrun.simulate(blfrun.load_scenario(PAPER)), 5)
    t_kernel = best_of(lambda: kernel.integrate(build(sc)), 5)
    t_base = paper_baseline()
    ratio = t_base / t_ours
    row("7 blfrun.simulate(paper), library, warm", f"{t_base:.2f} s", f"{t_ours * 1e3:.1f} ms",
        f"{ratio:.0f}× (≥800)", f"{t_ours / t_kernel:.1f}× the kernel ({t_kernel * 1e3:.1f} ms with build)",
        ratio >= 800)  # fmt: skip


def target8():
    t_base = paper_baseline()
    with tempfile.TemporaryDirectory() as tmp:
        cli("simulate", str(PAPER), "--out", str(Path(tmp) / "warmup"), "--no-report")  # the numba cache warm
        t_plain = cli("simulate", str(PAPER), "--out", str(Path(tmp) / "plain"), "--no-report", n=2)
        t_report = cli("simulate", str(PAPER), "--out", str(Path(tmp) / "report"), n=1)
    row("8 blfrun simulate paper.toml --no-report (CLI)", f"{t_base:.2f} s", f"{t_plain:.2f} s",
        f"{t_base / t_plain:.1f}×", "-", True)  # fmt: skip
    row("8 blfrun simulate paper.toml with the report (CLI)", f"{t_base:.2f} s", f"{t_report:.2f} s",
        f"{t_base / t_report:.1f}×", "≤1 s", t_report <= 1.0)  # fmt: skip


def target9():
    t_base = sweep_baseline(RANDOM256)
    with tempfile.TemporaryDirectory() as tmp:
        t = cli("sweep", str(RANDOM256), "--out", str(Path(tmp) / "s"), "--no-report")
        import pandas as pd

        df = pd.read_csv(Path(tmp) / "s" / "results.csv")
    counts = df["status"].value_counts().to_dict()
    checks = [c for c in df.columns if c.startswith("check:")]
    rate = len(df) / t
    print(f"    statuses {counts}; {len(checks)} checks per run; baseline extrapolated from 3 runs")
    row("9 blfrun sweep random256 --no-report (CLI)", f"{t_base:.0f} s", f"{t:.1f} s ({rate:.0f} runs/s)",
        f"{t_base / t:.0f}× (≥700)", "checks included", rate >= 100)  # fmt: skip


def target10():
    t_base = sweep_baseline(REMARK1)
    with tempfile.TemporaryDirectory() as tmp:
        t = cli("sweep", str(REMARK1), "--out", str(Path(tmp) / "r1"))
    row("10 Remark 1 sweep (1922 runs) with its report (CLI)", f"{t_base:.0f} s", f"{t:.1f} s",
        f"{t_base / t:.0f}×", "≤15 s", t <= 15.0)  # fmt: skip


def _tree_rss_mb(pid: int) -> float:
    """VmRSS of a process and of all its descendants, in MB (Linux /proc)."""
    total, todo = 0.0, [pid]
    while todo:
        p = todo.pop()
        try:
            with open(f"/proc/{p}/status") as f:
                rss = next((ln for ln in f if ln.startswith("VmRSS:")), "VmRSS: 0 kB")
            total += int(rss.split()[1]) / 1024
            for task in os.listdir(f"/proc/{p}/task"):
                with open(f"/proc/{p}/task/{task}/children") as f:
                    todo.extend(int(c) for c in f.read().split())
        except (OSError, ValueError):
            continue
    return total


def target11():
    """``blfrun sweep`` of 2000 runs in a subprocess; the RSS of it and its workers sampled every 0.25 s."""
    with tempfile.TemporaryDirectory() as tmp:
        exe = Path(sys.executable).with_name("blfrun")
        cmd = [str(exe) if exe.exists() else sys.executable, *([] if exe.exists() else ["-m", "blfrun.app.cli"]),
               "sweep", str(MEMORY2000), "--out", str(Path(tmp) / "m"), "--no-report"]  # fmt: skip
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        samples = []
        while proc.poll() is None:
            samples.append((time.perf_counter() - t0, _tree_rss_mb(proc.pid)))
            time.sleep(0.25)
        err = proc.stderr.read() if proc.stderr else ""
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            raise RuntimeError(f"memory sweep failed ({proc.returncode}): {err[-2000:]}")
    # growth: the peak of the last quarter over the peak of the first quarter after start-up (workers started)
    rss = np.array([m for _, m in samples])
    q = max(1, len(rss) // 4)
    early, late = rss[q : 2 * q].max(), rss[-q:].max()
    print(f"    RSS (sweep process + workers) over {wall:.0f} s: start {rss[0]:.0f}, after start-up {early:.0f}, "
          f"last quarter peak {late:.0f}, overall peak {rss.max():.0f} MB")
    row("11 memory, 2000-run sweep (CLI)", "-", f"peak RSS {early:.0f} → {late:.0f} MB", "-",
        "flat (≤ 50 MB growth)", late - early <= 50)  # fmt: skip


def main(argv):
    import numba

    sel = set(argv) or {"7", "8", "9", "10", "11", "1", "2", "3", "4", "5", "6"}
    info = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
    model = next((ln.split(":", 1)[1].strip() for ln in info.splitlines() if ln.startswith("Model name")), "?")
    print(f"machine: {model}, {os.cpu_count()} cores; numba {numba.__version__}, numpy {np.__version__}; "
          f"load average at start {os.getloadavg()[0]:.2f}")
    for k, fn in (("7", target7), ("8", target8), ("9", target9), ("10", target10), ("11", target11)):
        if k in sel:  # the user paths first
            fn()
    t_base = target1() if "1" in sel else None
    if "2" in sel:
        target2(t_base)
    for k, fn in (("3", target3), ("4", target4), ("5", target5), ("6", target6)):
        if k in sel:
            fn()
    print(f"\nload average at the end {os.getloadavg()[0]:.2f} (timings are wall clock; other load inflates them)")
    print("| target | baseline | blfrun | ratio | max deviation / bound | met |")
    print("|---|---|---|---|---|---|")
    for r in ROWS:
        print(f"| {r[0]} | {r[1]} | {r[2]} | {r[3]} | {r[4]} | {'yes' if r[5] else '**no**'} |")
    return 0 if all(r[5] for r in ROWS) else 1


if __name__ == "__main__":
    if sys.argv[1:] == ["--memory-child"]:
        memory_child()
        sys.exit(0)
    sys.exit(main(sys.argv[1:]))
