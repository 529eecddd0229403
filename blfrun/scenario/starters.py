"""Starter projects that ``blfrun init`` writes, built from the scenarios shipped with blfrun.

Contract
--------
* The shipped scenarios (``scenarios/`` in a source checkout) are package data: an installed wheel carries them
  at ``blfrun/scenarios/``; :func:`shipped_scenarios` finds them in either layout.
* A :class:`Starter` is a named set of files. Scenario files are a shipped scenario with a header comment that
  says how to validate, run and change it, so a starter always holds the values of a scenario that the test
  suite and CI run; relative paths inside it (a URDF) are written beside it with the same relative layout.
* :func:`write_starter` writes nothing when any of its files exists, unless ``force`` (then those files are
  replaced); other files in the folder are never touched.
"""

from __future__ import annotations

import difflib
import json
import unicodedata
from dataclasses import dataclass
from pathlib import Path

from blfrun.core.errors import BlfrunError
from blfrun.core.files import not_a_regular_file

__all__ = [
    "Starter",
    "StarterFile",
    "StarterError",
    "STARTERS",
    "shipped_scenarios",
    "starter_files",
    "write_starter",
]


class StarterError(BlfrunError):
    """An unknown starter name, or starter files that already exist (without ``force``)."""


def shipped_scenarios() -> Path:
    """Folder of the scenarios shipped with blfrun.

    Returns
    -------
    Path
        ``blfrun/scenarios/`` of an installed wheel (package data), else ``scenarios/`` of the source checkout
        this module was imported from (an editable install or ``PYTHONPATH``).

    Raises
    ------
    StarterError
        If neither exists (a broken installation).
    """
    package = Path(__file__).resolve().parents[__name__.count(".") - 1]  # blfrun/, wherever this module sits in it
    for folder in (package / "scenarios", package.parent / "scenarios"):
        if (folder / "paper.toml").is_file():
            return folder
    raise StarterError(
        f"the shipped scenarios are missing: neither {package / 'scenarios'} nor {package.parent / 'scenarios'}"
    )


@dataclass(frozen=True)
class StarterFile:
    """One file of a starter.

    Attributes
    ----------
    path : str
        Where it is written, relative to the target folder (``/``-separated).
    source : str
        The shipped file it is made from, relative to :func:`shipped_scenarios`; empty when ``text`` is the
        whole content.
    header : str
        Comment lines put before the shipped file's content (or the whole content when ``source`` is empty).
    study : str
        The ``name`` this file gives its results (``reports/<name>``) when written as shipped; empty for a file
        that names no study (a URDF, a sweep's base). Written into a named folder, the file takes the folder's
        name instead (:func:`write_starter`).
    """

    path: str
    source: str = ""
    header: str = ""
    study: str = ""

    def text(self, study: str | None = None) -> str:
        """The content to write; with ``study``, the file's ``name`` (and the paths it mentions) become it."""
        body = (shipped_scenarios() / self.source).read_text(encoding="utf-8") if self.source else ""
        text = self.header + body
        if study is None or not self.study or study == self.study:
            return text
        line = f'name = "{self.study}"'
        assert text.count(f"\n{line}") == 1, (self.path, line)  # the shipped file's own name line, once
        text = text.replace(f"\n{line}", f"\nname = {json.dumps(study, ensure_ascii=False)}")
        return _renamed_reports(text, self.study, study)


@dataclass(frozen=True)
class Starter:
    """A named starter project.

    Attributes
    ----------
    name : str
        The template name given to ``blfrun init``.
    summary : str
        One line for ``blfrun init --list``.
    files : tuple of StarterFile
        What it writes.
    next_steps : tuple of str
        Commands to try next, relative to the target folder.
    """

    name: str
    summary: str
    files: tuple[StarterFile, ...]
    next_steps: tuple[str, ...]

    def steps(self, study: str | None = None) -> tuple[str, ...]:
        """The next steps of a starter whose study is named ``study`` (see :func:`study_name`)."""
        old = next((f.study for f in self.files if f.study), "")
        if study is None or not old:
            return self.next_steps
        return tuple(_renamed_reports(s, old, study) for s in self.next_steps)


