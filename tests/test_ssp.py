"""SSP export (harness.ssp): archive layout, SSP 1.0 schema, fmpy's reader, and a run of the
archive with fmpy.ssp.simulate_ssp against our master (harness.master).

The scenario is "straight" cut to 2.5 s, with the joystick driving from 0.5 s (the shipped
profile only starts at 7.5 s), so the comparison covers the arm settling and the start of the
drive. Mode "outputs" (connectors start from the consistent initial values, as our master
does) agrees with our master to round-off (1e-9 relative asserted); plain fmpy (mode "fmpy")
fails at the first step. The fmpy.ssp runs happen in a child process
(see _CHILD).
"""
import math
import pickle
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy.ssp.ssd import Component, read_ssd

from harness import build, ssp
from harness.experiment import system_for
from harness.master import run_system
from harness.scenario import load_scenario
from harness.system import FMU_FILES, SSMM_INPUTS, ssmm_system

DURATION = 2.5
FMUS = sorted(FMU_FILES.values())


def short_straight():
    sc = load_scenario("straight")
    sc.duration = DURATION
    sc.joystick["linear"] = (np.array([0.0, 0.5, 0.9, 10.0]), np.array([0.0, 0.0, 1.0, 1.0]))
    return sc


@pytest.fixture(scope="module")
def fmu_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("ssp_fmus")
    build.build_all(out)
    return out


@pytest.fixture(scope="module")
def scenario():
    return short_straight()


@pytest.fixture(scope="module")
def archive(fmu_dir, scenario, tmp_path_factory):
    return ssp.export_scenario_ssp(scenario, fmu_dir, tmp_path_factory.mktemp("ssp") / "straight.ssp")


@pytest.fixture(scope="module")
def master(fmu_dir, scenario, tmp_path_factory):
    out = tmp_path_factory.mktemp("master")
    run_system(system_for(scenario, out), scenario, fmu_dir, out, progress=False)
    return np.genfromtxt(out / "results.csv", delimiter=",", names=True, deletechars="")


#: fmpy.ssp runs go to a child process that saves its results (fmpy's runner leaves extracted
#: folders and instances behind when a run fails) and then exits as usual.
_CHILD = """
import os, pickle, sys, tempfile
sys.path.insert(0, os.getcwd())
import tests.test_ssp as t
from harness import ssp
archive, out = sys.argv[1], sys.argv[2]
tempfile.tempdir = os.path.dirname(out)  # fmpy leaves its extractions behind when a run fails
sc = t.short_straight()
res = {m: ssp.run_ssp(archive, sc, mode=m) for m in ("outputs",)}
short = t.short_straight(); short.duration = 0.01
try:
    ssp.run_ssp(archive, short, stop_time=short.duration, mode="fmpy")
    res["fmpy_error"] = None
except Exception as exc:
    res["fmpy_error"] = f"{type(exc).__name__}: {exc}"
with open(out, "wb") as fh:
    pickle.dump(res, fh)
"""


