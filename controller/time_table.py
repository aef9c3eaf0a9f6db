"""A time-indexed numeric CSV table (trajectory waypoints, disturbance profiles): header line,
then rows of finite numbers, ``t`` strictly increasing; comments (#) and blank lines skipped.
Every problem is raised as the caller's error type with the file, the line and the column. Pure
reading: what the columns mean is the caller's.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np


def read_time_table(path: str | Path, what: str, header_rule: str, header_ok: Callable[[list[str]], bool],
                    error: type[ValueError], blank: float | None = None) -> tuple[list[str], np.ndarray]:
    """(header, rows (n, len(header))) of the CSV at ``path``.

    what: the file's name for messages ("trajectory file"); header_rule: what the header must be,
    said when it is not; blank: the value of an empty cell outside column t (None: not allowed).
    """
    where = f"{what} {path}"
    try:
        text = Path(path).read_bytes().decode("utf-8")
    except OSError as exc:
        raise error(f"cannot read {what} {path}: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise error(f"{where} is not a text CSV file ({header_rule})") from None
    lines = [(n, ln) for n, ln in enumerate(text.splitlines(), 1) if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise error(f"{where} is empty; it needs a header ({header_rule}) and at least two rows")
    cells = list(csv.reader(ln for _, ln in lines))
    header = [h.strip() for h in cells[0]]
    if not header_ok(header):
        raise error(f"{where} line {lines[0][0]}: the header must be {header_rule}; got {','.join(header)}")
    if len(lines) < 3:
        raise error(f"{where} needs at least two rows of {','.join(header)}, got {len(lines) - 1}")
    data = np.empty((len(lines) - 1, len(header)))
    it = header.index("t")
    for i, ((lineno, _), row) in enumerate(zip(lines[1:], cells[1:])):
        at = f"{where} line {lineno}"
        if len(row) != len(header):
            raise error(f"{at}: {len(row)} values, expected {len(header)} ({','.join(header)})")
        for j, (name, cell) in enumerate(zip(header, row)):
            if not cell.strip() and blank is not None and j != it:
                data[i, j] = blank
                continue
            try:
                data[i, j] = float(cell)
            except ValueError:
                raise error(f"{at}: column {name} is {cell.strip()!r}, not a number") from None
            if not math.isfinite(data[i, j]):
                raise error(f"{at}: column {name} is {cell.strip()}; every value must be finite")
        if i and data[i, it] <= data[i - 1, it]:
            raise error(f"{at}: t = {data[i, it]:g} after {data[i - 1, it]:g}; t must increase strictly")
    return header, data
