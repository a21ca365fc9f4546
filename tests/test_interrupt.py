"""Ctrl-C: a run stops at the next communication point with results.csv complete up to it,
run.json marked interrupted, one line said and exit status 130 (harness.cosim.master._StopOnInterrupt,
harness.cli.main). Independent checks: the signal is a real SIGINT to a real `ssmm run`; the
rows are checked against the header and the scenario's communication step."""
import json
import re
import os
import signal
import subprocess
import sys
import time

import pytest

from harness import cli
from harness.cosim import master
from harness.results import report
from harness.scenarios import SCENARIO_DIR
from fmu_helpers import fmu_dir, fmus  # noqa: F401 - session fixtures (FMUs built once)

pytest.importorskip("fmpy")


def _rows(csv_path):
    lines = csv_path.read_text(encoding="utf-8").splitlines() or [""]
    return lines[0].split(","), [line.split(",") for line in lines[1:]]


def test_sigint_stops_a_run_at_a_communication_point(fmu_dir, tmp_path):
    out = tmp_path / "run"
    csv_path = out / "results.csv"
    # a long run: the co-simulation goes at tens of times real time, the 8 s scenario may end
    # before the file is polled
    scenario = tmp_path / "straight.toml"
    text = (SCENARIO_DIR / "straight.toml").read_text(encoding="utf-8")
    text, n = re.subn(r'(?m)^duration = .*$', 'duration = "600 s"', text)
    assert n == 1  # the scenario's duration line, whatever it is
    scenario.write_text(text, encoding="utf-8")
    proc = subprocess.Popen([sys.executable, "-m", "harness.cli", "run", str(scenario), "--no-plots",
                             "--fmus", str(fmu_dir), "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        seen = 0.0  # the last time on disk when the signal goes
        while time.monotonic() < deadline and proc.poll() is None:
            if csv_path.exists():
                _, rows = _rows(csv_path)
                if len(rows) > 250:  # over a second simulated: mid-run (the scenario is 600 s)
                    seen = float(rows[-2][0])  # the last row may be half written
                    break
            time.sleep(0.2)
        assert proc.poll() is None, "the run ended before it could be interrupted"
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    said = [line for line in err.splitlines() if "interrupted" in line]
    assert len(said) == 1 and said[0].startswith("interrupted: straight stopped at t = "), err
    assert "Traceback" not in err and "Fatal" not in err and "error" not in err
    header, rows = _rows(csv_path)
    assert all(len(row) == len(header) for row in rows)  # no row cut short
    times = [float(row[0]) for row in rows]
    assert all(b > a for a, b in zip(times, times[1:]))
    step = 1e-3  # the straight scenario's communication step
    assert seen <= times[-1] < 600.0
    assert abs(times[-1] / step - round(times[-1] / step)) < 1e-6  # a communication point
    meta = json.loads((out / "run.json").read_text(encoding="utf-8"))
    assert meta["status"] == "interrupted" and meta["t_end"] == pytest.approx(times[-1], abs=1e-9)


def test_ctrl_c_while_plotting_is_exit_130_without_a_traceback(tmp_path, capsys, monkeypatch):
    """Ctrl-C outside the co-simulation (here: while the report is drawn) ends the same way."""
    (tmp_path / "results.csv").write_text('"time"\n0\n', encoding="utf-8")

    def interrupted(run_dir):
        raise KeyboardInterrupt

    monkeypatch.setattr(report, "report_single_run", interrupted)
    assert cli.main(["report", str(tmp_path)]) == 130
    assert capsys.readouterr().err == "interrupted\n"


def test_stop_flag_is_only_installed_in_the_main_thread():
    """A Dask worker runs points in other threads: there the handler must not be touched."""
    import threading

    before = signal.getsignal(signal.SIGINT)
    stop = master._StopOnInterrupt().install()
    assert signal.getsignal(signal.SIGINT) == stop._handle
    os.kill(os.getpid(), signal.SIGINT)  # the first Ctrl-C only asks to stop
    time.sleep(0.05)
    assert stop.requested
    stop.restore()
    assert signal.getsignal(signal.SIGINT) == before
    other = []
    thread = threading.Thread(target=lambda: other.append(master._StopOnInterrupt().install()))
    thread.start()
    thread.join()
    assert not other[0]._old and signal.getsignal(signal.SIGINT) == before
