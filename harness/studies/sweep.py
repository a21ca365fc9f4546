"""Parameter studies: a grid of FMU parameter values, one three-FMU run per point, on Dask.

    sweep("straight", {"plant.contact.mu": [0.6, 0.7, 0.8], "load_mass": [0, 400]}, "results/mu")

runs the 6 points of the grid (``itertools.product``) and writes ``results/mu/<index>/`` (the
run's results.csv, run.json, scenario.toml and ``point.json``) and ``results/mu/sweep.csv`` (one
row per point, in grid order). A parameter name is ``component.variable``: split on the first dot
into the component (``plant``, ``pid``, ``drivetrain``) and the FMU parameter (``plant.contact.mu``,
``pid.dead_time``, ``plant.wheel.friction``); the special name ``load_mass`` sets the scenario's
load, and thus both the plant's and the PID's; ``terrain.iso8608`` the class (A-H, or Gd(n0) in
m³) of a scenario's generated road (its ``[terrain] iso8608`` and the keys with it) and
``joystick.accelerator`` its constant accelerator (0..1): :data:`SCENARIO_KEYS`. Values may carry
units (``pid.dead_time=500 ms``).

Every point is checked (:func:`check_grid`, the checks of :mod:`harness.scenarios`) before a Dask
cluster starts. The points run on a ``LocalCluster`` of ``n_workers`` single-threaded worker
*processes* (the FMUs run in-process in pythonfmu and must not share a process concurrently),
created and closed by :func:`sweep`, or on any running Dask scheduler given by address. The
workers need no shared disk: the client sends them the FMUs and the checked scenario, each point
runs in a temporary folder of its worker, and the worker returns the run's files with its
metrics; the client writes them into ``out_dir``, a local folder or any fsspec URL.

Finished points are kept: ``<index>/point.json`` is written last, once a point's files are all
in, with a key of the scenario text, the duration and the point's values. Running the same sweep
again (after Ctrl-C, a crash, or a point whose worker died for good) reuses every finished point
and runs the others; a worker killed mid-run is replaced by Dask, which runs its point again.
"""
from __future__ import annotations

import atexit
import contextlib
import copy
import csv
import hashlib
import io
import itertools
import json
import logging
import math
import os
import shutil
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

from harness.cosim.experiment import DEFAULT_FMU_DIR
from harness.scenarios import (COMPONENTS, ScenarioError, check_scenario, joint_pid, load_scenario, parameter,
                               set_value)
from harness.cosim.system import ssmm_system

#: parameter names without a component that set a Scenario field instead
SCENARIO_FIELDS = ("load_mass",)
WINDOW = 0.2  # the last fraction of the run that the "_last20pct" metrics average over
RUN_FILES = ("results.csv", "run.json", "scenario.toml", "heightfield.npy")  # what a point sends back (a grid's, if any)
MARKER = "point.json"


# --- parameters and the grid -------------------------------------------------------------------

def _set_iso8608(scenario, value, where):
    """The ISO 8608 class (a letter, or Gd(n0) in m³) of the scenario's generated road."""
    from ssmm_core.engine.heightfield import iso8608_level

    spec = scenario.terrain_heightfield
    if not spec or "iso8608" not in spec:
        raise ScenarioError(f"{where}: the scenario has no ISO 8608 road ([terrain] iso8608 = CLASS, length, "
                            "width, cell) whose class to set")
    try:
        iso8608_level(value)
    except ValueError as exc:
        raise ScenarioError(f"{where}: {exc}") from None
    scenario.terrain_heightfield = {**spec, "iso8608": value}
    _set_text(scenario, "iso8608", json.dumps(value))


def _set_accelerator(scenario, value, where):
    """The scenario's accelerator, constant (0..1)."""
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ScenarioError(f"{where}: the accelerator is a number in [0, 1], got {value!r}") from None
    if not 0.0 <= value <= 1.0:
        raise ScenarioError(f"{where}: the accelerator must be within [0, 1], got {value:g}")
    scenario.joystick = {**scenario.joystick, "accelerator": (np.array([0.0]), np.array([value]))}
    _set_text(scenario, "accelerator", repr(value))


