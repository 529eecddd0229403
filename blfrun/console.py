"""The ``blfrun`` console script: :func:`blfrun.cli.entry`, with a Ctrl-C while the command line loads handled.

The command line imports typer and click before any of its own code runs (~0.1 s); Python would print a
``KeyboardInterrupt`` traceback for a Ctrl-C or SIGTERM landing there. Here either is the same exit the commands
give (130, "interrupted", docs/cli.md), and a SIGTERM is taken from the start.
"""

from __future__ import annotations

import signal
import sys
from typing import Any


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def entry() -> None:
    """Run the command line (the ``blfrun`` console script)."""
    previous = None
    if signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:
        previous = signal.signal(signal.SIGTERM, _interrupt)
    try:
        from blfrun.cli import entry as cli_entry
    except KeyboardInterrupt:
        sys.stderr.write("interrupted\n")
        raise SystemExit(130) from None
    if previous is not None:
        signal.signal(signal.SIGTERM, previous)  # the commands install their own (blfrun.interrupts)
    cli_entry()
