"""Results files of sweeps: CSV or Parquet, one row per (condition, method)."""

from __future__ import annotations

import csv
import math
import os
from pathlib import Path

from ..core.errors import StarsmearError
from ..core.files import atomic_write

__all__ = ["write_rows", "read_rows", "format_value", "check_results_path"]


def format_value(v) -> str:
    """Stable text for a value: integers plain, floats with 6 significant decimals."""
    if v is None:
        return ""
    if isinstance(v, bool):
        return str(int(v))
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            return "" if math.isnan(v) else ("inf" if v > 0 else "-inf")
        return f"{v:.6g}" if abs(v) >= 1e5 or (v != 0 and abs(v) < 1e-3) else f"{v:.6f}".rstrip("0").rstrip(".") or "0"
    return str(v)


def check_results_path(path) -> Path:
    """Refuse a results path that cannot be written, before any work: the suffix, Parquet
    without pyarrow, a folder in the way, a missing or unwritable folder."""
    from ..core.files import check_output

    path = Path(path)
    if path.suffix.lower() not in (".csv", ".parquet"):
        raise StarsmearError(f"results file must end in .csv or .parquet, got {path.name}")
    if path.suffix.lower() == ".parquet":
        _pyarrow()
    return check_output(path, what="results file")


def _pyarrow():
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        raise StarsmearError("Parquet output needs pyarrow (pip install pyarrow)") from None
    return pa, pq


def write_rows(rows: list[dict], columns: list[str], path: Path) -> None:
    """Write rows atomically (:func:`core.files.atomic_write`) as CSV or (by suffix) Parquet."""
    path = Path(path)
    parquet = path.suffix.lower() == ".parquet"
    if parquet:
        pa, pq = _pyarrow()
    with atomic_write(path) as tmp:
        if parquet:
            table = pa.table({c: [r.get(c) for r in rows] for c in columns})
            pq.write_table(table, tmp)
        else:
            with open(tmp, "w", newline="") as fh:
                w = csv.writer(fh, lineterminator="\n")
                w.writerow(columns)
                for r in rows:
                    w.writerow([format_value(r.get(c)) for c in columns])


def read_rows(path: str | os.PathLike) -> list[dict]:
    """Rows of a results file (CSV or Parquet); numbers as floats where they parse."""
    path = Path(path)
    if not path.exists():
        raise StarsmearError(f"results file not found: {path}")
    if path.suffix.lower() == ".parquet":
        try:
            import pyarrow.parquet as pq
        except ImportError:
            raise StarsmearError("reading Parquet needs pyarrow") from None
        try:
            return pq.read_table(path).to_pylist()
        except Exception as exc:
            raise StarsmearError(f"cannot read {path}: {exc}") from None
    try:
        with open(path, newline="") as fh:
            rows = list(csv.DictReader(fh))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise StarsmearError(f"cannot read {path}: {exc}") from None
    out = []
    for r in rows:
        d = {}
        for k, v in r.items():
            try:
                d[k] = float(v) if v not in ("", None) else float("nan")
            except ValueError:
                d[k] = v
        out.append(d)
    return out
