"""Parameter studies: a grid of FMU parameter values, one three-FMU run per point, on Dask.

    sweep("straight", {"plant.contact.mu": [0.6, 0.7, 0.8], "load_mass": [0, 400]}, "results/mu")

runs the 6 points of the grid (``itertools.product``) into ``results/mu/<index>/`` and writes
``results/mu/sweep.csv`` (one row per point, as the points finish). A parameter name is
``component.variable``: split on the first dot into the component (``plant``, ``pid``,
``drivetrain``) and the FMU variable (``plant.contact.mu``, ``pid.dead_time``,
``plant.wheel.friction``); the special name ``load_mass`` sets the scenario's load, and thus both
the plant's and the PID's.

The points run on a Dask cluster: a ``LocalCluster`` of ``n_workers`` single-threaded worker
*processes* (the FMUs run in-process in pythonfmu and must not share a process concurrently),
created and closed by :func:`sweep`, or any running Dask scheduler given by address (its workers
must then see ``fmu_dir`` and ``out_dir`` at the same paths).

A worker process that ran the FMUs can crash in the interpreter's teardown (pythonfmu 0.7, see
``harness.cli.main``). A point's result is returned before its worker ever exits, and a worker
that ran a point leaves with ``os._exit`` at interpreter exit (:func:`harness.master.exit_without_teardown`),
so closing the cluster neither hangs nor reports dead workers.
"""
from __future__ import annotations

import atexit
import csv
import itertools
import math
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from .experiment import DEFAULT_FMU_DIR
from .master import exit_without_teardown

COMPONENTS = ("plant", "pid", "drivetrain")
#: parameter names without a component that set a Scenario field instead
SCENARIO_FIELDS = ("load_mass",)
WINDOW = 0.2  # the last fraction of the run that the mean metrics average over


# --- parameters and the grid -------------------------------------------------------------------

def parse_name(name: str) -> tuple[str | None, str]:
    """``"plant.contact.mu"`` -> ``("plant", "contact.mu")``; ``"load_mass"`` -> ``(None, "load_mass")``."""
    if name in SCENARIO_FIELDS:
        return None, name
    component, dot, variable = name.partition(".")
    if not dot or not variable or component not in COMPONENTS:
        raise ValueError(f"sweep parameter {name!r}: expected component.variable with component one of "
                         f"{', '.join(COMPONENTS)} (e.g. plant.contact.mu), or one of {', '.join(SCENARIO_FIELDS)}")
    return component, variable


def grid(parameters: dict) -> list[dict]:
    """Every combination of the parameter values (``itertools.product``, first name slowest)."""
    names = list(parameters)
    for name in names:
        parse_name(name)
        values = parameters[name]
        if isinstance(values, (str, bytes)) or not hasattr(values, "__iter__"):
            raise ValueError(f"sweep parameter {name!r}: expected a list of values, got {values!r}")
        if len(list(values)) == 0:
            raise ValueError(f"sweep parameter {name!r}: no values")
    return [dict(zip(names, combo)) for combo in itertools.product(*(list(parameters[n]) for n in names))]


def apply_point(scenario, point: dict):
    """Set the values of one grid point on a loaded scenario (in place); returns the scenario."""
    for name, value in point.items():
        component, variable = parse_name(name)
        if component is None:
            setattr(scenario, variable, float(value))
        else:
            getattr(scenario, component)[variable] = value
    return scenario


def parse_values(text: str) -> list:
    """``"0.6,0.7,0.8"`` -> ``[0.6, 0.7, 0.8]`` (numbers as float, true/false as bool, else str)."""
    out = []
    for item in text.split(","):
        item = item.strip()
        if not item:
            continue
        if item.lower() in ("true", "false"):
            out.append(item.lower() == "true")
            continue
        try:
            out.append(float(item))
        except ValueError:
            out.append(item)
    return out


