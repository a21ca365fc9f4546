"""The compliant wheel-ground contact (compiled; thesis §2.3.1): every point
(:func:`contact_law`) or bounded by group of points (:func:`contact_law_bounded`), the normal
force of the tree's contact law (:mod:`.laws`), and the plane under a point (:func:`select_plane`).

A kernel's ``terrain`` is the planes, an (n, 8) array, or for a heightfield the pair
``(planes, grid)`` (``Terrain.kernel_terrain``): two numba types, so each kernel compiles one
specialisation for each and the planes' has the planes' code alone (:func:`_ground` and
:func:`_near_group` choose by type at compile time; a test per call kept numba's reference
counting in the planes' hot loop: bounded contact +40 %, measured)."""
from __future__ import annotations

import math

from numba import njit, types
from numba.extending import overload

from .buffers import CONTRACTED, JIT, MAX_PLANES, PART
from .laws import _normal_force
from .poses import _cross


@njit(inline="always", **JIT)
def _select_plane(terrain, px, py):
    """Index of the terrain plane under (px, py): the last region that contains the point,
    row 0 (the default plane, unbounded) if none. terrain rows: nx ny nz rho xmin xmax ymin ymax.
    Inlined into the contact loop; :func:`select_plane` is the same as a function of its own."""
    for j in range(terrain.shape[0] - 1, 0, -1):
        if terrain[j, 4] <= px < terrain[j, 5] and terrain[j, 6] <= py < terrain[j, 7]:
            return j
    return 0


@njit(**JIT)
def select_plane(terrain, px, py):
    """:func:`_select_plane`, callable from Python (``Terrain.height``, the equilibrium)."""
    return _select_plane(terrain, px, py)


def _ground(terrain, px, py):
    """``(n0, n1, n2, rho)``: the ground's plane n·P = rho under (px, py) (m), chosen by the
    terrain's type when a kernel compiles: planes (an (n, 8) array): the plane
    :func:`_select_plane` picks; ``(planes, grid)``: the heightfield's tangent plane on its
    grid (:func:`_heightfield_plane`), else the planes'. Compiled only (:func:`surface_plane`
    is the same from Python)."""
    raise NotImplementedError("compiled only: ssmm_core.kernels.surface_plane")


@overload(_ground, inline="always")
def _ground_of_type(terrain, px, py):
    if isinstance(terrain, types.Array):  # planes: main's code, no test per call
        def planes_ground(terrain, px, py):
            pl = _select_plane(terrain, px, py)
            return terrain[pl, 0], terrain[pl, 1], terrain[pl, 2], terrain[pl, 3]
        return planes_ground
    if isinstance(terrain, types.BaseTuple):
        def grid_ground(terrain, px, py):
            planes, grid = terrain
            n0, n1, n2, rho, inside = _heightfield_plane(grid, px, py)
            if inside:
                return n0, n1, n2, rho
            pl = _select_plane(planes, px, py)
            return planes[pl, 0], planes[pl, 1], planes[pl, 2], planes[pl, 3]
        return grid_ground
    return None


@njit(**JIT)
def surface_plane(terrain, px, py):
    """:func:`_ground` callable from Python: ``(nx, ny, nz, rho)`` of the ground under
    (px, py) (m), planes or ``(planes, grid)`` (``Terrain.plane_at``, the equilibrium)."""
    return _ground(terrain, px, py)


def _ground_slope(terrain, px, py, out):
    """:func:`_ground` and its normal's derivative along x and y, for the exact Jacobians:
    ``out[0:4]`` = (n0, n1, n2, rho), ``out[4 + 2 a + b]`` = d n_a / d P_b (1/m; b = 0 x,
    1 y); zero on a plane (held fixed). By the terrain's type, as :func:`_ground`. Compiled
    only (:func:`surface_slope` is the same from Python)."""
    raise NotImplementedError("compiled only: ssmm_core.kernels.contact.surface_slope")


