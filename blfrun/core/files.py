"""Safe file output: atomic writes, folders swapped into place whole, folder locks, recovery after a kill.

Files are written through a temporary file beside them and a rename. A folder (a run folder, a report's
``figures/``) is assembled under a temporary sibling (:func:`make_sibling_dir`) and put into place by
:func:`replace_folder`: on Linux one ``renameat2(RENAME_EXCHANGE)``, so the destination always holds either
the old or the new folder; elsewhere two renames. A process killed in between leaves leftovers beside the
destination (``.<name>.<hex8>.tmp``, ``.<name>.old-<hex8>``, each holding a run) that :func:`recover_folder`
restores or removes.
:class:`FolderLock` (``fcntl.flock`` on ``.<name>.lock`` beside the destination, removed on release) keeps
two processes from writing the same destination at once: the second is refused with :class:`FolderBusy`.
A lock left by a killed process is released by the kernel, so it is never stale.
"""

from __future__ import annotations

import ctypes
import errno
import json
import os
import re
import secrets
import shutil
import stat
import sys
import tempfile
import time
from collections.abc import Iterable
from pathlib import Path
from types import TracebackType
from typing import Any

from blfrun.core.errors import BlfrunError
from blfrun.runtime import interrupts

__all__ = [
    "atomic_write_bytes",
    "atomic_write_text",
    "atomic_write_json",
    "json_text",
    "safe_name",
    "json_default",
    "current_umask",
    "FolderBusy",
    "FolderLock",
    "make_sibling_dir",
    "TMP_MARKER",
    "exchange_paths",
    "replace_folder",
    "recover_folder",
    "resolve_link",
    "not_a_regular_file",
    "fault_point",
]


def atomic_write_bytes(path: Path, data: bytes | Iterable[bytes]) -> None:
    """Write ``data`` (bytes, or chunks of bytes written as they come: a large table never whole in memory) to
    ``path`` through a temporary file in the same folder and a rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.chmod(tmp, 0o666 & ~current_umask())  # mkstemp creates 0600; published files are ordinary files
        with os.fdopen(fd, "wb") as fh:
            for chunk in [data] if isinstance(data, bytes | bytearray | memoryview) else data:
                fh.write(chunk)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def current_umask() -> int:
    """The process's file-creation mask (read without changing it)."""
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_text(path: Path, text: str) -> None:
    """Atomic text write (UTF-8)."""
    atomic_write_bytes(path, text.encode("utf-8"))


def json_default(obj: Any) -> Any:
    """JSON encoder fallback for numpy scalars and arrays."""
    import numpy as np

    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def json_text(data: Any, indent: int | None = 2) -> str:
    """``data`` as JSON; non-finite floats are written as null (JSON has no NaN). ``indent=None``: one line."""
    try:  # the common case, without copying the data to replace what is not there
        return json.dumps(data, indent=indent, default=json_default, allow_nan=False)
    except ValueError:  # a NaN or an infinity somewhere
        return json.dumps(_finite(data), indent=indent, default=json_default, allow_nan=False)


def atomic_write_json(path: Path, data: Any) -> None:
    """Atomic JSON write (:func:`json_text`)."""
    atomic_write_text(path, json_text(data) + "\n")


def _finite(obj: Any) -> Any:
    import math

    import numpy as np

    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _finite(obj.tolist())
    if isinstance(obj, float | np.floating) and not math.isfinite(float(obj)):
        return None
    return obj


def safe_name(name: str) -> str:
    """A single, harmless path component derived from a scenario name (no separators, no '..')."""
    cleaned = re.sub(r"[^A-Za-z0-9._+=,-]+", "_", name).strip("._")
    return cleaned[:120] or "scenario"


# --- folders: lock, swap into place, recover ------------------------------------------------------------------

FAULT_ENV = "BLFRUN_FAULT"  # "point:seconds[,point:seconds]": sleep at a fault point (fault-injection tests)
NO_EXCHANGE_ENV = "BLFRUN_NO_EXCHANGE"  # set: use the two-rename swap even where RENAME_EXCHANGE exists


def fault_point(name: str) -> None:
    """Sleep here when ``$BLFRUN_FAULT`` names this point (``swap.exchanged:30``): lets a test kill us here."""
    spec = os.environ.get(FAULT_ENV)
    if not spec:
        return
    for item in spec.split(","):
        point, _, seconds = item.partition(":")
        if point.strip() == name:
            sys.stderr.write(f"blfrun: fault point {name}: pausing\n")
            sys.stderr.flush()
            time.sleep(float(seconds or 3600))


class FolderBusy(BlfrunError):
    """Another process holds the lock of the destination folder."""


