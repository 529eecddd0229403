"""Publishing a run folder safely: one folder per run, swapped into place whole.

The folder is assembled under a temporary name beside its destination and renamed into place, so a run
folder is never half-written and an interrupted run leaves the previous results untouched. A folder that
holds a *different* scenario (by content hash) is not overwritten without ``force``.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path

from blfrun.errors import BlfrunError
from blfrun.io import current_umask, safe_name
from blfrun.run import Run, write_run
from blfrun.scenario import Scenario, scenario_hash

__all__ = ["default_run_dir", "guard_run_dir", "publish_run"]

REPORTS_DIR = Path("reports")


def default_run_dir(s: Scenario, root: Path = REPORTS_DIR) -> Path:
    """``reports/<name>``, with the name reduced to one harmless path component."""
    return Path(root) / safe_name(s.name)


def guard_run_dir(s: Scenario, out_dir: Path, force: bool) -> None:
    """Refuse to overwrite a run folder that belongs to a different scenario, or a folder that is no run.

    Raises
    ------
    BlfrunError
    """
    out_dir = Path(out_dir)
    if not out_dir.exists() or force:
        return
    if not out_dir.is_dir():
        raise BlfrunError(f"{out_dir} exists and is not a folder")
    summary = out_dir / "summary.json"
    if not summary.is_file():
        if any(out_dir.iterdir()):
            raise BlfrunError(f"{out_dir} is not empty and holds no blfrun run; use --force to replace it")
        return
    try:
        old = json.loads(summary.read_text()).get("provenance", {}).get("scenario_hash")
    except (OSError, ValueError):
        old = None
    if old != scenario_hash(s):
        raise BlfrunError(
            f"{out_dir} holds the results of a different scenario (hash {str(old)[:12]}); "
            "use --force to overwrite it, or --out to choose another folder"
        )


def _attach_checks(run: Run) -> None:
    """Theorem 1's constants and the checks into ``run.extra`` (so into summary.json), unless already there."""
    if "checks" in run.extra or "checks_error" in run.extra:
        return
    from blfrun.checks import check_run

    try:
        check_run(run)
    except Exception as e:  # noqa: BLE001 - the run's results are still written; the error is reported
        run.extra["checks_error"] = f"{type(e).__name__}: {e}"


def publish_run(
    run: Run, out_dir: Path, report: bool = True, animation: bool = False, *, figure_formats: tuple[str, ...] = ("png",)
) -> Path:
    """Evaluate the checks, write the run files and (optionally) the report, then swap the folder into place.

    Parameters
    ----------
    run : Run
    out_dir : Path
        Destination folder.
    report : bool
        Write ``figures/*.png`` and ``report.html``.
    animation : bool
        Also write the animation of the arm.
    figure_formats : tuple of str
        Formats of the report's figures (png, svg, pdf).
    """
    out_dir = Path(out_dir)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", suffix=".tmp", dir=out_dir.parent))
    tmp.chmod(0o777 & ~current_umask())  # mkdtemp makes it 0700; the published folder is an ordinary folder
    try:
        _attach_checks(run)
        write_run(run, tmp)
        if report:
            from blfrun.report import render_report

            render_report(tmp, animation=animation, figure_formats=figure_formats)
        backup = None
        if out_dir.exists():
            backup = out_dir.with_name(f".{out_dir.name}.old-{tmp.name.rsplit('.', 2)[-2]}")
            out_dir.rename(backup)
        try:
            tmp.rename(out_dir)
        except BaseException:
            if backup is not None:  # put the previous results back
                backup.rename(out_dir)
            raise
        if backup is not None:
            shutil.rmtree(backup, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out_dir
