"""The code an SSMM FMU bundles, imported in this process as the FMU's own instances import it.

An SSMM FMU runs its own copy of ``ssmm_core`` under a private name, ``ssmm_core_<digest>``
(``fmu_src/_fmu_bundle.py``), from the per-user cache, with the compiled code ``ssmm build``
shipped. :func:`core` imports that copy here, through the FMU's own ``_fmu_bundle`` (under its
plain name, as the FMU's first instantiation in a process would): the FMU's instances in this
process then find it imported, and what the host computes with it is the FMU's physics, loaded
from the code the build compiled. ``ssmm run`` solves the plant's start with it
(:func:`harness.cosim.experiment.plant_start`): the plant's own physics (its solve's first
kernel calls run interpreted: nothing is compiled for it, in either copy).
"""
from __future__ import annotations

import atexit
import importlib
import importlib.util
import json
import shutil
import sys
import tempfile
import zipfile
from pathlib import Path

MANIFEST = "ssmm_fmu.json"  # as harness.fmu.build
#: what of an FMU's resources its core needs (fmu_src/_fmu_bundle.py): the loader module, the
#: manifest, the bundled core and the compiled code shipped
_NEEDED = ("resources/_fmu_bundle.py", f"resources/{MANIFEST}", "resources/ssmm_core/", "resources/ssmm_compiled/")


def core(fmu):
    """The ``ssmm_core`` package the SSMM FMU ``fmu`` (a path) bundles, imported in this process
    as ``ssmm_core_<digest>``; None if ``fmu`` is missing or not an SSMM FMU (no manifest).

    Parameters
    ----------
    fmu : str or path-like
        The ``.fmu`` file (FMI 2.0 or 3.0).

    Returns
    -------
    module or None
        The private package; its submodules as those of ``ssmm_core`` (``.components.plant``).
    """
    try:
        with zipfile.ZipFile(fmu) as zf:
            manifest = json.loads(zf.read(f"resources/{MANIFEST}"))
            name = f"ssmm_core_{manifest['digest']}"
            if name in sys.modules:
                return sys.modules[name]
            resources = _extracted(zf)
    except (OSError, KeyError, ValueError, zipfile.BadZipFile):
        return None
    bundle = sys.modules.get("_fmu_bundle") or _plain_module(resources / "_fmu_bundle.py", "_fmu_bundle")
    return importlib.import_module(bundle._private_package(resources / "ssmm_core", name, manifest["digest"], []))


def _extracted(zf: zipfile.ZipFile) -> Path:
    """The resources :data:`_NEEDED` of the FMU in a folder kept until the process ends (where the
    per-user cache is not writable, the core is imported from there)."""
    folder = Path(tempfile.mkdtemp(prefix="ssmm_bundled_"))
    atexit.register(shutil.rmtree, folder, True)
    zf.extractall(folder, [n for n in zf.namelist() if n.startswith(_NEEDED)])
    return folder / "resources"


def _plain_module(path: Path, name: str):
    """The module of ``path`` imported as ``name`` (the FMU's entry script imports it so)."""
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        del sys.modules[name]
        raise
    return module
