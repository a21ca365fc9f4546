"""``ssmm plot RUN_DIR [RUN_DIR ...] VARIABLE ...``: chosen columns of one or more runs overlaid,
one axis per variable against time, the unit on each axis (run.json's column table,
:func:`harness.results.read.column_table`), one line per run labelled with its folder's name.

A VARIABLE is a results.csv column name (``plant.base.velocity_world.x``) or a pattern in which
``*`` stands for any text (``plant.wheel[*].normal_force``: one axis per wheel); brackets are
literal. A name that no run has is refused in one line naming the close matches (exit 2).
"""
from __future__ import annotations

import difflib
import re
from pathlib import Path

from harness.results.read import UNIT_UNKNOWN, column_table, read_csv
from harness.scenarios import ScenarioError

#: the figure formats ``ssmm plot --format`` writes (matplotlib's backends for them ship with it)
FORMATS = ("png", "svg", "pdf")
#: figure width (in) and height of one axis (in), and the raster resolution (dpi) of a PNG
WIDTH, AXIS_HEIGHT, DPI = 8.0, 2.4, 150
#: close matches named when a variable is missing
N_MATCHES = 4


def load(run_dir, fmu_dir=None) -> dict:
    """One run folder: ``{"name", "csv", "data" (structured array), "columns" (column table)}``.
    ScenarioError if it has no results.csv."""
    run_dir = Path(run_dir)
    csv_path = run_dir / "results.csv"
    if not csv_path.is_file():
        raise ScenarioError(f"{run_dir}: no results.csv in this folder (give a folder written by 'ssmm run')")
    return {"name": run_dir.resolve().name, "csv": csv_path, "data": read_csv(csv_path),
            "columns": column_table(run_dir, fmu_dir)}


def _matches(pattern, names) -> list:
    """The names ``pattern`` selects: itself, or with ``*`` as any text, in the file's order."""
    if "*" not in pattern:
        return [pattern] if pattern in names else []
    rx = re.compile(re.escape(pattern).replace(r"\*", ".*") + r"\Z")
    return [n for n in names if rx.match(n)]


def select(runs, variables) -> list:
    """The columns to draw, in order, each once: every variable (or pattern) resolved in each run.
    ScenarioError (one line, with the close matches) for a variable that a run does not have."""
    chosen = []
    for var in variables:
        for run in runs:
            names = list(run["data"].dtype.names)
            found = _matches(var, names)
            if not found:
                close = difflib.get_close_matches(var, names, n=N_MATCHES, cutoff=0.5)
                hint = f"; close matches: {', '.join(close)}" if close else "; 'ssmm plot RUN_DIR' lists them"
                raise ScenarioError(f"{run['csv']}:1: no column {var!r}{hint}")
            chosen += [n for n in found if n not in chosen]
    return [c for c in chosen if c != "time"]


def unit_of(runs, column) -> str:
    """The unit of ``column`` as the runs' column tables give it ("1" for dimensionless;
    UNIT_UNKNOWN where none says); differing units are all named."""
    units = []
    for run in runs:
        entry = run["columns"].get(column)
        unit = UNIT_UNKNOWN if entry is None else (entry["unit"] or "1")
        if unit not in units:
            units.append(unit)
    known = [u for u in units if u != UNIT_UNKNOWN]
    return " | ".join(known) if known else UNIT_UNKNOWN


def figure(runs, columns):
    """A matplotlib figure: one axis per column against time (s), one line per run."""
    from harness.results.plots import _plt

    plt = _plt()
    fig, axes = plt.subplots(len(columns), 1, sharex=True, squeeze=False,
                             figsize=(WIDTH, 1.0 + AXIS_HEIGHT * len(columns)))
    for ax, column in zip(axes[:, 0], columns):
        for run in runs:
            if column in run["data"].dtype.names:
                ax.plot(run["data"]["time"], run["data"][column], lw=1, label=run["name"])
        ax.set_ylabel(f"{column}\n({unit_of(runs, column)})", fontsize=8)
        ax.grid(True, alpha=0.3)
    axes[0, 0].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0)  # off the data
    axes[-1, 0].set_xlabel("time (s)")
    fig.tight_layout()
    return fig


def list_columns(run) -> str:
    """The columns of a run with their units, one a line (``ssmm plot RUN_DIR`` without variables)."""
    lines = []
    for name in run["data"].dtype.names:
        entry = run["columns"].get(name)
        unit = UNIT_UNKNOWN if entry is None else (entry["unit"] or "1")
        lines.append(f"{name}  [{unit}]" + (f"  {entry['description']}" if entry and entry["description"] else ""))
    return "\n".join(lines)


def split_arguments(items) -> tuple:
    """``(run folders, variables)`` of ``ssmm plot``'s positional arguments: the leading items
    that are folders, then the variables."""
    k = 0
    while k < len(items) and Path(items[k]).is_dir():
        k += 1
    if k == 0:
        raise ScenarioError(f"{items[0] if items else 'RUN_DIR'}: no such folder (give run folders first, "
                            "then the variables)")
    return items[:k], items[k:]


def plot(run_dirs, variables, out=None, fmt=None, fmu_dir=None) -> Path:
    """Write the figure of chosen variables of one or more runs, overlaid, with their units on
    the axes (``ssmm plot``).

    Parameters
    ----------
    run_dirs : list of str or path-like
        The runs' folders (each with results.csv and run.json).
    variables : list of str
        Column names (``"plant.base.velocity.x"``), or patterns with ``*`` as any text.
    out : str or path-like, optional
        The figure's file (default: ``plot.<fmt>`` in the current folder).
    fmt : str, optional
        One of :data:`FORMATS` (default: out's suffix, else png).
    fmu_dir : str or path-like, optional
        Where to find the FMUs for the units of a run without run.json's column table.

    Returns
    -------
    Path
        The file written.

    Raises
    ------
    ScenarioError
        An unknown format or a variable a run does not have (one line, with close matches).
    """
    if fmt is None:
        fmt = Path(out).suffix.lstrip(".").lower() if out and Path(out).suffix else "png"
    if fmt not in FORMATS:
        raise ScenarioError(f"--format {fmt}: not one of {', '.join(FORMATS)}")
    runs = [load(d, fmu_dir) for d in run_dirs]
    columns = select(runs, variables)
    if not columns:
        raise ScenarioError("no variable to plot besides time")
    out = Path(out) if out else Path(f"plot.{fmt}")
    out.parent.mkdir(parents=True, exist_ok=True)
    fig = figure(runs, columns)
    fig.savefig(out, format=fmt, dpi=DPI)
    from harness.results.plots import _plt

    _plt().close(fig)
    return out
