"""FMI 3.0 co-simulation FMUs (``ssmm build --fmi 3``, ``ssmm run --fmi 3``): the same model as
the FMI 2.0 FMUs, served through FMI 3.0's API.

The FMI 2.0 FMUs are the reference: an FMI 3.0 FMU wraps the same slave and the same compiled
code, so every output must match the FMI 2.0 FMU's to 1e-12 under the same inputs (an independent
importer, fmusim, runs both), and a rolled-back FMI 3.0 state must continue bit-identically."""
import csv
import ctypes
import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.fmi3 import FMU3Slave

from fmu_helpers import SCRIPTS, fmu_dir, fmus, fmus3, fmusim  # noqa: F401 - session fixtures

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "fmu_src"))
import _model_description3 as md3  # noqa: E402

TOLERANCE = 1e-12


# -- the description rewrite alone (fast) ------------------------------------------------------
_FMI2 = """<fmiModelDescription fmiVersion="2.0" modelName="M" guid="{g}" generationTool="t">
 <CoSimulation modelIdentifier="M" canGetAndSetFMUstate="true" canSerializeFMUstate="true"
   canInterpolateInputs="false"/>
 <UnitDefinitions><Unit name="N.m"><BaseUnit kg="1" m="2" s="-2"/></Unit></UnitDefinitions>
 <TypeDefinitions><SimpleType name="Torque"><Real unit="N.m" min="-5" max="5"/></SimpleType></TypeDefinitions>
 <ModelVariables>
  <ScalarVariable name="tau" valueReference="7" description="d" causality="input" variability="continuous">
   <Real unit="N.m" start="0.0" min="-5" max="5" nominal="2"/></ScalarVariable>
  <ScalarVariable name="n" valueReference="3" description="d" causality="parameter" variability="fixed">
   <Integer start="4" min="3" max="4096"/></ScalarVariable>
  <ScalarVariable name="mode" valueReference="9" description="d" causality="parameter" variability="fixed">
   <String start="euler"/></ScalarVariable>
  <ScalarVariable name="y" valueReference="1" description="d" causality="output" variability="continuous"
   initial="calculated"><Real unit="N.m"/></ScalarVariable>
 </ModelVariables>
 <ModelStructure><Outputs><Unknown index="4" dependencies="1"/></Outputs>
  <InitialUnknowns><Unknown index="4" dependencies="1 2"/></InitialUnknowns></ModelStructure>
</fmiModelDescription>"""


def test_description_rewrite_maps_types_and_value_references():
    """Behaviour: each FMI 2.0 variable becomes the FMI 3.0 element of its type with every
    attribute of its type element (a range added to the FMI 2.0 description appears unchanged);
    dependencies go from FMI 2.0 indices to value references; a String's start is a child; the
    independent time follows the other value references; no event mode, no intermediate update."""
    root = md3.from_fmi2(ET.fromstring(_FMI2))
    assert root.get("fmiVersion") == "3.0" and root.get("instantiationToken") == "{g}"
    cs = root.find("CoSimulation")
    assert cs.get("canGetAndSetFMUState") == "true" and cs.get("canSerializeFMUState") == "true"
    assert cs.get("hasEventMode") == "false" and cs.get("providesIntermediateUpdate") == "false"
    assert "canInterpolateInputs" not in cs.attrib
    variables = {v.get("name"): v for v in root.find("ModelVariables")}
    assert variables["tau"].tag == "Float64" and variables["tau"].get("min") == "-5" \
        and variables["tau"].get("nominal") == "2" and variables["tau"].get("unit") == "N.m"
    assert variables["n"].tag == "Int32" and variables["n"].get("max") == "4096"
    assert variables["mode"].find("Start").get("value") == "euler" and "start" not in variables["mode"].attrib
    assert variables["time"].get("causality") == "independent" and variables["time"].get("valueReference") == "10"
    assert root.find("TypeDefinitions/Float64Type").get("max") == "5"
    output = root.find("ModelStructure/Output")
    assert (output.get("valueReference"), output.get("dependencies")) == ("1", "7")
    assert root.find("ModelStructure/InitialUnknown").get("dependencies") == "7 3"
    order = [child.tag for child in root]
    assert order == ["CoSimulation", "UnitDefinitions", "TypeDefinitions", "ModelVariables", "ModelStructure"]


