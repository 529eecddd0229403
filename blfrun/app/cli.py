"""The ``blfrun`` command line: a thin layer over the library API.

Exit codes (every command; ``--debug`` shows tracebacks instead of one-line errors):

- 0: success (``simulate``/``check``: every required check as expected);
- 1: a run or a required check not as expected (``sweep``: a run raised an exception);
- 2: bad input — a usage error (unknown option or command, missing argument, bad value: the usage line, a
  "did you mean" and ``Try 'blfrun CMD --help'``), or an invalid scenario/sweep/run folder (one line naming the
  file and the key); for ``check`` 2 takes precedence over 1;
- 3: an internal error (a bug of blfrun or of a plugin's code, never bad input), or an optional output (the
  report, the animation) that failed after the run folder was written: the run is kept;
- 130: interrupted (Ctrl-C, SIGINT); what was finished is kept.

Overrides follow Hydra's ``key=value`` and DVC's ``-S``: ``--set PATH=VALUE`` (or a bare ``PATH=VALUE`` argument
after the files), VALUE a TOML value with a fallback to a bare string; see :mod:`blfrun.scenario.overrides`.
"""

from __future__ import annotations

import atexit
import difflib
import functools
import io
import json
import os
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from typer.core import TyperCommand

from blfrun.core.errors import BlfrunError, OutputError

if TYPE_CHECKING:
    from blfrun.analysis.checks import Check


class _Command(TyperCommand):
    """Arguments shown as their metavar exactly (``SCENARIO...``, ``RUN_DIR``), git-style, without typer's
    ``{}`` and type labels; options as typer shows them (flags without a type)."""

    def collect_usage_pieces(self, ctx: Any) -> list[str]:
        pieces = [self.options_metavar] if self.options_metavar else []
        for p in self.get_params(ctx):
            if p.param_type_name == "argument":
                name = p.metavar or p.name.upper()
                pieces.append(name if p.required else f"[{name}]")
        return pieces

    def format_options(self, ctx: Any, formatter: Any) -> None:
        args = [(p.metavar or p.name.upper(), p.help or "") for p in self.get_params(ctx)
                if p.param_type_name == "argument" and not p.hidden]  # fmt: skip
        opts = [r for p in self.get_params(ctx) if p.param_type_name == "option"
                and (r := p.get_help_record(ctx)) is not None]  # fmt: skip
        for title, rows in (("Arguments", args), ("Options", opts)):
            if rows:
                with formatter.section(title):
                    formatter.write_dl(rows)

app = typer.Typer(
    name="blfrun",
    help="Adaptive admittance control under task-space constraints (Tee, Yan & Li, ICRA 2010): "
    "simulate scenarios, check Theorem 1, sweep ablations. Exit codes: 0 ok, 1 not as expected, 2 bad input, "
    "3 internal error (never your input; a run whose report failed is kept), 130 interrupted.",
    no_args_is_help=True,
    add_completion=True,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,  # plain click-style help: flags without a type, metavars as declared
)

_state = {"debug": False, "interrupt_said": False}

# typer 0.29 bundles its own click: its usage errors are not click.ClickException. The public typer.BadParameter
# derives from whichever ClickException typer raises, so take it from there (works with both kinds of typer).
_CLICK_EXCEPTION: type[Exception] = next(c for c in typer.BadParameter.__mro__ if c.__name__ == "ClickException")

ENGINES = ("auto", "compiled", "reference", "mujoco")
EXECUTORS = ("local", "dask", "serial")
SERIES_FORMATS = ("csv", "parquet")  # = blfrun.results.run.SERIES_FORMATS (not imported here: --help stays fast)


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