def _renamed_reports(text: str, old: str, new: str) -> str:
    """``text`` with the results folders of study ``old`` (a run's or a sweep's) named after study ``new``."""
    for folder in ("reports/", "reports/sweeps/"):
        text = text.replace(f"{folder}{old}/", f"{folder}{new}/")
    return text


def _header(title: str, commands: tuple[str, ...], extra: str = "") -> str:
    """The comment block that opens a starter scenario: what it is, how to run it, where the keys are described."""
    lines = [
        f"# {title}",
        "# Written by `blfrun init`. Try (from this folder):",
        *(f"#   {c}" for c in commands),
        "# Every key is described by `blfrun schema --markdown` (the scenario reference); a key left out takes",
        "# its default. Change a value, then `blfrun validate` the file before running it.",
    ]
    if extra:
        lines += [f"# {line}" if line else "#" for line in extra.splitlines()]
    return "\n".join(lines) + "\n#\n"


_PAPER_STEPS = (
    "blfrun validate paper.toml",
    "blfrun simulate paper.toml        # writes reports/paper/ (report.html, figures, time series)",
    "blfrun check paper.toml           # Theorem 1, check by check (exit 1 if one is not as expected)",
)
_URDF_STEPS = (
    "blfrun validate arm3.toml",
    "blfrun simulate arm3.toml         # writes reports/arm3/",
    "blfrun check arm3.toml",
)
_ABLATION_STEPS = (
    "blfrun validate paper.toml",
    "blfrun sweep ablation.toml        # 4 runs; writes reports/sweeps/ablation/ (results.csv, report.html)",
)

_ABLATION_SWEEP = """\
# A starter ablation: the paper's scenario (paper.toml beside this file) with two design choices varied,
# the barrier of the controller and the leakage sigma of the adaptation law (30): 2 x 2 = 4 runs of 25 s.
# Written by `blfrun init ablation`. Run it (from this folder) with
#   blfrun sweep ablation.toml
# which writes reports/sweeps/ablation/: results.csv (one row per run: metrics, check statuses) and
# report.html. An interrupted sweep resumes where it stopped; a sweep with more axes only runs the new points.
name = "ablation"
description = "barrier x sigma on the paper's scenario, starting on x_d(0)"
base = "paper.toml"          # the scenario every run starts from (relative to this file)
unset = ["initial.q"]        # keys removed from the base first: the start is given as a position below
worst = 2                    # the 2 worst runs (smallest constraint margin) get a full run report

[set]                        # fixed changes, applied to every run
# Start at rest on x_d(0): the paper's x(0) = 0 is outside the constant barrier's feasible set |z(0)| < k_c - k_d
# (Remark 1), and every constant-barrier run would stop at t = 0.
initial.x = [0.14, 0.0]
simulation.duration = 25.0   # the force plateau (11-20 s) is where the margins are smallest

[grid]                       # the cartesian product of these axes; the first varies slowest
controller.barrier = ["time-varying", "constant"]
controller.sigma = [0.0, 0.01]
# More axis forms (uncomment to use):
# reference.saturation = ["soft", "hard", "none"]
# force.amplitude = { values = [0.5, 1.0, 2.0], multiply = true, name = "force_scale" }   # scales the pulse
# "initial.x[0]" = { linspace = [-0.1, 0.1, 5], name = "x0_1" }
"""