def _set_text(scenario, key, toml_value):
    """The scenario's text with its one ``key = ...`` line set to ``toml_value``, so that the
    point's scenario.toml is the point (``ssmm rerun`` runs it again); unchanged if the text has
    no such line or several."""
    import re

    pattern = re.compile(rf"^(\s*{key}\s*=\s*)[^#\n]*", re.M)
    if len(pattern.findall(scenario.text)) == 1:
        scenario.text = pattern.sub(lambda m: m.group(1) + toml_value + " ", scenario.text)


#: scenario keys (not FMU parameters) a sweep may set: name -> setter(scenario, value, where)
SCENARIO_KEYS = {"terrain.iso8608": _set_iso8608, "joystick.accelerator": _set_accelerator}


def parse_name(name: str) -> tuple[str | None, str]:
    """``"plant.contact.mu"`` -> ``("plant", "contact.mu")``; ``"load_mass"`` -> ``(None, "load_mass")``.
    ScenarioError if the name is not a parameter of :data:`harness.scenarios.PARAMETERS`."""
    if name in SCENARIO_FIELDS or name in SCENARIO_KEYS:
        return None, name
    component, dot, variable = name.partition(".")
    if not dot or not variable or not (component in COMPONENTS or joint_pid(component)):
        raise ScenarioError(f"--set {name}: expected component.variable with component one of "
                            f"{', '.join(COMPONENTS)} (e.g. plant.contact.mu), or one of "
                            f"{', '.join([*SCENARIO_FIELDS, *SCENARIO_KEYS])}")
    try:
        parameter(component, variable)
    except ValueError as exc:
        raise ScenarioError(f"--set {name}: {exc}") from None
    return component, variable


def grid(parameters: dict) -> list[dict]:
    """Every combination of the parameter values (``itertools.product``, first name slowest)."""
    names = list(parameters)
    for name in names:
        parse_name(name)
        values = parameters[name]
        if isinstance(values, (str, bytes)) or not hasattr(values, "__iter__"):
            raise ScenarioError(f"--set {name}: expected a list of values, got {values!r}")
        if len(list(values)) == 0:
            raise ScenarioError(f"--set {name}: no values")
    return [dict(zip(names, combo)) for combo in itertools.product(*(list(parameters[n]) for n in names))]


def apply_point(scenario, point: dict):
    """Check and set the values of one grid point on a loaded scenario (in place); returns the
    scenario. ScenarioError names the ``--set`` value."""
    for name, value in point.items():
        parse_name(name)
        if name in SCENARIO_KEYS:
            SCENARIO_KEYS[name](scenario, value, f"--set {name}={value}")
        else:
            set_value(scenario, name, value, f"--set {name}={value}")
    return scenario


def check_grid(scenario_name, parameters: dict, duration=None, machine=None) -> list:
    """The scenario of every grid point on ``machine`` (None: the default), each value and each
    point's combination checked (:func:`harness.scenarios.check_scenario`); ScenarioError before anything runs. A
    ``plant.terrain_file`` travels as its text (``plant.terrain``): a worker may not see the
    client's files (``plant.parameter_file`` must exist on the workers at the same path)."""
    base = load_scenario(scenario_name, machine)
    if duration is not None:
        set_value(base, "duration", duration, f"--duration {duration}")
    if base.plant.get("terrain_file"):
        base.plant.setdefault("terrain", Path(base.plant.pop("terrain_file")).read_text(encoding="utf-8"))
    scenarios = []
    for point in grid(parameters):
        scenario = apply_point(copy.deepcopy(base), point)
        check_scenario(scenario)
        scenarios.append(scenario)
    return scenarios


def parse_values(text: str) -> list:
    """``"0.6,0.7,0.8"`` -> ``[0.6, 0.7, 0.8]`` (numbers as float, true/false as bool, else str:
    ``"500 ms"`` stays a string, read with its unit when the point is checked)."""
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
        raise ScenarioError(f"--set {text!r}: expected NAME=VALUE[,VALUE...], e.g. plant.contact.mu=0.6,0.8")
    parse_name(name)
    vals = parse_values(values)
    if not vals:
        raise ScenarioError(f"--set {text!r}: no values")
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
    """Mean absolute yaw rate (world omega z) over the last 20 % of the run (deg/s)."""
    return float(np.degrees(np.mean(np.abs(data["plant.base.omega_world.z"][_window(data)]))))


