"""The physics core of the skid-steer mobile manipulator, one public API in the shape of
Pinocchio's (a Model, a Data made once per model, then the algorithms on both)::

    from ssmm_core import Data, aba, load_machine

    model = load_machine("cat262c")
    data = Data(model)
    a_base, qdd = aba(model, data, model.x0, model.q0, qd, tau)

* :func:`load_machine` — the Model of a machine file (a shipped name or a path);
* :class:`Data` — the workspace of one model;
* :func:`aba`, :func:`rnea`, :func:`crba`, :func:`kinematics` — forward and inverse dynamics,
  joint-space inertia matrix, body poses (:mod:`ssmm_core.engine.dynamics`);
* :func:`contact_forces` and :class:`Terrain` — the compliant ground contact
  (:mod:`ssmm_core.engine.contact`);
* :class:`Simulator` — the integrated state (:mod:`ssmm_core.engine.simulator`);
* :func:`derivative_jacobians`, :func:`aba_derivatives` — the exact Jacobians of the state
  derivative and of the ABA (:mod:`ssmm_core.engine.derivatives`).

All compiled (:mod:`ssmm_core.kernels`); the numpy references of the same algorithms, for
tests, are :mod:`ssmm_core.engine.reference`. The names are imported on first use, so that
``import ssmm_core.<module>`` of a module that needs no kernels (the drivetrain, the arm PID)
does not import them.
"""
from __future__ import annotations

import importlib

#: public name -> the module that defines it
_EXPORTS = {
    "Model": "engine.model", "load_machine": "parsers.machine",
    "Data": "engine.dynamics", "aba": "engine.dynamics", "rnea": "engine.dynamics", "crba": "engine.dynamics",
    "kinematics": "engine.dynamics",
    "Terrain": "engine.contact", "ContactState": "engine.contact", "contact_forces": "engine.contact",
    "Simulator": "engine.simulator",
    "derivative_jacobians": "engine.derivatives", "aba_derivatives": "engine.derivatives",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