STARTERS: dict[str, Starter] = {
    s.name: s
    for s in (
        Starter(
            "paper",
            "Section IV of the paper: two-link arm, 0.3 m box, circle (46), force pulse (47)",
            (StarterFile("paper.toml", "paper.toml", _header("The paper's simulation study.", _PAPER_STEPS), "paper"),),
            _PAPER_STEPS,
        ),
        Starter(
            "urdf",
            "a 3-joint spatial arm from a URDF (Pinocchio), 3-D box, gravity, uncertain masses",
            (
                StarterFile(
                    "arm3.toml",
                    "arm3.toml",
                    _header(
                        "An arm from a URDF.",
                        _URDF_STEPS,
                        "robot.urdf is relative to this file: replace robots/arm3.urdf by your robot's URDF, set\n"
                        "robot.frame to its end-effector link, lock joints (robot.locked_joints) until as many\n"
                        "joints are left as robot.task_axes has entries, and move task.origin / initial.q into\n"
                        "its workspace.",
                    ),
                    "arm3",
                ),
                StarterFile("robots/arm3.urdf", "robots/arm3.urdf"),
            ),
            _URDF_STEPS,
        ),
        Starter(
            "ablation",
            "the paper's scenario and a 4-run sweep over the barrier and the leakage sigma",
            (
                StarterFile("paper.toml", "paper.toml", _header("The base scenario of ablation.toml.", _PAPER_STEPS)),
                StarterFile("ablation.toml", header=_ABLATION_SWEEP, study="ablation"),
            ),
            _ABLATION_STEPS,
        ),
    )
}
"""The starters, by template name."""


def starter_files(name: str) -> Starter:
    """The starter called ``name``.

    Raises
    ------
    StarterError
        If there is no such starter (the message lists them and suggests the closest).
    """
    if name in STARTERS:
        return STARTERS[name]
    close = difflib.get_close_matches(name, list(STARTERS), n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    raise StarterError(f"unknown starter {name!r}{hint}; the starters are {', '.join(STARTERS)}")


def study_name(directory: str | Path) -> str | None:
    """The name a starter written into ``directory`` gives its study: the folder's own name (``blfrun init paper
    my-study`` writes to ``reports/my-study``), or None (the shipped names) for the current folder or a folder name
    that is not a plain scenario name (one line of printable text)."""
    if Path(directory) == Path("."):
        return None
    name = Path(directory).absolute().name
    if not name or name.strip() != name or any(unicodedata.category(c) in ("Cc", "Cs", "Zl", "Zp") for c in name):
        return None
    return name


def write_starter(name: str, directory: str | Path = ".", *, force: bool = False) -> list[Path]:
    """Write the starter ``name`` into ``directory`` (created if missing).

    The file that names the study (the scenario, or the sweep of ``ablation``) takes the folder's name
    (:func:`study_name`), so its results go to ``reports/<folder>``; written into the current folder, the
    shipped names stay.

    Parameters
    ----------
    name : str
        A key of :data:`STARTERS`.
    directory : str or Path
        Target folder.
    force : bool
        Replace starter files that already exist. Without it, nothing is written when any exists.

    Returns
    -------
    list of Path
        The files written, in the starter's order.

    Raises
    ------
    StarterError
        For an unknown name, existing files (without ``force``), or a target that is not a folder.
    """
    starter = starter_files(name)
    root = Path(directory)
    if root.exists() and not root.is_dir():
        raise StarterError(f"{root}: not a folder")
    study = study_name(root)
    targets = [(root / f.path, f.text(study)) for f in starter.files]
    folders = [str(p) for p, _ in targets if p.is_dir()]
    if folders:
        raise StarterError(f"{', '.join(folders)}: a folder where the starter writes a file; nothing written")
    odd = [f"{p} is {what}" for p, _ in targets if (what := not_a_regular_file(p)) is not None]
    if odd:  # never written through, even with force: a link, a FIFO or a device is not a starter file
        raise StarterError(f"{', '.join(odd)}, not a regular file; nothing written")
    existing = [str(p) for p, _ in targets if p.exists() or p.is_symlink()]
    if existing and not force:
        raise StarterError(f"{', '.join(existing)} already exist{'s' if len(existing) == 1 else ''}; "
                           "nothing written (use --force to overwrite)")  # fmt: skip
    for path, text in targets:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8", newline="\n")
    return [p for p, _ in targets]
