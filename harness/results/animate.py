"""``ssmm animate``: watch a run as a showmotion-style video (mp4, gif) or as one self-contained
interactive page (three.js), drawn from the run's results folder.

Poses are ssmm_core's forward kinematics (:func:`ssmm_core.kernels.tree_kinematics`) of the recorded
plant outputs (base quaternion and position, wheel and arm joint angles). Contact normal forces
are recomputed per point with ssmm_core's contact law from the recorded positions and velocities:
eq. 2.9 needs only the penetration and its rate, so they are the simulation's own; the tangential
deformation is not recorded, so tangential forces are not shown. A frame shows the record nearest
its time (no interpolation: every pose drawn is one the simulation reached).

The video is drawn by matplotlib's 3-D axes (Agg, no display) and encoded by ffmpeg (mp4; gif
through ffmpeg's palette filter, or Pillow where ffmpeg is absent). The page embeds three.js
(``harness/results/assets/three-ssmm.min.js``) and the scene data, so it opens with no network.
"""
from __future__ import annotations

import dataclasses
import html
import json
import sys
import time
from importlib import resources
from pathlib import Path

import numpy as np

from ssmm_core import kernels
from ssmm_core.engine import dynamics
from ssmm_core.parsers import machine as machines
from ssmm_core.components.plant import contact_from_values

from harness.results import plots
from harness.cosim.master import Progress
from harness.scenarios import ScenarioError

P = plots.P
FORMATS = ("html", "mp4", "gif")
#: per format: frames per second (of the video; of the data for html) and frame size (px)
DEFAULTS = {"mp4": (25, (960, 540)), "gif": (12, (640, 360)), "html": (50, None)}
BASENAME = "animation"
POSTER = "animation_poster.png"

YELLOW, TYRE, SPOKE, STEEL = "#f2b705", "#262626", "#e8e8e8", "#4a4a4a"
GROUND, GRID, WALL, SKY = "#a3ab95", "#7c8470", "#8a8f7e", "#dfe8f0"
FORCE_COLORMAP = "cool"  #: normal force colours, cyan (small) to magenta (largest): no yellow
#: drawn bucket at the arm tip, in base widths (the Cat 262C's 1.6 m base: 0.4 x 1.8 x 0.4 m);
#: appearance only, not in the model
BUCKET_SIZE = (0.25, 1.125, 0.25)
VIEW = (22.0, -60.0)  #: video camera elevation and azimuth (deg); it follows the base's x-y position
HALF_WIDTH = 4.5  #: half the width of the ground area the video shows around the machine (m)
#: the base length (m) the framing (HALF_WIDTH, the page's camera) was set for, the Cat 262C's:
#: another machine's framing scales by its base length over this (:func:`view_scale`)
REFERENCE_LENGTH = 3.0
TRAIL_CLEARANCE = 0.03  #: the trail of the base runs this far above the ground at the start (m, scaled)
#: a heightfield's shading: the colours of its lowest and highest node (blue-grey to sand: no
#: Cat yellow, so the machine stays the only yellow in a frame)
HEIGHT_COLORS = ("#46628c", "#d9c9a8")
#: the most heightfield nodes the page carries (about 1 MB of JSON): a larger grid is drawn
#: every k-th node (k the smallest that fits)
PAGE_NODES = 120_000
VIDEO_CELL = 0.2  #: the video draws a heightfield's cells merged to at least this size (m)


@dataclasses.dataclass
class Scene:
    """A run ready to draw: F frames, NB bodies, NC contact points; s, m, rad, N; world frame F0.

    rotation (F, NB, 3, 3): body-to-world rotations; position (F, NB, 3): body frame origins;
    contact_position (F, NC, 3), normal_force (F, NC), contact_normal (F, NC, 3) the unit normal
    of the ground under each point (a heightfield's patch on its grid); speed (F,) forward speed
    (base x velocity, F1);
    yaw_rate (F,) world z angular rate; arm_angle (F,) first arm joint angle, arm_angles (F, N)
    every arm joint's (N joints of the run's machine); parts: the drawn
    shapes (see :func:`machine_parts`); planes: the terrain's plane rows (``Terrain.planes``);
    heightfield: the :class:`~ssmm_core.engine.heightfield.Heightfield` over them, or None;
    terrain: the ground as the kernels take it (``Terrain.kernel_terrain``: planes, or planes
    and heightfield), for the ground's height.
    """

    name: str
    description: str
    time: np.ndarray
    rotation: np.ndarray
    position: np.ndarray
    contact_body: np.ndarray
    contact_local: np.ndarray
    contact_position: np.ndarray
    normal_force: np.ndarray
    contact_normal: np.ndarray
    speed: np.ndarray
    yaw_rate: np.ndarray
    arm_angle: np.ndarray
    parts: list
    planes: np.ndarray
    arm_angles: np.ndarray | None = None
    heightfield: object = None
    terrain: object = None

    @property
    def duration(self) -> float:
        return float(self.time[-1] - self.time[0]) if len(self.time) else 0.0


