"""Hygiene of numba's on-disk cache for functions that compile code from other files.

Numba keys a cached function on the source file of that function only. A kernel in one module that calls the
controller block's functions of other modules (or compiles :func:`blfrun.integrate.dopri5`) would keep a stale
machine code after those modules change. :func:`invalidate_stale_cache` drops the cache files of the given
functions when the digest of the given sources changed since the last import.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numba

__all__ = ["invalidate_stale_cache", "BLOCK_JIT"]

#: numba options of the allocation-free functions of the controller and plant blocks. ``_nrt=False`` (numba's own
#: flag for its allocation-free helpers): without it numba increments and decrements the reference count of every
#: array a function touches (atomic operations, which cost more than the arithmetic of a right-hand side).
BLOCK_JIT = dict(cache=True, fastmath=False, error_model="numpy", _nrt=False)

_PACKAGE = Path(__file__).resolve().parent


def _cache_dirs() -> list[Path]:
    if numba.config.CACHE_DIR:  # numba mirrors the source tree below it
        root = Path(numba.config.CACHE_DIR)
        return [p for p in root.rglob("*") if p.is_dir()] + [root] if root.is_dir() else []
    return [p / "__pycache__" for p in (_PACKAGE, *(d for d in _PACKAGE.iterdir() if d.is_dir()))]


def invalidate_stale_cache(stamp: str, sources: list[str | Path], prefixes: tuple[str, ...]) -> None:
    """Remove the numba cache files whose names start with one of ``prefixes`` when any of ``sources`` changed.

    Parameters
    ----------
    stamp : str
        Name of the file (in the package's ``__pycache__``) that records the digest of the sources.
    sources : list of path
        Every source file compiled into the functions.
    prefixes : tuple of str
        Cache file prefixes, ``"<module file stem>.<function name>"`` (numba's naming).
    """
    paths = [Path(p).resolve() for p in sources]
    try:
        digest = hashlib.sha256(b"".join(p.read_bytes() for p in paths)).hexdigest()
    except OSError:
        return
    stamp_file = _PACKAGE / "__pycache__" / stamp
    try:
        if stamp_file.is_file() and stamp_file.read_text() == digest:
            return
        for d in _cache_dirs():
            for p in d.glob("*.nb[ic]"):
                if p.name.startswith(prefixes):
                    p.unlink(missing_ok=True)
        stamp_file.parent.mkdir(parents=True, exist_ok=True)
        stamp_file.write_text(digest)
    except OSError:  # read-only installation: numba falls back to its own cache location
        pass
