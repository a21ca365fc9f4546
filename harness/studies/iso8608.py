"""``ssmm iso8608``: the ride of the Cat 262C on ISO 8608 roads, class by class and speed by
speed: RMS base vertical acceleration, RMS pitch rate and RMS arm angle error per point, the
table a controls engineer starts from.

The study writes a scenario (``OUT/iso8608.toml``: at rest, then straight ahead on a generated
road, :func:`scenario_text`) and runs it through :func:`harness.studies.sweep.sweep` over
``terrain.iso8608`` (the classes) and ``joystick.accelerator`` (the speeds over the drive's top
speed): one three-FMU run per point on Dask, the points in ``OUT/<index>/``. The RMS values are
those of :func:`harness.results.plots.ride_rms` (over the steady driving, from 1 s after the
joystick is full to the end; it ramps up at 1 m/s², :data:`ACCELERATION`). The table goes to
``OUT/iso8608.csv``, ``OUT/iso8608.md`` and ``OUT/report.html`` (with ``iso8608.png``). Every class's road is drawn from the same seed, so
the classes differ by their level only (each 4 times the one before in PSD: twice in height).
"""
from __future__ import annotations

import argparse
import csv
import functools
import html
import sys
from pathlib import Path

import numpy as np

from harness.results import plots, report
from harness.scenarios import ScenarioError

#: the study's defaults: classes, speeds (m/s), run length (s), the road's seed
CLASSES = ("A", "B", "C", "D", "E")
SPEEDS = (1.0, 2.0)
DURATION = 8.0
SEED = 1
#: the road: the grid's width (m) and cell (m), the road behind the start and ahead of the last
#: point reached (m)
ROAD = {"width": 4.0, "cell": 0.05, "behind": 4.0, "beyond": 4.0}
REST = 0.5  #: s at rest before the joystick moves
#: m/s², the joystick's ramp to the fastest speed: gentle, since this rear-heavy machine lifts
#: its front wheels when it accelerates hard (0 to 2 m/s in the drive's own 0.2 s ramp: a
#: wheelie of 2.5 s, which is not the ride)
ACCELERATION = 1.0
SETTLE = 1.0  #: s after the joystick is full before the ride's window (plots.steady_window)
OUT = "results/iso8608"
TABLE = "iso8608"  #: the table's file name (.csv, .md) in OUT; the figure's (.png)
#: the table's columns: key -> heading (unit)
COLUMNS = {"class": "class", "gd_n0": "Gd(n0) (1e-6 m³)", "speed": "speed (m/s)",
           "mean_speed": "mean speed (m/s)",
           **{k: f"RMS {what.split(' (')[0]} ({unit})" for k, (what, unit) in plots.RIDE_RMS.items()},
           "mean_arm_angle_error": "mean arm joint 1 angle error (deg)"}


def full_at(speeds) -> float:
    """The instant (s) the joystick is full: after :data:`REST`, ramped at :data:`ACCELERATION`
    to the fastest of ``speeds`` (m/s)."""
    return REST + max(speeds) / ACCELERATION


def scenario_text(speeds, duration, seed, machine=None) -> str:
    """The study's scenario: the machine at rest on the road for :data:`REST` s, the joystick
    ramped to full ahead by :func:`full_at`, class A (each point sets its own) with the tracks
    independent at the machine's track width; the road long enough for the fastest of
    ``speeds`` (m/s) over ``duration`` (s)."""
    mach = plots.machine(0.0, machine)
    track = float(np.ptp(mach["r_wheels"][:, 1]))
    length = ROAD["behind"] + max(speeds) * duration + ROAD["beyond"]
    return f'''description = "Straight ahead on an ISO 8608 road (ssmm iso8608)"
duration = "{duration:g} s"

[joystick]
instants = [0, {REST:g}, {full_at(speeds):g}, {duration + 1.0:g}]
values = [0, 0, 1, 1]
accelerator = 0.3
linear = 1.0

[arm]
reference = "-30 deg"

[terrain]
iso8608 = "A"
length = "{length:g} m"
width = "{ROAD["width"]:g} m"
cell = "{ROAD["cell"]:g} m"
seed = {int(seed)}
tracks = "independent"
track = "{track:g} m"
origin = ["{-ROAD["behind"]:g} m", "{-ROAD["width"] / 2:g} m"]
'''


