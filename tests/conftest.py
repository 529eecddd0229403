"""Shared fixtures, and the signal state the tests model."""

from __future__ import annotations

import os
import signal

import pytest
from helpers import ROOT

import blfrun
from blfrun.scenario.schema import Scenario

# The Ctrl-C tests model a user at a terminal: SIGINT raises KeyboardInterrupt. A suite started with SIGINT ignored
# (a background job of a non-interactive shell: `bash -c 'pytest' &`) would pass that on to every blfrun it starts,
# which then rightly keeps it ignored (blfrun.runtime.interrupts), and every real-SIGINT test would fail. (A handler,
# unlike
# SIG_IGN, is not inherited across exec: the processes the tests start get the default, as from a terminal.)
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

# The blfrun processes the tests start (~150) import blfrun's ~170 modules each; with PYTHONDONTWRITEBYTECODE set
# (some sandboxes and CI images set it) every one of them compiled those sources again (~0.25 s a process). A
# user's environment writes bytecode; so do the processes of the suite, into the checkout's __pycache__ folders.
os.environ.pop("PYTHONDONTWRITEBYTECODE", None)


@pytest.fixture
def paper() -> Scenario:
    """The shipped paper scenario."""
    return blfrun.load_scenario(ROOT / "scenarios" / "paper.toml")
