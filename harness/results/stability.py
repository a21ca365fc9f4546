"""The stability table and the polar stability diagram of a machine (``ssmm stability``).

The limits are ``ssmm_core.engine.stability``'s: at each heading (where the slope rises, seen
from the machine: 0 facing uphill, 90 rising to its left, 180 facing downhill, 270 rising to
its right) the slope at which the first wheel unloads, the tipping limit, the sliding limit and
the rigid-geometry tipping limit. The diagram puts the heading around and the slope angle
outward, in the regions: holds (all wheels loaded), first wheel off (stands on the others),
slides, tips; the figure of a loader's safety sheet.
"""
from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

#: the columns of stability.csv (deg; empty: not reached before tipping)
COLUMNS = ("heading_deg", "first_wheel_off_deg", "wheel", "tip_deg", "slide_deg", "rigid_tip_deg")
#: region colours of the diagram: holds, first wheel off, slides, tips
COLOURS = {"holds": "#4caf50", "wheel off": "#ffc107", "slides": "#2196f3", "tips": "#e53935"}


#: the slope (deg) from which a run's report shows it on the diagram, and the diagram's heading
#: step there (deg; coarser than the command's: the report is written after every run)
REPORT_SLOPE, REPORT_HEADING_STEP = 1.0, 30.0


def compute(machine=None, load_mass=0.0, headings=None, arm_angles=None):
    """``(machine, rows)``: the machine (ssmm_core.parsers.machine) and its
    :class:`~ssmm_core.engine.stability.HeadingLimits` at each heading (deg; None: every 15 deg),
    with ``load_mass`` (kg) in the bucket and the arm at ``arm_angles`` (rad; None: its initial
    angles)."""
    from ssmm_core.engine import stability
    from ssmm_core.parsers import machine as machines

    m = machines.load(machine)
    model = m.build(load_mass=load_mass)
    return m, stability.stability_table(model, stability.HEADINGS if headings is None else headings, arm_angles)


def _cell(v, fmt="{:.2f}"):
    return "" if v is None else fmt.format(v)


def write_table(rows, path) -> Path:
    """stability.csv: one row per heading (:data:`COLUMNS`)."""
    path = Path(path)
    with path.open("w", encoding="utf-8", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(COLUMNS)
        for r in rows:
            w.writerow([f"{r.heading:g}", _cell(r.wheel_off), _cell(r.wheel, "{}"), _cell(r.tip),
                        _cell(r.friction), _cell(r.rigid)])
    return path


def read_table(path) -> list[dict]:
    """The rows of a stability.csv as dicts of floats (None for an empty cell)."""
    with Path(path).open(encoding="utf-8", newline="") as fh:
        return [{k: (float(v) if v else None) for k, v in row.items()} for row in csv.DictReader(fh)]


def table_text(rows, title: str) -> str:
    """The table as text for the terminal."""
    lines = [title, f"{'heading':>8s} {'1st wheel off':>14s} {'tips':>7s} {'slides':>7s} {'rigid tip':>9s}  (deg)"]
    for r in rows:
        off = "-" if r.wheel_off is None else f"{r.wheel_off:.1f} (w{r.wheel})"
        lines.append(f"{r.heading:8.0f} {off:>14s} {r.tip:7.1f} {_cell(r.friction, '{:.1f}') or '-':>7s} "
                     f"{r.rigid:9.1f}")
    worst = min(rows, key=lambda r: r.holds_below)
    lines.append(f"holds on all wheels below {worst.holds_below:.1f} deg at every heading "
                 f"(the least at heading {worst.heading:.0f} deg); '-': not before tipping")
    return "\n".join(lines)


def _closed(rows, key):
    """Headings (rad, every degree round the circle) and the values of ``key`` (deg; the
    tipping limit where None) interpolated linearly between the table's headings."""
    h = [math.radians(r.heading) for r in rows]
    v = [getattr(r, key) if getattr(r, key) is not None else r.tip for r in rows]
    fine = np.radians(np.arange(0.0, 361.0))
    return fine, np.interp(fine, np.r_[h, h[0] + 2 * math.pi], np.r_[v, v[0]], period=2 * math.pi)


def draw(rows, path, title: str, point=None) -> Path:
    """The polar stability diagram (PNG): heading around (0 up, counter-clockwise as seen from
    above), slope angle outward; regions holds / first wheel off / slides / tips; the
    rigid-geometry tipping limit dashed; ``point`` = (heading deg, slope deg), a run's, marked."""
    from harness.results.plots import _plt

    plt = _plt()
    fig = plt.figure(figsize=(6.4, 6.4))
    ax = fig.add_subplot(projection="polar")
    ax.set_theta_zero_location("N")
    ax.set_theta_direction(1)
    h, tip = _closed(rows, "tip")
    _, off = _closed(rows, "wheel_off")
    _, slide = _closed(rows, "friction")
    _, rigid = _closed(rows, "rigid")
    outer = max(float(tip.max()) * 1.15, (point[1] * 1.1 if point else 0.0))
    hold = np.minimum(np.minimum(off, slide), tip)
    ax.fill_between(h, 0, hold, color=COLOURS["holds"], alpha=0.5, label="holds on all wheels")
    # between the first wheel off and the lower of sliding and tipping: stands on fewer wheels
    stand = np.minimum(slide, tip)
    ax.fill_between(h, hold, np.maximum(hold, stand), color=COLOURS["wheel off"], alpha=0.6,
                    label="first wheel off: stands on the others")
    ax.fill_between(h, np.maximum(hold, stand), np.maximum(stand, tip), color=COLOURS["slides"], alpha=0.5,
                    label="slides (before it tips)")
    ax.fill_between(h, tip, outer, color=COLOURS["tips"], alpha=0.35, label="tips (no equilibrium)")
    ax.plot(h, rigid, "k--", lw=1, label="tipping, rigid geometry")
    if point is not None:
        ax.plot([math.radians(point[0])], [point[1]], "k*", ms=14, label=f"this run: {point[1]:.1f} deg at "
                f"heading {point[0]:.0f} deg")
    ax.set_ylim(0, outer)
    ax.set_title(f"{title}\nheading: where the slope rises, seen from the machine (0 = facing uphill); "
                 "radius: slope (deg)", fontsize=9)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.06), fontsize=8, ncol=2)
    path = Path(path)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def write(machine=None, load_mass=0.0, out_dir=".", headings=None, point=None):
    """Compute, write stability.csv and stability.png into ``out_dir``; returns
    ``(text, csv_path, png_path)``."""
    m, rows = compute(machine, load_mass, headings)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    title = f"{m.name}, load {load_mass:g} kg, arm at its initial angles"
    return (table_text(rows, title), write_table(rows, out / "stability.csv"),
            draw(rows, out / "stability.png", title, point))


