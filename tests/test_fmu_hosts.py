"""The FMUs in FMI hosts that are not Python processes, and the FMUs' own process hygiene.

Independent hosts: fmusim (the Modelica Association's reference C importer) and the ``ecos``
command-line tool (C++, from the ``ecospy`` wheel). What is checked, and of which kind:

* independent cross-check: each FMU gives in fmusim and in ecos the numbers fmpy gives for the
  same inputs (fmusim to 1e-9; ecos prints its CSV with six decimals, so to that resolution);
* exit: twenty consecutive processes running the plant exit with status 0 in each of fmpy,
  fmusim and ecos (pythonfmu 0.7's binary alone aborts in about half of them, see the loader);
* isolation: a host that imported another ``ssmm_core`` still gets the bundled physics;
* a broken environment is reported by name, on stderr and as a failed instantiation.

Where fmusim or ecos are missing the tests skip saying so, except under CI (``CI`` set), where
they fail: CI installs both.
"""
import os
import subprocess
import sys
import textwrap
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
from fmpy import simulate_fmu
from fmpy.util import read_csv, write_csv

from fmu_helpers import ecos, fmus, fmusim  # noqa: F401 - session fixtures

STOP, STEP = 0.3, 0.01  # s: 30 communication steps (the plant sub-steps at 1 ms)

#: per FMU: inputs as (time, value) breakpoints, linear in between (both hosts interpolate alike)
INPUTS = {
    "drivetrain": {"joystick.accelerator": [(0, 0.0), (0.1, 0.3), (STOP, 0.3)],
                   "joystick.linear": [(0, 1.0), (STOP, 1.0)],
                   "joystick.turn": [(0, 0.0), (0.2, 0.4), (STOP, 0.4)]},
    "pid": {"reference": [(0, -0.5), (STOP, -0.3)], "angle": [(0, -0.52), (STOP, -0.5)],
            "rate": [(0, 0.0), (STOP, 0.1)]},
    "dynamics": {**{f"wheel[{k}].torque": [(0, 0.0), (0.1, 593.0), (STOP, 593.0)] for k in (1, 2)},
                 **{f"wheel[{k}].torque": [(0, 0.0), (0.1, -593.0), (STOP, -593.0)] for k in (3, 4)},
                 "arm[1].torque": [(0, 15000.0), (STOP, 16500.0)]},
}


def _input_table(key, times):
    names = list(INPUTS[key])
    table = np.zeros(len(times), dtype=[("time", float)] + [(n, float) for n in names])
    table["time"] = times
    for n in names:
        t, v = zip(*INPUTS[key][n])
        table[n] = np.interp(times, t, v)
    return table


def _fmpy_run(fmu, key, **kw):
    return simulate_fmu(str(fmu), stop_time=STOP, output_interval=STEP, **kw)


def _compare(ours, theirs, outputs, atol, rtol, skip_first=False):
    # ecos writes no row for its last step (t = stop time): the rows it has must agree
    assert len(ours) - 1 <= len(theirs) <= len(ours), (len(theirs), len(ours))
    ours = ours[:len(theirs)]
    rows = slice(1, None) if skip_first else slice(None)
    np.testing.assert_allclose(theirs["time"], ours["time"], atol=1e-12)
    worst = 0.0
    for name in outputs:
        a, b = ours[name][rows], theirs[name][rows]
        np.testing.assert_allclose(b, a, atol=atol, rtol=rtol, err_msg=name)
        worst = max(worst, float(np.max(np.abs(a - b))))
    return worst


def _outputs(fmu):
    return [v.name for v in fmu["md"].modelVariables if v.causality == "output"]


@pytest.mark.slow
@pytest.mark.parametrize("key", ["drivetrain", "pid", "dynamics"])
def test_fmusim_gives_fmpys_numbers(fmus, fmusim, key, tmp_path):  # noqa: F811
    """Independent host: fmusim (C) with inputs from a CSV = fmpy with the same inputs, to 1e-9."""
    fmu = fmus[key]
    # every input's breakpoints: the table is piecewise linear as given, hosts interpolate
    table = _input_table(key, np.unique([t for points in INPUTS[key].values() for t, _ in points]))
    write_csv(tmp_path / "in.csv", table)
    run = subprocess.run([fmusim, "--interface-type", "cs", "--stop-time", str(STOP),
                          "--output-interval", str(STEP), "--input-file", str(tmp_path / "in.csv"),
                          "--output-file", str(tmp_path / "out.csv"), str(fmu["path"])],
                         capture_output=True, text=True, timeout=300, env=_host_env())
    assert run.returncode == 0, run.stdout + run.stderr
    theirs = read_csv(tmp_path / "out.csv")
    ours = _fmpy_run(fmu["path"], key, input=table)
    _compare(ours, theirs, _outputs(fmu), atol=1e-9, rtol=1e-9)


