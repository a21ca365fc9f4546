"""``ssmm bench --breakdown`` runs to the end (it once diverged in its FMU-free replay) and prints,
for a 1 and a 10 ms communication step, where the time of one step goes per FMU."""
import math
import re

from fmu_helpers import fmu_dir, fmus  # noqa: F401 - session fixtures (FMUs built once)
from harness.studies import bench

#: a short cruise: the breakdown holds the joystick at the scenario's mid-time values
SCENARIO = """description = "bench --breakdown test: a cruise"
duration = "1 s"

[joystick]
instants = [0, 0.2]
values = [1, 1]
accelerator = 0.3
linear = 1.0
turn = 0.2

[arm]
reference = "-30 deg"
"""


def _table(text, title):
    """{part: µs} of one titled block of the printout."""
    block = re.split(r"\n  (?=\S)", text.split(title + ":")[1])[0]
    return {m.group(1).strip(): float(m.group(2)) for m in re.finditer(r"^ {4}(.+?)\s+(-?[0-9.]+)$", block, re.M)}


def test_breakdown_runs_to_the_end_at_1_and_10_ms(tmp_path, fmu_dir, capsys):
    """Behaviour: both steps' tables are printed in full, every FMU's fmi2 calls timed, the
    FMU-free replay ran (no divergence: it holds the drive and PID loop as the co-simulation) and
    the plant's compiled step through the FMU ends in the same state as the core's. Physics of
    the cost: a 10 ms step integrates ten internal steps of the plant, so it costs more than a
    1 ms one, in the FMU and in the core."""
    path = tmp_path / "cruise.toml"
    path.write_text(SCENARIO, encoding="utf-8")
    bench.main(["--breakdown", "--scenario", str(path), "--fmus", str(fmu_dir)])
    out = capsys.readouterr().out
    chunks = out.split("where a ")[1:]
    assert [c.split(" ms")[0] for c in chunks] == ["1", "10"]
    parts = {}
    for chunk, step in zip(chunks, ("1", "10")):
        fmu = _table(chunk, "three-FMU co-simulation stepped from Python (one ctypes call per fmi2 call)")
        core = _table(chunk, "ssmm_core alone stepped from Python, the same work")
        for comp in ("plant", "drivetrain", "pid"):
            for call in ("fmi2GetReal (outputs)", "fmi2SetReal (inputs)", "fmi2DoStep"):
                assert f"{comp}: {call}" in fmu, (step, comp, call)
        assert {"plant: advance", "drivetrain: advance", "pid: output + advance"} <= set(core)
        for table in (fmu, core):
            assert all(math.isfinite(v) and v >= 0 for k, v in table.items() if not k.startswith("(")), table
            assert table["whole step"] >= max(v for k, v in table.items() if k != "whole step")
        assert "same end state: yes" in chunk
        compiled = _table(chunk, "from compiled code (the master's steps, harness.cosim.loop), settling from "
                                 "the initial state, best of 3")
        looped = _table(chunk, "the master's compiled loop over the whole run (what 'ssmm run' runs; wall time, "
                               f"median of the steps, a row every {'5 steps' if step == '1' else 'step'}), µs per step")
        for comp in ("plant", "drivetrain", "pid"):
            assert {f"{comp}: fmi2DoStep", f"{comp}: fmi2GetReal of the row's outputs"} <= set(looped), looped
        assert all(math.isfinite(v) and v >= 0 for v in looped.values()), looped
        assert looped["whole step"] >= looped["plant: fmi2DoStep"], looped
        parts[step] = (compiled["plant fmi2DoStep through its address"],
                       compiled["the same step in ssmm_core (advance kernel)"], looped["plant: fmi2DoStep"])
        assert "pid fmi2DoStep through its address" in compiled and "internal steps of its loop" in chunk
        assert "rows formatted (" in chunk and "(the same rows formatted by Python's %)" in chunk
    # best of 3 runs of 2000 steps each: robust to a busy machine, where single parts are not
    assert all(parts["10"][k] > 2 * parts["1"][k] for k in range(3)), parts


def test_compiled_plant_step_replays_each_integrator(tmp_path, fmu_dir):
    """Behaviour: the breakdown's FMU-free replay of the plant's compiled step advances with the
    plant's own integrator (it advanced implicit_euler's plant with Euler's kernel, a state the
    FMU's step never reaches), so the FMU's step and the core's end in the same state."""
    path = tmp_path / "cruise.toml"
    path.write_text(SCENARIO, encoding="utf-8")
    scenario = bench.load_scenario(str(path))
    scenario.step = 0.01
    bench.set_bench_integrator(scenario, "implicit_euler", scenario.step)
    fmu_us, core_us, same = bench.compiled_plant_step(scenario, fmu_dir, n=50, repeat=1)
    assert same and fmu_us > 0 and core_us > 0


def test_bench_rows_run_until_their_count_and_their_time():
    """Logic of ``ssmm bench``'s repeats (bench.more_runs): at least ``--repeat`` pairs of runs,
    then more while either side's runs total less than ``--min-time`` s, never more than
    ``MAX_REPEAT``."""
    assert bench.more_runs([], [], 3, 0.25) and bench.more_runs([], [], 0, 0.0)  # one at least
    assert bench.more_runs([1.0, 1.0], [1.0, 1.0], 3, 0.25)  # the count first
    assert not bench.more_runs([0.1] * 3, [0.1] * 3, 3, 0.25)  # 0.3 s each: enough
    assert bench.more_runs([0.1] * 3, [0.05] * 3, 3, 0.25)  # the core's 0.15 s: not yet
    assert not bench.more_runs([0.001] * bench.MAX_REPEAT, [0.001] * bench.MAX_REPEAT, 3, 0.25)  # the cap
