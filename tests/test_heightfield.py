"""Heightfield terrain (issue #36 items 1 and 2): the grid in the compiled contact kernel, the
equilibrium start on it, the files and the ISO 8608 roads of the scenarios."""
import math

import numpy as np
import pytest

from ssmm_core import kernels
from ssmm_core.engine import equilibrium, stability
from ssmm_core.engine import heightfield as hf
from ssmm_core.engine import model as M
from ssmm_core.engine.contact import Terrain, load_terrain, parse_terrain, terrain_text
from ssmm_core.engine.simulator import Simulator
from test_kernel_speedups import _assert_same, _both, _state

TEN = math.radians(10.0)
PLANES = {"flat": (0.0, 0.0, 1.0), "10 deg slope": (-math.sin(TEN), 0.0, math.cos(TEN)),
          "tilted sideways": (0.0, -math.sin(TEN), math.cos(TEN))}


def _sampled(normal, offset=0.0, cell=0.1, extent=(-6.0, 6.0, -4.0, 4.0)):
    """The plane n·P = offset as planes, and sampled as a heightfield over a fallback plane far below."""
    grid = hf.Heightfield.from_plane(normal, offset, cell, extent)
    return Terrain.flat(normal, offset), Terrain.flat(offset=-50.0).with_heightfield(grid)


def _run(model, terrain, seconds=1.0, integrator="rk4", start=None):
    """The base position and every contact point's position every 10 ms of a run from the
    start on ``terrain`` (or ``start``), the wheels driven 200 N m above their holding torques."""
    start = stability.start(model, terrain) if start is None else start
    sim = Simulator(model, terrain, 1e-3, start.y, integrator)
    tau = np.r_[start.wheel_torques + 200.0, start.arm_torques]
    out = []
    for _ in range(int(round(seconds / 0.01))):
        sim.advance(0.01, tau)
        out.append(np.vstack([sim.y[4:7], sim.contacts().position]))
    return np.array(out)


@pytest.mark.parametrize("name", PLANES)
def test_a_heightfield_sampling_a_plane_gives_the_plane_run(name):
    """Physics: on its grid the heightfield is the ground (its fallback plane is 50 m below), and
    its bilinear patches of a plane are that plane: the start and 1 s of driving equal the
    plane's to 1e-9 m (base and every contact point)."""
    model = M.cat262c(n_contact_points=32)
    plane, grid = _sampled(PLANES[name])
    a, b = _run(model, plane), _run(model, grid)
    assert np.abs(a[-1, 0] - a[0, 0]).max() > 0.05  # it drove
    assert np.abs(a - b).max() < 1e-9


def test_the_implicit_step_on_a_heightfield_sampling_a_plane_gives_the_plane_run():
    """Physics: the implicit step linearises each point on the patch under it, which for a
    sampled plane is the plane (no twist): 0.5 s of implicit_euler on the 10 deg slope's grid
    equals the plane's to 1e-9 m, from the same start (the starts differ by round-off, which
    can flip a point's sticking/sliding branch of the linearisation at rest: an O(h) change of
    the step, not of the physics; the starts' equality is the RK4 test's)."""
    model = M.cat262c(n_contact_points=8)
    plane, grid = _sampled(PLANES["10 deg slope"])
    start = stability.start(model, plane)
    a, b = (_run(model, t, 0.5, "implicit_euler", start) for t in (plane, grid))
    assert np.abs(a[-1, 0] - a[0, 0]).max() > 0.01  # it moved
    assert np.abs(a - b).max() < 1e-9


def test_plane_jacobians_refuse_a_heightfield_in_one_line():
    """Behaviour: the derivative in the terrain inputs' plane does not apply to a heightfield
    (the plane does not move it): a one-line ValueError, not a wrong matrix."""
    from ssmm_core.engine import derivatives
    from ssmm_core.engine.dynamics import Data

    model = M.cat262c(n_contact_points=4)
    _, grid = _sampled(PLANES["flat"])
    sim = Simulator(model, grid, 1e-3, stability.start(model, grid).y)
    with pytest.raises(ValueError, match="heightfield") as err:
        derivatives.plane_jacobians(model, Data(model), sim.y, np.zeros(model.n_joints), grid)
    assert "\n" not in str(err.value)


def test_the_kernel_terrain_is_the_planes_alone_without_a_heightfield():
    """Behaviour: a planes terrain reaches the kernels as its (n, 8) array, a heightfield's as
    (planes, grid): two numba types, so the planes' kernels hold no heightfield code."""
    plane, grid = _sampled(PLANES["flat"])
    assert plane.kernel_terrain is plane.planes and plane.grid is None
    assert grid.kernel_terrain[0] is grid.planes and grid.kernel_terrain[1] is grid.grid
    assert not grid.grid.flags.writeable and grid.n_planes == 1


