"""Shared building blocks of the scenario models: the strict base class, per-axis vectors, input limits.

Every number of a scenario must lie in the range the engine computes with: finite, ``|x| ≤ MAX_MAGNITUDE``
and, for a value constrained positive (a gain, mass, rate or duration, which scales or divides), ``x ≥
MIN_MAGNITUDE`` (squares and products of gains stay far from overflow, inverses finite). A boolean where a
number is expected, or a number written as a string (``sigma = "0.01"``), is an error rather than a silent
coercion. Input files (scenarios, sweeps, CSV samples) must be regular files of at
most ``MAX_INPUT_BYTES`` (a FIFO, a device or a folder is refused before it is opened, so nothing hangs).
"""

from __future__ import annotations

import contextlib
import math
import os
import stat
import typing
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from blfrun.runtime import memo

__all__ = [
    "closest_name",
    "input_file_errors",
    "read_input_bytes",
    "model_members",
    "model_paths",
    "Section",
    "AxisValues",
    "PositiveAxisValues",
    "per_axis",
    "finite_per_axis",
    "check_number",
    "FieldValueError",
    "check_input_file",
    "read_input_text",
    "MAX_MAGNITUDE",
    "MIN_MAGNITUDE",
    "MAX_INPUT_BYTES",
]

MAX_MAGNITUDE = 1e12  # largest |value| of any scenario number: products of a few stay finite in float64
MIN_MAGNITUDE = 1e-30  # smallest non-zero |value|: far above the subnormals, whose inverses overflow
MAX_INPUT_BYTES = int(os.environ.get("BLFRUN_MAX_INPUT_BYTES", 64 * 2**20))  # scenario, sweep and CSV files


def check_number(v: float, what: str = "", positive: bool = True) -> None:
    """Raise ValueError unless ``v`` is finite and within the representable range of a scenario number.

    ``what`` (e.g. ``" (at [1])"``) is appended to the value in the message. With ``positive`` (a value that
    scales or divides: a gain, mass, rate, duration) a non-zero magnitude below ``MIN_MAGNITUDE`` is refused too.
    """
    if isinstance(v, float) and not math.isfinite(v):
        raise ValueError(f"{v!r}{what} is not a finite number")
    a = abs(v)
    if a > MAX_MAGNITUDE or (positive and 0 < a < MIN_MAGNITUDE):
        shown = f"{v:.6g}" if isinstance(v, float) or a < 1e16 else f"an integer of {len(str(a))} digits"
        raise ValueError(
            f"{shown}{what} is outside the range blfrun computes with ({MIN_MAGNITUDE:g} ≤ |x| ≤ "
            f"{MAX_MAGNITUDE:g}, or 0)"
        )


def _constrained_positive(field: Any) -> bool:
    """True when a field (or a member of its union) carries a ``gt`` bound: a scale or divisor."""

    def has_gt(obj: Any) -> bool:
        if getattr(obj, "gt", None) is not None:
            return True
        if any(has_gt(m) for m in getattr(obj, "metadata", None) or ()):
            return True
        return any(has_gt(a) for a in typing.get_args(obj))

    return any(has_gt(m) for m in field.metadata) or has_gt(field.annotation)


@memo.function("config.accepts", 1024)
def _accepts(annotation: Any) -> frozenset[str]:
    """Which of "bool" / "str" an annotation admits anywhere inside (through unions, lists, Literal)."""
    if annotation is bool:
        return frozenset({"bool"})
    if annotation is str or annotation is Path:
        return frozenset({"str"})
    if typing.get_origin(annotation) is Literal:
        return frozenset("bool" if isinstance(a, bool) else "str" for a in typing.get_args(annotation)
                         if isinstance(a, bool | str))  # fmt: skip
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return frozenset()  # a nested section checks its own fields
    out: frozenset[str] = frozenset()
    for a in typing.get_args(annotation):  # (Annotated metadata such as Field constraints adds nothing)
        out |= _accepts(a)
    return out


def _check_leaves(value: Any, accepts: frozenset[str], where: str, positive: bool) -> None:
    """Strict types and the representable range for the numbers inside a raw (parsed TOML) value.

    Raises :class:`FieldValueError` naming ``where`` (``sigma``, ``masses.0``); non-finite floats are left to
    pydantic's finiteness check.
    """
    try:
        if isinstance(value, bool):
            if "bool" not in accepts:
                raise ValueError(f"expected a number, got the boolean {str(value).lower()}")
        elif isinstance(value, int) or (isinstance(value, float) and math.isfinite(value)):
            check_number(value, positive=positive)
        elif isinstance(value, str) and "str" not in accepts:
            try:
                float(value)
            except ValueError:
                return  # let the type check say what is wrong (and hint at units)
            raise ValueError(f"expected a number, got the string {value!r}: write it without quotes")
    except ValueError as e:
        raise FieldValueError(where, str(e)) from None
    if isinstance(value, list | tuple):
        for i, v in enumerate(value):
            _check_leaves(v, accepts, f"{where}.{i}", positive)


