"""Scenario files (the thesis's experiments, appendix A.3 examples 1-5, and user scenarios) and
the one validation path of every value a user gives.

A scenario is a TOML file (see ``harness/scenarios/*.toml`` and "Writing a scenario" in ``docs/using.md``).
Quantities are a number in SI units or a string ``"value unit"`` (``"-30 deg"``, ``"5 ms"``).

Every value from a user goes through the same checks, before anything runs: scenario keys and
``[plant]`` / ``[pid]`` / ``[drivetrain]`` parameters (:func:`load_scenario`), command-line flags
(``ssmm run --step``, ``--contact-points``, ``ssmm sweep --duration``) and sweep grid values
(``--set``), through :func:`set_value`. Units are read by :func:`to_si`; the type and range of
each value come from :data:`SETTINGS` and :func:`parameters` (the FMU parameters of the
scenario's machine: the components' own declarations, ``ssmm_core.components.ports.Port``, with
their units, ranges and choices; ``tests/test_bad_input.py`` checks them against the FMUs' model
descriptions); the checks
that involve several values (step within the duration, enough contact points per wheel) are
:func:`check_scenario`. Every error raises :class:`ScenarioError` ``"where: message"``, where is
``file:line`` or the flag, and the message gives the allowed range.

By concept: :mod:`.schema` (what may be set: settings, the machine's FMU parameters, units and
ranges), :mod:`.scenario` (the :class:`Scenario` and :func:`set_value`), :mod:`.checks` (the
checks across values), :mod:`.loader` (the TOML files); their public names are imported here.
"""
from __future__ import annotations

from .schema import (COMPONENTS, INDEXED, MAX_CONTACT_POINTS, MAX_STEPS, MIN_STEP, PARAMETERS, Param, SETTINGS,
                     ScenarioError, UNITS, check_value, component_values, joint_pid, parameter, parameters, range_text,
                     to_si)
from .scenario import Scenario, apply_settling, default_start, set_value
from .checks import check_scenario, min_contact_points
from .loader import SCENARIO_DIR, find_scenario, list_scenarios, load_scenario, scenario_heightfield, unknown_name

__all__ = [
    'COMPONENTS', 'INDEXED', 'MAX_CONTACT_POINTS', 'MAX_STEPS', 'MIN_STEP', 'PARAMETERS', 'Param', 'SCENARIO_DIR',
    'SETTINGS', 'Scenario', 'ScenarioError', 'UNITS', 'apply_settling', 'check_scenario', 'check_value',
    'component_values', 'default_start', 'find_scenario', 'joint_pid', 'list_scenarios', 'load_scenario',
    'min_contact_points', 'parameter', 'parameters', 'range_text', 'scenario_heightfield', 'set_value', 'to_si',
    'unknown_name'
]
