"""Publishing a run folder safely: one folder per run, swapped into place whole, under a lock.

The contract (docs/outputs.md lists each guarantee with the test that backs it):

* The folder is assembled under a temporary sibling and swapped into place atomically
  (:func:`blfrun.core.files.replace_folder`), so ``--out`` always holds either the previous run or the new one.
* A lock beside the destination (:class:`blfrun.core.files.FolderLock`) is held from the guard to the swap: a second
  process publishing to the same folder meanwhile is refused (:class:`blfrun.core.files.FolderBusy`, exit 2).
* Leftovers of a killed publish are recovered under the lock once the destination is accepted
  (:func:`blfrun.core.files.recover_folder`).
* :func:`guard_run_dir` runs inside :func:`publish_run` (whoever calls it): a folder is only ever replaced when
  it holds a blfrun run and nothing else; a run of a *different* scenario (by content hash) only with
  ``force``; a folder that holds anything else (a sweep, a folder of sweeps, files blfrun did not write) never.
* ``--out`` a symbolic link: the folder it points to is replaced, the link is kept; a link loop is refused and
  left as it is (:func:`blfrun.core.files.resolve_link`).
* Where a command may write at all (never over an input, never inside a run or sweep folder it does not own) is
  :func:`blfrun.app.outputs.check_output_path`, which the commands call before anything is written.
"""

from __future__ import annotations

import errno
import hashlib
import json
from pathlib import Path
from typing import TYPE_CHECKING

from blfrun.core.errors import BlfrunError, OutputError
from blfrun.core.files import (
    TMP_MARKER,
    FolderLock,
    atomic_write_json,
    fault_point,
    make_sibling_dir,
    recover_folder,
    replace_folder,
    resolve_link,
    safe_name,
)
from blfrun.core.plugins import PluginError
from blfrun.results.run import Run, write_run
from blfrun.scenario.overrides import toml_value
from blfrun.scenario.schema import Scenario, scenario_hash

if TYPE_CHECKING:
    from blfrun.analysis.checks import Judgement

__all__ = ["default_run_dir", "guard_run_dir", "publish_run", "is_own_run_folder", "MANIFEST", "RUN_ENTRIES"]

REPORTS_DIR = Path("reports")
MANIFEST = ".blfrun-run.json"  # the entries a published run folder holds (what a rerun may replace)
# what a run folder may hold without a manifest (folders written before it) or beside it: blfrun's own files
RUN_ENTRIES = frozenset({"summary.json", "timeseries.csv", "steps.csv", "timeseries.parquet", "steps.parquet",
                         "scenario.json", "scenario.toml", "report.html", "figures", "animation.gif", "error.txt",
                         MANIFEST})  # fmt: skip
_REPORT_LEFTOVERS = (".report.", ".figures.")  # temporaries of blfrun.output.run_report.render_report
_DISK_ERRORS = (errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM)
MARKERS = ("sweep.json", "summary.json")  # a folder holding one of these inside is a sweep or a run


def default_run_dir(s: Scenario, root: Path = REPORTS_DIR) -> Path:
    """``reports/<name>``, with the name reduced to one harmless path component.

    A scenario with overrides gets its own folder, ``reports/<name>+<path>=<value>,...`` (Hydra names its multirun
    folders by the overrides too), so ``--set`` never collides with the run of the file itself; a long list of
    overrides becomes ``<name>+<8 hex digits>`` of it.
    """
    name = s.name
    if s.overrides:
        text = ",".join(f"{k}={v if isinstance(v, str) else toml_value(v)}" for k, v in s.overrides.items())
        tag = text if len(text) <= 60 else hashlib.sha256(text.encode()).hexdigest()[:8]
        name = f"{name}+{tag}"
    return Path(root) / safe_name(name)


def _written_by_blfrun(run_dir: Path) -> set[str]:
    """The entry names a rerun may replace: the folder's manifest and blfrun's own file names."""
    allowed = set(RUN_ENTRIES)
    try:
        entries = json.loads((run_dir / MANIFEST).read_text()).get("entries", [])
        allowed |= {e for e in entries if isinstance(e, str)}
    except (OSError, ValueError, AttributeError):
        pass
    return allowed