@overload(_ground_slope, inline="always")
def _ground_slope_of_type(terrain, px, py, out):
    if isinstance(terrain, types.Array):
        def planes_slope(terrain, px, py, out):
            out[0], out[1], out[2], out[3] = _ground(terrain, px, py)
            for k in range(4, 10):
                out[k] = 0.0
        return planes_slope
    if isinstance(terrain, types.BaseTuple):
        def grid_slope(terrain, px, py, out):
            n0, n1, n2, rho = _ground(terrain, px, py)
            out[0], out[1], out[2], out[3] = n0, n1, n2, rho
            for k in range(4, 10):
                out[k] = 0.0
            _patch_slope(terrain[1], px, py, n0, n1, n2, out)
        return grid_slope
    return None


@njit(inline="always", **JIT)
def _patch_slope(grid, px, py, n0, n1, n2, out):
    """``out[4:10]`` (:func:`_ground_slope`) of the bilinear patch under (px, py) whose unit
    normal there is n; unchanged off the grid (a plane). The patch's slopes gx (along x) vary
    with y only and gy with x only, both by the cell's twist (h00 - h10 - h01 + h11) / cell²."""
    x0, y0, h = grid[0, 0], grid[0, 1], grid[0, 2]
    nx, ny = int(grid[0, 3]), int(grid[0, 4])
    sx, sy = (px - x0) / h, (py - y0) / h
    if not (0.0 <= sx <= nx - 1 and 0.0 <= sy <= ny - 1):  # off the grid: a plane
        return
    ix, iy = min(int(sx), nx - 2), min(int(sy), ny - 2)
    f = 8 + iy * nx + ix
    twist = (_grid(grid, f) - _grid(grid, f + 1) - _grid(grid, f + nx) + _grid(grid, f + nx + 1)) / (h * h)
    gx, gy = -n0 / n2, -n1 / n2
    c3 = n2 * n2 * n2
    # n = (-gx, -gy, 1) n2, n2 = (1 + gx² + gy²)^-1/2; d/dx acts through gy, d/dy through gx
    dn_dgx = (-n2 + gx * gx * c3, gx * gy * c3, -gx * c3)
    dn_dgy = (gx * gy * c3, -n2 + gy * gy * c3, -gy * c3)
    for a in range(3):
        out[4 + 2 * a] = dn_dgy[a] * twist
        out[5 + 2 * a] = dn_dgx[a] * twist


@njit(**JIT)
def surface_slope(terrain, px, py, out):
    """:func:`_ground_slope` callable from Python (tests)."""
    _ground_slope(terrain, px, py, out)


@njit(inline="always", **JIT)
def _grid(grid, f):
    """Value ``f`` of the heightfield's flat data (8 per row of ``grid``)."""
    return grid[f >> 3, f & 7]


@njit(inline="always", **JIT)
def _heightfield_plane(grid, px, py):
    """``(n0, n1, n2, rho, inside)``: the tangent plane n·P = rho of the bilinear patch of the
    heightfield ``grid`` at (px, py) (m), n its unit upward normal; ``inside`` False (and
    zeros) off the grid. Row 0: x0 y0 cell nx ny block nbx nby (m, m, m, counts); the heights
    follow row-major over y then x (``h[iy, ix]`` at x0 + ix cell, y0 + iy cell), then the
    block maxima (:func:`_heightfield_bound`)."""
    x0, y0, h = grid[0, 0], grid[0, 1], grid[0, 2]
    nx, ny = int(grid[0, 3]), int(grid[0, 4])
    sx, sy = (px - x0) / h, (py - y0) / h
    if not (0.0 <= sx <= nx - 1 and 0.0 <= sy <= ny - 1):  # false for NaN too
        return 0.0, 0.0, 0.0, 0.0, False
    ix, iy = min(int(sx), nx - 2), min(int(sy), ny - 2)
    s, t = sx - ix, sy - iy
    f = 8 + iy * nx + ix
    h00, h10, h01, h11 = _grid(grid, f), _grid(grid, f + 1), _grid(grid, f + nx), _grid(grid, f + nx + 1)
    z = (h00 * (1.0 - s) + h10 * s) * (1.0 - t) + (h01 * (1.0 - s) + h11 * s) * t
    gx = ((h10 - h00) * (1.0 - t) + (h11 - h01) * t) / h  # dz/dx, dz/dy of the patch
    gy = ((h01 - h00) * (1.0 - s) + (h11 - h10) * s) / h
    n2 = 1.0 / math.sqrt(1.0 + gx * gx + gy * gy)
    n0, n1 = -gx * n2, -gy * n2
    return n0, n1, n2, n0 * px + n1 * py + n2 * z, True


