"""The host's compiled code, compiled in a build's worker while the plant's compile runs.

A first ``ssmm run`` (a fresh clone, empty caches) builds the FMUs, whose first instantiations
compile their kernels (:func:`harness.fmu.build.build_all`), and then runs the host's own
compiled code: the scenario's checks, the master's compiled loop
(:func:`harness.cosim.loop.run_steps`) and the rows' formatter (:mod:`harness.cosim.rows`); the
start solve is the plant FMU's own code (:func:`harness.cosim.experiment.plant_start` with the
plant's copy of the core), which compiles nothing for it. :func:`host_code_calls` are the build's
jobs that compile the host's code meanwhile, in the compile workers, after the other FMUs'
compiles: its loop and its rows' formatter, each in the worker that is free first (not in the
build's process: numba's compile holds the interpreter's lock, a thread would stall the build;
not in a process of its own: on two cores it slowed the plant's compile, the critical path). numba caches compiled code on disk beside each source file (or in
``NUMBA_CACHE_DIR``, which the build's workers do not take: then the run compiles it itself), so
the run's own process then loads it instead of compiling.
"""
from __future__ import annotations

import numpy as np

def compile_host_loop(machine=None) -> None:
    """Compile (or load from numba's cache) the host's checks and loop of a run of ``machine``
    (a name or file; None: the default), as ``ssmm run straight`` calls them: the scenario's
    checks and the master's loop (no step: no FMU is called). Other scenarios call the same
    compiled code (the same argument types)."""
    from harness.scenarios import check_scenario, load_scenario

    from . import loop

    check_scenario(load_scenario("straight", machine))
    plan = loop.Plan(["none"], [[0, 0, 0, 0]], {"feeds": [], "sources": [], "targets": [], "recorded": []},
                     feed_col=[], target_pick=[], record_order=[])
    loop.run_steps(0, 0, 0.01, 1, 1, np.zeros(1), np.zeros((1, 0)), np.ones(1, dtype=np.uint8),
                   *plan.port_arrays(), np.zeros((1, 1)), plan.err)


def compile_host_rows() -> None:
    """Compile (or load) the results rows' formatter (:mod:`harness.cosim.rows`)."""
    from . import rows

    rows.RowFormatter(1)


def compile_host_code(machine=None) -> None:
    """The host's whole compiled code of a run of ``machine``: :func:`compile_host_loop`, then
    :func:`compile_host_rows`."""
    compile_host_loop(machine)
    compile_host_rows()


def host_code_calls(machine=None) -> list:
    """The jobs of a build's compile workers (:func:`harness.fmu.compiles.call_job`) that
    compile the host's code for ``machine`` (None: the default), after the FMUs' compiles: the
    loop, then the rows' formatter, two jobs, so that the worker that ends first takes one."""
    from harness.fmu import compiles
    from ssmm_core.parsers import machine as machines

    return [compiles.call_job(__name__, compile_host_loop.__name__, [str(machines.load(machine).path)]),
            compiles.call_job(__name__, compile_host_rows.__name__)]
