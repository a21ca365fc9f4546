"""``ssmm``: build the FMUs, run the thesis's experiments, report, regress.

    ssmm build                       build/*.fmu from fmu_src/ (validated with fmpy)
    ssmm build --machine NAME        the FMUs of another machine, into build/NAME/
    ssmm list                        the shipped scenarios
    ssmm machines                    the shipped machine files (name, wheels, arm joints, mass)
    ssmm machines FILE               check one machine file and print its facts (mass, wheels, loads)
    ssmm import-urdf F.urdf -o M.toml  a machine file from a URDF or xacro file
    ssmm run straight                co-simulate a scenario: results.csv, plots, report.html
    ssmm run straight --machine FILE the same on another machine (a shipped name or a TOML file)
    ssmm validate                    all thesis experiments + the validation report
    ssmm linearize straight --at 3   A, B, C, D at an operating point (.npz, .mat), the modes named
    ssmm calibrate | bench | bench-start | bench-core   the studies (each with its own --help)
    ssmm report RUN_DIR              (re)write the HTML report of a run or validation folder
    ssmm plot RUN_DIR.. VARIABLE..   overlay chosen columns of runs, with their units (--format png|svg|pdf)
    ssmm animate RUN_DIR             watch a run: a 3-D page (three.js), or --format mp4|gif
    ssmm regress                     compare fresh runs with tests/reference (fmi-cross-check)
    ssmm regress --references DIR    the same for a suite of your own (--update records it)
    ssmm regress-fmu F.fmu --references DIR   one FMU (any vendor's) against its reference
    ssmm sweep straight --set plant.contact.mu=0.6,0.8    a parameter grid on Dask
    ssmm export-ssp straight         a self-contained SSP archive of a scenario (libcosim, Ecos)
    ssmm ecos-path                   the path of a runnable copy of the ecospy wheel's ecos executable
"""
from __future__ import annotations

import signal
import sys


def _interrupted_while_loading(signum, frame):
    """Ctrl-C while the modules below load (numpy, numba, the core: a second or more): one line,
    exit 130 (also if a module's import swallows the SystemExit in a bare ``except``: see below)."""
    global _LOADING
    if _LOADING == "interrupted":
        return
    _LOADING = "interrupted"
    print("interrupted", file=sys.stderr)
    raise SystemExit(130)


_LOADING = signal.getsignal(signal.SIGINT) is signal.default_int_handler  # not ignored, not a host's own
if _LOADING:
    try:
        signal.signal(signal.SIGINT, _interrupted_while_loading)
    except ValueError:  # imported in another thread than the main one
        _LOADING = False

import argparse  # noqa: E402 - after the handler: these imports are the start-up Ctrl-C may interrupt
import contextlib  # noqa: E402
import importlib  # noqa: E402
import importlib.metadata  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import re  # noqa: E402
from pathlib import Path  # noqa: E402

from harness.cosim.experiment import DEFAULT_FMU_DIR  # noqa: E402
from harness.scenarios import ScenarioError, check_scenario, list_scenarios, load_scenario, set_value  # noqa: E402

if _LOADING:
    signal.signal(signal.SIGINT, signal.default_int_handler)
if _LOADING == "interrupted":
    raise SystemExit(130)

DEFAULT_RESULTS = Path("results")


def _machine(args):
    """The machine of ``--machine`` (a shipped name or a TOML file; None: the default), checked:
    ScenarioError (exit 2) naming the flag or the file and line."""
    from ssmm_core.parsers import machine as machines

    try:
        return machines.load(getattr(args, "machine", None))
    except machines.MachineError as exc:
        raise ScenarioError(f"--machine: {exc}") from None


def _fmu_dir(args, machine=None) -> Path:
    """``--fmus``, else the FMU folder of the machine (build/ for the default, build/<name>/)."""
    from harness.fmu import build

    if getattr(args, "fmus", None):
        return Path(args.fmus)
    return build.fmi_dir(build.default_fmu_dir(machine), getattr(args, "fmi", 2))


def _ensure_fmus(fmu_dir, rebuild=False, machine=None, fmi=2):
    from harness.cosim.experiment import ensure_fmus

    ensure_fmus(fmu_dir, rebuild, machine, fmi)


def cmd_build(args):
    from harness.fmu import build

    machine = _machine(args)
    out = args.out or _fmu_dir(args, machine)
    try:
        for fmu in build.build_all(out, args.names, validate=not args.no_validate, portable=args.portable,
                                   machine=machine, fmi=args.fmi):
            print(fmu)
    except build.BuildError as exc:
        raise SystemExit(f"error: {exc}") from None


def cmd_machines(args):
    from ssmm_core.parsers import machine as machines

    if getattr(args, "file", None):  # one machine file: checked, its facts (ssmm_core.tools.facts)
        from ssmm_core.tools import facts

        machine = _machine(argparse.Namespace(machine=args.file))
        for label, text in facts.facts(machine, loads=not args.no_loads):
            print(f"{label + ':':20s} {text}")
        return
    print(f"{'name':18s} {'wheels':>6s} {'per side':>8s} {'arm joints':>10s} {'mass (kg)':>10s}  description")
    for key in machines.shipped():
        try:
            info = machines.load(key).summary()
        except machines.MachineError as exc:
            print(f"{key:18s} error: {exc}")
            continue
        right, left = info["per_side"]
        print(f"{key:18s} {info['wheels']:6d} {f'{right}+{left}':>8s} {info['arm_joints']:10d} "
              f"{info['mass']:10.1f}  {info['name']}")


