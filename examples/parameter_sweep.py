"""
A sweep: the in-place turn with and without a load
==================================================

:func:`harness.studies.sweep.sweep` runs a grid of parameter values, one three-FMU run per
point, on a local Dask cluster of worker processes (or any Dask scheduler given by address), as
``ssmm sweep turn --set load_mass=0,400 --duration 4`` does. Here two points of the shipped
``turn`` scenario (thesis example 2, cut to 4 s: the machine turns in place from 1.5 s): without
a load and with 400 kg in the bucket. The thesis measured 37 ± 2 °/s and 27 ± 2 °/s; the ground's
constants were calibrated on these two turn rates (docs/using.md, "Ground").

Each point's run is in ``out/<index>/``; ``out/sweep.csv`` has one row per point, with the
metrics named for what they compute (``_last20pct``: averaged over the last 20 % of the run).
"""
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from harness.cosim.experiment import ensure_fmus
from harness.results.read import read_csv
from harness.studies.sweep import read_sweep, sweep

# %%
# The points run in worker processes, which start by importing this file as a module when it
# is run as a script (``python examples/parameter_sweep.py``): hence the ``__main__`` guard.
# One worker: a second one's start (seconds) would cost more than it saves on two short points;
# ``n_workers`` (``ssmm sweep --workers``) sets how many.
if __name__ == "__main__":
    out = Path(tempfile.mkdtemp(prefix="ssmm-gallery-sweep-"))
    rows = sweep("turn", {"load_mass": [0, 400]}, out, fmu_dir=ensure_fmus(), n_workers=1,
                 duration="4 s", progress=False)
    for row in read_sweep(out / "sweep.csv"):
        print(f"load {row['load_mass']:g} kg: mean |yaw rate| {row['mean_abs_yaw_rate_last20pct_deg_s']:.1f} "
              f"deg/s over the last 20 % of the run" + (f" ({row['error']})" if row["error"] else ""))

    # the yaw rate of each point's run (its results.csv)
    fig, ax = plt.subplots(figsize=(6, 3.4), layout="constrained")
    for row in rows:
        data = read_csv(Path(row["run_dir"]) / "results.csv")
        ax.plot(data["time"], np.degrees(data["plant.base.omega_world.z"]), label=f"load {row['load_mass']:g} kg")
    ax.set(xlabel="time (s)", ylabel="yaw rate (deg/s)", title="in-place turn (turn = 1: clockwise)")
    ax.legend()
    plt.show()
