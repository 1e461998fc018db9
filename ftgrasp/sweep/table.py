"""A sweep's results table, one row per finished trial, written as each trial finishes so that a sweep killed at any
moment keeps every row it had and resumes from them.

- ``parquet`` (pyarrow): one small file per row under ``results/`` (``row-000123.parquet``), written to a temporary
  name and renamed, so a row is there whole or not at all; the folder reads as one table (`read_rows`).
- ``csv``: one ``results.csv``, a line appended and flushed to disk per row; a line cut short by a kill is
  ignored when read back (and rewritten when that trial runs again).
"""

from __future__ import annotations

import csv
import io
import math
import os
from pathlib import Path
from typing import Any

from ftgrasp.errors import ConfigError, FtgraspError
from ftgrasp.sweep.trial import COLUMNS

_BOOLS = {"ok", "true_ok", "false_success"}
_INTS = {"row", "round", "repeat", "seed", "attempts"}
_FLOATS = {"fraction", "fraction_probe", "dx_mm", "dy_mm", "dz_mm", "rx_deg", "ry_deg", "rz_deg",
           "seat_position_mm", "seat_rotation_deg", "seat_lift_mm", "residual_tilt_deg", "wall_s"} | {c for c in COLUMNS
                                                                                       if c.startswith("f_")}


class TableError(FtgraspError):
    """The sweep's table could not be written (disk full, folder gone): the sweep stops, exit 1."""


class Table:
    """The results of the sweep in ``folder`` (``kind``: parquet or csv)."""

    def __init__(self, folder: str | Path, kind: str = "parquet") -> None:
        self.folder = Path(folder)
        self.kind = kind
        self.parts = self.folder / "results"
        self.csv = self.folder / "results.csv"

    def append(self, row: dict[str, Any]) -> None:
        """Write one finished trial's row (durably: it survives a kill the moment this returns)."""
        try:
            if self.kind == "parquet":
                self._append_parquet(row)
            else:
                self._append_csv(row)
        except OSError as exc:
            raise TableError(f"{self.folder}: cannot write the sweep's row {row.get('row')}: "
                              f"{exc.strerror or exc}") from None

    def _append_parquet(self, row: dict[str, Any]) -> None:
        import pyarrow as pa
        import pyarrow.parquet as pq

        self.parts.mkdir(parents=True, exist_ok=True)
        table = pa.Table.from_pylist([{c: row.get(c) for c in COLUMNS}], schema=_schema())
        final = self.parts / f"row-{int(row['row']):06d}.parquet"
        tmp = final.with_suffix(".tmp")
        pq.write_table(table, tmp)
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        tmp.replace(final)

    def _append_csv(self, row: dict[str, Any]) -> None:
        new = not self.csv.exists() or self.csv.stat().st_size == 0
        self.folder.mkdir(parents=True, exist_ok=True)
        buf = io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=list(COLUMNS), extrasaction="ignore", lineterminator="\n")
        if new:
            writer.writeheader()
        writer.writerow({c: _cell(row.get(c)) for c in COLUMNS})
        with open(self.csv, "a", encoding="utf-8", newline="") as f:
            if not new and not self._ends_with_newline():
                f.write("\n")  # after a line cut short by a kill: start a fresh one
            f.write(buf.getvalue())
            f.flush()
            os.fsync(f.fileno())

    def _ends_with_newline(self) -> bool:
        with open(self.csv, "rb") as f:
            f.seek(-1, os.SEEK_END)
            return f.read(1) == b"\n"

    def rows(self) -> list[dict[str, Any]]:
        """Every finished row, by row number (the last written wins where a row was run twice)."""
        return read_rows(self.folder)


def _schema() -> Any:
    import pyarrow as pa

    fields = []
    for c in COLUMNS:
        kind = pa.bool_() if c in _BOOLS else pa.int64() if c in _INTS else pa.float64() if c in _FLOATS \
            else pa.string()
        fields.append(pa.field(c, kind))
    return pa.schema(fields)


def _cell(value: Any) -> Any:
    if value is None:
        return ""
    if isinstance(value, float) and not math.isfinite(value):
        return repr(value)
    return value


def _parse(column: str, text: str) -> Any:
    if text == "":
        return None
    if column in _BOOLS:
        if text not in ("True", "False"):
            raise ValueError(text)
        return text == "True"
    if column in _INTS:
        return int(text)
    if column in _FLOATS:
        return float(text)
    return text


def read_rows(folder: str | Path, skipped: list[str] | None = None) -> list[dict[str, Any]]:
    """The rows in ``folder``'s table (either kind), by row number. A part or a line cut short by a kill is skipped
    (its trial runs again), and named in ``skipped`` when given; a table written by another version (other
    columns) is refused."""
    folder = Path(folder)
    skipped = [] if skipped is None else skipped
    found: dict[int, dict[str, Any]] = {}
    parts = folder / "results"
    if parts.is_dir():
        import pyarrow.parquet as pq

        for path in sorted(parts.glob("row-*.parquet")):
            try:
                table = pq.read_table(path)
            except Exception:  # unreadable: not a whole part (a rename makes parts whole), its trial runs again
                skipped.append(path.name)
                continue
            if table.schema.names != list(COLUMNS):
                raise ConfigError(f"{path}: a table from another version of ftgrasp (its columns differ); give "
                                  "the sweep another folder")
            for r in table.to_pylist():
                if isinstance(r.get("row"), int):
                    found[int(r["row"])] = r
                else:
                    skipped.append(path.name)
    path = folder / "results.csv"
    if path.exists():
        try:
            text = path.read_text(encoding="utf-8", errors="replace")
        except OSError as exc:
            raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from None
        if not text.endswith("\n"):
            text = text[: text.rfind("\n") + 1]  # the last record, cut short by a kill
        try:
            records = list(csv.reader(io.StringIO(text)))
        except csv.Error:
            records = []
        if records and records[0] != list(COLUMNS):
            raise ConfigError(f"{path}: a table from another version of ftgrasp (its columns differ); give the "
                              "sweep another folder")
        bad: list[tuple[str, int | None]] = []  # each unreadable line, and its row number when that much reads
        for line, values in enumerate(records[1:], start=2):
            number = int(values[0]) if values and values[0].isdigit() else None
            if len(values) != len(COLUMNS):
                bad.append((f"{path.name} line {line}", number))
                continue
            try:
                r = {c: _parse(c, v) for c, v in zip(COLUMNS, values, strict=True)}
            except ValueError:
                bad.append((f"{path.name} line {line}", number))
                continue
            if isinstance(r.get("row"), int) and r.get("key"):
                found[int(r["row"])] = r
            else:
                bad.append((f"{path.name} line {line}", number))
        # a line whose row a later line gives whole (its trial run again) is no longer missing
        skipped.extend(where for where, number in bad if number is None or number not in found)
    return [found[k] for k in sorted(found)]