# ------------------------------------------------------------------------------ the run

def run_model(meta: dict):
    """The machine model of a run from its run.json (machine file: the plant's parameter_file,
    else the run's machine; contact points, load, contact constants of the plant's parameters;
    the machine file's defaults for what it does not say)."""
    given = meta.get("components", {}).get("plant", {}).get("parameters", {})
    machine = machines.load(given.get("parameter_file") or meta.get("machine") or None)
    params = machine.params
    n_cp = int(given.get("contact_points_per_wheel", machine.contact_points))
    load = float(meta.get("load_mass", given.get("load_mass", 0.0)) or 0.0)
    return params, machine.build(n_cp, load, contact=contact_from_values(params["contact"], given))


run_terrain = plots.run_terrain  #: the run's terrain (its heightfield found in the run folder)


def _columns(run, model):
    """(x (n, 13), q (n, NJ), qd (n, NJ)) of the recorded states; ScenarioError naming a missing column."""
    names = ([f"base.quaternion[{k + 1}]" for k in range(4)] + [f"base.position.{a}" for a in "xyz"]
             + [f"base.omega.{a}" for a in "xyz"] + [f"base.velocity.{a}" for a in "xyz"])
    joints = [("wheel", n, b) for n, b in enumerate(model.wheel_bodies, 1)]
    joints += [("arm", n, b) for n, b in enumerate(model.arm_bodies, 1)]
    needed = [P + c for c in names + [f"{g}[{n}].angle" for g, n, _ in joints]]
    missing = [c for c in needed if c not in run]
    if missing:
        raise ScenarioError(f"{run['dir'] / 'results.csv'} lacks the plant outputs {', '.join(missing[:4])}"
                         f"{' ...' if len(missing) > 4 else ''} needed to draw the machine")
    x = np.column_stack([run[P + c] for c in names])
    n = len(x)
    q, qd = np.zeros((n, model.n_joints)), np.zeros((n, model.n_joints))
    for group, k, body in joints:
        q[:, body - 1] = run[P + f"{group}[{k}].angle"]
        qd[:, body - 1] = run.get(P + f"{group}[{k}].rate", np.zeros(n))
    return x, q, qd


def frame_indices(t_record, step) -> np.ndarray:
    """Indices of the records nearest the frame times 0, step, 2 step ... (s) up to the last record."""
    if not step > 0:
        raise ScenarioError(f"the time between frames must be positive, got {step!r} s")
    t_frames = np.arange(t_record[0], t_record[-1] + 0.5 * step, step)
    right = np.clip(np.searchsorted(t_record, t_frames), 1, len(t_record) - 1)
    nearer_left = t_frames - t_record[right - 1] <= t_record[right] - t_frames
    return np.where(nearer_left, right - 1, right)


def _kinematics(model, terrain, x, q, qd):
    """Body rotations (n, NB, 3, 3) body to world and origins (n, NB, 3), contact point positions
    (n, NC, 3) and normal forces (n, NC) of n states, by ssmm_core's compiled kinematics and
    contact law (with zero tangential deformation: it changes no normal force)."""
    n, nb, nc = len(x), model.n_bodies, model.n_contact_points
    rot, pos = np.zeros((n, nb, 3, 3)), np.zeros((n, nb, 3))
    cpos, force = np.zeros((n, nc, 3)), np.zeros((n, nc))
    tree, work = dynamics.tree_arrays(model), kernels.make_work(nb, nc)
    u_zero, u_dot = np.zeros(3 * nc), np.zeros(3 * nc)
    for f in range(n):
        kernels.tree_kinematics(tree, x[f], q[f], qd[f], work)
        kernels.contact_law(tree, terrain.kernel_terrain, u_zero, work, u_dot)
        rot[f] = work.E0.transpose(0, 2, 1)
        pos[f], cpos[f], force[f] = work.p0, work.cp_pos_world, work.cp_normal
    return rot, pos, cpos, force


