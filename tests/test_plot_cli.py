"""``ssmm plot`` and run.json's column table (issue #37 item 3).

The fast tests use run folders written here by hand: a results.csv in the layout the master
writes (one quoted header row) and a run.json whose column table comes from
:func:`harness.cosim.master.column_table` given model descriptions stated here, so the units the
figures must show are known independently of the code that draws them. The slow test runs a
shipped scenario through the built FMUs.
"""
from __future__ import annotations

import csv
import json
from types import SimpleNamespace

import numpy as np
import pytest

from fmu_helpers import fmu_dir, fmus  # noqa: F401 - session fixtures (FMUs built once)
from harness.cli import main
from harness.cosim import master
from harness.results import plot_cli
from harness.results.read import UNIT_UNKNOWN, column_table

#: the plant outputs of the hand-made runs: name -> unit, as a model description would declare them
PLANT = {"base.position.x": "m", "base.velocity_world.x": "m/s", "wheel[1].normal_force": "N",
         "wheel[2].normal_force": "N"}


def _descriptions():
    var = lambda name, unit: SimpleNamespace(name=name, unit=unit, declaredType=None, description=f"the {name}",  # noqa: E731
                                             causality="output", type="Real")
    return {"plant": SimpleNamespace(modelVariables=[var(n, u) for n, u in PLANT.items()]),
            "drivetrain": SimpleNamespace(modelVariables=[var("linear", "")])}


def _system():
    return SimpleNamespace(inputs={"joystick.linear": ("1", [("drivetrain", "linear")])})