def run_section(run, run_dir) -> str:
    """The report's section of a run on a slope (:data:`REPORT_SLOPE` or steeper under its
    start): the diagram of its machine with its load and start arm angles, the run's slope and
    heading marked on it (written as run_dir/stability.png), and which region it falls in; ""
    on level ground."""
    import html

    from harness.results import plots
    from harness.results.animate import run_terrain
    from ssmm_core.engine import equilibrium, stability

    meta = run.get("meta", {})
    plant = meta.get("components", {}).get("plant", {}).get("parameters", {})
    xy = (float(plant.get("initial.position.x", 0.0)), float(plant.get("initial.position.y", 0.0)))
    terrain = run_terrain(run)
    n = terrain.planes[equilibrium.terrain_plane(terrain, *xy), :3]
    slope = math.degrees(math.acos(min(1.0, abs(float(n[2])))))
    if slope < REPORT_SLOPE:
        return ""
    heading = stability.run_heading(float(plant.get("initial.yaw", 0.0)), n)
    arm = [float(run[plots.P + f"{c}.angle"][0]) for c in plots.machine_of(run)["arm_columns"]]
    load = float(run.get("load_mass", 0.0))
    headings = [k * REPORT_HEADING_STEP for k in range(int(360 / REPORT_HEADING_STEP))]
    m, rows = compute(run.get("machine"), load, headings, arm)
    path = draw(rows, Path(run_dir) / "stability.png", f"{m.name}, load {load:g} kg", (heading, slope))
    near = stability.heading_limits(m.build(load_mass=load), heading, arm)
    if slope > near.tip:
        region = "tips (no equilibrium)"
    elif near.friction is not None and slope > near.friction:
        region = "slides"
    elif near.wheel_off is not None and slope > near.wheel_off:
        region = "stands with a wheel off"
    else:
        region = "holds on all wheels"
    return (f"<h2>Stability on the slope</h2><p>This run starts on a {slope:.1f}° slope at heading {heading:.0f}° "
            f"(where the slope rises, seen from the machine; 0 facing uphill): it {html.escape(region)} by the "
            f"limits at that heading ({html.escape(stability.limits_text(near))}). "
            f"<code>ssmm stability</code> gives the full table.</p>"
            f'<img src="{html.escape(path.name)}" alt="stability diagram">\n')
