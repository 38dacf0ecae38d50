"""A table of runs (a study's ``study.csv``, a sweep's ``runs.csv``) written also as Parquet or MATLAB ``.mat``.

The CSV stays the record; :func:`table_formats` writes the same columns beside it: Parquet through pyarrow (the
``records`` extra; numbers as numbers, blanks as nulls), ``.mat`` through scipy (one variable per column, a
column of numbers as a vector with NaN for a blank, any other column as a cell array of text). A run's own
trajectory has its formats in :meth:`bilateral.sim.result.Result.save`.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from bilateral._files import atomic_path
from bilateral.sim.result import FORMATS, require_pyarrow
from bilateral.sim.result import check_formats as _check

#: the formats a table of runs can also be written in (MCAP is a run's recording, not a table's)
TABLE_FORMATS = ("parquet", "mat")


def check_formats(formats, tables: bool = False) -> tuple:
    """:func:`bilateral.sim.result.check_formats` for a run's trajectory or (``tables``) a table of runs."""
    return _check(formats, TABLE_FORMATS if tables else FORMATS, "table of runs" if tables else "run")


def _column(values: list):
    nums = []
    for v in values:
        if v == "":
            nums.append(np.nan)
            continue
        try:
            nums.append(float(v))
        except ValueError:
            return np.array(values, dtype=object)
    return np.array(nums, dtype=float)


def table_formats(table: Path, formats) -> list[Path]:
    """Write the CSV ``table`` also in each of ``formats`` beside it (same stem); returns the paths written."""
    table = Path(table)
    paths = []
    if "parquet" in formats:
        require_pyarrow()
        import pyarrow.csv as pacsv
        import pyarrow.parquet as pq
        path = table.with_suffix(".parquet")
        with atomic_path(path) as tmp:
            pq.write_table(pacsv.read_csv(table), tmp)
        paths.append(path)
    if "mat" in formats:
        from scipy.io import savemat
        with open(table, newline="") as fh:
            rows = list(csv.reader(fh))
        header, body = rows[0], rows[1:]
        data = {name: _column([r[i] if i < len(r) else "" for r in body]) for i, name in enumerate(header)}
        path = table.with_suffix(".mat")
        with atomic_path(path) as tmp:
            savemat(tmp, {**data, "columns": np.array(header, dtype=object)}, do_compression=True, oned_as="column")
        paths.append(path)
    return paths


__all__ = ["check_formats", "table_formats", "TABLE_FORMATS"]