def _ecos_scenario(key, path):
    """An ecos scenario that sets each input to its value at t = 0 (constant inputs)."""
    rows = "\n".join(f'    <ecos:variable id="instance::{n}"><ecos:real value="{v[0][1]!r}"/></ecos:variable>'
                     for n, v in INPUTS[key].items())
    path.write_text(textwrap.dedent(f"""\
        <?xml version="1.0" encoding="UTF-8"?>
        <ecos:Scenario xmlns:ecos="http://github.com/Ecos-platform/libecos/resources/schema/ScenarioConfig">
          <ecos:action t="0">
        {rows}
          </ecos:action>
        </ecos:Scenario>
        """), encoding="utf-8")


def _read_ecos_csv(path):
    """The numbers of ecos's CSV (``iterations, time, instance::name[REAL], ...``) by name."""
    import csv

    with open(path, newline="") as fh:
        header, *rows = list(csv.reader(fh, skipinitialspace=True))
    keep = [i for i, h in enumerate(header) if h in ("iterations", "time") or h.endswith(("[REAL]", "[INT]"))]
    names = [header[i].split("::", 1)[-1].rsplit("[", 1)[0] if "::" in header[i] else header[i] for i in keep]
    data = np.array([[float(row[i]) for i in keep] for row in rows])
    return np.rec.fromarrays(data.T, names=names)


@pytest.mark.slow
@pytest.mark.parametrize("key", ["drivetrain", "pid", "dynamics"])
def test_ecos_gives_fmpys_numbers(fmus, ecos, key, tmp_path):  # noqa: F811
    """Independent host: the ecos CLI (C++) with constant inputs = fmpy with the same inputs.

    ecos sets scenario inputs after initialisation, so the first row (t = 0) is compared only
    for outputs without direct feedthrough; its CSV has six decimals: compared to 5e-7."""
    fmu = fmus[key]
    _ecos_scenario(key, tmp_path / "scenario.xml")
    run = subprocess.run([ecos, "simulate", "--path", str(fmu["path"]), "--stopTime", str(STOP),
                          "--stepSize", str(STEP), "--scenarioConfig", str(tmp_path / "scenario.xml")],
                         capture_output=True, text=True, timeout=300, cwd=tmp_path, env=_host_env())
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    theirs = _read_ecos_csv(tmp_path / f"{fmu['md'].coSimulation.modelIdentifier}.csv")
    ours = _fmpy_run(fmu["path"], key, start_values={n: v[0][1] for n, v in INPUTS[key].items()})
    _compare(ours, theirs, _outputs(fmu), atol=5.1e-7, rtol=0, skip_first=key == "pid")


def _host_env(**extra):
    """The environment of a host process: this one's without PYTHONPATH (the FMU finds its own)."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env.update(extra)
    return env


_FMPY_RUN = textwrap.dedent("""
    import sys
    from fmpy import simulate_fmu
    r = simulate_fmu(sys.argv[1], stop_time=0.05, output_interval=0.01,
                     start_values={"wheel[1].torque": 593.0})
    print(repr(float(r["base.position.x"][-1])))