def _interruptible(fn: Callable[..., Any], message: str = "nothing was written for the unfinished work"):
    """Ctrl-C inside a command: say so on stderr and exit 130 (typer would exit 130 silently). SIGTERM is handled
    the same way (what a job scheduler or ``kill`` sends): the unfinished work is cleaned up, not left to the next
    run's recovery (docs/outputs.md). An interrupt that something swallowed still ends the command with 130
    (:mod:`blfrun.runtime.interrupts`)."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        from blfrun.runtime import interrupts
        with interrupts.handling():
            try:
                try:
                    result = fn(*args, **kwargs)
                except typer.Exit as e:
                    if e.exit_code != 130:  # (130: the command said it was interrupted)
                        interrupts.raise_if_pending()
                    raise
                interrupts.raise_if_pending()
                return result
            except KeyboardInterrupt:
                typer.echo(f"interrupted: {message}", err=True)
                _state["interrupt_said"] = True
                raise typer.Exit(130) from None

    return wrapper


# --- parameters shared by the commands ---------------------------------------------------------------------------


def _one_of(option: str, values: tuple[str, ...]) -> Callable[[str | None], str | None]:
    """A callback accepting one of ``values``, with a "did you mean" for a typo."""

    def check(value: str | None) -> str | None:
        if value is None or value in values:
            return value
        hint = difflib.get_close_matches(value, values, n=1, cutoff=0.5)
        raise typer.BadParameter(
            f"{value!r} is not one of {', '.join(values)}" + (f" (did you mean {hint[0]!r}?)" if hint else ""),
            param_hint=f"'{option}'",
        )

    return check


def _complete_files(incomplete: str) -> list[str]:
    """Shell completion of scenario and sweep files: TOML files and folders under the typed prefix."""
    head, slash, prefix = incomplete.rpartition("/")
    shown = head + slash
    try:
        entries = sorted(Path(shown or ".").iterdir())
    except OSError:
        return []
    return [shown + e.name + ("/" if e.is_dir() else "") for e in entries
            if e.name.startswith(prefix) and (prefix.startswith(".") or not e.name.startswith("."))
            and (e.is_dir() or e.suffix in (".toml", ".json"))]  # fmt: skip


def _complete_set(incomplete: str) -> list[str]:
    """Shell completion of ``--set`` paths from the scenario schema (``controller.sigma=``)."""
    from blfrun.app.docgen import scenario_paths

    return [p + "=" for p in scenario_paths() if p.startswith(incomplete)]


SetOption = Annotated[
    list[str] | None,
    typer.Option(
        "--set", "-S", metavar="PATH=VALUE", autocompletion=_complete_set,
        help="Override a scenario value (repeatable), e.g. --set controller.sigma=0 --set force.kind=none; VALUE "
        "is a TOML value (0.05, [1, 3], \"soft\") or a bare string. Also accepted as bare PATH=VALUE arguments.",
    ),
]  # fmt: skip
EngineOption = Annotated[
    str | None,
    typer.Option("--engine", metavar="[auto|compiled|reference|mujoco]", callback=_one_of("--engine", ENGINES),
                 help="Integration engine (overrides the scenario's simulation.engine)."),
]  # fmt: skip


def _split_args(items: list[str], sets: list[str] | None, what: str) -> tuple[list[Path], dict[str, Any]]:
    """Positional arguments → (files, overrides): a ``PATH=VALUE`` that is not an existing file is an override.

    ``--set`` values come first, then the bare ones, in order; a later value for the same path wins.
    """
    from blfrun.scenario.overrides import parse_override

    files: list[Path] = []
    texts = list(sets or [])
    for item in items:
        if "=" in item and not Path(item).exists() and files:
            texts.append(item)
        else:
            files.append(Path(item))
    overrides: dict[str, Any] = {}
    for text in texts:
        try:
            path, value = parse_override(text)
        except ValueError as e:
            raise typer.BadParameter(str(e), param_hint="'--set'") from None
        overrides.pop(path, None)  # re-inserted last: the order of application is the order given
        overrides[path] = value
    if not files:
        raise typer.BadParameter(f"give at least one {what}", param_hint=f"'{what.upper()}'")
    return files, overrides


def _exit_code_of(checks: Sequence[Check] | None, checks_error: str | None, status: str) -> int:
    """0 when every required check is as expected, else 1 (also when the checks could not be evaluated)."""
    if checks_error or checks is None:
        return 0 if status == "ok" and not checks_error else 1
    return 0 if all(c.as_expected is not False for c in checks if c.required) else 1


_FORMAT_HELP = "Figure formats, comma-separated: png, svg, pdf (e.g. png,pdf)."


def _figure_formats(text: str) -> tuple[str, ...]:
    from blfrun.output.figures import check_formats

    try:
        return check_formats(text.split(","))
    except ValueError as e:
        fail(f"--figure-format: {e}")
        raise  # unreachable: fail() exits


# --- commands ------------------------------------------------------------------------------------------------------


@app.command(cls=_Command, no_args_is_help=True)
@_interruptible
def simulate(
    args: Annotated[
        list[str],
        typer.Argument(metavar="SCENARIO [PATH=VALUE]...", autocompletion=_complete_files, show_default=False,
                       help="A scenario TOML file (or a run folder's scenario.toml / scenario.json), then "
                       "optional overrides."),
    ],
    sets: SetOption = None,
    out: Annotated[
        Path | None, typer.Option("--out", "-o", metavar="RUN_DIR", help="Run folder (default reports/<name>).")
    ] = None,
    engine: EngineOption = None,
    force: Annotated[bool, typer.Option("--force", help="Overwrite a run folder of a different scenario.")] = False,
    report: Annotated[bool, typer.Option("--report/--no-report", help="Write figures and report.html.")] = True,
    animation: Annotated[bool, typer.Option("--animation", help="Also write the arm animation (GIF).")] = False,
    figure_format: Annotated[str, typer.Option("--figure-format", metavar="FORMATS", help=_FORMAT_HELP)] = "png",
    series_format: Annotated[
        str,
        typer.Option("--series-format", metavar="[csv|parquet]", callback=_one_of("--series-format", SERIES_FORMATS),
                     help="Format of the timeseries and steps files (parquet needs pyarrow)."),
    ] = "csv",
) -> None:
    """Simulate one scenario and write its run folder (time series, summary, scenario.toml, figures, report).

    Exit 0 when the run's required checks are all as expected (the run-status check compares the status with
    checks.expect_status, "ok" by default), 1 when one is not (or the checks could not be evaluated), 2 on bad
    input (nothing is written), 3 on an internal error or when the report failed after the run was written (the
    run folder is kept without it), 130 when interrupted (the run folder is left as it was).
    """
    t0 = time.perf_counter()
    started = t0 - _process_age()  # the command's own start: Python's start-up and blfrun's imports before t0
    from blfrun.output.workers import start_workers, stop_workers
    from blfrun.results.run import check_series_format

    formats = _figure_formats(figure_format)
    try:
        check_series_format(series_format)
    except ValueError as e:
        fail(f"--series-format: {e}")
    files, overrides = _split_args(args, sets, "scenario")
    if len(files) > 1:
        raise typer.BadParameter(f"one scenario at a time (got {len(files)}); use `blfrun check` or "
                                 "`blfrun sweep` for several", param_hint="'SCENARIO'")  # fmt: skip
    if report:  # forked while this process is small: the workers load matplotlib while this one runs
        start_workers()
    try:
        from blfrun.analysis.checks import validate_check_names
        from blfrun.model.build import build
        from blfrun.output.publish import default_run_dir, guard_run_dir, publish_run
        from blfrun.results.simulate import simulate_setup
        from blfrun.scenario.schema import load_scenario

        s = load_scenario(files[0], overrides)
        validate_check_names(s)
        out_dir = default_run_dir(s) if out is None else out
        setup = build(s)  # an invalid scenario is reported as such, before any question about the output folder
        from blfrun.app.outputs import check_output_path

        check_output_path("--out", out_dir, files, owned=[out_dir])
        guard_run_dir(s, out_dir, force)
        from blfrun.app.warmup import compile_ahead

        compile_ahead()  # a first use: the theory's batch functions compiled on the other core meanwhile
        progress = _Progress(f"simulating {s.name}")
        t_sim = time.perf_counter()
        try:
            run = simulate_setup(setup, engine=engine, progress=progress, scenario=s)
        finally:
            progress.close()
        from blfrun.analysis.checks import judge

        judgement = judge(run)  # handed beside the (frozen) run: written into summary.json, and told below
        t_pub = time.perf_counter()
        if not report:
            _say_report_replaced(out_dir)
        publish_run(run, out_dir, report=report, animation=animation, force=force, figure_formats=formats,
                    series_format=series_format, judgement=judgement)
        t_end = time.perf_counter()
    finally:
        stop_workers()
    m = run.metrics
    typer.echo(f"{s.name}: {run.status} — {run.message}")
    typer.echo(
        f"  min constraint margin {_fmt(m['min_constraint_margin'])} m, final tracking error "
        f"{m['tracking_error_final']:.3g} m, {m['rhs_evaluations']} rhs evaluations"
    )
    compile_s, integrate_s = float(run.solver.get("compile_time_s", 0.0)), float(run.solver["integration_time_s"])
    parts = [("start-up and imports", t0 - started), ("validation, set-up and a-priori bounds", t_sim - t0),
             ("compiling", compile_s), ("integrating", integrate_s),
             ("outputs, theory and checks", max(0.0, t_pub - t_sim - compile_s - integrate_s)),
             ("files and report" if report else "files", t_end - t_pub)]  # fmt: skip
    typer.echo(f"  took {t_end - started:.1f} s: " + ", ".join(f"{what} {sec:.2f} s" for what, sec in parts
                                                              if sec >= 0.005 or what == "integrating"))  # fmt: skip
    checks = judgement.checks
    if judgement.error:
        typer.echo(f"  checks could not be evaluated: {judgement.error}", err=True)
    if checks:
        from blfrun.analysis.checks import format_counts, headline

        typer.echo(f"  {headline(checks)}")
        typer.echo(f"  checks: {format_counts(checks)}; {sum(c.required for c in checks)} required")
    typer.echo(f"  wrote {out_dir}")
    raise typer.Exit(_exit_code_of(checks, judgement.error, run.status))


def _seconds(s: float) -> str:
    """A duration with the digits that make it non-zero: a run folder read in 4 ms is not "0.0 s"."""
    return f"{s:.1f} s" if s >= 0.1 else f"{s:.2g} s"


def _say_report_replaced(out_dir: Path) -> None:
    """Say, before the folder is replaced, that ``--no-report`` leaves no report of the previous run behind: a
    report of other data beside this run's series would be read as this run's."""
    stale = [name for name in ("report.html", "figures", "animation.gif") if (out_dir / name).exists()]
    if stale:
        typer.echo(f"note: {out_dir} held a report of its previous run ({', '.join(stale)}); --no-report replaces "
                   f"the folder without one (`blfrun report {out_dir}` draws this run's)", err=True)  # fmt: skip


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




def _fmt(values: list[float]) -> str:
    return "[" + ", ".join(f"{v:.3g}" for v in values) + "]"


@app.command(cls=_Command, no_args_is_help=True)
@_interruptible
def validate(
    args: Annotated[
        list[str],
        typer.Argument(metavar="SCENARIO... [PATH=VALUE]...", autocompletion=_complete_files, show_default=False,
                       help="Scenario (or sweep) TOML files, then optional overrides for the scenarios."),
    ],
    sets: SetOption = None,
) -> None:
    """Validate scenario and sweep files without simulating.

    Exit 0 when every file is valid, else 2 after one line per invalid file.
    """
    from blfrun.analysis.checks import validate_check_names
    from blfrun.model.build import build
    from blfrun.scenario.schema import load_scenario

    files, overrides = _split_args(args, sets, "scenario")
    bad = 0
    for path in files:
        try:
            if _is_sweep_file(path):
                sw = _load_sweep(path, overrides)
                for _ in sw.iter_validated():  # streamed: memory flat in the runs
                    pass
                typer.echo(f"{path}: ok (sweep {sw.name}, {len(sw)} runs)")
                continue
            s = load_scenario(path, overrides)
            validate_check_names(s)  # the check registry is known above the scenario format
            setup = build(s)
        except BlfrunError as e:
            if _state["debug"]:
                raise
            typer.echo(f"error: {e}", err=True)
            bad += 1
            continue
        typer.echo(f"{path}: ok ({setup.name}, n = {setup.loop.n}, "
                   f"{setup.robot.n_params} uncertain parameters)")  # fmt: skip
    if bad:
        raise typer.Exit(2)


def _is_sweep_file(path: Path) -> bool:
    """True for a TOML file with a top-level ``base`` (cheap: unreadable files are left to the loaders)."""
    import tomllib

    from blfrun.core.sections import read_input_text

    try:
        return "base" in tomllib.loads(read_input_text(path, "TOML file"))
    except (OSError, ValueError, RecursionError):  # the loaders name the problem
        return False


def _load_sweep(path: Path, overrides: dict[str, Any]):
    """A sweep file, with ``--set`` overrides added to its ``[set]`` table (they win)."""
    from blfrun.app.sweep.spec import load_sweep

    if not overrides:
        return load_sweep(path)
    import tomllib

    from blfrun.app.sweep.spec import sweep_from_dict
    from blfrun.core.sections import read_input_text

    data = tomllib.loads(read_input_text(path, "sweep file"))
    data.setdefault("name", path.stem)
    data["set"] = {**data.get("set", {}), **overrides}
    return sweep_from_dict(data, path.parent, path)


@app.command(cls=_Command, no_args_is_help=True)
@functools.partial(_interruptible, message="the finished runs are kept; run the same command again to resume")
def sweep(
    args: Annotated[
        list[str],
        typer.Argument(metavar="SWEEP|SCENARIO [PATH=VALUE]...", autocompletion=_complete_files, show_default=False,
                       help="A sweep TOML file, or a scenario file with --grid/--zip/--random axes; then optional "
                       "overrides (the sweep's [set])."),
    ],
    grid: Annotated[
        list[str] | None,
        typer.Option("--grid", "-g", metavar="PATH=V1,V2,...", autocompletion=_complete_set,
                     help="An axis of the cartesian product (repeatable), e.g. --grid controller.sigma=0,0.01,0.1; "
                     "values are TOML values, or a table such as {linspace = [0, 0.1, 5]}."),
    ] = None,
    zip_: Annotated[
        list[str] | None,
        typer.Option("--zip", metavar="PATH=V1,V2,...",
                     help="An axis of one lock-step group (repeatable; every --zip axis has the same length)."),
    ] = None,
    random: Annotated[
        list[str] | None,
        typer.Option("--random", metavar="n=N|seed=S|PATH={low=A,high=B}",
                     help="The random block (repeatable): n=64, seed=1 and axes such as "
                     "'controller.sigma={low=1e-4, high=0.1, log=true}'."),
    ] = None,
    sets: SetOption = None,
    out: Annotated[
        Path | None,
        typer.Option("--out", "-o", metavar="SWEEP_DIR", help="Sweep folder (default reports/sweeps/<name>)."),
    ] = None,
    workers: Annotated[
        int | None, typer.Option("--workers", min=1, metavar="N", help="Worker processes (default: every core).")
    ] = None,
    executor: Annotated[
        str, typer.Option("--executor", metavar="[local|dask|serial]", callback=_one_of("--executor", EXECUTORS),
                          help="local (process pool) | dask | serial.")
    ] = "local",
    address: Annotated[
        str | None,
        typer.Option("--address", metavar="ADDRESS", help="Dask scheduler address (default: a LocalCluster)."),
    ] = None,
    worst: Annotated[
        int | None, typer.Option("--worst", min=0, metavar="N", help="Worst runs that get a full run report.")
    ] = None,
    report: Annotated[bool, typer.Option("--report/--no-report", help="Write report.html and figures.")] = True,
    force: Annotated[bool, typer.Option("--force", help="Run into the folder of another sweep.")] = False,
) -> None:
    """Run an ablation sweep in parallel, resumably (finished runs are kept), and write its table and report.

    With a scenario file and --grid/--zip/--random axes the sweep is built from the command line (an ad-hoc
    multirun); its sweep file is saved as sweep.toml in the sweep folder, and the same command resumes it.
    Exit 0 when every run was executed (whatever its status), 1 when a run raised an exception, 2 on bad input
    (nothing runs) or when the sweep cannot go on (a lost Dask scheduler, no Dask worker for
    $BLFRUN_DASK_WORKER_TIMEOUT s, a full disk: one line, finished runs kept), 130 when interrupted (finished
    runs are kept: run the same command again to resume).
    """
    t0 = time.perf_counter()
    started = t0 - _process_age()
    from blfrun.app.sweep import run_sweep

    files, overrides = _split_args(args, sets, "sweep")
    if len(files) != 1:
        raise typer.BadParameter(f"one sweep at a time (got {len(files)})", param_hint="'SWEEP'")
    from blfrun.scenario.schema import shipped_by_name

    path = shipped_by_name(files[0])  # `blfrun sweep paper --grid …` as `blfrun simulate paper`
    axes = bool(grid or zip_ or random)
    generated = None
    if _is_sweep_file(path):
        if axes:
            raise typer.BadParameter(f"{path} is a sweep file: write its axes into the file (--grid, --zip and "
                                     "--random build a sweep from a scenario file)", param_hint="'--grid'")  # fmt: skip
        spec = _load_sweep(path, overrides)
    else:
        from blfrun.app.sweep.spec import load_sweep, sweep_from_args, sweep_from_dict

        if not axes:
            spec = load_sweep(path)  # a scenario file without axes: the loader says what is wrong
        else:
            from blfrun.scenario.schema import load_scenario

            load_scenario(path, overrides)  # the base and the overrides, with the file's own error messages
            try:
                generated = sweep_from_args(path, grid or [], zip_ or [], random or [], overrides)
            except ValueError as e:
                raise typer.BadParameter(str(e), param_hint="'--grid'") from None
            spec = sweep_from_dict(generated, Path.cwd(), path)
    try:
        res = run_sweep(spec, out, executor, workers, address, report=report, worst=worst, force=force)
    except KeyboardInterrupt:  # the sweep ran in its folder (or was stopped before starting: nothing to save)
        if generated is not None:
            _save_generated(spec, out, generated)
        raise
    # saved only when the sweep ran: a refused or invalid sweep must not rewrite another sweep's sweep.toml
    if generated is not None:
        _save_generated(spec, out, generated)
    typer.echo(res.summary())
    took = time.perf_counter() - started
    runs_s, report_s = res.outcome.wall_time_s, res.report_time_s
    parts = [("start-up, imports and validation", max(0.0, took - runs_s - report_s)), ("runs", runs_s)]
    if report_s:
        parts.append(("report (its figures and the worst runs re-simulated)", report_s))
    typer.echo(f"  took {took:.1f} s: " + ", ".join(f"{what} {sec:.1f} s" for what, sec in parts))
    typer.echo(f"  wrote {res.out_dir / 'results.csv'}" + (f" and {res.report}" if res.report else ""))
    if res.outcome.interrupted:
        typer.echo("interrupted: the finished runs are kept; run the same command again to resume", err=True)
        _state["interrupt_said"] = True
        raise typer.Exit(130)
    if res.outcome.statuses.get("error"):
        typer.echo(f"  {res.outcome.statuses['error']} run(s) raised an exception (see their rows)", err=True)
        raise typer.Exit(1)


def _save_generated(spec: Any, out: Path | None, table: dict[str, Any]) -> None:
    """Save the sweep file of an ad-hoc sweep beside its results (when the sweep folder was created)."""
    from blfrun.app.sweep.runner import default_sweep_dir
    from blfrun.app.sweep.spec import sweep_to_toml
    from blfrun.core.files import atomic_write_text

    folder = Path(out) if out is not None else default_sweep_dir(spec)
    if (folder / "sweep.json").is_file():
        atomic_write_text(folder / "sweep.toml", sweep_to_toml(table))


@app.command(cls=_Command, no_args_is_help=True)
@_interruptible
def report(
    run_dir: Annotated[
        Path, typer.Argument(metavar="RUN_DIR", show_default=False, help="A run folder (written by `blfrun simulate`).")
    ],
    animation: Annotated[
        bool | None, typer.Option("--animation/--no-animation", help="Write the GIF (default: keep as it was).")
    ] = None,
    figure_format: Annotated[str, typer.Option("--figure-format", metavar="FORMATS", help=_FORMAT_HELP)] = "png",
) -> None:
    """Re-render report.html and figures/ of a run folder from its saved results (no simulation).

    Exit 0 on success, 2 when the folder holds no run, 130 when interrupted.
    """
    from blfrun.output.run_report import rerender_report

    formats = _figure_formats(figure_format)
    try:
        _check_run_folder(run_dir)
    except BlfrunError as e:
        fail(str(e))
    # under the folder's lock, rendered in a sibling and swapped: never mixed with a concurrent simulate --out
    typer.echo(f"wrote {rerender_report(run_dir, animation=animation, figure_formats=formats)}")


@app.command("compare", cls=_Command, no_args_is_help=True)
def compare_runs(
    run_dirs: Annotated[
        list[Path], typer.Argument(metavar="RUN_DIR...", show_default=False, help="Two or more run folders.")
    ],
    out: Annotated[
        Path | None,
        typer.Option("--out", "-o", metavar="DIR", help="Folder of compare.html (default reports/compare/<runs>)."),
    ] = None,
    figure_format: Annotated[str, typer.Option("--figure-format", metavar="FORMATS", help=_FORMAT_HELP)] = "png",
) -> None:
    """Compare run folders (a sweep's worst/run-NNNN too): scenario keys that differ, metric deltas, check status
    changes (a table on stdout) and overlaid figures (compare.html)."""
    from blfrun.output.compare import compare, default_compare_dir, text_table, write_compare

    formats = _figure_formats(figure_format)
    for run_dir in run_dirs:  # a tampered run folder is refused as report and check refuse it (exit 2)
        if (run_dir / "summary.json").is_file():  # else compare's own message (with the sweep-folder hint)
            _check_run_folder(run_dir)
    cmp = compare(run_dirs)
    from blfrun.app.outputs import check_output_path

    out_dir = default_compare_dir(cmp) if out is None else out
    check_output_path("--out", out_dir, run_dirs)  # (write_compare's own guard: a new folder or a comparison)
    typer.echo(text_table(cmp), nl=False)
    typer.echo(f"wrote {write_compare(cmp, out_dir, formats)}")


@app.command(cls=_Command)
@_interruptible
def check(
    args: Annotated[
        list[str] | None,
        typer.Argument(metavar="SCENARIO_OR_RUN_DIR... [PATH=VALUE]...", autocompletion=_complete_files,
                       show_default=False, help="Scenario files or run folders, then optional overrides for the "
                       "scenarios."),
    ] = None,
    sets: SetOption = None,
    junit: Annotated[
        Path | None, typer.Option("--junit", metavar="FILE", help="Also write JUnit XML to this file.")
    ] = None,
    engine: EngineOption = None,
    out: Annotated[
        Path | None,
        typer.Option("--out", "-o", metavar="DIR", help="Also publish each run under DIR/<name> (never over a run "
                     "of a different scenario)."),
    ] = None,
    list_checks: Annotated[bool, typer.Option("--list", help="List the checks and exit.")] = False,
) -> None:
    """Assert Theorem 1 in CI: every input is evaluated, each invalid one is an error test case.

    Exit 2 if any input is invalid (one line each on stderr; the valid ones still run), else 1 if any required
    check is not as expected, else 0. 130 when interrupted.
    """
    from blfrun.analysis.checks import format_counts, format_limit, format_value, headline, registered
    from blfrun.output.junit import SuiteResult, write_junit

    if list_checks:  # the builtin checks, then the installed plugins'
        for spec in registered():
            typer.echo(f"{spec.name:22s} {spec.summary}")
        return
    if not args:
        raise typer.BadParameter("give at least one scenario file or run folder (or --list)",
                                 param_hint="'SCENARIO_OR_RUN_DIR...'")  # fmt: skip
    files, overrides = _split_args(args, sets, "scenario_or_run_dir")
    from blfrun.app.outputs import check_output_path

    if junit is not None:
        _check_writable(junit)
    if out is not None:  # its run folders DIR/<name> are guarded one by one (_load_target)
        check_output_path("--out", out, files)
    items: list[tuple[Any, Any]] = []  # (target, None) or (None, SuiteResult of the error), in input order
    for path in files:
        try:
            items.append((_load_target(path, overrides, out), None))
        except BlfrunError as e:
            if _state["debug"]:
                raise
            items.append((None, SuiteResult.of_error(path.stem, str(path), e)))
            typer.echo(f"error: {e}", err=True)
    if out is not None:
        items = _one_scenario_per_run_folder(items, Path(out))
    if junit is not None:  # before anything runs: an input, a run or sweep folder, or inside a run --out publishes
        from blfrun.output.publish import default_run_dir

        published = [] if out is None else [default_run_dir(t.scenario, Path(out)) for t, _ in items
                                            if t is not None and t.scenario is not None]  # fmt: skip
        check_output_path("--junit", junit, files, publishes=published)
    from blfrun.app.ci import run_target

    results, all_ok = [], True
    for target, error in items:
        if error is not None:
            results.append(error)
            typer.echo(f"{error.name} ({error.source}): ERROR, not evaluated (see the error above)")
            continue
        try:
            res = run_target(target, engine, out)
        except BlfrunError as e:  # a plugin failed on this input (or its run could not be published): the next
            if _state["debug"]:
                raise
            results.append(SuiteResult.of_error(target.name, str(target.path), e))
            typer.echo(f"error: {e}", err=True)
            typer.echo(f"{target.name} ({target.path}): ERROR, not evaluated (see the error above)")
            continue
        results.append(res)
        req = [c for c in res.checks if c.get("required", True)]
        bad = [c for c in req if not c.get("as_expected")]
        all_ok &= not bad
        typer.echo(f"{res.name} ({res.source}): run {res.status}; {format_counts(res.checks)} — "
                   f"{headline(res.checks)} [{_seconds(res.seconds)}]")  # fmt: skip
        for c in res.checks:
            mark = "ok  " if c.get("as_expected") else ("FAIL" if c.get("required", True) else "--  ")
            line = f"  {mark} {c['name']:21s} {c['status']:15s} {format_value(c):>16s} {format_limit(c):<18s}"
            if not c.get("as_expected"):
                line += f" expected {c.get('expected')}" + (f": {c['reason']}" if c.get("reason") else "")
            typer.echo(line.rstrip())
    if junit is not None:
        write_junit(junit, results)
        typer.echo(f"wrote {junit}")
    invalid = sum(r.error is not None for r in results)
    if invalid:
        raise typer.Exit(2)
    raise typer.Exit(0 if all_ok else 1)


def _one_scenario_per_run_folder(items: list[tuple[Any, Any]], out: Path) -> list[tuple[Any, Any]]:
    """``check --out DIR``: an input whose run folder ``DIR/<name>`` is already that of an earlier input holding a
    different scenario (the same ``name``) becomes that input's error, before anything runs.

    The earlier input keeps the folder, so the same command always publishes the same folders; renaming the second
    (``p1-2``) would publish a folder no other command finds. The same scenario given twice reruns in place.
    """
    from blfrun.output.junit import SuiteResult
    from blfrun.output.publish import default_run_dir
    from blfrun.scenario.schema import scenario_hash

    taken: dict[Path, tuple[Any, str]] = {}  # run folder -> (the input that has it, its scenario hash)
    kept: list[tuple[Any, Any]] = []
    for target, error in items:
        if target is None or target.scenario is None:
            kept.append((target, error))
            continue
        s = target.scenario
        folder, digest = default_run_dir(s, out), scenario_hash(s)
        first = taken.setdefault(folder, (target.path, digest))
        if first[1] == digest:
            kept.append((target, error))
            continue
        msg = (f"{target.path}: name: {s.name!r}: --out {out}: its run folder {folder} is that of {first[0]} (the "
               "same name, another scenario); give the scenarios different names")  # fmt: skip
        kept.append((None, SuiteResult(target.name, str(target.path), error=msg)))
        typer.echo(f"error: {msg}", err=True)
    return kept


def _check_writable(path: Path) -> None:
    """Refuse an output file that cannot be written, before anything runs (bad input, exit 2)."""
    from blfrun.core.files import not_a_regular_file

    parent = path.parent if str(path.parent) else Path(".")
    # missing folders are created when the file is written (as pytest's --junitxml does): the nearest existing
    # ancestor must be a folder we may write into
    ancestor = parent
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        fail(f"--junit {path}: {ancestor} is not a folder")
    if path.is_dir():
        fail(f"--junit {path}: is a folder; give a file name")
    if (what := not_a_regular_file(path)) is not None:  # never replace a device, a FIFO or a link
        fail(f"--junit {path}: is {what}, not a regular file; give the name of a new or ordinary file")
    if not os.access(ancestor, os.W_OK) or (path.exists() and not os.access(path, os.W_OK)):
        fail(f"--junit {path}: not writable")


def _load_target(path: Path, overrides: dict[str, Any], out: Path | None):
    """One input of ``check``: :func:`blfrun.app.ci.load_target` (a scenario with the overrides applied).

    With ``--out``, a scenario's run folder is guarded as ``simulate`` guards it (a folder of a different
    scenario is refused, before anything runs).
    """
    from blfrun.app.ci import load_target

    if path.is_dir():  # a saved run
        if overrides:
            raise BlfrunError(f"{path}: --set applies to scenario files, not to a saved run folder")
        _check_run_folder(path)
        return load_target(path)
    target = load_target(path, overrides)
    if out is not None:
        from blfrun.output.publish import default_run_dir, guard_run_dir

        guard_run_dir(target.scenario, default_run_dir(target.scenario, Path(out)), False)
    return target


def _check_run_folder(run_dir: Path) -> None:
    """:func:`blfrun.results.run.validate_run_folder`, its note (series that cannot be verified) said on stderr."""
    from blfrun.results.run import validate_run_folder

    note = validate_run_folder(run_dir)
    if note is not None:  # readable, but never silently taken for a verified run
        typer.echo(f"note: {run_dir}: {note}", err=True)


@app.command(cls=_Command)
def schema(
    markdown: Annotated[bool, typer.Option("--markdown", help="The scenario reference as Markdown.")] = False,
) -> None:
    """Print the JSON Schema of the scenario format (for editor completion); installed plugins' kinds included
    (BLFRUN_NO_PLUGINS=1 for the builtin format only)."""
    if markdown:
        from blfrun.app.docgen import scenario_reference

        typer.echo(scenario_reference(), nl=False)
        return
    from blfrun.app.docgen import scenario_schema

    typer.echo(json.dumps(scenario_schema(), indent=2))


@app.command(cls=_Command)
def init(
    template: Annotated[
        str, typer.Argument(metavar="TEMPLATE", help="Starter: paper, urdf or ablation (see --list).")
    ] = "paper",
    directory: Annotated[
        Path, typer.Argument(metavar="DIR", help="Folder to write into (created if missing).")
    ] = Path("."),
    force: Annotated[bool, typer.Option("--force", help="Overwrite the starter's files if they exist.")] = False,
    list_: Annotated[
        bool, typer.Option("--list", help="List the starters, then the shipped scenarios by name, and exit.")
    ] = False,
) -> None:
    """Write a commented starter scenario (and sweep file) into a folder; existing files are kept (exit 2)."""
    from blfrun.scenario.starters import STARTERS, study_name, write_starter

    if list_:
        from blfrun.scenario.schema import shipped_names

        for s in STARTERS.values():
            typer.echo(f"{s.name:10s} {s.summary}")
        names = shipped_names()
        if names:  # what `blfrun simulate NAME` takes besides a file (an installed package may ship none)
            typer.echo(f"\nshipped scenarios, by name (blfrun simulate NAME): {', '.join(names)}")
        return
    written = write_starter(template, directory, force=force)
    for path in written:
        typer.echo(f"wrote {path}")
    typer.echo("next" + ("" if directory == Path(".") else f", in {directory}") + ":")
    for step in STARTERS[template].steps(study_name(directory)):
        typer.echo(f"  {step}")


def _process_age() -> float:
    """Seconds since this process started (Linux: /proc), or 0.0 where that cannot be read."""
    try:
        with open("/proc/self/stat", "rb") as f:
            start_ticks = int(f.read().rsplit(b")", 1)[1].split()[19])  # field 22, after the command's name
        with open("/proc/uptime", "rb") as f:
            uptime = float(f.read().split()[0])
        return max(0.0, uptime - start_ticks / os.sysconf("SC_CLK_TCK"))
    except (OSError, ValueError, IndexError):
        return 0.0


def _command_context(argv: list[str]) -> Any:
    """A context of the command that ``argv`` names (``blfrun``'s own when it names none), for its usage line: the
    option parser raises some usage errors (an option without its value) before any context exists."""
    group = typer.main.get_command(app)  # typer bundles its own click: its classes, not click's
    root = group.context_class(group, info_name="blfrun")
    for word in argv:
        if word.startswith("-"):
            continue
        cmd = group.get_command(root, word) if hasattr(group, "get_command") else None
        return cmd.context_class(cmd, info_name=word, parent=root) if cmd is not None else root
    return root


def _show_usage_error(e: Exception, argv: list[str]) -> None:
    """click's usage error display (usage line, help hint, message) with a "did you mean" for unknown options."""
    ctx = getattr(e, "ctx", None)
    if ctx is None:
        try:
            ctx = _command_context(argv)
        except Exception:  # the usage line is a courtesy: the error itself is still said below
            ctx = None
    message = e.format_message() if hasattr(e, "format_message") else str(e)
    possibilities = getattr(e, "possibilities", None)
    if possibilities:
        message = f"{e.message} (did you mean {' or '.join(possibilities)}?)"  # closest first
    if ctx is not None:
        typer.echo(ctx.get_usage(), err=True)
        typer.echo(f"Try '{ctx.command_path} --help' for help.\n", err=True)
    typer.echo(f"error: {message}", err=True)


def main(argv: list[str] | None = None) -> None:
    """Console-script entry point: run the app, turning user errors into exit code 2 (130 when interrupted)."""
    _state["interrupt_said"] = False
    try:
        rv = app(args=argv, prog_name="blfrun", standalone_mode=False)  # typer returns typer.Exit's code here
        if isinstance(rv, int) and not isinstance(rv, bool):
            if rv == 130 and not _state["interrupt_said"]:  # typer's own exit for a Ctrl-C outside a command
                typer.echo("interrupted", err=True)
            sys.exit(rv)
    except typer.Exit as e:
        sys.exit(e.exit_code)
    except BlfrunError as e:
        if _state["debug"]:
            raise
        typer.echo(f"error: {e}", err=True)
        sys.exit(2)
    except (typer.Abort, KeyboardInterrupt) as e:
        if isinstance(e.__cause__, EOFError) and not isinstance(e.__cause__, KeyboardInterrupt):
            # click turns an EOFError into Abort: a file ended early (never a Ctrl-C)
            if _state["debug"]:
                raise e.__cause__ from None
            typer.echo(f"error: a file ended unexpectedly ({e.__cause__ or 'EOFError'}); if it is numba's cache, "
                       "delete the __pycache__ folders of the blfrun package (run with --debug for the traceback)",
                       err=True)  # fmt: skip
            sys.exit(3)
        typer.echo("interrupted", err=True)
        sys.exit(130)
    except _CLICK_EXCEPTION as e:
        if type(e).__name__ == "NoArgsIsHelpError":
            e.show()  # the command's help, then (a command's, not blfrun's alone) what was missing
            ctx = getattr(e, "ctx", None)
            missing = [p for p in (ctx.command.params if ctx is not None and ctx.parent is not None else ())
                       if p.param_type_name == "argument" and p.required]  # fmt: skip
            if missing:
                typer.echo(f"\nerror: missing {(missing[0].metavar or missing[0].name.upper()).split()[0]}", err=True)
                sys.exit(2)
        else:
            _show_usage_error(e, sys.argv[1:] if argv is None else list(argv))
        sys.exit(getattr(e, "exit_code", 2))
    except (RecursionError, MemoryError) as e:
        # a last line of defence: the loaders refuse the inputs known to cause these, before anything runs
        if _state["debug"]:
            raise
        what = "nested too deeply" if isinstance(e, RecursionError) else "too large for the memory available"
        typer.echo(f"error: the input is {what} ({type(e).__name__}); simplify it (run with --debug for the "
                   "traceback)", err=True)  # fmt: skip
        sys.exit(2)
    except OutputError as e:  # the run was kept; an optional output failed
        if _state["debug"]:
            raise
        typer.echo(f"error: {e}", err=True)
        sys.exit(3)
    except Exception as e:  # bad input is a BlfrunError (exit 2): anything else is blfrun's (or a plugin's) fault
        if _state["debug"]:
            raise
        typer.echo(f"error: internal error, not your input: {type(e).__name__}: {e} (run with --debug for the "
                   "traceback, and please report it)", err=True)  # fmt: skip
        sys.exit(3)


class _QuietPipe(io.RawIOBase):
    """A standard stream's descriptor that goes quiet when its reader is gone (``blfrun check … | head -1``).

    The first write that meets a closed pipe (EPIPE) points the descriptor at ``/dev/null`` instead of raising,
    so the command goes on as if its terminal output had been read: its files (a JUnit report) are written and
    its exit code is its verdict's, not a broken pipe's. (git also stops writing quietly; here the verdict of a
    CI check must not depend on whoever reads its table.)
    """

    def __init__(self, fd: int) -> None:
        super().__init__()
        self.fd = fd

    def writable(self) -> bool:
        return True

    def fileno(self) -> int:
        return self.fd

    def isatty(self) -> bool:
        return os.isatty(self.fd)

    def write(self, data: Any) -> int:
        try:
            return os.write(self.fd, data)
        except BrokenPipeError:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, self.fd)
            os.close(devnull)
            return len(data)