def is_own_run_folder(folder: Path) -> bool:
    """Whether ``folder`` holds a run blfrun wrote and nothing else, so that it may be deleted as blfrun's own (a
    sweep's stale ``worst/run-NNNN``); never raises.

    Parameters
    ----------
    folder : Path
        The folder to look at.

    Returns
    -------
    bool
        True for a real folder (not a link) holding a ``summary.json`` (or only a failed run's ``error.txt``) and
        only the entries a rerun may replace.
    """
    try:
        if folder.is_symlink() or not folder.is_dir():
            return False
        names = {p.name for p in folder.iterdir()}
    except OSError:
        return False
    if "summary.json" not in names and names != {"error.txt"}:
        return False
    allowed = _written_by_blfrun(folder)
    return all(n in allowed or n.startswith(_REPORT_LEFTOVERS) for n in names)


def _check_run_dir(s: Scenario, out_dir: Path, force: bool) -> None:
    """The guard proper (no lock): see :func:`guard_run_dir`."""
    if not out_dir.exists():
        return
    if not out_dir.is_dir():
        raise BlfrunError(f"{out_dir} exists and is not a folder; choose another --out")
    entries = sorted(out_dir.iterdir())
    if not entries:
        return
    if (out_dir / "sweep.json").is_file():
        raise BlfrunError(f"{out_dir} holds a blfrun sweep; a run never replaces it (--force neither): "
                          "choose another --out")  # fmt: skip
    nested = [p.name for p in entries if p.is_dir() and any((p / m).is_file() for m in MARKERS)]
    if nested:
        raise BlfrunError(f"{out_dir} holds blfrun sweeps or runs ({', '.join(nested[:3])}); a run never "
                          "replaces them (--force neither): choose another --out")  # fmt: skip
    if not (out_dir / "summary.json").is_file():
        raise BlfrunError(f"{out_dir} is not empty and holds no blfrun run; it is never replaced (--force "
                          "neither): choose another --out")  # fmt: skip
    allowed = _written_by_blfrun(out_dir)
    foreign = [p.name for p in entries if p.name not in allowed and not p.name.startswith(_REPORT_LEFTOVERS)]
    if foreign:
        raise BlfrunError(f"{out_dir} holds files blfrun did not write ({', '.join(foreign[:3])}"
                          f"{', …' if len(foreign) > 3 else ''}); move them away or choose another --out")  # fmt: skip
    if force:
        return
    try:
        old = json.loads((out_dir / "summary.json").read_text()).get("provenance", {}).get("scenario_hash")
    except (OSError, ValueError, AttributeError):
        old = None
    if old != scenario_hash(s):
        raise BlfrunError(
            f"{out_dir} holds the results of a different scenario (hash {str(old)[:12]}); "
            "use --force to overwrite it, or --out to choose another folder"
        )


def guard_run_dir(s: Scenario, out_dir: Path, force: bool) -> None:
    """Refuse a destination that a run of ``s`` may not replace; recover leftovers of a killed run first.

    A missing or empty folder is fine; a run folder of the same scenario is fine; one of a different
    scenario needs ``force``. Refused whatever ``force``: a file, a sweep folder, a folder holding sweeps or
    runs, a folder without ``summary.json``, and a run folder holding files that blfrun did not write.
    :func:`publish_run` calls this again under its lock, so callers need not.

    Raises
    ------
    BlfrunError
        :class:`blfrun.core.files.FolderBusy` when another process is publishing to the folder.
    """
    out_dir = resolve_link(Path(out_dir))
    if not out_dir.parent.is_dir():
        return
    with FolderLock(out_dir, required=False):
        _recover_checked(s, out_dir, force)


