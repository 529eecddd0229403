"""The run report: ``report.html`` and ``figures/*.png`` (and optionally ``animation.gif``) in a run folder.

:func:`render_report` draws everything from the *saved* folder (summary.json, timeseries.csv, steps.csv), so that
``blfrun simulate`` (which calls it on the folder it is assembling) and ``blfrun report RUN_DIR`` (which re-renders
an existing folder) produce the same report. (``blfrun simulate`` hands over the series it has just written
instead of reading them back: the same values, bit for bit.) The checks shown are summary.json's; a folder
written before checks existed gets them evaluated from its saved data (without modifying summary.json).

:func:`rerender_report` (``blfrun report``) re-renders a published folder as publishing writes one: under the
folder's :class:`~blfrun.core.files.FolderLock` (a concurrent ``blfrun simulate --out`` is refused, or refuses it), in a
sibling copy (hard links of the run's files) swapped in whole, so the folder never mixes two runs.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from blfrun.core.files import (
    FolderLock,
    atomic_write_text,
    fault_point,
    make_sibling_dir,
    recover_folder,
    replace_folder,
    resolve_link,
)

if TYPE_CHECKING:
    from blfrun.results.run import TimeSeries

__all__ = ["render_report", "rerender_report", "REPORT_FILE", "FIGURES_DIR", "ANIMATION_FILE"]

REPORT_FILE = "report.html"
FIGURES_DIR = "figures"
ANIMATION_FILE = "animation.gif"


def _robot_for(summary: dict, run_dir: Path):
    """The run's robot when it is not the builtin two-link (for drawing the arm), or None."""
    if (summary.get("scenario") or {}).get("robot", {}).get("kind") == "twolink":
        return None
    try:
        from blfrun.analysis.checks import scenario_of_summary

        s = scenario_of_summary(summary, run_dir)
        return s.robot.build(s.base_dir)
    except Exception:  # noqa: BLE001 - the animation then shows the end-effector only
        return None


def render_report(run_dir: Path, animation: bool | None = None, *, figure_formats: Sequence[str] = ("png",),
                  series: TimeSeries | None = None) -> Path:  # fmt: skip
    """Render the report of a run folder in place.

    Parameters
    ----------
    run_dir : Path
        A complete run folder.
    animation : bool, optional
        Write ``animation.gif``. Default: keep whatever the folder had (re-render it if present).
    figure_formats : sequence of str
        Formats of ``figures/*``: any of ``png``, ``svg``, ``pdf`` (the page shows PNG, else SVG, and links the
        others).
    series : TimeSeries, optional
        The folder's series already in memory (:func:`blfrun.output.publish.publish_run` passes the run it has just
        written, whose files hold the same values, bit for bit): the figures are drawn from them instead of
        reading the files back.

    Raises
    ------
    ValueError
        For an unknown figure format (before anything is written).

    Returns
    -------
    Path
        The report.html written.
    """
    from blfrun.output.figures import check_formats
    from blfrun.output.html import render_html
    from blfrun.output.workers import draw_figures
    from blfrun.results.run import read_run, read_summary

    formats = check_formats(figure_formats)
    run_dir = Path(run_dir)
    if series is None or animation or (run_dir / ANIMATION_FILE).is_file():
        summary, data, steps = read_run(run_dir)
        frames: tuple | TimeSeries = (data, steps)
    else:
        summary = read_summary(run_dir)
        frames = series
    checks = summary.get("checks")
    if checks is None and "checks_error" in summary:
        checks = []
    elif checks is None:
        from blfrun.analysis.checks import check_folder

        _, th, objs = check_folder(run_dir)
        checks = [c.to_dict() for c in objs]
        summary = {**summary, "theory": th.to_dict()}
    if animation is None:
        animation = (run_dir / ANIMATION_FILE).is_file()
    tmp = Path(tempfile.mkdtemp(prefix=".report.", dir=run_dir))
    try:
        figures = draw_figures(summary, frames, tmp / FIGURES_DIR, formats)
        anim = None
        if animation:
            from blfrun.output.animation import make_animation

            make_animation(summary, data, tmp / ANIMATION_FILE, robot=_robot_for(summary, run_dir))
            anim = ANIMATION_FILE
        html = render_html(summary, checks, figures, anim)
        fig_dir = run_dir / FIGURES_DIR
        old = None
        if fig_dir.exists():
            old = run_dir / f".figures.old.{os.getpid()}"
            fig_dir.rename(old)
        (tmp / FIGURES_DIR).rename(fig_dir)
        if anim:
            os.replace(tmp / ANIMATION_FILE, run_dir / ANIMATION_FILE)
        else:
            (run_dir / ANIMATION_FILE).unlink(missing_ok=True)
        atomic_write_text(run_dir / REPORT_FILE, html)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return run_dir / REPORT_FILE


def rerender_report(run_dir: Path, animation: bool | None = None, *,
                    figure_formats: Sequence[str] = ("png",)) -> Path:  # fmt: skip
    """Re-render the report of a published run folder: under its lock, in a sibling copy, swapped in whole.

    Parameters are those of :func:`render_report`.

    Raises
    ------
    blfrun.core.files.FolderBusy
        Another blfrun process is writing the folder (nothing was changed).

    Returns
    -------
    Path
        The report.html written.
    """
    run_dir = Path(run_dir)
    try:
        return _rerender(run_dir, resolve_link(run_dir), animation, figure_formats)
    except OSError as e:  # a read-only or full place: one line, the folder as it was
        import errno

        from blfrun.core.errors import BlfrunError

        if not isinstance(e, PermissionError) and e.errno not in (errno.ENOSPC, errno.EDQUOT, errno.EROFS):
            raise
        raise BlfrunError(f"cannot write the report of {run_dir}: {e.strerror}; the folder is unchanged") from None


def _rerender(run_dir: Path, target: Path, animation: bool | None, figure_formats: Sequence[str]) -> Path:
    with FolderLock(target):
        fault_point("report.locked")
        recover_folder(target)  # the sibling of a killed report (or publish) is removed
        tmp = make_sibling_dir(target)
        try:
            try:  # the run's files as hard links (never rewritten in place), beside the temporary's marker
                shutil.copytree(target, tmp, symlinks=True, copy_function=os.link, dirs_exist_ok=True)
            except OSError:  # a file system without hard links: copies, into a fresh temporary
                shutil.rmtree(tmp, ignore_errors=True)
                tmp = make_sibling_dir(target)
                shutil.copytree(target, tmp, symlinks=True, dirs_exist_ok=True)
            render_report(tmp, animation, figure_formats=figure_formats)
            replace_folder(tmp, target)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
    return run_dir / REPORT_FILE
