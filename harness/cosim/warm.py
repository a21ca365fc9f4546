"""The host's compiled code, compiled in a build's worker while the plant's compile runs.

A first ``ssmm run`` (a fresh clone, empty caches) builds the FMUs, whose first instantiations
compile their kernels (:func:`harness.fmu.build.build_all`), and then runs the host's own
compiled code: the scenario's checks, the master's compiled loop
(:func:`harness.cosim.loop.run_steps`) and the rows' formatter (:mod:`harness.cosim.rows`); the
start solve is the plant FMU's own code (:func:`harness.cosim.experiment.plant_start` with the
plant's copy of the core), which compiles nothing for it. :func:`host_code_call` is the build's
job that compiles the host's code meanwhile, in the compile worker beside the plant's, after the
other FMUs' compiles (not in the build's process: numba's compile holds the interpreter's lock, a
thread would stall the build; not in a process of its own: on two cores it slowed the plant's
compile, the critical path). numba caches compiled code on disk beside each source file (or in
``NUMBA_CACHE_DIR``, which the build's workers do not take: then the run compiles it itself), so
the run's own process then loads it instead of compiling.
"""
from __future__ import annotations

import numpy as np

def compile_host_code(machine=None) -> None:
    """Compile (or load from numba's cache) the host's code of a run of ``machine`` (a name or
    file; None: the default), as ``ssmm run straight`` calls it: the scenario's checks, the
    master's loop (no step: no FMU is called) and the rows' formatter. Other scenarios call the
    same compiled code (the same argument types)."""
    from harness.scenarios import check_scenario, load_scenario

    from . import loop, rows

    check_scenario(load_scenario("straight", machine))
    plan = loop.Plan(["none"], [[0, 0, 0, 0]], {"feeds": [], "sources": [], "targets": [], "recorded": []},
                     feed_col=[], target_pick=[], record_order=[])
    loop.run_steps(0, 0, 0.01, 1, 1, np.zeros(1), np.zeros((1, 0)), np.ones(1, dtype=np.uint8),
                   *plan.port_arrays(), np.zeros((1, 1)), plan.err)
    rows.RowFormatter(1)


def host_code_call(machine=None) -> dict:
    """The job of a build's compile worker (:func:`harness.fmu.compiles.call_job`) that runs
    :func:`compile_host_code` for ``machine`` (None: the default), after the FMUs' compiles."""
    from harness.fmu import compiles
    from ssmm_core.parsers import machine as machines

    return compiles.call_job(__name__, compile_host_code.__name__, [str(machines.load(machine).path)])