def _run_folder(path, speed=1.0, columns=True):
    """A run folder of a base moving at ``speed`` (m/s) for 2 s."""
    path.mkdir(parents=True)
    record = [("plant", n) for n in PLANT]
    table = master.column_table(_system(), _descriptions(), record)
    t = np.linspace(0.0, 2.0, 41)
    data = {"time": t, "joystick.linear": np.ones_like(t), "plant.base.position.x": speed * t,
            "plant.base.velocity_world.x": speed * np.ones_like(t),
            "plant.wheel[1].normal_force": 4.8e3 + 0 * t, "plant.wheel[2].normal_force": 1.3e4 + 0 * t}
    header = [c["name"] for c in table]
    with open(path / "results.csv", "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh, quoting=csv.QUOTE_NONNUMERIC)
        w.writerow(header)
        w.writerows(np.column_stack([data[h] for h in header]).tolist())
    meta = {"status": "complete", "components": {"plant": {"fmu": "SsmmDynamics.fmu", "parameters": {}}}}
    if columns:
        meta["columns"] = table
    (path / "run.json").write_text(json.dumps(meta), encoding="utf-8")
    return path


def test_column_table_follows_the_header_and_the_model_descriptions():
    """Behaviour: one entry per results.csv column, in its order; each recorded output has the
    unit and causality its model description declares; a system input the unit the machine gives."""
    table = master.column_table(_system(), _descriptions(), [("plant", n) for n in PLANT])
    assert [c["name"] for c in table] == ["time", "joystick.linear", *(f"plant.{n}" for n in PLANT)]
    units = {c["name"]: c["unit"] for c in table}
    assert units["time"] == "s" and units["joystick.linear"] == "1"
    assert all(units[f"plant.{n}"] == u for n, u in PLANT.items())
    assert {c["causality"] for c in table[2:]} == {"output"}


def test_results_csv_reads_back_with_fmpy(tmp_path):
    """Behaviour: the units live in run.json, so results.csv still reads with fmpy's read_csv,
    with the column table's names as the columns and the rows as written."""
    from fmpy.util import read_csv as fmpy_read_csv

    run = _run_folder(tmp_path / "a", speed=0.5)
    by_fmpy = fmpy_read_csv(str(run / "results.csv"))
    assert list(by_fmpy.dtype.names) == list(column_table(run))
    assert by_fmpy["plant.base.position.x"][-1] == pytest.approx(1.0)  # 0.5 m/s for 2 s


def test_results_csv_reads_back_with_pandas(tmp_path):
    """Behaviour: the same with pandas (a test dependency only, not one of ssmm)."""
    pd = pytest.importorskip("pandas")
    run = _run_folder(tmp_path / "a", speed=0.5)
    by_pandas = pd.read_csv(run / "results.csv")
    assert list(by_pandas.columns) == list(column_table(run))
    assert by_pandas["plant.base.position.x"].iloc[-1] == pytest.approx(1.0)


def test_plot_of_two_runs_and_two_variables_has_the_units_on_its_axes(tmp_path):
    """Behaviour: one axis per variable, a line per run named by its folder, the unit of the
    model description on each axis, and ``ssmm plot`` writes the file (exit 0)."""
    a, b = _run_folder(tmp_path / "slow", 0.5), _run_folder(tmp_path / "fast", 1.0)
    runs = [plot_cli.load(a), plot_cli.load(b)]
    variables = ["plant.base.position.x", "plant.base.velocity_world.x"]
    fig = plot_cli.figure(runs, plot_cli.select(runs, variables))
    axes = fig.axes
    assert len(axes) == 2
    assert axes[0].get_ylabel().endswith("(m)") and axes[1].get_ylabel().endswith("(m/s)")
    assert all(var in ax.get_ylabel() for var, ax in zip(variables, axes))
    assert axes[-1].get_xlabel() == "time (s)"
    assert [t.get_text() for t in axes[0].get_legend().get_texts()] == ["slow", "fast"]
    assert [line.get_ydata()[-1] for line in axes[0].get_lines()] == pytest.approx([1.0, 2.0])
    for fmt in ("svg", "pdf"):
        out = tmp_path / f"fig.{fmt}"
        assert main(["plot", str(a), str(b), *variables, "--out", str(out)]) == 0
        assert out.stat().st_size > 0
    head = (tmp_path / "fig.svg").read_text(encoding="utf-8")[:400]
    assert "<svg" in head and (tmp_path / "fig.pdf").read_bytes()[:4] == b"%PDF"


def test_a_pattern_selects_every_wheel(tmp_path):
    """Behaviour: '*' stands for any text and the brackets are literal."""
    runs = [plot_cli.load(_run_folder(tmp_path / "a"))]
    assert plot_cli.select(runs, ["plant.wheel[*].normal_force"]) == [
        "plant.wheel[1].normal_force", "plant.wheel[2].normal_force"]


def test_a_missing_variable_is_one_line_with_close_matches_and_exit_2(tmp_path, capsys):
    """Behaviour: exit 2, one line naming the file and the close matches, no figure."""
    run = _run_folder(tmp_path / "a")
    out = tmp_path / "fig.png"
    assert main(["plot", str(run), "plant.base.velocty_world.x", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and not out.exists()
    assert f"{run / 'results.csv'}:1:" in err and "plant.base.velocity_world.x" in err


def test_a_run_without_the_column_table_says_unit_unknown(tmp_path):
    """Behaviour: a run from before the column table (and no FMUs to read) is drawn, its axis
    saying that the unit is unknown rather than guessing one."""
    runs = [plot_cli.load(_run_folder(tmp_path / "old", columns=False))]
    fig = plot_cli.figure(runs, ["plant.base.position.x"])
    assert UNIT_UNKNOWN in fig.axes[0].get_ylabel()


@pytest.mark.slow
def test_a_real_run_records_a_unit_for_every_column(fmu_dir, tmp_path):  # noqa: F811
    """Behaviour: a shipped scenario's run.json has one entry per results.csv column, the base's
    position in m and its velocity in m/s (docs/conventions.md); a folder without the table gets
    the same units from the FMUs' model descriptions."""
    out = tmp_path / "straight"
    assert main(["run", "straight", "--no-plots", "--fmus", str(fmu_dir), "--out", str(out)]) == 0
    meta = json.loads((out / "run.json").read_text(encoding="utf-8"))
    with open(out / "results.csv", newline="", encoding="utf-8") as fh:
        header = next(csv.reader(fh))
    assert [c["name"] for c in meta["columns"]] == header
    units = {c["name"]: c["unit"] for c in meta["columns"]}
    assert units["plant.base.position.x"] == "m" and units["plant.base.velocity_world.x"] == "m/s"
    assert units["plant.wheel[1].normal_force"] == "N"
    del meta["columns"]
    (out / "run.json").write_text(json.dumps(meta), encoding="utf-8")
    fallback = column_table(out, fmu_dir)
    assert all(fallback[n]["unit"] == units[n] for n in header if n.startswith("plant."))


# --- the report's figures -------------------------------------------------------------------------

def _drawn(monkeypatch, run_dir):
    """{file name: figure} of plots.plot_run, the figures kept open to be read."""
    from harness.results import plots

    figures = {}
    monkeypatch.setattr(plots, "_save", lambda fig, out, name, paths: figures.setdefault(name, fig))
    plots.plot_run(run_dir)
    return figures


def test_the_figures_share_one_time_axis_and_note_overlapping_wheels(tmp_path, monkeypatch):
    """Behaviour: every time axis of a run's figures counts from the joystick command (7.5 s in
    the synthetic straight run); fig. 4.9 names the wheels whose lines hide another (front
    left = front right, rear left = rear right in a symmetric straight run) and keeps its legend
    beside the axes; fig. 4.13's lateral velocities, round-off noise here, are not stretched to fill
    the axis."""
    from test_plots_report import straight_values, write_run

    values = straight_values()
    values["plant.base.velocity.y"] = lambda t: 1e-15 * np.sin(40 * t)  # noise, as a symmetric run's drift
    run = write_run(tmp_path / "straight", 14.0, values, "straight")
    figures = _drawn(monkeypatch, run)
    for name in ("fig4_2_position_velocity.png", "fig4_9_wheel_normal_forces.png",
                 "fig4_12_13_wheel_velocities.png", "fig4_14_arm.png", "fig4_10_11_total_normal_force.png"):
        assert figures[name].axes[0 if "4_10" in name else -1].get_xlabel().startswith("time from the joystick command"), name
    ax = figures["fig4_9_wheel_normal_forces.png"].axes[0]
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert labels[2].endswith("= wheel 1 (overlaps it, dashed)") and labels[3].endswith("= wheel 2 (overlaps it, dashed)")
    assert "overlaps" not in labels[0] + labels[1]
    assert ax.get_legend().get_bbox_to_anchor().x0 >= ax.get_window_extent().x1  # right of the data
    lo, hi = figures["fig4_12_13_wheel_velocities.png"].axes[1].get_ylim()
    assert hi - lo >= 0.05 * 1.0  # a share of the 1 m/s the run drives at, not 1e-15 m/s


def test_report_writes_every_figure_also_as_svg(tmp_path, capsys):
    """Behaviour: ``ssmm report RUN_DIR --figure-format svg`` writes an SVG beside every PNG."""
    from test_plots_report import turn_values, write_run

    run = write_run(tmp_path / "turn", 13.0, turn_values(-37.0), "turn")
    assert main(["report", str(run), "--figure-format", "svg"]) == 0
    pngs = sorted(run.glob("*.png"))
    assert pngs and all(p.with_suffix(".svg").is_file() for p in pngs)
    assert "<svg" in pngs[0].with_suffix(".svg").read_text(encoding="utf-8")[:400]


def test_sweep_metrics_are_named_for_their_window():
    """Guard: the mean metrics over the last WINDOW of the run say so in their sweep.csv name."""
    from harness.studies import sweep

    assert sweep.WINDOW == pytest.approx(0.2)
    windowed = [name for name, f in sweep.DEFAULT_METRICS.items() if f in (sweep.mean_vx, sweep.mean_abs_yaw_rate)]
    assert windowed == ["mean_vx_last20pct", "mean_abs_yaw_rate_last20pct_deg_s"]
