"""Time ``blfrun simulate scenarios/paper.toml`` (with and without the report, warm numba cache) for two source
trees alternately, so that both see the same machine at the same moments; print the medians.

    python benchmarks/alternate.py /path/to/other/tree 8    # this tree vs another checkout, 8 pairs
    python benchmarks/alternate.py /path/to/other/tree 8 check scenarios/paper.toml scenarios/lissajous.toml

With a command after the number of pairs, that ``blfrun`` command is timed instead (with ``--out`` a fresh folder
per tree and run; exit codes 0 and 1 are both results). The other tree is run through the same console script
with ``PYTHONPATH`` set to it (a ``git worktree`` of an earlier commit, or a ``git archive`` of it). Each tree
writes into its own folders under the system's temporary directory.
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent.parent


def main() -> None:
    other, pairs = Path(sys.argv[1]).resolve(), int(sys.argv[2]) if len(sys.argv) > 2 else 8
    command = sys.argv[3:]
    trees = {"this": HERE, "other": other}
    times: dict[tuple[str, str], list[float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(pairs):
            for name, root in trees.items():
                env = {**os.environ, "PYTHONPATH": str(root)}
                exe = console(root)
                for mode in ("report", "no-report") if not command else (command[0],):
                    out = f"{tmp}/{name}-{mode}-{len(times.get((name, mode), []))}"
                    if command:
                        args, ok = [*exe, *command, "--out", out], (0, 1)
                    else:
                        args, ok = [*exe, "simulate", "scenarios/paper.toml", "--out", out, "--force"], (0,)
                        args += ["--no-report"] if mode == "no-report" else []
                    t0 = time.perf_counter()
                    p = subprocess.run(args, cwd=root, env=env, capture_output=True, text=True)
                    times.setdefault((name, mode), []).append(time.perf_counter() - t0)
                    if p.returncode not in ok:
                        raise SystemExit(f"{name} {mode} failed ({p.returncode}): {p.stderr[-2000:]}")
    for (name, mode), v in times.items():
        print(f"{name:5s} {mode:9s} median {statistics.median(v):.2f} s  range {min(v):.2f}–{max(v):.2f} s  "
              f"({len(v)} runs, {root_of(trees[name])})")


def console(root: Path) -> list[str]:
    """The console script's entry of the tree ``root``, wherever its layout puts it (blfrun/app/console.py since the
    stage folders, blfrun/console.py before), run as the installed script runs it."""
    module = "blfrun.app.console" if (root / "blfrun" / "app" / "console.py").is_file() else "blfrun.console"
    return [sys.executable, "-c", f"import sys; from {module} import entry; sys.exit(entry())"]


def root_of(path: Path) -> str:
    try:
        return subprocess.run(["git", "-C", str(path), "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True).stdout.strip() or str(path)
    except OSError:
        return str(path)


if __name__ == "__main__":
    main()
