"""Terrain and the compliant wheel-ground contact model (thesis §2.3).

The ground is one plane ``n·P = ρ`` (unit normal n, offset ρ in m; eq. 2.8) or a piecewise set
of planes over rectangular x-y regions, each contact point using the plane under it, and
optionally a heightfield over them (:mod:`ssmm_core.engine.heightfield`): on its grid, the
tangent plane of its bilinear patch at the point takes the plane's place. The contact law
itself runs compiled in :func:`ssmm_core.kernels.contact_law`:

* normal force ``N = sqrt(-δ) (-K δ - D δ̇)`` when δ < 0 and that is positive (eq. 2.9; the
  default law, ``hunt_crossley``; :mod:`ssmm_core.engine.contact_laws` lists the others, each with its
  ``N`` and the depth factor ``g`` below, ``sqrt(-δ)`` here);
* tangential force from a deformation state u per point (spatial_v2 semantics, docs/conventions.md):
  sticking ``f_t = -g (Kt u + Dt u̇)`` with ``u̇`` the tangential point velocity; past
  the friction cone ``|f_t| = μ N`` with ``u̇`` chosen so the spring-damper gives that force;
  out of contact ``u̇ = -(Kt/Dt) u``.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from .. import kernels
from .dynamics import Data, _as_input, _check_data
from .model import Model

#: tolerance on ``|n| - 1`` accepted as a unit normal
UNIT_TOLERANCE = 1e-6


def check_plane(normal, offset, normalise=False):
    """(n, ρ) of a plane as floats; ValueError for a zero, non-finite or (unless ``normalise``)
    non-unit normal. With ``normalise`` the plane n·P = ρ is rescaled to a unit normal."""
    n = np.asarray(normal, dtype=float).reshape(-1)
    if n.shape != (3,) or not np.all(np.isfinite(n)):
        raise ValueError(f"terrain normal must be 3 finite numbers, got {normal!r}")
    if not np.isfinite(offset):
        raise ValueError(f"terrain offset must be finite, got {offset!r}")
    length = np.linalg.norm(n)
    if length < 1e-9:
        raise ValueError(f"terrain normal {n.tolist()} is zero")
    if abs(length - 1.0) > UNIT_TOLERANCE and not normalise:
        raise ValueError(f"terrain normal {n.tolist()} is not a unit vector (|n| = {length:.6g})")
    return n / length, float(offset) / length


@dataclasses.dataclass(frozen=True, eq=False)
class Terrain:
    """Ground made of planes ``n·P = rho`` (F0), made with :meth:`flat` or :meth:`piecewise`,
    and optionally a heightfield over them (:meth:`with_heightfield`).

    Parameters
    ----------
    planes : array_like, shape (n, 8)
        One plane a row: ``nx ny nz rho xmin xmax ymin ymax`` (unit normal; rho and the region
        in m). Row 0 is the default plane (its region is ignored); a later row applies where
        its region contains the point's x-y position, the last such row winning. Stored
        read-only; ValueError for another shape.
    grid : ndarray, shape (k, 8), optional
        A heightfield over the planes, packed as
        :meth:`~ssmm_core.engine.heightfield.Heightfield.terrain_rows` (made by
        :meth:`with_heightfield`): on its grid it wins over every plane. None: planes only.
    """

    planes: np.ndarray
    grid: np.ndarray | None = None

    @classmethod
    def flat(cls, normal=(0.0, 0.0, 1.0), offset=0.0, normalise=False) -> "Terrain":
        """One plane everywhere: ``n·P = offset``.

        Parameters
        ----------
        normal : array_like, shape (3,)
            The plane's normal in F0, pointing out of the ground (unit unless ``normalise``).
        offset : float
            The plane's offset (m): the height at x = y = 0 of a level plane.
        normalise : bool, optional
            Rescale a non-unit normal and the offset to a unit normal instead of refusing it
            (ValueError).

        Returns
        -------
        Terrain
            A terrain of one row.
        """
        n, rho = check_plane(normal, offset, normalise)
        return cls(np.array([[*n, rho, -np.inf, np.inf, -np.inf, np.inf]]))

    @classmethod
    def piecewise(cls, default, regions=()) -> "Terrain":
        """Planes by region of the x-y plane.

        Parameters
        ----------
        default : tuple
            ``(normal, offset)`` of the plane outside every region (unit normal, offset in m).
        regions : sequence of tuple, optional
            ``((xmin, xmax, ymin, ymax), normal, offset)`` each (m): the plane within that box
            of F0's x-y plane; where boxes overlap, the last one applies.

        Returns
        -------
        Terrain
            A terrain of ``1 + len(regions)`` rows.
        """
        rows = [[*check_plane(*default)[0], check_plane(*default)[1], -np.inf, np.inf, -np.inf, np.inf]]
        for box, normal, offset in regions:
            xmin, xmax, ymin, ymax = (float(v) for v in box)
            if not (xmin < xmax and ymin < ymax):
                raise ValueError(f"terrain region {box!r} must have xmin < xmax and ymin < ymax")
            n, rho = check_plane(normal, offset)
            rows.append([*n, rho, xmin, xmax, ymin, ymax])
        return cls(np.array(rows))

    def __post_init__(self):
        planes = np.ascontiguousarray(self.planes, dtype=float)
        if planes.ndim != 2 or planes.shape[1] != 8 or len(planes) == 0:
            raise ValueError("Terrain.planes must have shape (n, 8)")
        planes.setflags(write=False)
        object.__setattr__(self, "planes", planes)
        if self.grid is not None:
            grid = np.ascontiguousarray(self.grid, dtype=float)
            if grid.ndim != 2 or grid.shape[1] != 8 or len(grid) < 2 or 8 + grid[0, 3] * grid[0, 4] > grid.size:
                raise ValueError("Terrain.grid must be a heightfield's rows (Heightfield.terrain_rows)")
            grid.setflags(write=False)
            object.__setattr__(self, "grid", grid)

    def with_heightfield(self, heightfield) -> "Terrain":
        """This terrain's planes with a heightfield over them.

        Parameters
        ----------
        heightfield : Heightfield
            The grid (:class:`~ssmm_core.engine.heightfield.Heightfield`): on it, it is the
            ground; off it, the planes are (its fallback).

        Returns
        -------
        Terrain
            A new terrain (a heightfield this one had is replaced).
        """
        return Terrain(self.planes, heightfield.terrain_rows())

    @property
    def kernel_terrain(self):
        """The terrain as the compiled kernels take it: the planes, or ``(planes, grid)`` with
        a heightfield (another numba type: the kernels compile a specialisation for each)."""
        return self.planes if self.grid is None else (self.planes, self.grid)

    @property
    def n_planes(self) -> int:
        """The number of plane rows (the default plane and the regions)."""
        return len(self.planes)

    @property
    def heightfield(self):
        """The heightfield over the planes, or None."""
        from .heightfield import Heightfield

        return None if self.grid is None else Heightfield.from_terrain_rows(self.grid)

    def plane_at(self, x, y):
        """The ground's plane n·P = rho under a point.

        Parameters
        ----------
        x, y : float
            The point's position in F0 (m).

        Returns
        -------
        n : ndarray, shape (3,)
            The unit normal: the heightfield's bilinear patch's at (x, y) on its grid, else the
            plane's of the region (or default) under the point.
        rho : float
            The plane's offset (m).
        """
        n0, n1, n2, rho = kernels.surface_plane(self.kernel_terrain, float(x), float(y))
        return np.array([n0, n1, n2]), float(rho)

    def height(self, x, y):
        """Ground height under a point, for planes that are not vertical.

        Parameters
        ----------
        x, y : float
            The point's position in F0 (m).

        Returns
        -------
        float
            The height z (m) of the ground at (x, y): the heightfield's tangent plane on its
            grid, else the plane of the region (or default) under the point.
        """
        (nx, ny, nz), rho = self.plane_at(x, y)
        return (rho - nx * x - ny * y) / nz


@dataclasses.dataclass(frozen=True)
class ContactState:
    """Contact outputs at one instant, for the NC contact points of a model, all in F0.

    Attributes
    ----------
    position : ndarray, shape (NC, 3)
        Each point's position (m).
    force : ndarray, shape (NC, 3)
        The ground's force on each point (N).
    normal_force : ndarray, shape (NC,)
        Its normal component (N).
    in_contact : ndarray of bool, shape (NC,)
        Whether the point touches the ground.
    slipping : ndarray of bool, shape (NC,)
        Whether it slides (its tangential force at the friction limit).
    sets : dict
        Contact set name (``"base"``, ``"wheel[1]"`` ... , ``"arm_tip"``) -> its point indices.
    """

    position: np.ndarray
    force: np.ndarray
    normal_force: np.ndarray
    in_contact: np.ndarray
    slipping: np.ndarray
    sets: dict

    def set_force(self, name):
        """The summed force of one contact set.

        Parameters
        ----------
        name : str
            A contact set (a key of ``sets``, e.g. ``"wheel[1]"``).

        Returns
        -------
        ndarray, shape (3,)
            The force (N, F0).
        """
        return self.force[self.sets[name]].sum(axis=0)

    def set_normal_force(self, name):
        """The summed normal force of one contact set.

        Parameters
        ----------
        name : str
            A contact set (a key of ``sets``, e.g. ``"wheel[1]"``).

        Returns
        -------
        float
            The normal force (N): a wheel's load.
        """
        return float(self.normal_force[self.sets[name]].sum())

    @property
    def total_normal_force(self):
        """float: the summed normal force of every point (N); at rest on level ground, the
        machine's weight."""
        return float(self.normal_force.sum())

    @property
    def n_active(self):
        """int: how many points touch the ground."""
        return int(self.in_contact.sum())


