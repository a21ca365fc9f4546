"""``ssmm validate``: run the thesis's experiments through the FMUs and write the report."""
from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

from harness.cosim import core_run, experiment
from harness.fmu.progress import terminal_size
from harness.results import report
from harness.scenarios import load_scenario

#: run folder -> (scenario, contact points per wheel)
VALIDATION_RUNS = {
    "straight": ("straight", 32), "straight_cp64": ("straight", 64), "straight_cp128": ("straight", 128),
    "turn": ("turn", 32), "straight_loaded": ("straight_loaded", 32), "turn_loaded": ("turn_loaded", 32),
    "circle": ("circle", 32),
}


def left_turn(scenario):
    """The scenario with its turn deflection mirrored (an in-place turn to the left)."""
    instants, values = scenario.joystick["turn"]
    return dataclasses.replace(scenario, name=f"{scenario.name}_left",
                               joystick={**scenario.joystick, "turn": (instants, -values)})


def run_validation(out_dir, fmu_dir=experiment.DEFAULT_FMU_DIR, progress=True,
                   configurations=None) -> Path:
    """Run every validation experiment into ``out_dir/<run>`` (the default configuration) and
    ``out_dir/<configuration>/<run>`` (each other named configuration; None: every one of the Cat
    262C's file), and write ``out_dir/report.html`` with the configurations side by side. The
    straight run also records per-contact-point forces with ssmm_core (fig. 4.8: the FMU outputs
    wheel sums only). ``progress``: run k of N and each run's bar on stderr (on a terminal only)."""
    from tqdm import tqdm

    out_dir = Path(out_dir)
    configs = tuple(experiment.configurations()) if configurations is None else tuple(configurations)
    bar = tqdm(total=len(configs) * len(VALIDATION_RUNS), desc="validate", unit="run", leave=True,
               disable=None if progress else True, **terminal_size(sys.stderr),
               bar_format="{desc} {bar} [{elapsed}<{remaining}]{postfix}")
    for config in configs:
        set_dir = out_dir if config == "default" else out_dir / config
        for run, (name, n_cp) in VALIDATION_RUNS.items():
            bar.set_description_str(f"validate: run {bar.n + 1} of {bar.total}", refresh=False)
            bar.set_postfix_str(run if config == "default" else f"{config}/{run}")
            scenario = experiment.with_configuration(load_scenario(name), config)
            experiment.run_scenario(scenario, set_dir / run, fmu_dir, n_cp, progress=progress)
            bar.update()
            if run == "straight" and config == "default":
                data, extra = core_run.run_core(scenario, n_cp, record_contacts=True)
                core_run.save_contacts(set_dir / run / "contact_points.npz", data, extra)
            if run == "turn" and config == "default":  # fig. 4.9: the same turn to the left
                data, extra = core_run.run_core(left_turn(scenario), n_cp, record_contacts=True)
                core_run.save_contacts(set_dir / run / "contact_points_left_turn.npz", data, extra)
    bar.close()
    return report.write_report(out_dir)
