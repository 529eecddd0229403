"""blfrun.runtime.memo: the one cache API (bounded LRU, value keys, thread-safe), and no memo table outside it."""

from __future__ import annotations

import ast
import threading
import time
from pathlib import Path

import pytest

from blfrun.runtime import memo

PACKAGE = Path(__file__).resolve().parent.parent / "blfrun"

# Module-level mutable containers that are not memo tables, and why (by module file name: no two modules share one).
NOT_CACHES = {
    ("base.py", "_REGISTRY"): "the registry of checks, filled by @register when the check modules import",
    ("workers.py", "_STARTED"): "the figure workers this process started (to stop them), not a cache",
    ("jitcache.py", "_DECLARED"): "the kernels' source lists, declared when their modules import (checked on use)",
    ("interrupts.py", "_pending"): "the signals received while a handler is installed (process state by nature)",
}


def test_a_memo_computes_once_per_value_key_and_drops_the_least_recently_used():
    m = memo.Memo("test.lru", 2)
    calls = []

    def compute(k):
        calls.append(k)
        return k * 10

    assert m.get(("a",), lambda: compute("a")) == "a" * 10
    assert m.get(("a",), lambda: compute("x")) == "a" * 10  # equal key by value: stored, not computed
    m.get(("b",), lambda: compute("b"))
    m.get(("a",), lambda: compute("a"))  # a is now the most recent
    m.get(("c",), lambda: compute("c"))  # b, the least recently used, goes
    assert calls == ["a", "b", "c"]
    assert m.peek(("b",)) is None and m.peek(("a",)) == "a" * 10 and len(m) == 2


def test_a_failed_compute_stores_nothing():
    m = memo.Memo("test.fail", 4)

    def boom():
        raise ValueError("no")

    with pytest.raises(ValueError):
        m.get("k", boom)
    assert len(m) == 0
    assert m.get("k", lambda: 1) == 1


def test_identity_keys_hold_their_object_so_a_new_object_never_hits():
    m = memo.Memo("test.identity", 4)
    hits = 0
    for _ in range(200):  # CPython reuses the id of a collected object at once: an id() key would hit
        obj = object()
        if m.get(memo.Identity(obj), lambda: "fresh") != "fresh":
            hits += 1
        m.clear()
        m.get(memo.Identity(object()), lambda: "stale")  # a temporary whose id the next object may take
    assert hits == 0


def test_threads_share_a_memo_and_agree_on_one_value():
    m = memo.Memo("test.threads", 8)
    barrier = threading.Barrier(8)
    out = []

    def work(i):
        barrier.wait()
        out.append(m.get("same", lambda: (time.sleep(0.01), i)[1]))  # all compute at once; the first stored wins
        barrier.wait()
        for k in range(200):  # keys past the capacity: evictions racing with lookups
            m.get((i, k), lambda k=k: k)

    threads = [threading.Thread(target=work, args=(i,)) for i in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(set(out)) == 1 and len(m) == 8


def test_the_function_decorator_and_clear_all():
    calls = []

    @memo.function("test.decorated", 4)
    def square(x, *, plus=0):
        calls.append(x)
        return x * x + plus

    assert square(3) == 9 and square(3) == 9 and square(3, plus=1) == 10
    assert calls == [3, 3]
    assert square.memo in memo.tables()
    memo.clear_all()
    assert len(square.memo) == 0
    square(3)
    assert calls == [3, 3, 3]


def _module_caches(path: Path) -> list[str]:
    """functools caches and module-level empty dicts/lists (the old memo tables' form) in one module."""
    tree = ast.parse(path.read_text())
    rel = path.relative_to(PACKAGE).as_posix()
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            for d in node.decorator_list:
                name = ast.unparse(d.func if isinstance(d, ast.Call) else d)
                if name.split(".")[-1] in ("cache", "lru_cache"):
                    found.append(f"{rel}:{node.lineno} @{name} {node.name}")
    for node in tree.body:  # module level only
        target = node.targets[0] if isinstance(node, ast.Assign) else getattr(node, "target", None)
        value = getattr(node, "value", None)
        if isinstance(value, ast.Dict | ast.List):
            empty = not (value.keys if isinstance(value, ast.Dict) else value.elts)
        else:
            empty = isinstance(value, ast.Call) and not value.args and not value.keywords
            empty = empty and ast.unparse(value.func).split(".")[-1] in ("dict", "OrderedDict")
        if empty and isinstance(target, ast.Name) and (path.name, target.id) not in NOT_CACHES:
            found.append(f"{rel}:{node.lineno} {target.id}")
    return found


def test_no_memo_table_lives_outside_blfrun_memo():
    found = [f for p in sorted(PACKAGE.rglob("*.py")) if p.name != "memo.py" for f in _module_caches(p)]
    assert found == [], ("memo tables outside blfrun.runtime.memo (use memo.Memo or @memo.function):\n"
                         + "\n".join(found))
