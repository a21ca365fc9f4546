"""The FMU-free run's compiled loop (harness.cosim.core_loop) against its Python loop.

``run_core`` steps the components through their compiled steps (the FMUs' cfuncs) from one
compiled loop; with ``record_contacts`` it steps them from Python (``_python_steps``, the
components' in-place entry points). Behaviour: both give the same outputs to the bit (the same
kernels on the same buffers, in the same order) on machines with one and two arm PIDs, at the
explicit and the implicit plant step, and a refused step ends both with the same error.
"""
import dataclasses
from pathlib import Path

import numpy as np
import pytest

from harness.cosim import core_run
from harness.cosim.master import Diverged
from harness.scenarios import load_scenario

SCENARIOS = Path(__file__).resolve().parents[1] / "harness" / "scenarios"


def _both(scenario, **kw):
    compiled, _ = core_run.run_core(scenario, **kw)
    python, extra = core_run.run_core(scenario, record_contacts=True, **kw)
    assert "contact_normal" in extra
    return compiled, python


@pytest.mark.parametrize("name, machine, integrator, step", [
    ("straight", None, None, None),
    ("turn", None, ("implicit_euler", 0.01), 0.01),
    ("straight", "husky_a200", None, None),  # two PIDs, the second on a fixed reference
    ("step", None, ("implicit_euler", 0.005), 0.005),
])
def test_compiled_loop_gives_the_python_loops_outputs(name, machine, integrator, step):
    """Behaviour: every output column and PID torque equal to the bit, at the same times."""
    scenario = dataclasses.replace(load_scenario(name, machine), duration=2.0)
    if integrator:
        scenario.plant["integrator"], scenario.plant["internal_step"] = integrator
    compiled, python = _both(scenario, step=step, machine=machine)
    assert compiled.keys() == python.keys()
    interval = max(scenario.record_interval, step or scenario.step)  # each step at most
    assert len(compiled["time"]) == int(round(2.0 / interval)) + 1
    for key in python:
        np.testing.assert_array_equal(compiled[key], python[key], err_msg=key)
    assert np.ptp(compiled["plant.base.position.x"]) > 0.0 or name == "turn"  # the machine moved


def test_a_refused_step_says_the_same_in_both_loops(tmp_path):
    """Behaviour: a diverging run (a 1e308 deg arm reference) stops with the same Diverged
    error, at the same time and last good state, in the compiled and the Python loop."""
    text = (SCENARIOS / "straight.toml").read_text(encoding="utf-8")
    path = tmp_path / "far.toml"
    path.write_text(text.replace('reference = "-30 deg"', 'reference = "1e308 deg"'), encoding="utf-8")
    scenario = load_scenario(path)
    errors = []
    for record_contacts in (False, True):
        with pytest.raises(Diverged) as info:
            core_run.run_core(scenario, record_contacts=record_contacts)
        errors.append((str(info.value), info.value.t_diverged, info.value.last_good))
    assert errors[0] == errors[1]


def test_kernel_first_is_the_plant_fmus():
    """Change-detector: the core run loads first the advance kernels the plant FMU loads first
    (the same copies of the compiled code run in both: docs/benchmarks.md)."""
    import ast

    tree = ast.parse((Path(__file__).resolve().parents[1] / "fmu_src" / "ssmm_dynamics.py").read_text(encoding="utf-8"))
    fmu = [ast.literal_eval(node.value) for node in tree.body if isinstance(node, ast.Assign)
           and any(getattr(t, "id", None) == "KERNEL_FIRST" for t in node.targets)]
    assert fmu == [core_run.KERNEL_FIRST]
