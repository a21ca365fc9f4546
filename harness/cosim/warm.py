"""The host's compiled code, compiled on a core of its own while the FMUs are built.

A first ``ssmm run`` (a fresh clone, empty caches) builds the FMUs, whose first instantiations
compile their kernels (:func:`harness.fmu.build.build_all`), and then runs the host's own
compiled code: the scenario's checks, the master's compiled loop
(:func:`harness.cosim.loop.run_steps`) and the rows' formatter (:mod:`harness.cosim.rows`); the
start solve is the plant FMU's own code (:func:`harness.cosim.experiment.plant_start` with the
plant's copy of the core), which compiles nothing for it. :func:`compiling_host_code` compiles the
host's code meanwhile, in a process of its own (numba's compile holds the interpreter's lock: a
thread would stall the build). numba caches compiled code on disk beside each source file, so
the run's own process then loads it instead of compiling.
"""
from __future__ import annotations

import contextlib
import subprocess
import sys

import numpy as np

#: the command of the process that compiles the host's code for a machine (argv[1]: its file)
_COMPILE = "import sys; from harness.cosim import warm; warm.compile_host_code(sys.argv[1])"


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


@contextlib.contextmanager
def compiling_host_code(machine=None):
    """While the block runs (the FMUs' build), :func:`compile_host_code` of ``machine`` (None:
    the default) in a process of its own; waited for at the end of the block (the run's process
    then loads what it compiled), stopped if the block fails. A failure of that process is
    not reported: the run's process then compiles the code itself, as without it."""
    from ssmm_core.parsers import machine as machines

    proc = subprocess.Popen([sys.executable, "-c", _COMPILE, str(machines.load(machine).path)],
                            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        yield proc
    except BaseException:
        proc.kill()
        raise
    finally:
        proc.wait()
