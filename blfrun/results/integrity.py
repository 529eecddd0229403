"""What a run folder's data files hold, recorded when the folder is written and verified by every reader.

:func:`file_record` is what ``summary.json`` records (under ``files``) for each series file a run folder holds:
its columns, its number of rows, its size and the sha256 of its bytes, computed from the bytes being written.
:func:`read_verified` is the one place a reader takes a folder's series from: it reads each file once, compares it
with its record, and refuses (:class:`~blfrun.core.errors.BlfrunError`, one line naming the file and what differs) a
missing, truncated, extended or altered file, or a series file of the other format the run did not write.

A folder written before the records (no ``files`` in its summary) is still read, but never as verified: its
columns are checked against the layout of :mod:`blfrun.model.layout`, its steps against ``solver.steps_logged`` and its
time series against ``solver.t_end``, and :attr:`Verified.note` says that its values could not be verified.

``summary.json`` itself carries the digest of the rest of its content (``summary_sha256``, :func:`seal`): its
status, checks, verdict and Theorem 1's constants are what ``report`` and ``compare`` show and what ``check``
judges a run folder with (a status edited to ``ok``, a check to ``passed`` or μ and c of the theory would
otherwise turn a failed run green), so an edit there is refused as one of a series file is.

A digest is a check against accidents and edits, not a signature: whoever rewrites a file and its record (or the
summary and its digest) together is not detected.
"""

from __future__ import annotations

import csv
import hashlib
import importlib.util
import io
import json
import os
import re
import stat
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from blfrun.core.errors import BlfrunError
from blfrun.model.layout import OPTIONAL_SERIES, series_columns

__all__ = ["FILES_KEY", "SUMMARY_DIGEST_KEY", "SERIES_FORMATS", "SERIES_STEMS", "MAX_SERIES_BYTES", "Verified",
           "file_record", "seal", "check_series_file", "read_verified", "series_file"]  # fmt: skip

FILES_KEY = "files"  # summary.json's table of the folder's data files
SUMMARY_DIGEST_KEY = "summary_sha256"  # summary.json's digest of the rest of its own content
SERIES_FORMATS: tuple[str, ...] = ("csv", "parquet")  # the first is the default
SERIES_STEMS: tuple[str, ...] = ("timeseries", "steps")  # the two series files of a run folder, without suffix
MAX_SERIES_BYTES = 2**30  # 1 GiB: far beyond any run blfrun writes (the paper's run is ~8 MB)
_HEX64 = re.compile(r"[0-9a-f]{64}")


def file_record(raw: bytes, columns: Sequence[str], rows: int) -> dict[str, Any]:
    """What summary.json records of a data file: ``columns``, ``rows``, ``bytes`` and ``sha256`` (of ``raw``)."""
    return {"columns": list(columns), "rows": int(rows), "bytes": len(raw), "sha256": hashlib.sha256(raw).hexdigest()}


def _summary_digest(summary: dict) -> str:
    """sha256 of a summary's content but its digest, in a canonical JSON form (sorted keys, no spaces)."""
    body = {k: v for k, v in summary.items() if k != SUMMARY_DIGEST_KEY}
    return hashlib.sha256(json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=True).encode()).hexdigest()


def seal(summary: dict) -> dict:
    """``summary`` (as JSON gives it back: plain lists, dicts, numbers) with its digest under
    :data:`SUMMARY_DIGEST_KEY`, before the resolved scenario (which stays last)."""
    out = {k: v for k, v in summary.items() if k not in (SUMMARY_DIGEST_KEY, "scenario")}
    out[SUMMARY_DIGEST_KEY] = _summary_digest(summary)
    if "scenario" in summary:
        out["scenario"] = summary["scenario"]
    return out


def series_file(run_dir: Path, stem: str) -> Path:
    """The file of series ``stem`` (``"timeseries"`` or ``"steps"``) in a run folder: the parquet file when the
    folder holds one, else the CSV file (which may not exist)."""
    parquet = Path(run_dir) / f"{stem}.parquet"
    return parquet if parquet.is_file() else Path(run_dir) / f"{stem}.csv"


