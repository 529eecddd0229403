"""Dotted scenario paths and ``PATH=VALUE`` overrides (the command line's ``--set``, the sweeps' axes).

A path uses the TOML names of the scenario format: ``controller.sigma``, ``controller.lambda``, ``initial.x[0]``
(``[i]`` indexes a list, 0-based). A value is parsed as a TOML value (``0.05``, ``[1, 3]``, ``"soft"``,
``{kind = "step", time = 5.0}``), falling back to the bare text as a string, so ``controller.barrier=constant``
works without quotes. Setting the ``kind`` of a section to a different kind replaces the section (its other keys
belonged to the old kind); keys set after it apply on top — overrides apply in the order given.
"""

from __future__ import annotations

import copy
import datetime
import json
import math
import re
import tomllib
from typing import Any

# The kind of a section that does not name one (blfrun.scenario.schema.Scenario._default_kinds).
DEFAULT_KINDS = {"robot": "twolink", "trajectory": "circle", "force": "pulse"}

__all__ = [
    "copy_data",
    "parse_path",
    "child_item",
    "get_path",
    "set_path",
    "MAX_DEPTH",
    "too_deep",
    "deep_line",
    "value_problem",
    "check_value",
    "parse_value",
    "parse_override",
    "apply_overrides",
    "toml_value",
    "dumps_toml",
]


def parse_path(path: str) -> list[str | int]:
    """``"initial.x[0]"`` → ``["initial", "x", 0]``.

    Raises
    ------
    ValueError
        On an empty part or a malformed index.
    """
    tokens: list[str | int] = []
    for part in path.split("."):
        name, bracket, rest = part.partition("[")
        if not name:
            raise ValueError(f"empty key in path {path!r}")
        if bracket and not rest:
            raise ValueError(f"malformed index in path {path!r} (write e.g. initial.x[0])")
        tokens.append(name)
        while rest:
            idx, sep, rest = rest.partition("]")
            if not sep or not idx.strip().lstrip("-").isdigit() or (rest and not rest.startswith("[")):
                raise ValueError(f"malformed index in path {path!r} (write e.g. initial.x[0])")
            tokens.append(int(idx))
            rest = rest[1:]
    return tokens


def get_path(data: Any, path: str) -> Any:
    """The value at a dotted path of nested dicts/lists.

    Raises
    ------
    KeyError
        If the path does not exist.
    """
    cur = data
    for tok in parse_path(path):
        try:
            cur = cur[tok]
        except (KeyError, IndexError, TypeError):
            raise KeyError(path) from None
    return cur


def child_item(obj: Any, tok: str | int) -> Any:
    """``obj[tok]`` of a nested table or list, or None when it has no such key or index."""
    try:
        return obj[tok]
    except (KeyError, IndexError, TypeError):
        return None