@pytest.fixture(scope="module")
def fmpy_runs(archive, tmp_path_factory):
    out = tmp_path_factory.mktemp("fmpy_runs") / "runs.pkl"
    root = Path(__file__).resolve().parents[1]
    proc = subprocess.run([sys.executable, "-c", _CHILD, str(archive), str(out)], cwd=root,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0 and out.exists(), proc.stdout[-2000:] + proc.stderr[-4000:]
    with open(out, "rb") as fh:
        return pickle.load(fh)


@pytest.fixture(scope="module")
def fmpy_run(fmpy_runs):
    return fmpy_runs["outputs"]


def test_archive_layout(archive, fmu_dir):
    with zipfile.ZipFile(archive) as zf:
        assert sorted(zf.namelist()) == ["SystemStructure.ssd"] + [f"resources/{f}" for f in FMUS]
        for f in FMUS:
            assert zf.read(f"resources/{f}") == (fmu_dir / f).read_bytes()
        ssd = zf.read("SystemStructure.ssd").decode()
    for prefix, uri in ssp.NS.items():
        assert f'xmlns:{prefix}="{uri}"' in ssd
    assert 'version="1.0"' in ssd


def test_ssd_validates_and_fmpy_reads_it(archive, scenario, tmp_path):
    ssp.validate_ssd(archive)  # SSD schema + each inline ssv:ParameterSet
    ssd = read_ssd(str(archive), validate=True)
    system = system_for(scenario, tmp_path)
    top = ssd.system
    assert [(c.name, c.kind) for c in top.connectors] == [(n, "input") for n in SSMM_INPUTS]
    comps = {c.name: c for c in top.elements}
    assert all(isinstance(c, Component) for c in comps.values())
    assert list(comps) == [c.name for c in system.components]
    for c in system.components:
        assert comps[c.name].source == f"resources/{c.fmu}"
        assert comps[c.name].type == "application/x-fmu-sharedlibrary"
    # every connected variable is a connector of the right kind
    kinds = {(e.name, c.name): c.kind for e in comps.values() for c in e.connectors}
    for conn in system.connections:
        assert kinds[conn.source] == "output" and kinds[conn.target] == "input"
    for _, targets in SSMM_INPUTS.values():
        assert all(kinds[t] == "input" for t in targets)
    got = {(c.startElement, c.startConnector, c.endElement, c.endConnector) for c in top.connections}
    want = {(None, n, *t) for n, (_, ts) in SSMM_INPUTS.items() for t in ts}
    want |= {(*c.source, *c.target) for c in system.connections}
    assert got == want
    assert {u.name for u in ssd.units} >= {"1", "rad", "rad/s", "m", "N.m"}
    # parameter bindings: fmpy parses them (simulate_ssp ignores them: run_ssp passes them on)
    params = {p.name: p.value for p in ssp.ssp_parameter_set(archive).parameters}
    assert params == {f"{c.name}.{k}": v for c in system.components for k, v in c.parameters.items()}
    assert ssp.default_experiment(archive) == {"start": 0.0, "stop": DURATION, "step": scenario.step}


def test_parameter_types_and_errors(fmu_dir, tmp_path):
    system = ssmm_system(plant={"contact_points_per_wheel": 16, "parameter_file": "", "contact.K": 2e6},
                         pid={"use_thesis_gains": False, "Kp": 1000.0})
    path = ssp.export_ssp(system, fmu_dir, tmp_path / "typed.ssp", all_outputs=False)
    text = zipfile.ZipFile(path).read("SystemStructure.ssd").decode()
    assert '<ssv:Parameter name="contact_points_per_wheel"><ssv:Integer value="16"/>' in text
    assert '<ssv:Parameter name="parameter_file"><ssv:String value=""/>' in text
    assert '<ssv:Parameter name="use_thesis_gains"><ssv:Boolean value="false"/>' in text
    # N/m1.5 has no SI base unit: the value is written without a unit reference
    assert '<ssv:Parameter name="contact.K"><ssv:Real value="2000000.0"/>' in text
    params = {p.name: p.value for p in ssp.ssp_parameter_set(path).parameters}
    assert params["pid.use_thesis_gains"] is False and params["plant.contact_points_per_wheel"] == 16
    assert params["plant.parameter_file"] == "" and params["pid.Kp"] == 1000.0
    # all_outputs=False: only the connected outputs are connectors
    plant = {c.name: c for c in read_ssd(str(path)).system.elements}["plant"]
    assert {c.name for c in plant.connectors if c.kind == "output"} == {"arm[1].angle", "arm[1].rate"}
    with pytest.raises(ssp.SspError, match="no parameter 'nope'"):
        ssp.export_ssp(ssmm_system(pid={"nope": 1.0}), fmu_dir, tmp_path / "bad.ssp")
    with pytest.raises(ssp.SspError, match="does not exist"):
        ssp.export_ssp(ssmm_system(), tmp_path, tmp_path / "none.ssp")


def test_scenario_with_terrain_planes(fmu_dir, tmp_path):
    sc = load_scenario("step")
    assert sc.terrain_planes
    path = ssp.export_scenario_ssp(sc, fmu_dir, tmp_path / "out" / "step.ssp")
    terrain = tmp_path / "out" / "terrain.toml"
    assert terrain.exists()
    params = {p.name: p.value for p in ssp.ssp_parameter_set(path).parameters}
    assert params["plant.terrain_file"] == str(terrain.resolve())  # absolute: see the docstring
    assert zipfile.ZipFile(path).read("resources/terrain.toml") == terrain.read_bytes()
    ssp.validate_ssd(path)


def _compare(result, master, field):
    """Max |fmpy - master| of a field, the fmpy result interpolated at the master's times."""
    return float(np.max(np.abs(np.interp(master["time"], result["time"], result[field]) - master[field])))


def test_run_reproduces_master(fmpy_run, master, scenario):
    r = fmpy_run
    n = int(round(DURATION / scenario.step))
    assert len(r) == n + 1
    np.testing.assert_allclose(r["time"], np.arange(n + 1) * scenario.step, rtol=0, atol=1e-12)
    # fields are connector paths: <system input> and <component>.<variable>
    assert "joystick.linear" in r.dtype.names and "plant.base.position.x" in r.dtype.names
    assert ssp.connector_key("plant", "arm[1].angle") == "plant.arm[1].angle"
    # a meaningful run: the arm settles near its reference and the machine drives off
    assert r["plant.base.position.x"][-1] > 0.5
    assert abs(r["plant.arm[1].angle"][-1] - scenario.arm_reference) < 0.1
    assert np.all(np.isfinite(r["plant.base.position.z"]))
    common = [f for f in master.dtype.names if f in r.dtype.names and f != "time"]
    assert len(common) > 50
    worst = {f: _compare(r, master, f) for f in common}
    scale = {f: max(1.0, float(np.max(np.abs(master[f])))) for f in common}
    bad = {f: d for f, d in worst.items() if d > 1e-9 * scale[f]}
    assert not bad, f"fmpy.ssp and harness.master differ: {bad}"


def test_plain_fmpy_fails_at_first_step(fmpy_runs):
    """fmpy's own initialisation (every connector 0.0) feeds the plant the terrain normal
    (0, 0, 0), which it refuses: why run_ssp initialises the connectors."""
    assert fmpy_runs["fmpy_error"] is not None
    assert "fmi2DoStep" in fmpy_runs["fmpy_error"] and "discard" in fmpy_runs["fmpy_error"]


def test_run_ssp_rejects_missing_inputs_and_bad_mode(archive, scenario):
    with pytest.raises(ssp.SspError, match="mode"):
        ssp.run_ssp(archive, scenario, mode="jacobi")

    class NoTerrain:
        step, duration = scenario.step, 0.01

        def inputs_at(self, t):
            return {k: v for k, v in scenario.inputs_at(t).items() if not k.startswith("terrain")}

    with pytest.raises(ssp.SspError, match="terrain.normal.x"):
        ssp.run_ssp(archive, NoTerrain())
    assert math.isclose(ssp.default_experiment(archive)["stop"], DURATION)
