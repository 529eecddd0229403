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


@app.command()
def simulate(
    scenario: Annotated[Path, typer.Argument(help="Scenario TOML file.")],
    out: Annotated[Path | None, typer.Option("--out", "-o", help="Run folder (default reports/<name>).")] = None,
    engine: Annotated[str | None, typer.Option(help="auto | compiled | reference (overrides the file).")] = None,
    force: Annotated[bool, typer.Option("--force", help="Overwrite a run folder of a different scenario.")] = False,
    report: Annotated[bool, typer.Option("--report/--no-report", help="Write figures and report.html.")] = True,
    animation: Annotated[bool, typer.Option("--animation", help="Also write the arm animation (GIF).")] = False,
) -> None:
    """Simulate one scenario and write its run folder (time series, summary, figures, report)."""
    from blfrun.publish import default_run_dir, guard_run_dir, publish_run
    from blfrun.scenario import load_scenario
    from blfrun.simulation import simulate as run_sim

    s = load_scenario(scenario)
    if engine is not None and engine not in ("auto", "compiled", "reference"):
        fail(f"--engine must be auto, compiled or reference, not {engine!r}")
    out_dir = default_run_dir(s) if out is None else out
    guard_run_dir(s, out_dir, force)
    progress = _Progress(f"simulating {s.name}")
    try:
        run = run_sim(s, engine=engine, progress=progress)
    finally:
        progress.close()
    publish_run(run, out_dir, report=report, animation=animation)
    m = run.metrics
    typer.echo(f"{s.name}: {run.status} — {run.message}")
    typer.echo(
        f"  min constraint margin {_fmt(m['min_constraint_margin'])} m, final tracking error "
        f"{m['tracking_error_final']:.3g} m, {m['rhs_evaluations']} rhs evaluations, {m['wall_time_s']:.2f} s"
    )
    checks = run.extra.get("checks")
    if checks:
        bad = [c["name"] for c in checks if not c.get("as_expected", True)]
        typer.echo(f"  checks: {len(checks) - len(bad)}/{len(checks)} as expected" + (f" (not: {', '.join(bad)})"
                                                                                        if bad else ""))
    typer.echo(f"  wrote {out_dir}")


def _fmt(values: list[float]) -> str:
    return "[" + ", ".join(f"{v:.3g}" for v in values) + "]"


@app.command()
def validate(scenario: Annotated[list[Path], typer.Argument(help="Scenario TOML file(s).")]) -> None:
    """Validate scenario files without simulating (exit 0, or 2 with the first error)."""
    from blfrun.build import build
    from blfrun.scenario import load_scenario

    for path in scenario:
        setup = build(load_scenario(path))
        typer.echo(f"{path}: ok ({setup.scenario.name}, n = {setup.scenario.n}, "
                   f"{setup.robot.n_params} uncertain parameters)")  # fmt: skip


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
        app(standalone_mode=False)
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
