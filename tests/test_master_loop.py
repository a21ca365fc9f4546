"""The master's compiled step loop (harness.cosim.loop) against a master written here in plain
Python over fmpy's own FMU2Slave calls (getReal / setReal / doStep: fmpy's ctypes bindings, not
our intrinsics), following the scheme harness.cosim.master documents. Kind: a cross-check of two
implementations of one scheme, the one in the test written for it; both print with "%.12g", so
their results files must be identical line for line. Also: a results writer that fails stops the
run with its error."""
import io
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("fmpy")

from harness.cosim import experiment, master  # noqa: E402
from harness.scenarios import load_scenario  # noqa: E402
from fmu_helpers import fmu_dir, fmus  # noqa: F401, E402 - session fixtures (FMUs built once)


def _reference_run(system, scenario, fmu_dir, csv_path):
    """The documented scheme, one fmpy call per variable group, values as Python floats."""
    with tempfile.TemporaryDirectory() as unzip:
        inst = {c.name: master.Instance(c, fmu_dir, Path(unzip), 0.0, scenario.duration) for c in system.components}
        try:
            record, header = master.csv_columns(system, {n: i.md for n, i in inst.items()})
            get = lambda comp, var: inst[comp].fmu.getReal([inst[comp].vr(var)])[0]  # noqa: E731
            n_steps = int(round(scenario.duration / system.step))
            every = int(round(scenario.record_interval / system.step))
            times = np.arange(n_steps + 1) * system.step
            table = scenario.inputs_on(times)
            last = {}

            def put(comp, var, value):  # a set is skipped when the value is the last one set
                if last.get((comp, var)) != value:
                    inst[comp].fmu.setReal([inst[comp].vr(var)], [value])
                    last[(comp, var)] = value

            def exchange():
                values = [get(*c.source) for c in system.connections]
                for c, v in zip(system.connections, values):
                    put(*c.target, v)
                return values

            lines = [",".join(f'"{h}"' for h in header)]

            def row(k):
                numbers = [times[k]] + [table[n][k] for n in system.inputs] + [get(c, v) for c, v in record]
                lines.append(",".join("%.12g" % float(x) for x in numbers))

            for k in range(n_steps):
                for name, (_, targets) in system.inputs.items():
                    for comp, var in targets:
                        put(comp, var, float(table[name][k]))
                values = exchange()
                if k == 0:
                    for _ in system.components:
                        before, values = values, exchange()
                        if values == before:
                            break
                    row(0)
                for c in system.components:
                    assert inst[c.name].fmu.doStep(float(times[k]), system.step) is None  # fmpy raises on error
                if (k + 1) % every == 0:
                    row(k + 1)
            csv_path.write_text("\n".join(lines) + "\n", encoding="utf-8")
        finally:
            for i in inst.values():
                i.close()


@pytest.mark.parametrize("name", ["turn", "step"])
def test_compiled_loop_equals_a_python_master_over_fmpy(name, fmu_dir, tmp_path):
    scenario = load_scenario(name)
    scenario.duration = 1.5
    run = experiment.run_scenario(scenario, tmp_path / "loop", fmu_dir, progress=False)
    system = experiment.system_for(scenario, tmp_path)
    _reference_run(system, scenario, fmu_dir, tmp_path / "reference.csv")
    ours, reference = run.csv.read_text(encoding="utf-8").splitlines(), (tmp_path / "reference.csv").read_text(encoding="utf-8").splitlines()
    assert len(ours) == len(reference) == 1 + 1 + int(round(1.5 / scenario.record_interval))
    assert ours[0] == reference[0]
    different = [(k, a, b) for k, (a, b) in enumerate(zip(ours, reference)) if a != b]
    assert different == [], different[:2]