""")


@pytest.mark.slow
@pytest.mark.parametrize("host", ["fmpy", "fmusim", "ecos"])
def test_twenty_plant_runs_exit_cleanly(fmus, host, request, tmp_path):  # noqa: F811
    """Exit: 20 processes that each run the plant FMU all exit 0 (none aborts in teardown)."""
    plant = str(fmus["dynamics"]["path"])
    if host == "fmpy":
        (tmp_path / "run.py").write_text(_FMPY_RUN, encoding="utf-8")
        cmd = [sys.executable, str(tmp_path / "run.py"), plant]
    elif host == "fmusim":
        cmd = [request.getfixturevalue("fmusim"), "--interface-type", "cs", "--stop-time", "0.05",
               "--output-interval", "0.01", "--output-file", "out{i}.csv", plant]
    else:
        cmd = [request.getfixturevalue("ecos"), "simulate", "--path", plant, "--stopTime", "0.1",
               "--stepSize", "0.01", "--noCsv"]

    def run(i):
        return subprocess.run([c.format(i=i) for c in cmd], capture_output=True, text=True,
                              timeout=300, cwd=tmp_path, env=_host_env())

    with ThreadPoolExecutor(2) as pool:
        runs = list(pool.map(run, range(20)))
    bad = [(r.returncode, r.stderr[-500:]) for r in runs if r.returncode != 0]
    assert not bad, f"{len(bad)} of 20 {host} runs failed: {bad[:3]}"


_STUB_CORE = {  # a different ssmm_core a host may have imported: wrong numbers, or an error
    "__init__.py": "STUB = True\n",
    "components/__init__.py": "",
    "components/drivetrain.py": textwrap.dedent("""
        class Drivetrain:
            def __init__(self, *a):
                pass
            def step(self, torques, *a):
                import numpy as np
                return np.full(4, -1.0)   # wrong numbers
    """),
    "components/plant.py": "raise RuntimeError('the host\\'s ssmm_core must not be used by the FMU')\n",
}


def test_host_ssmm_core_does_not_replace_the_bundled_one(fmus, tmp_path):  # noqa: F811
    """Isolation: with another ssmm_core imported by the host, the FMUs compute as without it."""
    stub = tmp_path / "stub" / "ssmm_core"
    stub.mkdir(parents=True)
    for name, text in _STUB_CORE.items():
        (stub / name).parent.mkdir(parents=True, exist_ok=True)
        (stub / name).write_text(text, encoding="utf-8")
    script = textwrap.dedent(f"""
        import sys
        import ssmm_core, ssmm_core.components.drivetrain
        assert ssmm_core.STUB
        from fmpy import simulate_fmu
        d = simulate_fmu({str(fmus["drivetrain"]["path"])!r}, stop_time=0.1, output_interval=0.01,
                         start_values={{"joystick.accelerator": 0.3, "joystick.linear": 1.0, "model": "torque"}})
        p = simulate_fmu({str(fmus["dynamics"]["path"])!r}, stop_time=0.02, output_interval=0.01)
        print(repr(float(d["wheel[1].torque"][-1])), repr(float(p["contact.total_normal_force"][-1])))
        print(sorted(m for m in sys.modules if m.startswith("ssmm_core")))
    """)
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300,
                         cwd=tmp_path, env=_host_env(PYTHONPATH=str(stub.parent)))
    assert run.returncode == 0, run.stderr[-3000:]
    values, modules = run.stdout.strip().splitlines()[-2:]
    torque, normal = map(float, values.split())
    assert torque == pytest.approx(592.92)  # 0.3 x 1976.4 N.m, reached in 0.06 s
    reference = simulate_fmu(str(fmus["dynamics"]["path"]), stop_time=0.02, output_interval=0.01)
    assert normal == reference["contact.total_normal_force"][-1]
    assert any(m.startswith("ssmm_core_") for m in eval(modules))  # the private, bundled copy


def _broken_numba(folder):
    """A site-packages folder whose numba fails to import (its llvmlite is 'missing')."""
    (folder / "numba").mkdir(parents=True)
    (folder / "numba" / "__init__.py").write_text(
        "raise ModuleNotFoundError(\"No module named 'llvmlite'\", name='llvmlite')\n", encoding="utf-8")
    return folder


def test_missing_module_reported_by_fmusim(fmus, fmusim, tmp_path):  # noqa: F811
    """A broken environment in a C host: a readable message naming the module, failed run."""
    env = _host_env(SSMM_FMU_SITE_PACKAGES=str(_broken_numba(tmp_path / "site")))
    run = subprocess.run([fmusim, "--interface-type", "cs", "--stop-time", "0.01", "--output-file",
                          str(tmp_path / "o.csv"), str(fmus["dynamics"]["path"])],
                         capture_output=True, text=True, timeout=120, env=env)
    assert run.returncode not in (0, -11, 139, -6, 134), run.returncode  # failed, not crashed
    assert "Python module 'llvmlite' not found" in run.stderr, run.stderr[-2000:]
    assert "prefix" in run.stderr and "SSMM_FMU_SITE_PACKAGES" in run.stderr


def test_missing_module_fails_instantiation_in_fmpy(fmus, tmp_path):  # noqa: F811
    """The same in a Python host: fmi2Instantiate fails (fmpy raises), message on stderr."""
    script = textwrap.dedent(f"""
        from fmpy import simulate_fmu
        try:
            simulate_fmu({str(fmus["dynamics"]["path"])!r}, stop_time=0.01)
        except Exception as exc:
            print("INSTANTIATION FAILED:", exc)
    """)
    env = _host_env(SSMM_FMU_SITE_PACKAGES=str(_broken_numba(tmp_path / "site")))
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         timeout=120, env=env, cwd=tmp_path)
    assert run.returncode == 0, run.stderr[-2000:]
    assert "INSTANTIATION FAILED" in run.stdout
    assert "Python module 'llvmlite' not found" in run.stderr


def test_unloadable_libpython_says_what_to_set(fmus, fmusim, tmp_path):  # noqa: F811
    """A C host on a machine whose libpython is elsewhere: the loader names SSMM_LIBPYTHON."""
    env = _host_env(SSMM_LIBPYTHON=str(tmp_path / "nowhere" / "libpython3.so"))
    run = subprocess.run([fmusim, "--interface-type", "cs", "--stop-time", "0.01", "--output-file",
                          str(tmp_path / "o.csv"), str(fmus["drivetrain"]["path"])],
                         capture_output=True, text=True, timeout=60, env=env)
    assert run.returncode not in (0, -11, 139), run.returncode
    assert "cannot load libpython from SSMM_LIBPYTHON=" in run.stderr, run.stderr


def test_build_without_a_c_compiler_keeps_pythonfmus_binary(tmp_path, monkeypatch, capsys):
    """Without a compiler the build warns and ships pythonfmu's binary, which runs in fmpy."""
    import json
    import zipfile

    from harness.fmu import build, native

    monkeypatch.setattr(native, "find_compiler", lambda: None)
    fmu = build.build_fmu(build.FMU_SRC / "ssmm_drivetrain.py", tmp_path)
    assert "no C compiler" in capsys.readouterr().err
    with zipfile.ZipFile(fmu) as z:
        names = set(z.namelist())
        manifest = json.loads(z.read("resources/ssmm_fmu.json"))
    assert "binaries/linux64/SsmmDrivetrain.so" in names
    assert f"binaries/linux64/{native.WRAPPER_NAME}" not in names and manifest["loader"] is False
    res = simulate_fmu(str(fmu), stop_time=0.1, output_interval=0.01,
                       start_values={"joystick.accelerator": 0.3, "joystick.linear": 1.0, "model": "torque"})
    assert res["wheel[1].torque"][-1] == pytest.approx(592.92)


