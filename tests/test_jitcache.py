"""Numba cache hygiene: damaged cache files are removed before numba reads them (issue: a truncated cache file made
every run end as "interrupted")."""

from __future__ import annotations

import pickle
import shutil
import subprocess
import sys

import pytest
from helpers import ROOT

from blfrun.runtime import jitcache


def _index(path, ok=True):
    data = pickle.dumps("numba-version") + pickle.dumps({"overloads": 1})
    path.write_bytes(data if ok else data[:7])


def test_damaged_files_are_removed_with_the_rest_of_their_function(tmp_path, monkeypatch):
    monkeypatch.setattr(jitcache, "_cache_dirs", lambda: [tmp_path])
    _index(tmp_path / "twolink._rhs-59.py311.nbi")
    (tmp_path / "twolink._rhs-59.py311.1.nbc").write_bytes(pickle.dumps(b"code" * 100))
    _index(tmp_path / "twolink._args-229.py311.nbi", ok=False)  # truncated index
    (tmp_path / "twolink._args-229.py311.1.nbc").write_bytes(pickle.dumps(b"code"))
    _index(tmp_path / "chain._rhs-10.py311.nbi")
    (tmp_path / "chain._rhs-10.py311.1.nbc").write_bytes(pickle.dumps(b"code" * 100)[:50])  # truncated data
    (tmp_path / "reference.saturate-5.py311.nbi").write_bytes(b"")  # empty
    removed = sorted(p.name for p in jitcache.scrub_corrupt_cache())
    assert removed == [
        "chain._rhs-10.py311.1.nbc", "chain._rhs-10.py311.nbi", "reference.saturate-5.py311.nbi",
        "twolink._args-229.py311.1.nbc", "twolink._args-229.py311.nbi",
    ]  # fmt: skip
    assert sorted(p.name for p in tmp_path.iterdir()) == ["twolink._rhs-59.py311.1.nbc", "twolink._rhs-59.py311.nbi"]
    assert jitcache.scrub_corrupt_cache() == []


@pytest.mark.slow
def test_a_run_recovers_from_a_truncated_cache(tmp_path):
    """On a copy of the package: compile, truncate every cache file, run again — the run succeeds (exit 0)."""
    shutil.copytree(ROOT / "blfrun", tmp_path / "blfrun", ignore=shutil.ignore_patterns("__pycache__"))
    env = {"PYTHONPATH": str(tmp_path), "PATH": "/usr/bin:/bin", "HOME": str(tmp_path)}
    cmd = [sys.executable, "-m", "blfrun.app.cli", "simulate", str(ROOT / "scenarios" / "paper.toml"), "--no-report",
           "--set", "simulation.duration=1"]  # fmt: skip
    first = subprocess.run([*cmd, "--out", str(tmp_path / "a")], env=env, cwd=tmp_path, capture_output=True, text=True,
                           timeout=600)
    assert first.returncode == 0, first.stderr
    caches = list((tmp_path / "blfrun").rglob("*.nb[ic]"))
    assert caches
    for p in caches:
        p.write_bytes(p.read_bytes()[: len(p.read_bytes()) // 3])
    again = subprocess.run([*cmd, "--out", str(tmp_path / "b")], env=env, cwd=tmp_path, capture_output=True, text=True,
                           timeout=600)
    assert again.returncode == 0, again.stderr
    assert "interrupted" not in again.stderr


def test_numba_finds_blas_without_importing_scipy_linalg():
    """In the command line's process jitcache loads scipy's cython_blas alone (scipy.linalg's package costs
    0.15-0.3 s to import): numba then has BLAS, jitted linear algebra works, and scipy.linalg still imports and
    works when asked for. A library process is left alone."""
    import subprocess
    import sys

    code = """
import sys
import numpy as np
import blfrun.app.console  # the command line's process
import blfrun.runtime.jitcache
assert "scipy.linalg.cython_blas" not in sys.modules  # not at import: at the first compiled use
blfrun.runtime.jitcache.prepare()
from numba import njit
assert "scipy.linalg.cython_blas" in sys.modules and "scipy.linalg" not in sys.modules
@njit(cache=False)
def f(a, b):
    return np.dot(a, b)
assert (f(np.eye(3) * 2.0, np.ones(3)) == 2.0).all()
import numba.np.arraymath
assert numba.np.arraymath._HAVE_BLAS and "scipy.linalg" not in sys.modules
import scipy.linalg
assert (scipy.linalg.solve(2.0 * np.eye(2), np.ones(2)) == 0.5).all()
print("ok")
"""
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0 and p.stdout.strip() == "ok", p.stderr


def test_a_library_process_keeps_scipy_as_it_is():
    import subprocess
    import sys

    code = """
import sys
import blfrun.runtime.jitcache
blfrun.runtime.jitcache.prepare()
assert "scipy.linalg.cython_blas" not in sys.modules
import scipy.linalg.cython_blas
assert scipy.linalg.cython_blas is sys.modules["scipy.linalg.cython_blas"]
print("ok")
"""
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0 and p.stdout.strip() == "ok", p.stderr
