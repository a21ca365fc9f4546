"""A run's results folder (harness.cosim.folder, `ssmm run/rerun/validate --force`): one run at a
time (a lock naming its holder, taken over from a dead process), an earlier run refused without
--force and removed entirely with it, a machine's own default folder, run.json written whole.
Behavioural checks of the harness's bookkeeping, not of physics: the holder of a lock is a real
second process; the earlier runs are real `ssmm run`s (the tests marked slow) or files laid out
as a run leaves them."""
import json
import os
import re
import signal
import subprocess
import sys
import time

import pytest

from harness import cli
from harness.cosim import folder, master
from harness.scenarios import SCENARIO_DIR
from fmu_helpers import fmu_dir, fmus  # noqa: F401 - session fixtures (FMUs built once)

HOLD = """
import sys
from harness.cosim import folder
with folder.claim(sys.argv[1], command="holder"):
    print("held", flush=True)
    sys.stdin.readline()
"""


def _holder(path):
    """A second process holding ``path``'s lock until its stdin closes."""
    proc = subprocess.Popen([sys.executable, "-c", HOLD, str(path)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            text=True)
    assert proc.stdout.readline().strip() == "held"
    return proc


def _main(argv, capsys):
    code = cli.main([str(a) for a in argv])
    return code, capsys.readouterr().err


def test_a_run_into_a_folder_another_run_holds_is_refused_naming_it(tmp_path, capsys):
    """Behaviour: exit 2 before anything is built; the refusal names the holder's pid."""
    out = tmp_path / "out"
    proc = _holder(out)
    try:
        code, err = _main(["run", "straight", "--out", out, "--fmus", tmp_path / "fmus"], capsys)
    finally:
        proc.communicate("\n", timeout=30)
    assert code == 2, err
    assert f"{out} is in use by another run (pid {proc.pid} on " in err and ": holder)" in err, err
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "fmus").exists()
    assert not (out / folder.LOCK_NAME).exists()  # the holder removed its lock when it ended


def test_a_sweep_into_a_folder_another_sweep_holds_is_refused(tmp_path, capsys):
    """Behaviour: a sweep resumes its folder (no --force), but not while another one writes it."""
    out = tmp_path / "sweep"
    proc = _holder(out)
    try:
        code, err = _main(["sweep", "straight", "--set", "plant.contact.mu=0.6", "--out", out, "--fmus",
                           tmp_path / "fmus"], capsys)
    finally:
        proc.communicate("\n", timeout=30)
    assert code == 2 and f"{out} is in use by another run (pid {proc.pid} on " in err, err
    assert not (tmp_path / "fmus").exists()


def test_the_lock_of_a_dead_process_is_taken_over_with_a_note(tmp_path, capsys):
    """Behaviour: a lock file left by a killed run (its pid gone) does not block the folder."""
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    (tmp_path / folder.LOCK_NAME).write_text(json.dumps({"pid": dead.pid, "host": "h", "started": "then"}),
                                             encoding="utf-8")
    with folder.claim(tmp_path, command="this"):
        info = json.loads((tmp_path / folder.LOCK_NAME).read_text(encoding="utf-8"))
        assert info["pid"] == os.getpid() and info["command"] == "this"
    err = capsys.readouterr().err
    assert f"taking over the lock of a run that no longer runs (pid {dead.pid} on h, started then)" in err
    assert not (tmp_path / folder.LOCK_NAME).exists()


def test_a_folder_held_by_this_thread_is_claimed_again_without_a_second_lock(tmp_path):
    """Behaviour: `ssmm run` holds its folder while it builds the FMUs, then runs into it."""
    with folder.claim(tmp_path):
        with folder.claim(tmp_path):
            pass
        assert (tmp_path / folder.LOCK_NAME).exists()  # still held by the outer claim


def _earlier_run(path, status="complete"):
    """The files an earlier `ssmm run` and `ssmm animate` leave, and one of the user's own."""
    path.mkdir(parents=True, exist_ok=True)
    (path / "run.json").write_text(json.dumps({"scenario": "straight", "status": status,
                                               "started": "2026-01-01T00:00:00+00:00"}), encoding="utf-8")
    for name in ("results.csv", "scenario.toml", "report.html", "fig4_2_position_velocity.png", "animation.html",
                 "animation_poster.png", "contact_points.npz"):
        (path / name).write_text("earlier", encoding="utf-8")
    (path / "notes.txt").write_text("mine", encoding="utf-8")


