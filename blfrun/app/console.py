"""The ``blfrun`` console script: :func:`blfrun.app.cli.entry`, with a Ctrl-C while the command line loads handled.

The command line imports typer and click before any of its own code runs (~0.1 s); Python would print a
``KeyboardInterrupt`` traceback for a Ctrl-C or SIGTERM landing there. Here either is the same exit the commands
give (130, "interrupted", docs/cli.md), and a SIGTERM is taken from the start to the end of the command line.
"""

from __future__ import annotations

import signal
import sys
from typing import Any


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def entry() -> None:
    """Run the command line (the ``blfrun`` console script)."""
    # kept: the commands nest their own (blfrun.runtime.interrupts)
    if signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:
        signal.signal(signal.SIGTERM, _interrupt)
    try:
        from blfrun.app.cli import entry as cli_entry
    except KeyboardInterrupt:
        sys.stderr.write("interrupted\n")
        raise SystemExit(130) from None
    cli_entry()
