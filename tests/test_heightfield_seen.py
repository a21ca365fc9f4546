"""A heightfield seen: the animation draws it (shaded by height) with the machine on it, the
report of a run on it shows the ground under each wheel track and the ride's spectra, and the
ISO 8608 ride study (``ssmm iso8608``) writes its table of RMS values per class and speed."""
import csv
import json
import math

import numpy as np
import pytest

from harness.cosim import experiment
from harness.cosim.core_run import run_core
from harness.results import animate, plots, report
from harness.scenarios import ScenarioError, load_scenario
from harness.studies import iso8608, sweep
from ssmm_core.engine.contact import Terrain, terrain_text
from ssmm_core.engine.heightfield import Heightfield

from fmu_helpers import fmu_dir, fmus  # noqa: F401 - session fixtures (FMUs built once)
from test_animate import CANVAS, CHROMIUM, _chromium, _page_json, _probe, _project, write_results

ROAD = '''description = "Straight on an ISO 8608 road"
duration = "{duration} s"
[joystick]
instants = [0, 0.5, 0.9, 100]
values = [0, 0, 1, 1]
accelerator = 0.3
linear = 1.0
[arm]
reference = "-30 deg"
[terrain]
iso8608 = "{road}"
length = "12 m"
width = "4 m"
cell = "5 cm"
seed = 1
tracks = "{tracks}"
origin = ["-4 m", "-2 m"]
'''


def road_run(out, duration=2.0, road="C", tracks="correlated"):
    """A results folder of an ssmm_core run on an ISO 8608 road (columns as an FMU run's; the
    plant's terrain text naming the grid saved in the folder, as ``ssmm run`` does)."""
    out.mkdir(parents=True, exist_ok=True)
    path = out.parent / f"{out.name}.toml"
    path.write_text(ROAD.format(duration=duration, road=road, tracks=tracks), encoding="utf-8")
    sc = load_scenario(path)
    data, _ = run_core(sc)
    columns = {"time": data["time"], **sc.inputs_on(data["time"]), **{n: v for n, v in data.items() if n != "time"}}
    meta = {"scenario": sc.name, "description": sc.description, "duration": duration, "load_mass": 0.0,
            "components": {"plant": {"parameters": {"contact_points_per_wheel": 32,
                                                    "terrain": experiment.heightfield_terrain_text(sc, out)}}}}
    return write_results(out, columns, meta)


@pytest.fixture(scope="module")
def on_road(tmp_path_factory):
    """2 s on a class C road (tracks correlated: the heights vary along x only)."""
    return road_run(tmp_path_factory.mktemp("seen") / "road")


# ------------------------------------------------------------------------------ the animation

def test_the_planes_leave_the_heightfield_out():
    """Analytic: a window split by a grid's extent gives the plane's cells around it and none
    inside it; the grid's cells span its extent, coloured from the low colour at its lowest
    cell to the high colour at its highest."""
    planes = Terrain.flat().planes
    cells = animate.terrain_cells(planes, (-10.0, 10.0, -5.0, 5.0), hole=(-4.0, 8.0, -2.0, 2.0))
    assert len(cells) == 8  # 3 x 3 around the hole, less the hole
    area = sum((b - a) * (d - c) for a, b, c, d, _ in cells)
    assert area == pytest.approx(20 * 10 - 12 * 4)
    heights = np.tile(np.linspace(0.0, 0.3, 31), (5, 1))  # rising along x
    grid = Heightfield(heights, 0.1, (0.0, -0.2))
    quads, rgb = animate.heightfield_quads(grid)
    assert quads.shape == (30 * 4, 4, 3)
    assert quads[:, :, 0].min() == 0.0 and quads[:, :, 0].max() == pytest.approx(3.0)
    low, high = (np.array(animate.height_colors(z, 0.0, 0.3)) for z in (0.0, 0.3))
    lowest, highest = np.argmin(quads[:, :, 2].mean(axis=1)), np.argmax(quads[:, :, 2].mean(axis=1))
    assert np.abs(rgb[lowest] - low).max() < 0.02 and np.abs(rgb[highest] - high).max() < 0.02
    coarse = animate.heightfield_quads(grid, 4)[0]  # merged cells still cover the grid
    assert coarse[:, :, 0].max() == pytest.approx(3.0) and coarse[:, :, 1].max() == pytest.approx(0.2)