def test_an_fmu_of_the_other_fmi_version_is_out_of_date(tmp_path):
    """Behaviour: ``ssmm run --fmi 3`` on a folder of FMI 2.0 FMUs (or the reverse) rebuilds them,
    saying why, rather than running the other version."""
    import json
    import zipfile

    from harness.fmu import build

    with zipfile.ZipFile(tmp_path / "SsmmSignals.fmu", "w") as zf:
        zf.writestr("resources/ssmm_fmu.json", json.dumps({"script": "ssmm_signals", "fmi": 2, "sources": "x"}))
    assert build.outdated(tmp_path, ["SsmmSignals.fmu"], fmi=3) == {"SsmmSignals.fmu": "an FMI 2 FMU, not FMI 3"}
    assert build.fmi_dir(tmp_path, 3) == tmp_path / "fmi3" and build.fmi_dir(tmp_path, 2) == tmp_path


def test_bench_benches_the_fmi_version_of_the_folder_given(tmp_path):
    """Behaviour: ``ssmm bench --fmus DIR`` takes the FMI version of the plant FMU in DIR (its
    build manifest), so a folder of FMI 3.0 FMUs is benched, not rebuilt as FMI 2.0; ``--fmi``
    overrides it and picks the fmi3/ subfolder when no folder is given; an empty folder is 2."""
    import json
    import zipfile

    from harness.cosim import experiment
    from harness.fmu import build
    from harness.studies import bench

    def plant(folder, fmi):
        folder.mkdir()
        with zipfile.ZipFile(folder / "SsmmDynamics.fmu", "w") as zf:
            zf.writestr(f"resources/{build.MANIFEST}", json.dumps({"script": "ssmm_dynamics", "fmi": fmi}))
        return folder

    three, two = plant(tmp_path / "three", 3), plant(tmp_path / "two", 2)
    assert bench.fmu_folder(str(three)) == (three, 3) and bench.fmu_folder(str(two)) == (two, 2)
    assert bench.fmu_folder(str(three), 2) == (three, 2)
    assert bench.fmu_folder(str(tmp_path / "empty")) == (tmp_path / "empty", 2)
    assert bench.fmu_folder(None, 3) == (build.fmi_dir(experiment.DEFAULT_FMU_DIR, 3), 3)


def test_compiled_steps_refuse_an_fmi3_binary_without_the_ssmm_entry_points():
    """Behaviour: the master's compiled loop calls FMI 2.0-shaped functions; an FMI 3.0 binary
    that does not export them (not an SSMM FMU) is refused with a message, not called."""
    from harness.cosim import loop

    libc = ctypes.CDLL("libc.so.6")
    with pytest.raises(ValueError, match="ssmm_loop_do_step"):
        loop.function_addresses(libc, 0, fmi=3)


# -- the built FMUs (slow: the session builds them) ---------------------------------------------
def test_every_fmi3_fmu_validates_and_keeps_the_fmi2_variables(fmus, fmus3):
    """Behaviour: fmpy's validation finds nothing; every FMI 2.0 variable is there with its value
    reference, causality, variability, unit and start; only Linux binaries are shipped."""
    from fmpy.validation import validate_fmu
    import zipfile

    for key in SCRIPTS:
        path = fmus3[key]["path"]
        assert validate_fmu(str(path)) == [], key
        md2, md3_ = fmus[key]["md"], fmus3[key]["md"]
        assert md3_.fmiVersion == "3.0" and md3_.coSimulation.canGetAndSetFMUstate  # fmpy's spelling
        three = {v.name: v for v in md3_.modelVariables}
        for v in md2.modelVariables:
            w = three[v.name]
            assert (w.valueReference, w.causality, w.variability, w.unit, w.start) == \
                (v.valueReference, v.causality, v.variability, v.unit, v.start), (key, v.name)
        platforms = {n.split("/")[1] for n in zipfile.ZipFile(path).namelist() if n.startswith("binaries/")}
        assert platforms == {"x86_64-linux"}