def mean_normal_force(data) -> float:
    """Mean total contact normal force over the run (N)."""
    return float(np.mean(data["plant.contact.total_normal_force"]))


#: metric name (sweep.csv's column: what it averages over, its unit if not SI) -> function of the
#: results.csv structured array (harness.studies.regress.read_csv); "last20pct": the last WINDOW of the run
DEFAULT_METRICS = {"final_x": final_x, "mean_vx_last20pct": mean_vx,
                   "mean_abs_yaw_rate_last20pct_deg_s": mean_abs_yaw_rate, "mean_normal_force": mean_normal_force}


# --- one point (runs on a worker) ---------------------------------------------------------------

_FMU_FOLDERS = {}  # digest of the FMUs sent -> their folder on this worker


def _fmu_folder(fmus) -> Path:
    """A folder with the FMUs: ``fmus`` itself (a path), or ``{file name: bytes}`` as the
    client sent them, written once per worker process."""
    if not isinstance(fmus, dict):
        return Path(fmus)
    digest = hashlib.sha256(b"".join(fmus[name] for name in sorted(fmus))).hexdigest()[:16]
    if digest not in _FMU_FOLDERS:
        folder = Path(tempfile.mkdtemp(prefix=f"ssmm_fmus_{digest}_"))
        for name, data in fmus.items():
            (folder / name).write_bytes(data)
        atexit.register(shutil.rmtree, folder, True)  # when the worker process ends
        _FMU_FOLDERS[digest] = folder
    return _FMU_FOLDERS[digest]


def run_point(index, scenario, fmus, metrics=None, machine=None) -> dict:
    """Run one checked grid point (``scenario``, from :func:`check_grid`) on ``machine`` (a
    shipped name or a machine file's path; None: the default) in a temporary folder; return
    ``{"row": metrics row, "files": {name: bytes}}`` (the run's files). Never raises: a failure
    is the row's ``error`` entry. fmus: an FMU folder or ``{file name: bytes}`` (built for that
    machine)."""
    from harness.cosim.experiment import run_scenario
    from harness.studies.regress import read_csv

    metrics = DEFAULT_METRICS if metrics is None else metrics
    row = {"index": index, **{m: math.nan for m in metrics}, "wall_time": math.nan, "error": ""}
    files = {}
    t0 = time.perf_counter()
    run_dir = Path(tempfile.mkdtemp(prefix=f"ssmm_point{index}_"))
    try:
        run_scenario(scenario, run_dir, _fmu_folder(fmus), progress=False, machine=machine)
        data = read_csv(run_dir / "results.csv")
        for name, fn in metrics.items():
            row[name] = float(fn(data))
    except Exception as exc:  # noqa: BLE001 - a failing point is a row of the sweep, not its end
        row["error"] = f"{type(exc).__name__}: {exc}"
    finally:
        files = {name: (run_dir / name).read_bytes() for name in RUN_FILES if (run_dir / name).exists()}
        shutil.rmtree(run_dir, ignore_errors=True)
    row["wall_time"] = time.perf_counter() - t0
    return {"row": row, "files": files}


# --- where the results go (a folder or an fsspec URL) --------------------------------------------

def join(out, *parts) -> str:
    """``out`` (a folder or URL) joined with ``parts`` by "/"."""
    return "/".join([str(out).rstrip("/"), *map(str, parts)])


def _storage(out_dir):
    """(fsspec filesystem, root) of a folder or URL; a local folder as its absolute path."""
    from fsspec.core import url_to_fs

    out = str(out_dir)
    if "://" not in out:
        out = str(Path(out).resolve())
    fs, _ = url_to_fs(out)
    return fs, out


def _point_key(scenario, point, metric_names, machine=None) -> str:
    """What a finished point must match to be reused: the scenario text, duration, values, the
    metrics asked for and the machine (None, the default, keeps the keys of earlier sweeps)."""
    fields = [scenario.text, scenario.duration, sorted((k, repr(v)) for k, v in point.items()), list(metric_names)]
    text = json.dumps(fields if machine is None else [*fields, machine])
    return hashlib.sha256(text.encode()).hexdigest()


