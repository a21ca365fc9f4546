"""Reading the results CSV files: ``results.csv`` of a run (:mod:`harness.cosim.master`) and the
regression references (:mod:`harness.studies.regress`), both in the fmi-cross-check layout: a header of
quoted names (``"time"``, ``"plant.base.position.x"``, ...), then one row of numbers per
recorded instant. The units and descriptions of the columns are in run.json's "columns"
(:func:`column_table`): results.csv keeps one header row, so that fmpy and pandas read it unchanged.

``fmpy.util.read_csv`` reads that layout too, but fails on a file that ends in a partial row
(a run killed while writing) and on a header without rows; this reader keeps the complete rows.
"""
from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
from numpy.lib import recfunctions


def read_csv(path) -> np.ndarray:
    """A results CSV as a structured array.

    Parameters
    ----------
    path : str or path-like
        A run's ``results.csv`` (or a regression reference in that layout).

    Returns
    -------
    ndarray, structured, shape (n_rows,)
        One float field per column, named exactly as in the header (``"time"`` in s,
        ``"plant.base.position.x"``, ...; the units are :func:`column_table`'s); a last row
        without its newline (a run stopped mid-write) is left out.

    Raises
    ------
    ValueError
        Naming the file, if it has no header or a malformed row.
    """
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


#: the unit shown for a column whose unit neither run.json nor a model description gives
UNIT_UNKNOWN = "unit unknown"


def column_table(run_dir, fmu_dir=None) -> dict:
    """The units and descriptions of a run folder's results.csv columns: run.json's "columns"
    (written by :func:`harness.cosim.master.column_table`), else (a run from before that table)
    the model descriptions of the FMUs run.json names.

    Parameters
    ----------
    run_dir : str or path-like
        The run's folder (with run.json).
    fmu_dir : str or path-like, optional
        Where to look for the FMUs run.json names, for a run without the table.

    Returns
    -------
    dict
        ``{column name: {"unit", "description", "causality"}}`` (variables
        "component.variable"; "time" in s); {} when neither source is there. Units as the
        model descriptions spell them ("" for a dimensionless or undeclared one).
    """
    run_dir = Path(run_dir)
    try:
        meta = json.loads((run_dir / "run.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        meta = {}
    if meta.get("columns"):
        return {c["name"]: {k: c.get(k, "") for k in ("unit", "description", "causality")} for c in meta["columns"]}
    table = {}
    if fmu_dir is None:
        return table
    from fmpy import read_model_description

    for comp, entry in meta.get("components", {}).items():
        path = Path(fmu_dir) / entry.get("fmu", "")
        if not path.is_file():
            continue
        try:
            md = read_model_description(str(path))
        except Exception:  # noqa: BLE001 - not an FMU: its columns stay without units
            continue
        for v in md.modelVariables:
            unit = v.unit or (v.declaredType.unit if v.declaredType else "") or ""
            table[f"{comp}.{v.name}"] = {"unit": unit, "description": v.description or "", "causality": v.causality}
    if table:
        table["time"] = {"unit": "s", "description": "simulated time", "causality": "independent"}
    return table