def _read_csv(path):
    with open(path, encoding="utf-8", newline="") as fh:
        rows = list(csv.reader(fh))
    return rows[0], np.array(rows[1:], dtype=float)


def test_fmusim_runs_each_fmi3_fmu_bare_like_its_fmi2_twin(fmus, fmus3, fmusim, tmp_path):
    """Behaviour: the reference C importer (fmusim) runs each FMI 3.0 FMU in a bare environment
    (no Python on PATH, a new HOME) with exit 0, and its outputs equal the FMI 2.0 FMU's to 1e-12."""
    env = {"HOME": str(tmp_path / "home"), "PATH": "/usr/bin:/bin"}
    (tmp_path / "home").mkdir()
    for key in SCRIPTS:
        outputs = {}
        for version, info in (("2", fmus[key]), ("3", fmus3[key])):
            out = tmp_path / f"{key}{version}.csv"
            run = subprocess.run([fmusim, "--interface-type", "cs", "--stop-time", "0.05", "--output-interval",
                                  "0.001", "--output-file", str(out), str(info["path"])],
                                 capture_output=True, text=True, env=env, timeout=600)
            assert run.returncode == 0, (key, version, run.stdout[-800:], run.stderr[-800:])
            assert "[Error]" not in run.stdout + run.stderr, (key, version, run.stdout[-800:])
            outputs[version] = _read_csv(out)
        (header2, values2), (header3, values3) = outputs["2"], outputs["3"]
        assert header2 == header3 and values2.shape == values3.shape and len(values2) > 10, key
        np.testing.assert_allclose(values3, values2, rtol=0, atol=TOLERANCE, err_msg=key)


def _plant3(info, messages):
    md = info["md"]
    fmu = FMU3Slave(guid=md.guid, unzipDirectory=info["dir"], modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName="plant3")
    fmu.instantiate(loggingOn=True, logMessage=lambda env, status, category, message: messages.append(
        (status, message.decode("utf-8", "replace"))))
    fmu.enterInitializationMode(startTime=0.0)
    fmu.exitInitializationMode()
    return fmu


def test_plant_state_round_trip_is_bit_identical(fmus3):
    """Behaviour: fmi3GetFMUState / SetFMUState and a serialized copy bring the plant back to a
    saved point: the same inputs then give bit-identical outputs (and a different input does not:
    the check can fail)."""
    info, messages = fmus3["dynamics"], []
    vr = info["vr"]
    outputs = [v.valueReference for v in info["md"].modelVariables if v.type == "Float64" and v.causality == "output"]
    fmu, t = _plant3(info, messages), 0.0
    torque = vr["wheel[1].torque"]

    def advance(t, value, n=20):
        for _ in range(n):
            fmu.setFloat64([torque], [value])
            fmu.doStep(t, 1e-3)
            t += 1e-3
        return fmu.getFloat64(outputs)
    try:
        advance(t, 300.0)
        t = 0.02
        saved = fmu.getFMUState()
        blob = fmu.serializeFMUState(saved)
        first = advance(t, 600.0)
        fmu.setFMUState(saved)
        again = advance(t, 600.0)
        restored = fmu.deserializeFMUState(blob)
        fmu.setFMUState(restored)
        from_bytes = advance(t, 600.0)
        fmu.setFMUState(saved)
        other = advance(t, -600.0)
        assert again == first and from_bytes == first
        assert other != first
        assert not [m for s, m in messages if s >= 2]
        fmu.freeFMUState(saved)
        fmu.freeFMUState(restored)
    finally:
        fmu.terminate()
        fmu.freeInstance()


