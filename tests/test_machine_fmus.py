"""Every shipped machine through its own FMUs (issue #26): built from its machine file, valid
for fmpy, run by our master on the shipped ``straight`` scenario, and its SSP archive run
unchanged by OSP libcosim, agreeing with our master.

Kinds of check:

* independent tools: ``fmpy.validate_fmu`` on each FMU; OSP libcosim on the archive agrees with
  our master's run on the regression's key signals (harness.studies.regress.KEY_SIGNALS)
  within the regression band;
* physical: the machine drives forward at about its top speed times the accelerator and comes
  to rest after the joystick returns to neutral (below 1 cm/s 1.5 s later);
* the ports follow the machine file: the six-wheel machine's plant has six wheel-torque inputs
  and six wheel normal-force outputs, its drivetrain six rates in and six torques out.

The Cat 262C's FMUs are checked the same way by tests/test_ssp.py and tests/test_harness.py.
"""
import json

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from harness.cosim import ssp
from harness.cosim.experiment import run_scenario
from harness.fmu import build
from harness.scenarios import load_scenario
from harness.studies import regress
from ssmm_core.parsers import machine as machines
from test_ssp import SAMPLE, _band_failures, _libcosim_run

MACHINES = ("six_wheel_loader", "husky_a200")


@pytest.fixture(scope="module", params=MACHINES)
def built(request, tmp_path_factory):
    """(machine, FMU folder, our master's straight run folder, its SSP archive)."""
    name = request.param
    out = tmp_path_factory.mktemp(name)
    fmu_dir = out / "fmus"
    build.build_all(fmu_dir, machine=name)
    scenario = load_scenario("straight")
    run_scenario(scenario, out / "run", fmu_dir, progress=False, machine=name)
    archive = ssp.export_scenario_ssp(scenario, fmu_dir, out / "straight.ssp", machine=name)
    return name, fmu_dir, out / "run", archive


def _ports(md, causality, pattern):
    return sorted(v.name for v in md.modelVariables if v.causality == causality and pattern(v.name))


@pytest.mark.slow
def test_fmus_are_valid_and_follow_the_machine_file(built):
    name, fmu_dir, _, _ = built
    m = machines.load(name)
    n = len(m.model.wheel_bodies)
    for fmu in sorted(fmu_dir.glob("*.fmu")):
        assert validate_fmu(str(fmu)) == [], fmu.name
    plant = read_model_description(str(fmu_dir / "SsmmDynamics.fmu"))
    drive = read_model_description(str(fmu_dir / "SsmmDrivetrain.fmu"))
    assert len(_ports(plant, "input", lambda s: s.startswith("wheel[") and s.endswith("].torque"))) == n
    assert len(_ports(plant, "output", lambda s: s.startswith("wheel[") and s.endswith("].normal_force"))) == n
    assert len(_ports(drive, "input", lambda s: s.startswith("wheel[") and s.endswith("].rate"))) == n
    assert len(_ports(drive, "output", lambda s: s.startswith("wheel[") and s.endswith("].torque"))) == n
    if name == "six_wheel_loader":
        assert n == 6


@pytest.mark.slow
def test_straight_run_drives_and_stops(built):
    name, _, run_dir, _ = built
    d = regress.read_csv(run_dir / "results.csv")
    scenario = load_scenario("straight")
    t, v = d["time"], d["plant.base.velocity_world.x"]
    instants, values = scenario.joystick["linear"]
    top = int(np.argmax(values))
    t_on, t_off = float(instants[top]), float(instants[top + np.argmax(values[top:] == 0.0)])
    accelerator = float(scenario.joystick["accelerator"][1][0])
    expected = machines.load(name).params["drivetrain"]["top_speed"] * accelerator
    cruise = float(np.mean(v[(t > t_off - 1.0) & (t < t_off - 0.2)]))
    assert cruise == pytest.approx(expected, rel=0.1), (t_on, cruise, expected)
    assert np.all(np.abs(v[t >= t_off + 1.5]) < 0.01)


@pytest.mark.slow
def test_libcosim_runs_the_archive_as_our_master(built):
    pytest.importorskip("libcosimpy")
    _, _, run_dir, archive = built
    stop = load_scenario("straight").duration
    result = _libcosim_run(archive, stop)
    ours = regress.read_csv(run_dir / "results.csv")
    every = int(round(SAMPLE / (ours["time"][1] - ours["time"][0])))
    reference = ours[::every][["time", *regress.KEY_SIGNALS]]
    assert result["time"][-1] >= stop - 2 * SAMPLE
    reference = reference[reference["time"] <= result["time"][-1] + 1e-9]
    assert not _band_failures(result, reference)


@pytest.mark.slow
def test_rerun_reproduces_on_the_runs_machine(built, tmp_path):
    """Self-consistency: ``ssmm rerun`` takes the machine from run.json (not the default Cat)."""
    from harness.studies import rerun

    name, fmu_dir, run_dir, _ = built
    same, _, out = rerun.rerun(run_dir, tmp_path / "again", fmu_dir)
    assert same and json.loads((out / "run.json").read_text(encoding="utf-8"))["machine"] == name


@pytest.mark.slow
def test_sweep_runs_the_machine(built, tmp_path):
    """A 2-point load sweep of the machine on a LocalCluster (``ssmm sweep --machine``): every
    point runs on the machine's FMUs, and its run.json says which machine."""
    from harness.studies import sweep

    name, fmu_dir, _, _ = built
    rows = sweep.sweep("straight", {"load_mass": [0.0, 1.0]}, tmp_path / "sweep", fmu_dir, n_workers=1,
                       duration=0.3, progress=False, machine=name)
    assert [r["error"] for r in rows] == ["", ""]
    for r in rows:
        assert json.loads((tmp_path / "sweep" / str(r["index"]) / "run.json").read_text(encoding="utf-8"))["machine"] == name
