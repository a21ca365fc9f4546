"""Heightfield terrain: a regular grid of ground heights, from a file or generated as an
ISO 8608 random road profile.

A :class:`Heightfield` is ``heights[iy, ix]`` (m) at ``x = x0 + ix cell``, ``y = y0 + iy cell``
(rows over y, columns over x: a row is a profile along x, as a CSV line or an image row).
Between the nodes the ground is the bilinear patch of the cell's four corners, its normal the
patch's at the point (:func:`ssmm_core.kernels.surface_plane`); off the grid, the terrain's
planes (its default plane and regions) hold. :meth:`Terrain.with_heightfield
<ssmm_core.engine.contact.Terrain.with_heightfield>` packs it into the array the kernels take
beside the planes (:meth:`Heightfield.terrain_rows`, layout in docs/conventions.md "Terrain").

Files: ``.npy`` (numpy's own format) and ``.csv`` (comma-separated, one line per row of
``heights``), :func:`load_heightfield`. Raster formats (GeoTIFF ...) need GDAL through rasterio,
a heavy dependency for one reader: convert them to ``.npy`` first.

ISO 8608 (road surface profiles): the displacement PSD of a class is ``Gd(n) = Gd(n0)
(n / n0)^-w`` (m³, n in cycle/m), n0 = 0.1 cycle/m, w = 2, Gd(n0) the class's geometric mean
(:data:`ISO8608_CLASSES`, A 16e-6 m³ to H 262144e-6 m³, each class 4 times the one before).
:func:`iso8608_profile` draws a profile by the FFT (sum of sinusoids) method: one sinusoid per
resolved frequency ``n_k = k / (N dx)``, amplitude ``sqrt(2 Gd(n_k) / (N dx))``, phase uniform
from the seed, so that the profile's periodogram is the class's PSD at every resolved frequency
(from 1 / (N dx) to below the Nyquist frequency 1 / (2 dx)). :func:`iso8608_heightfield` makes
the grid: ``tracks = "correlated"``, the same profile at every y (left and right tracks equal,
coherence 1: bounce and pitch only); ``"independent"``, two profiles drawn independently at
``y = yc ± track / 2`` (coherence 0: roll too), linear across between them and constant
outside.
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

#: reference spatial frequency n0 (cycle/m) and waviness w of ISO 8608
ISO8608_N0 = 0.1
ISO8608_W = 2.0
#: Gd(n0) (m³, i.e. m² per cycle/m) of the ISO 8608 classes: the geometric mean of each class
ISO8608_CLASSES = {c: 16e-6 * 4.0 ** k for k, c in enumerate("ABCDEFGH")}
#: edge (m) of the blocks of cells whose highest node the bounded contact keeps (its skip of
#: the points clear of the ground, :func:`ssmm_core.kernels.contact_law_bounded`): about a
#: wheel's half-width, so a wheel's box touches a few blocks
BOUND_BLOCK = 0.25
#: the track profiles' layouts of :func:`iso8608_heightfield`
TRACKS = ("correlated", "independent")


@dataclasses.dataclass(frozen=True, eq=False)
class Heightfield:
    """``heights`` (ny, nx) m at the nodes ``(x0 + ix cell, y0 + iy cell)``; ``cell`` (m) the
    node spacing; ``origin`` (x0, y0) m the node [0, 0]."""

    heights: np.ndarray
    cell: float
    origin: tuple = (0.0, 0.0)

    def __post_init__(self):
        h = np.array(self.heights, dtype=float)
        if h.ndim != 2 or min(h.shape) < 2:
            raise ValueError(f"heightfield heights must be a 2-d array of at least 2 x 2, got shape {h.shape}")
        if not np.all(np.isfinite(h)):
            raise ValueError("heightfield heights must be finite")
        if not (math.isfinite(self.cell) and self.cell > 0.0):
            raise ValueError(f"heightfield cell must be a positive length (m), got {self.cell!r}")
        origin = tuple(float(v) for v in self.origin)
        if len(origin) != 2 or not all(map(math.isfinite, origin)):
            raise ValueError(f"heightfield origin must be 2 finite numbers (m), got {self.origin!r}")
        h.setflags(write=False)
        object.__setattr__(self, "heights", h)
        object.__setattr__(self, "cell", float(self.cell))
        object.__setattr__(self, "origin", origin)

    @classmethod
    def centred(cls, heights, cell, origin=None) -> "Heightfield":
        """``origin`` None: the grid centred on x = y = 0."""
        h = np.asarray(heights, dtype=float)
        if origin is None and h.ndim == 2:
            origin = (-(h.shape[1] - 1) * cell / 2.0, -(h.shape[0] - 1) * cell / 2.0)
        return cls(h, cell, (0.0, 0.0) if origin is None else origin)

    @classmethod
    def from_plane(cls, normal, offset, cell, extent) -> "Heightfield":
        """The plane n·P = offset (n not horizontal) sampled at the nodes of ``extent =
        (xmin, xmax, ymin, ymax)`` (m, whole cells from xmin, ymin)."""
        n = np.asarray(normal, dtype=float)
        xs, ys = _nodes(extent[0], extent[1], cell), _nodes(extent[2], extent[3], cell)
        X, Y = np.meshgrid(xs, ys)
        return cls((offset - n[0] * X - n[1] * Y) / n[2], cell, (xs[0], ys[0]))

    @property
    def shape(self):
        return self.heights.shape

    @property
    def extent(self):
        """(xmin, xmax, ymin, ymax) m of the grid."""
        ny, nx = self.heights.shape
        x0, y0 = self.origin
        return x0, x0 + (nx - 1) * self.cell, y0, y0 + (ny - 1) * self.cell

    def height(self, x, y) -> float:
        """The bilinear height (m) at (x, y) on the grid (numpy; the kernels' reference)."""
        ny, nx = self.heights.shape
        sx, sy = (x - self.origin[0]) / self.cell, (y - self.origin[1]) / self.cell
        if not (0.0 <= sx <= nx - 1 and 0.0 <= sy <= ny - 1):
            raise ValueError(f"({x}, {y}) is off the heightfield {self.extent}")
        ix, iy = min(int(sx), nx - 2), min(int(sy), ny - 2)
        s, t = sx - ix, sy - iy
        h = self.heights
        return float((h[iy, ix] * (1 - s) + h[iy, ix + 1] * s) * (1 - t)
                     + (h[iy + 1, ix] * (1 - s) + h[iy + 1, ix + 1] * s) * t)

    def block_cells(self) -> int:
        """Cells per edge of the bound's blocks (:data:`BOUND_BLOCK`)."""
        return max(1, int(round(BOUND_BLOCK / self.cell)))

    def block_maxima(self) -> np.ndarray:
        """(nby, nbx): the highest node of each block of ``block_cells`` cells (its edge nodes,
        shared with the next block, included)."""
        ny, nx = self.heights.shape
        b = self.block_cells()
        nbx, nby = -(-(nx - 1) // b), -(-(ny - 1) // b)
        out = np.empty((nby, nbx))
        for j in range(nby):
            for i in range(nbx):
                out[j, i] = self.heights[j * b:(j + 1) * b + 1, i * b:(i + 1) * b + 1].max()
        return out

    def terrain_rows(self) -> np.ndarray:
        """The rows (k, 8) the kernels take beside the planes (``Terrain.grid``): the header ``x0 y0 cell
        nx ny block nbx nby``, then the heights (row-major) and the block maxima, 8 a row."""
        ny, nx = self.heights.shape
        maxima = self.block_maxima()
        data = np.concatenate([self.heights.reshape(-1), maxima.reshape(-1)])
        data = np.concatenate([data, np.zeros(-len(data) % 8)])
        header = [*self.origin, self.cell, nx, ny, self.block_cells(), maxima.shape[1], maxima.shape[0]]
        return np.vstack([header, data.reshape(-1, 8)])

    @classmethod
    def from_terrain_rows(cls, rows) -> "Heightfield":
        """The heightfield :meth:`terrain_rows` packed (``rows`` from its header on)."""
        x0, y0, cell, nx, ny = rows[0, :5]
        nx, ny = int(nx), int(ny)
        return cls(rows[1:].reshape(-1)[:nx * ny].reshape(ny, nx), float(cell), (float(x0), float(y0)))

    def save(self, path):
        """Write the heights as ``.npy`` or ``.csv`` (by the suffix); the cell and origin are
        the caller's to record (a scenario's keys, run.json)."""
        path = Path(path)
        if path.suffix.lower() == ".csv":
            np.savetxt(path, self.heights, delimiter=",", fmt="%.17g", encoding="utf-8")
        else:
            np.save(path, self.heights)


def _nodes(lo, hi, cell):
    n = int(math.floor((hi - lo) / cell + 1e-9)) + 1
    return lo + cell * np.arange(n)


def load_heightfield(path, cell, origin=None) -> Heightfield:
    """The heightfield of a ``.npy`` or ``.csv`` file of heights (m; rows over y, columns over
    x), node spacing ``cell`` (m), node [0, 0] at ``origin`` (m; None: the grid centred on
    x = y = 0). ValueError naming the file for anything else."""
    path = Path(path)
    suffix = path.suffix.lower()
    try:
        if suffix == ".npy":
            heights = np.load(path, allow_pickle=False)
        elif suffix == ".csv":
            heights = np.loadtxt(path, delimiter=",", ndmin=2, encoding="utf-8")
        else:
            raise ValueError(f"a heightfield is a .npy or .csv file, got {suffix or 'no suffix'}")
        return Heightfield.centred(heights, float(cell), origin)
    except (OSError, ValueError, TypeError) as exc:
        raise ValueError(f"{path}: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}") from None


def iso8608_level(road) -> float:
    """Gd(n0) (m³) of an ISO 8608 class letter ("A" to "H") or of a number (itself)."""
    if isinstance(road, str) and road.strip().isalpha():
        key = road.strip().upper()
        if key not in ISO8608_CLASSES:
            raise ValueError(f"ISO 8608 class must be one of {', '.join(ISO8608_CLASSES)}, got {road!r}")
        return ISO8608_CLASSES[key]
    try:
        level = float(road)
    except (TypeError, ValueError):
        raise ValueError(f"ISO 8608 road must be a class A-H or Gd(n0) in m^3, got {road!r}") from None
    if not (math.isfinite(level) and level > 0.0):
        raise ValueError(f"ISO 8608 level Gd(n0) must be a positive number (m^3), got {road!r}")
    return level


def iso8608_psd(n, level, w=ISO8608_W):
    """The ISO 8608 displacement PSD Gd(n) = level (n / n0)^-w (m³) at spatial frequency n
    (cycle/m)."""
    return level * (np.asarray(n, dtype=float) / ISO8608_N0) ** -w


def iso8608_profile(n_samples, dx, level, rng, w=ISO8608_W) -> np.ndarray:
    """``n_samples`` heights (m) every ``dx`` (m) of a profile of PSD :func:`iso8608_psd`: the
    sum of one sinusoid per resolved frequency k / (N dx), 0 < k < N / 2 (mean zero), of
    amplitude sqrt(2 Gd Δn) and a phase uniform in [0, 2 pi) drawn from ``rng``."""
    N = int(n_samples)
    k = np.arange(1, (N + 1) // 2)
    dn = 1.0 / (N * dx)
    amplitude = np.sqrt(2.0 * iso8608_psd(k * dn, level, w) * dn)
    phase = rng.uniform(0.0, 2.0 * math.pi, len(k))
    spectrum = np.zeros(N // 2 + 1, dtype=complex)
    spectrum[k] = N * amplitude / 2.0 * np.exp(1j * phase)  # numpy's irfft: 1/N, two-sided
    return np.fft.irfft(spectrum, N)


def iso8608_heightfield(road, length, width, cell, seed, tracks="correlated", track=None,
                        origin=None, w=ISO8608_W) -> Heightfield:
    """A ``length`` x ``width`` (m) grid of node spacing ``cell`` (m) over an ISO 8608 road
    (``road``: a class letter or Gd(n0) in m³), drawn from ``seed``; ``tracks`` and ``track``
    (m, the distance between the two profiles; default width / 2) as the module says;
    ``origin`` None: centred on x = y = 0."""
    if tracks not in TRACKS:
        raise ValueError(f"tracks must be one of {', '.join(TRACKS)}, got {tracks!r}")
    level = iso8608_level(road)
    nx, ny = int(round(length / cell)) + 1, int(round(width / cell)) + 1
    if nx < 2 or ny < 2:
        raise ValueError(f"an ISO 8608 grid needs length and width of a cell at least ({cell} m)")
    rng = np.random.default_rng(seed)
    first = iso8608_profile(nx, cell, level, rng, w)
    if tracks == "correlated":
        return Heightfield.centred(np.tile(first, (ny, 1)), cell, origin)
    second = iso8608_profile(nx, cell, level, rng, w)
    return Heightfield.centred(_two_tracks(first, second, ny, cell, width / 2.0 if track is None else track),
                               cell, origin)


def track_rows(ny, cell, track):
    """The grid rows (right, left) of the two profiles, ``track`` (m) apart about the middle."""
    mid = (ny - 1) / 2.0
    half = track / 2.0 / cell
    right, left = int(round(mid - half)), int(round(mid + half))
    if right < 0 or left > ny - 1 or right >= left:
        raise ValueError(f"track {track} m must be more than a cell and fit in the grid's width")
    return right, left


def _two_tracks(left, right, ny, cell, track):
    """(ny, nx): ``right`` at the lower track row, ``left`` at the upper, linear between."""
    r, l = track_rows(ny, cell, track)
    weight = np.clip((np.arange(ny) - r) / (l - r), 0.0, 1.0)[:, None]  # 0 right, 1 left
    return (1.0 - weight) * right[None, :] + weight * left[None, :]