def test_fmi2_and_fmi3_plants_share_a_process(fmus, fmus3):
    """Behaviour: an FMI 2.0 and an FMI 3.0 plant in one process each run their own slave class
    (both wrappers import the entry script by module name: the FMI 3.0 one is <script>_fmi3) and
    give the same outputs under the same inputs."""
    from fmu_helpers import Instance

    messages = []
    three, two = _plant3(fmus3["dynamics"], messages), Instance(fmus["dynamics"], "plant2")
    names = ["wheel[1].rate", "base.position.x", "base.position.z", "arm[1].angle"]
    try:
        t = 0.0
        for _ in range(30):
            for fmu_set in (lambda n, v: three.setFloat64([fmus3["dynamics"]["vr"][n]], [v]), two.set):
                fmu_set("wheel[1].torque", 500.0)
            three.doStep(t, 1e-3)
            two.step(1e-3)
            t += 1e-3
        assert three.getFloat64([fmus3["dynamics"]["vr"][n] for n in names]) == two.get(*names)
        assert sys.modules["ssmm_dynamics_fmi3"].SsmmDynamics is not sys.modules["ssmm_dynamics"].SsmmDynamics
        assert not hasattr(sys.modules["ssmm_dynamics"].SsmmDynamics, "get_float64")
        assert not [m for s, m in messages if s >= 2] and not two.errors()
    finally:
        three.terminate()
        three.freeInstance()
        two.close()


def test_out_of_order_call_is_refused_with_fmi3_names(fmus3):
    """Behaviour: the FMI 3.0 loader keeps the state machine: a step before
    fmi3ExitInitializationMode returns fmi3Error with one log line in FMI 3.0 terms."""
    from fmpy.fmi3 import fmi3Error

    info, messages = fmus3["pid"], []
    md = info["md"]
    fmu = FMU3Slave(guid=md.guid, unzipDirectory=info["dir"], modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName="early")
    fmu.instantiate(loggingOn=True, logMessage=lambda e, s, c, m: messages.append((s, m.decode())))
    try:
        do_step = fmu.dll.fmi3DoStep  # the raw status, not fmpy's exception
        do_step.argtypes = [ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_bool] + [ctypes.c_void_p] * 4
        do_step.restype = ctypes.c_int
        status = do_step(fmu.component, 0.0, 1e-3, True, None, None, None, None)
        assert status == fmi3Error
        assert any("fmi3DoStep refused" in m and "fmi3EnterInitializationMode" in m for s, m in messages)
    finally:
        fmu.freeInstance()


def test_three_fmu_system_on_fmi3_equals_fmi2(fmu_dir, fmus3, tmp_path):
    """Behaviour: ``ssmm run straight --fmi 3`` gives the results.csv of FMI 2.0 to 1e-12 (the
    same model, the same master; only the FMI version differs)."""
    results = {}
    for version, folder in (("2", fmu_dir), ("3", fmus3["dynamics"]["path"].parent)):
        out = tmp_path / f"run{version}"
        run = subprocess.run([sys.executable, "-m", "harness.cli", "run", "straight", "--fmi", version,
                              "--fmus", str(folder), "--no-plots", "--out", str(out)],
                             capture_output=True, text=True, timeout=900, env={**os.environ})
        assert run.returncode == 0, run.stderr[-1500:]
        results[version] = _read_csv(out / "results.csv")
    (header2, values2), (header3, values3) = results["2"], results["3"]
    assert header2 == header3 and values2.shape == values3.shape
    np.testing.assert_allclose(values3, values2, rtol=0, atol=TOLERANCE)
    assert read_model_description(str(fmus3["dynamics"]["path"])).fmiVersion == "3.0"
