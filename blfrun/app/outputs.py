"""Where a command may write: the one rule every output option (``--junit``, ``--out``) is checked against.

An output path is refused (:class:`~blfrun.core.errors.BlfrunError`, one line naming the option and the path, exit 2)
before the command writes anything when it

* is one of the command's inputs, however it is spelt: a symbolic link to it, ``x/../p1.toml``, a hard link (the
  same inode), or lies inside an input folder;
* is, or lies inside, a blfrun run folder or sweep folder that the command does not own (``--junit
  RUN/summary.json``, ``--junit SWEEP/sweep.json``, ``compare --out RUN/cmp``, ``simulate --out SWEEP/x``);
* is, or lies inside, a folder the same command publishes whole (``check --out D --junit D/<name>/j.xml``: the
  file would be swapped away, or left in a run folder as a file blfrun did not write);
* cannot be resolved: a symbolic link loop (``--out`` is left as it is).

A folder counts as a run when it holds ``summary.json`` and a run's manifest or time series, as a sweep when it
holds ``sweep.json`` and a sweep's records, table or validation list: an ancestor that merely holds a file called
``summary.json`` (a user's project folder) is not a run.
"""

from __future__ import annotations

import errno
import os
from collections.abc import Iterable
from pathlib import Path

from blfrun.core.errors import BlfrunError

__all__ = ["check_output_path", "blfrun_folder"]

# (what, the marker file, the entries of which one must be there too)
_FOLDER_KINDS = (
    ("run", "summary.json", (".blfrun-run.json", "timeseries.csv", "timeseries.parquet")),
    ("sweep", "sweep.json", ("records", "validated.json", "results.csv")),
)


def blfrun_folder(folder: Path) -> str | None:
    """What blfrun folder ``folder`` is, by its marker file and one of its entries (never raises).

    Parameters
    ----------
    folder : Path
        Any path (links followed).

    Returns
    -------
    str or None
        ``"run"`` or ``"sweep"``; None for anything else (a missing path, a file, a user's folder).
    """
    try:
        for what, marker, signs in _FOLDER_KINDS:
            if os.path.isfile(folder / marker) and any(os.path.lexists(folder / s) for s in signs):
                return what
    except OSError:
        pass
    return None


def _real(path: Path) -> Path:
    """``path`` with every existing symbolic link and ``..`` resolved (the part that does not exist kept as given)."""
    return Path(os.path.realpath(path))


def _inside(path: Path, folder: Path) -> bool:
    return path == folder or folder in path.parents


def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samestat(os.stat(a), os.stat(b))  # links followed: symlinks and hard links are caught
    except OSError:
        return False


def check_output_path(
    option: str,
    path: Path,
    inputs: Iterable[Path] = (),
    *,
    owned: Iterable[Path] = (),
    publishes: Iterable[Path] = (),
) -> None:
    """Refuse an output path that would overwrite an input or write where the command has no business.

    Parameters
    ----------
    option : str
        The option that named the path (``--junit``, ``--out``), for the message.
    path : Path
        The file or folder the command will write.
    inputs : iterable of Path
        The files and folders the command reads (scenario files, run folders, sweep files).
    owned : iterable of Path
        Folders the command itself replaces or writes into (``simulate --out RUN``, ``sweep --out SWEEP``): being
        a run or sweep folder is no objection there (the command's own guard decides), their ancestors still are
        checked.
    publishes : iterable of Path
        Folders the command publishes whole besides ``path`` (``check --out``'s run folders).

    Raises
    ------
    BlfrunError
        ``{option} {path}: …``, one line, when the path is refused.
    """
    path = Path(path)
    try:
        os.stat(path)
    except OSError as e:
        if e.errno == errno.ELOOP:
            raise BlfrunError(f"{option} {path}: a symbolic link loop ({e.strerror}); it is left as it is: "
                              "choose another path") from None  # fmt: skip
    real = _real(path)
    for inp in inputs:
        if _same_file(path, inp) or real == _real(inp):  # (x/../p1.toml with x missing: the write creates x)
            raise BlfrunError(f"{option} {path}: is an input of this command ({inp}); choose another path")
        if os.path.isdir(inp) and _inside(real, _real(inp)):
            raise BlfrunError(f"{option} {path}: is inside the input folder {inp}; choose a path outside it")
    for folder in publishes:
        if _inside(real, _real(folder)):
            raise BlfrunError(f"{option} {path}: is inside the run folder {folder} that this command publishes "
                              "(it is replaced whole); choose a path outside it")  # fmt: skip
    mine = {_real(p) for p in owned}
    for folder in (real, *real.parents):
        if folder in mine:
            continue
        what = blfrun_folder(folder)
        if what is not None:
            where = "is the" if folder == real else "is inside the"
            raise BlfrunError(f"{option} {path}: {where} blfrun {what} folder {folder}, which this command does not "
                              "write; choose a path outside it")  # fmt: skip
