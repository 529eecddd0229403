"""Errors that the command line reports as one clear line (no traceback): bad input with exit code 2, an optional
output that failed after the run was kept with exit code 3."""

from __future__ import annotations

from pathlib import Path

__all__ = ["BlfrunError", "ScenarioError", "OutputError"]


class BlfrunError(Exception):
    """Base of blfrun's user-facing errors."""


class ScenarioError(BlfrunError):
    """An invalid scenario (or sweep) file.

    Parameters
    ----------
    path : Path or str or None
        The file at fault.
    key : str or None
        Dotted key inside the file (``controller.sigma``), when one is at fault.
    message : str
        What is wrong, and where useful how to fix it.
    """

    def __init__(self, path: Path | str | None, key: str | None, message: str) -> None:
        self.path = None if path is None else str(path)
        self.key = key
        self.message = message
        where = self.path or "<scenario>"
        if key:
            where += f": {key}"
        super().__init__(f"{where}: {message}")


class OutputError(Exception):
    """An optional output (the report, its figures, the animation) failed after the run itself was kept: not bad
    input (exit 3, not 2); the message says what was written and how to try the output again."""