def _finished(fs, root, index, key):
    """The row of a finished point with this key, or None."""
    marker = join(root, index, MARKER)
    try:
        if fs.exists(marker):
            stored = json.loads(fs.cat_file(marker))
            if stored.get("key") == key and not stored["row"].get("error"):
                return stored["row"]
    except (OSError, ValueError, KeyError):
        pass  # unreadable: run the point again
    return None


def _store(fs, root, index, result, key):
    """Write a point's files, then its marker (last: a point is finished once that is in)."""
    folder = join(root, index)
    fs.makedirs(folder, exist_ok=True)
    for name, data in result["files"].items():
        fs.pipe_file(join(folder, name), data)
    if not result["row"]["error"]:
        fs.pipe_file(join(folder, MARKER), json.dumps({"key": key, "row": result["row"]}, indent=1).encode())


def _write_table(fs, root, rows, columns):
    """sweep.csv: the rows so far, in grid order."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=columns, extrasaction="ignore")
    writer.writeheader()
    writer.writerows(rows[i] for i in sorted(rows))
    fs.pipe_file(join(root, "sweep.csv"), buf.getvalue().encode())


# --- the sweep (client side) ---------------------------------------------------------------------

def _fmt(value):
    return f"{value:.4g}" if isinstance(value, float) else str(value)


def _summary(row, names, metric_names):
    params = ", ".join(f"{n}={_fmt(row[n])}" for n in names)
    if row["error"]:
        return f"{params} -> ERROR {row['error']}"
    return f"{params} -> " + ", ".join(f"{m}={_fmt(row[m])}" for m in metric_names)


def _close(client, cluster, timeout=20, quiet=False):
    """Close the client and the cluster we made; never hang for long, never raise. ``quiet``
    (after Ctrl-C): without Dask's log of the tasks it cancels and the workers it stops."""
    import contextlib
    import logging

    with contextlib.ExitStack() as stack:
        if quiet:
            for name in ("distributed", "tornado", "asyncio"):
                logger = logging.getLogger(name)
                stack.callback(logger.setLevel, logger.level)
                logger.setLevel(logging.CRITICAL + 1)
            stack.enter_context(warnings.catch_warnings())
            warnings.simplefilter("ignore")
        for thing in (client, cluster):
            if thing is None:
                continue
            try:
                thing.close(timeout=timeout)
            except Exception as exc:  # noqa: BLE001 - the results are written; shutdown is best effort
                if not quiet:
                    print(f"sweep: closing {type(thing).__name__}: {type(exc).__name__}: {exc}", file=sys.stderr)


def stale_points(fs, root, keys) -> list[str]:
    """Point folders under ``root`` that are not points of this grid: an index beyond it, or a
    finished point of other values or another scenario (left by an earlier, other sweep)."""
    try:
        names = [Path(p.rstrip("/")).name for p in fs.ls(root, detail=False)]
    except (OSError, FileNotFoundError):
        return []
    stale = []
    for name in sorted((n for n in names if n.isdigit()), key=int):
        index = int(name)
        if index >= len(keys):
            stale.append(name)
            continue
        marker = join(root, name, MARKER)
        try:
            if fs.exists(marker) and json.loads(fs.cat_file(marker)).get("key") != keys[index]:
                stale.append(name)
        except (OSError, ValueError):
            pass
    return stale


def _set_aside(fs, root, stale, clean, say):
    """Report the stale point folders; with ``clean``, move them to ``root/stale/`` first."""
    if not stale:
        return
    if not clean:
        say(f"sweep: {len(stale)} point folder(s) in {root} are not points of this grid ({', '.join(stale)}; "
            "from an earlier sweep): --clean moves them to stale/")
        return
    for name in stale:
        target = join(root, "stale", name)
        if fs.exists(target):
            fs.rm(target, recursive=True)
        fs.mv(join(root, name), target, recursive=True)
    say(f"sweep: moved {len(stale)} point folder(s) not in this grid to {join(root, 'stale')}")