def contact_state_from_work(model: Model, work: kernels.Work) -> ContactState:
    """Copy the per-point outputs of the last derivative evaluation into a ContactState."""
    state = work.cp_state
    return ContactState(work.cp_pos_world.copy(), work.cp_force.copy(), work.cp_normal.copy(),
                        state > 0, state == 2, dict(model.contact_sets))


def contact_forces(model: Model, data: Data, x, q, qd, u, terrain: Terrain, check_finite=False):
    """Every contact point's force at a state, into ``data`` (as Pinocchio's algorithms: made
    once with ``Data(model)``, reused).

    Parameters
    ----------
    model, data, x, q, qd, check_finite
        As for :func:`~ssmm_core.engine.dynamics.aba`.
    u : array_like, shape (3 NC,)
        Tangential ground deformation at each of the NC contact points, F0 (m).
    terrain : Terrain
        The ground: its planes (and heightfield).

    Returns
    -------
    contacts : ContactState
        Each point's position, force, normal force and flags (copies).
    f_ext : ndarray, shape (nb, 6)
        The contact forces per body, body coordinates, ``[N m; N]``: the ``f_ext`` of
        :func:`ssmm_core.engine.dynamics.aba`.
    u_dot : ndarray, shape (3 NC,)
        Rate of the tangential deformation (m/s).

    ``f_ext`` and ``u_dot`` are views of ``data``, overwritten by the next call with it.
    """
    _check_data(model, data)
    nj, nc = model.n_joints, model.n_contact_points
    x, q, qd, u = (_as_input(n, a, shape, check_finite) for n, a, shape in zip(
        ("x", "q", "qd", "u"), (x, q, qd, np.reshape(u, -1)), ((13,), (nj,), (nj,), (3 * nc,))))
    if not kernels.contact_data(data.fb, data.ib, terrain.kernel_terrain, x, q, qd, u, data.u_dot):
        raise ValueError("x[0:4] (base quaternion) is zero")
    return contact_state_from_work(model, data.work), data.work.fext, data.u_dot


