"""Errors that the command line reports as one clear line with exit code 2 (no traceback)."""

from __future__ import annotations

from pathlib import Path

__all__ = ["BlfrunError", "ScenarioError"]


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
