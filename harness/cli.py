"""``ssmm``: build the FMUs, run the thesis's experiments, report, regress.

    ssmm build                       build/*.fmu from fmu_src/ (validated with fmpy)
    ssmm list                        the shipped scenarios
    ssmm run straight                co-simulate a scenario: results.csv, plots, report.html
    ssmm validate                    all thesis experiments + the validation report
    ssmm report RUN_DIR              (re)write the HTML report of a run or validation folder
    ssmm regress                     compare fresh runs with tests/reference (fmi-cross-check)
    ssmm sweep straight --set plant.contact.mu=0.6,0.8    a parameter grid on Dask
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .experiment import DEFAULT_FMU_DIR
from .scenario import ScenarioError, list_scenarios, load_scenario

DEFAULT_RESULTS = Path("results")


def _ensure_fmus(fmu_dir: Path, rebuild=False):
    from . import build
    from .system import FMU_FILES

    if rebuild or not all((fmu_dir / f).exists() for f in FMU_FILES.values()):
        print(f"building the FMUs into {fmu_dir} ...", file=sys.stderr)
        build.build_all(fmu_dir)


def cmd_build(args):
    from . import build

    for fmu in build.build_all(args.out):
        print(fmu)


def cmd_list(args):
    for name in list_scenarios():
        scenario = load_scenario(name)
        print(f"{name:18s} {scenario.duration:5.1f} s  {scenario.description}")


def cmd_run(args):
    from . import experiment

    scenario = load_scenario(args.scenario)
    out = Path(args.out) if args.out else DEFAULT_RESULTS / scenario.name
    fmu_dir = Path(args.fmus)
    _ensure_fmus(fmu_dir, args.rebuild)
    result = experiment.run_scenario(scenario, out, fmu_dir, args.contact_points, args.step)
    print(f"{scenario.name}: {scenario.duration:g} s simulated in {result.wall_time:.1f} s "
          f"({result.real_time_factor:.1f}x real time) -> {result.csv}")
    if not args.no_plots:
        from . import plots, report

        for png in plots.plot_run(out):
            print(png)
        print(report.report_single_run(out))


def cmd_validate(args):
    from . import validation

    out = Path(args.out)
    _ensure_fmus(Path(args.fmus), args.rebuild)
    print(validation.run_validation(out, Path(args.fmus)))


def cmd_report(args):
    from . import report

    run_dir = Path(args.run_dir)
    if not run_dir.is_dir():
        raise SystemExit(f"error: {run_dir} is not a folder")
    single = (run_dir / "results.csv").exists()
    print(report.report_single_run(run_dir) if single else report.write_report(run_dir))


def cmd_regress(args):
    from . import regress

    _ensure_fmus(Path(args.fmus), args.rebuild)
    if args.update:
        for path in regress.update_references(Path(args.fmus)):
            print(path)
        return
    failures = regress.check_all(Path(args.fmus), names=args.names or None)
    raise SystemExit(1 if failures else 0)


def cmd_sweep(args):
    from . import sweep

    parameters = {}
    for text in args.set:
        name, values = sweep.parse_set(text)
        if name in parameters:
            raise SystemExit(f"error: --set {name} given twice")
        parameters[name] = values
    scenario = load_scenario(args.scenario)
    out = Path(args.out) if args.out else DEFAULT_RESULTS / f"{scenario.name}_sweep"
    if not args.scheduler:
        _ensure_fmus(Path(args.fmus), args.rebuild)
    rows = sweep.sweep(args.scenario, parameters, out, Path(args.fmus), scheduler=args.scheduler,
                       n_workers=args.workers, duration=args.duration)
    failed = sum(1 for row in rows if row["error"])
    print(f"{len(rows)} points, {failed} failed -> {out / 'sweep.csv'}")
    if failed:
        raise SystemExit(1)


def parser():
    p = argparse.ArgumentParser(prog="ssmm", description="SSMM co-simulation: skid-steer mobile manipulator "
                                "FMUs (dynamics, drivetrain, arm PID) and the thesis's experiments.",
                                epilog="Start with: ssmm run straight   (builds the FMUs if needed)",
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    fmus = dict(default=str(DEFAULT_FMU_DIR), help="folder of the FMUs (default: the project's build/)")

    b = sub.add_parser("build", help="build the three FMUs from fmu_src/ and validate them")
    b.add_argument("--out", default=str(DEFAULT_FMU_DIR), help="output folder (default: build/)")
    b.set_defaults(func=cmd_build)

    sub.add_parser("list", help="list the shipped scenarios").set_defaults(func=cmd_list)

    r = sub.add_parser("run", help="co-simulate a scenario through the three FMUs",
                       description="Run SCENARIO (a shipped name, see 'ssmm list', or a .toml file) through the "
                       "three-FMU co-simulation; write results.csv, run.json, PNG plots and report.html.")
    r.add_argument("scenario", help="scenario name or .toml file")
    r.add_argument("--out", help="results folder (default: results/<scenario>)")
    r.add_argument("--contact-points", type=int, metavar="N", help="contact points per wheel (default 32)")
    r.add_argument("--step", type=float, metavar="S", help="communication step in s (default: the scenario's, 1 ms)")
    r.add_argument("--no-plots", action="store_true", help="write only the CSV and run.json")
    r.add_argument("--fmus", **fmus)
    r.add_argument("--rebuild", action="store_true", help="rebuild the FMUs first")
    r.set_defaults(func=cmd_run)

    v = sub.add_parser("validate", help="run all thesis experiments and write the validation report")
    v.add_argument("--out", default=str(DEFAULT_RESULTS / "validation"), help="folder for the runs and report")
    v.add_argument("--fmus", **fmus)
    v.add_argument("--rebuild", action="store_true", help="rebuild the FMUs first")
    v.set_defaults(func=cmd_validate)

    rp = sub.add_parser("report", help="write report.html for a run folder or a validation folder")
    rp.add_argument("run_dir", help="a folder written by 'ssmm run' or 'ssmm validate'")
    rp.set_defaults(func=cmd_report)

    g = sub.add_parser("regress", help="compare fresh FMU runs with the reference results in tests/reference")
    g.add_argument("names", nargs="*", help="scenarios to check (default: all references)")
    g.add_argument("--update", action="store_true", help="regenerate the reference results instead")
    g.add_argument("--fmus", **fmus)
    g.add_argument("--rebuild", action="store_true", help="rebuild the FMUs first")
    g.set_defaults(func=cmd_regress)

    sw = sub.add_parser("sweep", help="run a parameter grid of a scenario on Dask (sweep.csv of metrics)",
                        description="Run every combination of the --set values of SCENARIO, one three-FMU run "
                        "per point, on a local Dask cluster (or the scheduler at --scheduler); write "
                        "OUT/<index>/results.csv and OUT/sweep.csv (parameters, metrics, wall time, error).")
    sw.add_argument("scenario", help="scenario name or .toml file")
    sw.add_argument("--set", action="append", required=True, metavar="NAME=V1,V2,...",
                    help="a parameter and its values: component.variable (plant.contact.mu, pid.dead_time, "
                    "drivetrain.<var>) or load_mass; repeat for a grid")
    sw.add_argument("--out", help="results folder (default: results/<scenario>_sweep)")
    sw.add_argument("--scheduler", metavar="ADDRESS", help="a running Dask scheduler (default: a LocalCluster)")
    sw.add_argument("--workers", type=int, default=2, metavar="N", help="LocalCluster worker processes (default 2)")
    sw.add_argument("--duration", type=float, metavar="S", help="override the scenario's duration (s)")
    sw.add_argument("--fmus", **fmus)
    sw.add_argument("--rebuild", action="store_true", help="rebuild the FMUs first")
    sw.set_defaults(func=cmd_sweep)
    return p


def main(argv=None):
    args = parser().parse_args(argv)
    code = 0
    try:
        args.func(args)
    except ScenarioError as exc:
        print(f"error: {exc}", file=sys.stderr)
        code = 2
    except SystemExit as exc:
        if isinstance(exc.code, str):
            print(exc.code, file=sys.stderr)
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    except Exception as exc:  # noqa: BLE001 - a clear one-line error, not a traceback
        from .master import RunError
        if not isinstance(exc, (RunError, OSError, ValueError)):
            raise
        print(f"error: {exc}", file=sys.stderr)
        code = 1
    if "fmpy" in sys.modules:  # the FMUs ran in this process; every result file is closed by now
        from .master import exit_without_teardown
        exit_without_teardown(code)
    return code


if __name__ == "__main__":
    sys.exit(main())
