"""Parameter sweeps on Dask (harness.studies.sweep): grid expansion and names without a cluster, then
short sweeps of the three FMUs on a 2-worker LocalCluster: results in grid order, back on the
client (an fsspec memory:// URL no worker can write to), a killed worker and a rerun losing
nothing and recomputing nothing finished."""
import contextlib
import glob
import io
import json
import math
import os
import signal
import tempfile
import threading
import time

import numpy as np
import pytest

from harness.studies import sweep
from harness.cosim.experiment import system_for
from harness.scenarios import ScenarioError, load_scenario
from fmu_helpers import fmu_dir, fmus  # noqa: F401 - session fixtures (FMUs built once)


# --- no cluster -------------------------------------------------------------------------------

def test_parse_name():
    assert sweep.parse_name("plant.contact.mu") == ("plant", "contact.mu")
    assert sweep.parse_name("plant.wheel.friction") == ("plant", "wheel.friction")
    assert sweep.parse_name("plant.load_mass") == ("plant", "load_mass")
    assert sweep.parse_name("pid.dead_time") == ("pid", "dead_time")
    assert sweep.parse_name("drivetrain.rise_time") == ("drivetrain", "rise_time")
    assert sweep.parse_name("load_mass") == (None, "load_mass")
    for bad in ("mu", "arm.friction", "plant.", "plant", ".mu", "", "drivetrain.ramp", "plant.bogus"):
        with pytest.raises(ValueError):
            sweep.parse_name(bad)


def test_grid_is_the_full_product_first_name_slowest():
    points = sweep.grid({"plant.contact.mu": [0.6, 0.7, 0.8], "load_mass": [0, 400]})
    assert points == [{"plant.contact.mu": mu, "load_mass": m} for mu in (0.6, 0.7, 0.8) for m in (0, 400)]
    assert sweep.grid({"pid.dead_time": [0.01]}) == [{"pid.dead_time": 0.01}]
    assert sweep.grid({}) == [{}]
    with pytest.raises(ValueError):
        sweep.grid({"plant.contact.mu": []})
    with pytest.raises(ValueError):
        sweep.grid({"plant.contact.mu": 0.6})
    with pytest.raises(ValueError):
        sweep.grid({"contact.mu": [0.6]})


def test_parse_set():
    assert sweep.parse_set("plant.contact.mu=0.6,0.7,0.8") == ("plant.contact.mu", [0.6, 0.7, 0.8])
    assert sweep.parse_set("load_mass=0,400") == ("load_mass", [0.0, 400.0])
    assert sweep.parse_set("plant.integrator=rk4, euler") == ("plant.integrator", ["rk4", "euler"])
    assert sweep.parse_set("pid.use_thesis_gains=true,False") == ("pid.use_thesis_gains", [True, False])
    assert sweep.parse_set("pid.dead_time=500 ms,2") == ("pid.dead_time", ["500 ms", 2.0])
    for bad in ("plant.contact.mu", "plant.contact.mu=", "=0.6", "nope.x=1"):
        with pytest.raises(ValueError):
            sweep.parse_set(bad)


def test_apply_point_sets_the_fmu_overrides_and_the_load(tmp_path):
    scenario = sweep.apply_point(load_scenario("straight"),
                                 {"plant.contact.mu": 0.7, "pid.dead_time": 0.02, "load_mass": 400.0})
    assert scenario.load_mass == 400.0
    assert scenario.plant["contact.mu"] == 0.7 and scenario.pid["dead_time"] == 0.02
    params = {c.name: c.parameters for c in system_for(scenario, tmp_path).components}
    assert params["plant"]["contact.mu"] == 0.7 and params["plant"]["load_mass"] == 400.0
    assert params["pid"]["dead_time"] == 0.02 and params["pid"]["load_mass"] == 400.0


def test_check_grid_sends_a_terrain_file_as_text(tmp_path):
    """Workers need not see the client's disk: the grid's scenarios carry the terrain itself."""
    ground = tmp_path / "ground.toml"
    ground.write_text("[[plane]]\nnormal = [0, 0, 1]\noffset = 0.1\n", encoding="utf-8")
    path = tmp_path / "s.toml"
    path.write_text('duration = "1 s"\n[plant]\nterrain_file = "ground.toml"\n', encoding="utf-8")
    scenarios = sweep.check_grid(path, {"load_mass": [0, "0.4 t"]}, duration="500 ms")
    assert [s.load_mass for s in scenarios] == [0.0, 400.0] and scenarios[0].duration == 0.5
    assert scenarios[1].plant == {"terrain": ground.read_text(encoding="utf-8")}