def check_series_file(path: Path) -> None:
    """Refuse a series file that is not a regular file (a FIFO would block ``open`` forever) or is too large.

    Raises
    ------
    BlfrunError
    FileNotFoundError
        When ``path`` does not exist.
    """
    st = os.stat(path)  # stat never blocks, unlike open() on a FIFO
    if not stat.S_ISREG(st.st_mode):
        raise BlfrunError(f"{path}: not a regular file (a folder, FIFO, socket or device); not a run's series")
    if st.st_size > MAX_SERIES_BYTES:
        raise BlfrunError(f"{path}: {st.st_size / 2**30:.1f} GiB, larger than the {MAX_SERIES_BYTES / 2**30:.0f} "
                          "GiB accepted for a run's series")  # fmt: skip


@dataclass(frozen=True)
class Verified:
    """A run folder's series files as read and verified by :func:`read_verified`.

    Attributes
    ----------
    files : dict
        Series stem (``"timeseries"``, ``"steps"``) → (its path, its bytes as read and verified).
    note : str or None
        None when every file equals its record in summary.json; else why the values could not be verified (a
        folder written before the records: its columns and rows were checked).
    """

    files: dict[str, tuple[Path, bytes]]
    note: str | None


def read_verified(run_dir: Path, summary: dict) -> Verified:
    """Read a run folder's two series files and verify them against what ``summary`` (its summary.json) records.

    Raises
    ------
    BlfrunError
        One line naming the file and what differs: a file missing, its columns or number of rows not those
        recorded, its digest different (modified after the run was written), a series of the other format
        beside the recorded one, a malformed ``files`` table; for a folder without records, what its summary
        and layout contradict.
    """
    run_dir = Path(run_dir)
    records = summary.get(FILES_KEY)
    if records is None:
        return _read_unrecorded(run_dir, summary)
    where = run_dir / "summary.json"
    if not isinstance(summary.get(SUMMARY_DIGEST_KEY), str):
        raise BlfrunError(f"{where}: {SUMMARY_DIGEST_KEY}: missing, though the summary records its files: the "
                          "summary was modified after the run was written")  # fmt: skip
    if _summary_digest(summary) != summary[SUMMARY_DIGEST_KEY]:
        raise BlfrunError(f"{where}: its content differs from its digest ({SUMMARY_DIGEST_KEY}): the summary "
                          "(status, checks, theory or another value) was modified after the run was "
                          "written")  # fmt: skip
    names = _recorded_names(run_dir, records)
    files = {}
    for stem, name in names.items():
        path = run_dir / name
        for fmt in SERIES_FORMATS:  # a series of the other format would be what another reader reads
            other = run_dir / f"{stem}.{fmt}"
            if other.name != name and os.path.lexists(other):
                raise BlfrunError(f"{other}: not written with this run (summary.json records {name}); remove it")
        rec = records[name]
        raw = _read_bytes(path, f"summary.json records it ({rec['rows']} rows); the run folder is incomplete")
        if hashlib.sha256(raw).hexdigest() != rec["sha256"]:
            raise BlfrunError(f"{path}: {_what_differs(path, raw, rec)}")
        files[stem] = (path, raw)
    return Verified(files, None)


