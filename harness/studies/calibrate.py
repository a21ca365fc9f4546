"""Calibration scan of the plant's open parameters against the validation table.

``ssmm calibrate "Kt=1e5,Dt=1.2e4" "mu=0.6" ...`` runs, for each setting, the
straight, in-place turn, loaded in-place turn and circle scenarios with ``ssmm_core`` alone (the same
drivetrain, PID and plant as the FMUs, a few seconds per setting) and prints the validation rows
of those runs (``harness.results.report``: speed, distance, turn rates, load distribution): the numbers behind the values chosen in
``ssmm_core/data/cat262c.toml``. Keys: K, D, mu, Kt, Dt (contact), c and c_arm (wheel and arm viscous friction), T (PID dead time),
turn_gain, Kp_drive, Ki_drive (hydrostatic drive). ``--configuration thesis-script`` scans over that configuration.
An empty setting ("") is the parameter file as it is.
"""
from __future__ import annotations

import argparse

from ssmm_core.engine.simulator import DEFAULT_INTEGRATOR, Simulator

from harness.cosim import core_run
from harness.results import report
from harness.cosim.experiment import configurations, with_configuration
from harness.scenarios import load_scenario

#: setting key -> (scenario table, FMU parameter name)
KEYS = {"K": ("plant", "contact.K"), "D": ("plant", "contact.D"), "mu": ("plant", "contact.mu"),
        "Kt": ("plant", "contact.Kt"), "Dt": ("plant", "contact.Dt"), "c": ("plant", "wheel.friction"),
        "c_arm": ("plant", "arm.friction"), "T": ("pid", "dead_time"),
        "turn_gain": ("drivetrain", "turn_gain"), "Kp_drive": ("drivetrain", "speed_gain"),
        "Ki_drive": ("drivetrain", "integral_gain")}
#: the validation runs the scan needs: report name -> scenario
RUNS = {"straight": "straight", "turn": "turn", "turn_loaded": "turn_loaded", "circle": "circle"}


def parse_setting(text: str) -> dict:
    """``"Kt=1e5,T=2"`` -> {"plant": {"contact.Kt": 1e5}, "pid": {"dead_time": 2.0}}; ValueError
    naming a bad item."""
    out = {"plant": {}, "pid": {}, "drivetrain": {}}
    for item in filter(None, (s.strip() for s in text.split(","))):
        key, sep, value = (part.strip() for part in item.partition("="))
        if not sep or key not in KEYS:
            raise ValueError(f"setting {item!r}: expected KEY=VALUE with KEY one of {', '.join(KEYS)}")
        try:
            number = float(value)
        except ValueError:
            raise ValueError(f"setting {item!r}: {value!r} is not a number") from None
        table, name = KEYS[key]
        out[table][name] = number
    return out


def core_runs(setting: dict, integrator=None, contact_points=32, configuration="default") -> dict:
    """{report name: run} of the scan's scenarios (``setting`` as from :func:`parse_setting`),
    in the layout ``harness.results.report`` reads."""
    runs = {}
    for name, scenario_name in RUNS.items():
        scenario = with_configuration(load_scenario(scenario_name), configuration)
        scenario.plant.update(setting.get("plant", {}), **({"integrator": integrator} if integrator else {}))
        scenario.pid.update(setting.get("pid", {}))
        scenario.drivetrain.update(setting.get("drivetrain", {}))
        data, _ = core_run.run_core(scenario, contact_points)
        run = {"time": data["time"], "load_mass": scenario.load_mass,
               **{k: v for k, v in data.items() if k != "time"}}
        run.update(scenario.inputs_on(data["time"]))
        runs[name] = run
    return runs


def scan_rows(setting: dict, integrator=None, configuration="default") -> list:
    runs = core_runs(setting, integrator, configuration=configuration)
    return (report._straight_rows(runs)[:2] + report._turn_rows(runs) + report._load_rows(runs)
            + report._arm_rows(runs) + report._kinematics_rows(runs))


def main(argv=None):
    p = argparse.ArgumentParser(prog="ssmm calibrate", description=__doc__.splitlines()[0].replace("``", ""),
                                epilog="Example: ssmm calibrate '' 'mu=0.8,Kt=1e6,Dt=1000' 'T=1'")
    p.add_argument("settings", nargs="+",
                   help='one scan point each: comma-separated KEY=VALUE over the parameter file, KEY one of '
                        f'{", ".join(KEYS)} (e.g. "mu=1.0,Kt=6e4,Dt=1.5e4"; "" for the file as it is)')
    p.add_argument("--integrator", default=DEFAULT_INTEGRATOR, choices=tuple(Simulator.INTEGRATORS),
                   help=f"plant integrator (default {DEFAULT_INTEGRATOR}, as the FMU)")
    p.add_argument("--configuration", default="default", choices=tuple(configurations()),
                   help="named configuration of the parameter file the settings apply over")
    args = p.parse_args(argv)
    try:
        settings = [(s, parse_setting(s)) for s in args.settings]
    except ValueError as exc:
        p.error(str(exc))
    for text, params in settings:
        print(f"== {text or '(parameter file)'}", flush=True)
        for row in scan_rows(params, args.integrator, args.configuration):
            value = "—" if row.simulated is None else f"{row.simulated:.3g}"
            verdict = {True: "ok", False: "off", None: ""}[row.ok]
            print(f"   {row.what:50s} {value:>7s} {row.unit:6s} {verdict:3s}  thesis {row.thesis}", flush=True)


if __name__ == "__main__":
    main()