def test_default_metrics_on_a_synthetic_run():
    import numpy as np

    t = np.linspace(0.0, 10.0, 101)
    data = np.zeros(len(t), dtype=[(n, float) for n in ("time", "plant.base.position.x", "plant.base.velocity_world.x",
                                                       "plant.base.omega_world.z", "plant.contact.total_normal_force")])
    data["time"] = t
    data["plant.base.position.x"] = 0.5 * t
    data["plant.base.velocity_world.x"] = np.where(t >= 8.0, 2.0, 0.0)  # only the last 20 % count
    data["plant.base.omega_world.z"] = np.where(t >= 8.0, -np.radians(10.0), 5.0)
    data["plant.contact.total_normal_force"] = 100.0
    assert sweep.final_x(data) == pytest.approx(5.0)
    assert sweep.mean_vx(data) == pytest.approx(2.0)
    assert sweep.mean_abs_yaw_rate(data) == pytest.approx(10.0)
    assert sweep.mean_normal_force(data) == pytest.approx(100.0)


# --- on a LocalCluster ------------------------------------------------------------------------

# s simulated per point: long enough that a point is still running when the killed-worker
# test looks for one (0.5 s took 4 ms at 120x real time, and that test found none to kill)
DURATION = 30.0
GRID = {"plant.contact.mu": [0.6, 0.8]}


@pytest.fixture(scope="module")
def calm(fmu_dir, tmp_path_factory):
    """An undisturbed 2-point sweep: (rows, folder, what it printed, what its workers wrote
    to stderr)."""
    out = tmp_path_factory.mktemp("calm")
    with tempfile.TemporaryFile("w+") as err, contextlib.redirect_stdout(io.StringIO()) as said:
        saved = os.dup(2)
        os.dup2(err.fileno(), 2)  # the workers inherit this process's stderr
        try:
            rows = sweep.sweep("straight", GRID, out, fmu_dir, n_workers=2, duration=DURATION)
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        err.seek(0)
        return rows, out, said.getvalue(), err.read()


def test_sweep_on_a_local_cluster(calm):
    rows, folder, out, err = calm
    assert [r["plant.contact.mu"] for r in rows] == [0.6, 0.8]
    for k, row in enumerate(rows):
        assert row["error"] == "", row["error"]
        assert row["index"] == k and row["run_dir"] == str(folder / str(k))
        for name in ("results.csv", "run.json", "scenario.toml", "point.json"):
            assert (folder / str(k) / name).exists(), name
        for name in sweep.DEFAULT_METRICS:
            assert math.isfinite(row[name]), (name, row)
        assert row["mean_normal_force"] > 0 and row["wall_time"] > 0
    assert "1/2 done: plant.contact.mu=" in out and "2/2 done:" in out
    # the workers left without pythonfmu's teardown crash (they inherit our stderr)
    assert "corrupted" not in err and "double free" not in err
    written = sweep.read_sweep(folder / "sweep.csv")
    assert [r["plant.contact.mu"] for r in written] == [0.6, 0.8]  # grid order
    assert list(written[0]) == ["index", "plant.contact.mu", *sweep.DEFAULT_METRICS, "wall_time", "run_dir", "error"]
    assert written[1]["final_x"] == pytest.approx(rows[1]["final_x"], rel=1e-12)


def _fails_when_loaded(data):
    """A metric that fails for the loaded point: its arm holding torque, (l/2) m_arm g cos + l m_load g cos,
    is about 28 kN m against 16 kN m unloaded."""
    if abs(data["pid.torque"][0]) > 22000.0:
        raise ValueError("no metric here")
    return 1.0