def parse_set(text: str) -> tuple[str, list]:
    """A ``--set NAME=V1,V2,...`` argument -> ``(NAME, [V1, V2, ...])``."""
    name, eq, values = text.partition("=")
    name = name.strip()
    if not eq or not name:
        raise ValueError(f"--set {text!r}: expected NAME=VALUE[,VALUE...], e.g. plant.contact.mu=0.6,0.8")
    parse_name(name)
    vals = parse_values(values)
    if not vals:
        raise ValueError(f"--set {text!r}: no values")
    return name, vals


# --- metrics -------------------------------------------------------------------------------------

def _window(data):
    t = data["time"]
    return t >= t[-1] - WINDOW * (t[-1] - t[0])


def final_x(data) -> float:
    """Final base position x (m)."""
    return float(data["plant.base.position.x"][-1])


def mean_vx(data) -> float:
    """Mean base velocity x in the world frame over the last 20 % of the run (m/s)."""
    return float(np.mean(data["plant.base.velocity_world.x"][_window(data)]))


def mean_abs_yaw_rate(data) -> float:
    """Mean |yaw rate| (world omega z) over the last 20 % of the run (deg/s)."""
    return float(np.degrees(np.mean(np.abs(data["plant.base.omega_world.z"][_window(data)]))))


def mean_normal_force(data) -> float:
    """Mean total contact normal force over the run (N)."""
    return float(np.mean(data["plant.contact.total_normal_force"]))


#: metric name -> function of the results.csv structured array (harness.regress.read_csv)
DEFAULT_METRICS = {"final_x": final_x, "mean_vx": mean_vx, "mean_abs_yaw_rate_deg_s": mean_abs_yaw_rate,
                   "mean_normal_force": mean_normal_force}


# --- one point (runs on a worker) ---------------------------------------------------------------

_EXIT_HOOKED = False


def _hook_exit():
    global _EXIT_HOOKED
    if not _EXIT_HOOKED:
        # registered after distributed's own handlers, so it runs first (atexit is LIFO): the
        # worker has closed by then, the process only has its teardown left
        atexit.register(exit_without_teardown)
        _EXIT_HOOKED = True


def run_point(index, point, scenario_path, out_dir, fmu_dir, metrics=None, duration=None,
              in_worker=True) -> dict:
    """Run one grid point into ``out_dir/<index>``; never raises: a failure is the ``error`` entry."""
    from .experiment import run_scenario
    from .regress import read_csv
    from .scenario import load_scenario

    metrics = DEFAULT_METRICS if metrics is None else metrics
    run_dir = Path(out_dir) / str(index)
    row = {"index": index, **point, **{m: math.nan for m in metrics},
           "wall_time": math.nan, "run_dir": str(run_dir), "error": ""}
    t0 = time.perf_counter()
    try:
        scenario = load_scenario(scenario_path)
        if duration is not None:
            scenario.duration = float(duration)
        apply_point(scenario, point)
        if in_worker:
            _hook_exit()  # before the FMUs load: from now on this process must not tear down
        run_scenario(scenario, run_dir, fmu_dir, progress=False)
        data = read_csv(run_dir / "results.csv")
        for name, fn in metrics.items():
            row[name] = float(fn(data))
    except Exception as exc:  # noqa: BLE001 - a failing point is a row of the sweep, not its end
        row["error"] = f"{type(exc).__name__}: {exc}"
    row["wall_time"] = time.perf_counter() - t0
    return row


# --- the sweep (client side) ---------------------------------------------------------------------

def _fmt(value):
    return f"{value:.4g}" if isinstance(value, float) else str(value)


def _summary(row, names, metric_names):
    params = ", ".join(f"{n}={_fmt(row[n])}" for n in names)
    if row["error"]:
        return f"{params} -> ERROR {row['error']}"
    return f"{params} -> " + ", ".join(f"{m}={_fmt(row[m])}" for m in metric_names)


