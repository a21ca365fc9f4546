"""The harness: the FMUs built, wired, run and reported on (the ``ssmm`` command, :mod:`harness.cli`).

Its Python API, for scripts and notebooks (the examples gallery uses it; every name below has
numpydoc Parameters/Returns sections, ``tests/test_docstrings.py``):

* scenarios: :func:`harness.scenarios.load_scenario`, :func:`harness.scenarios.find_scenario`,
  :func:`harness.scenarios.list_scenarios`, :func:`harness.scenarios.set_value`,
  :func:`harness.scenarios.check_scenario`; the errors are :class:`harness.scenarios.ScenarioError`;
* the FMUs: :func:`harness.fmu.build.build_all`, :func:`harness.cosim.experiment.ensure_fmus`;
* runs: :func:`harness.cosim.experiment.run_scenario` (the three FMUs in fmpy),
  :func:`harness.cosim.core_run.run_core` (the same components without FMI),
  :func:`harness.cosim.experiment.arm_holding_torque`;
* results: :func:`harness.results.read.read_csv`, :func:`harness.results.read.column_table`,
  :func:`harness.results.plot_cli.plot`, :func:`harness.studies.rerun.rerun`;
* many runs: :func:`harness.studies.sweep.sweep`, :func:`harness.studies.sweep.read_sweep`;
* SSP: :func:`harness.cosim.ssp.export_ssp`, :func:`harness.cosim.ssp.run_ssp`.

The modules themselves (one per concept, in layers: ``harness.fmu`` and ``harness.scenarios``,
``harness.cosim``, ``harness.results``, ``harness.studies``, ``harness.cli``) are in the API
reference; nothing is imported here, so that ``import harness.<module>`` imports what it needs
only.
"""