def cmd_import_urdf(args):
    from ssmm_core.parsers import machine as machines, urdf

    try:
        xacro_args = dict(a.split("=", 1) for a in args.xacro_arg)
        options = [("--arm", args.arm), ("--template", args.template), ("--name", args.name and repr(args.name)),
                   ("--base-com", args.base_com and " ".join(f"{v:g}" for v in args.base_com)),
                   ("--commit", args.commit)] + [("--xacro-arg", f"{k}={Path(v).name}") for k, v in xacro_args.items()]
        command = " ".join(["ssmm import-urdf", Path(args.file).name, *(f"{k} {v}" for k, v in options if v),
                            "-o", Path(args.out).name])  # file names only: no paths of this machine
        urdf.import_urdf(args.file, args.out, arm=args.arm, template=args.template, name=args.name,
                         base_com=args.base_com, cite=args.cite, commit=args.commit, xacro_args=xacro_args,
                         command=command)
    except (urdf.UrdfError, machines.MachineError, OSError, ValueError) as exc:
        raise ScenarioError(f"import-urdf: {exc}") from None
    print(args.out)


def cmd_stability(args):
    """The stability table and polar diagram of a machine (harness.results.stability)."""
    from harness.results import stability

    machine = _machine(args)
    if args.load < 0:
        raise ScenarioError(f"--load must be non-negative, got {args.load:g} kg")
    step = args.heading_step
    if not 0 < step <= 360:
        raise ScenarioError(f"--heading-step must be in (0, 360] deg, got {step:g}")
    text, table, figure = stability.write(machine.ref, args.load, args.out,
                                          [k * step for k in range(int(math.ceil(360.0 / step - 1e-9)))])
    print(text)
    print(f"wrote {table} and {figure}")


def cmd_list(args):
    for name in list_scenarios():
        scenario = load_scenario(name)
        print(f"{name:18s} {scenario.duration:5.1f} s  {scenario.description}")


def _version():
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("ssmm")
    except PackageNotFoundError:
        return "unknown (not installed)"


def cmd_run(args):
    from harness.cosim import experiment, folder
    from harness.cosim.master import Interrupted, interrupts_deferred, mark_interrupted

    with interrupts_deferred():  # the checks load numba's compiled code (the machine's Model)
        scenario, machine = _checked_run_scenario(args, experiment)
    out = Path(args.out) if args.out else folder.default_folder(DEFAULT_RESULTS, scenario.name, machine)
    fmu_dir = _fmu_dir(args, machine)
    with folder.claim(out, args.force):  # a busy folder or an earlier run: refused before the FMUs are built
        _ensure_fmus(fmu_dir, args.rebuild, machine, args.fmi)
        try:
            _run_and_draw(args, experiment, scenario, out, fmu_dir, machine)
            _raise_if_signal_seen()
        except KeyboardInterrupt as exc:  # after the co-simulation: run.json agrees with exit 130
            if isinstance(exc, Interrupted) or not mark_interrupted(out, "figures and report"):
                raise
            raise type(exc)(f"{out}: results.csv is complete, its figures and report are not; run.json "
                            "marked interrupted") from None  # the same type: SIGTERM's exit status


def _checked_run_scenario(args, experiment):
    """(scenario, machine) of ``ssmm run``, checked before a folder is made or an FMU built."""
    machine = _machine(args)
    scenario = experiment.with_configuration(load_scenario(args.scenario, machine), args.configuration, machine)
    if args.step is not None:
        set_value(scenario, "step", args.step, f"--step {args.step}")
    if args.contact_points is not None:
        set_value(scenario, "plant.contact_points_per_wheel", args.contact_points,
                  f"--contact-points {args.contact_points}")
    check_scenario(scenario)
    return scenario, machine


def _run_and_draw(args, experiment, scenario, out, fmu_dir, machine):
    """The run of ``ssmm run`` into its held folder, its summary, figures and report."""
    result = experiment.run_scenario(scenario, out, fmu_dir, invocation={
        "configuration": args.configuration, "step": args.step, "contact_points": args.contact_points},
        machine=machine, force=args.force)
    setup = json.loads((out / "run.json").read_text(encoding="utf-8")).get("setup_time") or 0.0
    print(f"{scenario.name}: {scenario.duration:g} s simulated in {result.wall_time:.2f} s "
          f"({result.real_time_factor:.1f}x real time, after {setup:.1f} s of set-up) -> {result.csv}")
    from harness.results import plots

    from harness.results import report

    loaded = plots.load_run(out)
    for line in report.summary_lines(loaded):
        print(line)
    touched = plots.body_contact_text(loaded)
    if touched:
        print(f"note: {touched}")
    if not args.no_plots:
        figures = plots.plot_run(out)
        for png in figures:
            print(png)
        print(report.report_single_run(out, images=figures))  # drawn once


def cmd_linearize(args):
    """The linear models of a scenario at an operating point and the eigen tables
    (harness.studies.linearize)."""
    from harness.cosim import experiment, folder
    from harness.scenarios.schema import to_si
    from harness.studies import linearize

    scenario, machine = _checked_run_scenario(args, experiment)
    try:
        at = None if args.at is None else to_si(args.at, "s", "--at")
    except ValueError as exc:
        raise ScenarioError(str(exc)) from None
    if at is not None and not 0.0 <= at <= scenario.duration:
        raise ScenarioError(f"--at {at:g} s is outside the scenario's 0 .. {scenario.duration:g} s")
    out = Path(args.out) if args.out else folder.default_folder(DEFAULT_RESULTS, scenario.name, machine)
    _, _, (plant_table, closed_table), files = linearize.linearize(scenario, at, out, args.machine)
    print(f"{plant_table}\n\n{closed_table}")
    for path in files:
        print(path)


def cmd_rerun(args):
    from harness.studies import rerun

    same, differences, out = rerun.rerun(Path(args.run_dir), args.out, None if args.fmus is None else Path(args.fmus),
                                         force=args.force)
    print(rerun.summary(same, differences, out))
    raise SystemExit(0 if same else 1)


