"""Parameter sweeps on Dask (harness.sweep): grid expansion and names without a cluster, then
short sweeps of the three FMUs on a 2-worker LocalCluster."""
import math

import pytest

from harness import build, sweep
from harness.experiment import system_for
from harness.scenario import load_scenario


# --- no cluster -------------------------------------------------------------------------------

def test_parse_name():
    assert sweep.parse_name("plant.contact.mu") == ("plant", "contact.mu")
    assert sweep.parse_name("plant.wheel.friction") == ("plant", "wheel.friction")
    assert sweep.parse_name("plant.load_mass") == ("plant", "load_mass")
    assert sweep.parse_name("pid.dead_time") == ("pid", "dead_time")
    assert sweep.parse_name("drivetrain.ramp") == ("drivetrain", "ramp")
    assert sweep.parse_name("load_mass") == (None, "load_mass")
    for bad in ("mu", "arm.friction", "plant.", "plant", ".mu", ""):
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
    assert sweep.parse_set("plant.flag=true,False") == ("plant.flag", [True, False])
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

@pytest.fixture(scope="module")
def fmu_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep_fmus")
    build.build_all(out)
    return out


def test_sweep_on_a_local_cluster(fmu_dir, tmp_path, capfd):
    rows = sweep.sweep("straight", {"plant.contact.mu": [0.6, 0.8]}, tmp_path, fmu_dir, n_workers=2, duration=1.0)
    out, err = capfd.readouterr()
    assert [r["plant.contact.mu"] for r in rows] == [0.6, 0.8]
    for k, row in enumerate(rows):
        assert row["error"] == "", row["error"]
        assert row["index"] == k and row["run_dir"] == str(tmp_path / str(k))
        assert (tmp_path / str(k) / "results.csv").exists()
        for name in sweep.DEFAULT_METRICS:
            assert math.isfinite(row[name]), (name, row)
        assert row["mean_normal_force"] > 0 and row["wall_time"] > 0
    assert "1/2 done: plant.contact.mu=" in out and "2/2 done:" in out
    # the workers left without pythonfmu's teardown crash (they inherit our stderr)
    assert "corrupted" not in err and "double free" not in err
    written = sweep.read_sweep(tmp_path / "sweep.csv")
    assert sorted(r["plant.contact.mu"] for r in written) == [0.6, 0.8]
    assert list(written[0]) == ["index", "plant.contact.mu", *sweep.DEFAULT_METRICS, "wall_time", "run_dir", "error"]
    by_index = {r["index"]: r for r in written}
    assert by_index[1]["final_x"] == pytest.approx(rows[1]["final_x"])


def test_a_failing_point_is_an_error_row_and_the_sweep_goes_on(fmu_dir, tmp_path):
    from fmpy import read_model_description

    md = read_model_description(str(fmu_dir / "SsmmDynamics.fmu"))
    k_default = float(next(v.start for v in md.modelVariables if v.name == "contact.K"))
    rows = sweep.sweep("straight", {"plant.contact.K": [-1.0, k_default]}, tmp_path, fmu_dir, n_workers=2,
                       duration=0.2, progress=False)
    assert [r["plant.contact.K"] for r in rows] == [-1.0, k_default]
    bad, good = rows
    assert "RunError" in bad["error"] and "K must be positive" in bad["error"]
    assert all(math.isnan(bad[m]) for m in sweep.DEFAULT_METRICS)
    assert good["error"] == "" and all(math.isfinite(good[m]) for m in sweep.DEFAULT_METRICS)
    written = {r["index"]: r for r in sweep.read_sweep(tmp_path / "sweep.csv")}
    assert len(written) == 2 and "K must be positive" in written[0]["error"] and written[1]["error"] == ""


def test_run_point_reports_an_unknown_variable(fmu_dir, tmp_path):
    """The task function itself (here in-process, no cluster) never raises."""
    row = sweep.run_point(0, {"pid.no_such_variable": 1.0}, "straight", tmp_path, fmu_dir, duration=0.05,
                          in_worker=False)
    assert "no variable 'no_such_variable'" in row["error"]
    assert row["pid.no_such_variable"] == 1.0 and math.isnan(row["final_x"])
