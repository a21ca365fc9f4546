"""The FMU-free runner (harness.cosim.core_run) and the FMU co-simulation run the same system.

Both are built from :func:`harness.cosim.experiment.system_for`, and the FMUs and the core runner read
the parameter values with the same ``ssmm_core`` constructors (``plant.parameters_from_values``,
``drivetrain.drivetrain_from_parameters``, ``arm_pid.pid_from_parameters``), so every override
reaches both. Checked on every shipped scenario and on one with drivetrain and PID overrides:
the key signals of the regression (harness.studies.regress) stay in the regression band of the FMU run.
A self-consistency check (one code path with and without FMI), not an independent one.
"""
import dataclasses

import numpy as np
import pytest

from fmu_helpers import fmus  # noqa: F401 - session fixture
from harness.cosim import core_run
from harness.studies import regress
from harness.cosim.experiment import run_scenario
from harness.scenarios import list_scenarios, load_scenario


def _overridden():
    """The in-place turn with a slower ramp, a lower Tmax and hand-set PID gains."""
    sc = load_scenario("turn")
    return dataclasses.replace(sc, name="turn_overrides", drivetrain={"rise_time": 0.5, "t_max": 1500.0},
                               pid={**sc.pid, "use_thesis_gains": False, "Kp": 4.0e4, "Kd": 4.0e4,
                                    "Ki": 1.0e4})


CASES = {name: (lambda name=name: load_scenario(name)) for name in list_scenarios()}
CASES["turn_overrides"] = _overridden


def _as_results(core):
    return np.rec.fromarrays([core["time"], *[core[s] for s in regress.KEY_SIGNALS if not s.startswith("drivetrain.")]],
                             names=["time", *[s for s in regress.KEY_SIGNALS if not s.startswith("drivetrain.")]])


@pytest.mark.slow
@pytest.mark.parametrize("case", list(CASES))
def test_core_run_agrees_with_the_fmu_run(case, fmus, tmp_path):  # noqa: F811
    scenario = CASES[case]()
    fmu_dir = fmus["dynamics"]["path"].parent
    run_scenario(scenario, tmp_path, fmu_dir, progress=False)
    fmu = regress.read_csv(tmp_path / "results.csv")
    core, _ = core_run.run_core(scenario)
    every = int(round(regress.REFERENCE_INTERVAL / scenario.record_interval))
    signals = [s for s in regress.KEY_SIGNALS if not s.startswith("drivetrain.")]
    reference = fmu[::every][["time", *signals]]
    outside = [row for row in regress.compare(_as_results(core), reference) if row[1] > 0]
    assert not outside, outside
    if case == "turn_overrides":  # the overrides changed the run: they reached both runners
        plain, _ = core_run.run_core(load_scenario("turn"))
        assert abs(plain["plant.base.yaw"][-1] - core["plant.base.yaw"][-1]) > 0.05