def cmd_validate(args):
    from harness.studies import validation

    from harness.cosim import folder

    out = Path(args.out)
    with folder.claim(out, args.force, depth=2):  # its runs in out/<run>, out/<configuration>/<run>
        _ensure_fmus(Path(args.fmus), args.rebuild)
        configurations = args.configuration or list(validation.experiment.configurations())
        print(validation.run_validation(out, Path(args.fmus), configurations=configurations))


def cmd_report(args):
    from harness.results import report

    run_dir = Path(args.run_dir)
    if not run_dir.is_dir():
        raise ScenarioError(f"{run_dir}: no such folder (give a folder written by 'ssmm run' or 'ssmm validate')")
    single = (run_dir / "results.csv").exists()
    also = {"figure_formats": args.figure_format} if args.figure_format else {}  # SVG/PDF beside the PNGs
    print(report.report_single_run(run_dir, **also) if single else report.write_report(run_dir, **also))


def cmd_plot(args):
    from harness.results import plot_cli

    run_dirs, variables = plot_cli.split_arguments(args.items)
    fmu_dir = Path(args.fmus) if args.fmus else DEFAULT_FMU_DIR  # units of runs without run.json's column table
    if not variables:  # the columns one can plot, with their units
        print(plot_cli.list_columns(plot_cli.load(run_dirs[0], fmu_dir)))
        return
    print(plot_cli.plot(run_dirs, variables, args.out, args.format, fmu_dir))


def cmd_animate(args):
    from harness.results import animate

    run_dir = Path(args.run_dir)
    path = animate.animate(run_dir, args.format, fps=args.fps, size=args.size, speed=args.speed, out=args.out,
                           arrows=args.arrows)
    print(path)
    if (run_dir / "report.html").exists():  # the report embeds the poster frame and links the animation
        from harness.results import report
        print(report.report_single_run(run_dir))


def cmd_regress(args):
    from harness.cosim.master import RunError
    from harness.studies import regress

    refs = Path(args.references) if args.references else regress.REFERENCE_DIR
    suite = regress.load_suite(refs)
    machine = _machine(argparse.Namespace(machine=args.machine or suite.machine))
    sources = regress.scenario_sources(args.names, refs, recording=args.update)  # exit 2 before any build
    fmu_dir = _fmu_dir(args, machine)
    _ensure_fmus(fmu_dir, args.rebuild, machine)
    try:
        if args.update:
            for path in regress.update_references(fmu_dir, args.names or list(sources), refs, machine):
                print(path)
            return
        checks = regress.check_suite(fmu_dir, args.names or None, refs, machine)
    except (RunError, OSError, ValueError) as exc:  # could not run: exit 2, not a failed check
        raise ScenarioError(str(exc).splitlines()[0]) from None
    _regress_outputs(args, checks, "regress")


def _regress_outputs(args, checks, suite):
    """--junit and --report of a regression check, then exit 1 if a signal left its band."""
    from harness.results import regress_report

    if args.junit:
        print(regress_report.write_junit(checks, args.junit, suite))
    if args.report:
        print(regress_report.write_html(checks, args.report, f"ssmm {suite}: regression check"))
    raise SystemExit(1 if any(not c.passed for c in checks) else 0)


def cmd_regress_fmu(args):
    from harness.studies import regress, regress_fmu

    values = regress_fmu.parse_set(args.set)
    try:
        if args.update:
            for path in regress_fmu.update(args.fmu, args.references, values, args.stop, args.step):
                print(path)
            return
        checks = regress_fmu.check(args.fmu, args.references, values)
    except (OSError, ValueError) as exc:  # an unreadable _in.csv or _ref.csv: could not run, exit 2
        raise ScenarioError(str(exc).splitlines()[0]) from None
    regress.print_checks(Path(args.fmu).stem, checks)
    _regress_outputs(args, checks, "regress-fmu")


def cmd_sweep(args):
    from harness.studies import sweep

    parameters = {}
    for text in args.set:
        name, values = sweep.parse_set(text)
        if name in parameters:
            raise ScenarioError(f"--set {name}: given twice (give every value in one --set {name}=V1,V2,...)")
        parameters[name] = values
    if args.workers < 1:
        raise ScenarioError(f"--workers {args.workers}: must be at least 1")
    # every point checked before the FMUs are built or a Dask cluster starts
    points = sweep.check_grid(args.scenario, parameters, args.duration)
    machine = _machine(args)
    from harness.cosim import folder

    out = args.out or str(folder.default_folder(DEFAULT_RESULTS, points[0].name, machine)) + "_sweep"
    fmu_dir = _fmu_dir(args, machine)
    with folder.locked(out) if "://" not in out else contextlib.nullcontext():  # one sweep at a time
        _ensure_fmus(fmu_dir, args.rebuild, machine)  # the client sends them to the workers
        rows = sweep.sweep(args.scenario, parameters, out, fmu_dir, scheduler=args.scheduler,
                           n_workers=args.workers, duration=args.duration, clean=args.clean,
                           machine=None if args.machine is None else machine.ref)
    failed = sum(1 for row in rows if row["error"])
    print(f"{len(rows)} points, {failed} failed -> {sweep.join(out, 'sweep.csv')}")
    if failed:
        raise SystemExit(1)


def cmd_export_ssp(args):
    from harness.cosim import ssp

    machine = _machine(args)
    scenario = load_scenario(args.scenario, machine)
    if args.contact_points is not None:
        set_value(scenario, "plant.contact_points_per_wheel", args.contact_points,
                  f"--contact-points {args.contact_points}")
    if args.step is not None:
        set_value(scenario, "step", args.step, f"--step {args.step}")
    check_scenario(scenario)
    fmu_dir = _fmu_dir(args, machine)
    _ensure_fmus(fmu_dir, args.rebuild, machine, args.fmi)
    out = Path(args.out) if args.out else fmu_dir / f"{scenario.name}.ssp"
    print(ssp.export_scenario_ssp(scenario, fmu_dir, out, machine=machine))