def test_a_run_into_an_earlier_run_is_refused_without_force(tmp_path, capsys):
    """Behaviour: exit 2, one line naming the folder, the earlier run and --force; nothing built
    and the earlier run's files untouched."""
    out = tmp_path / "out"
    _earlier_run(out)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    code, err = _main(["run", "straight", "--out", out, "--fmus", tmp_path / "fmus"], capsys)
    assert code == 2, err
    assert err.strip() == (f"error: {out} holds an earlier run (straight, complete, started 2026-01-01T00:00:00+00:00):"
                           " give --force to replace it, or --out another folder")
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before and not (tmp_path / "fmus").exists()


def test_force_removes_every_file_of_the_earlier_run_and_keeps_the_users(tmp_path):
    """Behaviour: figures, report, animation of the earlier run do not stay beside the new one."""
    _earlier_run(tmp_path)
    with folder.claim(tmp_path, force=True):
        assert sorted(p.name for p in tmp_path.iterdir()) == [folder.LOCK_NAME, "notes.txt"]


def test_validate_refuses_an_earlier_validation_without_force(tmp_path, capsys):
    """Behaviour: the runs of a validation lie in subfolders (OUT/<run>, OUT/<configuration>/<run>)."""
    _earlier_run(tmp_path / "v" / "thesis-script" / "turn")
    code, err = _main(["validate", "--out", tmp_path / "v", "--fmus", tmp_path / "fmus"], capsys)
    assert code == 2 and "holds an earlier run (thesis-script/turn/" in err and "--force" in err, err
    assert not (tmp_path / "fmus").exists()


def test_the_default_folder_of_another_machine_names_it(tmp_path, monkeypatch):
    """Behaviour: results/<scenario> for the Cat 262C, results/<scenario>-<machine> for another,
    so that two machines running one scenario do not share a folder."""
    monkeypatch.chdir(tmp_path)
    seen = []
    monkeypatch.setattr(cli, "_ensure_fmus", lambda *a, **k: None)
    monkeypatch.setattr(cli, "_run_and_draw", lambda args, experiment, scenario, out, *rest: seen.append(out))
    assert cli.main(["run", "straight", "--no-plots"]) == 0
    assert cli.main(["run", "straight", "--no-plots", "--machine", "husky_a200"]) == 0
    assert seen == [cli.DEFAULT_RESULTS / "straight", cli.DEFAULT_RESULTS / "straight-husky_a200"]


def test_run_json_is_replaced_whole_or_not_at_all(tmp_path, monkeypatch):
    """Behaviour: a write that fails before its rename (a killed run) leaves the earlier run.json whole."""
    path = tmp_path / "run.json"
    master.write_json(path, {"status": "running"})

    def killed(src, dst):
        raise KeyboardInterrupt

    monkeypatch.setattr(master.os, "replace", killed)
    with pytest.raises(KeyboardInterrupt):
        master.write_json(path, {"status": "complete", "big": list(range(10000))})
    assert json.loads(path.read_text(encoding="utf-8")) == {"status": "running"}


def test_complete_until_cuts_a_half_written_row(tmp_path):
    """Behaviour: after an abrupt stop, results.csv ends at its last whole row, whose time is t_end."""
    path = tmp_path / "results.csv"
    path.write_text('"time","a"\n0,1\n0.005,2\n0.01,', encoding="utf-8")
    assert master.complete_until(path) == pytest.approx(0.005)
    assert path.read_text(encoding="utf-8") == '"time","a"\n0,1\n0.005,2\n'
    path.write_text('"time","a"\n', encoding="utf-8")
    assert master.complete_until(path) is None


def test_ctrl_c_while_ssmm_starts_is_one_line_and_exit_130(tmp_path):
    """Behaviour: Ctrl-C while the command loads its modules (numpy, numba, the core: about half
    a second) is one line, exit 130, no traceback."""
    code = ("import os, signal, sys, threading; threading.Timer(0.05, os.kill, (os.getpid(), signal.SIGINT)).start(); "
            "sys.argv = ['ssmm', 'list']; from harness.cli import main; sys.exit(main())")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert run.returncode == 130, run.stderr[-2000:]
    assert run.stderr == "interrupted\n"