def _recorded_names(run_dir: Path, records: Any) -> dict[str, str]:
    """Each series stem's recorded file name, after checking the shape of the ``files`` table."""
    where = f"{run_dir / 'summary.json'}: {FILES_KEY}"
    if not isinstance(records, dict):
        raise BlfrunError(f"{where}: a table of the run's data files is expected")
    names: dict[str, str] = {}
    for name, rec in records.items():
        stem, _, fmt = str(name).rpartition(".")
        if stem not in SERIES_STEMS or fmt not in SERIES_FORMATS:
            raise BlfrunError(f"{where}.{name}: not a data file of a run folder "
                              f"({', '.join(f'{s}.csv' for s in SERIES_STEMS)} or .parquet)")  # fmt: skip
        ok = (isinstance(rec, dict) and isinstance(rec.get("rows"), int) and not isinstance(rec["rows"], bool)
              and isinstance(rec.get("columns"), list) and all(isinstance(c, str) for c in rec["columns"])
              and isinstance(rec.get("sha256"), str) and _HEX64.fullmatch(rec["sha256"]))  # fmt: skip
        if not ok:
            raise BlfrunError(f"{where}.{name}: columns (a list of names), rows (a count) and sha256 (64 hex "
                              "digits) are expected")  # fmt: skip
        names[stem] = name
    formats = {n.rpartition(".")[2] for n in names.values()}
    if set(names) != set(SERIES_STEMS) or len(records) != len(SERIES_STEMS) or len(formats) != 1:
        raise BlfrunError(f"{where}: records {', '.join(records) or 'nothing'}, not the run's two series of one "
                          f"format ({' and '.join(f'{s}.csv' for s in SERIES_STEMS)}, or .parquet)")  # fmt: skip
    return {stem: names[stem] for stem in SERIES_STEMS}


def _read_bytes(path: Path, missing: str) -> bytes:
    try:
        check_series_file(path)
        return path.read_bytes()
    except FileNotFoundError:
        raise BlfrunError(f"{path}: missing: {missing}") from None
    except OSError as e:
        raise BlfrunError(f"{path}: cannot read: {e.strerror}") from None


def _what_differs(path: Path, raw: bytes, rec: dict) -> str:
    """The message for a file whose digest is not the recorded one: its columns, else its rows, else its bytes."""
    shape = _shape(path, raw)
    if shape is not None:
        columns, rows = shape
        if columns != rec["columns"]:
            missing = [c for c in rec["columns"] if c not in columns]
            extra = [c for c in columns if c not in rec["columns"]]
            what = "; ".join(([f"{_few(missing)} missing"] if missing else [])
                             + ([f"{_few(extra)} not recorded"] if extra else [])) or "in another order"  # fmt: skip
            return (f"columns differ from those summary.json records ({what}): the file was modified after the run "
                    "was written")  # fmt: skip
        if rows != rec["rows"]:
            return (f"{rec['rows']} rows expected, {rows} found: the file was truncated or extended after the run "
                    "was written")  # fmt: skip
    found = hashlib.sha256(raw).hexdigest()
    return (f"digest differs: the file was modified after the run was written (sha256 {found[:12]}…, summary.json "
            f"records {rec['sha256'][:12]}…)")  # fmt: skip


def _few(names: list[str]) -> str:
    return ", ".join(repr(c) for c in names[:3]) + (f" and {len(names) - 3} more" if len(names) > 3 else "")


def _shape(path: Path, raw: bytes) -> tuple[list[str], int] | None:
    """(columns, rows) of a series file's bytes without parsing its values; None when it is not a table."""
    if path.suffix == ".parquet":
        try:
            import pyarrow.parquet as pq

            meta = pq.ParquetFile(io.BytesIO(raw))
            return list(meta.schema_arrow.names), int(meta.metadata.num_rows)
        except Exception:  # noqa: BLE001 - pyarrow raises several kinds for a damaged file; none is a bug here
            return None
    end = raw.find(b"\n")
    header, body = (raw, b"") if end < 0 else (raw[:end], raw[end + 1 :])
    try:
        columns = next(csv.reader([header.rstrip(b"\r").decode()]), [])
    except (UnicodeDecodeError, csv.Error):
        return None
    return columns, body.count(b"\n") + (1 if body and not body.endswith(b"\n") else 0)


