"""Strict numeric CSV tables: read with errors that name file, line, column and cell; write atomically."""

from __future__ import annotations

import csv
import io
import math
import os
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from .atomic_io import write_text_atomic
from .errors import InputFileError


def number_in_cell(where: str, line: int, column: str, text: str) -> float:
    """The finite number in one CSV cell, or an InputFileError naming where, line, column and text."""
    text = text.strip()
    try:
        value = float(text)
    except ValueError:
        raise InputFileError(f"{where} line {line}, column {column}: {text!r} is not a number") from None
    if not math.isfinite(value):
        raise InputFileError(f"{where} line {line}, column {column}: {text!r} is not a finite number")
    return value


def read_numeric_csv(
    path: str | os.PathLike, what: str, required: Sequence[str], optional: Mapping[str, float] | None = None
) -> dict[str, np.ndarray]:
    """Columns `required` (and `optional`, with defaults) of a CSV file as float64 arrays.

    Extra columns are ignored. Errors: missing file, missing columns (all named), a cell that is
    not a finite number (file, line with the header as line 1, column, text), no data rows.
    """
    optional = dict(optional or {})
    path = Path(path)
    if not path.is_file():
        raise InputFileError(f"{what} file {path} does not exist" if not path.exists() else f"{what} {path} is not a file")
    try:
        with open(path, newline="", encoding="utf-8-sig") as handle:
            rows = [(number + 1, row) for number, row in enumerate(csv.reader(handle)) if any(cell.strip() for cell in row)]
    except (OSError, UnicodeDecodeError, csv.Error) as error:
        raise InputFileError(f"{what} file {path} cannot be read: {error}") from None
    if not rows:
        raise InputFileError(f"{what} file {path} is empty; expected a header with {', '.join(required)}")
    header = [name.strip() for name in rows[0][1]]
    missing = [name for name in required if name not in header]
    if missing:
        raise InputFileError(f"{what} file {path}: missing column(s) {', '.join(missing)}; found {', '.join(header)}")
    if len(rows) == 1:
        raise InputFileError(f"{what} file {path} has a header but no data rows")
    wanted = list(required) + [name for name in optional if name in header]
    columns: dict[str, list[float]] = {name: [] for name in wanted}
    for line, row in rows[1:]:
        if len(row) != len(header):
            raise InputFileError(f"{what} file {path} line {line}: {len(row)} cells, the header has {len(header)}")
        for name in wanted:
            columns[name].append(number_in_cell(f"{what} file {path}", line, name, row[header.index(name)]))
    result = {name: np.asarray(values) for name, values in columns.items()}
    n = len(rows) - 1
    for name, default in optional.items():
        result.setdefault(name, np.full(n, float(default)))
    return result


def write_numeric_csv(path: str | os.PathLike, columns: Mapping[str, np.ndarray]) -> None:
    """Write columns of equal length as CSV (repr precision), atomically."""
    names = list(columns)
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(names)
    for row in zip(*(np.asarray(columns[name]).ravel() for name in names)):
        writer.writerow([repr(float(value)) for value in row])
    write_text_atomic(path, buffer.getvalue())