def test_built_fmu_has_the_loader_and_its_manifest(fmus):  # noqa: F811
    """The default build: loader at <model>.so, pythonfmu's binary beside it, a manifest that
    records the build's Python (what the loader and _fmu_bundle read)."""
    import json
    import zipfile

    from harness.fmu import native

    with zipfile.ZipFile(fmus["dynamics"]["path"]) as z:
        names = set(z.namelist())
        manifest = json.loads(z.read("resources/ssmm_fmu.json"))
    assert {"binaries/linux64/SsmmDynamics.so", f"binaries/linux64/{native.WRAPPER_NAME}"} <= names
    assert manifest["loader"] is True and manifest["model_identifier"] == "SsmmDynamics"
    assert manifest["python"]["version"] == f"{sys.version_info[0]}.{sys.version_info[1]}"
    assert sys.prefix == manifest["python"]["prefix"] and len(manifest["digest"]) == 16


def test_bundle_digest_covers_the_parameter_file(tmp_path):
    """The FMU's copy of ssmm_core is cached per digest (_fmu_bundle): an edit of a data file
    (the parameter file) must change the digest, or a rebuilt FMU would run the cached copy's
    old parameters. Compiled caches do not count. (Found when a parameter edit reached the
    FMU-free runner but not the FMUs.)"""
    from harness.fmu import build

    pkg = tmp_path / "ssmm_core"
    (pkg / "data").mkdir(parents=True)
    (pkg / "__pycache__").mkdir()
    (pkg / "model.py").write_text("X = 1\n", encoding="utf-8")
    (pkg / "data" / "cat262c.toml").write_text("mu = 0.55\n", encoding="utf-8")
    before = build._digest([pkg])
    (pkg / "__pycache__" / "model.cpython-311.pyc").write_bytes(b"\0")
    assert build._digest([pkg]) == before
    (pkg / "data" / "cat262c.toml").write_text("mu = 0.65\n", encoding="utf-8")
    assert build._digest([pkg]) != before