class Section(BaseModel):
    """Base of every scenario section: unknown keys are errors, numbers are finite and within the range the
    engine represents, types are strict (no bool or quoted number for a number), instances are immutable."""

    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True, allow_inf_nan=False)

    @model_validator(mode="before")
    @classmethod
    def _strict_numbers(cls, data: Any) -> Any:
        if isinstance(data, dict):
            rules = _field_rules(cls)
            for name, value in data.items():
                rule = rules.get(name)
                if rule is not None and not isinstance(value, dict | BaseModel):
                    _check_leaves(value, rule[0], name, rule[1])
        return data


@memo.function("config.field_rules", 256)
def _field_rules(cls: type[BaseModel]) -> dict[str, tuple[frozenset[str], bool]]:
    """Per TOML key of a section (field name and alias): (the types it accepts besides numbers, positive?)."""
    out: dict[str, tuple[frozenset[str], bool]] = {}
    for name, f in cls.model_fields.items():
        rule = (_accepts(f.annotation), _constrained_positive(f))
        out[name] = rule
        if f.alias:
            out[f.alias] = rule
    return out


class FieldValueError(ValueError):
    """A ValueError about one field of a section (raised before the fields are validated, so pydantic's error
    location stops at the section; :func:`blfrun.scenario.schema.format_validation_error` appends ``field``)."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(message)
        self.field = field


def check_input_file(path: Path, what: str = "file", max_bytes: int | None = None) -> None:
    """Refuse an input path that is not a regular file of bounded size, by ``stat`` alone (never blocks).

    Raises
    ------
    FileNotFoundError
        If nothing exists at ``path``.
    ValueError
        Saying what is wrong: a folder, a FIFO or device, or larger than ``max_bytes`` (default
        ``BLFRUN_MAX_INPUT_BYTES``, 64 MiB).
    """
    limit = MAX_INPUT_BYTES if max_bytes is None else max_bytes
    st = os.stat(path)  # stat never blocks, unlike open() on a FIFO
    if stat.S_ISDIR(st.st_mode):
        raise ValueError(f"is a folder, not a {what}")
    if not stat.S_ISREG(st.st_mode):
        raise ValueError(f"is not a regular file (a FIFO, socket or device?); give a {what}")
    if st.st_size > limit:
        raise ValueError(f"is {st.st_size / 2**20:.1f} MiB, larger than the {limit / 2**20:.0f} MiB accepted "
                         f"for a {what} (BLFRUN_MAX_INPUT_BYTES)")  # fmt: skip


@contextlib.contextmanager
def input_file_errors(name: str, missing: str = "") -> Iterator[None]:
    """Turn what reading an input file raises into one ValueError that starts with ``name`` (e.g.
    ``"URDF file 'arm.urdf'"``): it does not exist (then ``missing`` is appended), it cannot be read, or what
    :func:`check_input_file` / :func:`read_input_text` refuse."""
    try:
        yield
    except FileNotFoundError:
        raise ValueError(f"{name} does not exist{missing}") from None
    except ValueError as e:
        raise ValueError(f"{name} {e}") from None
    except OSError as e:
        raise ValueError(f"{name}: cannot read: {e.strerror or e}") from None


def read_input_bytes(path: Path, what: str = "file", max_bytes: int | None = None) -> bytes:
    """The bytes of an input file: a regular file of bounded size (:func:`check_input_file`), read in 1 MiB
    chunks (``read(limit + 1)`` would allocate the whole limit, 64 MiB, for every small file).

    Raises
    ------
    FileNotFoundError
        If nothing exists at ``path``.
    ValueError
        A folder, a FIFO or device, too large, or grown beyond the limit while being read.
    """
    limit = MAX_INPUT_BYTES if max_bytes is None else max_bytes
    check_input_file(path, what, limit)
    chunks, total = [], 0
    with open(path, "rb") as fh:
        while total <= limit:
            chunk = fh.read(min(2**20, limit + 1 - total))
            if not chunk:
                break
            chunks.append(chunk)
            total += len(chunk)
    if total > limit:
        raise ValueError(f"grew beyond {limit / 2**20:.0f} MiB while being read")
    return b"".join(chunks)


def read_input_text(path: Path, what: str = "file", max_bytes: int | None = None) -> str:
    """The text of an input file: a regular file of bounded size, UTF-8 (a byte-order mark is accepted).

    Raises
    ------
    FileNotFoundError
        If nothing exists at ``path``.
    ValueError
        Saying what is wrong: a folder, a FIFO or device, too large, or not UTF-8 text.
    """
    raw = read_input_bytes(path, what, max_bytes)
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise ValueError(f"is not UTF-8 text (byte 0x{raw[e.start]:02x} at offset {e.start}); save it as "
                         "UTF-8") from None  # fmt: skip


# A scalar applies to every axis; a list gives one value per task axis (its length is checked
# against the task dimension once the whole scenario is known).
AxisValues = float | list[float]
PositiveAxisValues = Annotated[float, Field(gt=0)] | list[Annotated[float, Field(gt=0)]]


def per_axis(value: float | list[float] | tuple[float, ...], n: int, name: str = "value") -> np.ndarray:
    """Broadcast a scalar or a length-n list to an (n,) float array.

    Raises
    ------
    ValueError
        If a list does not have exactly ``n`` entries.
    """
    arr = np.atleast_1d(np.asarray(value, dtype=float))
    if arr.shape == (1,):
        return np.full(n, float(arr[0]))
    if arr.shape != (n,):
        raise ValueError(f"{name} needs 1 or {n} values (one per task axis), got {arr.size}")
    return arr


def finite_per_axis(value: float | list[float], n: int, name: str) -> np.ndarray:
    """:func:`per_axis` plus a finiteness check; ``name`` names the offending field in errors."""
    arr = per_axis(value, n, name)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return arr


def _lazy(ann: Any) -> bool:
    """Whether ``ann`` is a lazy plugin union (:func:`blfrun.core.plugins.lazy_union`, ``AnyForce``,
    ``BarrierKinds``: its plugin members resolved when first needed, through ``members()``)."""
    return isinstance(ann, type) and not issubclass(ann, BaseModel) and hasattr(ann, "union_group")


def model_members(ann: Any) -> list[type[BaseModel]]:
    """Model classes inside an annotation (unions of sections, lazy plugin unions resolved)."""
    out: list[type[BaseModel]] = []
    if _lazy(ann):
        return [m for a in ann.members() for m in model_members(a)]
    if isinstance(ann, type) and issubclass(ann, BaseModel):
        return [ann]
    for a in typing.get_args(ann):
        out += model_members(a)
    return out


def _has_literal(ann: Any) -> bool:
    """Whether a ``Literal`` is among an annotation's members (through unions and ``Annotated``)."""
    if _lazy(ann) and hasattr(ann, "resolved"):
        ann = ann.resolved()
    return typing.get_origin(ann) is Literal or any(_has_literal(a) for a in typing.get_args(ann))


