"""The self-contained SSP archive of a scenario (harness.cosim.ssp, ``ssmm export-ssp``).

Kinds of check:

* independent tools: the archive of the straight, in-place turn and slope scenarios runs
  unchanged in OSP libcosim (libcosimpy), in Ecos (its Python API and its ``ecos`` CLI) and in
  our master, and all agree with our master on the key signals of the regression
  (harness.studies.regress.KEY_SIGNALS) within the regression band over the whole run;
* independent schema: the SSD validates against the SSP 1.0 XSDs fmpy ships;
* self-consistency (guards against change): our master on the archive gives the numbers of the
  ordinary run with system inputs (the signal FMU plays exactly the scenario's inputs);
* the archive holds no absolute path and runs after being copied elsewhere; fmpy's own
  ``simulate_ssp`` fails at the first step for the reason the module documents;
* FMI 3.0 (``ssmm export-ssp --fmi 3``): Ecos runs the archive of the FMI 3.0 FMUs and gives the
  FMI 2.0 archive's key signals within the same regression band; libcosimpy cannot load an
  FMI 3.0 FMU (it dies in a subprocess; the docs say so).
"""
import csv
import shutil
import signal
import subprocess
import sys
import textwrap
import zipfile

import numpy as np
import pytest

from fmu_helpers import ecos, fmu_dir, fmus, fmus3  # noqa: F401 - session fixtures
from harness import cli
from harness.studies import regress
from harness.cosim import ssp
from harness.cosim.experiment import run_scenario
from harness.scenarios import load_scenario

TOOL_SCENARIOS = ("straight", "turn", "slope")
SAMPLE = regress.REFERENCE_INTERVAL  # s between compared samples