@njit(inline="always", **JIT)
def _heightfield_bound(grid, cx, cy, reach):
    """``(zmax, overlap, inside)`` for the x-y box of half-width ``reach`` about (cx, cy) (m):
    whether it overlaps the heightfield's grid, whether it lies inside it, and a height (m)
    no bilinear patch under the box exceeds: the largest of the precomputed maxima of the
    blocks of ``block`` x ``block`` cells that the box touches (a bilinear patch lies below
    its highest corner)."""
    x0, y0, h = grid[0, 0], grid[0, 1], grid[0, 2]
    nx, ny, bk, nbx = int(grid[0, 3]), int(grid[0, 4]), int(grid[0, 5]), int(grid[0, 6])
    x1, y1 = x0 + (nx - 1) * h, y0 + (ny - 1) * h
    if not (cx + reach >= x0 and cx - reach <= x1 and cy + reach >= y0 and cy - reach <= y1):
        return 0.0, False, False
    inside = cx - reach >= x0 and cx + reach <= x1 and cy - reach >= y0 and cy + reach <= y1
    # the cells the box touches, then their blocks
    ilo = min(max(int(math.floor((cx - reach - x0) / h)), 0), nx - 2)
    ihi = min(max(int(math.floor((cx + reach - x0) / h)), 0), nx - 2)
    jlo = min(max(int(math.floor((cy - reach - y0) / h)), 0), ny - 2)
    jhi = min(max(int(math.floor((cy + reach - y0) / h)), 0), ny - 2)
    f = 8 + nx * ny
    zmax = -math.inf
    for by in range(jlo // bk, jhi // bk + 1):
        for bx in range(ilo // bk, ihi // bk + 1):
            zmax = max(zmax, _grid(grid, f + by * nbx + bx))
    return zmax, True, inside


@njit(**PART)
def contact_law(tree, terrain, u_def, w, u_dot):
    """Compliant terrain contact (thesis §2.3.1, spatial_v2 semantics) at every contact point,
    the normal force that of the tree's law (``tree.law``, :mod:`.laws`).

    Needs :func:`~.poses.tree_kinematics` first. Adds each point's force to ``w.fext``
    of its body (body coordinates), fills the per-point outputs of ``w`` and writes the
    deformation rates."""
    _contact_law(tree, terrain, u_def, w, u_dot, False)


@njit(**PART)
def contact_law_bounded(tree, terrain, u_def, w, u_dot):
    """:func:`contact_law` with a cost that grows with the points near the ground.

    For each group of points (``tree.cp_sphere``), the terrain planes that may reach its
    bounding sphere are found first; a point above every one of them by more than a round-off
    margin is free (its force is exactly zero): only its outputs and deformation rate are
    written, not its position and velocity. The results equal those of :func:`contact_law`
    to round-off (the free rate ``-(Kt/Dt) u`` is summed in one term instead of two)."""
    _contact_law(tree, terrain, u_def, w, u_dot, True)


@njit(**CONTRACTED)
def contact_bounded_contracted(tree, terrain, u_def, w, u_dot):
    """:func:`contact_law_bounded` with contracted multiply-adds (the derivative's)."""
    _contact_law(tree, terrain, u_def, w, u_dot, True)


@njit(inline="always", **JIT)
def _contact_law(tree, terrain, u_def, w, u_dot, bounded):
    K, D, mu, Kt, Dt, law = tree.K, tree.D, tree.mu, tree.Kt, tree.Dt, tree.law
    relax = Kt / Dt
    # the arrays taken out of the namedtuples once, and scalars and 2-d indexing below (no
    # views): an array fetched or a view made inside the loop costs reference counting on
    # every iteration, evaluated point or not
    E, vb, p0, planes, fe = w.E0, w.v, w.p0, w.planes, w.fext
    cp_body, cp_pos, sphere, group_end = tree.cp_body, tree.cp_pos, tree.cp_sphere, tree.cp_group_end
    cp_pos_world, cp_vel_world, cp_force, cp_normal, cp_state = (
        w.cp_pos_world, w.cp_vel_world, w.cp_force, w.cp_normal, w.cp_state)
    nc = cp_body.shape[0]
    # every point's deformation relaxes as if free, in one loop over the contiguous rates
    # (per point inside the free runs, these stores were a third of the bounded contact's
    # time); the points evaluated below overwrite theirs
    for k in range(3 * nc):
        u_dot[k] = -relax * u_def[k]
    start = 0
    free_from = 0  # the points free_from..start-1 are free, their outputs not yet written
    bcur = -1  # the body whose pose and velocity are loaded below
    e00 = e01 = e02 = e10 = e11 = e12 = e20 = e21 = e22 = 0.0
    o0 = o1 = o2 = w0 = w1 = w2 = l0 = l1 = l2 = 0.0
    while start < nc:  # over the groups of points (bounded), or all points as one group
        end, n_planes = nc, -1
        if bounded:
            end = group_end[start]
            n_planes = _near_group(E, p0, sphere, terrain, planes, cp_body[start], start)
        if n_planes == 0:  # the whole group is clear of the ground: written with the next run
            start = end
            continue
        for j in range(start, end):
            b = cp_body[j]
            if n_planes > 0 and _clear_of_planes(planes, n_planes, cp_pos, j):
                continue
            # the free points before this one, in one loop (one per group cost ~50 ns each)
            _free_points(cp_force, cp_normal, cp_state, free_from, j)
            free_from = j + 1
            if b != bcur:  # each body's pose and velocity loaded once, not once a point
                bcur = b
                e00, e01, e02 = E[b, 0, 0], E[b, 0, 1], E[b, 0, 2]
                e10, e11, e12 = E[b, 1, 0], E[b, 1, 1], E[b, 1, 2]
                e20, e21, e22 = E[b, 2, 0], E[b, 2, 1], E[b, 2, 2]
                o0, o1, o2 = p0[b, 0], p0[b, 1], p0[b, 2]
                w0, w1, w2, l0, l1, l2 = vb[b, 0], vb[b, 1], vb[b, 2], vb[b, 3], vb[b, 4], vb[b, 5]
            r0, r1, r2 = cp_pos[j, 0], cp_pos[j, 1], cp_pos[j, 2]
            # point velocity in body coordinates: v_O + w × r
            c0, c1, c2 = _cross(w0, w1, w2, r0, r1, r2)
            b0, b1, b2 = l0 + c0, l1 + c1, l2 + c2
            P0 = o0 + e00 * r0 + e10 * r1 + e20 * r2
            P1 = o1 + e01 * r0 + e11 * r1 + e21 * r2
            P2 = o2 + e02 * r0 + e12 * r1 + e22 * r2
            V0 = e00 * b0 + e10 * b1 + e20 * b2
            V1 = e01 * b0 + e11 * b1 + e21 * b2
            V2 = e02 * b0 + e12 * b1 + e22 * b2
            cp_pos_world[j, 0], cp_pos_world[j, 1], cp_pos_world[j, 2] = P0, P1, P2
            cp_vel_world[j, 0], cp_vel_world[j, 1], cp_vel_world[j, 2] = V0, V1, V2
            n0, n1, n2, rho = _ground(terrain, P0, P1)  # by the terrain's type, at compile time
            u0, u1, u2 = u_def[3 * j], u_def[3 * j + 1], u_def[3 * j + 2]
            un = n0 * u0 + n1 * u1 + n2 * u2
            t0, t1, t2 = u0 - un * n0, u1 - un * n1, u2 - un * n2  # tangential part
            delta = n0 * P0 + n1 * P1 + n2 * P2 - rho
            N = g = ddelta = 0.0
            if delta < 0.0:
                ddelta = n0 * V0 + n1 * V1 + n2 * V2
                N, g = _normal_force(law, delta, ddelta, K, D)  # g: the law's depth factor
            F0 = F1 = F2 = 0.0
            if N > 0.0:
                vt0, vt1, vt2 = V0 - ddelta * n0, V1 - ddelta * n1, V2 - ddelta * n2
                f0 = -g * (Kt * t0 + Dt * vt0)
                f1 = -g * (Kt * t1 + Dt * vt1)
                f2 = -g * (Kt * t2 + Dt * vt2)
                fs = math.sqrt(f0 * f0 + f1 * f1 + f2 * f2)
                limit = mu * N
                if fs > limit:
                    s = limit / fs
                    f0, f1, f2 = f0 * s, f1 * s, f2 * s
                    # rate that makes the spring-damper reproduce exactly the cone force
                    d0 = -(f0 / g + Kt * t0) / Dt
                    d1 = -(f1 / g + Kt * t1) / Dt
                    d2 = -(f2 / g + Kt * t2) / Dt
                    cp_state[j] = 2
                else:
                    d0, d1, d2 = vt0, vt1, vt2
                    cp_state[j] = 1
                F0, F1, F2 = N * n0 + f0, N * n1 + f1, N * n2 + f2
            else:
                N = 0.0
                d0, d1, d2 = -relax * t0, -relax * t1, -relax * t2
                cp_state[j] = 0
            cp_force[j, 0], cp_force[j, 1], cp_force[j, 2] = F0, F1, F2
            # a normal component of u (left by a change of plane) relaxes too
            u_dot[3 * j] = d0 - relax * un * n0
            u_dot[3 * j + 1] = d1 - relax * un * n1
            u_dot[3 * j + 2] = d2 - relax * un * n2
            cp_normal[j] = N
            if N > 0.0:
                fb0 = e00 * F0 + e01 * F1 + e02 * F2
                fb1 = e10 * F0 + e11 * F1 + e12 * F2
                fb2 = e20 * F0 + e21 * F1 + e22 * F2
                m0, m1, m2 = _cross(r0, r1, r2, fb0, fb1, fb2)
                fe[b, 0] += m0
                fe[b, 1] += m1
                fe[b, 2] += m2
                fe[b, 3] += fb0
                fe[b, 4] += fb1
                fe[b, 5] += fb2
        start = end
    _free_points(cp_force, cp_normal, cp_state, free_from, nc)


def _near_group(E0, p0, cp_sphere, terrain, planes, b, j):
    """:func:`_planes_near_group` on planes, :func:`_grid_near_group` on ``(planes, grid)``:
    chosen by the terrain's type when a kernel compiles. Compiled only."""
    raise NotImplementedError("compiled only")


@overload(_near_group, inline="always")
def _near_group_of_type(E0, p0, cp_sphere, terrain, planes, b, j):
    if isinstance(terrain, types.Array):
        def planes_near(E0, p0, cp_sphere, terrain, planes, b, j):
            return _planes_near_group(E0, p0, cp_sphere, terrain, planes, b, j)
        return planes_near
    if isinstance(terrain, types.BaseTuple):
        def grid_near(E0, p0, cp_sphere, terrain, planes, b, j):
            return _grid_near_group(E0, p0, cp_sphere, terrain, planes, b, j)
        return grid_near
    return None


@njit(inline="always", **JIT)  # inlined: passing the namedtuples costs more than the body
def _planes_near_group(E0, p0, cp_sphere, terrain, planes, b, j):
    """Write into ``planes`` the terrain planes that may touch a point of the group of point
    ``j`` (on body ``b``), as rows (m, s) in body coordinates: a point r is clear of the plane
    if m·r + s > 0 (s includes the round-off margin). Returns their number, or -1 if there are
    more than MAX_PLANES (then every point is evaluated).

    A point's plane is row 0 or a region holding the point (:func:`select_plane`), so only
    row 0 and the regions that overlap the x-y box of the group's sphere are candidates; of
    those, the planes the sphere is clear of are dropped."""
    E, p = E0[b], p0[b]  # (E0, p0 of the Work, cp_sphere of the TreeArrays)
    c0, c1, c2, R = cp_sphere[j, 0], cp_sphere[j, 1], cp_sphere[j, 2], cp_sphere[j, 3]
    C0 = p[0] + E[0, 0] * c0 + E[1, 0] * c1 + E[2, 0] * c2
    C1 = p[1] + E[0, 1] * c0 + E[1, 1] * c1 + E[2, 1] * c2
    # round-off of a point's distance, computed as in _contact_law, is far below this (m)
    scale = 1.0 + abs(p[0]) + abs(p[1]) + abs(p[2]) + R
    reach = R + 1e-9 * scale
    return _planes_from(terrain, E, p, c0, c1, c2, R, C0, C1, scale, reach, planes, 0)


@njit(inline="always", **JIT)
def _grid_near_group(E0, p0, cp_sphere, terrain, planes, b, j):
    """:func:`_planes_near_group` on ``(planes, grid)``: where the group's x-y box overlaps
    the heightfield, the level plane at the grid's highest point under the box stands for it
    (:func:`_heightfield_bound`); a box inside the grid needs no other."""
    rows, grid = terrain
    E, p = E0[b], p0[b]
    c0, c1, c2, R = cp_sphere[j, 0], cp_sphere[j, 1], cp_sphere[j, 2], cp_sphere[j, 3]
    C0 = p[0] + E[0, 0] * c0 + E[1, 0] * c1 + E[2, 0] * c2
    C1 = p[1] + E[0, 1] * c0 + E[1, 1] * c1 + E[2, 1] * c2
    scale = 1.0 + abs(p[0]) + abs(p[1]) + abs(p[2]) + R
    reach = R + 1e-9 * scale
    n = 0
    zmax, overlap, inside = _heightfield_bound(grid, C0, C1, reach)
    if overlap:
        s = p[2] - zmax - 2e-9 * (scale + abs(zmax))  # the plane z = zmax, with its margin
        m0, m1, m2 = E[0, 2], E[1, 2], E[2, 2]
        if not m0 * c0 + m1 * c1 + m2 * c2 + s - R > 0.0:
            planes[0, 0], planes[0, 1], planes[0, 2], planes[0, 3] = m0, m1, m2, s
            n = 1
    if inside:
        return n
    return _planes_from(rows, E, p, c0, c1, c2, R, C0, C1, scale, reach, planes, n)


@njit(inline="always", **JIT)
def _planes_from(terrain, E, p, c0, c1, c2, R, C0, C1, scale, reach, planes, n):
    """The planes of ``terrain`` (rows) the group's sphere (centre c in body coordinates,
    radius R; x-y of its centre C0, C1 in F0) may reach, written into ``planes`` from row
    ``n`` on (:func:`_planes_near_group`); their number, -1 past MAX_PLANES."""
    for pl in range(terrain.shape[0]):
        if pl > 0 and not (C0 + reach >= terrain[pl, 4] and C0 - reach < terrain[pl, 5]
                           and C1 + reach >= terrain[pl, 6] and C1 - reach < terrain[pl, 7]):
            continue
        n0, n1, n2, rho = terrain[pl, 0], terrain[pl, 1], terrain[pl, 2], terrain[pl, 3]
        norm = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
        margin = 1e-9 * (scale + abs(rho)) * (1.0 + norm)
        s = n0 * p[0] + n1 * p[1] + n2 * p[2] - rho - margin
        m0 = E[0, 0] * n0 + E[0, 1] * n1 + E[0, 2] * n2  # E n: the normal in body coordinates
        m1 = E[1, 0] * n0 + E[1, 1] * n1 + E[1, 2] * n2
        m2 = E[2, 0] * n0 + E[2, 1] * n1 + E[2, 2] * n2
        if m0 * c0 + m1 * c1 + m2 * c2 + s - norm * R > 0.0:
            continue  # the whole sphere is above this plane (false for NaN: kept)
        if n == MAX_PLANES:
            return -1
        planes[n, 0], planes[n, 1], planes[n, 2], planes[n, 3] = m0, m1, m2, s
        n += 1
    return n


@njit(inline="always", **JIT)
def _free_points(cp_force, cp_normal, cp_state, start, end):
    """Outputs of points start..end-1, clear of the ground: no force, state 0 (their rates are
    already written). Only the points that were in contact are written: state 0 is only ever
    stored together with a zero force and normal force, so the others hold them already."""
    for j in range(start, end):
        if cp_state[j] != 0:
            cp_force[j, 0] = 0.0
            cp_force[j, 1] = 0.0
            cp_force[j, 2] = 0.0
            cp_normal[j] = 0.0
            cp_state[j] = 0


@njit(inline="always", **JIT)
def _clear_of_planes(planes, n, r, j):
    """True if the body point r[j] is above each of the first n rows of ``planes``."""
    for k in range(n):
        if not planes[k, 0] * r[j, 0] + planes[k, 1] * r[j, 1] + planes[k, 2] * r[j, 2] + planes[k, 3] > 0.0:
            return False
    return True