def model_paths(model: type[BaseModel]) -> list[str]:
    """Every dotted key of a model (``controller.sigma``), sorted; every member of a union section is visited."""
    out: set[str] = set()

    def visit(m: type[BaseModel], prefix: str) -> None:
        for name, f in m.model_fields.items():
            key = f"{prefix}{f.alias or name}"
            members = [x for x in model_members(f.annotation) if x is not m]
            if members and typing.get_origin(f.annotation) is not list:
                for x in members:
                    visit(x, key + ".")
                if _has_literal(f.annotation):  # a value or a table (controller.barrier with a plugin barrier)
                    out.add(key)
            else:
                out.add(key)

    visit(model, "")
    return sorted(out)


# Words a scenario key abbreviates: ``start_time`` means ``t_start``, ``velocity`` means ``v``.
_KEY_SYNONYMS = {"time": "t", "velocity": "v", "position": "x", "force": "f", "mass": "m"}


def _key_tokens(name: str) -> tuple[str, ...]:
    return tuple(sorted(_KEY_SYNONYMS.get(w, w) for w in name.lower().replace("-", "_").split("_") if w))


def closest_name(name: str, names: list[str]) -> str | None:
    """The valid name a misspelt ``name`` most likely meant, or None.

    Names with the same words in another order or spelt out (``start_time`` for ``t_start``) come first; then the
    closest spelling (difflib, ratio ≥ 0.5).
    """
    import difflib

    same = [n for n in names if _key_tokens(n) == _key_tokens(name)]
    if same:
        return same[0]
    hint = difflib.get_close_matches(name, names, n=1, cutoff=0.5)
    return hint[0] if hint else None