def load_scene(run_dir, step) -> Scene:
    """A run folder drawn every ``step`` s of simulated time."""
    run_dir = Path(run_dir)
    if not (run_dir / "results.csv").exists():
        raise ScenarioError(f"{run_dir} has no results.csv (expected a folder written by 'ssmm run')")
    run = plots.load_run(run_dir)
    if len(run["time"]) < 2:
        raise ScenarioError(f"{run_dir / 'results.csv'} has fewer than two complete rows")
    params, model = run_model(run["meta"])
    terrain = run_terrain(run)
    x, q, qd = _columns(run, model)
    pick = frame_indices(run["time"], step)
    rot, pos, cpos, force = _kinematics(model, terrain, x[pick], q[pick], qd[pick])
    cnormal = np.zeros_like(cpos)
    for c in range(model.n_contact_points):  # the ground's normal under each point, as the contact law takes it
        cnormal[:, c] = [kernels.surface_plane(terrain.kernel_terrain, px, py)[:3] for px, py in cpos[:, c, :2]]
    omega_world = np.einsum("fij,fj->fi", rot[:, 0], x[pick, 7:10])
    arm = model.arm_bodies[0] - 1 if model.arm_bodies else None
    return Scene(name=run["meta"].get("scenario", run["name"]), description=run["meta"].get("description", ""),
                 time=run["time"][pick], rotation=rot, position=pos, contact_body=np.array(model.contact_body),
                 contact_local=np.array(model.contact_points), contact_position=cpos, normal_force=force,
                 contact_normal=cnormal, speed=x[pick, 10], yaw_rate=omega_world[:, 2],
                 arm_angle=q[pick, arm] if arm is not None else np.zeros(len(pick)),
                 parts=machine_parts(params, model), planes=np.array(terrain.planes),
                 arm_angles=q[np.ix_(pick, [b - 1 for b in model.arm_bodies])],
                 heightfield=terrain.heightfield, terrain=terrain.kernel_terrain)


def machine_parts(params: dict, model) -> list[dict]:
    """The machine's appearance as shapes in body coordinates (m): ``{"body", "kind": "box" |
    "cylinder", "centre", "size" (box) or "radius", "length", "axis" (cylinder), "color"}``.
    Base: the box through its corner contact points; wheels: cylinders about y with a spoke
    (rotation and skid show); arm links: cylinders along x; a bucket box at the arm tip."""
    corners = model.contact_points[model.contact_sets["base"]]
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    parts = [dict(body=0, kind="box", centre=(lo + hi) / 2, size=hi - lo, color=YELLOW)]
    R, w = float(params["wheels"]["radius"]), float(params["wheels"]["width"])
    for b in model.wheel_bodies:
        parts.append(dict(body=b, kind="cylinder", axis="y", centre=np.zeros(3), radius=R, length=w, color=TYRE))
        parts.append(dict(body=b, kind="box", centre=np.array([0.0, 0.0, R / 2]),
                          size=np.array([0.08, w + 0.04, R]), color=SPOKE))
    sigma, lengths = float(params["arm"]["radius"]), params["arm"]["lengths"]
    for b, length in zip(model.arm_bodies, lengths):
        parts.append(dict(body=b, kind="cylinder", axis="x", centre=np.array([length / 2, 0.0, 0.0]),
                          radius=sigma, length=float(length), color=YELLOW))
    if model.arm_bodies:
        parts.append(dict(body=model.arm_bodies[-1], kind="box", centre=np.array([lengths[-1], 0.0, 0.0]),
                          size=np.array(BUCKET_SIZE) * (hi[1] - lo[1]), color=STEEL))
    return parts


# ------------------------------------------------------------------------------ terrain drawing

def terrain_cells(planes, window, hole=None):
    """The ground inside ``window = (xmin, xmax, ymin, ymax)`` (m) as rectangles, each on the plane
    the contact law uses there (region edges split the window; the plane is picked at each cell's
    centre): a list of ``(xmin, xmax, ymin, ymax, plane row)``. ``hole`` (xmin, xmax, ymin, ymax):
    a heightfield's extent, left out (the heightfield is the ground there)."""
    x0, x1, y0, y1 = window
    boxes = planes[1:, 4:8] if hole is None else np.vstack([planes[1:, 4:8], hole])  # the edges that split
    xs = sorted({x0, x1} | {float(v) for v in boxes[:, 0:2].ravel() if x0 < v < x1})
    ys = sorted({y0, y1} | {float(v) for v in boxes[:, 2:4].ravel() if y0 < v < y1})
    cells = [(a, b, c, d) for a, b in zip(xs, xs[1:]) for c, d in zip(ys, ys[1:])]
    if hole is not None:
        cells = [(a, b, c, d) for a, b, c, d in cells
                 if not (hole[0] <= a and b <= hole[1] and hole[2] <= c and d <= hole[3])]
    return [(a, b, c, d, kernels.select_plane(planes, (a + b) / 2, (c + d) / 2)) for a, b, c, d in cells]


def _height(row, x, y):
    nx, ny, nz, rho = row[:4]
    return (rho - nx * x - ny * y) / nz


