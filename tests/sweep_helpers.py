"""Helpers of the sweep tests: tiny sweep files on short horizons over the paper's scenario."""

from __future__ import annotations

import json
from pathlib import Path

from helpers import ROOT

PAPER = ROOT / "scenarios" / "paper.toml"

HEADER = f"""
base = {json.dumps(str(PAPER))}
checks = false
[set]
simulation.duration = 1.0
simulation.output_dt = 0.05
"""


def write_sweep(folder: Path, body: str, name: str = "tiny", top: str = "", header: str = HEADER) -> Path:
    """A sweep file ``<folder>/<name>.toml``: the paper's scenario, 1 s horizon, no checks, plus ``body``.

    ``top`` holds top-level keys (``unset``, ``on_invalid`` …), which must come before the first table.
    """
    path = Path(folder) / f"{name}.toml"
    path.write_text(f"name = {json.dumps(name)}\n{top}\n{header}\n{body}\n")
    return path


def comparable(df):
    """A results table without its wall times (the only columns that differ between identical sweeps)."""
    return df.drop(columns=[c for c in ("wall_time_s", "checks_time_s") if c in df.columns])