def test_a_failing_results_writer_stops_the_run_with_its_error(fmu_dir, tmp_path, monkeypatch):
    def broken(self, rows, flush=False):
        raise OSError("No space left on device")

    monkeypatch.setattr(master._RowWriter, "put", broken)
    scenario = load_scenario("straight")
    scenario.duration = 0.5
    with pytest.raises(OSError, match="No space left"):
        experiment.run_scenario(scenario, tmp_path, fmu_dir, progress=False)


def test_row_writer_reraises_in_the_run_thread(tmp_path):
    with open(tmp_path / "x.csv", "w", encoding="utf-8") as fh:
        writer = master._RowWriter(fh, 2)
        writer.put(np.array([[1.0, 2.0]]))
        fh.close()  # the writes fail in the writer's thread; the next put or the close says so
        with pytest.raises(ValueError, match="closed file"):
            writer.put(np.array([[3.0, 4.0]]))
            writer.close()
        writer.close()  # raised once


def test_a_slow_set_up_says_it_is_compiling(fmu_dir, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(master, "SETUP_NOTICE_AFTER", 0.0)  # every set-up is "slow"
    scenario = load_scenario("straight")
    scenario.duration = 0.2
    experiment.run_scenario(scenario, tmp_path, fmu_dir, progress=True)
    err = capsys.readouterr().err
    assert "setting up the FMUs; the first run on a machine compiles" in err
    assert "real time" not in err  # no progress bar: stderr is not a terminal (tests/test_progress.py)


def test_progress_redraws_one_line_on_a_terminal(monkeypatch):
    class Terminal(io.StringIO):
        def isatty(self):
            return True

    monkeypatch.setattr(sys, "stderr", Terminal())  # looked up when the line is made
    bar = master.Progress(10.0, "run")
    bar.update(5.0)
    bar.update(10.0, final=True)
    out = sys.stderr.getvalue()
    assert out.startswith("\rrun ") and out.endswith("\n") and out.count("\n") == 1  # one line, redrawn
    assert "t = 10.00 / 10.00 s" in out and "x real time" in out


@pytest.mark.parametrize("step, interval, every, words", [
    (1e-3, 5e-3, 5, "every 5 steps"), (1e-4, 5e-3, 50, "every 50 steps"), (5e-3, 5e-3, 1, "every step"),
    (1e-2, 5e-3, 1, "longer than the record interval"), (2e-3, 5e-3, 3, "not a whole number of steps"),
    (7e-4, 5e-3, 8, "not a whole number of steps")])
def test_record_plan(step, interval, every, words):
    """The record points (logic): a whole number of steps, never more rows than asked for."""
    from harness.cosim.master import record_plan

    got, used, note = record_plan(step, interval)
    assert got == every and used == every * step and words in note
    assert used >= interval * (1 - 1e-9) or step > interval


@pytest.mark.parametrize("n_steps, every, chunk", [(800, 1, 100), (8000, 5, 100), (37, 1, 100), (803, 5, 100),
                                                    (1000, 50, 100), (3, 1, 100), (1, 1, 100)])
def test_chunks_cover_the_run_in_record_intervals_and_shorten_at_its_end(n_steps, every, chunk):
    """The compiled calls' steps (logic, master.chunk_end): every step once, in order; each call
    whole record intervals (but the run's last) and at most ``chunk``; toward the end each at most
    half of what is left, so the last call is a few steps, not a chunk of rows to format."""
    ends, k = [], 0
    while k < n_steps:
        k_end = master.chunk_end(k, n_steps, every, chunk)
        assert k < k_end <= min(n_steps, k + chunk)
        assert (k_end - k) % every == 0 or k_end == n_steps
        ends.append(k_end)
        k = k_end
    assert ends[-1] == n_steps and len(ends) <= n_steps // chunk + 1 + int(np.log2(chunk)) + 2
    sizes = np.diff([0] + ends)
    assert sizes[-1] <= max(master.TAIL_STEPS, every)
    if n_steps >= 2 * chunk:
        assert max(sizes) == chunk  # the bulk of the run in whole chunks