@contextlib.contextmanager
def _worker_start_environment():
    """What the LocalCluster's processes inherit while they start: SIGINT ignored (a terminal's
    Ctrl-C goes to the whole process group; the client stops the sweep and closes the cluster,
    and a worker interrupted on its own would print tracebacks; CPython keeps an inherited
    SIG_IGN), and sys.path without the FMUs' resources folders (pythonfmu puts an FMU's first on
    a Python host's sys.path, where its ssmm_core copy would shadow the installed one)."""
    import signal
    import threading

    saved_path = list(sys.path)
    sys.path[:] = [p for p in saved_path if not os.path.isfile(os.path.join(p, "slavemodule.txt"))]
    main = threading.current_thread() is threading.main_thread()
    saved_handler = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
    try:
        yield
    finally:
        sys.path[:] = saved_path
        if main:
            signal.signal(signal.SIGINT, saved_handler)


def _connect(scheduler, n_workers):
    from distributed import Client, LocalCluster

    if scheduler:
        return Client(scheduler), None
    with warnings.catch_warnings(), _worker_start_environment():
        warnings.filterwarnings("ignore", message="Port .* is already in use")  # falls back to a free one
        # silence_logs: the workers' own warnings (a task cancelled by Ctrl-C, a worker stopped)
        # are not the user's business; a failing point is reported as its row's error
        cluster = LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True, dashboard_address=None,
                               silence_logs=logging.CRITICAL)
    return Client(cluster), cluster


