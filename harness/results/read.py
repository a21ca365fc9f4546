"""Reading the results CSV files: ``results.csv`` of a run (:mod:`harness.cosim.master`) and the
regression references (:mod:`harness.studies.regress`), both in the fmi-cross-check layout: a header of
quoted names (``"time"``, ``"plant.base.position.x"``, ...), then one row of numbers per
recorded instant.

``fmpy.util.read_csv`` reads that layout too, but fails on a file that ends in a partial row
(a run killed while writing) and on a header without rows; this reader keeps the complete rows.
"""
from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
from numpy.lib import recfunctions


def read_csv(path) -> np.ndarray:
    """A results CSV as a structured array, one float field per column named exactly as in the
    header; a last row without its newline (a run stopped mid-write) is left out. ValueError naming the
    file if it has no header or a malformed row."""
    path = Path(path)
    with open(path, newline="", encoding="utf-8") as fh:
        names = next(csv.reader(fh), None)
        text = fh.read()
    if not names:
        raise ValueError(f"{path}: no header row")
    lines = text.splitlines()
    if lines and not text.endswith("\n"):
        lines.pop()  # the row being written when the run stopped (rows end in a newline)
    dtype = np.dtype([(name, float) for name in names])
    try:
        rows = np.loadtxt(lines, delimiter=",", ndmin=2) if lines else np.empty((0, len(names)))
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None
    if rows.shape[1] != len(names):
        raise ValueError(f"{path}: {rows.shape[1]} values a row for {len(names)} columns")
    return recfunctions.unstructured_to_structured(rows, dtype)