def _close(client, cluster, timeout=20):
    """Close the client and the cluster we made; never hang for long, never raise."""
    for thing in (client, cluster):
        if thing is None:
            continue
        try:
            thing.close(timeout=timeout)
        except Exception as exc:  # noqa: BLE001 - the results are written; shutdown is best effort
            print(f"sweep: closing {type(thing).__name__}: {type(exc).__name__}: {exc}", file=sys.stderr)


def sweep(scenario_name, parameters: dict, out_dir, fmu_dir=DEFAULT_FMU_DIR, scheduler=None, n_workers=2,
          metrics=None, duration=None, progress=True) -> list[dict]:
    """Run the full grid of ``parameters`` (name -> list of values) of a scenario on Dask.

    scenario_name: a shipped scenario name or a .toml file. metrics: name -> function of the
    results.csv array (default :data:`DEFAULT_METRICS`). duration: override of the scenario's
    duration (s). scheduler: a Dask scheduler address (else a LocalCluster of ``n_workers``
    processes, one thread each). Returns one dict per point in grid order: ``index``, the
    parameter values, the metrics (NaN on failure), ``wall_time`` (s, on the worker), ``run_dir``
    and ``error`` ("" if the point ran). ``out_dir/sweep.csv`` gets a row per point as it finishes.
    """
    from distributed import Client, LocalCluster, as_completed

    from .scenario import find_scenario

    points = grid(parameters)
    names = list(parameters)
    metrics = DEFAULT_METRICS if metrics is None else dict(metrics)
    metric_names = list(metrics)
    scenario_path = str(find_scenario(scenario_name).resolve())  # a ScenarioError here, not on a worker
    out_dir = Path(out_dir).resolve()
    out_dir.mkdir(parents=True, exist_ok=True)
    fmu_dir = str(Path(fmu_dir).resolve())
    columns = ["index", *names, *metric_names, "wall_time", "run_dir", "error"]
    n = len(points)
    say = (lambda msg: print(msg, flush=True)) if progress else (lambda msg: None)

    cluster = client = None
    results = {}
    try:
        if scheduler:
            client = Client(scheduler)
        else:
            with warnings.catch_warnings():  # the scheduler's HTTP port falls back to a free one
                warnings.filterwarnings("ignore", message="Port .* is already in use")
                cluster = LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True,
                                       dashboard_address=None)
            client = Client(cluster)
        say(f"sweep {Path(scenario_path).stem}: {n} points on {client.scheduler.address}")
        futures = client.map(run_point, range(n), points, scenario_path=scenario_path, out_dir=str(out_dir),
                             fmu_dir=fmu_dir, metrics=metrics, duration=duration, pure=False)
        index_of = {f.key: i for i, f in enumerate(futures)}
        with open(out_dir / "sweep.csv", "w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=columns, extrasaction="ignore")
            writer.writeheader()
            fh.flush()
            for future in as_completed(futures):
                i = index_of[future.key]
                try:
                    row = future.result()
                except Exception as exc:  # noqa: BLE001 - e.g. KilledWorker: the worker died
                    row = {"index": i, **points[i], **{m: math.nan for m in metric_names},
                           "wall_time": math.nan, "run_dir": str(out_dir / str(i)),
                           "error": f"{type(exc).__name__}: {exc}"}
                results[i] = row
                writer.writerow(row)
                fh.flush()
                say(f"{len(results)}/{n} done: {_summary(row, names, metric_names)}")
                future.release()
    finally:
        _close(client, cluster)
    return [results[i] for i in range(n)]


def read_sweep(path) -> list[dict]:
    """``sweep.csv`` back as a list of dicts (numbers as float, ``error`` and ``run_dir`` as str)."""
    rows = []
    with open(path, newline="") as fh:
        for raw in csv.DictReader(fh):
            row = {}
            for key, value in raw.items():
                if key in ("run_dir", "error"):
                    row[key] = value
                    continue
                if key == "index":
                    row[key] = int(value)
                    continue
                try:
                    row[key] = float(value) if value != "" else math.nan
                except ValueError:
                    row[key] = value
            rows.append(row)
    return rows