def test_the_kernels_query_is_the_bilinear_patch():
    """Behaviour, independent reference: the compiled height and normal at random points equal the
    numpy bilinear interpolation and the normal of its finite-difference gradient; off the grid
    the fallback plane holds."""
    rng = np.random.default_rng(3)
    grid = hf.Heightfield(rng.normal(scale=0.05, size=(7, 9)), 0.3, (-1.0, -0.5))
    terrain = Terrain.flat(offset=-2.0).with_heightfield(grid)
    x0, x1, y0, y1 = grid.extent
    for x, y in zip(rng.uniform(x0, x1, 50), rng.uniform(y0, y1, 50)):
        assert terrain.height(x, y) == pytest.approx(grid.height(x, y), abs=1e-12)
        e = 1e-6
        gx = (grid.height(x + e, y) - grid.height(x - e, y)) / (2 * e)
        gy = (grid.height(x, y + e) - grid.height(x, y - e)) / (2 * e)
        n, _ = terrain.plane_at(x, y)
        np.testing.assert_allclose(n, np.array([-gx, -gy, 1.0]) / math.sqrt(1 + gx * gx + gy * gy), atol=1e-7)
    assert terrain.height(x1 + 0.1, 0.0) == -2.0 and terrain.height(0.0, y0 - 0.1) == -2.0
    assert terrain.heightfield.extent == grid.extent and np.array_equal(terrain.heightfield.heights, grid.heights)


@pytest.mark.parametrize("tracks", hf.TRACKS)
def test_bounded_contact_on_a_rough_heightfield_equals_every_point(tracks):
    """Behaviour, independent reference (the path that evaluates every point): the bounded
    contact's skip, bounded by the grid's block maxima, never skips a point in contact, on an
    ISO 8608 class E road (with the piecewise fallback under part of the machine)."""
    model = M.cat262c(n_contact_points=32)
    road = hf.iso8608_heightfield("E", 6.0, 4.0, 0.05, seed=1, tracks=tracks, origin=(-1.0, -2.0))
    terrain = Terrain.flat().with_heightfield(road)  # x < -1 m: the plane z = 0
    rng = np.random.default_rng(7)
    seen = {"skipped": 0, "in contact": 0}
    for height in (1.2, 0.95, 0.92, 0.9, 0.85):
        for _ in range(3):
            y = _state(model, rng, height, tilt=0.1)
            bounded, full = _both(model, terrain, y, rng.normal(scale=500.0, size=model.n_joints))
            _assert_same(bounded, full)
            seen["skipped"] += bounded[4].sum()
            seen["in contact"] += (full[3] > 0).sum()
    assert seen["skipped"] > 0 and seen["in contact"] > 0


def test_a_5_cm_step_heightfield_starts_as_the_piecewise_step():
    """Physics: the rear wheels on a 5 cm step (x < 0.4 m) as a heightfield of 1 cm cells (the
    step a one-cell ramp) and as two planes: the same start pitch within 0.2 deg."""
    model = M.cat262c()
    step = Terrain.piecewise(((0, 0, 1), 0.0), [((-1e3, 0.4, -1e3, 1e3), (0, 0, 1), 0.05)])
    xs = np.arange(-3.0, 3.0 + 1e-9, 0.01)
    heights = np.tile(np.where(xs < 0.4 - 1e-9, 0.05, 0.0), (401, 1))
    grid = Terrain.flat().with_heightfield(hf.Heightfield(heights, 0.01, (-3.0, -2.0)))
    a, b = equilibrium.solve(model, step), equilibrium.solve(model, grid)
    assert a.found and b.found
    assert math.degrees(a.pose["pitch"]) > 1.0  # the step pitches it
    assert abs(math.degrees(a.pose["pitch"] - b.pose["pitch"])) < 0.2