def test_a_failing_point_is_an_error_row_and_the_results_reach_the_client(fmu_dir):
    """Into a memory:// URL of this process, which no worker can write to: every file arrives
    through the client."""
    from fsspec.core import url_to_fs

    rows = sweep.sweep("straight", {"load_mass": [0.0, "400 kg"]}, "memory://failing", fmu_dir, n_workers=2,
                       duration=0.2, metrics={"final_x": sweep.final_x, "odd": _fails_when_loaded}, progress=False)
    assert [r["load_mass"] for r in rows] == [0.0, "400 kg"]
    good, bad = rows
    assert good["error"] == "" and good["odd"] == 1.0
    assert "ValueError: no metric here" in bad["error"] and math.isnan(bad["odd"])
    fs, _ = url_to_fs("memory://failing")
    assert fs.exists("memory://failing/0/point.json") and not fs.exists("memory://failing/1/point.json")
    assert fs.cat_file("memory://failing/1/results.csv").startswith(b'"time",')  # kept for a look
    written = sweep.read_sweep("memory://failing/sweep.csv")
    assert [r["index"] for r in written] == [0, 1] and "no metric here" in written[1]["error"]


def test_bad_points_are_refused_before_a_cluster_starts(tmp_path, monkeypatch):
    def no_cluster(*args):
        raise AssertionError("a cluster was started")

    monkeypatch.setattr(sweep, "_connect", no_cluster)
    for grid, words in (({"pid.no_such_variable": [1.0]}, "--set pid.no_such_variable: pid has no parameter"),
                        ({"plant.contact.K": [1e6, -1.0]}, "--set plant.contact.K=-1.0: plant.contact.K must be positive"),
                        ({"plant.contact_points_per_wheel": [32, 4]}, "contact points per wheel must be in [8,")):
        with pytest.raises(ScenarioError) as info:
            sweep.sweep("straight", grid, tmp_path / "out", tmp_path, duration=0.1)
        assert words in str(info.value)
    assert not (tmp_path / "out").exists()


def test_run_point_returns_the_files_and_never_raises(fmu_dir, tmp_path):
    """The task function itself (here in-process, no cluster): a failure is the row's error, not
    an exception (here a value set in code past the checks, which run_scenario checks again),
    and a good point returns its files."""
    scenario = load_scenario("straight")
    scenario.duration = 0.05
    scenario.plant["contact.K"] = -1.0
    result = sweep.run_point(0, scenario, str(fmu_dir))
    assert "ScenarioError" in result["row"]["error"] and "contact.K must be positive" in result["row"]["error"]
    assert math.isnan(result["row"]["final_x"]) and result["files"] == {}
    del scenario.plant["contact.K"]
    result = sweep.run_point(1, scenario, str(fmu_dir))
    assert result["row"]["error"] == "" and result["files"]["results.csv"].count(b"\n") == 12  # header, 0, 5, ..., 50 ms


def _kill_a_busy_worker(client, pids, done, since):
    """Kill (SIGKILL) one worker process while it is inside a point's co-simulation (a
    results.csv, opened once the FMUs are in, exists in a worker's temporary point folder)."""
    pattern = os.path.join(tempfile.gettempdir(), "ssmm_point*_*", "results.csv")
    while not done.is_set():
        running = [p for p in glob.glob(pattern) if os.path.getmtime(p) >= since]
        busy = [addr for addr, keys in client.processing().items() if keys] if running else []
        if busy:
            os.kill(pids[busy[0]], signal.SIGKILL)
            done.killed = busy[0]
            return
        time.sleep(0.01)


def test_a_killed_worker_and_a_rerun_lose_nothing_and_recompute_nothing(calm, fmu_dir, tmp_path, monkeypatch):
    """Against the undisturbed sweep: the same metrics, bit for bit (the runs are deterministic)."""
    from distributed import Client, LocalCluster

    grid, calm = GRID, calm[0]
    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None)
    client = Client(cluster)
    try:
        pids = client.run(os.getpid)
        done = threading.Event()
        done.killed = None
        killer = threading.Thread(target=_kill_a_busy_worker, args=(client, pids, done, time.time() - 1),
                                  daemon=True)
        killer.start()
        rows = sweep.sweep("straight", grid, tmp_path, fmu_dir, scheduler=cluster.scheduler_address,
                           duration=DURATION, progress=False)
        done.set()
        killer.join()
        assert done.killed is not None, "no worker was killed mid-run"
        assert [r["index"] for r in sweep.read_sweep(tmp_path / "sweep.csv")] == [0, 1]  # each point once
        for row, ref in zip(rows, calm):
            assert row["error"] == "", row["error"]
            for name in sweep.DEFAULT_METRICS:
                assert row[name] == ref[name], (name, row, ref)  # bit-identical: the same deterministic run

        # the same command again: every point finished, nothing runs (no cluster is even asked)
        stamps = [os.stat(tmp_path / str(k) / "results.csv").st_mtime_ns for k in range(2)]
        monkeypatch.setattr(sweep, "_connect", lambda *a: (_ for _ in ()).throw(AssertionError("ran again")))
        again = sweep.sweep("straight", grid, tmp_path, fmu_dir, duration=DURATION, progress=False)
        assert [r["final_x"] for r in again] == [r["final_x"] for r in rows]
        monkeypatch.undo()
        # an interrupted sweep (point 1 never finished): a rerun runs point 1 only
        (tmp_path / "1" / "point.json").unlink()
        resumed = sweep.sweep("straight", grid, tmp_path, fmu_dir, scheduler=cluster.scheduler_address,
                              duration=DURATION, progress=False)
        assert os.stat(tmp_path / "0" / "results.csv").st_mtime_ns == stamps[0]
        assert os.stat(tmp_path / "1" / "results.csv").st_mtime_ns != stamps[1]
        assert resumed[1]["final_x"] == rows[1]["final_x"] and resumed[0] == again[0]
    finally:
        client.close()
        cluster.close()


