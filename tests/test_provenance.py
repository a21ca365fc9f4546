"""Provenance and ``ssmm rerun``: a run folder says what produced it and can be run again.

Checks of the harness's bookkeeping, not of physics: run.json of a default run records every
entry a colleague needs to reproduce it; ``ssmm rerun`` on the folder reproduces results.csv
bit for bit; an entry changed in a copied run.json (a dependency's version) is reported as the
difference; a copied run.json whose top level was edited (a component's parameter, the machine),
or a folder without its results.csv, is refused before anything runs (exit 2, one line naming
the file); a second rerun into the same folder needs --force."""
import json
import re
import shutil

import pytest

from fmu_helpers import fmu_dir, fmus  # noqa: F401 - session fixtures
from harness import cli
from harness.scenarios import SCENARIO_DIR

pytestmark = pytest.mark.slow

ENTRIES = ("ssmm", "git_commit", "python", "platform", "dependencies", "invocation", "scenario_sha256",
           "machine_file", "integrator", "internal_step", "contact_points_per_wheel", "communication_step",
           "record_interval", "components")


@pytest.fixture(scope="module")
def run_dir(fmu_dir, tmp_path_factory):  # noqa: F811
    folder = tmp_path_factory.mktemp("provenance")
    scenario = folder / "short.toml"
    text = (SCENARIO_DIR / "straight.toml").read_text(encoding="utf-8")
    text, n = re.subn(r'(?m)^duration = .*$', 'duration = "2 s"', text)
    assert n == 1
    scenario.write_text(text, encoding="utf-8")
    assert cli.main(["run", str(scenario), "--out", str(folder / "run"), "--no-plots", "--fmus", str(fmu_dir)]) == 0
    return folder / "run"


def test_run_json_records_what_produced_the_run(run_dir):
    meta = json.loads((run_dir / "run.json").read_text(encoding="utf-8"))
    record = meta["provenance"]
    assert set(ENTRIES) <= set(record)
    assert {"numpy", "scipy", "numba", "fmpy", "pythonfmu"} <= set(record["dependencies"])
    assert all(record["dependencies"][name] for name in ("numpy", "scipy", "numba", "fmpy", "pythonfmu"))
    assert record["invocation"]["configuration"] == "default"
    assert len(record["scenario_sha256"]) == 64 and len(record["machine_file"]["sha256"]) == 64
    plant = record["components"]["plant"]
    assert plant["guid"] and len(plant["bundle_digest"]) == 16 and len(plant["sources_digest"]) == 16
    # every parameter with its value, defaults included: more than the run overrides
    assert {"integrator", "internal_step", "contact.mu", "contact_points_per_wheel"} <= set(plant["parameters"])
    assert record["integrator"] == plant["parameters"]["integrator"] == "euler"
    assert meta["setup_time"] > 0 and meta["wall_time"] > 0


def test_rerun_reproduces_bit_identically(run_dir, fmu_dir, tmp_path, capsys):  # noqa: F811
    code = cli.main(["rerun", str(run_dir), "--out", str(tmp_path / "again"), "--fmus", str(fmu_dir)])
    out = capsys.readouterr().out
    assert code == 0, out
    assert "reproduced bit-identically" in out and "the provenance is the same" in out


def test_rerun_names_a_changed_dependency(run_dir, fmu_dir, tmp_path, capsys):  # noqa: F811
    copy = tmp_path / "copy"
    shutil.copytree(run_dir, copy)
    meta = json.loads((copy / "run.json").read_text(encoding="utf-8"))
    meta["provenance"]["dependencies"]["numpy"] = "1.0.0"
    (copy / "run.json").write_text(json.dumps(meta), encoding="utf-8")
    cli.main(["rerun", str(copy), "--out", str(tmp_path / "again"), "--fmus", str(fmu_dir)])
    out = capsys.readouterr().out
    assert "dependencies.numpy: recorded '1.0.0', now" in out, out
    assert out.count(": recorded ") == 1  # the only difference


def test_rerun_refuses_a_folder_without_provenance(tmp_path, capsys):
    (tmp_path / "run.json").write_text("{}", encoding="utf-8")
    (tmp_path / "scenario.toml").write_text("", encoding="utf-8")
    assert cli.main(["rerun", str(tmp_path)]) == 2
    assert "records no provenance" in capsys.readouterr().err


@pytest.mark.parametrize("edit, entry", [
    (lambda m: m["components"]["plant"]["parameters"].update(load_mass=400.0), "components.plant.parameters.load_mass"),
    (lambda m: m.update(machine="husky_a200"), "machine"),
])
def test_rerun_refuses_an_edited_top_level(run_dir, fmu_dir, tmp_path, capsys, edit, entry):  # noqa: F811
    copy = tmp_path / "copy"
    shutil.copytree(run_dir, copy)
    meta = json.loads((copy / "run.json").read_text(encoding="utf-8"))
    edit(meta)
    (copy / "run.json").write_text(json.dumps(meta), encoding="utf-8")
    assert cli.main(["rerun", str(copy), "--out", str(tmp_path / "again"), "--fmus", str(fmu_dir)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {copy / 'run.json'}: {entry}: top level ") and len(err.splitlines()) == 1, err
    assert not (tmp_path / "again").exists()  # nothing ran


def test_rerun_without_results_csv_runs_nothing(run_dir, fmu_dir, tmp_path, capsys):  # noqa: F811
    copy = tmp_path / "copy"
    shutil.copytree(run_dir, copy)
    (copy / "results.csv").unlink()
    assert cli.main(["rerun", str(copy), "--out", str(tmp_path / "again"), "--fmus", str(fmu_dir)]) == 2
    assert capsys.readouterr().err == f"error: {copy / 'results.csv'}: missing (the recorded results the new run is compared with)\n"
    assert not (tmp_path / "again").exists()


def test_a_second_rerun_into_its_folder_needs_force(run_dir, fmu_dir, tmp_path, capsys):  # noqa: F811
    argv = ["rerun", str(run_dir), "--out", str(tmp_path / "again"), "--fmus", str(fmu_dir)]
    assert cli.main(argv) == 0
    capsys.readouterr()
    assert cli.main(argv) == 2
    assert "holds an earlier run (short, complete" in capsys.readouterr().err
    assert cli.main(argv + ["--force"]) == 0
