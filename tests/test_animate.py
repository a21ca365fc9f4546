"""``ssmm animate``: the drawn poses against forward kinematics, the recomputed contact forces
against the plant's outputs, the terrain drawing, the video files, and the page in headless
Chromium. Results folders are written here from ``ssmm_core`` runs or prescribed states (no FMUs)."""
import json
import math
import re
import shutil
import subprocess

import numpy as np
import pytest

from harness.results import animate, plots, report
from harness import cli
from harness.cosim.core_run import run_core
from ssmm_core.engine.contact import terrain_text
from harness.scenarios import load_scenario
from ssmm_core.engine import reference, spatial
from ssmm_core.engine.model import _quat_from_rpy, cat262c, load_parameters

PARAMS = load_parameters()
CHROMIUM = next((shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome") if shutil.which(n)), None)
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--enable-unsafe-swiftshader", "--force-device-scale-factor=1", "--hide-scrollbars",
                  "--window-size=900,600"]
VIRTUAL_TIME_MS = 3000  #: Chromium's --virtual-time-budget: how long the page runs before the DOM is read
CANVAS = (800, 450)  #: the page's canvas in the Chromium tests (its size= option), CSS px


def write_results(out, columns, meta, terrain_planes=None):
    """A results folder as ``ssmm run`` writes it: results.csv (time first), run.json (with the
    plant's ``terrain`` text parameter for piecewise planes)."""
    out.mkdir(parents=True, exist_ok=True)
    names = list(columns)
    with open(out / "results.csv", "w", encoding="utf-8") as fh:
        fh.write(",".join(f'"{n}"' for n in names) + "\n")
        np.savetxt(fh, np.column_stack([columns[n] for n in names]), fmt="%.12g", delimiter=",")
    if terrain_planes:
        meta = json.loads(json.dumps(meta))
        plant = meta.setdefault("components", {}).setdefault("plant", {}).setdefault("parameters", {})
        plant["terrain"] = terrain_text(terrain_planes)
    (out / "run.json").write_text(json.dumps(meta), encoding="utf-8")
    return out


def core_run_folder(out, scenario, duration):
    """Run a shipped scenario with ssmm_core alone for ``duration`` s and write its results folder
    with the column names of an FMU run (plant outputs prefixed ``plant.``)."""
    sc = load_scenario(scenario)
    sc.duration = duration
    data, _ = run_core(sc)
    columns = {"time": data["time"], **sc.inputs_on(data["time"]),
               **{n: v for n, v in data.items() if n != "time"}}
    meta = {"scenario": sc.name, "description": sc.description, "duration": duration, "load_mass": sc.load_mass,
            "components": {"plant": {"parameters": {"contact_points_per_wheel": 32}}}}
    return write_results(out, columns, meta, sc.terrain_planes)


@pytest.fixture(scope="module")
def step_run(tmp_path_factory):
    """The step scenario's first 5 s: it stands, then drives off towards the step (1.4 m by 5 s)."""
    return core_run_folder(tmp_path_factory.mktemp("anim") / "step", "step", 5.0)


# a prescribed pose: base turned 40 deg, rolled and pitched, arm at -10 deg, wheels at odd angles
POSE = dict(position=np.array([2.0, -1.0, 0.97]), rpy=np.radians([4.0, -3.0, 40.0]),
            wheels=np.array([0.3, -1.2, 2.0, 0.7]), arm=np.radians(-10.0))


def pose_folder(out):
    """Three records of the prescribed pose (at rest), at t = 0, 0.5, 1 s."""
    x = np.concatenate([_quat_from_rpy(POSE["rpy"]), POSE["position"], np.zeros(6)])
    cols = {"time": np.array([0.0, 0.5, 1.0])}
    names = ([f"base.quaternion[{k}]" for k in range(1, 5)] + [f"base.position.{a}" for a in "xyz"]
             + [f"base.omega.{a}" for a in "xyz"] + [f"base.velocity.{a}" for a in "xyz"])
    for name, value in zip(names, x):
        cols[f"plant.{name}"] = np.full(3, value)
    for k, angle in enumerate(POSE["wheels"], 1):
        cols[f"plant.wheel[{k}].angle"] = np.full(3, angle)
    cols["plant.arm[1].angle"] = np.full(3, POSE["arm"])
    return write_results(out, cols, {"scenario": "pose", "description": "a prescribed pose"})


def test_pose_matches_the_model_joint_locations_and_arm_tip(tmp_path):
    """Independent reference: wheel centres at the parameter file's joint positions and the arm tip
    by hand (joint at joint_position, pitched by joint_pitch + q, length l), both carried to the
    world by the base pose; checked in the scene and in the data embedded in the page."""
    scene = animate.load_scene(pose_folder(tmp_path / "pose"), 0.5)
    assert len(scene.time) == 3
    R = spatial.rq(_quat_from_rpy(POSE["rpy"])).T  # body to world
    p = POSE["position"]
    wheels = p + np.array(PARAMS["wheels"]["positions"]) @ R.T
    arm = PARAMS["arm"]
    theta = math.radians(arm["joint_pitch"]) + POSE["arm"]
    tip = p + R @ (np.array(arm["joint_position"]) + arm["lengths"][0] * np.array([math.cos(theta), 0, -math.sin(theta)]))
    model = cat262c()
    np.testing.assert_allclose(scene.position[1, list(model.wheel_bodies)], wheels, atol=1e-9)
    tip_index = model.contact_sets["arm_tip"][0]
    np.testing.assert_allclose(scene.contact_position[1, tip_index], tip, atol=1e-9)
    np.testing.assert_allclose(scene.rotation[1, 0], R, atol=1e-12)
    # a wheel's spoke turns with its joint angle: wheel 3's z axis in F1 is E_y(q)^T e_z = (sin q, 0, cos q)
    q3 = POSE["wheels"][2]
    np.testing.assert_allclose(scene.rotation[1, 3] @ [0, 0, 1], R @ [math.sin(q3), 0, math.cos(q3)], atol=1e-12)

    data = _page_json(animate.write_page(scene, tmp_path / "pose.html"))
    from scipy.spatial.transform import Rotation
    pos, quat = np.array(data["frames"]["position"][1]), np.array(data["frames"]["quaternion"][1])
    np.testing.assert_allclose(pos[list(model.wheel_bodies)], wheels, atol=1e-4)
    arm_body = model.arm_bodies[0]
    page_tip = pos[arm_body] + Rotation.from_quat(quat[arm_body]).apply([arm["lengths"][0], 0, 0])
    np.testing.assert_allclose(page_tip, tip, atol=1e-4)
    bucket = [pt for pt in data["parts"] if pt["body"] == arm_body and pt["kind"] == "box"]
    assert bucket and np.allclose(bucket[0]["centre"], [arm["lengths"][0], 0, 0])


def test_recomputed_normal_forces_equal_the_plant_wheel_outputs(step_run):
    """Independent reference: per-wheel normal forces the plant output during the run (with its
    tangential deformation state) equal the scene's per-point forces, recomputed from the recorded
    state alone, summed over each wheel."""
    scene = animate.load_scene(step_run, 0.1)
    run = plots.load_run(step_run)
    rows = animate.frame_indices(run["time"], 0.1)
    sets = cat262c().contact_sets
    for k in range(1, 5):
        recorded = run[f"plant.wheel[{k}].normal_force"][rows]
        np.testing.assert_allclose(scene.normal_force[:, sets[f"wheel[{k}]"]].sum(axis=1), recorded,
                                   rtol=1e-6, atol=1e-3)
    settled = scene.time > 2.0  # after the drop onto the ground at the start, it carries its weight
    assert scene.normal_force[settled].sum(axis=1).mean() == pytest.approx(cat262c().total_mass * 9.81, rel=0.05)


def test_frame_indices_pick_the_nearest_record():
    """Analytic: records every 0.005 s, frames every 0.012 s -> nearest records."""
    t = np.arange(0, 201) * 0.005
    idx = animate.frame_indices(t, 0.012)
    frames = np.arange(0, 1.0 + 0.006, 0.012)
    assert len(idx) == len(frames)
    assert np.all(np.abs(t[idx] - frames) <= 0.0025 + 1e-12)
    with pytest.raises(ValueError, match="positive"):
        animate.frame_indices(t, 0.0)


def test_terrain_geometry_of_a_step():
    """Analytic: the step scenario's 5 cm step at x = 3 m splits the ground into two cells at
    heights 0 and 0.05 m, joined by one 5 cm wall at x = 3 along the window's y range."""
    planes = np.array([[0, 0, 1, 0, -np.inf, np.inf, -np.inf, np.inf], [0, 0, 1, 0.05, 3, 1000, -1000, 1000]])
    quads, walls, grid = animate.terrain_geometry(planes, (0.0, 6.0, -2.0, 2.0))
    assert len(quads) == 2
    heights = sorted(float(q[:, 2].mean()) for q in quads)
    assert heights == pytest.approx([0.0, 0.05])
    assert len(walls) == 1
    np.testing.assert_allclose(walls[0][:, 0], 3.0)
    assert sorted(walls[0][:, 2]) == pytest.approx([0, 0, 0.05, 0.05])
    assert np.ptp(walls[0][:, 1]) == pytest.approx(4.0)
    # grid lines every metre: x = 0..3 on the low cell, 3..6 on the high one, y = -2..2 on both
    assert len(grid) == 4 + 4 + 5 + 5


@pytest.mark.slow
@pytest.mark.skipif(not shutil.which("ffmpeg"), reason="ffmpeg is not installed (Debian: apt-get install ffmpeg)")
def test_mp4_and_gif_have_one_frame_per_step(step_run, tmp_path):
    """Change-detector on the files: an mp4 and a gif of a 5 s run at 8 frames/s and double
    speed have 5 * 8 / 2 + 1 frames of the requested size (ffprobe and Pillow read them back)."""
    from PIL import Image

    mp4 = animate.animate(step_run, "mp4", fps=8, size="320x180", speed=2.0, out=tmp_path / "a.mp4", progress=False)
    probe = subprocess.run(["ffprobe", "-v", "error", "-count_frames", "-select_streams", "v:0", "-show_entries",
                            "stream=nb_read_frames,width,height", "-of", "json", str(mp4)],
                           capture_output=True, text=True, check=True)
    stream = json.loads(probe.stdout)["streams"][0]
    assert (stream["width"], stream["height"], int(stream["nb_read_frames"])) == (320, 180, 21)
    gif = animate.animate(step_run, "gif", fps=8, size="320x180", speed=2.0, out=tmp_path / "a.gif", progress=False)
    with Image.open(gif) as im:
        assert im.size == (320, 180) and im.n_frames == 21
    assert (step_run / animate.POSTER).exists()


@pytest.mark.slow
def test_cli_animate_html_report_and_trajectory(step_run, tmp_path, capsys):
    """Change-detector on the command: a page that loads nothing from outside with one frame per
    0.05 s of the 5 s run, the poster linked from the report, the x-y trajectory figure among the
    run's plots; user mistakes give one-line errors and exit status 2 (bad input)."""
    assert cli.main(["animate", str(step_run), "--format", "html", "--fps", "20"]) == 0
    page = (step_run / "animation.html").read_text(encoding="utf-8")
    assert not re.search(r"""<(script|link|img|iframe)[^>]+(src|href)=""", page)  # everything inline
    assert "OrbitControls" in page and len(_page_json(step_run / "animation.html")["frames"]["time"]) == 101
    html = report.report_single_run(step_run).read_text(encoding="utf-8")
    assert f'<a href="animation.html"><img src="{animate.POSTER}"' in html
    assert "trajectory_xy.png" in html and (step_run / "trajectory_xy.png").exists()
    capsys.readouterr()
    assert cli.main(["animate", str(tmp_path)]) == 2
    assert cli.main(["animate", str(step_run), "--size", "big"]) == 2
    assert cli.main(["animate", str(step_run), "--fps", "0"]) == 2
    err = capsys.readouterr().err
    assert "has no results.csv" in err and "WIDTHxHEIGHT" in err and "positive" in err
    assert "Traceback" not in err


def _page_json(path):
    text = path.read_text(encoding="utf-8")
    m = re.search(r'<script id="scene-data" type="application/json">(.*?)</script>', text, re.S)
    return json.loads(m.group(1))


def _chromium(page, options, tmp_path, *mode, budget_ms=VIRTUAL_TIME_MS):
    profile = tmp_path / f"profile{len(list(tmp_path.glob('profile*')))}"
    done = subprocess.run([CHROMIUM, *CHROMIUM_FLAGS, f"--virtual-time-budget={budget_ms}",
                           f"--user-data-dir={profile}", *mode,
                           f"{page.as_uri()}#{options}"], capture_output=True, text=True, timeout=180)
    return done.stdout


def _probe(page, options, tmp_path, budget_ms=VIRTUAL_TIME_MS):
    dom = _chromium(page, options + "&probe", tmp_path, "--dump-dom", budget_ms=budget_ms)
    m = re.search(r'<pre id="probe">(.*?)</pre>', dom, re.S)
    assert m and m.group(1), f"the page wrote no state; Chromium printed: {dom[:300]}"
    return json.loads(m.group(1))


def _yellow_parts_world(run_dir, t):
    """World points (n, 3) outlining the yellow parts (base box, arm cylinder) at the record
    nearest t, by the numpy reference kinematics (ssmm_core.engine.reference.link_transforms)."""
    run = plots.load_run(run_dir)
    i = int(np.argmin(np.abs(run["time"] - t)))
    model = cat262c()
    x = np.array([run[f"plant.base.{c}"][i] for c in
                  [f"quaternion[{k}]" for k in range(1, 5)] + [f"position.{a}" for a in "xyz"]] + [0.0] * 6)
    q = np.zeros(model.n_joints)
    for k, b in enumerate(model.wheel_bodies, 1):
        q[b - 1] = run[f"plant.wheel[{k}].angle"][i]
    arm = model.arm_bodies[0]
    q[arm - 1] = run["plant.arm[1].angle"][i]
    Xup = reference.link_transforms(model, x, q)
    X0 = [Xup[0]]
    for b in range(1, model.n_bodies):
        X0.append(Xup[b] @ X0[model.parent[b]])

    def world(body, pts):
        E, r = spatial.plux_parts(X0[body])
        return r + np.asarray(pts) @ E

    a, b, c = PARAMS["base"]["size"]
    corners = [[x, y, z] for x in PARAMS["base"]["contact_x"] for y in PARAMS["base"]["contact_y"]
               for z in PARAMS["base"]["contact_z"]]
    assert np.ptp(corners, axis=0) == pytest.approx([a, b, c])
    ang = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    sigma, length = PARAMS["arm"]["radius"], PARAMS["arm"]["lengths"][0]
    ring = np.column_stack([np.zeros(24), sigma * np.cos(ang), sigma * np.sin(ang)])
    arm_pts = np.vstack([ring, ring + [length, 0, 0]])
    return np.vstack([world(0, corners), world(arm, arm_pts)])


def _project(points, state):
    """CSS pixel coordinates (n, 2) of world points through the page's camera (three.js column-major)."""
    P = np.array(state["projection"]).reshape(4, 4).T
    V = np.array(state["view"]).reshape(4, 4).T
    clip = (P @ V @ np.column_stack([points, np.ones(len(points))]).T).T
    ndc = clip[:, :3] / clip[:, 3:4]
    return np.column_stack([(ndc[:, 0] + 1) / 2 * state["width"], (1 - ndc[:, 1]) / 2 * state["height"]])


@pytest.mark.slow
@pytest.mark.skipif(CHROMIUM is None, reason="Chromium is not installed (Debian: apt-get install chromium)")
def test_page_plays_and_shows_the_machine_where_the_run_puts_it(step_run, tmp_path):
    """Independent reference: in a screenshot of the page at t = 4.8 s (camera fixed where it
    starts), the Cat-yellow pixels (base box and arm) fill the box that the base box and the arm
    cylinder project to, computed here from the recorded state with ssmm_core's numpy
    kinematics and the page's camera matrices, and none lies outside it. The page also plays."""
    from PIL import Image

    page = animate.write_page(animate.load_scene(step_run, 0.02), tmp_path / "page.html")
    size = f"size={CANVAS[0]}x{CANVAS[1]}&follow=0"
    # the page's clock runs on requestAnimationFrame, which headless Chromium schedules loosely
    # under load (one CI run read the DOM before a second frame came): a longer budget on retry
    tries = []
    for budget_ms in (VIRTUAL_TIME_MS, 3 * VIRTUAL_TIME_MS, 10 * VIRTUAL_TIME_MS):
        played = _probe(page, f"play&{size}", tmp_path, budget_ms)
        tries.append({k: played[k] for k in ("time", "frame", "rendered", "playing")})
        if played["time"] > 0.25 and played["frame"] > 0 and played["rendered"] >= 3:  # 0.4 s seen under load
            break
    else:
        pytest.fail(f"the page did not play: {tries}")

    t = 4.8
    state = _probe(page, f"t={t}&{size}", tmp_path)
    assert state["frame_time"] == pytest.approx(t) and (state["width"], state["height"]) == CANVAS
    shot = tmp_path / "shot.png"
    _chromium(page, f"t={t}&{size}", tmp_path, f"--screenshot={shot}")
    rgb = np.asarray(Image.open(shot).convert("RGB")).astype(int)[:CANVAS[1], :CANVAS[0]]
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    yellow = (r > 120) & (g > 80) & (b < 70) & (r - b > 100)
    rows, cols = np.nonzero(yellow)
    assert len(rows) > 2000, "no machine in the screenshot"

    uv = _project(_yellow_parts_world(step_run, t), state)
    (u0, v0), (u1, v1) = uv.min(axis=0), uv.max(axis=0)
    assert 0 < u0 < u1 < CANVAS[0] and 0 < v0 < v1 < CANVAS[1], "the machine is off the canvas"
    margin = 3
    outside = (cols < u0 - margin) | (cols > u1 + margin) | (rows < v0 - margin) | (rows > v1 + margin)
    assert outside.mean() < 0.002, f"yellow pixels outside the projected machine: {outside.sum()}"
    seen = (cols.min(), rows.min(), cols.max(), rows.max())
    overlap = (min(seen[2], u1) - max(seen[0], u0)) * (min(seen[3], v1) - max(seen[1], v0))
    assert overlap / ((u1 - u0) * (v1 - v0)) > 0.85, (seen, (u0, v0, u1, v1))

    # at t = 0 the machine stood elsewhere on the same (fixed) camera's image: the check can tell
    start = _project(_yellow_parts_world(step_run, 0.0), state)
    assert np.linalg.norm(start.mean(axis=0) - uv.mean(axis=0)) > 40


@pytest.mark.parametrize("name", ["six_wheel_loader", "husky_a200"])
def test_other_machines_are_drawn_from_their_files(name, tmp_path):
    """Independent references: each wheel drawn at its machine file's joint position carried by
    the recorded base pose, one tyre per wheel and one link per arm joint of the file, and the
    scene's per-point forces (recomputed from the recorded state) summing to each wheel's
    recorded normal force and, at rest, to the machine's weight. The page embeds every body."""
    from ssmm_core.parsers import machine as machines

    m = machines.load(name)
    sc = load_scenario("straight", name)
    sc.duration = 1.0
    data, _ = run_core(sc, machine=name)
    columns = {"time": data["time"], **{n: v for n, v in data.items() if n != "time"}}
    run = write_results(tmp_path / name, columns, {"scenario": sc.name, "machine": name, "duration": 1.0})
    scene = animate.load_scene(run, 0.25)
    model = m.model
    tyres = [p for p in scene.parts if p["kind"] == "cylinder" and p["axis"] == "y"]
    links = [p for p in scene.parts if p["kind"] == "cylinder" and p["axis"] == "x"]
    assert len(tyres) == m.n_wheels and len(links) == m.n_arm
    R = scene.rotation[0, 0]
    p0 = scene.position[0, 0]
    np.testing.assert_allclose(scene.position[0, list(model.wheel_bodies)],
                               p0 + np.array(m.params["wheels"]["positions"]) @ R.T, atol=1e-9)
    rows = animate.frame_indices(data["time"], 0.25)
    for k in m.wheels:
        recorded = data[f"plant.wheel[{k}].normal_force"][rows]
        np.testing.assert_allclose(scene.normal_force[:, model.contact_sets[f"wheel[{k}]"]].sum(axis=1),
                                   recorded, rtol=1e-6, atol=1e-3 * m.mass)
    weight = m.mass * float(np.linalg.norm(m.params["gravity"]))
    assert scene.normal_force[0].sum() == pytest.approx(weight, rel=1e-3)  # the equilibrium start
    page = _page_json(animate.write_page(scene, tmp_path / f"{name}.html"))
    assert len(page["frames"]["position"][0]) == model.n_bodies