def copy_data(obj: Any) -> Any:
    """A deep copy of TOML-like data (dicts, lists, immutable scalars), ~5× faster than ``copy.deepcopy`` (a
    sweep copies its base scenario once a run)."""
    if isinstance(obj, dict):
        return {k: copy_data(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [copy_data(v) for v in obj]
    return obj


def set_path(data: dict, path: str, value: Any, defaults: dict | None = None) -> None:
    """Set the value at a dotted path in place, creating tables on the way.

    A list that an index needs but ``data`` lacks is copied from ``defaults`` (the resolved base), so that
    ``force.amplitude[1]`` works when the base file leaves the amplitude at its default.

    Raises
    ------
    ValueError
        If the path runs through a value that is not a table or a list, or an index is out of range.
    """
    tokens = parse_path(path)
    cur: Any = data
    dcur: Any = defaults
    for i, tok in enumerate(tokens[:-1]):
        nxt = tokens[i + 1]
        dnext = child_item(dcur, tok)
        if isinstance(tok, int):
            if not isinstance(cur, list) or not -len(cur) <= tok < len(cur):
                raise ValueError(f"index [{tok}] is out of range in {path!r}")
        elif not isinstance(cur, dict):
            raise ValueError(f"{'.'.join(map(str, tokens[:i]))!r} is not a table, cannot set {path!r}")
        elif tok not in cur or cur[tok] is None:
            if isinstance(nxt, int):
                if not isinstance(dnext, list):
                    raise ValueError(f"{path!r} indexes a list that neither the base nor its defaults hold")
                cur[tok] = copy.deepcopy(dnext)
            else:
                cur[tok] = {}
        cur, dcur = cur[tok], dnext
    last = tokens[-1]
    if isinstance(last, int):
        if not isinstance(cur, list) or not -len(cur) <= last < len(cur):
            raise ValueError(f"index [{last}] is out of range in {path!r}")
    elif not isinstance(cur, dict):
        raise ValueError(f"the parent of {path!r} is not a table")
    cur[last] = value


# No scenario value nests deeper than a gain matrix inside a table; deeper input is refused before anything
# recursive (deepcopy, validation) sees it, so 500 nested brackets cannot end in a RecursionError.
MAX_DEPTH = 32


def too_deep(value: Any, key: str = "") -> str | None:
    """The dotted key of the first list/table nested deeper than :data:`MAX_DEPTH` in ``value``, else None.

    Iterative, so it is safe on input of any depth.
    """
    stack: list[tuple[Any, str, int]] = [(value, key, 0)]
    while stack:
        obj, where, depth = stack.pop()
        if depth > MAX_DEPTH:
            return where or "(top level)"
        if isinstance(obj, dict):
            stack.extend((v, f"{where}.{k}" if where else str(k), depth + 1) for k, v in obj.items())
        elif isinstance(obj, list):  # the key of the list names it: no ".0.0.0…"
            stack.extend((v, where, depth + 1) for v in obj if isinstance(v, dict | list))
    return None


def deep_line(text: str) -> str:
    """Where a TOML text nests too deeply to parse at all: ``"line N (key)"``, for the error message."""
    for n, line in enumerate(text.splitlines(), 1):
        if line.count("[") + line.count("{") > MAX_DEPTH:
            return f"line {n} ({line.partition('=')[0].strip()[:60]})"
    return "nesting"


def value_problem(value: Any, key: str) -> tuple[str, str] | None:
    """What makes ``value`` one no scenario can hold, as ``(dotted key, what is wrong)``, else None: nested deeper
    than :data:`MAX_DEPTH`, a TOML date or time, or a non-finite float (``nan``, ``inf``, ``1e400``)."""
    deep = too_deep(value, key)
    if deep is not None:
        return deep, f"lists or tables nested more than {MAX_DEPTH} deep"
    stack: list[tuple[Any, str]] = [(value, key)]
    while stack:
        obj, where = stack.pop()
        if isinstance(obj, datetime.date | datetime.time):  # datetime is a date
            return where, f"a TOML date or time ({obj.isoformat()}) is not a scenario value; give a number"
        if isinstance(obj, float) and not math.isfinite(obj):
            return where, f"not a finite number (got {obj!r})"
        if isinstance(obj, dict):
            stack.extend((v, f"{where}.{k}") for k, v in obj.items())
        elif isinstance(obj, list):
            stack.extend((v, f"{where}.{i}") for i, v in enumerate(obj))
    return None


def check_value(value: Any, key: str) -> None:
    """Refuse a value :func:`value_problem` finds wrong.

    Raises
    ------
    ValueError
        ``"<key>: <what is wrong>"``.
    """
    problem = value_problem(value, key)
    if problem is not None:
        raise ValueError(f"{problem[0]}: {problem[1]}")


def parse_value(text: str, key: str = "value") -> Any:
    """A TOML value (``0.05``, ``[1, 3]``, ``true``, ``"a"``, ``{kind = "none"}``), else the text as a string.

    The value is not checked here (:func:`value_problem` does that where the error can name the file).

    Raises
    ------
    ValueError
        Naming ``key``, for a value nested too deeply to parse at all.
    """
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text
    except RecursionError:
        raise ValueError(f"{key}: lists or tables nested more than {MAX_DEPTH} deep") from None


def parse_override(text: str) -> tuple[str, Any]:
    """``"controller.sigma=0.05"`` → ``("controller.sigma", 0.05)``.

    Raises
    ------
    ValueError
        Without ``=``, or with a malformed path.
    """
    path, sep, value = text.partition("=")
    path = path.strip()
    if not sep or not path:
        raise ValueError(f"{text!r}: an override is PATH=VALUE, e.g. controller.sigma=0.05")
    parse_path(path)
    return path, parse_value(value.strip(), path)


def apply_overrides(data: dict, overrides: dict[str, Any], defaults: dict | None = None) -> dict:
    """A copy of a raw scenario dict with the overrides applied in order (see the module docstring).

    Raises
    ------
    ValueError
        Naming the path, if it runs through a value that is not a table or a list.
    """
    out = copy.deepcopy(data)
    for path, value in overrides.items():
        tokens = parse_path(path)
        if tokens[-1] == "kind" and len(tokens) > 1:
            parent: Any = out
            for tok in tokens[:-1]:
                parent = child_item(parent, tok)
            default = DEFAULT_KINDS.get(tokens[0]) if len(tokens) == 2 else None
            if isinstance(parent, dict) and parent.get("kind", default) not in (None, value):
                parent.clear()  # a new kind: the old kind's keys do not apply to it
        set_path(out, path, copy.deepcopy(value), defaults)
    return out


_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")


def _string(text: str) -> str:
    """A TOML basic string: JSON's escapes are TOML's, plus DEL, which TOML also forbids unescaped."""
    return json.dumps(text, ensure_ascii=False).replace("\x7f", "\\u007f")


def _key(k: str) -> str:
    return k if _BARE_KEY.fullmatch(k) else _string(k)


def toml_value(value: Any) -> str:
    """A value as inline TOML (``0.05``, ``[1, 3]``, ``"soft"``, ``{kind = "none"}``); floats by ``repr``, so they
    read back bit for bit.

    Raises
    ------
    ValueError
        For a value TOML cannot hold (None, a non-finite float).
    """
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if value != value or value in (float("inf"), float("-inf")):
            raise ValueError(f"TOML cannot hold {value!r} here")
        return repr(value)
    if isinstance(value, str):
        return _string(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{_key(str(k))} = {toml_value(v)}" for k, v in value.items()) + "}"
    raise ValueError(f"TOML cannot hold {value!r}")


def dumps_toml(data: dict[str, Any]) -> str:
    """A TOML document: plain keys first, then one ``[table]`` per nested table (arrays and their tables inline).

    ``None`` values are left out (TOML has no null). ``tomllib.loads(dumps_toml(d))`` equals ``d`` without them.
    """
    lines: list[str] = []

    def table(obj: dict[str, Any], prefix: str) -> None:
        subs = [(k, v) for k, v in obj.items() if isinstance(v, dict)]
        plain = [(k, v) for k, v in obj.items() if not isinstance(v, dict) and v is not None]
        if prefix and (plain or not subs):
            lines.extend(["", f"[{prefix}]"])
        lines.extend(f"{_key(str(k))} = {toml_value(_no_none(v))}" for k, v in plain)
        for k, v in subs:
            table(v, f"{prefix}.{_key(str(k))}" if prefix else _key(str(k)))

    table(data, "")
    return "\n".join(lines).lstrip("\n") + "\n"


def _no_none(v: Any) -> Any:
    if isinstance(v, dict):
        return {k: _no_none(x) for k, x in v.items() if x is not None}
    if isinstance(v, list | tuple):
        return [_no_none(x) for x in v]
    return v
