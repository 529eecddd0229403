"""blfrun.app.warmup: compiling the theory's batch functions ahead, in a detached process, on a first use."""

from __future__ import annotations

import pytest


@pytest.mark.slow
def test_compile_ahead_fills_an_empty_cache_from_a_detached_process(tmp_path):
    """On a first use (an empty numba cache) compile_ahead starts a detached process that compiles the theory's
    batch functions into the cache after its caller has ended; the theory then loads them from the cache. A warm
    cache starts nothing."""
    import os
    import subprocess
    import sys
    import time

    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    start = "import os, blfrun.app.warmup as W; print(W.compile_ahead(), flush=True); os._exit(0)"
    p = subprocess.run([sys.executable, "-c", start], env=env, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0 and p.stdout.strip() == "True", p.stderr
    index = """
import os, blfrun.app.warmup as W
print(sum(os.path.exists(f._cache._cache_file._index_path) for f in W._batch_functions()))
"""

    def cached() -> int:
        q = subprocess.run([sys.executable, "-c", index], env=env, capture_output=True, text=True, timeout=300)
        return int(q.stdout.strip())

    deadline = time.monotonic() + 120
    while cached() < 3 and time.monotonic() < deadline:
        time.sleep(0.5)
    assert cached() == 3
    use = """
import blfrun.app.warmup as W
W._compile_batch_functions()
print(all(sum(f.stats.cache_hits.values()) >= 1 and not f.stats.cache_misses for f in W._batch_functions()),
      W.compile_ahead())
"""
    q = subprocess.run([sys.executable, "-c", use], env=env, capture_output=True, text=True, timeout=300)
    assert q.stdout.split() == ["True", "False"], q.stderr  # loaded, not compiled; warm: nothing started