def test_the_page_carries_the_grid_it_drove_on(on_road, tmp_path):
    """Behaviour: the page's heightfield is the run's grid (every node, its height range), the
    planes' cells leave its extent out, and each point in contact has the normal of the grid's
    bilinear patch under it (the grid's normal from its heights by finite differences)."""
    scene = animate.load_scene(on_road, 0.1)
    grid = np.load(on_road / plots.HEIGHTFIELD_FILE)
    page = _page_json(animate.write_page(scene, tmp_path / "road.html"))
    hf = page["terrain"]["heightfield"]
    np.testing.assert_allclose(np.array(hf["heights"]), grid, atol=6e-5)  # to 0.1 mm
    assert hf["x"][0] == pytest.approx(-4.0) and hf["x"][-1] == pytest.approx(8.0)
    assert hf["range"] == pytest.approx([grid.min(), grid.max()])
    for quad in page["terrain"]["quads"]:  # no plane drawn over the grid
        q = np.array(quad)
        centre = q[:, :2].mean(axis=0)
        assert not (-4.0 < centre[0] < 8.0 and -2.0 < centre[1] < 2.0)
    f = len(scene.time) - 1
    on = np.flatnonzero(scene.normal_force[f] > 0)
    assert len(on) > 4
    for c in on:  # the cell's bilinear patch z = h00 (1-s)(1-t) + h10 s (1-t) + h01 (1-s) t + h11 s t
        sx, sy = (scene.contact_position[f, c, :2] - (-4.0, -2.0)) / 0.05
        i, j = int(sx), int(sy)
        s, t = sx - i, sy - j
        h00, h10, h01, h11 = grid[j, i], grid[j, i + 1], grid[j + 1, i], grid[j + 1, i + 1]
        slope = [((h10 - h00) * (1 - t) + (h11 - h01) * t) / 0.05, ((h01 - h00) * (1 - s) + (h11 - h10) * s) / 0.05]
        n = np.array([-slope[0], -slope[1], 1.0]) / math.hypot(1.0, *slope)
        np.testing.assert_allclose(scene.contact_normal[f, c], n, atol=1e-6)