def terrain_text(planes, heightfield=None) -> str:
    """The text :func:`parse_terrain` reads, of ``planes = [(normal, offset, region or None), ...]``
    (the first is the default plane) and ``heightfield = (file, cell, origin)``, a
    :class:`~.heightfield.Heightfield` (its heights written inline: text that needs no file, as
    an SSP carries it) or None: one serialisation of a terrain, for a file or the plant FMU's
    String parameter ``terrain``. Floats are written with ``repr`` (exact round trip)."""
    lines = []
    for normal, offset, region in planes:
        lines += ["[[plane]]", f"normal = [{', '.join(repr(float(v)) for v in normal)}]",
                  f"offset = {float(offset)!r}"]
        if region is not None:
            lines.append(f"region = [{', '.join(repr(float(v)) for v in region)}]")
        lines.append("")
    if isinstance(heightfield, tuple):
        file, cell, origin = heightfield
        lines += ["[heightfield]", f"file = {_toml_string(str(file))}", f"cell = {float(cell)!r}",
                  f"origin = [{', '.join(repr(float(v)) for v in origin)}]", ""]
    elif heightfield is not None:
        rows = ",\n  ".join("[" + ", ".join(map(repr, map(float, r))) + "]" for r in heightfield.heights)
        lines += ["[heightfield]", f"cell = {heightfield.cell!r}",
                  f"origin = [{', '.join(repr(float(v)) for v in heightfield.origin)}]",
                  f"heights = [\n  {rows}]", ""]
    return "\n".join(lines)


