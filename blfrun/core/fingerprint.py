"""A fingerprint of blfrun's own source code, so stored results are keyed by the code that made them."""

from __future__ import annotations

import hashlib
from pathlib import Path

from blfrun.runtime import memo

__all__ = ["code_fingerprint"]


@memo.function("fingerprint.code_fingerprint", 1)
def code_fingerprint() -> str:
    """SHA-256 (16 hex digits) over the package's ``.py`` files, in path order.

    A change to the dynamics or the checks changes it even when the version number does not, so a sweep
    never resumes from results computed by different code.
    """
    root = Path(__file__).resolve().parents[__name__.count(".") - 1]  # blfrun/, wherever this module sits in it
    h = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        h.update(path.relative_to(root).as_posix().encode())
        h.update(b"\0")
        h.update(path.read_bytes())
    return h.hexdigest()[:16]