@pytest.fixture(scope="module")
def archives(fmu_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("ssp")
    return {name: ssp.export_scenario_ssp(load_scenario(name), fmu_dir, out / f"{name}.ssp")
            for name in (*TOOL_SCENARIOS, "step")}


@pytest.fixture(scope="module")
def master_runs(archives, tmp_path_factory):
    """Our master on each archive, sampled every SAMPLE s: the reference of the tool checks."""
    runs = {}
    for name in TOOL_SCENARIOS:
        out = tmp_path_factory.mktemp(f"master_{name}")
        ssp.run_ssp(archives[name], out)
        data = regress.read_csv(out / "results.csv")
        every = int(round(SAMPLE / 0.005))
        runs[name] = data[::every][["time", *regress.KEY_SIGNALS]]
    return runs


def _band_failures(result, reference):
    return [(s, frac, excess) for s, frac, excess in regress.compare(result, reference) if frac > 0]


def _table(times, columns: dict):
    out = np.zeros(len(times), dtype=[("time", float)] + [(n, float) for n in columns])
    out["time"] = times
    for n, v in columns.items():
        out[n] = v
    return out


# -- the archive ----------------------------------------------------------------------------
def test_archive_is_self_contained_and_valid(archives, fmu_dir):
    for name, path in archives.items():
        ssp.validate_ssd(path)  # SSP 1.0 SSD schema + each inline ssv:ParameterSet
        root = ssp._ssd_root(path)
        system = root.find("ssd:System", ssp.NS)
        assert system.find("ssd:Connectors", ssp.NS) is None  # nothing at the system boundary
        for c in system.iterfind("ssd:Connections/ssd:Connection", ssp.NS):
            assert c.get("startElement") and c.get("endElement")
        for connector in root.iterfind(".//ssd:Component/ssd:Connectors/ssd:Connector", ssp.NS):
            real = connector.find("ssc:Real", ssp.NS)
            assert real is None or real.get("unit"), connector.get("name")  # units on every Real
        sets = root.findall(".//ssv:ParameterSet", ssp.NS)
        assert sets and {s.get("name") for s in sets} == {ssp.PARAMETER_SET}
        experiment = ssp.default_experiment(path)
        assert experiment == {"start": 0.0, "stop": load_scenario(name).duration, "step": 0.001}
        fixed = root.find("ssd:DefaultExperiment/ssd:Annotations/ssc:Annotation/osp:Algorithm/"
                          "osp:FixedStepAlgorithm", ssp.NS)
        assert float(fixed.get("baseStepSize")) == 0.001
        with zipfile.ZipFile(path) as zf:
            text = zf.read(ssp.SSD_NAME).decode()
            assert sorted(zf.namelist()) == [ssp.SSD_NAME] + sorted(
                f"resources/{f}" for f in ("SsmmArmPid.fmu", "SsmmDrivetrain.fmu", "SsmmDynamics.fmu", "SsmmSignals.fmu"))
        assert 'xmlns:osp="http://opensimulationplatform.com/SSP/OSPAnnotations"' in text.split(">")[1]
        assert str(fmu_dir) not in text and str(path.parent) not in text and "terrain_file" not in text
        assert not any(v.startswith("/") for v in (p.get("value", "") for p in root.iter()))
    params, _ = ssp.read_ssp(archives["step"])
    assert "[[plane]]" in params.component("plant").parameters["terrain"]  # the terrain as text


def test_archive_runs_after_being_copied(archives, tmp_path):
    copy = tmp_path / "elsewhere" / "moved.ssp"
    copy.parent.mkdir()
    shutil.copy(archives["step"], copy)
    result = ssp.run_ssp(copy, tmp_path / "run", stop_time=0.2)
    data = regress.read_csv(result.csv)
    assert data["time"][-1] == pytest.approx(0.2)
    assert np.all(np.isfinite(data["plant.contact.total_normal_force"]))


def test_master_on_the_archive_equals_the_ordinary_run(archives, fmu_dir, master_runs, tmp_path):
    """Self-consistency: the signal FMU plays the scenario's inputs exactly."""
    run_scenario(load_scenario("turn"), tmp_path, fmu_dir, progress=False)
    direct = regress.read_csv(tmp_path / "results.csv")
    ours = master_runs["turn"]
    for s in regress.KEY_SIGNALS:
        np.testing.assert_allclose(ours[s], np.interp(ours["time"], direct["time"], direct[s]),
                                   rtol=1e-9, atol=1e-9, err_msg=s)


def test_fmpys_simulate_ssp_fails_at_the_first_step(archives):
    """fmpy starts every connector at 0: the plant refuses the terrain normal (0, 0, 0)."""
    from fmpy.ssp.simulation import simulate_ssp

    with pytest.raises(Exception, match="status 2"):
        simulate_ssp(str(archives["straight"]), stop_time=0.01, step_size=0.001)


def test_read_ssp_refuses_what_it_cannot_run(tmp_path, fmu_dir):
    bad = tmp_path / "bad.ssp"
    bad.write_text("not a zip", encoding="utf-8")
    with pytest.raises(ssp.SspError, match="not an SSP archive"):
        ssp.read_ssp(bad)
    from harness.cosim.system import ssmm_system
    with pytest.raises(ssp.SspError, match="inputs at its boundary"):
        ssp.export_ssp(ssmm_system(), fmu_dir, tmp_path / "open.ssp")


def test_cli_export_ssp(fmu_dir, tmp_path, capsys):
    out = tmp_path / "straight.ssp"
    assert cli.main(["export-ssp", "straight", "--out", str(out), "--fmus", str(fmu_dir)]) == 0
    ssp.validate_ssd(out)
    assert str(out) in capsys.readouterr().out


# -- independent SSP tools ------------------------------------------------------------------
def _component_variable(signal):
    return signal.split(".", 1)


def _libcosim_run(path, stop):
    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    log_output_level(CosimLogLevel.ERROR)
    execution = CosimExecution.from_ssp_file(str(path))  # the step from the OSP annotation
    slaves = {s.name.decode(): s.index for s in execution.slave_infos()}
    refs = {}
    observer = CosimObserver.create_time_series(buffer_size=int(round(stop / 0.001)) + 10)
    execution.add_observer(observer)
    for signal in regress.KEY_SIGNALS:
        comp, var = _component_variable(signal)
        refs[signal] = (slaves[comp], {v.name.decode(): v.reference
                                       for v in execution.slave_variables(slaves[comp])}[var])
        observer.start_time_series(*refs[signal], CosimVariableType.REAL)
    assert execution.simulate_until(int(round(stop * 1e9)))
    columns, times = {}, None
    for signal, (slave, ref) in refs.items():
        t_ns, _, values = observer.time_series_real_samples(slave, ref, from_step=0, sample_count=10**6)
        columns[signal], times = values, np.array(t_ns) * 1e-9
    return _table(times, columns)


def _ecos_api_run(path, stop, step=0.001):
    from ecospy import EcosSimulation

    sim = EcosSimulation(step_size=step, ssp_path=str(path))
    try:
        sim.init(parameter_set=ssp.PARAMETER_SET)
        rows = []
        while sim.get_time() < stop - 1e-9:
            rows.append([sim.get_time()] + [sim.get_real("::".join(_component_variable(s)))
                                            for s in regress.KEY_SIGNALS])
            sim.step(int(round(SAMPLE / step)))
        sim.terminate()
    finally:
        sim.free()
    data = np.array(rows)
    return _table(data[:, 0], {s: data[:, k + 1] for k, s in enumerate(regress.KEY_SIGNALS)})


def _ecos_cli_run(ecos, path, stop, folder):
    config = folder / "csv.xml"
    components = {}
    for s in regress.KEY_SIGNALS:
        comp, var = _component_variable(s)
        components.setdefault(comp, []).append(var)
    body = "".join(f'<ecos:component name="{c}">' + "".join(f'<ecos:variable name="{v}"/>' for v in vs)
                   + "</ecos:component>" for c, vs in components.items())
    config.write_text('<?xml version="1.0" encoding="UTF-8"?><ecos:CsvConfig xmlns:ecos='
                      '"http://github.com/Ecos-platform/libecos/resources/schema/CsvConfig" decimationFactor='
                      f'"{int(round(SAMPLE / 0.001))}"><ecos:components>{body}</ecos:components></ecos:CsvConfig>', encoding="utf-8")
    run = subprocess.run([ecos, "simulate", "--path", str(path), "--stopTime", repr(stop), "--stepSize", "0.001",
                          "--parameterSet", ssp.PARAMETER_SET, "--csvConfig", str(config)],
                         capture_output=True, text=True, timeout=900, cwd=folder)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    with open(folder / f"{path.stem}.csv", newline="") as fh:
        header, *rows = list(csv.reader(fh, skipinitialspace=True))
    names = {f"{h.split('::')[0]}.{h.split('::')[1].rsplit('[', 1)[0]}": i for i, h in enumerate(header) if "::" in h}
    data = np.array([[float(x) for x in row] for row in rows])
    return _table(data[:, header.index("time")], {s: data[:, names[s]] for s in regress.KEY_SIGNALS})


@pytest.mark.slow
@pytest.mark.parametrize("name", TOOL_SCENARIOS)
@pytest.mark.parametrize("tool", ["libcosim", "ecos-api", "ecos-cli"])
def test_independent_tools_agree_with_our_master(tool, name, archives, master_runs, request, tmp_path):
    """libcosim and Ecos run the unchanged archive; the key signals stay in the regression band
    of our master's run over the whole scenario."""
    path, stop = archives[name], load_scenario(name).duration
    if tool == "libcosim":
        pytest.importorskip("libcosimpy")
        result = _libcosim_run(path, stop)
    elif tool == "ecos-api":
        pytest.importorskip("ecospy")
        result = _ecos_api_run(path, stop)
    else:
        result = _ecos_cli_run(request.getfixturevalue("ecos"), path, stop, tmp_path)
    reference = master_runs[name]
    assert result["time"][-1] >= stop - 2 * SAMPLE
    reference = reference[reference["time"] <= result["time"][-1] + 1e-9]
    assert not _band_failures(result, reference)


#: the communication step of the archives the independent masters must reproduce exactly (#25)
LONG_STEP = 0.01


@pytest.fixture(scope="module")
def long_step_archives(fmu_dir, tmp_path_factory):
    """The straight and turn archives exported at a 10 ms step, with our master's run of each."""
    out, runs = tmp_path_factory.mktemp("ssp_10ms"), {}
    for name in ("straight", "turn"):
        scenario = load_scenario(name)
        scenario.step = LONG_STEP
        path = ssp.export_scenario_ssp(scenario, fmu_dir, out / f"{name}.ssp")
        ssp.run_ssp(path, out / name)
        runs[name] = (path, regress.read_csv(out / name / "results.csv"))
    return runs


def _largest_relative_difference(result, reference, signals=regress.KEY_SIGNALS) -> float:
    """max over the key signals of max |result - reference| at the common sample times, over
    the signal's largest magnitude (ABS_FLOOR for a signal that stays at round-off, the
    straight's y and yaw)."""
    times = np.round(reference["time"] / LONG_STEP).astype(int)
    at = {k: i for i, k in enumerate(times)}
    rows = [at[k] for k in np.round(result["time"] / LONG_STEP).astype(int)]
    worst = 0.0
    for signal in signals:
        ref = reference[signal][rows]
        scale = max(np.abs(reference[signal]).max(), regress.ABS_FLOOR / 1e-6)
        worst = max(worst, np.abs(result[signal] - ref).max() / scale)
    return worst


@pytest.mark.slow
@pytest.mark.parametrize("name", ["straight", "turn"])
@pytest.mark.parametrize("tool", ["libcosim", "ecos-api"])
def test_independent_masters_reproduce_ours_at_a_10ms_step(tool, name, long_step_archives):
    """Independent masters: the archive exported at 10 ms runs in libcosim and Ecos at its step
    and every key signal equals our master's to 1e-6 of its magnitude over the whole run (the
    drive's loop inside its step makes the result depend on the exchange only, which the three
    masters make the same way). Ecos reads the PID's direct-feedthrough torque after passing the
    plant's new arm state on (its value with the integral and the arm at t), ours and libcosim's
    before (the torque applied over the step from t, on the arm at t - h): that signal is
    compared with libcosim only; the plant's trajectory under it agrees in all three."""
    path, ours = long_step_archives[name]
    stop = load_scenario(name).duration
    signals = regress.KEY_SIGNALS
    if tool == "libcosim":
        pytest.importorskip("libcosimpy")
        result = _libcosim_run(path, stop)
    else:
        pytest.importorskip("ecospy")
        result = _ecos_api_run(path, stop, LONG_STEP)
        signals = tuple(s for s in signals if s != "pid.torque")
    assert result["time"][-1] >= stop - 2 * SAMPLE
    assert _largest_relative_difference(result, ours, signals) <= 1e-6


# -- FMI 3.0 ---------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def archive3(fmus3, tmp_path_factory):  # noqa: F811
    """The straight scenario's archive of the FMI 3.0 FMUs, written by ``ssmm export-ssp --fmi 3``."""
    out = tmp_path_factory.mktemp("ssp3") / "straight.ssp"
    folder = fmus3["dynamics"]["path"].parent
    assert cli.main(["export-ssp", "straight", "--fmi", "3", "--fmus", str(folder), "--out", str(out)]) == 0
    return out


def test_fmi3_archive_is_valid_and_holds_fmi3_fmus(archive3, archives, tmp_path):
    """Behaviour: the FMI 3.0 archive validates against the SSP 1.0 schemas (Float64 and Int32
    written as SSP's Real and Integer), every FMU in it is an FMI 3.0 FMU, and our master on it
    gives the FMI 2.0 archive's results.csv to 1e-12 (0.2 s)."""
    from fmpy import read_model_description

    ssp.validate_ssd(archive3)
    root = ssp._ssd_root(archive3)
    kinds = {c.find("*").tag.split("}")[1] for c in root.iterfind(".//ssd:Connector", ssp.NS)}
    assert kinds <= {"Real", "Integer", "Boolean", "String"} and "Real" in kinds
    with zipfile.ZipFile(archive3) as zf:
        fmus_in = [n for n in zf.namelist() if n.endswith(".fmu")]
        folder = archive3.parent / "x"
        zf.extractall(folder)
    assert len(fmus_in) == 4
    assert {read_model_description(str(folder / n)).fmiVersion for n in fmus_in} == {"3.0"}
    for version, path in (("2", archives["straight"]), ("3", archive3)):
        ssp.run_ssp(path, tmp_path / version, stop_time=0.2)
    two, three = (regress.read_csv(tmp_path / v / "results.csv") for v in "23")
    assert two.dtype.names == three.dtype.names and len(two) == len(three) > 10
    for name in two.dtype.names:
        np.testing.assert_allclose(three[name], two[name], rtol=0, atol=1e-12, err_msg=name)


@pytest.mark.slow
def test_ecos_on_the_fmi3_archive_equals_the_fmi2_archive(archive3, archives, master_runs):
    """Independent master: Ecos runs the FMI 3.0 archive; its key signals lie within the
    regression band of Ecos on the FMI 2.0 archive and of our master's run (the band the FMI 2.0
    tool checks use; the same compiled model, so the difference measured is 0)."""
    pytest.importorskip("ecospy")
    stop = load_scenario("straight").duration
    three, two = _ecos_api_run(archive3, stop), _ecos_api_run(archives["straight"], stop)
    assert three["time"][-1] >= stop - 2 * SAMPLE and len(three) == len(two)
    assert not _band_failures(three, two)
    reference = master_runs["straight"]
    assert not _band_failures(three, reference[reference["time"] <= three["time"][-1] + 1e-9])


LIBCOSIM_LOAD = textwrap.dedent("""
    import os, sys
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimSlave import CosimLocalSlave
    log_output_level(CosimLogLevel.ERROR)
    execution = CosimExecution.from_step_size(step_size=10**6)
    slave = CosimLocalSlave(fmu_path=sys.argv[1], instance_name="x")
    print("loaded", execution.add_local_slave(local_slave=slave), flush=True)
    os._exit(0)  # libcosimpy 0.0.6 also crashes tearing down an execution that never ran
""")


def test_libcosim_cannot_load_an_fmi3_fmu(fmus, fmus3):  # noqa: F811
    """Behaviour of a host (what docs/fmu-guide.md states): libcosimpy loads the FMI 2.0 signals
    FMU but dies loading the FMI 3.0 one (libcosimpy 0.0.6: SIGSEGV), in a subprocess. Fails once
    a libcosimpy loads FMI 3.0: then the docs and ``ssmm bench`` must change."""
    pytest.importorskip("libcosimpy")
    runs = {v: subprocess.run([sys.executable, "-c", LIBCOSIM_LOAD, str(f["signals"]["path"])],
                              capture_output=True, text=True, timeout=300)
            for v, f in (("2", fmus), ("3", fmus3))}
    assert runs["2"].returncode == 0 and "loaded" in runs["2"].stdout, runs["2"].stderr[-500:]
    assert runs["3"].returncode == -signal.SIGSEGV and "loaded" not in runs["3"].stdout, runs["3"].returncode
