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
        parts[step] = compiled["plant fmi2DoStep through its address"], compiled["the same step in ssmm_core (_advance_sim)"]
    # best of 3 runs of 2000 steps each: robust to a busy machine, where single parts are not
    assert parts["10"][0] > 2 * parts["1"][0] and parts["10"][1] > 2 * parts["1"][1], parts