def _recover_checked(s: Scenario, out_dir: Path, force: bool) -> None:
    """Check the destination, then recover a killed run's leftovers, then check what recovery restored.

    The guard runs first so that a refused destination's neighbours are never touched (exit 2 loses nothing).
    """
    _check_run_dir(s, out_dir, force)
    if recover_folder(out_dir):
        _check_run_dir(s, out_dir, force)


def publish_run(
    run: Run,
    out_dir: Path,
    report: bool = True,
    animation: bool = False,
    *,
    force: bool = False,
    figure_formats: tuple[str, ...] = ("png",),
    series_format: str = "csv",
    judgement: Judgement | None = None,
) -> Path:
    """Write the run files with the run's judgement and (optionally) the report, then swap the folder into place.

    Under the folder's lock: recover leftovers, :func:`guard_run_dir`'s checks, assemble, swap.

    Parameters
    ----------
    run : Run
    out_dir : Path
        Destination folder (a symbolic link: the folder it points to).
    report : bool
        Write ``figures/*.png`` and ``report.html``.
    animation : bool
        Also write the animation of the arm.
    force : bool
        Replace a run folder of a different scenario.
    figure_formats : tuple of str
        Formats of the report's figures (png, svg, pdf).
    series_format : {"csv", "parquet"}
        Format of the time series files (:func:`blfrun.results.run.write_run`).
    judgement : Judgement, optional
        What the checks say of the run (:func:`blfrun.analysis.checks.check_run`); when not given the run is judged here
        (:func:`blfrun.analysis.checks.judge`: checks that cannot be evaluated are written as ``checks_error``).

    Returns
    -------
    Path
        ``out_dir``.

    Raises
    ------
    BlfrunError
        The destination may not be replaced (see :func:`guard_run_dir`), or another process is publishing
        to it (:class:`blfrun.core.files.FolderBusy`); nothing was written then.
    """
    out_dir = Path(out_dir)
    target = resolve_link(out_dir)
    target.parent.mkdir(parents=True, exist_ok=True)
    with FolderLock(target):
        _recover_checked(run.scenario, target, force)
        fault_point("publish.locked")
        tmp = make_sibling_dir(target)
        try:
            if judgement is None:
                from blfrun.analysis.checks import judge

                judgement = judge(run)
            write_run(run, tmp, series_format, judgement=judgement)
            failed_output = None
            if report:
                from blfrun.output.run_report import render_report

                try:
                    render_report(tmp, animation=animation, figure_formats=figure_formats, series=run.series)
                except (BlfrunError, PluginError):  # bad input (a figure format) or a plugin's: said as such
                    raise
                except Exception as e:  # an optional output's own bug must not lose the run just simulated
                    failed_output = f"{type(e).__name__}: {e}"
                    _drop_report(tmp)
            entries = sorted(p.name for p in tmp.iterdir() if p.name != TMP_MARKER) + [MANIFEST]
            atomic_write_json(tmp / MANIFEST, {"format": 1, "entries": entries,
                                               "scenario_hash": scenario_hash(run.scenario)})  # fmt: skip
            fault_point("publish.assembled")
            replace_folder(tmp, target)
        except BaseException as e:
            import shutil

            shutil.rmtree(tmp, ignore_errors=True)
            if isinstance(e, OSError) and e.errno in _DISK_ERRORS:  # a full or read-only disk is no bug
                raise BlfrunError(f"cannot write the run folder {out_dir}: {e.strerror}; the previous contents "
                                  "are kept") from e  # fmt: skip
            raise
    if failed_output is not None:
        raise OutputError(f"the report could not be drawn ({failed_output}); the run folder {out_dir} was written "
                          f"without it (`blfrun report {out_dir}` tries again, `--debug` shows the traceback)")
    return out_dir


def _drop_report(folder: Path) -> None:
    """Remove what a failed report left in the folder being assembled: no half-drawn report is published."""
    import shutil

    for name in ("report.html", "animation.gif"):
        (folder / name).unlink(missing_ok=True)
    shutil.rmtree(folder / "figures", ignore_errors=True)