def _quiet_on_closed_pipes() -> None:
    """Put :class:`_QuietPipe` under ``sys.stdout`` and ``sys.stderr`` (same encoding and buffering)."""
    for name in ("stdout", "stderr"):
        stream = getattr(sys, name)
        try:
            fd = stream.fileno()
            stream.flush()
        except (AttributeError, OSError, ValueError):  # None (closed at start-up), or not a real descriptor
            continue
        quiet = io.TextIOWrapper(io.BufferedWriter(_QuietPipe(fd)), encoding=stream.encoding, errors=stream.errors,
                                 line_buffering=stream.line_buffering, write_through=stream.write_through)  # fmt: skip
        setattr(sys, name, quiet)


def entry() -> None:
    """The ``blfrun`` console script: :func:`main`, then the process ends without the interpreter's teardown.

    Tearing down the ~1600 modules a run imports (numba's and LLVM's objects among them) took 0.4–0.7 s after
    every command had finished. Everything is written by then (atomically, files closed); the ``atexit``
    handlers still run and the standard streams are flushed. With other threads alive (a Dask client) the
    process exits the normal way, which joins them.
    """
    _quiet_on_closed_pipes()
    try:
        main()
        code = 0
    except SystemExit as e:
        if e.code is None or isinstance(e.code, int):
            code = e.code or 0
        else:  # sys.exit("message"): printed, exit status 1, as Python does
            print(e.code, file=sys.stderr)
            code = 1
    run_exitfuncs = getattr(atexit, "_run_exitfuncs", None)  # CPython's; elsewhere the normal exit
    if threading.active_count() > 1 or run_exitfuncs is None:
        sys.exit(code)
    run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            if stream is not None:  # None: the descriptor was closed when Python started (`blfrun … >&-`)
                stream.flush()
        except (OSError, ValueError):  # a closed pipe (`blfrun … | head`) or stream
            pass
    os._exit(code)


if __name__ == "__main__":
    entry()