def test_a_large_grid_is_carried_every_kth_node():
    """Analytic: a grid over the page's budget is drawn every k-th node, k the smallest that
    fits, its last row and column kept (the drawn grid spans the whole extent)."""
    grid = Heightfield(np.zeros((101, 2001)), 0.05)
    k = animate.heightfield_stride(grid, animate.PAGE_NODES)
    xs, ys, h = animate.heightfield_nodes(grid, k)
    assert len(xs) * len(ys) <= animate.PAGE_NODES < (-(-2001 // (k - 1)) + 1) * (-(-101 // (k - 1)) + 1)
    assert xs[-1] == pytest.approx(grid.extent[1]) and ys[-1] == pytest.approx(grid.extent[3])
    assert h.shape == (len(ys), len(xs))


@pytest.mark.slow
@pytest.mark.skipif(CHROMIUM is None, reason="Chromium is not installed (Debian: apt-get install chromium)")
def test_the_page_draws_the_ground_shaded_by_its_height(on_road, tmp_path):
    """Independent reference: in a headless-Chromium screenshot of the page of a run on a road
    whose heights vary along x, the colour of the ground at the pixels where grid nodes behind
    the machine project (the page's camera matrices) follows each node's height, from the
    low colour towards the high one (rank correlation); the machine is drawn (Cat yellow)."""
    from PIL import Image
    from scipy.stats import spearmanr

    page = animate.write_page(animate.load_scene(on_road, 0.05), tmp_path / "page.html")
    options = f"t=0&size={CANVAS[0]}x{CANVAS[1]}&follow=0"
    state = _probe(page, options, tmp_path)
    shot = tmp_path / "shot.png"
    _chromium(page, options, tmp_path, f"--screenshot={shot}")
    rgb = np.asarray(Image.open(shot).convert("RGB")).astype(float)[:CANVAS[1], :CANVAS[0]]
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    assert ((r > 120) & (g > 80) & (b < 70) & (r - b > 100)).sum() > 2000, "no machine in the screenshot"

    grid = Heightfield(np.load(on_road / plots.HEIGHTFIELD_FILE), 0.05, (-4.0, -2.0))
    xs, ys = np.arange(-3.9, -1.8, 0.05), np.r_[np.arange(-1.9, -0.4, 0.1), np.arange(0.5, 1.95, 0.1)]
    nodes = np.array([(x, y, grid.height(x, y)) for x in xs for y in ys])  # behind the machine, off its trail
    uv = np.rint(_project(nodes, state)).astype(int)
    seen = (uv[:, 0] >= 0) & (uv[:, 0] < CANVAS[0]) & (uv[:, 1] >= 60) & (uv[:, 1] < CANVAS[1])
    assert seen.sum() > 200, "the grid behind the machine is off the canvas"
    pixels = rgb[uv[seen, 1], uv[seen, 0]]
    # along the ramp blue-grey (low) -> sand (high), (r - b) / (r + g + b) rises; lighting scales it away
    tone = (pixels[:, 0] - pixels[:, 2]) / pixels.sum(axis=1)
    rho = spearmanr(nodes[seen, 2], tone).statistic
    assert rho > 0.8, f"the ground's colour does not follow the heights (rank correlation {rho:.2f})"


# ------------------------------------------------------------------------------ the report

def _track_run(tmp_path):
    """A run dict (no simulation): the base at z = 0.97 m driving along x at 1 m/s, level, over a
    grid of heights 0.02 sin(2 pi x / 1.5 m) along x and +0.01 m on the left half (y > 0)."""
    x = np.arange(-3.0, 6.0 + 1e-9, 0.02)
    y = np.arange(-2.0, 2.0 + 1e-9, 0.02)
    heights = 0.02 * np.sin(2 * np.pi * x / 1.5)[None, :] + np.where(y > 0, 0.01, 0.0)[:, None]
    np.save(tmp_path / "hf.npy", heights)
    text = terrain_text([((0.0, 0.0, 1.0), 0.0, None)], (tmp_path / "hf.npy", 0.02, (-3.0, -2.0)))
    t = np.arange(0.0, 3.0, 0.01)
    run = {"time": t, "meta": {"components": {"plant": {"parameters": {"terrain": text}}}}, "dir": tmp_path,
           "load_mass": 0.0, "machine": None}
    for k, v in enumerate([1.0, 0.0, 0.0, 0.0], 1):
        run[f"plant.base.quaternion[{k}]"] = np.full(len(t), v)
    run.update({"plant.base.position.x": t, "plant.base.position.y": np.zeros(len(t)),
                "plant.base.position.z": np.full(len(t), 0.97)})
    return run


def test_wheel_tracks_are_the_ground_under_each_wheel(tmp_path):
    """Analytic: driving along x, each wheel's track is the grid's profile at the wheel's x
    (the base's x plus the wheel joint's x in F1) on its side's height; the distance travelled is
    the base's x."""
    run = _track_run(tmp_path)
    s, xy, ground = plots.wheel_tracks(run)
    np.testing.assert_allclose(s, run["plant.base.position.x"], atol=1e-12)
    r = plots.machine()["r_wheels"]
    for k in range(4):
        xk = run["plant.base.position.x"] + r[k, 0]
        expected = 0.02 * np.sin(2 * np.pi * xk / 1.5) + (0.01 if r[k, 1] > 0 else 0.0)
        np.testing.assert_allclose(xy[:, k, 0], xk, atol=1e-12)
        np.testing.assert_allclose(ground[:, k], expected, atol=2e-5)  # bilinear between 2 cm nodes


def test_welch_psd_of_a_sine_holds_its_power():
    """Analytic: the Welch PSD of a sine of amplitude A at 4.2 Hz peaks at 4.2 Hz and integrates
    to its variance A^2 / 2."""
    t = np.arange(0.0, 8.0, 0.005)
    x = 0.3 * np.sin(2 * np.pi * 4.2 * t) + 1.0
    f, psd = plots.welch_psd(t, x)
    assert f[np.argmax(psd)] == pytest.approx(4.2, abs=f[1])
    assert np.trapezoid(psd, f) == pytest.approx(0.3 ** 2 / 2, rel=0.03)


def test_ride_rms_of_known_signals():
    """Analytic: RMS of a sine's vertical acceleration about its mean, of a pitch rate and of an
    arm error (the reference minus the angle) over the steady window (1 s after the joystick
    is held)."""
    t = np.arange(0.0, 6.0, 0.005)
    run = {"time": t, "joystick.linear": np.where(t >= 1.0, 1.0, 0.0),
           "plant.imu.specific_force.z": 9.81 + 0.5 * np.sin(2 * np.pi * 3 * t),
           "plant.base.omega.y": np.full(len(t), np.radians(2.0)),
           "arm.reference": np.full(len(t), -0.5), "plant.arm[1].angle": np.full(len(t), -0.5 - np.radians(0.25)),
           "plant.base.velocity_world.x": np.ones(len(t)), "plant.base.velocity_world.y": np.zeros(len(t))}
    values = plots.ride_rms(run)
    assert values["rms_vertical_acceleration"] == pytest.approx(0.5 / math.sqrt(2), rel=1e-3)
    assert values["rms_pitch_rate"] == pytest.approx(2.0)
    assert values["rms_arm_angle_error"] == pytest.approx(0.25) and values["mean_arm_angle_error"] == pytest.approx(0.25)
    assert values["mean_speed"] == pytest.approx(1.0)
    assert plots.ride_window(run) == pytest.approx((2.0, t[-1]))


@pytest.mark.slow
def test_the_report_of_a_road_run_shows_its_tracks_and_spectra(on_road, tmp_path):
    """Behaviour: the report of a run on a heightfield has the track-profile and PSD figures and
    the ride section; a plane run's report has none of them. The folder moved elsewhere still
    finds its grid (the path run.json names has gone)."""
    html = report.report_single_run(on_road).read_text(encoding="utf-8")
    for name in ("track_profiles.png", "ride_psd.png"):
        assert f'src="{name}"' in html and (on_road / name).exists()
    assert "Ride on the heightfield" in html and "RMS base vertical acceleration" in html
    moved = tmp_path / "moved"
    moved.mkdir()
    for name in ("results.csv", "run.json", plots.HEIGHTFIELD_FILE):
        (moved / name).write_bytes((on_road / name).read_bytes())
    (on_road.parent / "elsewhere").mkdir(exist_ok=True)
    original = on_road / plots.HEIGHTFIELD_FILE
    hidden = on_road.parent / "elsewhere" / plots.HEIGHTFIELD_FILE
    original.rename(hidden)
    try:
        terrain = plots.run_terrain(plots.load_run(moved))
        np.testing.assert_array_equal(terrain.heightfield.heights, np.load(moved / plots.HEIGHTFIELD_FILE))
    finally:
        hidden.rename(original)

    flat = write_results(tmp_path / "flat", {n: v for n, v in plots.load_run(on_road).items()
                                             if isinstance(v, np.ndarray)}, {"scenario": "flat"})
    html = report.report_single_run(flat).read_text(encoding="utf-8")
    assert "track_profiles.png" not in html and "ride_psd.png" not in html and "Ride on the heightfield" not in html


# ------------------------------------------------------------------------------ the study

def test_sweep_sets_the_road_class_and_the_accelerator(tmp_path):
    """Behaviour: terrain.iso8608 and joystick.accelerator are sweep names; a point's scenario
    gets its class (its grid and its scenario text) and accelerator; a scenario without an
    ISO 8608 road, or a bad class or accelerator, is a one-line error naming the --set."""
    path = tmp_path / "study.toml"
    path.write_text(iso8608.scenario_text([1.0], 4.0, 1), encoding="utf-8")
    a, c = sweep.check_grid(path, {"terrain.iso8608": ["A", "C"], "joystick.accelerator": [0.3]})
    assert a.terrain_heightfield["iso8608"] == "A" and c.terrain_heightfield["iso8608"] == "C"
    assert 'iso8608 = "C"' in c.text and "accelerator = 0.3" in c.text
    assert c.inputs_at(3.0)["joystick.accelerator"] == pytest.approx(0.3)
    grid_a, grid_c = (experiment.scenario_terrain(s).heightfield.heights for s in (a, c))
    assert np.std(grid_c) == pytest.approx(4 * np.std(grid_a))  # same seed, 16 times the PSD
    for parameters, message in (({"terrain.iso8608": ["Q"]}, "class"),
                                ({"joystick.accelerator": [1.5]}, "within [0, 1]")):
        with pytest.raises(ScenarioError) as err:
            sweep.check_grid(path, parameters)
        assert message in str(err.value) and "--set" in str(err.value) and "\n" not in str(err.value)
    with pytest.raises(ScenarioError, match="no ISO 8608 road"):
        sweep.check_grid("straight", {"terrain.iso8608": ["A"]})


def test_study_speeds_are_within_the_drive():
    """Behaviour: a speed is its fraction of the machine file's top speed (3.33 m/s), and one
    beyond it is refused in one line."""
    assert iso8608.accelerators([1.0, 2.0]) == pytest.approx([1.0 / 3.33, 2.0 / 3.33])
    with pytest.raises(ScenarioError, match="top speed"):
        iso8608.accelerators([5.0])


@pytest.mark.parametrize("argv, message", [(["--classes", "A,Z"], "--classes Z"), (["--speeds", "5"], "top speed"),
                                           (["--duration", "2"], "--duration 2")])
def test_study_bad_input_is_one_line_and_exit_2(argv, message, tmp_path, capsys):
    """Behaviour: a bad class, speed or run length is refused in one line, exit status 2, before
    anything is written or run."""
    from harness import cli

    assert cli.main(["iso8608", *argv, "--out", str(tmp_path / "study")]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1 and "Traceback" not in err
    assert not (tmp_path / "study").exists()


@pytest.mark.slow
def test_the_study_on_a_tiny_grid_writes_its_table(fmu_dir, tmp_path):
    """Physics and behaviour: two classes at 1 m/s through the FMUs on Dask: the table (CSV,
    markdown, report) has the RMS columns, each point reached its speed, and the rougher road
    gives the larger response (class C: 16 times class A's PSD, the same seed)."""
    out = tmp_path / "study"
    rows = iso8608.study(out, ["A", "C"], [1.0], duration=5.0, fmu_dir=fmu_dir, n_workers=1, progress=False)
    assert [r["class"] for r in rows] == ["A", "C"] and not any(r["error"] for r in rows)
    with open(out / "iso8608.csv", encoding="utf-8", newline="") as fh:
        table = list(csv.DictReader(fh))
    assert {"rms_vertical_acceleration", "rms_pitch_rate", "rms_arm_angle_error"} <= set(table[0])
    a, c = ({k: float(v) for k, v in row.items() if k not in ("class", "error")} for row in table)
    assert a["mean_speed"] == pytest.approx(1.0, abs=0.05) and c["mean_speed"] == pytest.approx(1.0, abs=0.05)
    assert c["rms_vertical_acceleration"] > 1.5 * a["rms_vertical_acceleration"]
    assert c["rms_pitch_rate"] > 1.5 * a["rms_pitch_rate"]
    md = (out / "iso8608.md").read_text(encoding="utf-8")
    assert md.count("\n") == 4 and "RMS base vertical acceleration (m/s²)" in md
    assert "<table>" in (out / "report.html").read_text(encoding="utf-8") and (out / "iso8608.png").exists()
    point = json.loads((out / "1" / "point.json").read_text(encoding="utf-8"))
    assert point["row"]["rms_vertical_acceleration"] == pytest.approx(c["rms_vertical_acceleration"], rel=1e-3)
    assert 'iso8608 = "C"' in (out / "1" / "scenario.toml").read_text(encoding="utf-8")