def terrain_geometry(planes, window, spacing=1.0, hole=None):
    """(quads, walls, grid) of the planes' ground in ``window`` (without ``hole``, a heightfield's
    extent: :func:`terrain_cells`): quads and walls are (n, 4, 3) corner arrays (walls: the
    vertical faces of steps between cells), grid (m, 2, 3) line segments every ``spacing`` m on
    the ground. Vertical planes (nz = 0) cannot be drawn as ground and are left out."""
    quads, walls, grid = [], [], []
    cells = [c for c in terrain_cells(planes, window, hole) if abs(planes[c[4], 2]) > 1e-9]
    for a, b, c, d, j in cells:
        row = planes[j]
        quads.append([(x, y, _height(row, x, y)) for x, y in ((a, c), (b, c), (b, d), (a, d))])
        for gx in np.arange(np.ceil(a / spacing), np.floor(b / spacing) + 1) * spacing:
            grid.append([(gx, c, _height(row, gx, c)), (gx, d, _height(row, gx, d))])
        for gy in np.arange(np.ceil(c / spacing), np.floor(d / spacing) + 1) * spacing:
            grid.append([(a, gy, _height(row, a, gy)), (b, gy, _height(row, b, gy))])
    for i, (a, b, c, d, j) in enumerate(cells):  # walls on shared edges where the height jumps
        for a2, b2, c2, d2, k in cells[i + 1:]:
            if j == k:
                continue
            if b == a2 or a == b2:
                ex, lo, hi = (b if b == a2 else a), max(c, c2), min(d, d2)
                edge = [(ex, lo), (ex, hi)]
            elif d == c2 or c == d2:
                ey, lo, hi = (d if d == c2 else c), max(a, a2), min(b, b2)
                edge = [(lo, ey), (hi, ey)]
            else:
                continue
            if hi <= lo:
                continue
            (p, r), (s, t) = edge
            walls.append([(p, r, _height(planes[j], p, r)), (s, t, _height(planes[j], s, t)),
                          (s, t, _height(planes[k], s, t)), (p, r, _height(planes[k], p, r))])
    as_array = lambda v, n: np.array(v, dtype=float).reshape(-1, n, 3)  # noqa: E731
    return as_array(quads, 4), as_array(walls, 4), as_array(grid, 2)


