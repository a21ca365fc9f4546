"""A heightfield in the plant FMU (issue #36 item 3): the grid reaches it as its ``terrain`` text
(heights inline, as an SSP carries it) or through ``terrain_file`` (a TOML naming a ``.npy``),
and a host (fmpy, fmusim in a bare environment) drives it over the same ground as the core."""
import csv
import subprocess

import numpy as np
import pytest

pytest.importorskip("fmpy")

from fmu_helpers import Instance, fmus, fmusim  # noqa: E402,F401 (fixtures)
from ssmm_core.components import plant  # noqa: E402
from ssmm_core.engine import heightfield as hf  # noqa: E402
from ssmm_core.engine.contact import (Terrain, inline_terrain_text, load_terrain, parse_terrain,  # noqa: E402
                                      terrain_text)
from ssmm_core.parsers import machine as machines  # noqa: E402

WHEELS = {f"wheel[{k}].torque": 1500.0 for k in range(1, 5)}  # N m: above the holding torques
STEPS, H = 300, 1e-3  # 0.3 s in 1 ms communication steps
SIGNALS = ["base.position.x", "base.position.z", "base.pitch", "base.roll", "contact.total_normal_force"]


def _grid():
    """An ISO 8608 class D road with independent tracks under the machine's start."""
    return hf.iso8608_heightfield("D", 12.0, 4.0, 0.1, seed=6, tracks="independent")


def _files(tmp_path):
    """A terrain file naming the grid's .npy beside it; its inline text."""
    _grid().save(tmp_path / "grid.npy")
    grid = _grid()
    (tmp_path / "terrain.toml").write_text(
        terrain_text([((0.0, 0.0, 1.0), 0.0, None)], ("grid.npy", grid.cell, grid.origin)), encoding="utf-8")
    return tmp_path / "terrain.toml"


def _core(terrain):
    """The core's plant on ``terrain`` (the same constructors the FMU calls), driven as the hosts do."""
    sim = plant.build_simulator(plant.PlantParameters(), machines.load("cat262c"), terrain)
    nj = sim.model.n_joints
    tau = np.r_[list(WHEELS.values()), np.zeros(nj - 4)]
    out = []
    for _ in range(STEPS):
        sim.advance(H, tau)
        out.append([plant.plant_outputs(sim)[s] for s in SIGNALS])
    return np.array(out)


def test_inline_text_is_the_files_terrain(tmp_path):
    """Behaviour: the text with the heights inline and the file naming the .npy give the same
    terrain array (exact round trip of the heights)."""
    path = _files(tmp_path)
    by_file = load_terrain(path)
    inline = inline_terrain_text(path.read_text(encoding="utf-8"), str(path), tmp_path)
    assert "file" not in inline and "heights" in inline
    assert np.array_equal(parse_terrain(inline).planes, by_file.planes)
    assert np.array_equal(parse_terrain(inline).grid, by_file.grid)
    assert np.array_equal(by_file.heightfield.heights, _grid().heights)


@pytest.mark.parametrize("how", ["terrain text inline", "terrain_file"])
def test_plant_fmu_on_a_heightfield_equals_the_core(fmus, tmp_path, how):  # noqa: F811
    """Behaviour (self-consistency: one core with and without FMI): the plant FMU in fmpy,
    given the grid as inline text or a file, starts and drives on it as the core's plant does
    to 1e-9 (m, rad, N); and the road matters (the run on the plane differs)."""
    path = _files(tmp_path)
    strings = ({"terrain": inline_terrain_text(path.read_text(encoding="utf-8"), str(path), tmp_path)}
               if how == "terrain text inline" else {"terrain_file": str(path)})
    inst = Instance(fmus["dynamics"], "plant_hf", strings=strings)
    for name, value in WHEELS.items():
        inst.set(name, value)
    got = []
    for _ in range(STEPS):
        inst.step(H)
        got.append(inst.get(*SIGNALS))
    assert not inst.errors(), inst.errors()
    inst.close()
    core = _core(load_terrain(path))
    np.testing.assert_allclose(np.array(got), core, rtol=0, atol=1e-9)
    assert np.abs(_core(Terrain.flat()) - core).max() > 1e-3


@pytest.mark.slow
def test_fmusim_bare_on_a_heightfield_equals_the_core(fmus, fmusim, tmp_path):  # noqa: F811
    """Behaviour: fmusim (the reference C importer) in a bare environment (PATH=/usr/bin:/bin,
    a new HOME, no PYTHONPATH) runs the plant FMU with ``terrain_file`` naming the grid and
    equals the core's plant to 1e-9 at every output point."""
    path = _files(tmp_path)
    with open(tmp_path / "in.csv", "w", encoding="utf-8", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["time", *WHEELS])
        w.writerows([[0.0, *WHEELS.values()], [STEPS * H, *WHEELS.values()]])
    (tmp_path / "home").mkdir()
    out = tmp_path / "out.csv"
    run = subprocess.run([fmusim, "--interface-type", "cs", "--stop-time", str(STEPS * H), "--output-interval",
                          str(H), "--start-value", "terrain_file", str(path), "--input-file", str(tmp_path / "in.csv"),
                          "--output-file", str(out), str(fmus["dynamics"]["path"])],
                         capture_output=True, text=True, timeout=900,
                         env={"HOME": str(tmp_path / "home"), "PATH": "/usr/bin:/bin"})
    assert run.returncode == 0, (run.stdout[-2000:], run.stderr[-2000:])
    with open(out, encoding="utf-8", newline="") as fh:
        rows = list(csv.reader(fh))
    table = np.array(rows[1:], dtype=float)
    got = table[1:, [rows[0].index(f'"{s}"') if f'"{s}"' in rows[0] else rows[0].index(s) for s in SIGNALS]]
    np.testing.assert_allclose(got, _core(load_terrain(path)), rtol=0, atol=1e-9)


def test_the_ssp_carries_the_grid_in_the_plant_parameter(tmp_path):
    """Behaviour: the self-contained system an SSP is written from has the scenario's grid
    inline in the plant's ``terrain`` text: with the run folder's file gone, it is still the
    scenario's terrain."""
    import shutil

    from harness.cosim import experiment, ssp
    from test_heightfield import _scenario

    s = _scenario(tmp_path, 'iso8608 = "C"\nlength = "8 m"\nwidth = "3 m"\ncell = "10 cm"\nseed = 5')
    system = experiment.system_for(s, tmp_path / "run")
    text = ssp.self_contained(system, s).component("plant").parameters["terrain"]
    shutil.rmtree(tmp_path / "run")
    assert np.array_equal(parse_terrain(text).planes, experiment.scenario_terrain(s).planes)
    assert np.array_equal(parse_terrain(text).grid, experiment.scenario_terrain(s).grid)
