"""Interaction force profiles f_e(t): scenario models that build exact piecewise signals.

Every model is a strict, frozen pydantic section with a ``kind`` discriminator; :data:`ForceConfig` is their
(recursive, through ``sum``) discriminated union. ``build(n, base_dir)`` turns a model into a
:class:`blfrun.signals.piecewise.Signal` over ``n`` task axes (only its value is used: it drives the admittance model
(12) and is cancelled in the control law (31)); ``bound(n, base_dir)`` gives the constant F_e of
Assumption 2, ‖f_e(t)‖ ≤ F_e for all t.

Units: forces in N (task space), times in s, angular frequencies in rad/s, phases in rad. Relative CSV
paths are resolved against ``base_dir``, the folder of the scenario file.

The scenario loader uses :data:`DEFAULT_FORCE` (``PulseForce()``, the paper's (47)) when a scenario has no
force section.
"""

from __future__ import annotations

import csv
import io
import math
import typing
from pathlib import Path
from typing import Annotated, Any, Literal, Union

import numpy as np
from pydantic import Field, GetCoreSchemaHandler, model_validator

from blfrun.core.sections import (
    MAX_MAGNITUDE,
    AxisValues,
    FieldValueError,
    Section,
    check_number,
    input_file_errors,
    read_input_text,
)
from blfrun.core.sections import finite_per_axis as _axis
from blfrun.runtime import memo
from blfrun.signals.bounds import scaled_norm
from blfrun.signals.piecewise import Channel, Signal

MAX_CSV_ROWS = 200_000  # force samples (one signal piece each): 200 s at 1 kHz
MAX_CSV_BYTES = 32 * 2**20
# Terms of a `sum` (nested sums' included): each is a channel of the force signal, evaluated at every step of the
# integration and every point of the a-priori searches (at the limit: 4.2 s CPU to validate, 7.1 s to simulate 5 s;
# `python benchmarks/limits.py sum`, docs/bad-input.md)
MAX_SUM_TERMS = 10_000

__all__ = [
    "Force",
    "PulseForce",
    "StepForce",
    "ConstantForce",
    "SinusoidForce",
    "SumForce",
    "CsvForce",
    "NoForce",
    "ForceConfig",
    "MAX_SUM_TERMS",
    "force_union",
    "DEFAULT_FORCE",
]


def _norm(v: np.ndarray) -> float:
    return float(scaled_norm(v))


class Force(Section):
    """Base of the force models (builtin and plugin): a ``kind`` literal, :meth:`build` and :meth:`bound`."""

    def build(self, n: int, base_dir: Path | None = None) -> Signal:  # pragma: no cover - abstract
        """Interaction force as a piecewise signal over ``n`` task axes.

        Parameters
        ----------
        n : int
            Task dimension (2 or 3).
        base_dir : Path, optional
            Folder of the scenario file; relative data paths are resolved against it (default: the
            current directory).

        Returns
        -------
        Signal
            f_e(t) in N.
        """
        raise NotImplementedError

    def bound(self, n: int, base_dir: Path | None = None) -> float:  # pragma: no cover - abstract
        """Upper bound F_e of the Euclidean norm ‖f_e(t)‖ over all t, in N (Assumption 2).

        Parameters
        ----------
        n : int
            Task dimension.
        base_dir : Path, optional
            Folder of the scenario file (used by ``csv``).

        Returns
        -------
        float
            F_e in N.
        """
        raise NotImplementedError