def _rerun_folder(path, **top):
    """A run folder as `ssmm run` writes it, by hand (no FMUs): run.json with a provenance."""
    path.mkdir()
    text = (SCENARIO_DIR / "straight.toml").read_text(encoding="utf-8")
    (path / "scenario.toml").write_text(text, encoding="utf-8")
    (path / "results.csv").write_text('"time"\n0\n', encoding="utf-8")
    components = {"plant": {"fmu": "SsmmDynamics.fmu", "parameters": {"load_mass": 0.0}}}
    provenance = {"invocation": {"machine": "cat262c"}, "communication_step": 0.001, "record_interval": 0.005,
                  "scenario_sha256": master.provenance.sha256(text.encode("utf-8")),
                  "components": {"plant": {"fmu": "SsmmDynamics.fmu", "parameters": {"load_mass": 0.0, "x": 1}}}}
    meta = {"scenario": "straight", "machine": "cat262c", "communication_step": 0.001,
            "requested_record_interval": 0.005, "components": components, "provenance": provenance, **top}
    (path / "run.json").write_text(json.dumps(meta, indent=2), encoding="utf-8")
    return path


def test_rerun_names_every_missing_or_unreadable_file_before_running(tmp_path, capsys):
    """Behaviour: one line per file, each naming it (a cut-short run.json with its line), exit 2,
    and no new folder."""
    run = _rerun_folder(tmp_path / "run")
    text = (run / "run.json").read_text(encoding="utf-8")
    (run / "run.json").write_text(text[:len(text) // 2], encoding="utf-8")
    (run / "results.csv").unlink()
    (run / "scenario.toml").unlink()
    code, err = _main(["rerun", run, "--fmus", tmp_path / "fmus"], capsys)
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 3, err
    assert re.search(rf"{re.escape(str(run / 'run.json'))}:\d+: not valid JSON", lines[0]), err
    assert f"{run / 'scenario.toml'}: missing" in lines[1] and f"{run / 'results.csv'}: missing" in lines[2], err
    assert not (tmp_path / "run-rerun").exists() and not (tmp_path / "fmus").exists()


@pytest.mark.parametrize("edit, entry", [
    (lambda m: m["components"]["plant"]["parameters"].update(load_mass=400.0), "components.plant.parameters.load_mass"),
    (lambda m: m.update(machine="husky_a200"), "machine"),
    (lambda m: m.update(communication_step=0.002), "communication_step"),
])
def test_rerun_refuses_a_top_level_that_disagrees_with_the_provenance(tmp_path, capsys, edit, entry):
    """Behaviour: an edited run.json (which of the two ran is unknown) is named, exit 2, nothing run."""
    run = _rerun_folder(tmp_path / "run")
    meta = json.loads((run / "run.json").read_text(encoding="utf-8"))
    edit(meta)
    (run / "run.json").write_text(json.dumps(meta), encoding="utf-8")
    code, err = _main(["rerun", run, "--fmus", tmp_path / "fmus"], capsys)
    assert code == 2, err
    assert f"error: {run / 'run.json'}: {entry}: top level " in err and ", provenance " in err, err
    assert not (tmp_path / "run-rerun").exists() and not (tmp_path / "fmus").exists()


def test_rerun_of_a_consistent_hand_made_folder_passes_the_checks(tmp_path):
    """Guard of the test above: its unedited folder raises nothing in the checks."""
    from harness.studies import rerun

    meta, recorded, machine = rerun.recorded_run(_rerun_folder(tmp_path / "run"))
    assert machine == "cat262c" and recorded is meta["provenance"]


# --- with the FMUs: real runs ---------------------------------------------------------------------

def _long_scenario(tmp_path, duration="600 s"):
    path = tmp_path / "long.toml"
    text, n = re.subn(r'(?m)^duration = .*$', f'duration = "{duration}"',
                      (SCENARIO_DIR / "straight.toml").read_text(encoding="utf-8"))
    assert n == 1
    path.write_text(text, encoding="utf-8")
    return path


@pytest.mark.slow
def test_two_runs_into_one_folder_at_once(fmu_dir, tmp_path):  # noqa: F811
    """Behaviour: the second `ssmm run` is refused (exit 2) naming the first, which goes on and
    ends with its own files (interrupted here, run.json says so)."""
    out = tmp_path / "out"
    first = subprocess.Popen([sys.executable, "-m", "harness.cli", "run", str(_long_scenario(tmp_path)), "--no-plots",
                              "--fmus", str(fmu_dir), "--out", str(out)], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while not (out / "results.csv").exists() and time.monotonic() < deadline and first.poll() is None:
            time.sleep(0.1)
        second = subprocess.run([sys.executable, "-m", "harness.cli", "run", "straight", "--no-plots", "--force",
                                 "--fmus", str(fmu_dir), "--out", str(out)], capture_output=True, text=True,
                                timeout=300)
        assert first.poll() is None, "the first run ended before the second started"
        first.send_signal(signal.SIGINT)
        _, err = first.communicate(timeout=120)
    finally:
        if first.poll() is None:
            first.kill()
    assert second.returncode == 2, second.stderr[-2000:]
    assert f"{out} is in use by another run (pid {first.pid} on " in second.stderr
    assert first.returncode == 130, err
    meta = json.loads((out / "run.json").read_text(encoding="utf-8"))
    assert meta["status"] == "interrupted" and meta["scenario"] == "long"


@pytest.mark.slow
def test_the_readme_command_runs_twice_and_the_second_replaces_the_first(fmu_dir, tmp_path):  # noqa: F811
    """Behaviour: README.md's main command (`ssmm run straight --force`, its FMUs given here)
    twice in a row into its default folder: both exit 0, and the second run's folder holds its
    own files only (an animation of the first one is gone)."""
    readme = (folder.Path(cli.__file__).resolve().parents[1] / "README.md").read_text(encoding="utf-8")
    command = re.search(r"&& (ssmm run [^\n]*)", readme).group(1).split()
    assert command == ["ssmm", "run", "straight", "--force"], command
    argv = [sys.executable, "-m", "harness.cli", *command[1:], "--fmus", str(fmu_dir)]
    run_dir = tmp_path / "results" / "straight"
    first = subprocess.run(argv, capture_output=True, text=True, cwd=tmp_path, timeout=600)
    assert first.returncode == 0, first.stderr[-2000:]
    (run_dir / "animation.html").write_text("of the first run", encoding="utf-8")  # as `ssmm animate` leaves it
    (run_dir / "mine.txt").write_text("the user's", encoding="utf-8")
    second = subprocess.run(argv, capture_output=True, text=True, cwd=tmp_path, timeout=600)
    assert second.returncode == 0, second.stderr[-2000:]
    names = {p.name for p in run_dir.iterdir()}
    assert {"results.csv", "run.json", "scenario.toml", "report.html", "mine.txt"} <= names
    assert "animation.html" not in names and folder.LOCK_NAME not in names
    meta = json.loads((run_dir / "run.json").read_text(encoding="utf-8"))
    assert meta["status"] == "complete"
    again = subprocess.run(argv[:-3] + argv[-2:], capture_output=True, text=True, cwd=tmp_path, timeout=600)
    assert again.returncode == 2 and "holds an earlier run (straight, complete" in again.stderr, again.stderr


@pytest.mark.slow
def test_a_build_killed_before_its_compiled_code_is_packed_leaves_no_fmu(tmp_path):
    """Behaviour: SIGKILL during `ssmm build` (once an FMU is built, before the compiled code of
    all is packed) leaves no FMU in the folder, so the next `ssmm run` builds them all."""
    from harness.cosim.system import FMU_FILES
    from harness.fmu import build

    out = tmp_path / "fmus"
    proc = subprocess.Popen([sys.executable, "-m", "harness.cli", "build", "--out", str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 600
        while not list(out.glob(f"{build.STAGING_PREFIX}*/*.fmu")) and time.monotonic() < deadline:
            assert proc.poll() is None, "the build ended before an FMU was staged"
            time.sleep(0.05)
        assert list(out.glob(f"{build.STAGING_PREFIX}*/*.fmu")), "no FMU staged in time"
    finally:
        proc.kill()
        proc.wait()
    assert not list(out.glob("*.fmu"))
    assert set(build.outdated(out, FMU_FILES.values()).values()) == {"missing"}
    run = subprocess.run([sys.executable, "-m", "harness.cli", "run", str(_long_scenario(tmp_path, "0.2 s")),
                          "--no-plots", "--fmus", str(out), "--out", str(tmp_path / "run")],
                         capture_output=True, text=True, timeout=1800)
    assert run.returncode == 0, run.stderr[-3000:]
    assert f"building the FMUs into {out} (" in run.stderr and ": missing" in run.stderr
    assert sorted(p.name for p in out.glob("*.fmu")) == sorted(FMU_FILES.values())
    assert not list(out.glob(f"{build.STAGING_PREFIX}*"))  # the killed build's staging folder is gone too