def sweep(scenario_name, parameters: dict, out_dir, fmu_dir=DEFAULT_FMU_DIR, scheduler=None, n_workers=2,
          metrics=None, duration=None, progress=True, clean=False, machine=None) -> list[dict]:
    """Run the full grid of parameter values of a scenario on Dask, one three-FMU run per point
    (``ssmm sweep``). ``out_dir/sweep.csv`` is rewritten, in grid order, as each point
    finishes. Points finished by an earlier call with the same scenario and values are reused,
    not run again.

    Parameters
    ----------
    scenario_name : str or path-like
        A shipped scenario's name or a .toml file.
    parameters : dict
        Name -> list of values: ``component.variable`` (``plant.contact.mu``) or ``load_mass``,
        values in SI units or ``"value unit"``; the grid is their product.
    out_dir : str or path-like
        A folder or an fsspec URL: ``<index>/`` per point, ``sweep.csv``.
    fmu_dir : str or path-like, optional
        The FMUs, built for ``machine``.
    scheduler : str, optional
        A Dask scheduler's address (None: a LocalCluster of ``n_workers``).
    n_workers : int, optional
        The LocalCluster's worker processes, one thread each.
    metrics : dict, optional
        Name -> function of the results.csv array returning a float (default
        :data:`DEFAULT_METRICS`).
    duration : float or str, optional
        The scenario's duration instead of its own (s, or ``"value unit"``).
    progress : bool, optional
        Messages on stdout and a bar with the ETA on stderr (on a terminal only).
    clean : bool, optional
        Move the point folders in ``out_dir`` that are not points of this grid to
        ``out_dir/stale/`` (else only reported).
    machine : str or path-like, optional
        A shipped machine's name or a machine file's path (None: the default; a file must
        exist on the workers at the same path).

    Returns
    -------
    list of dict
        One per point in grid order: ``index``, the parameter values, the metrics (NaN on
        failure), ``wall_time`` (s, on the worker), ``run_dir`` and ``error`` ("" if the
        point ran).

    Raises
    ------
    ScenarioError
        A value is invalid (before any cluster starts).
    KeyboardInterrupt
        After Ctrl-C, with every finished point kept.
    """
    from concurrent.futures import CancelledError

    from distributed import as_completed

    scenarios = check_grid(scenario_name, parameters, duration, machine)
    points = grid(parameters)
    names = list(parameters)
    metrics = DEFAULT_METRICS if metrics is None else dict(metrics)
    metric_names = list(metrics)
    columns = ["index", *names, *metric_names, "wall_time", "run_dir", "error"]
    fs, root = _storage(out_dir)
    fs.makedirs(root, exist_ok=True)
    n = len(points)
    say = _say if progress else (lambda msg: None)
    keys = [_point_key(s, p, metric_names, machine) for s, p in zip(scenarios, points)]

    _set_aside(fs, root, stale_points(fs, root, keys), clean, say)
    rows = {}
    for i in range(n):
        row = _finished(fs, root, i, keys[i])
        if row is not None:
            rows[i] = {**row, **points[i], "index": i, "run_dir": join(root, i)}
    pending = [i for i in range(n) if i not in rows]
    _write_table(fs, root, rows, columns)
    if rows:
        say(f"sweep {scenarios[0].name}: reusing {len(rows)} finished point(s) of {n} in {root}")
    if not pending:
        return [rows[i] for i in range(n)]

    fmus = {c.fmu: (Path(fmu_dir) / c.fmu).read_bytes() for c in ssmm_system(machine=machine).components}
    client = cluster = None
    interrupted = False
    bar = _points_bar(scenarios[0].name, n, len(rows), progress)
    try:
        client, cluster = _connect(scheduler, n_workers)
        say(f"sweep {scenarios[0].name}: {len(pending)} point(s) to run on {client.scheduler.address}")
        scattered = client.scatter([fmus], broadcast=True)[0]  # once per worker, not once per point
        futures = client.map(run_point, pending, [scenarios[i] for i in pending], fmus=scattered, metrics=metrics,
                             machine=machine, pure=False)
        index_of = {f.key: i for i, f in zip(pending, futures)}
        resubmitted = set()
        running = as_completed(futures)
        for future in running:
            i = index_of[future.key]
            try:
                result = future.result()
            except Exception as exc:  # noqa: BLE001 - e.g. KilledWorker: its worker died, again and again
                if isinstance(exc, CancelledError) and i not in resubmitted:
                    # the scheduler dropped the task with a dead worker's copy of the FMUs ("already
                    # forgotten"): run the point again once, with the FMUs sent along
                    resubmitted.add(i)
                    retry = client.submit(run_point, i, scenarios[i], fmus=fmus, metrics=metrics, machine=machine,
                                          pure=False)
                    index_of[retry.key] = i
                    running.add(retry)
                    continue
                result = {"row": {"index": i, **{m: math.nan for m in metric_names}, "wall_time": math.nan,
                                  "error": f"{type(exc).__name__}: {exc}"}, "files": {}}
            _store(fs, root, i, result, keys[i])
            rows[i] = {**result["row"], **points[i], "index": i, "run_dir": join(root, i)}
            _write_table(fs, root, rows, columns)
            say(f"{len(rows)}/{n} done: {_summary(rows[i], names, metric_names)}")
            bar.update()
            future.release()
    except KeyboardInterrupt:
        interrupted = True
        raise KeyboardInterrupt(f"sweep stopped with {len(rows)} of {n} points done in {root}; "
                                "the same command again runs the others") from None
    finally:
        bar.close()
        _close(client, cluster, quiet=interrupted)
    return [rows[i] for i in range(n)]


def _say(msg):
    """A sweep's message on stdout, above its progress bar (stderr) if one is drawn."""
    from tqdm import tqdm

    tqdm.write(msg, file=sys.stdout)
    sys.stdout.flush()


def _points_bar(name, n, done, progress):
    """The sweep's points done of ``n`` with its ETA on stderr (a tqdm bar, on a terminal only)."""
    from tqdm import tqdm

    from harness.fmu.progress import terminal_size

    return tqdm(total=n, initial=done, desc=f"sweep {name}", unit="point", leave=True,
                disable=None if progress else True, **terminal_size(sys.stderr),
                bar_format="{desc}: {n_fmt}/{total_fmt} points {bar} [{elapsed}<{remaining}]")


def read_sweep(path) -> list[dict]:
    """A sweep's table, read back.

    Parameters
    ----------
    path : str
        ``sweep.csv``, a path or an fsspec URL.

    Returns
    -------
    list of dict
        One per row, column -> value: ``index`` as int, ``error`` and ``run_dir`` as str, the
        rest as float (NaN where empty; str where not a number).
    """
    import fsspec

    rows = []
    with fsspec.open(str(path), "r", newline="", encoding="utf-8") as fh:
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