class PulseForce(Force):
    """Raised-cosine pulse, the generalisation of the paper's (47).

    With t_1 = onset + rise, t_2 = t_1 + hold, t_3 = t_2 + fall, per axis::

        f = 0                                 t < onset  or  t ≥ t_3
        f = a (1 − cos(π (t − onset)/rise))   onset ≤ t < t_1
        f = 2a                                t_1 ≤ t < t_2
        f = a (1 + cos(π (t − t_2)/fall))     t_2 ≤ t < t_3

    The peak is 2a. The defaults reproduce (47): a = [1, 2], onset 10 s, rise 1 s, hold 9 s, fall 1 s.
    f is continuous (C¹ at every boundary).
    """

    kind: Literal["pulse"] = Field("pulse", description="Force type: raised-cosine pulse (47).")
    amplitude: AxisValues = Field(
        default_factory=lambda: [1.0, 2.0],
        description="Half-peak amplitude a in N, per task axis (the plateau is 2a); paper (47): [1, 2].",
    )
    onset: float = Field(10.0, description="Onset time in s (start of the rise); paper: 10.")
    rise: float = Field(1.0, gt=0, description="Rise time in s; paper: 1.")
    hold: float = Field(9.0, ge=0, description="Plateau duration in s at 2a; paper: 9.")
    fall: float = Field(1.0, gt=0, description="Fall time in s; paper: 1 (the force is removed at 21 s).")

    def build(self, n: int, base_dir: Path | None = None) -> Signal:
        """Zero, rise, hold, fall, zero; see :meth:`Force.build`."""
        a = _axis(self.amplitude, n, "pulse.amplitude")
        t1 = self.onset + self.rise
        t2 = t1 + self.hold
        t3 = t2 + self.fall
        pieces: list[tuple[float, float, tuple[float, float] | None]] = []  # (start, origin, (ω, φ))
        # (47) a(1 − cos u) = a + a sin(u − π/2), u = π(t − onset)/rise
        pieces.append((self.onset, self.onset, (math.pi / self.rise, -math.pi / 2)))
        if t2 > t1:  # a hold too short to move t_1 in floating point is no piece at all
            pieces.append((t1, t1, None))
        # (47) a(1 + cos u) = a + a sin(u + π/2), u = π(t − t_2)/fall
        pieces.append((t2, t2, (math.pi / self.fall, math.pi / 2)))
        P = len(pieces) + 2
        poly, sin = Channel.empty_pieces(P, n)
        origin = np.zeros(P)
        edges = np.array([p[0] for p in pieces] + [t3])
        for k, (_, org, ws) in enumerate(pieces, start=1):
            origin[k] = org
            poly[k, :, 0] = a if ws is not None else 2.0 * a
            if ws is not None:
                sin[k, :, 0] = a
                sin[k, :, 1] = ws[0]
                sin[k, :, 2] = ws[1]
        origin[0], origin[-1] = self.onset, t3
        return Signal(n, (Channel(edges, origin, poly, sin),))

    def bound(self, n: int, base_dir: Path | None = None) -> float:
        """Exact: the plateau norm 2‖a‖; see :meth:`Force.bound`."""
        return 2.0 * _norm(_axis(self.amplitude, n, "pulse.amplitude"))


class StepForce(Force):
    """Step: 0 before ``time``, ``amplitude`` from then on (or for ``duration`` seconds, then 0 again)."""

    kind: Literal["step"] = Field("step", description="Force type: step.")
    time: float = Field(10.0, description="Step time in s.")
    amplitude: AxisValues = Field(1.0, description="Step height in N, per task axis.")
    duration: float | None = Field(
        None, gt=0, description="Length of the step in s, after which the force returns to 0; None = forever."
    )

    def build(self, n: int, base_dir: Path | None = None) -> Signal:
        """Two or three constant pieces; see :meth:`Force.build`."""
        a = _axis(self.amplitude, n, "step.amplitude")
        if self.duration is None:
            edges = np.array([self.time])
        else:
            edges = np.array([self.time, self.time + self.duration])
        poly, sin = Channel.empty_pieces(edges.size + 1, n)
        poly[1, :, 0] = a
        return Signal(n, (Channel(edges, np.zeros(edges.size + 1), poly, sin),))

    def bound(self, n: int, base_dir: Path | None = None) -> float:
        """Exact: ‖amplitude‖; see :meth:`Force.bound`."""
        return _norm(_axis(self.amplitude, n, "step.amplitude"))


