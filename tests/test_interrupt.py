"""Ctrl-C: a run stops at the next communication point with results.csv complete up to it,
run.json marked interrupted, one line said and exit status 130 (harness.cosim.master._StopOnInterrupt,
harness.cli.main); a second Ctrl-C stops at once, SIGTERM stops it as Ctrl-C does (exit 143), and
so does a Ctrl-C during the set-up. Independent checks: the signals are real signals to a real
`ssmm run`; the rows are checked against the header and the scenario's communication step."""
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


def _long_scenario(tmp_path):
    """The straight scenario lasting 600 s: the co-simulation goes at tens of times real time,
    the 8 s scenario may end before the file is polled."""
    scenario = tmp_path / "straight.toml"
    text = (SCENARIO_DIR / "straight.toml").read_text(encoding="utf-8")
    text, n = re.subn(r'(?m)^duration = .*$', 'duration = "600 s"', text)
    assert n == 1  # the scenario's duration line, whatever it is
    scenario.write_text(text, encoding="utf-8")
    return scenario


def _interrupted_run(fmu_dir, out, signals, when):
    """(exit status, stderr) of `ssmm run` of the 600 s scenario into ``out``, sent ``signals``
    (1 ms apart) once ``when(out)`` holds (polled)."""
    proc = subprocess.Popen([sys.executable, "-m", "harness.cli", "run", str(_long_scenario(out.parent)),
                             "--no-plots", "--fmus", str(fmu_dir), "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None and not when(out):
            time.sleep(0.02)
        assert proc.poll() is None, "the run ended before it could be interrupted"
        for signum in signals:
            proc.send_signal(signum)
            time.sleep(0.001)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    return proc.returncode, err


def _mid_run(out):
    csv_path = out / "results.csv"
    return csv_path.exists() and len(csv_path.read_text(encoding="utf-8").splitlines()) > 250


def _check_interrupted(out, code, err, expected_code=130):
    """The outcome every interruption must have: its exit status, one line said, no traceback,
    results.csv of whole rows at increasing times, run.json "interrupted" up to its last row."""
    assert code == expected_code, err
    said = [line for line in err.splitlines() if "interrupted" in line]
    assert len(said) == 1 and said[0].startswith("interrupted: straight stopped "), err
    assert "Traceback" not in err and "Fatal" not in err and "error" not in err
    meta = json.loads((out / "run.json").read_text(encoding="utf-8"))
    assert meta["status"] == "interrupted"
    if not (out / "results.csv").exists():
        assert meta["t_end"] is None
        return meta, []
    header, rows = _rows(out / "results.csv")
    assert all(len(row) == len(header) for row in rows)  # no row cut short
    times = [float(row[0]) for row in rows]
    assert all(b > a for a, b in zip(times, times[1:]))
    assert meta["t_end"] == (pytest.approx(times[-1], abs=1e-9) if times else None)
    return meta, times


def test_sigint_twice_stops_at_once_and_run_json_says_up_to_when(fmu_dir, tmp_path):
    """Behaviour: the second Ctrl-C (`timeout -s INT`, an impatient user) stops the run where it
    is; run.json still says "interrupted" and t_end is the last whole row of results.csv."""
    out = tmp_path / "run"
    code, err = _interrupted_run(fmu_dir, out, [signal.SIGINT, signal.SIGINT], _mid_run)
    _, times = _check_interrupted(out, code, err)
    assert 1.0 < times[-1] < 600.0


def test_sigterm_stops_a_run_like_ctrl_c(fmu_dir, tmp_path):
    """Behaviour: SIGTERM (a job scheduler, `timeout`) ends the run as Ctrl-C does, exit 143."""
    out = tmp_path / "run"
    code, err = _interrupted_run(fmu_dir, out, [signal.SIGTERM], _mid_run)
    _check_interrupted(out, code, err, expected_code=143)


def test_sigint_during_the_set_up_is_one_line_and_run_json_says_interrupted(fmu_dir, tmp_path):
    """Behaviour: Ctrl-C while the FMUs are instantiated (run.json "running", no results yet)
    stops at once: one line, exit 130, run.json "interrupted" (t_end None if no row was written)."""
    out = tmp_path / "run"

    def setting_up(folder):
        try:
            return not (folder / "results.csv").exists() and \
                json.loads((folder / "run.json").read_text(encoding="utf-8"))["status"] == "running"
        except (OSError, ValueError, KeyError):
            return False

    code, err = _interrupted_run(fmu_dir, out, [signal.SIGINT], setting_up)
    meta, _ = _check_interrupted(out, code, err)
    assert meta["started"] and meta["provenance"]["components"]


def _rows(csv_path):
    lines = csv_path.read_text(encoding="utf-8").splitlines() or [""]
    return lines[0].split(","), [line.split(",") for line in lines[1:]]


def test_sigint_stops_a_run_at_a_communication_point(fmu_dir, tmp_path):
    out = tmp_path / "run"
    csv_path = out / "results.csv"
    scenario = _long_scenario(tmp_path)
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
    with pytest.raises(KeyboardInterrupt):  # the second one stops at once
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.05)
    os.kill(os.getpid(), signal.SIGINT)  # and the ones after it wait for run.json to be written
    time.sleep(0.05)
    stop.restore()
    assert signal.getsignal(signal.SIGINT) == before
    other = []
    thread = threading.Thread(target=lambda: other.append(master._StopOnInterrupt().install()))
    thread.start()
    thread.join()
    assert not other[0]._old and signal.getsignal(signal.SIGINT) == before