def test_point_folders_not_in_the_grid_are_reported_and_moved_aside_with_clean(tmp_path):
    """A re-sweep with a smaller or other grid: the folders of points it does not have are named
    (an index beyond the grid, or a finished point of other values) and --clean moves them to stale/."""
    import fsspec

    fs = fsspec.filesystem("file")
    keys = ["key-0", "key-1"]
    for index, key in enumerate(["key-0", "other-values", "key-2", "key-3"]):
        (tmp_path / str(index)).mkdir()
        (tmp_path / str(index) / sweep.MARKER).write_text(json.dumps({"key": key, "row": {}}), encoding="utf-8")
    (tmp_path / "sweep.csv").write_text("", encoding="utf-8")
    assert sweep.stale_points(fs, str(tmp_path), keys) == ["1", "2", "3"]
    said = []
    sweep._set_aside(fs, str(tmp_path), ["1", "2", "3"], False, said.append)
    assert "3 point folder(s)" in said[0] and "1, 2, 3" in said[0] and "--clean" in said[0]
    assert (tmp_path / "3").is_dir()
    sweep._set_aside(fs, str(tmp_path), ["1", "2", "3"], True, said.append)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["0", "stale", "sweep.csv"]
    assert sorted(p.name for p in (tmp_path / "stale").iterdir()) == ["1", "2", "3"]
    assert sweep.stale_points(fs, str(tmp_path), keys) == []


@pytest.mark.slow
def test_ctrl_c_ends_a_sweep_without_dask_tracebacks(fmu_dir, tmp_path):
    """Ctrl-C during a sweep: exit 130 with our one-line message, none of Dask's tracebacks,
    CancelledError or 'Worker process still alive' warnings."""
    import signal
    import subprocess
    import sys

    # points long enough (6000 s at rest, 30 s or more of wall time each) that the second pair is
    # running 8 s after the first pair wrote sweep.csv, however fast the machine; few records
    from harness.scenarios import SCENARIO_DIR
    text = (SCENARIO_DIR / "straight.toml").read_text(encoding="utf-8").replace(
        'duration = "8 s"', 'duration = "6000 s"\nrecord_interval = "1 s"', 1)
    assert 'duration = "6000 s"' in text
    long = tmp_path / "long_straight.toml"
    long.write_text(text, encoding="utf-8")
    proc = subprocess.Popen([sys.executable, "-m", "harness.cli", "sweep", str(long), "--set",
                             "plant.contact.mu=0.5,0.6,0.7,0.8", "--out", str(tmp_path / "out"),
                             "--fmus", str(fmu_dir)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    deadline = time.time() + 300
    while time.time() < deadline and not list((tmp_path / "out").glob("sweep.csv")):
        time.sleep(0.2)
    time.sleep(8)  # the cluster is up and the points are running
    os.killpg(proc.pid, signal.SIGINT)  # as a terminal's Ctrl-C: to every process of the group, workers too
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, (out[-2000:], err[-3000:])
    assert "sweep stopped with" in err
    for noise in ("Traceback", "CancelledError", "Worker process still alive", "distributed."):
        assert noise not in err, err[-3000:]
