"""The process's memo tables, behind one small API with one eviction rule.

Several results are worth keeping for the next caller in the same process: the a-priori bounds a sweep's runs
share (:mod:`blfrun.analysis.theory`), a box's IK grid (:mod:`blfrun.plant.joint_box`), the packed arrays of a set-up
between its
integration and its signals (:mod:`blfrun.sim.compiled.twolink_kernel`), the installed plugins
(:mod:`blfrun.core.plugins`), the
code's fingerprint. Each is a :class:`Memo`: a named table of at most ``capacity`` entries keyed by a hashable
*value* (a tuple, a JSON string, or :class:`Identity` for an immutable object without a value hash: never a bare
``id()``, which a new object may reuse once the first is collected).

One eviction rule for all: least recently used out first. Every table is thread-safe (a Dask thread pool shares
the module): the compute runs outside the table's lock, so two threads asking for the same missing key may both
compute it, and both get the value stored first. A failed compute stores nothing. :func:`clear_all` empties every
table (tests that change what a memo depends on: an installed plugin, a file, the environment).

Nothing here does I/O or holds anything but the tables' entries.
"""

from __future__ import annotations

import functools
import threading
import weakref
from collections import OrderedDict
from collections.abc import Callable, Hashable
from typing import Any, TypeVar

__all__ = ["Memo", "Identity", "function", "clear_all", "tables"]

T = TypeVar("T")
_MISSING = object()
_TABLES: weakref.WeakSet[Memo] = weakref.WeakSet()  # every live table, for clear_all (tables are never unnamed)


class Memo:
    """A bounded table of computed values, least recently used out first.

    Parameters
    ----------
    name : str
        What the table holds, for the reader of :func:`tables` (``"theory.reference_envelope"``).
    capacity : int
        Entries kept (≥ 1); storing one more drops the least recently used.
    """

    def __init__(self, name: str, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"a memo keeps at least one entry, got capacity {capacity}")
        self.name, self.capacity = name, int(capacity)
        self._entries: OrderedDict[Hashable, Any] = OrderedDict()
        self._lock = threading.Lock()
        _TABLES.add(self)

    def get(self, key: Hashable, compute: Callable[[], T]) -> T:
        """The value stored for ``key``, else ``compute()`` stored and returned.

        Parameters
        ----------
        key : hashable
            Everything the value depends on, by value.
        compute : callable
            Called without arguments when ``key`` is missing (outside the lock); an exception propagates and
            nothing is stored.
        """
        with self._lock:
            value = self._entries.get(key, _MISSING)
            if value is not _MISSING:
                self._entries.move_to_end(key)
                return value
        value = compute()
        with self._lock:
            stored = self._entries.setdefault(key, value)  # another thread's value for the same key wins
            self._entries.move_to_end(key)
            while len(self._entries) > self.capacity:
                self._entries.popitem(last=False)
        return stored

    def peek(self, key: Hashable, default: Any = None) -> Any:
        """The value stored for ``key`` (``default`` if none), without computing or refreshing it."""
        with self._lock:
            return self._entries.get(key, default)

    def values(self) -> list[Any]:
        """The stored values, least recently used first."""
        with self._lock:
            return list(self._entries.values())

    def clear(self) -> None:
        """Drop every entry."""
        with self._lock:
            self._entries.clear()

    def __len__(self) -> int:
        return len(self._entries)

    def __repr__(self) -> str:
        return f"Memo({self.name!r}, {len(self)}/{self.capacity})"


class Identity:
    """A key standing for one object, by identity: for an immutable object without a value hash (a frozen
    dataclass of arrays). It holds the object, so its ``id`` cannot be reused by another while it is a key."""

    __slots__ = ("obj",)

    def __init__(self, obj: object) -> None:
        self.obj = obj

    def __hash__(self) -> int:
        return id(self.obj)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Identity) and other.obj is self.obj


def function(name: str, capacity: int) -> Callable[[Callable[..., T]], Callable[..., T]]:
    """A decorator memoising a function on its (hashable) arguments in a :class:`Memo` ``name``.

    The wrapper has the table as ``memo`` and ``cache_clear()`` (as :func:`functools.lru_cache`'s).
    """

    def decorate(fn: Callable[..., T]) -> Callable[..., T]:
        table = Memo(name, capacity)

        @functools.wraps(fn)
        def wrapper(*args: Any, **kwargs: Any) -> T:
            key = (args, tuple(sorted(kwargs.items()))) if kwargs else args
            return table.get(key, lambda: fn(*args, **kwargs))

        wrapper.memo = table  # type: ignore[attr-defined]
        wrapper.cache_clear = table.clear  # type: ignore[attr-defined]
        return wrapper

    return decorate


def tables() -> list[Memo]:
    """Every live table, by name."""
    return sorted(_TABLES, key=lambda m: m.name)


def clear_all() -> None:
    """Empty every table (for tests: after installing a plugin, editing a file the memos read, …)."""
    for table in list(_TABLES):
        table.clear()
