"""Importing any blfrun module does no I/O and changes nothing outside itself (issue 22, item 4).

Every module is imported in one fresh interpreter under an audit hook (``sys.addaudithook``) that records file
opens, directory listings and the other file-system and process events. An event is blfrun's when, walking the
stack from the innermost frame, the first frame that is blfrun's own code, the import system
(``<frozen importlib._bootstrap…>``: finding and reading modules) or numba's cache locator is blfrun's. So a
third-party module imported by blfrun may read its own files (that is its import), and blfrun may read its own
``.py`` sources (the code it defines: ``inspect.getsource`` for a recompiled kernel), but nothing else: no cache
file, stamp, metadata of installed packages (plugins), directory walk or write.

Numba's cache locator is let through: a ``cache=True`` function probes its cache directory (``mkdir`` and a
temporary file in ``__pycache__``) and hashes its source when it is decorated; only deferring every kernel's
decoration would avoid that. Pydantic looks up its own plugins (installed metadata) when the first model class
is built: the interpreter builds one model before the hook, so that lookup is not blamed on blfrun.
"""

from __future__ import annotations

import json
import subprocess
import sys

from helpers import ROOT

PACKAGE = ROOT / "blfrun"

PROBE = r"""
import json, sys, importlib
import numpy, scipy, numba, pydantic  # third-party imports: their own business


class _First(pydantic.BaseModel):  # pydantic's plugin lookup runs once, at the first model class
    x: int = 0


PACKAGE = sys.argv[1]
EVENTS = {"open", "os.listdir", "os.scandir", "os.mkdir", "os.remove", "os.rename", "os.rmdir", "os.symlink",
          "os.truncate", "shutil.rmtree", "shutil.copyfile", "subprocess.Popen", "os.system", "os.exec", "os.fork",
          "os.posix_spawn", "glob.glob"}
found = []


def hook(event, args):
    if event not in EVENTS:
        return
    f = sys._getframe(1)
    while f is not None:
        name = f.f_code.co_filename
        if name.startswith("<frozen importlib._bootstrap") or name.endswith("numba/core/caching.py"):
            return
        if name.startswith(PACKAGE):
            path = str(args[0]) if args else ""
            mode = args[1] if event == "open" and len(args) > 1 else None
            own_source = event == "open" and path.startswith(PACKAGE) and path.endswith(".py") and mode in ("r", "rb")
            if not own_source:
                found.append(f"{name[len(PACKAGE):]}:{f.f_lineno}: {event} {path}")
            return
        f = f.f_back


first = set(sys.modules)
sys.addaudithook(hook)
for module in sys.argv[2:]:
    importlib.import_module(module)
injected = sorted(m for m in set(sys.modules) - first if m == "scipy.linalg.cython_blas")
print(json.dumps({"io": sorted(set(found)), "injected": injected}))
"""


def _modules() -> list[str]:
    names = []
    for p in sorted(PACKAGE.rglob("*.py")):
        parts = list(p.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        if parts[-1] != "__main__":
            names.append(".".join(parts))
    return names


def test_importing_every_blfrun_module_does_no_io():
    modules = _modules()
    assert "blfrun.app.console" in modules and "blfrun.sim.compiled.twolink_kernel" in modules and len(modules) > 50
    # the console first: the command line's process, where jitcache used to load BLAS into sys.modules at import
    modules.remove("blfrun.app.console")
    p = subprocess.run([sys.executable, "-c", PROBE, str(PACKAGE) + "/", "blfrun.app.console", *modules],
                       capture_output=True, text=True, timeout=300, cwd=ROOT)  # fmt: skip
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout.strip().splitlines()[-1])
    assert out["io"] == [], "I/O at import:\n" + "\n".join(out["io"])
    assert out["injected"] == [], f"modules injected at import: {out['injected']}"