def ecos_path() -> Path:
    """A runnable copy of the ``ecos`` executable of the ecospy wheel, which ships it without its
    executable bit: copied into the per-user cache (``<cache>/ecos/<ecospy version>/ecos``) and made
    executable; copied again when the wheel's file differs."""
    import shutil
    import stat

    from harness.fmu.build import _cache_root

    try:
        import ecospy
    except ImportError:
        raise SystemExit("error: ecospy is not installed (pip install ecospy)") from None
    binary = Path(ecospy.__file__).resolve().parent / "binaries" / "ecos"
    if not binary.is_file():
        raise SystemExit(f"error: the ecospy package has no ecos executable ({binary.name} missing)")
    try:
        version = importlib.metadata.version("ecospy")
    except importlib.metadata.PackageNotFoundError:
        version = "unknown"
    exe = _cache_root() / "ecos" / version / "ecos"
    if not exe.is_file() or exe.read_bytes() != binary.read_bytes():
        exe.parent.mkdir(parents=True, exist_ok=True)
        tmp = exe.with_name(f"ecos.{id(exe)}.tmp")
        shutil.copyfile(binary, tmp)
        tmp.replace(exe)
    exe.chmod(exe.stat().st_mode | stat.S_IXUSR | stat.S_IXGRP | stat.S_IXOTH)
    return exe


def cmd_ecos_path(args):
    print(ecos_path())