def _read_unrecorded(run_dir: Path, summary: dict) -> Verified:
    """A folder written before the records: what its summary and the layout allow to check, and a note."""
    data_path = series_file(run_dir, "timeseries")
    if data_path.suffix == ".parquet" and importlib.util.find_spec("pyarrow") is None:  # its layout cannot be read
        raise BlfrunError(f"{data_path}: parquet needs pyarrow, which is not installed (pip install "
                          "'blfrun[parquet]')")  # fmt: skip
    files = {"timeseries": (data_path, _read_bytes(data_path, "not a complete run folder"))}
    steps_path = run_dir / f"steps{data_path.suffix}"
    files["steps"] = (steps_path, _read_bytes(steps_path, "the run's accepted integration steps (the between-sample "
                                              "checks are judged on them); the run folder is incomplete"))  # fmt: skip
    shapes = {}
    for stem, (path, raw) in files.items():
        shape = _shape(path, raw)
        if shape is None:
            raise BlfrunError(f"{path}: cannot read: not a {path.suffix[1:]} table")
        shapes[stem] = shape
    for stem, (path, _) in files.items():
        columns = shapes[stem][0]
        layout = _layout(columns, summary)
        if tuple(columns) != layout:
            missing = [c for c in layout if c not in columns]
            extra = [c for c in columns if c not in layout]
            what = "; ".join(([f"{_few(missing)} missing"] if missing else [])
                             + ([f"{_few(extra)} unknown"] if extra else [])) or "in another order"  # fmt: skip
            raise BlfrunError(f"{path}: columns are not those of a run's series ({what}): the file was modified")
    if shapes["steps"][0] != shapes["timeseries"][0]:
        raise BlfrunError(f"{steps_path}: columns differ from those of {data_path.name}: one of them was modified")
    logged = (summary.get("solver") or {}).get("steps_logged")
    if isinstance(logged, int) and not isinstance(logged, bool) and shapes["steps"][1] != logged:
        raise BlfrunError(f"{steps_path}: {logged} rows expected (summary.json: solver.steps_logged), "
                          f"{shapes['steps'][1]} found: the file was truncated or extended")  # fmt: skip
    t_end, reached = (summary.get("solver") or {}).get("t_end"), _last_time(data_path, files["timeseries"][1])
    if isinstance(t_end, int | float) and not isinstance(t_end, bool) and reached is not None:
        # the series always ends at the time reached (engines append t_last), so a shorter one was truncated
        if not reached >= t_end - 1e-6 * max(1.0, abs(t_end)):
            raise BlfrunError(f"{data_path}: column 't': ends at {reached:g} s, before the end time {t_end:g} s that "
                              "summary.json records (solver.t_end): a truncated time series")  # fmt: skip
    version = (summary.get("provenance") or {}).get("blfrun_version") or "an unknown version"
    note = (f"integrity not verifiable (written by blfrun {version} before digests): its columns and rows were "
            "checked, not its values")  # fmt: skip
    return Verified(files, note)


def _layout(columns: list[str], summary: dict) -> tuple[str, ...]:
    """The columns a run of this summary writes: n and p from its theory when recorded, else from ``columns``."""
    theory = summary.get("theory") or {}
    n, names = theory.get("n"), theory.get("param_names")
    if not (isinstance(n, int) and not isinstance(n, bool) and n > 0):
        n = sum(bool(re.fullmatch(r"q_\d+", c)) for c in columns)
    p = len(names) if isinstance(names, list) else sum(bool(re.fullmatch(r"theta_hat_\d+", c)) for c in columns)
    optional = tuple(stem for stem, kind in OPTIONAL_SERIES if (stem if kind is None else f"{stem}_1") in columns)
    return series_columns(n, p, optional)


def _last_time(path: Path, raw: bytes) -> float | None:
    """The time of a series' last row (column ``t``, the first), -inf when it has none, None when unreadable."""
    try:
        if path.suffix == ".parquet":
            import pyarrow.parquet as pq

            t = pq.read_table(io.BytesIO(raw), columns=["t"]).column("t").to_pylist()
            return float(t[-1]) if t else float("-inf")
        lines = raw.rstrip().split(b"\n")
        return float(lines[-1].split(b",", 1)[0]) if len(lines) > 1 else float("-inf")
    except Exception:  # noqa: BLE001 - not a number, or a damaged file: the readers say what is wrong
        return None