class ConstantForce(Force):
    """Constant force f_e = amplitude for all t."""

    kind: Literal["constant"] = Field("constant", description="Force type: constant.")
    amplitude: AxisValues = Field(1.0, description="Force in N, per task axis.")

    def build(self, n: int, base_dir: Path | None = None) -> Signal:
        """One constant piece; see :meth:`Force.build`."""
        poly, sin = Channel.empty_pieces(1, n)
        poly[0, :, 0] = _axis(self.amplitude, n, "constant.amplitude")
        return Signal(n, (Channel(np.zeros(0), np.zeros(1), poly, sin),))

    def bound(self, n: int, base_dir: Path | None = None) -> float:
        """Exact: ‖amplitude‖; see :meth:`Force.bound`."""
        return _norm(_axis(self.amplitude, n, "constant.amplitude"))


class SinusoidForce(Force):
    """Sinusoid f_i = offset_i + A_i sin(ω_i t + φ_i) on start ≤ t < stop, 0 outside.

    The sine is written in absolute time t (not t − start), so the phase does not depend on ``start``.
    """

    kind: Literal["sinusoid"] = Field("sinusoid", description="Force type: (windowed) sinusoid.")
    amplitude: AxisValues = Field(1.0, description="Amplitude A in N, per task axis.")
    omega: AxisValues = Field(1.0, description="Angular frequency ω in rad/s, per task axis.")
    phase: AxisValues = Field(0.0, description="Phase φ in rad at t = 0 s, per task axis.")
    offset: AxisValues = Field(0.0, description="Constant offset in N, per task axis (also windowed).")
    start: float | None = Field(None, description="Time in s at which the force switches on; None = always on.")
    stop: float | None = Field(None, description="Time in s at which the force switches off; None = never.")

    @model_validator(mode="after")
    def _check_window(self) -> SinusoidForce:
        if self.start is not None and self.stop is not None and not self.stop > self.start:
            raise ValueError(f"sinusoid.stop ({self.stop}) must be greater than sinusoid.start ({self.start})")
        return self

    def _arrays(self, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Offset, amplitude, ω and φ broadcast to (n,) arrays (validated together)."""
        return (
            _axis(self.offset, n, "sinusoid.offset"),
            _axis(self.amplitude, n, "sinusoid.amplitude"),
            _axis(self.omega, n, "sinusoid.omega"),
            _axis(self.phase, n, "sinusoid.phase"),
        )

    def build(self, n: int, base_dir: Path | None = None) -> Signal:
        """Active piece between optional zero pieces; see :meth:`Force.build`."""
        offset, amp, omega, phase = self._arrays(n)
        edges = [t for t in (self.start, self.stop) if t is not None]
        P = len(edges) + 1
        active = 1 if self.start is not None else 0
        poly, sin = Channel.empty_pieces(P, n)
        poly[active, :, 0] = offset
        sin[active, :, 0] = amp
        sin[active, :, 1] = omega
        sin[active, :, 2] = phase  # origin 0: the sine runs in absolute time
        return Signal(n, (Channel(np.asarray(edges, dtype=float), np.zeros(P), poly, sin),))

    def bound(self, n: int, base_dir: Path | None = None) -> float:
        """‖|offset| + |A|‖ (per axis, then the norm); see :meth:`Force.bound`."""
        offset, amp, _, _ = self._arrays(n)
        return _norm(np.abs(offset) + np.abs(amp))


class AnyForce:
    """A force model of any kind, installed plugins included (a term of ``sum``).

    Resolved when :class:`SumForce`'s schema is first built (it defers its build), so that importing this module
    loads no plugin: a plugin's model module imports this one.
    """

    union_group = "blfrun.forces"  # what the model walkers (docs, error keys) expand it to

    @classmethod
    def members(cls) -> tuple[type, ...]:
        """The force model classes, builtin then plugins."""
        return typing.get_args(typing.get_args(force_union())[0])

    @classmethod
    def __get_pydantic_core_schema__(cls, source: Any, handler: GetCoreSchemaHandler) -> Any:
        return handler.generate_schema(force_union())


def _leaf_terms(data: Any) -> int:
    """The terms of a sum (given as a table or a model), nested sums' counted by their own terms."""
    terms = data.get("terms") if isinstance(data, dict) else getattr(data, "terms", None)
    if not isinstance(terms, list):
        return 0
    count = 0
    for t in terms:
        kind = t.get("kind") if isinstance(t, dict) else getattr(t, "kind", None)
        count += _leaf_terms(t) if kind == "sum" else 1
    return count


class SumForce(Force):
    """Sum of other force profiles (any kinds, including nested sums); no terms = zero force."""

    model_config = {**Force.model_config, "defer_build": True}

    kind: Literal["sum"] = Field("sum", description="Force type: sum of the listed force profiles.")
    terms: list[AnyForce] = Field(
        default_factory=list,
        description="Force profiles (each with its own kind) whose values are added, in N.",
    )

    @model_validator(mode="before")
    @classmethod
    def _bounded_terms(cls, data: Any) -> Any:
        """The resource limit, before any term is validated: at most :data:`MAX_SUM_TERMS` terms in all."""
        count = _leaf_terms(data)
        if count > MAX_SUM_TERMS:
            raise FieldValueError("terms", f"{count:,} terms (nested sums' included), more than the "
                                  f"{MAX_SUM_TERMS:,} accepted: each is evaluated at every integration step; "
                                  "merge terms or give the force as samples (kind = \"csv\")")  # fmt: skip
        return data

    def build(self, n: int, base_dir: Path | None = None) -> Signal:
        """The terms' channels, concatenated once (:meth:`Signal.total`); see :meth:`Force.build`."""
        return Signal.total(n, (term.build(n, base_dir) for term in self.terms))

    def bound(self, n: int, base_dir: Path | None = None) -> float:
        """Triangle inequality: the sum of the terms' bounds; see :meth:`Force.bound`."""
        return float(sum(term.bound(n, base_dir) for term in self.terms))


class CsvForce(Force):
    """Sampled force read from a CSV file, linearly interpolated, held at the first/last sample outside.

    The file has a header row; blank rows and rows whose first cell starts with ``#`` are skipped. Times must
    be strictly increasing. Values are multiplied by ``scale``.
    """

    kind: Literal["csv"] = Field("csv", description="Force type: samples from a CSV file.")
    path: str = Field(description="CSV file; a relative path is resolved against the folder of the scenario file.")
    time_column: str = Field("t", description="Name of the time column (values in s).")
    columns: list[str] | None = Field(
        None, description="Names of the force columns (values in N), one per task axis; default f_e_1..f_e_n."
    )
    scale: float = Field(1.0, description="Factor applied to every force value (dimensionless).")

    def resolve(self, base_dir: Path | None = None) -> Path:
        """The file's path, with a relative ``path`` taken relative to ``base_dir``."""
        p = Path(self.path).expanduser()
        return p if p.is_absolute() or base_dir is None else Path(base_dir) / p

    def read(self, n: int, base_dir: Path | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Read and validate the samples.

        Parameters
        ----------
        n : int
            Task dimension.
        base_dir : Path, optional
            Folder of the scenario file.

        Returns
        -------
        t : ndarray, shape (m,)
            Strictly increasing sample times in s.
        f : ndarray, shape (m, n)
            Force samples in N, already multiplied by ``scale``.

        Raises
        ------
        ValueError
            If the file is missing or empty, a column is missing, a cell is not a finite number, or the times
            are not strictly increasing; the message names the file (and the column and line).
        """
        path = self.resolve(base_dir)
        names = list(self.columns) if self.columns is not None else [f"f_e_{i + 1}" for i in range(n)]
        if len(names) != n:
            raise ValueError(f"csv.columns has {len(names)} names but the task has {n} axes (file {path})")
        with input_file_errors(f"force CSV file {path}", f" (csv.path = {self.path!r})"):
            text = read_input_text(path, "force CSV file", MAX_CSV_BYTES)
        reader = csv.reader(io.StringIO(text, newline=""), skipinitialspace=True)
        try:
            header = next(reader, None)
            if header is None:
                raise ValueError(f"force CSV file {path} is empty (no header row)")
            header = [h.strip() for h in header]
            idx = []
            for name in [self.time_column, *names]:
                if name not in header:
                    raise ValueError(f"force CSV file {path}: no column {name!r} (columns: {', '.join(header)})")
                idx.append(header.index(name))
            rows: list[list[float]] = []
            lines: list[int] = []
            for row in reader:
                if not row or all(not c.strip() for c in row) or row[0].lstrip().startswith("#"):
                    continue
                if len(rows) >= MAX_CSV_ROWS:
                    raise ValueError(f"force CSV file {path}: more than {MAX_CSV_ROWS:,} data rows; resample it")
                vals = []
                for name, j in zip([self.time_column, *names], idx, strict=True):
                    cell = row[j].strip() if j < len(row) else ""
                    try:
                        v = float(cell)
                        check_number(v)
                    except ValueError:
                        raise ValueError(
                            f"force CSV file {path}, line {reader.line_num}, column {name!r}: "
                            f"{cell[:40]!r} is not a finite number within ±{MAX_MAGNITUDE:g}"
                        ) from None
                    vals.append(v)
                rows.append(vals)
                lines.append(reader.line_num)
        except csv.Error as e:
            raise ValueError(f"force CSV file {path}, line {reader.line_num}: {e}") from None
        if not rows:
            raise ValueError(f"force CSV file {path} has no data rows")
        data = np.asarray(rows)
        t = data[:, 0]
        bad = np.nonzero(np.diff(t) <= 0)[0]
        if bad.size:
            k = int(bad[0]) + 1
            raise ValueError(
                f"force CSV file {path}, line {lines[k]}: times must be strictly increasing in column "
                f"{self.time_column!r}, but {t[k]} follows {t[k - 1]}"
            )
        return t, data[:, 1:] * self.scale

    def build(self, n: int, base_dir: Path | None = None) -> Signal:
        """Hold, one linear piece per sample interval, hold; see :meth:`Force.build`."""
        t, f = self.read(n, base_dir)
        m = t.size
        poly, sin = Channel.empty_pieces(m + 1, n)
        poly[0, :, 0] = f[0]
        poly[1:m, :, 0] = f[:-1]
        poly[1:m, :, 1] = np.diff(f, axis=0) / np.diff(t)[:, None]
        poly[m, :, 0] = f[-1]
        origin = np.concatenate([[t[0]], t])
        return Signal(n, (Channel(t.copy(), origin, poly, sin),))

    def bound(self, n: int, base_dir: Path | None = None) -> float:
        """Exact: the largest sample norm (the norm is convex along each linear piece)."""
        _, f = self.read(n, base_dir)
        return float(np.max(scaled_norm(f)))


class NoForce(Force):
    """No interaction force, f_e ≡ 0 (the setting of Corollary 1)."""

    kind: Literal["none"] = Field("none", description="Force type: no external force.")

    def build(self, n: int, base_dir: Path | None = None) -> Signal:
        """The zero signal (no channels); see :meth:`Force.build`."""
        return Signal(n)

    def bound(self, n: int, base_dir: Path | None = None) -> float:
        """Zero; see :meth:`Force.bound`."""
        return 0.0


ForceConfig = Annotated[
    Union[  # noqa: UP007 - discriminated union of the force models
        PulseForce,
        StepForce,
        ConstantForce,
        SinusoidForce,
        SumForce,
        CsvForce,
        NoForce,
    ],
    Field(discriminator="kind"),
]
"""Any builtin force model, selected by its ``kind`` field (``sum`` nests further force models)."""


@memo.function("forces.force_union", 1)
def force_union() -> Any:
    """:data:`ForceConfig` with the force models of the installed plugins (:func:`blfrun.core.plugins.union`)."""
    from blfrun.core import plugins
    return plugins.union("blfrun.forces", ForceConfig, Force, ("build", "bound"))


DEFAULT_FORCE = PulseForce()
"""The paper's interaction force (47), used when a scenario has no force section."""