def heightfield_stride(heightfield, max_nodes) -> int:
    """The smallest k for which every k-th node of the grid, both ways, is at most ``max_nodes``."""
    ny, nx = heightfield.shape
    k = 1
    while (-(-nx // k) + 1) * (-(-ny // k) + 1) > max_nodes:
        k += 1
    return k


def heightfield_nodes(heightfield, stride=1):
    """``(xs, ys, heights)`` (m) of every ``stride``-th node of the grid (its last row and
    column kept, so the drawn grid covers the whole extent): heights (len(ys), len(xs))."""
    ny, nx = heightfield.shape
    ix = np.unique(np.r_[np.arange(0, nx, stride), nx - 1])
    iy = np.unique(np.r_[np.arange(0, ny, stride), ny - 1])
    x0, y0 = heightfield.origin
    return x0 + ix * heightfield.cell, y0 + iy * heightfield.cell, heightfield.heights[np.ix_(iy, ix)]


def height_colors(z, low, high):
    """RGB (n, 3) of heights ``z`` (m) on the ramp :data:`HEIGHT_COLORS` from ``low`` to ``high`` m."""
    from matplotlib import colors

    a, b = (np.array(colors.to_rgb(c)) for c in HEIGHT_COLORS)
    s = np.clip((np.asarray(z, float) - low) / max(high - low, 1e-12), 0.0, 1.0)[..., None]
    return (1.0 - s) * a + s * b


def heightfield_quads(heightfield, stride=1):
    """``(quads (n, 4, 3), rgb (n, 3))``: the cells of every ``stride``-th node (m), each
    coloured by its mean height on the grid's height range (:func:`height_colors`)."""
    xs, ys, h = heightfield_nodes(heightfield, stride)
    X, Y = np.meshgrid(xs, ys)
    P = np.stack([X, Y, h], axis=-1)
    quads = np.stack([P[:-1, :-1], P[:-1, 1:], P[1:, 1:], P[1:, :-1]], axis=2).reshape(-1, 4, 3)
    z = heightfield.heights
    return quads, height_colors(quads[:, :, 2].mean(axis=1), float(z.min()), float(z.max()))


def scene_window(scene, margin):
    """x-y window (m) around the whole trajectory of the base, ``margin`` m on each side."""
    xy = scene.position[:, 0, :2]
    return (float(xy[:, 0].min() - margin), float(xy[:, 0].max() + margin),
            float(xy[:, 1].min() - margin), float(xy[:, 1].max() + margin))


def view_scale(scene) -> float:
    """The machine's size relative to the one the framing was set for: its base box's longest
    horizontal side over :data:`REFERENCE_LENGTH` (1 for the Cat 262C)."""
    return float(max(scene.parts[0]["size"][:2])) / REFERENCE_LENGTH


def trail_drop(scene) -> float:
    """How far below the base origin its trail is drawn (m): its height above the ground under
    it at the start, less :data:`TRAIL_CLEARANCE` (scaled), so that the trail runs just above it."""
    x, y, z = scene.position[0, 0]
    ground = _height(kernels.surface_plane(scene.planes if scene.terrain is None else scene.terrain, x, y), x, y)
    return float(z - ground - TRAIL_CLEARANCE * view_scale(scene))


def force_scale(scene) -> float:
    """The largest contact normal force of the run (N; 1 if none), the top of the colour scale."""
    return max(float(scene.normal_force.max()), 1.0)


def overlay_text(scene, f) -> str:
    """The overlay line of frame f: time, forward speed, yaw rate, arm angle (every arm joint's,
    "arm 1 ... arm 2 ...", on a machine with more than one)."""
    angles = scene.arm_angles[f] if scene.arm_angles is not None and scene.arm_angles.ndim == 2 else [scene.arm_angle[f]]
    arm = (f"arm {np.degrees(angles[0]):6.1f} deg" if len(angles) <= 1 else
           "   ".join(f"arm {j} {np.degrees(a):6.1f} deg" for j, a in enumerate(angles, 1)))
    return (f"t = {scene.time[f]:5.2f} s   speed {scene.speed[f]:5.2f} m/s   "
            f"yaw rate {np.degrees(scene.yaw_rate[f]):6.1f} deg/s   {arm}")


# ------------------------------------------------------------------------------ video (matplotlib)

def _box_faces(centre, size):
    """The 6 faces (6, 4, 3) of a box."""
    c, h = np.asarray(centre, float), np.asarray(size, float) / 2
    v = c + h * np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    faces = [(0, 1, 3, 2), (4, 5, 7, 6), (0, 1, 5, 4), (2, 3, 7, 6), (0, 2, 6, 4), (1, 3, 7, 5)]
    return v[np.array(faces)]


def _cylinder_faces(centre, radius, length, axis, n=20):
    """Side quads (n, 4, 3) and the two caps (2, n, 3) of a cylinder about ``axis`` ("x", "y", "z")."""
    ang = np.arange(n) * 2 * np.pi / n
    ring = np.column_stack([radius * np.sin(ang), radius * np.cos(ang)])
    k = "xyz".index(axis)
    others = [i for i in range(3) if i != k]
    caps = np.zeros((2, n, 3))
    for cap, s in zip(caps, (-0.5, 0.5)):
        cap[:, others[0]], cap[:, others[1]], cap[:, k] = ring[:, 0], ring[:, 1], s * length
    caps += np.asarray(centre, float)
    nxt = np.roll(np.arange(n), -1)
    sides = np.stack([caps[0], caps[0][nxt], caps[1][nxt], caps[1]], axis=1)
    return sides, caps


def part_polygons(part):
    """A part (see :func:`machine_parts`) as polygons in body coordinates: list of (k, 3) arrays."""
    if part["kind"] == "box":
        return list(_box_faces(part["centre"], part["size"]))
    sides, caps = _cylinder_faces(part["centre"], part["radius"], part["length"], part["axis"])
    return list(sides) + list(caps)


class VideoView:
    """One matplotlib 3-D figure that draws any frame of a scene (a camera that follows the base)."""

    def __init__(self, scene: Scene, size, arrows=False):
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        from matplotlib import colors
        from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection

        self.scene, self.arrows = scene, arrows
        self.scale, self.trail_drop = view_scale(scene), trail_drop(scene)
        w, h = size
        self.fig = plt.figure(figsize=(w / 100, h / 100), dpi=100, facecolor=SKY)
        ax = self.fig.add_axes((0, 0, 1, 1), projection="3d", facecolor=SKY)
        ax.set_proj_type("persp", focal_length=0.5)
        ax.set_axis_off()
        ax.computed_zorder = False  # ground, then machine, then contacts (each sorted within itself)
        ax.view_init(*VIEW)
        ax.set_box_aspect((2, 2, 1), zoom=1.5)
        self.ax = ax
        self.norm = colors.Normalize(0.0, force_scale(scene))
        self.cmap = matplotlib.colormaps[FORCE_COLORMAP]
        polys = [(p["body"], poly, colors.to_rgb(p["color"])) for p in scene.parts for poly in part_polygons(p)]
        # every body's polygon corners in one array: one matrix product per body and frame
        self.bodies = sorted({b for b, _, _ in polys})
        self.local = [np.vstack([poly for b, poly, _ in polys if b == body]) for body in self.bodies]
        sizes = [len(poly) for body in self.bodies for b, poly, _ in polys if b == body]
        self.splits = np.cumsum(sizes)[:-1]
        self.poly_rgb = np.array([c for body in self.bodies for b, _, c in polys if b == body])
        self.light = colors.LightSource(azdeg=315, altdeg=55)
        el, az = np.radians(VIEW)
        self.eye = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        def add(collection):  # not clipped to the axes' square box; limits set by draw()
            collection.set_clip_on(False)
            return ax.add_collection3d(collection, autolim=False)

        hf = scene.heightfield
        self.hf_quads, self.hf_rgb = heightfield_quads(hf, max(1, round(VIDEO_CELL / hf.cell))) if hf is not None else (None, None)
        self.ground = add(Poly3DCollection([], zorder=1, edgecolor="none"))
        self.grid = add(Line3DCollection([], colors=GRID, linewidths=0.6, zorder=2))
        (self.trail,) = ax.plot([], [], [], color="#3060c0", lw=1.2, zorder=2, clip_on=False)
        self.machine = add(Poly3DCollection([], zorder=3, edgecolor="#00000040", linewidths=0.3))
        self.contacts = add(Poly3DCollection([], zorder=4, edgecolor="none"))
        self.forces = add(Line3DCollection([], linewidths=1.5, zorder=5))
        self.text = self.fig.text(0.01, 0.97, "", va="top", family="monospace", fontsize=9)
        self.fig.text(0.01, 0.92, f"{scene.name}: {scene.description}", va="top", fontsize=8, color="#333")
        self.fig.figimage(_colorbar_image(self.norm, self.cmap), xo=w - 110, yo=int(0.08 * h), zorder=10)

    def _shade(self, polys, rgb):
        """Lambert-shaded colours (n, 3) of polygons, lit on the side facing the camera."""
        first = np.array([p[:3] for p in polys])
        normals = np.cross(first[:, 1] - first[:, 0], first[:, 2] - first[:, 0])
        normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
        normals *= np.where(normals @ self.eye < 0, -1.0, 1.0)[:, None]
        light = self.light.shade_normals(normals, fraction=1.0)
        return np.clip(rgb * (0.45 + 0.55 * light)[:, None], 0, 1)

    def draw(self, f):
        """Draw frame f."""
        base = self.scene.position[f, 0]
        half = HALF_WIDTH * self.scale
        z0 = float(base[2]) - half / 3
        self.ax.set_xlim(base[0] - half, base[0] + half)
        self.ax.set_ylim(base[1] - half, base[1] + half)
        self.ax.set_zlim(z0, z0 + half)
        self._draw_ground(base)
        upto = self.scene.position[: f + 1, 0]
        self.trail.set_data_3d(upto[:, 0], upto[:, 1], upto[:, 2] - self.trail_drop)
        R, p = self.scene.rotation[f], self.scene.position[f]
        world = np.split(np.vstack([p[b] + v @ R[b].T for b, v in zip(self.bodies, self.local)]), self.splits)
        self.machine.set_verts(world)
        self.machine.set_facecolor(self._shade(world, self.poly_rgb))
        self._draw_contacts(f)
        self.text.set_text(overlay_text(self.scene, f))

    def _draw_ground(self, base):
        """The ground around the base: it reaches past the axes' box towards the horizon, and
        less far towards the camera (never behind it)."""
        from matplotlib import colors

        away, towards = 2.5 * HALF_WIDTH * self.scale, 1.2 * HALF_WIDTH * self.scale
        az = np.radians(VIEW[1])
        sx, sy = np.sign(np.cos(az)), np.sign(np.sin(az))  # horizontal direction to the camera
        xs = sorted((base[0] - sx * away, base[0] + sx * towards))
        ys = sorted((base[1] - sy * away, base[1] + sy * towards))
        hf = self.scene.heightfield
        quads, walls, grid = terrain_geometry(self.scene.planes, (*xs, *ys), hole=None if hf is None else hf.extent)
        faces = list(quads) + list(walls)
        rgb = np.array([colors.to_rgb(GROUND)] * len(quads) + [colors.to_rgb(WALL)] * len(walls)).reshape(-1, 3)
        if hf is not None:  # its cells in the window, shaded by height
            centre = self.hf_quads[:, :, :2].mean(axis=1)
            near = (centre[:, 0] >= xs[0]) & (centre[:, 0] <= xs[1]) & (centre[:, 1] >= ys[0]) & (centre[:, 1] <= ys[1])
            faces += list(self.hf_quads[near])
            rgb = np.vstack([rgb, self.hf_rgb[near]])
        self.ground.set_verts(faces)
        self.ground.set_facecolor(self._shade(faces, rgb) if faces else rgb)
        self.grid.set_segments(list(grid + np.array([0, 0, 0.003])))

    def _draw_contacts(self, f):
        """Points in contact as small squares on the ground, coloured by normal force; arrows
        along the terrain normal, 0.8 m for the run's largest force."""
        s = self.scene
        on = np.flatnonzero(s.normal_force[f] > 0)
        N, at, n = s.normal_force[f, on], s.contact_position[f, on], s.contact_normal[f, on]
        e1 = np.cross(n, [0.0, 1.0, 0.0])
        e1 /= np.maximum(np.linalg.norm(e1, axis=1, keepdims=True), 1e-12)
        e2 = np.cross(n, e1)
        r = 0.06  # m, half the square's diagonal
        squares = np.stack([at + r * e1, at + r * e2, at - r * e1, at - r * e2], axis=1) + 0.01 * n[:, None]
        self.contacts.set_verts(list(squares))
        self.contacts.set_facecolor(self.cmap(self.norm(N)))
        if self.arrows:
            tips = at + n * (0.8 * N / self.norm.vmax)[:, None]
            self.forces.set_segments(list(np.stack([at, tips], axis=1)))
            self.forces.set_color(self.cmap(self.norm(N)))

    def close(self):
        import matplotlib.pyplot as plt

        plt.close(self.fig)


def _colorbar_image(norm, cmap):
    """The force colour scale as an RGBA image (drawn once: a colour bar's text redrawn every
    frame would cost more than the scene)."""
    import matplotlib.pyplot as plt
    from matplotlib import cm

    fig = plt.figure(figsize=(1.1, 2.2), dpi=100, facecolor="#ffffffb0")
    bar = fig.add_axes((0.15, 0.05, 0.15, 0.9))
    fig.colorbar(cm.ScalarMappable(norm, cmap), cax=bar, label="normal force (N)")
    fig.canvas.draw()
    image = np.asarray(fig.canvas.buffer_rgba()).copy()
    plt.close(fig)
    return image


def write_video(scene: Scene, path, fps, size, arrows=False, progress=True) -> Path:
    """Render every frame of ``scene`` into an mp4 (ffmpeg, H.264) or gif (ffmpeg, else Pillow)."""
    from matplotlib import animation

    path = Path(path)
    have_ffmpeg = animation.FFMpegWriter.isAvailable()
    if path.suffix == ".mp4" and not have_ffmpeg:
        raise ScenarioError("mp4 needs ffmpeg on the PATH (Debian: apt-get install ffmpeg); "
                         "--format gif or html work without it")
    writer = animation.FFMpegWriter(fps=fps) if have_ffmpeg else animation.PillowWriter(fps=fps)
    view = VideoView(scene, size, arrows)
    bar = Progress(scene.duration, f"animate {path.name}", progress)
    try:
        with writer.saving(view.fig, str(path), dpi=100):
            for f in range(len(scene.time)):
                view.draw(f)
                writer.grab_frame(facecolor=SKY)
                bar.update(scene.time[f] - scene.time[0])
        bar.update(scene.duration, final=True)
    finally:
        view.close()
    return path


def write_poster(scene: Scene, path, size=(960, 540), arrows=False) -> Path:
    """One frame (the middle of the run) as a PNG: the report's link to the animation."""
    view = VideoView(scene, size, arrows)
    try:
        view.draw(len(scene.time) // 2)
        view.fig.savefig(path, dpi=100, facecolor=SKY)
    finally:
        view.close()
    return Path(path)


# ------------------------------------------------------------------------------ page (three.js)

def _quaternions(R):
    """Quaternions (..., 4) as x, y, z, w (three.js order) of rotation matrices (..., 3, 3)."""
    from scipy.spatial.transform import Rotation

    shape = R.shape[:-2]
    return Rotation.from_matrix(R.reshape(-1, 3, 3)).as_quat().reshape(*shape, 4)


def page_data(scene: Scene, speed=1.0) -> dict:
    """Everything the page draws, as JSON-ready lists (m, s, N; positions to 0.1 mm)."""
    from matplotlib import colormaps, colors

    hf = scene.heightfield
    quads, walls, grid = terrain_geometry(scene.planes, scene_window(scene, 15.0), hole=None if hf is None else hf.extent)
    planes = np.nan_to_num(scene.planes, posinf=1e9, neginf=-1e9)  # JSON has no infinity
    parts = [{k: (np.round(np.asarray(v, float), 6).tolist() if k in ("centre", "size") else v)
              for k, v in part.items()} for part in scene.parts]
    ramp = [colors.to_hex(c) for c in colormaps[FORCE_COLORMAP](np.linspace(0, 1, 11))]
    return {
        "name": scene.name, "description": scene.description, "speed": float(speed),
        "parts": parts, "n_bodies": int(scene.position.shape[1]),
        "contact": {"body": scene.contact_body.tolist(), "local": np.round(scene.contact_local, 6).tolist()},
        "terrain": {"planes": np.round(planes, 9).tolist(), "quads": np.round(quads, 4).tolist(),
                    "walls": np.round(walls, 4).tolist(), "grid": np.round(grid, 4).tolist(),
                    "heightfield": page_heightfield(hf)},
        "colors": {"ground": GROUND, "wall": WALL, "grid": GRID, "sky": SKY, "force": ramp,
                   "height": list(HEIGHT_COLORS)},
        "force_scale": force_scale(scene), "trail_drop": trail_drop(scene), "view_scale": view_scale(scene),
        "frames": {"time": np.round(scene.time, 4).tolist(),
                   "position": np.round(scene.position, 4).tolist(),
                   "quaternion": np.round(_quaternions(scene.rotation), 6).tolist(),
                   "normal_force": np.round(scene.normal_force).astype(int).tolist(),
                   "overlay": [overlay_text(scene, f) for f in range(len(scene.time))]},
    }


def page_heightfield(heightfield):
    """The heightfield as the page draws it (None without one): node coordinates ``x``, ``y``
    (m, every k-th node: :data:`PAGE_NODES`), ``heights`` (m, rows over y, to 0.1 mm) and the
    grid's height ``range`` (m) its colours span."""
    if heightfield is None:
        return None
    xs, ys, h = heightfield_nodes(heightfield, heightfield_stride(heightfield, PAGE_NODES))
    z = heightfield.heights
    return {"x": np.round(xs, 4).tolist(), "y": np.round(ys, 4).tolist(), "heights": np.round(h, 4).tolist(),
            "range": [float(z.min()), float(z.max())]}


def asset_text(name) -> str:
    """The text of a file in harness/results/assets (the page template, three.js)."""
    return resources.files("harness.results").joinpath("assets", name).read_text(encoding="utf-8")


def write_page(scene: Scene, path, speed=1.0) -> Path:
    """The interactive page: one HTML file with three.js and the scene inline (no network)."""
    data = json.dumps(page_data(scene, speed), separators=(",", ":")).replace("</", "<\\/")
    page = asset_text("animate.html")
    for marker, text in (("/*THREE_JS*/", asset_text("three-ssmm.min.js")), ("__SCENE_JSON__", data),
                         ("__TITLE__", html.escape(f"SSMM run {scene.name}"))):
        if marker not in page:
            raise AssertionError(f"harness/results/assets/animate.html lacks the marker {marker}")
        page = page.replace(marker, text, 1)
    path = Path(path)
    path.write_text(page, encoding="utf-8")
    return path


# ------------------------------------------------------------------------------ the command

def parse_size(text) -> tuple[int, int]:
    """``"WxH"`` -> (W, H) pixels, even numbers of at least 64 (H.264 needs even sizes)."""
    try:
        w, h = (int(v) for v in str(text).lower().split("x"))
    except ValueError:
        raise ScenarioError(f"--size {text!r}: expected WIDTHxHEIGHT in pixels, e.g. 960x540") from None
    if w < 64 or h < 64 or w % 2 or h % 2:
        raise ScenarioError(f"--size {text!r}: width and height must be even and at least 64 pixels")
    return w, h


def animate(run_dir, fmt="html", fps=None, size=None, speed=1.0, out=None, arrows=False,
            progress=True) -> Path:
    """Write the animation of a run folder (``fmt`` html, mp4 or gif; default name
    ``animation.<fmt>`` in the folder) and its poster frame ``animation_poster.png``.
    fps: video frames per second, or data frames per second of simulated time for html;
    size: (W, H) px of the video; speed: playback speed (video: simulated s per video s)."""
    if fmt not in FORMATS:
        raise ScenarioError(f"--format {fmt!r}: expected one of {', '.join(FORMATS)}")
    default_fps, default_size = DEFAULTS[fmt]
    fps = default_fps if fps is None else fps
    if not fps > 0 or not speed > 0:
        raise ScenarioError(f"--fps and --speed must be positive, got {fps!r} and {speed!r}")
    size = parse_size(size) if isinstance(size, str) else (size or default_size or (960, 540))
    run_dir = Path(run_dir)
    t0 = time.perf_counter()
    scene = load_scene(run_dir, 1.0 / fps if fmt == "html" else speed / fps)
    path = Path(out) if out else run_dir / f"{BASENAME}.{fmt}"
    path.parent.mkdir(parents=True, exist_ok=True)
    if fmt == "html":
        write_page(scene, path, speed)
    else:
        write_video(scene, path, fps, size, arrows, progress)
    write_poster(scene, run_dir / POSTER, arrows=arrows)
    if progress:
        print(f"{path.name}: {len(scene.time)} frames of {scene.duration:.2f} s in {time.perf_counter() - t0:.1f} s, "
              f"{path.stat().st_size / 1e6:.2f} MB", file=sys.stderr)
    return path


def report_section(run_dir) -> str:
    """HTML for the single-run report: the poster frame linking to the animation, or how to make one."""
    run_dir = Path(run_dir)
    made = [f"{BASENAME}.{fmt}" for fmt in FORMATS if (run_dir / f"{BASENAME}.{fmt}").exists()]
    if not made:
        return ("<h2>Animation</h2><p>Watch this run: <code>ssmm animate RUN_DIR</code> writes an interactive "
                "page (<code>--format mp4</code> or <code>gif</code>: a video).</p>")
    poster = (f'<img src="{POSTER}" alt="animation poster frame">' if (run_dir / POSTER).exists()
              else html.escape(made[0]))
    links = " · ".join(f'<a href="{html.escape(name)}">{html.escape(name)}</a>' for name in made)
    return f'<h2>Animation</h2><p><a href="{html.escape(made[0])}">{poster}</a></p><p>{links}</p>'
