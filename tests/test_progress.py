"""Progress of the long steps (issue 37): tqdm bars on a terminal, nothing when stderr is not one.

The terminal is a pseudo-terminal (os.openpty) on the stderr of a subprocess: what a user at a
terminal would see, read back as text.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import threading

import pytest

from harness.fmu import build

#: a build fed a fake FMU: 0.5 s of "building" and 1.5 s of "compiling" ssmm_fake
FAKE_BUILD = """
import time
from harness.fmu.build import BuildProgress
bar = BuildProgress(["ssmm_fake"])
bar.timed("ssmm_fake", "build", time.sleep, 0.5)
bar.timed("ssmm_fake", "compile", time.sleep, 1.5)
bar.close(ok={"ssmm_fake"})
print("built")
"""
#: a 4 s (simulated) run's progress, 1 simulated s per 0.3 s of wall time
FAKE_RUN = """
import time
from harness.cosim.master import Progress
bar = Progress(4.0, "straight")
for k in range(1, 5):
    time.sleep(0.3)
    bar.update(float(k), final=k == 4)
"""


def _on_a_terminal(args, env, timeout=600) -> tuple[str, str]:
    """(stdout, what appeared on the pseudo-terminal on its stderr) of running ``args``."""
    main, side = os.openpty()
    proc = subprocess.Popen(args, env=env, stdout=subprocess.PIPE, stderr=side, text=True, encoding="utf-8")
    os.close(side)
    chunks = []

    def read():  # while it runs: a full pty buffer would block its writes
        while True:
            try:
                data = os.read(main, 4096)
            except OSError:  # EIO: the other side is closed
                return
            if not data:
                return
            chunks.append(data)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    out, _ = proc.communicate(timeout=timeout)
    reader.join(timeout=10)
    os.close(main)
    assert proc.returncode == 0, out
    return out, b"".join(chunks).decode("utf-8", "replace")


def _env(cache) -> dict:
    return {**os.environ, "SSMM_CACHE_DIR": str(cache)}


def test_a_first_build_says_a_few_minutes_and_records_its_times(tmp_path):
    """Behaviour: with no record the bar says "first build", and the build's times are recorded."""
    out, shown = _on_a_terminal([sys.executable, "-c", FAKE_BUILD], _env(tmp_path))
    assert out == "built\n"
    assert "first build: a few minutes" in shown and "compile fake" in shown
    times = json.loads((tmp_path / build.BUILD_TIMES).read_text(encoding="utf-8"))["ssmm_fake"]
    assert times["build"] == pytest.approx(0.5, abs=0.4) and times["compile"] == pytest.approx(1.5, abs=0.6)


def test_a_build_shows_its_estimate_from_the_last_one(tmp_path):
    """Behaviour: the bar's total is the recorded build + compile time, with an ETA and the last time."""
    (tmp_path / build.BUILD_TIMES).write_text(json.dumps({"ssmm_fake": {"build": 3.0, "compile": 40.0}}),
                                              encoding="utf-8")
    _, shown = _on_a_terminal([sys.executable, "-c", FAKE_BUILD], _env(tmp_path))
    assert "first build" not in shown
    assert "/43 s, ETA" in shown and "compile fake ~40 s" in shown


def test_no_progress_when_stderr_is_not_a_terminal(tmp_path):
    """Behaviour: a pipe gets the result only, from a build and from a run."""
    for code in (FAKE_BUILD, FAKE_RUN):
        run = subprocess.run([sys.executable, "-c", code], env=_env(tmp_path), capture_output=True, text=True,
                             encoding="utf-8", check=True)
        assert run.stderr == ""
    assert run.stdout == ""


def test_a_run_shows_its_real_time_factor_and_eta_on_a_terminal(tmp_path):
    """Behaviour: one line redrawn (carriage returns) with simulated time, real-time factor and ETA."""
    _, shown = _on_a_terminal([sys.executable, "-c", FAKE_RUN], _env(tmp_path))
    assert shown.count("\n") == 1 and shown.count("\r") >= 4
    assert "t = 4.00 / 4.00 s" in shown and "x real time" in shown and "ETA" in shown


def test_the_estimate_of_a_build():
    """Logic: the longest compile from its FMU's build on, on a core of its own; the other builds,
    validations and compiles on the other cores; one core: all one after the other; none without
    a record of every FMU."""
    times = {"a": {"build": 2.0, "compile": 70.0}, "b": {"build": 1.0, "validate": 0.5, "compile": 10.0}}
    assert build.build_estimate(["a", "b"], times, workers=2) == pytest.approx(2.0 + 70.0)
    assert build.build_estimate(["a", "b"], times, workers=1) == pytest.approx(3.5 + 80.0)
    many = {"a": {"build": 2.0, "compile": 30.0}, "b": {"build": 1.0, "compile": 20.0},
            "c": {"build": 1.0, "compile": 20.0}}  # the others' work is the longer
    assert build.build_estimate(["a", "b", "c"], many, workers=2) == pytest.approx(4.0 + 40.0)
    assert build.build_estimate(["a", "c"], times) is None


@pytest.mark.slow
def test_ssmm_build_with_empty_caches_shows_progress_only_on_a_terminal(tmp_path):
    """Behaviour: a real `ssmm build` of one small FMU with an empty cache: progress on a terminal
    ("first build"), then, its time recorded, an estimate; on a pipe its result (the path) only."""
    cache, out_dir = tmp_path / "cache", tmp_path / "fmus"
    args = [sys.executable, "-m", "harness.cli", "build", "--out", str(out_dir), "signals"]
    out, shown = _on_a_terminal(args, _env(cache))
    assert out.strip().endswith(".fmu") and "first build: a few minutes" in shown
    assert "ssmm_signals" in json.loads((cache / build.BUILD_TIMES).read_text(encoding="utf-8"))
    run = subprocess.run(args, env=_env(cache), capture_output=True, text=True, encoding="utf-8", check=True)
    assert run.stdout == out and "building" not in run.stderr and "ETA" not in run.stderr