def inline_terrain_text(text: str, source: str = "terrain", base=None) -> str:
    """``text`` (the :func:`parse_terrain` format) with a heightfield's ``file`` replaced by its
    heights inline: the same terrain, needing no file (an SSP's plant parameter)."""
    import tomllib

    terrain = parse_terrain(text, source, base)
    grid = terrain.heightfield
    if grid is None or "file" not in tomllib.loads(text).get("heightfield", {}):
        return text
    planes = terrain.planes
    return terrain_text([(r[:3], r[3], None if j == 0 else r[4:8]) for j, r in enumerate(planes)], grid)


def _toml_string(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def load_terrain(path) -> Terrain:
    """A terrain from a TOML file (the format of :func:`parse_terrain`; a heightfield's file
    relative to the terrain file's folder)."""
    from pathlib import Path

    with open(path, "rb") as fh:
        return parse_terrain(fh.read().decode("utf-8"), str(path), Path(path).parent)


def parse_terrain(text: str, source: str = "terrain", base=None) -> Terrain:
    """A terrain from TOML text: ``[[plane]]`` tables with ``normal`` (3 numbers),
    ``offset`` (m) and, for all but the first (the default plane), ``region = [xmin, xmax,
    ymin, ymax]`` (m); and optionally a ``[heightfield]`` table: ``file`` (``.npy`` or
    ``.csv``, relative to ``base``, default the working folder) or ``heights`` (the grid inline,
    a list of rows over y, m), ``cell`` (m) and ``origin``
    (m, [x0, y0]; default the grid centred on x = y = 0), over the planes (no ``[[plane]]``:
    the plane z = 0 off the grid). Errors name ``source`` and the entry."""
    import tomllib

    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{source}: not TOML ({exc})") from exc
    planes = data.get("plane")
    grid = data.get("heightfield")
    if not planes and grid is None:
        raise ValueError(f"{source}: no [[plane]] tables")
    try:
        planes = planes or [{"normal": [0.0, 0.0, 1.0], "offset": 0.0}]
        default = (planes[0]["normal"], planes[0]["offset"])
        regions = [(p["region"], p["normal"], p["offset"]) for p in planes[1:]]
        terrain = Terrain.piecewise(default, regions)
    except (KeyError, ValueError, TypeError) as exc:
        raise ValueError(f"{source}: bad [[plane]] entry: {exc}") from exc
    return terrain if grid is None else terrain.with_heightfield(_heightfield_table(grid, source, base))


def _heightfield_table(grid, source, base):
    """The Heightfield of a ``[heightfield]`` table."""
    from pathlib import Path

    from .heightfield import Heightfield, load_heightfield

    try:
        unknown = set(grid) - {"file", "heights", "cell", "origin"}
        if unknown:
            raise ValueError(f"unknown key {sorted(unknown)[0]!r} (allowed: cell, file, heights, origin)")
        if ("file" in grid) == ("heights" in grid):
            raise ValueError("needs exactly one of file and heights")
        origin = grid.get("origin")
        origin = None if origin is None else tuple(map(float, origin))
        if "heights" in grid:
            return Heightfield.centred(np.array(grid["heights"], dtype=float), float(grid["cell"]), origin)
        path = Path(grid["file"])
        if base is not None and not path.is_absolute():
            path = Path(base) / path
        return load_heightfield(path, float(grid["cell"]), origin)
    except (KeyError, ValueError, TypeError) as exc:
        raise ValueError(f"{source}: bad [heightfield] table: {exc}") from None
