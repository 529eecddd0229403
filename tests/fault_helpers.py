"""Helpers of the fault-injection tests: the command line as real processes, paused at fault points."""

from __future__ import annotations

import os
import subprocess
import time
from pathlib import Path

from helpers import BLFRUN


def cli(*args: str, env: dict | None = None, cwd: Path | None = None) -> subprocess.CompletedProcess:
    """Run ``blfrun ARGS`` to completion (``env`` added to this process's environment)."""
    return subprocess.run([*BLFRUN, *args], capture_output=True, text=True, cwd=cwd,
                          env={**os.environ, **(env or {})}, timeout=300)  # fmt: skip


def start(*args: str, env: dict | None = None) -> subprocess.Popen:
    """Start ``blfrun ARGS`` in the background, its stdout and stderr piped."""
    return subprocess.Popen([*BLFRUN, *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env={**os.environ, **(env or {})})  # fmt: skip


def wait_for(proc: subprocess.Popen, needle: str, timeout: float = 120) -> list[str]:
    """Read the process's stderr until a line contains ``needle`` (``fault point X``); the lines read."""
    lines, t0 = [], time.monotonic()
    while time.monotonic() - t0 < timeout:
        line = proc.stderr.readline()
        lines.append(line)
        if needle in line:
            return lines
        if not line and proc.poll() is not None:
            break
    proc.kill()
    raise AssertionError(f"never saw {needle!r}: {lines} {proc.communicate()}")


def snapshot(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` by relative path, with its bytes."""
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}