class FolderLock:
    """An exclusive advisory lock on a destination folder (which need not exist yet).

    ``fcntl.flock`` on ``<parent>/.<name>.lock``, which holds the owner's pid (for the message) and is removed
    on release. Non-blocking: a second process is refused at once with :class:`FolderBusy`.

    Parameters
    ----------
    target : Path
        The folder to protect.
    what : str
        What the holder does, for the message ("written", "running a sweep").
    required : bool
        If False, a parent that cannot hold the lock file (read-only, missing) makes this a no-op instead
        of an error (for checks that only read).
    """

    def __init__(self, target: Path, what: str = "written", required: bool = True) -> None:
        self.target = Path(target)
        self.path = self.target.parent / f".{self.target.name}.lock"
        self.what = what
        self.required = required
        self._fd: int | None = None

    def acquire(self) -> FolderLock:
        """Take the lock, or raise :class:`FolderBusy`."""
        import fcntl

        while True:
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o666 & ~current_umask())
            except OSError:
                if self.required:
                    raise
                return self
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "?"
                os.close(fd)
                raise FolderBusy(
                    f"{self.target} is being {self.what} by another blfrun process (pid {holder}); "
                    "wait for it to finish, or choose another folder"
                ) from None
            # the previous holder may have removed the file between our open and our flock: lock the live one
            try:
                same = os.path.samestat(os.fstat(fd), os.stat(self.path))
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        self._fd = fd
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        except OSError:  # a full disk: the flock is the lock, the pid only names the holder in a refusal
            pass
        except BaseException:  # (an interrupt) __exit__ will not run: the lock file must not stay behind
            self.release()
            raise
        return self

    def release(self) -> None:
        """Remove the lock file and release the lock (in that order, so nobody locks a removed file)."""
        if self._fd is not None:
            try:
                os.unlink(self.path)
            except FileNotFoundError:
                pass
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> FolderLock:
        return self.acquire()

    def __exit__(self, t: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None) -> None:
        self.release()


_KINDS = ((stat.S_ISLNK, "a symbolic link"), (stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO"),
          (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))


def not_a_regular_file(path: Path) -> str | None:
    """What ``path`` is when it exists and is not a regular file (``os.lstat``: a link is not followed), else None.

    A single-file output chosen by the user is refused when this is not None: an atomic write would replace a
    device, a FIFO or a link (``--junit /dev/null`` as root would destroy ``/dev/null``).
    """
    try:
        mode = os.lstat(path).st_mode
    except FileNotFoundError:
        return None
    except OSError as e:
        return f"not readable ({e.strerror})"
    if stat.S_ISREG(mode):
        return None
    return next((what for test, what in _KINDS if test(mode)), "not a regular file")


def resolve_link(target: Path) -> Path:
    """The folder a destination really names: a symbolic link is followed (its target is what gets replaced).

    Raises
    ------
    BlfrunError
        For a symbolic link loop (nothing can be written there; the link is left as it is).
    """
    target = Path(target)
    if not target.is_symlink():
        return target
    try:
        return Path(os.path.realpath(target, strict=True))
    except FileNotFoundError:  # a dangling link: its target is what gets created
        return Path(os.path.realpath(target))
    except OSError as e:
        if e.errno != errno.ELOOP:
            raise
        # never replaced by a folder (nor left as a ".<name>.<hex8>.tmp" link beside one)
        raise BlfrunError(f"{target}: a symbolic link loop ({e.strerror}); it is left as it is: choose another "
                          "folder") from None  # fmt: skip


TMP_MARKER = ".blfrun-tmp"  # in every temporary sibling from its creation to the swap: it is blfrun's leftover


def make_sibling_dir(target: Path) -> Path:
    """A new folder ``.<name>.<hex8>.tmp`` beside ``target`` (same file system), with ordinary permissions.

    It holds only :data:`TMP_MARKER`, so that a process killed while assembling it (before any file of a run or a
    comparison is there) still leaves a folder :func:`recover_folder` knows as its own; :func:`replace_folder`
    removes the marker before the swap.
    """
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    while True:
        tmp = target.with_name(f".{target.name}.{secrets.token_hex(4)}.tmp")
        try:
            tmp.mkdir(0o777 & ~current_umask())
        except FileExistsError:
            continue
        try:
            (tmp / TMP_MARKER).touch()
        except BaseException:
            tmp.rmdir()
            raise
        return tmp


_RENAME_EXCHANGE = 2
_AT_FDCWD = -100
_renameat2: Any = None


def exchange_paths(a: Path, b: Path) -> bool:
    """Swap two existing paths atomically (Linux ``renameat2(RENAME_EXCHANGE)``).

    Returns
    -------
    bool
        False where the system or the file system has no atomic exchange (nothing was changed then).
    """
    global _renameat2
    if sys.platform != "linux" or os.environ.get(NO_EXCHANGE_ENV):
        return False
    if _renameat2 is None:
        try:
            _renameat2 = getattr(ctypes.CDLL(None, use_errno=True), "renameat2", False)
        except OSError:
            _renameat2 = False
    if not _renameat2:
        return False
    if _renameat2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.EOPNOTSUPP):
        return False
    raise OSError(err, os.strerror(err), str(a), None, str(b))