def parser():
    p = argparse.ArgumentParser(prog="ssmm", description="SSMM co-simulation: skid-steer mobile manipulator "
                                "FMUs (dynamics, drivetrain, arm PID) and the thesis's experiments.",
                                epilog="Start with: ssmm run straight   (builds the FMUs if needed). Exit status: "
                                "0 done, 1 a run failed, 2 bad input, 3 a run diverged (run.json: reason, last "
                                "good state), 130 interrupted (Ctrl-C).",
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    fmus = dict(default=str(DEFAULT_FMU_DIR), help="folder of the FMUs, (re)built there when missing or out of "
                f"date (default: {DEFAULT_FMU_DIR})")
    machine_fmus = dict(default=None, help="folder of the FMUs, (re)built there when missing or out of "
                        f"date (default: {DEFAULT_FMU_DIR}, or its subfolder named after --machine)")
    fmi = dict(type=int, choices=(2, 3), default=2, help="FMI version of the FMUs: 2 (default) or 3 (FMI 3.0 "
               "co-simulation, in the fmi3/ subfolder of the default FMU folder)")
    machine = dict(metavar="NAME|FILE", help="the machine: a shipped machine file's name (see 'ssmm machines') "
                   "or a machine TOML file (default: cat262c)")

    b = sub.add_parser("build", help="build the FMUs from fmu_src/ and validate them",
                       description="Build the plant, drivetrain, arm-PID and scenario-signal FMUs from fmu_src/ (pythonfmu, "
                       "with ssmm_core bundled) into OUT and validate each with fmpy.")
    b.add_argument("--out", help=f"output folder (default: {DEFAULT_FMU_DIR}, or its subfolder named after --machine)")
    b.add_argument("--machine", **machine)
    b.add_argument("--no-validate", action="store_true", help="skip fmpy validation")
    b.add_argument("--portable", action="store_true",
                   help="also ship the kernels compiled for a generic x86-64 CPU, which a machine with another "
                        "CPU loads instead of compiling at its first instantiation (doubles the build's compile time)")
    b.add_argument("--fmi", **fmi)
    b.add_argument("names", nargs="*", help="FMUs to build, e.g. dynamics (default: every fmu_src/ssmm_*.py)")
    b.set_defaults(func=cmd_build)

    sub.add_parser("list", help="list the shipped scenarios",
                   description="List the shipped scenarios (name, duration, description); any of them, or a "
                   ".toml file of your own, is a SCENARIO for 'ssmm run' and 'ssmm sweep'.").set_defaults(func=cmd_list)

    st = sub.add_parser("stability", help="a machine's limits on slopes at every heading: table and polar diagram",
                        description="At each heading (where the slope rises, seen from the machine: 0 facing "
                        "uphill, 90 rising to its left), the slope at which the first wheel unloads, tips and "
                        "slides, with the compliant tyres (the equilibrium continued over the slope angle) and "
                        "the rigid-geometry tipping limit; writes stability.csv and stability.png.")
    st.add_argument("--machine", **machine)
    st.add_argument("--load", type=float, default=0.0, metavar="KG", help="load in the bucket (kg; default 0)")
    st.add_argument("--heading-step", type=float, default=15.0, metavar="DEG", help="heading step (deg; default 15)")
    st.add_argument("--out", default=".", metavar="DIR",
                    help="folder of stability.csv and stability.png (default .)")
    st.set_defaults(func=cmd_stability)

    sub.add_parser("machines", help="list the shipped machine files",
                   description="List the shipped machine files of ssmm_core/data (name, wheels, wheels per "
                   "side, arm joints, mass, description); any of them, or a machine TOML file of your own "
                   "(docs/machines.md), is a --machine for 'ssmm run', 'ssmm build' and 'ssmm export-ssp'."
                   )
    mach = sub.choices["machines"]
    mach.add_argument("file", nargs="?", metavar="NAME|FILE", help="one machine (a shipped name or a machine TOML "
                      "file): check it and print its facts (masses, centre of mass, inertia, wheels, arm, static "
                      "wheel loads) without running anything")
    mach.add_argument("--no-loads", action="store_true", help="skip the static wheel loads (the equilibrium solve)")
    mach.set_defaults(func=cmd_machines)

    iu = sub.add_parser("import-urdf", help="write a machine file from a URDF or xacro file",
                        description="Read a URDF (a .xacro is expanded without ROS) and write a machine file: the "
                        "root link with the links fixed to it as the base, the wheels, the arm; the tables a URDF "
                        "cannot give scaled from --template (docs/machines.md, 'A machine from a URDF').")
    iu.add_argument("file", help="the .urdf or .xacro file")
    iu.add_argument("-o", "--out", required=True, help="the machine TOML file to write")
    iu.add_argument("--arm", metavar="JOINT|MACHINE", help="the URDF joint the arm's chain starts at (when there are "
                    "several), or, for a URDF without an arm, a machine (shipped name or TOML file) whose [arm], arm "
                    "angles and [arm_pid] are appended")
    iu.add_argument("--template", default="cat262c", metavar="MACHINE", help="the machine [contact], [drivetrain], "
                    "[arm_pid] and the frictions are scaled from (default: cat262c)")
    iu.add_argument("--name", help="the machine's name (default: the URDF robot's)")
    iu.add_argument("--base-com", nargs=3, type=float, metavar=("X", "Y", "Z"),
                    help="replace the base's merged centre of mass (m, in the root link's frame): a correction of "
                    "the source, written as such in the file")
    iu.add_argument("--cite", help="the source's citation for the file's header (repository, files)")
    iu.add_argument("--commit", help="the source's git commit (default: found when the file is in a git work tree)")
    iu.add_argument("--xacro-arg", action="append", default=[], metavar="NAME=VALUE", help="a xacro argument")
    iu.set_defaults(func=cmd_import_urdf)

    r = sub.add_parser("run", help="co-simulate a scenario through the three FMUs",
                       description="Run SCENARIO (a shipped name, see 'ssmm list', or a .toml file) through the "
                       "three-FMU co-simulation; write results.csv, run.json, PNG plots and report.html.")
    r.add_argument("scenario", help="scenario name or .toml file")
    r.add_argument("--out", help="results folder (default: results/<scenario>, results/<scenario>-<machine> "
                   "for another machine than cat262c)")
    r.add_argument("--contact-points", metavar="N", help="contact points per wheel rim (default: the machine file's, 32 for cat262c; at least 8 "
                   "for the Cat 262C: fewer make a polygon the machine rocks on)")
    r.add_argument("--step", metavar="S", help="communication step, s or with a unit ('0.5 ms') "
                   "(default: the scenario's, 1 ms)")
    r.add_argument("--configuration", default="default", metavar="NAME",
                   help="a named configuration of the parameter file: default (symmetric contact, hydrostatic "
                   "drive) or thesis-script (the appendix script's contact layout and the thesis's torque model)")
    r.add_argument("--no-plots", action="store_true", help="write only the CSV and run.json")
    r.add_argument("--machine", **machine)
    r.add_argument("--fmus", **machine_fmus)
    r.add_argument("--fmi", **fmi)
    r.add_argument("--rebuild", action="store_true", help="rebuild the FMUs first")
    r.add_argument("--force", action="store_true", help="replace an earlier run in the folder (its files, "
                   "figures and report included); without it such a folder is refused")
    r.set_defaults(func=cmd_run)

    ln = sub.add_parser("linearize", help="A, B, C, D of the plant and the closed loop at an operating point; the "
                        "modes named", description="Linearize a scenario's machine at --at TIME (default: the static "
                        "equilibrium at its start): the plant's A, B, C, D (inputs: wheel and arm torques, terrain; "
                        "outputs: the plant's) and the closed loop with the drivetrain and the arm PID, written to "
                        ".npz and MATLAB .mat with named rows and columns, and the table of the eigenvalues with "
                        "frequency, damping ratio and the mode's name (docs/linear-models.md).")
    ln.add_argument("scenario", help="a shipped scenario (ssmm list) or a scenario .toml file")
    ln.add_argument("--at", metavar="TIME", help="time into the scenario, s or with a unit ('2.5 s'; default: the "
                    "static equilibrium at the start)")
    ln.add_argument("--out", metavar="DIR", help="folder of linear_SCENARIO[_tTIME].npz and .mat (default: "
                    "results/SCENARIO)")
    ln.add_argument("--machine", **machine)
    ln.add_argument("--configuration", default="default", help="a named configuration of the machine file")
    ln.add_argument("--contact-points", metavar="N", help="contact points per wheel rim (default: the machine file's)")
    ln.add_argument("--step", metavar="S", help="communication step, s or with a unit (default: the scenario's)")
    ln.set_defaults(func=cmd_linearize)

    rr = sub.add_parser("rerun", help="run a run folder again from its run.json and scenario.toml; say if it reproduced",
                        description="Run RUN_DIR (a folder written by 'ssmm run') again from its run.json and "
                        "scenario.toml alone, with this installation's FMUs, and report whether results.csv is "
                        "bit-identical and which provenance entries (versions, digests, parameters) differ. Exit "
                        "status 0 reproduced, 1 not.")
    rr.add_argument("run_dir", metavar="RUN_DIR")
    rr.add_argument("--out", help="folder of the new run (default: RUN_DIR-rerun)")
    rr.add_argument("--fmus", default=None, help="folder of the FMUs, (re)built there when missing or out of date "
                    f"(default: {DEFAULT_FMU_DIR}, or its subfolder named after the run's machine)")
    rr.add_argument("--force", action="store_true", help="replace an earlier run in the --out folder")
    rr.set_defaults(func=cmd_rerun)

    v = sub.add_parser("validate", help="run all thesis experiments and write the validation report",
                       description="Run the thesis's experiments (straight with 32, 64 and 128 contact points per "
                       "wheel, turns, loaded runs, circle) into OUT/<run> and write OUT/report.html comparing "
                       "them with the thesis's chapter-4 numbers; each other named configuration (thesis-script) "
                       "into OUT/<configuration>/<run>, side by side in the report.")
    v.add_argument("--out", default=str(DEFAULT_RESULTS / "validation"), help="folder for the runs and report")
    v.add_argument("--configuration", action="append", metavar="NAME",
                   help="run only this configuration (repeatable; default: all of them)")
    v.add_argument("--fmus", **fmus)
    v.add_argument("--rebuild", action="store_true", help="rebuild the FMUs first")
    v.add_argument("--force", action="store_true", help="replace an earlier validation in the folder")
    v.set_defaults(func=cmd_validate)

    rp = sub.add_parser("report", help="write report.html for a run folder or a validation folder",
                        description="(Re)write report.html of RUN_DIR: one run (a folder with results.csv) or a "
                        "folder of runs such as 'ssmm validate' writes.")
    rp.add_argument("run_dir", help="a folder written by 'ssmm run' or 'ssmm validate'")
    rp.add_argument("--figure-format", action="append", choices=("svg", "pdf"), metavar="svg|pdf",
                    help="write every figure also in this format, beside its PNG (repeatable)")
    rp.set_defaults(func=cmd_report)

    pl = sub.add_parser("plot", help="plot chosen variables of one or more runs, with their units",
                        usage="ssmm plot [-h] RUN_DIR [RUN_DIR ...] [VARIABLE ...] [--out FILE] "
                        "[--format png|svg|pdf] [--fmus DIR]",
                        description="Overlay VARIABLEs (results.csv column names; '*' for any text, as in "
                        "'plant.wheel[*].normal_force') of the runs in RUN_DIRs: one axis per variable against "
                        "time, its unit on the axis (from run.json's column table), a line per run named by its "
                        "folder. Without VARIABLEs: list the columns of the first run with their units.")
    pl.add_argument("items", nargs="+", metavar="RUN_DIR|VARIABLE", help="run folders, then variables")
    pl.add_argument("--out", metavar="FILE", help="output file (default: plot.<format> in the current folder)")
    pl.add_argument("--format", choices=("png", "svg", "pdf"), help="default: the suffix of --out, else png")
    pl.add_argument("--fmus", metavar="DIR", help="FMU folder whose model descriptions give the units of a run "
                    "written before run.json had its column table (default: build/)")
    pl.set_defaults(func=cmd_plot)

    a = sub.add_parser("animate", help="watch a run: a 3-D interactive page, or an mp4 / gif video",
                       description="Draw the run in RUN_DIR in 3-D: the machine (base, wheels with a spoke, arm, "
                       "bucket), the terrain, the contact points in contact coloured by their normal force, a "
                       "camera that follows the base, and time, speed, yaw rate and arm angle. html: one "
                       "self-contained page (three.js inline; play/pause, time slider, speed, orbit camera); "
                       "mp4 and gif: a video rendered headless (matplotlib; mp4 needs ffmpeg). Writes "
                       "RUN_DIR/animation.<format> and animation_poster.png, and refreshes report.html.")
    a.add_argument("run_dir", help="a folder written by 'ssmm run'")
    a.add_argument("--format", default="html", choices=("html", "mp4", "gif"), help="default html")
    a.add_argument("--fps", type=float, metavar="N", help="frames per second (default: mp4 25, gif 12; html: "
                   "50 recorded states per simulated second)")
    a.add_argument("--size", metavar="WxH", help="video frame size in pixels (default: mp4 960x540, gif 640x360)")
    a.add_argument("--speed", type=float, default=1.0, metavar="X",
                   help="playback speed: simulated seconds per second (default 1)")
    a.add_argument("--arrows", action="store_true", help="draw the contact normal forces as arrows (video)")
    a.add_argument("--out", metavar="FILE", help="output file (default: RUN_DIR/animation.<format>)")
    a.set_defaults(func=cmd_animate)

    g = sub.add_parser("regress", help="compare fresh FMU runs with a reference suite (default: tests/reference)",
                       description="Run each scenario of a reference suite (DIR/<scenario>/, fmi-cross-check "
                       "layout; docs/regression.md) on the machine and check every recorded signal against a "
                       "band around its reference. --update records the references instead. Exit 0: every "
                       "signal within its band; 1: one left it; 2: could not run (bad input, a missing "
                       "reference).")
    g.add_argument("names", nargs="*", metavar="SCENARIO", help="scenarios: a reference's name, a shipped "
                   "scenario or a scenario file (default: every reference of the suite)")
    g.add_argument("--references", metavar="DIR", help="the reference suite (default: the project's own, "
                   "tests/reference)")
    g.add_argument("--update", action="store_true", help="record the references instead of checking them")
    g.add_argument("--machine", **machine)
    g.add_argument("--junit", metavar="FILE", help="write JUnit XML: a test case per scenario and signal")
    g.add_argument("--report", metavar="DIR", help="write DIR/index.html: the band and the run of every signal "
                   "that left its band, and a table of all signals")
    g.add_argument("--fmus", **machine_fmus)
    g.add_argument("--rebuild", action="store_true", help="rebuild the FMUs first")
    g.set_defaults(func=cmd_regress)

    gf = sub.add_parser("regress-fmu", help="check one FMU (FMI 2.0 co-simulation, any vendor's) against a reference",
                        description="Run FMU in fmpy with DIR/<model>_in.csv and the time grid of "
                        "DIR/<model>_ref.opt (<model>: the FMU file's name without .fmu) and check every signal "
                        "of DIR/<model>_ref.csv against a band around it, as 'ssmm regress' does; --update "
                        "records _ref.csv and _ref.opt from the FMU's run instead. Exit 0, 1, 2 as 'ssmm regress'.")
    gf.add_argument("fmu", metavar="FMU", help="the FMU file")
    gf.add_argument("--references", metavar="DIR", required=True, help="the folder of the cross-check files")
    gf.add_argument("--update", action="store_true", help="record _ref.csv and _ref.opt from this run")
    gf.add_argument("--set", action="append", metavar="NAME=VALUE",
                    help="a start value of an FMU variable (a parameter), repeatable; over DIR/regress.toml's")
    gf.add_argument("--stop", type=float, metavar="S", help="--update without a _ref.opt: stop time (default: "
                    "the last time of _in.csv)")
    gf.add_argument("--step", type=float, metavar="S", help="--update without a _ref.opt: communication step "
                    "(default 1 ms)")
    gf.add_argument("--junit", metavar="FILE", help="write JUnit XML: a test case per signal")
    gf.add_argument("--report", metavar="DIR", help="write DIR/index.html (band and run of every failing signal)")
    gf.set_defaults(func=cmd_regress_fmu)

    e = sub.add_parser("export-ssp", help="write a self-contained SSP archive of a scenario",
                       description="Write SCENARIO as one SSP 1.0 archive: the plant, drivetrain, arm-PID and "
                       "scenario-signal FMUs, their parameter values (parameter set 'default') and the terrain, "
                       "with no input left at the system boundary, so that it runs unchanged in SSP tools "
                       "(OSP libcosim, Ecos: '--parameterSet default').")
    e.add_argument("scenario", help="scenario name or .toml file")
    e.add_argument("--out", metavar="FILE", help="archive to write (default: <fmus>/<scenario>.ssp)")
    e.add_argument("--contact-points", metavar="N", help="contact points per wheel rim (default: the machine file's, 32 for cat262c)")
    e.add_argument("--step", metavar="S", help="communication step of the archive, s or with a unit "
                   "(default: the scenario's, 1 ms)")
    e.add_argument("--machine", **machine)
    e.add_argument("--fmus", **machine_fmus)
    e.add_argument("--rebuild", action="store_true", help="rebuild the FMUs first")
    e.add_argument("--fmi", **fmi)
    e.set_defaults(func=cmd_export_ssp)

    sub.add_parser("ecos-path", help="print the path of a runnable copy of the ecos executable of ecospy",
                   description="Print the path of a runnable copy of the 'ecos' command-line SSP/FMI host that "
                   "the ecospy wheel ships without its executable bit: copied to the per-user cache "
                   "($SSMM_CACHE_DIR, else $XDG_CACHE_HOME/ssmm, else ~/.cache/ssmm) and made executable. "
                   "Use: \"$(ssmm ecos-path)\" simulate --path straight.ssp ... (needs Debian libtbb12)."
                   ).set_defaults(func=cmd_ecos_path)

    sw = sub.add_parser("sweep", help="run a parameter grid of a scenario on Dask (sweep.csv of metrics)",
                        description="Run every combination of the --set values of SCENARIO, one three-FMU run "
                        "per point, on a local Dask cluster (or the scheduler at --scheduler); write "
                        "OUT/<index>/results.csv and OUT/sweep.csv (parameters, metrics, wall time, error; grid "
                        "order). Every point is checked before the cluster starts; the results come back to "
                        "this machine (or to the fsspec URL OUT); the same command again resumes an "
                        "interrupted sweep, reusing finished points.")
    sw.add_argument("scenario", help="scenario name or .toml file")
    sw.add_argument("--set", action="append", required=True, metavar="NAME=V1,V2,...",
                    help="a parameter and its values: component.variable (plant.contact.mu, pid.dead_time, "
                    "drivetrain.<var>), load_mass, terrain.iso8608 or joystick.accelerator; repeat for a grid")
    sw.add_argument("--out", help="results folder or fsspec URL (default: results/<scenario>_sweep)")
    sw.add_argument("--clean", action="store_true",
                    help="move point folders of --out that are not points of this grid to --out/stale/ "
                         "(without it they are only reported)")
    sw.add_argument("--scheduler", metavar="ADDRESS", help="a running Dask scheduler (default: a LocalCluster)")
    sw.add_argument("--workers", type=int, default=2, metavar="N", help="LocalCluster worker processes (default 2)")
    sw.add_argument("--duration", metavar="S", help="override the scenario's duration (s, or with a unit)")
    sw.add_argument("--machine", **machine)
    sw.add_argument("--fmus", **machine_fmus)
    sw.add_argument("--rebuild", action="store_true", help="rebuild the FMUs first")
    sw.set_defaults(func=cmd_sweep)

    # studies with their own argument parsers: `ssmm NAME --help` is theirs
    for name, module, text in (
            ("calibrate", "harness.studies.calibrate", "scan the open parameters against the validation rows (ssmm_core alone)"),
            ("bench", "harness.studies.bench", "time the three-FMU co-simulation against ssmm_core alone"),
            ("bench-start", "harness.studies.cold_start", "time the FMUs' first start in fmusim, cold and warm"),
            ("bench-core", "ssmm_core.tools.bench", "time the physics core (derivative, aba, real-time factor; --peers)"),
            ("bench-symbolic", "ssmm_core.tools.bench_symbolic", "time the code generated from the symbolic ABA (ssmm_core.tools.symbolic)"),
            ("iso8608", "harness.studies.iso8608", "ride on ISO 8608 roads: RMS vertical acceleration, pitch rate, arm error per class and speed (Dask)")):
        c = sub.add_parser(name, help=text, add_help=False, prefix_chars="\0",
                           description=f"{text[0].upper()}{text[1:]}: the arguments go to {module} "
                           f"(ssmm {name} --help lists them).")
        c.add_argument("args", nargs=argparse.REMAINDER)
        c.set_defaults(func=lambda a, module=module, name=name: _study(name, module, a.args))
    return p


def _study(name, module, argv):
    """Run a study's own main; its argparse names it 'ssmm NAME' in usage lines and errors."""
    saved, sys.argv[0] = sys.argv[0], f"ssmm {name}"
    try:
        return importlib.import_module(module).main(argv)
    finally:
        sys.argv[0] = saved


def _extra_of(module):
    """The extra of ssmm's package metadata that brings ``module`` (a missing import), or None."""
    dist = {"pinocchio": "pin", "distributed": "dask"}.get(module, module).lower().replace("-", "_")
    try:
        requires = importlib.metadata.requires("ssmm") or []
    except importlib.metadata.PackageNotFoundError:  # run from a checkout on PYTHONPATH
        return None
    for req in requires:
        name, _, marker = req.partition(";")
        name = re.split(r"[\[<>=!~ ]", name.strip(), maxsplit=1)[0].lower().replace("-", "_")
        extra = re.search(r"extra\s*==\s*['\"]([\w-]+)['\"]", marker)
        if name == dist and extra and extra.group(1) != "test":
            return extra.group(1)
    return None


class _Terminated(KeyboardInterrupt):
    """SIGTERM outside a run (a run stops at a communication point, as for Ctrl-C)."""

    signum = signal.SIGTERM


def _on_signal(signum, frame):
    """Ctrl-C or SIGTERM during a command: noted (a KeyboardInterrupt raised inside a ctypes
    callback, as numba's compiler makes, is only printed: the command then ends interrupted all
    the same, :func:`_raise_if_signal_seen`), then raised."""
    from harness.cosim import master

    if master.interruption_ending():  # a run already stops on a signal: its message must not be lost
        return
    master.note_signal(signum)
    raise _Terminated("terminated (SIGTERM)") if signum == signal.SIGTERM else KeyboardInterrupt


def _raise_if_signal_seen():
    """Raise the interruption of a signal seen during this command whose exception was lost."""
    from harness.cosim import master

    if master.signal_seen() == signal.SIGTERM:
        raise _Terminated("terminated (SIGTERM)")
    if master.signal_seen() is not None:
        raise KeyboardInterrupt


def main(argv=None):
    try:
        args = parser().parse_args(argv)
    except SystemExit as exc:  # --help (0) or a bad command line (2): a code, not an exception
        return exc.code if isinstance(exc.code, int) else 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    code = 0
    from harness.cosim import master

    master.note_signal(None)
    old = {signum: signal.signal(signum, _on_signal) for signum in (signal.SIGINT, signal.SIGTERM)
           if _handles(signum) and signal.getsignal(signum) in (signal.SIG_DFL, signal.default_int_handler)}
    try:
        args.func(args)
        _raise_if_signal_seen()
    except ScenarioError as exc:  # bad input: refused before anything ran
        print(f"error: {exc}", file=sys.stderr)
        code = 2
    except ModuleNotFoundError as exc:  # installed without the extra this command needs
        extra = _extra_of((exc.name or "").split(".")[0])
        if extra is None:
            raise
        print(f"error: this command needs {exc.name}, which is not installed: pip install 'ssmm[{extra}]' "
              f"(from a checkout: pip install -e '.[{extra}]')", file=sys.stderr)
        code = 2
    except KeyboardInterrupt as exc:  # Ctrl-C; a run stops at a communication point (master.Interrupted)
        code = 128 + int(getattr(exc, "signum", signal.SIGINT))  # 130 Ctrl-C, 143 SIGTERM
        _ignore_late_interrupts(argv)  # a further Ctrl-C while this is said
        _forget_interrupt()
        print(f"interrupted{': ' + str(exc) if str(exc) else ''}", file=sys.stderr)
    except SystemExit as exc:
        if isinstance(exc.code, str):
            print(exc.code, file=sys.stderr)
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    except Exception as exc:  # noqa: BLE001 - a clear one-line error, not a traceback
        from harness.cosim.master import RunError
        if not isinstance(exc, (RunError, OSError, ValueError)):
            raise
        print(f"error: {exc}", file=sys.stderr)
        code = _failure_code(exc)
    finally:
        for signum, handler in old.items():
            signal.signal(signum, handler)
    _ignore_late_interrupts(argv)  # nothing is left to interrupt
    return code


def _forget_interrupt():
    """CPython (3.11) marks a KeyboardInterrupt that passed through an ``exec`` of a string (scipy
    runs one while it is imported) as unhandled, and then kills itself with SIGINT at exit (status
    -2, not ssmm's 130) although ssmm handled it; an empty ``PyRun_SimpleString`` clears the mark."""
    import ctypes

    try:
        ctypes.pythonapi.PyRun_SimpleString(b"")
    except (AttributeError, OSError):  # another Python implementation
        pass


def _ignore_late_interrupts(argv):
    """For the ssmm command (``argv`` None), once its outcome is decided: ignore Ctrl-C, which
    during the interpreter's shutdown (a second or so, with the FMUs' libraries) would end it with
    a traceback or killed by SIGINT instead of the command's own status."""
    if argv is None and _handles(signal.SIGINT):
        signal.signal(signal.SIGINT, signal.SIG_IGN)


def _handles(signum) -> bool:
    """Whether this process may handle ``signum``: in the main thread, and not ignored (a
    command started in the background ignores Ctrl-C)."""
    import threading

    return threading.current_thread() is threading.main_thread() and signal.getsignal(signum) is not signal.SIG_IGN


#: exit status of a run whose plant diverged (master.Diverged; docs/using.md, "When a run diverges")
EXIT_DIVERGED = 3


def _failure_code(exc) -> int:
    """The exit status of a failed command: EXIT_DIVERGED for a diverged run, else 1."""
    from harness.cosim.master import Diverged
    return EXIT_DIVERGED if isinstance(exc, Diverged) else 1


if __name__ == "__main__":
    sys.exit(main())
