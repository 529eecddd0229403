"""The ``blfrun`` command line: a thin layer over the library API.

Every user-facing error is one line on stderr and exit code 2 (``--debug`` shows the traceback).
Exit codes: 0 success, 1 a check or run not as expected, 2 invalid input.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated

import typer

from blfrun.errors import BlfrunError

app = typer.Typer(
    name="blfrun",
    help="Adaptive admittance control under task-space constraints (Tee, Yan & Li, ICRA 2010): "
    "simulate scenarios, check Theorem 1, sweep ablations.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

_state = {"debug": False}


def fail(message: str, code: int = 2) -> None:
    """Print an error line and exit."""
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code)


def _version(value: bool) -> None:
    if value:
        from blfrun import __version__

        typer.echo(f"blfrun {__version__}")
        raise typer.Exit()


@app.callback()
def _main(
    debug: Annotated[bool, typer.Option("--debug", help="Show tracebacks of errors.")] = False,
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="Print the version and exit.")
    ] = False,
) -> None:
    _state["debug"] = debug


class _Progress:
    """A one-line progress indicator on stderr, shown only on a terminal."""

    def __init__(self, label: str) -> None:
        self.label = label
        self.tty = sys.stderr.isatty()

    def __call__(self, fraction: float) -> None:
        if self.tty:
            bar = "#" * int(30 * fraction)
            sys.stderr.write(f"\r{self.label} [{bar:<30}] {100 * fraction:5.1f}%")
            sys.stderr.flush()

    def close(self) -> None:
        if self.tty:
            sys.stderr.write("\r" + " " * (len(self.label) + 42) + "\r")


_FORMAT_HELP = "Figure formats, comma-separated: png, svg, pdf (e.g. png,pdf)."


def _figure_formats(text: str) -> tuple[str, ...]:
    from blfrun.report.figures import check_formats

    try:
        return check_formats(text.split(","))
    except ValueError as e:
        fail(f"--figure-format: {e}")
        raise  # unreachable: fail() exits


@app.command()
def simulate(
    scenario: Annotated[Path, typer.Argument(help="Scenario TOML file.")],
    out: Annotated[Path | None, typer.Option("--out", "-o", help="Run folder (default reports/<name>).")] = None,
    engine: Annotated[str | None, typer.Option(help="auto | compiled | reference (overrides the file).")] = None,
    force: Annotated[bool, typer.Option("--force", help="Overwrite a run folder of a different scenario.")] = False,
    report: Annotated[bool, typer.Option("--report/--no-report", help="Write figures and report.html.")] = True,
    animation: Annotated[bool, typer.Option("--animation", help="Also write the arm animation (GIF).")] = False,
    figure_format: Annotated[str, typer.Option("--figure-format", help=_FORMAT_HELP)] = "png",
) -> None:
    """Simulate one scenario and write its run folder (time series, summary, figures, report)."""
    formats = _figure_formats(figure_format)
    from blfrun.build import build
    from blfrun.publish import default_run_dir, guard_run_dir, publish_run
    from blfrun.scenario import load_scenario
    from blfrun.simulation import simulate_setup

    s = load_scenario(scenario)
    if engine is not None and engine not in ("auto", "compiled", "reference"):
        fail(f"--engine must be auto, compiled or reference, not {engine!r}")
    out_dir = default_run_dir(s) if out is None else out
    setup = build(s)  # an invalid scenario is reported as such, before any question about the output folder
    guard_run_dir(s, out_dir, force)
    progress = _Progress(f"simulating {s.name}")
    try:
        run = simulate_setup(setup, engine=engine, progress=progress)
    finally:
        progress.close()
    publish_run(run, out_dir, report=report, animation=animation, figure_formats=formats)
    m = run.metrics
    typer.echo(f"{s.name}: {run.status} — {run.message}")
    typer.echo(
        f"  min constraint margin {_fmt(m['min_constraint_margin'])} m, final tracking error "
        f"{m['tracking_error_final']:.3g} m, {m['rhs_evaluations']} rhs evaluations, {m['wall_time_s']:.2f} s"
    )
    checks = run.extra.get("checks")
    if run.extra.get("checks_error"):
        typer.echo(f"  checks could not be evaluated: {run.extra['checks_error']}", err=True)
    if checks:
        bad = [c["name"] for c in checks if not c.get("as_expected", True)]
        typer.echo(f"  checks: {len(checks) - len(bad)}/{len(checks)} as expected" + (f" (not: {', '.join(bad)})"
                                                                                        if bad else ""))
    typer.echo(f"  wrote {out_dir}")


def _fmt(values: list[float]) -> str:
    return "[" + ", ".join(f"{v:.3g}" for v in values) + "]"


@app.command()
def validate(scenario: Annotated[list[Path], typer.Argument(help="Scenario TOML file(s).")]) -> None:
    """Validate scenario files without simulating (exit 0, or 2 after reporting every invalid file)."""
    from blfrun.build import build
    from blfrun.scenario import load_scenario

    bad = 0
    for path in scenario:
        try:
            setup = build(load_scenario(path))
        except BlfrunError as e:
            if _state["debug"]:
                raise
            typer.echo(f"error: {e}", err=True)
            bad += 1
            continue
        typer.echo(f"{path}: ok ({setup.scenario.name}, n = {setup.scenario.n}, "
                   f"{setup.robot.n_params} uncertain parameters)")  # fmt: skip
    if bad:
        raise typer.Exit(2)


@app.command()
def sweep(
    sweep_file: Annotated[Path, typer.Argument(metavar="SWEEP", help="Sweep TOML file.")],
    out: Annotated[Path | None, typer.Option("--out", "-o", help="Sweep folder (reports/sweeps/<name>).")] = None,
    workers: Annotated[int | None, typer.Option(help="Worker processes (default: every core).")] = None,
    executor: Annotated[str, typer.Option(help="local (process pool) | dask | serial.")] = "local",
    address: Annotated[str | None, typer.Option(help="Dask scheduler address (default: a LocalCluster).")] = None,
    worst: Annotated[int | None, typer.Option(help="Worst runs that get a full run report.")] = None,
    report: Annotated[bool, typer.Option("--report/--no-report", help="Write report.html and figures.")] = True,
) -> None:
    """Run an ablation sweep in parallel, resumably (finished runs are kept), and write its table and report."""
    from blfrun.sweep import run_sweep

    res = run_sweep(sweep_file, out, executor, workers, address, report=report, worst=worst)
    counts = res.table["status"].value_counts().to_dict() if not res.table.empty else {}
    done = len(res.table)
    stopped = f", {len(res.runs) - done} not run yet" if res.outcome.interrupted else ""
    typer.echo(f"{res.sweep.name}: {len(res.runs)} runs ({res.outcome.executed} executed, {res.skipped} resumed"
               f"{stopped}) in {res.outcome.wall_time_s:.1f} s — "
               + ", ".join(f"{n} {s}" for s, n in counts.items()))  # fmt: skip
    typer.echo(f"  wrote {res.out_dir / 'results.csv'}" + (f" and {res.report}" if res.report else ""))
    if res.outcome.interrupted:
        typer.echo("interrupted: the finished runs are kept; run the same command again to resume", err=True)
        raise typer.Exit(130)
    if res.outcome.statuses.get("error"):
        typer.echo(f"  {res.outcome.statuses['error']} run(s) raised an exception (see their rows)", err=True)
        raise typer.Exit(1)


@app.command()
def report(
    run_dir: Annotated[Path, typer.Argument(help="A run folder (written by `blfrun simulate`).")],
    animation: Annotated[
        bool | None, typer.Option("--animation/--no-animation", help="Write the GIF (default: keep as it was).")
    ] = None,
    figure_format: Annotated[str, typer.Option("--figure-format", help=_FORMAT_HELP)] = "png",
) -> None:
    """Re-render report.html and figures/ of a run folder from its saved results (no simulation)."""
    from blfrun.report import render_report

    formats = _figure_formats(figure_format)
    if not (run_dir / "summary.json").is_file():
        fail(f"{run_dir}: not a run folder (no summary.json)")
    typer.echo(f"wrote {render_report(run_dir, animation=animation, figure_formats=formats)}")


@app.command("compare")
def compare_runs(
    run_dirs: Annotated[list[Path], typer.Argument(metavar="RUN_DIR...", help="Two or more run folders.")],
    out: Annotated[
        Path | None, typer.Option("--out", "-o", help="Folder of compare.html (default reports/compare/<runs>).")
    ] = None,
    figure_format: Annotated[str, typer.Option("--figure-format", help=_FORMAT_HELP)] = "png",
) -> None:
    """Compare run folders (a sweep's worst/run-NNNN too): scenario keys that differ, metric deltas, check status
    changes (a table on stdout) and overlaid figures (compare.html)."""
    from blfrun.report.compare import compare, default_compare_dir, text_table, write_compare

    formats = _figure_formats(figure_format)
    cmp = compare(run_dirs)
    typer.echo(text_table(cmp), nl=False)
    typer.echo(f"wrote {write_compare(cmp, default_compare_dir(cmp) if out is None else out, formats)}")


@app.command()
def check(
    targets: Annotated[
        list[Path] | None, typer.Argument(metavar="SCENARIO_OR_RUN_DIR...", help="Scenario files or run folders.")
    ] = None,
    junit: Annotated[Path | None, typer.Option("--junit", help="Also write JUnit XML to this file.")] = None,
    engine: Annotated[str | None, typer.Option(help="auto | compiled | reference (for scenarios).")] = None,
    out: Annotated[Path | None, typer.Option("--out", "-o", help="Also publish each run under this folder.")] = None,
    list_checks: Annotated[bool, typer.Option("--list", help="List the checks and exit.")] = False,
) -> None:
    """Assert Theorem 1 in CI: exit 0 when every required check is as expected, 1 when one is not, 2 on bad input."""
    from blfrun.checks import CHECKS, format_limit, format_value, load_target, run_target
    from blfrun.junit import SuiteResult, write_junit

    if list_checks:
        for name, fn in CHECKS:
            typer.echo(f"{name:22s} {(fn.__doc__ or '').strip().splitlines()[0]}")
        return
    if not targets:
        fail("give at least one scenario file or run folder (or --list)")
    if engine is not None and engine not in ("auto", "compiled", "reference"):
        fail(f"--engine must be auto, compiled or reference, not {engine!r}")
    loaded, errors = [], []
    for path in targets:
        try:
            loaded.append(load_target(path))
        except BlfrunError as e:
            errors.append(SuiteResult(path.stem, str(path), error=str(e)))
            typer.echo(f"error: {e}", err=True)
    if errors:
        if junit is not None:
            write_junit(junit, errors)
        raise typer.Exit(2)
    results, all_ok = [], True
    for target in loaded:
        res = run_target(target, engine, out)
        results.append(res)
        req = [c for c in res.checks if c.get("required", True)]
        bad = [c for c in req if not c.get("as_expected")]
        all_ok &= not bad
        counts = {k: sum(c["status"] == k for c in res.checks) for k in ("passed", "failed", "not-applicable")}
        typer.echo(f"{res.name} ({res.source}): run {res.status}; {counts['passed']} passed, {counts['failed']} "
                   f"failed, {counts['not-applicable']} not applicable — "
                   + ("as expected" if not bad else f"NOT as expected ({len(bad)})") + f" [{res.seconds:.1f} s]")
        for c in res.checks:
            mark = "ok  " if c.get("as_expected") else ("FAIL" if c.get("required", True) else "--  ")
            line = f"  {mark} {c['name']:21s} {c['status']:15s} {format_value(c):>16s} {format_limit(c):<18s}"
            if not c.get("as_expected"):
                line += f" expected {c.get('expected')}" + (f": {c['reason']}" if c.get("reason") else "")
            typer.echo(line.rstrip())
    if junit is not None:
        write_junit(junit, results)
        typer.echo(f"wrote {junit}")
    raise typer.Exit(0 if all_ok else 1)


@app.command()
def schema(
    markdown: Annotated[bool, typer.Option("--markdown", help="The scenario reference as Markdown.")] = False,
) -> None:
    """Print the JSON Schema of the scenario format (for editor completion)."""
    if markdown:
        from blfrun.docgen import scenario_reference

        typer.echo(scenario_reference(), nl=False)
        return
    from blfrun.scenario import Scenario

    typer.echo(json.dumps(Scenario.model_json_schema(by_alias=True), indent=2))


def main() -> None:
    """Console-script entry point: run the app, turning user errors into exit code 2."""
    try:
        rv = app(standalone_mode=False)  # click returns typer.Exit's code here instead of raising it
        if isinstance(rv, int) and not isinstance(rv, bool):
            sys.exit(rv)
    except typer.Exit as e:
        sys.exit(e.exit_code)
    except BlfrunError as e:
        if _state["debug"]:
            raise
        typer.echo(f"error: {e}", err=True)
        sys.exit(2)
    except (typer.Abort, KeyboardInterrupt):
        typer.echo("aborted", err=True)
        sys.exit(130)
    except Exception as e:  # click usage errors carry their own exit code
        import click

        if isinstance(e, click.ClickException):
            e.show()
            sys.exit(e.exit_code)
        if _state["debug"]:
            raise
        typer.echo(f"error: {type(e).__name__}: {e} (run with --debug for the traceback)", err=True)
        sys.exit(2 if isinstance(e, (ValueError, OSError)) else 3)


if __name__ == "__main__":
    main()