def replace_folder(new: Path, target: Path) -> None:
    """Put the folder ``new`` at ``target`` and remove what was there; ``target`` is never left missing.

    With an atomic exchange the old folder moves to ``new``'s name and is removed from there; otherwise it is
    renamed to ``.<name>.old-<hex8>`` first and renamed back if the second rename fails. Leftovers of a process
    killed in between are handled by :func:`recover_folder`. Call with the :class:`FolderLock` held.
    """
    interrupts.raise_if_pending()  # an interrupted command publishes nothing (blfrun.runtime.interrupts)
    new, target = Path(new), Path(target)
    if os.path.islink(target):  # callers resolve links (resolve_link): a link here would be swapped away
        raise BlfrunError(f"{target} is a symbolic link; it is left as it is: choose another folder")
    (new / TMP_MARKER).unlink(missing_ok=True)
    if not os.path.lexists(target):
        os.rename(new, target)
        return
    if exchange_paths(new, target):
        fault_point("swap.exchanged")
        shutil.rmtree(new, ignore_errors=True)  # the old folder, now under the temporary name
        return
    backup = target.with_name(f".{target.name}.old-{secrets.token_hex(4)}")
    os.rename(target, backup)
    try:
        fault_point("swap.moved-aside")
        os.rename(new, target)
    except BaseException:
        if not os.path.lexists(target):
            os.rename(backup, target)  # put the previous folder back
        raise
    shutil.rmtree(backup, ignore_errors=True)


_OWN_MARKERS = (TMP_MARKER, ".blfrun-run.json", "summary.json", ".blfrun-compare.json")  # else not blfrun's


def _is_own_leftover(p: Path, empty: bool = False) -> bool:
    """A real folder (no link, no plain file) holding one of :data:`_OWN_MARKERS` (a temporary of ours, a run or a
    comparison); with ``empty``, an empty one too (a temporary killed between its ``mkdir`` and its marker:
    removing it loses nothing)."""
    try:
        return p.is_dir() and not p.is_symlink() and (any(os.path.isfile(p / m) for m in _OWN_MARKERS)
                                                      or (empty and not any(p.iterdir())))  # fmt: skip
    except OSError:
        return False


def _leftovers(target: Path) -> tuple[list[Path], list[Path]]:
    """(backups ``.<name>.old-<hex8>`` newest first, temporaries ``.<name>.<hex8>.tmp``) beside ``target``.

    Only the exact names :func:`make_sibling_dir` and :func:`replace_folder` create, and only folders that
    hold a run (:func:`_is_own_leftover`): a user's ``.run.notes`` or ``.run.old-keep/`` is never touched.
    """
    name = re.escape(target.name)
    old_re = re.compile(rf"\.{name}\.old-[0-9a-f]{{8}}")
    tmp_re = re.compile(rf"\.{name}\.[0-9a-f]{{8}}\.tmp")
    try:
        entries = list(target.parent.iterdir())
    except OSError:
        return [], []
    olds = [p for p in entries if old_re.fullmatch(p.name) and _is_own_leftover(p)]
    olds.sort(key=lambda p: p.lstat().st_mtime, reverse=True)
    return olds, [p for p in entries if tmp_re.fullmatch(p.name) and _is_own_leftover(p, empty=True)]


def recover_folder(target: Path) -> list[str]:
    """Recover what a killed :func:`replace_folder` left beside ``target``; call with the lock held.

    When ``target`` is missing, the newest backup ``.<name>.old-<hex8>`` (the previous complete folder) is
    renamed back; every other backup and every temporary ``.<name>.<hex8>.tmp`` (an unfinished folder, or an
    old one already replaced) is removed. Only folders of exactly these names that hold a run (its manifest
    ``.blfrun-run.json`` or ``summary.json``) or a comparison (``.blfrun-compare.json``) count: files and
    folders of anyone else are never touched.
    Call it after the destination was accepted, and check the destination again when something was done.

    Returns
    -------
    list of str
        What was done, one line each (empty when there was nothing to recover).
    """
    target = Path(target)
    olds, tmps = _leftovers(target)
    done = []
    if olds and not os.path.lexists(target):
        os.rename(olds[0], target)
        done.append(f"restored {target} from {olds[0].name} (left by an interrupted run)")
        olds = olds[1:]
    for p in olds + tmps:
        shutil.rmtree(p, ignore_errors=True)
        done.append(f"removed {p.name} (left by an interrupted run)")
    return done