def _ride(key, data) -> float:
    """One of :func:`harness.results.plots.ride_rms`'s values of a point's results.csv array (a
    sweep metric: a function of the array alone, picklable by name)."""
    return plots.ride_rms({name: data[name] for name in data.dtype.names})[key]


#: the sweep's metrics: the ride's RMS values, mean speed and mean arm error
METRICS = {key: functools.partial(_ride, key) for key in [*plots.RIDE_RMS, "mean_speed", "mean_arm_angle_error"]}


def accelerators(speeds, machine=None) -> list[float]:
    """The accelerator (0..1) of each speed (m/s): its fraction of the drive's top speed."""
    from ssmm_core.parsers import machine as machines

    top = float(machines.load(machine).params["drivetrain"]["top_speed"])
    out = [float(v) / top for v in speeds]
    bad = [v for v, a in zip(speeds, out) if not 0.0 < a <= 1.0]
    if bad:
        raise ScenarioError(f"--speeds {bad[0]:g}: a speed must be above 0 and at most the drive's top speed, "
                            f"{top:g} m/s")
    return out


def table_rows(rows, classes, speeds) -> list[dict]:
    """The study's table from the sweep's rows (grid order: class, then speed)."""
    from ssmm_core.engine.heightfield import iso8608_level

    points = [(c, v) for c in classes for v in speeds]
    return [{"class": c, "gd_n0": iso8608_level(c) * 1e6, "speed": v, **{k: row[k] for k in METRICS},
             "error": row["error"]} for (c, v), row in zip(points, rows)]


def _cell(value):
    return f"{value:.4g}" if isinstance(value, float) else str(value)