def _periodogram(z, dx):
    """One-sided PSD estimate (m³) at k / (N dx), k = 1 .. N/2 - 1: 2 |Z_k|² dx / N."""
    N = len(z)
    Z = np.fft.rfft(z - z.mean())
    k = np.arange(1, (N + 1) // 2)
    return k / (N * dx), 2.0 * np.abs(Z[k]) ** 2 * dx / N


@pytest.mark.parametrize("seed", [1, 2])
@pytest.mark.parametrize("road", ["C", "E"])
def test_iso8608_track_psd_is_the_class_psd(road, seed):
    """Physics (ISO 8608: Gd(n) = Gd(n0) (n/n0)^-2, n0 = 0.1 cycle/m, Gd(n0) 256e-6 m³ for C, 4096e-6 for
    E): each track's periodogram, averaged in octave bands over the band the grid resolves,
    within 20 % of the class's PSD there; the independent tracks uncorrelated."""
    length, cell, track = 200.0, 0.05, 1.6
    level = {"C": 256e-6, "E": 4096e-6}[road]
    grid = hf.iso8608_heightfield(road, length, 4.0, cell, seed, "independent", track)
    rows = hf.track_rows(grid.shape[0], cell, track)
    for row in rows:
        n, G = _periodogram(grid.heights[row], cell)
        lo = n[0]
        while lo * 2 <= n[-1]:
            band = (n >= lo) & (n < 2 * lo)
            target = (level * (n[band] / 0.1) ** -2.0).mean()
            assert abs(G[band].mean() / target - 1.0) < 0.2, (row, lo)
            lo *= 2
    left, right = grid.heights[rows[1]], grid.heights[rows[0]]
    assert abs(np.corrcoef(left, right)[0, 1]) < 0.5
    flat = hf.iso8608_heightfield(road, length, 4.0, cell, seed, "correlated")
    assert np.array_equal(flat.heights[0], flat.heights[-1])


def test_iso8608_same_seed_same_grid():
    """Behaviour: the seed fixes the grid; another seed gives another."""
    a = hf.iso8608_heightfield("D", 20.0, 3.0, 0.1, 5, "independent")
    b = hf.iso8608_heightfield("D", 20.0, 3.0, 0.1, 5, "independent")
    c = hf.iso8608_heightfield("D", 20.0, 3.0, 0.1, 6, "independent")
    assert np.array_equal(a.heights, b.heights) and not np.allclose(a.heights, c.heights)
    assert a.extent == pytest.approx((-10.0, 10.0, -1.5, 1.5))


def test_iso8608_classes_are_the_standards():
    """Behaviour: Gd(n0) of the classes A-H, 16e-6 m³ times 4 a class (ISO 8608 table); a bad class is refused."""
    assert hf.iso8608_level("A") == 16e-6 and hf.iso8608_level("h") == pytest.approx(262144e-6)
    assert hf.iso8608_level(1e-4) == 1e-4
    with pytest.raises(ValueError, match="class"):
        hf.iso8608_level("Z")


@pytest.mark.parametrize("suffix", [".npy", ".csv"])
def test_terrain_file_with_a_heightfield_round_trips(tmp_path, suffix):
    """Behaviour: a heightfield saved as .npy or CSV, named by a terrain file's [heightfield]
    table (relative to the file), loads back with its cell and origin over the planes."""
    grid = hf.Heightfield(np.arange(12.0).reshape(3, 4) / 100.0, 0.5, (1.0, -2.0))
    grid.save(tmp_path / f"g{suffix}")
    (tmp_path / "t.toml").write_text(terrain_text([((0, 0, 1), -1.0, None)], (f"g{suffix}", 0.5, (1.0, -2.0))),
                                     encoding="utf-8")
    terrain = load_terrain(tmp_path / "t.toml")
    np.testing.assert_array_equal(terrain.heightfield.heights, grid.heights)
    assert terrain.heightfield.origin == (1.0, -2.0) and terrain.height(2.25, -1.5) == pytest.approx(grid.height(2.25, -1.5))
    assert terrain.height(0.0, 0.0) == -1.0  # off the grid: the plane


def test_bad_heightfield_files_are_one_line_errors(tmp_path):
    """Behaviour: a missing or ragged file, or a bad table, is a one-line error naming the source."""
    (tmp_path / "bad.csv").write_text("1,2,3\n4,5\n", encoding="utf-8")
    for text in ['[heightfield]\nfile = "nothere.npy"\ncell = 0.1\n', '[heightfield]\nfile = "bad.csv"\ncell = 0.1\n',
                 '[heightfield]\nfile = "bad.csv"\n', '[heightfield]\nfile = "bad.txt"\ncell = 0.1\n']:
        with pytest.raises(ValueError) as err:
            parse_terrain(text, "t.toml", tmp_path)
        assert str(err.value).startswith("t.toml: bad [heightfield] table") and "\n" not in str(err.value)


def _scenario(tmp_path, terrain):
    from harness.scenarios import load_scenario

    path = tmp_path / "s.toml"
    path.write_text(f'duration = "1 s"\n[terrain]\n{terrain}\n', encoding="utf-8")
    return load_scenario(path)


def test_scenario_iso8608_keys_reach_the_system_and_the_run_folder(tmp_path):
    """Behaviour: [terrain] iso8608 keys give the grid they say; the system's plant gets it as its
    terrain text, the grid saved in the run folder, and starts on it."""
    from harness.cosim import experiment

    s = _scenario(tmp_path, 'iso8608 = "C"\nlength = "12 m"\nwidth = "4 m"\ncell = "5 cm"\nseed = 3\ntracks = "independent"')
    grid = hf.iso8608_heightfield("C", 12.0, 4.0, 0.05, 3, "independent")
    terrain = experiment.scenario_terrain(s)
    np.testing.assert_array_equal(terrain.heightfield.heights, grid.heights)
    system = experiment.system_for(s, tmp_path / "run")
    saved = np.load(tmp_path / "run" / experiment.HEIGHTFIELD_FILE)
    np.testing.assert_array_equal(saved, grid.heights)
    plant_terrain = parse_terrain(system.component("plant").parameters["terrain"])
    np.testing.assert_array_equal(plant_terrain.planes, terrain.planes)
    np.testing.assert_array_equal(plant_terrain.grid, terrain.grid)
    assert system.start.found


@pytest.mark.parametrize("keys, message", [
    ('iso8608 = "Q"\nlength = 10\nwidth = 3\ncell = 0.1', "class"),
    ('iso8608 = "C"\nwidth = 3\ncell = 0.1', "needs length"),
    ('iso8608 = "C"\nlength = 10\nwidth = 3', "needs cell"),
    ('heightfield = "x.npy"\niso8608 = "C"\ncell = 0.1', "exactly one"),
    ('heightfield = "x.npy"\ncell = 0.1\nseed = 2', "does not go with"),
    ('heightfield = "missing.npy"\ncell = 0.1', "missing.npy"),
    ('iso8608 = "C"\nlength = 10\nwidth = 3\ncell = 0.1\ntracks = "both"', "tracks"),
])
def test_bad_scenario_heightfield_keys_name_the_line(tmp_path, keys, message):
    """Behaviour: each bad [terrain] heightfield key is a one-line error at its file:line."""
    from harness.scenarios import ScenarioError

    with pytest.raises(ScenarioError) as err:
        _scenario(tmp_path, keys)
    text = str(err.value)
    assert message in text and "\n" not in text and f"{tmp_path / 's.toml'}:" in text


def test_core_run_of_a_heightfield_scenario_drives_on_the_grid(tmp_path):
    """Behaviour: the plant's constructors (the FMU's, through its terrain text) build the
    heightfield; the run starts at rest on the ISO 8608 road and its wheels follow the grid (the
    contact points' depth measured from the numpy bilinear height)."""
    from harness.cosim.core_run import core_components

    s = _scenario(tmp_path, 'iso8608 = "B"\nlength = "20 m"\nwidth = "4 m"\ncell = "5 cm"\nseed = 2')
    c = core_components(s)
    grid = c.sim.terrain.heightfield
    np.testing.assert_array_equal(grid.heights, hf.iso8608_heightfield("B", 20.0, 4.0, 0.05, 2).heights)
    contacts = c.sim.contacts()
    assert c.start.found and contacts.n_active > 0
    for p in contacts.position[contacts.in_contact]:
        assert -0.05 < p[2] - grid.height(p[0], p[1]) < 0.0  # pressed in, a few cm at most


@pytest.mark.slow  # compiles the heightfield's cfuncs (the outputs kernel on (planes, grid))
def test_native_step_on_a_heightfield_equals_the_python_api():
    """Behaviour (plumbing): the C-callable step and outputs of a heightfield's kind give, bit for
    bit, Simulator.advance and PlantOutputs on the grid; a step of the other kind refuses the
    ctx (2), changing nothing."""

    from ssmm_core.components import native_step, plant
    from ssmm_core.parsers import machine as machines
    from test_native_step import REFRESH, STEP, _plant

    road = hf.iso8608_heightfield("C", 12.0, 4.0, 0.05, seed=1)
    terrain = Terrain.flat().with_heightfield(road)
    a, b = (plant.build_simulator(plant.PlantParameters(), machines.load("cat262c"), terrain) for _ in range(2))
    reals, ctx, arrays, outputs, lazy = _plant(a)
    ctx[native_step.CTX_PLANE] = 0  # the terrain is the grid's, not the terrain inputs'
    tau = [900.0, 900.0, 400.0, 400.0, 0.0]
    reals[:5] = tau
    before = a.y.copy()
    assert STEP(native_step.simulator_step("euler").address)(ctx.ctypes.data, 0.0, 1e-3) == 2
    assert a.y.tobytes() == before.tobytes()
    step = STEP(native_step.simulator_step("euler", heightfield=True).address)
    for k in range(200):
        assert step(ctx.ctypes.data, k * 1e-3, 1e-3) == 0
        b.advance(1e-3, tau)
    assert a.y.tobytes() == b.y.tobytes()
    assert REFRESH(native_step.plant_outputs_refresh(heightfield=True).address)(ctx.ctypes.data) == 0
    expected = plant.PlantOutputs(b).values()
    assert reals[arrays["out_slots"]].tolist() == [
        float(int(expected[o.slot])) if o.kind == "Integer" else expected[o.slot] for o in lazy]
