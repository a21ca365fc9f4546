"""Co-simulation benchmark: ``python -m harness.bench [--scenario straight] [--no-startup]``.

Prints, measured side by side in one run (interleaved, best of ``--repeat``): wall time and
real-time factor of a scenario at 32
contact points through the three-FMU co-simulation (fmpy master, 1 ms communication step or
``--step``; the plant sub-steps at 1 ms) for both plant integrators, and
with ``ssmm_core`` alone (same drivetrain, PID, plant, step and update order), their ratio, and
the dynamics FMU's start-up (instantiate + initialise, fresh process) with a cold and a warm
compile cache.

``python -m harness.bench --integrators [NAME ...]`` prints instead an accuracy study
of the plant integrators, FMU-free (``harness.core_run.run_core``): for each thesis scenario the
largest difference of base x, y (m) and yaw (rad) from a converged reference (RK4 at a 0.125 ms
internal step) for each candidate (integrator, internal step), against its cost (derivative
evaluations per simulated second and wall time).
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

import numpy as np

from . import core_run, experiment
from .scenario import load_scenario

STARTUP = textwrap.dedent("""
    import time
    t0 = time.perf_counter()
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    path = {path!r}
    md = read_model_description(path)
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(path), modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName="plant")
    fmu.instantiate()
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    t1 = time.perf_counter()
    fmu.doStep(0.0, 1e-3)
    print(t1 - t0, time.perf_counter() - t1, flush=True)
""")


def startup(fmu_path: Path):
    """[(instantiate+initialise s, first step s)] for a cold then a warm cache, fresh processes."""
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, SSMM_CACHE_DIR=cache)
        runs = []
        for _ in range(2):
            out = subprocess.run([sys.executable, "-c", STARTUP.format(path=str(fmu_path))], env=env,
                                 capture_output=True, text=True, check=True)
            runs.append(tuple(float(v) for v in out.stdout.split()[-2:]))
        return runs


#: thesis scenarios of the integrator study; (integrator, internal step s) candidates and reference
THESIS_SCENARIOS = ("straight", "straight_loaded", "turn", "turn_loaded", "circle")
CANDIDATES = (("rk4", 1e-3), ("rk4", 5e-4), ("euler", 1e-3), ("euler", 5e-4), ("euler", 2.5e-4))
REFERENCE = ("rk4", 1.25e-4)
STUDY_SIGNALS = ("base.position.x", "base.position.y", "base.yaw")


def _core_run(name, integrator, internal_step):
    """(outputs, wall s) of an FMU-free run of scenario ``name`` at a 1 ms communication step."""
    scenario = load_scenario(name)
    scenario.plant["integrator"], scenario.plant["internal_step"] = integrator, internal_step
    outputs, extra = core_run.run_core(scenario, 32, step=1e-3)
    return outputs, extra["wall_time"]


def integrator_study(names=THESIS_SCENARIOS, candidates=CANDIDATES):
    """Print, per scenario and candidate, max |Δ| of x, y, yaw from the reference and the cost."""
    evaluations = {"rk4": 4, "euler": 1}
    print(f"Integrator accuracy: max |difference| from {REFERENCE[0]} at h = {REFERENCE[1] * 1e3:g} ms "
          "(FMU-free runs, 1 ms communication step, 32 contact points per wheel)")
    print(f"{'scenario':<16} {'integrator':<10} {'h (ms)':>7} {'x (m)':>10} {'y (m)':>10} {'yaw (rad)':>10} "
          f"{'deriv./s':>9} {'wall (s)':>9}")
    for name in names:
        reference, _ = _core_run(name, *REFERENCE)
        for integrator, h in candidates:
            outputs, wall = _core_run(name, integrator, h)
            errors = [np.abs(outputs[s] - reference[s]).max() for s in STUDY_SIGNALS]
            print(f"{name:<16} {integrator:<10} {h * 1e3:>7g} {errors[0]:>10.2e} {errors[1]:>10.2e} "
                  f"{errors[2]:>10.2e} {evaluations[integrator] / h:>9.0f} {wall:>9.2f}", flush=True)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="straight")
    p.add_argument("--fmus", default=str(experiment.DEFAULT_FMU_DIR))
    p.add_argument("--step", type=float, default=1e-3, help="communication step in s (default 1 ms)")
    p.add_argument("--repeat", type=int, default=3,
                   help="runs of each, interleaved; the best wall time of each is reported (default 3)")
    p.add_argument("--no-startup", action="store_true", help="skip the start-up measurement")
    p.add_argument("--integrators", nargs="*", metavar="SCENARIO",
                   help="only the integrator accuracy study (FMU-free), on these scenarios "
                        f"(default: {' '.join(THESIS_SCENARIOS)})")
    args = p.parse_args(argv)
    if args.integrators is not None:
        integrator_study(args.integrators or THESIS_SCENARIOS)
        return
    scenario = load_scenario(args.scenario)
    scenario.step = args.step
    from .cli import _ensure_fmus

    _ensure_fmus(Path(args.fmus))  # as 'ssmm run': build the FMUs that are missing
    print(f"{scenario.name}: {scenario.duration:g} s simulated, 32 contact points per wheel, "
          f"{args.step * 1e3:g} ms communication step, 1 ms internal step, best of {args.repeat}")
    for integrator in ("rk4", "euler"):
        scenario.plant["integrator"] = integrator
        fmi_walls, core_walls = [], []
        with tempfile.TemporaryDirectory() as tmp:
            experiment.run_scenario(scenario, tmp, args.fmus, 32, progress=False)  # warm-up (compile)
            for _ in range(max(1, args.repeat)):  # interleaved: both see the same machine load
                fmi_walls.append(experiment.run_scenario(scenario, tmp, args.fmus, 32, progress=False).wall_time)
                core_walls.append(core_run.run_core(scenario, 32, step=args.step)[1]["wall_time"])
        fmi_wall, core_wall = min(fmi_walls), min(core_walls)
        print(f"  {integrator:5s} three-FMU co-simulation: {fmi_wall:6.2f} s wall, "
              f"{scenario.duration / fmi_wall:5.1f}x real time")
        print(f"  {integrator:5s} ssmm_core alone:         {core_wall:6.2f} s wall, "
              f"{scenario.duration / core_wall:5.1f}x real time; FMI layer +{100 * (fmi_wall / core_wall - 1):.0f} %")
    if not args.no_startup:
        (cold, cold_step), (warm, warm_step) = startup(Path(args.fmus) / "SsmmDynamics.fmu")
        print(f"  dynamics FMU start-up, fresh process: cold cache {cold:.2f} s (+ first step {cold_step:.2f} s), "
              f"warm cache {warm:.2f} s (+ first step {warm_step:.3f} s)")


if __name__ == "__main__":
    main()