def write_table(rows, out) -> list[Path]:
    """``out/iso8608.csv`` and ``.md`` of the table rows."""
    out = Path(out)
    csv_path, md_path = out / f"{TABLE}.csv", out / f"{TABLE}.md"
    with open(csv_path, "w", encoding="utf-8", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=[*COLUMNS, "error"], extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
    lines = ["| " + " | ".join(COLUMNS.values()) + " |", "|" + "---|" * len(COLUMNS)]
    lines += ["| " + " | ".join(_cell(r[k]) for k in COLUMNS) + " |" for r in rows]
    md_path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return [csv_path, md_path]


def write_figure(rows, speeds, out) -> Path:
    """``out/iso8608.png``: each RMS value against the class, one line per speed."""
    plt = plots._plt()
    keys = list(plots.RIDE_RMS)
    fig, axes = plt.subplots(1, len(keys), figsize=(4 * len(keys), 3.5))
    for ax, key in zip(axes, keys):
        for v in speeds:
            mine = [r for r in rows if r["speed"] == v]
            ax.semilogy([r["class"] for r in mine], [r[key] for r in mine], "o-", label=f"{v:g} m/s")
        ax.set(title=COLUMNS[key].replace("RMS ", "RMS\n", 1), xlabel="ISO 8608 class")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    paths = []
    plots._save(fig, out, f"{TABLE}.png", paths)
    return paths[0]


def write_report(rows, out, command) -> Path:
    """``out/report.html``: the table, the figure and how the study was run."""
    out = Path(out)
    head = "".join(f"<th>{html.escape(h)}</th>" for h in COLUMNS.values())
    body = "".join("<tr>" + "".join(f"<td>{html.escape(_cell(r[k]))}</td>" for k in COLUMNS) + "</tr>" for r in rows)
    failed = [r for r in rows if r["error"]]
    errors = "".join(f"<li>class {html.escape(r['class'])} at {r['speed']:g} m/s: {html.escape(r['error'])}</li>"
                     for r in failed)
    page = (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>ISO 8608 ride study</title>"
            f"<style>{report.STYLE}</style></head><body>"
            f"<h1>Ride on ISO 8608 roads</h1><p><code>{html.escape(command)}</code>: the scenario "
            f"<code>iso8608.toml</code> per class and speed (one run each in the numbered folders). RMS over "
            "the steady driving (from 1 s after the joystick is full to the end): the base's vertical acceleration "
            "(the IMU's specific force z about its mean), its pitch rate (ω y in F1) and arm joint 1's error "
            "(reference − angle, with its static part; the last column is that part, its mean).</p>"
            f"<table><tr>{head}</tr>{body}</table>"
            + (f"<p>Failed points:</p><ul>{errors}</ul>" if failed else "")
            + f'<img src="{TABLE}.png" alt="RMS against the class"></body></html>')
    path = out / "report.html"
    path.write_text(page, encoding="utf-8")
    return path


def study(out=OUT, classes=CLASSES, speeds=SPEEDS, duration=DURATION, seed=SEED, fmu_dir=None, scheduler=None,
          n_workers=2, progress=True, command="ssmm iso8608") -> list[dict]:
    """Run the study into ``out`` (the FMUs of ``fmu_dir``, built if missing or out of date;
    None: the default folder) and write its table, figure and report; returns the table rows."""
    from harness.cosim import folder
    from harness.cosim.experiment import ensure_fmus
    from harness.studies import sweep

    accels = accelerators(speeds)
    if duration < full_at(speeds) + SETTLE + 1.0:
        raise ScenarioError(f"--duration {duration:g}: the ride needs at least {full_at(speeds) + SETTLE + 1.0:g} s "
                            f"at these speeds ({REST:g} s at rest, the ramp at {ACCELERATION:g} m/s², {SETTLE:g} s "
                            "to settle, 1 s of ride)")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    scenario = out / f"{TABLE}.toml"
    scenario.write_text(scenario_text(speeds, duration, seed), encoding="utf-8")
    parameters = {"terrain.iso8608": list(classes), "joystick.accelerator": accels}
    sweep.check_grid(scenario, parameters)  # every point checked before the FMUs are built
    with folder.locked(out):
        fmu_dir = ensure_fmus(fmu_dir)
        rows = sweep.sweep(scenario, parameters, out, fmu_dir, scheduler=scheduler, n_workers=n_workers,
                           metrics=METRICS, progress=progress)
    table = table_rows(rows, classes, speeds)
    write_table(table, out)
    write_figure(table, speeds, out)
    write_report(table, out, command)
    return table


def _list(text, kind):
    items = [t.strip() for t in text.split(",") if t.strip()]
    try:
        return [kind(t) for t in items]
    except ValueError:
        raise ScenarioError(f"expected a comma-separated list, got {text!r}") from None


def main(argv=None):
    p = argparse.ArgumentParser(prog="ssmm iso8608", description=__doc__.splitlines()[0].replace("``", ""))
    p.add_argument("--classes", default=",".join(CLASSES), help=f"ISO 8608 classes (default {','.join(CLASSES)})")
    p.add_argument("--speeds", default=",".join(f"{v:g}" for v in SPEEDS),
                   help=f"speeds in m/s (default {','.join(f'{v:g}' for v in SPEEDS)})")
    p.add_argument("--duration", type=float, default=DURATION, help=f"run length in s (default {DURATION:g})")
    p.add_argument("--seed", type=int, default=SEED, help=f"the roads' seed (default {SEED})")
    p.add_argument("--out", default=OUT, help=f"results folder (default {OUT})")
    p.add_argument("--fmus", help="folder of the FMUs (default: the build folder; built if missing or out of date)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="a running Dask scheduler (default: a LocalCluster)")
    p.add_argument("--workers", type=int, default=2, metavar="N", help="LocalCluster worker processes (default 2)")
    args = p.parse_args(argv)
    try:
        classes = [_road_class(c) for c in _list(args.classes, str)]
        speeds = _list(args.speeds, float)
        if args.workers < 1:
            raise ScenarioError(f"--workers {args.workers}: must be at least 1")
        table = study(args.out, classes, speeds, args.duration, args.seed, args.fmus, args.scheduler, args.workers,
                      command=" ".join(["ssmm iso8608", *(argv if argv is not None else sys.argv[1:])]))
    except ScenarioError as exc:  # bad input: one line, exit status 2 (as every ssmm command)
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    print((Path(args.out) / f"{TABLE}.md").read_text(encoding="utf-8"), end="")
    print(f"-> {Path(args.out) / f'{TABLE}.csv'}, {Path(args.out) / 'report.html'}")
    if any(r["error"] for r in table):
        raise SystemExit(1)
    return 0


def _road_class(text) -> str:
    """A --classes entry: an ISO 8608 class letter (upper case), checked."""
    from ssmm_core.engine.heightfield import iso8608_level

    try:
        iso8608_level(text)
    except ValueError as exc:
        raise ScenarioError(f"--classes {text}: {exc}") from None
    return text.upper()


if __name__ == "__main__":
    sys.exit(main())
