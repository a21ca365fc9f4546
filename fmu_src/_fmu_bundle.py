"""What an SSMM FMU script runs first: its Python environment, then its own code.

Bundled beside each FMU script in the FMU's ``resources`` folder, with ``ssmm_fmu.json``, the
manifest ``harness.fmu.build`` writes (``MANIFEST`` below). Standard library only: nothing else may
be importable yet. :class:`Bundle` does three things, in this order:

1. **Environment.** An FMU in a C/C++ host (fmusim, ecos, a Modelica or Simulink tool) runs in
   an interpreter the host's process embeds, which sees only its installation's own
   site-packages, not the (virtual) environment the FMU was built in. The native loader
   (``native/fmi2_loader.c``) chose that interpreter and says how (``ssmm_loader_resolution``).
   Put first on ``sys.path``, in this order of precedence: ``$SSMM_FMU_SITE_PACKAGES`` (folders
   separated by ``os.pathsep``, in any host); the site-packages of the Python the loader found on
   PATH; the build environment's (recorded in the manifest) when the interpreter is embedded and
   of the recorded Python version. In a Python host the host's own environment is used, with the
   recorded folders only as a fallback for a missing package. What was chosen and why is
   returned as a note the slave logs through the FMI logger. A package that still cannot be
   imported is reported (stderr and the exception pythonfmu logs through the FMI logger) naming
   the module, the interpreter and what to set.
2. **Own code.** The bundled ``ssmm_core`` and ``_slave_base`` are imported under private names
   (``ssmm_core_<digest>``): an FMU always runs the physics it was built with, never a
   ``ssmm_core`` the host has imported, and two FMU versions can share a process. The package is
   first copied once per digest to ``$SSMM_CACHE_DIR`` (default ``~/.cache/ssmm``) so numba's
   compile cache, which is keyed on the source path, survives the FMU's extraction to a new
   folder; if that folder is not writable the package is imported in place. The copy includes
   the compiled code ``ssmm build`` shipped (``resources/ssmm_compiled``, numba's cache of this very
   code for the build machine's CPU, described by ``ssmm_compiled.json`` there): where it fits
   this CPU the first instantiation loads it instead of compiling for minutes; where it does not
   the note says so, with the time the compile took at build.
3. **Exit.** In an FMU built without the native loader (no C compiler at build time; such an FMU
   loads only in Python hosts), pythonfmu 0.7's wrapper writes to freed memory at process exit
   (see ``native/fmi2_loader.c``, which fixes this in every host); here an ``atexit`` handler
   calls the wrapper's ``finalizePythonInterpreter`` while its state is still valid.

Run from the source tree (no manifest: ``harness.fmu.build`` importing the script), the repository's
``ssmm_core`` and ``_slave_base`` are used. This module itself is imported by its plain name, so
in a process with several SSMM FMUs the first one's copy serves all (as with the ``pythonfmu``
package pythonfmu bundles): what it does is driven by each FMU's own manifest.
"""
from __future__ import annotations

import importlib
import importlib.util
import json
import os
import shutil
import sys
import tempfile
from pathlib import Path

MANIFEST = "ssmm_fmu.json"
#: what ``ssmm build`` writes beside the compiled code it ships (CPU, numba version, compile time)
COMPILED = "ssmm_compiled.json"
SHIPPED = "ssmm_compiled"  # the resources folder that holds it
#: the packages the FMU scripts import (top-level module names)
REQUIRED = ("numpy", "scipy", "numba")  # pythonfmu travels in the FMU's resources
_slaves: dict = {}  # (entry script, class name) -> the slave class (slave_class)
_code_notes: dict = {}  # private package name -> what its compiled code note said
_finalizers: dict = {}  # wrapper binary path -> its finalizePythonInterpreter, registered at exit


class Bundle:
    """This FMU's environment and code, set up from ``script``'s folder (see the module doc)."""

    def __init__(self, script: str):
        self.here = Path(script).resolve().parent
        manifest = self.here / MANIFEST
        self.manifest = json.loads(manifest.read_text(encoding="utf-8")) if manifest.is_file() else None
        self.notes: list[str] = []  # what was chosen and why, for the FMI log (SsmmSlave logs them)
        if self.manifest is None:
            return
        self.notes.append(_prepare_environment(self.manifest, _loader_resolution(self.here, self.manifest)))
        if not self.manifest.get("loader"):
            _finalize_at_exit(self.here, self.manifest.get("model_identifier", ""))

    def core(self, module: str):
        """The bundled ``ssmm_core.<module>``."""
        if self.manifest is None:
            return importlib.import_module(f"ssmm_core.{module}")
        digest = self.manifest["digest"]
        return self._reporting(lambda: importlib.import_module(
            f"{_private_package(self.here / 'ssmm_core', f'ssmm_core_{digest}', digest, self.notes)}.{module}"))

    def slave_base(self):
        """The bundled ``_slave_base`` module, its ``SsmmSlave.UNITS`` the bundled unit registry."""
        if self.manifest is None:
            sys.path.insert(0, str(self.here))
            base = importlib.import_module("_slave_base")
        else:
            name = f"_slave_base_{self.manifest['digest']}"
            base = self._reporting(lambda: _private_module(self.here / "_slave_base.py", name))
        base.SsmmSlave.UNITS = self.core("engine.units")
        base.SsmmSlave.ENVIRONMENT_NOTES = tuple(self.notes)
        if fmi_version(self.manifest) == 3:  # the same slave under pythonfmu3's names
            return _private_module(self.here / "_slave_base3.py", f"_slave_base3_{self.manifest['digest']}")
        return base

    def _reporting(self, load):
        """``load()``; a dependency that fails to import is reported (stderr, FMI log) by name."""
        try:
            return load()
        except ImportError as exc:
            if not exc.name:
                raise
            raise ImportError(_missing_message(self.manifest, exc.name), name=exc.name) from exc


def slave_class(script: str, name: str, fmi: int = 2):
    """The slave class ``name`` of the FMU whose entry script is ``script``: defined in the FMU
    script ``ssmm build`` bundled beside it as ``_slave_<script stem>.py``, imported once per
    process and FMU version under a private name.

    Why the indirection: pythonfmu 0.7's wrapper executes the entry script again at every
    fmi2Instantiate to find the class (``findClass``), and leaks what that execution creates: a
    whole new class, its functions and everything they hold, ~30 KB an instance. The entry
    script ``ssmm build`` writes holds only this call, so an instantiation re-binds the same class.
    ``findClass`` also releases a reference to the script's globals that it never took
    (``Py_DECREF`` of ``PyModule_GetDict``'s borrowed result): the one taken here balances it."""
    import ctypes

    if fmi == 2:  # pythonfmu3 (fmi = 3) imports the entry script once, and releases nothing
        ctypes.pythonapi.Py_IncRef(ctypes.py_object(sys._getframe(1).f_globals))
    script = Path(script).resolve()
    _drop_repeated_path(str(script.parent))
    key = (str(script), name)
    if key not in _slaves:
        manifest = json.loads((script.parent / MANIFEST).read_text(encoding="utf-8"))
        suffix = "" if fmi == 2 else "_fmi3"  # its own class: another base (_slave_base3)
        stem = manifest["script"]  # the FMI 3.0 entry script is <stem>_fmi3.py (harness.fmu.fmi3)
        module = _private_module(script.parent / f"_slave_{stem}.py", f"_slave_{stem}_{manifest['digest']}{suffix}")
        _slaves[key] = getattr(module, name)
    return _slaves[key]


def fmi_version(manifest) -> int:
    """The FMI version (2 or 3) of the FMU of ``manifest`` (2: built before there was a choice)."""
    return int((manifest or {}).get("fmi", 2))


def binary(resources: Path, manifest: dict) -> Path:
    """The FMU's own binary for this platform (the native loader, or pythonfmu's wrapper without
    one): ``binaries/linux64`` in FMI 2.0, ``binaries/x86_64-linux`` in FMI 3.0."""
    folder = "linux64" if fmi_version(manifest) == 2 else "x86_64-linux"
    return resources.parent / "binaries" / folder / f"{manifest.get('model_identifier', '')}.so"


def _drop_repeated_path(folder: str):
    """Keep one ``folder`` on ``sys.path``: pythonfmu 0.7 inserts the resources folder again at
    every fmi2Instantiate (300 instances: 300 entries, which every import then searches)."""
    first = sys.path.index(folder) if folder in sys.path else -1
    sys.path[:] = [p for i, p in enumerate(sys.path) if p != folder or i == first]


# -- 1. environment --------------------------------------------------------------------------
def _embedded() -> bool:
    """True when the process is not a Python program (the interpreter is embedded in a host)."""
    try:
        return os.path.realpath("/proc/self/exe") != os.path.realpath(sys.executable or "/")
    except OSError:
        return False


def _loader_resolution(resources: Path, manifest: dict) -> dict:
    """How the native loader chose this process's Python (``how``: python-host, SSMM_LIBPYTHON,
    recorded, PATH; with executable, libpython, home, site_packages, tried), or {} without one."""
    if not manifest.get("loader") or not sys.platform.startswith("linux"):
        return {}
    import ctypes

    try:
        resolution = ctypes.CDLL(str(binary(resources, manifest))).ssmm_loader_resolution  # the loaded one: same file
    except (OSError, AttributeError):
        return {}
    resolution.restype = ctypes.c_char_p
    return json.loads(resolution().decode("utf-8"))


def _prepare_environment(manifest: dict, resolution: dict) -> str:
    """Put the chosen site-packages first; return the note saying which Python and why."""
    python = manifest.get("python", {})
    chosen = os.environ.get("SSMM_FMU_SITE_PACKAGES")
    same_python = python.get("version") == f"{sys.version_info[0]}.{sys.version_info[1]}"
    found_on_path = resolution.get("how") == "PATH"
    if chosen:
        folders, why = [d for d in chosen.split(os.pathsep) if d], "SSMM_FMU_SITE_PACKAGES"
    elif found_on_path:
        folders = [d for d in resolution.get("site_packages", "").split(os.pathsep) if d]
        why = f"those of {resolution.get('executable')}, found on PATH"
    elif same_python and _embedded():
        folders, why = python.get("site_packages", []), "the build environment's (resources/ssmm_fmu.json)"
    else:
        folders, why = [], "this Python host's own"
    _put_first(folders)
    missing = [m for m in REQUIRED if importlib.util.find_spec(m) is None]
    if missing and same_python and not (chosen or found_on_path):  # the build's as fallback
        sys.path.extend(d for d in python.get("site_packages", []) if d not in sys.path)
        importlib.invalidate_caches()
        missing = [m for m in REQUIRED if importlib.util.find_spec(m) is None]
    if missing:
        raise ImportError(_missing_message(manifest, missing[0]), name=missing[0])
    return (f"Python {sys.version.split()[0]} from {sys.base_prefix}: {_how(resolution)}; packages from "
            f"{', '.join(folders) or 'its own site-packages'} ({why})")


def _how(resolution: dict) -> str:
    how = resolution.get("how")
    tried = f" (before it: {resolution['tried']})" if resolution.get("tried") else ""
    return {"SSMM_LIBPYTHON": f"libpython {resolution.get('libpython')} from SSMM_LIBPYTHON",
            "recorded": f"the build's Python {resolution.get('executable')}, still there",
            "PATH": f"{resolution.get('executable')} found on PATH{tried}"}.get(
        how, "the host process's own Python")


def _put_first(folders):
    """Put ``folders`` (existing ones, with their .pth files processed) at the front of sys.path."""
    import site

    before = list(sys.path)
    for folder in folders:
        if os.path.isdir(folder):
            site.addsitedir(folder)
    added = [p for p in sys.path if p not in before]
    sys.path[:] = added + before
    importlib.invalidate_caches()


def _missing_message(manifest: dict, module: str) -> str:
    python = manifest.get("python", {})
    message = (
        f"{manifest.get('model_identifier', 'SSMM')} FMU: Python module '{module}' not found. The "
        f"FMU runs in the Python {sys.version.split()[0]} of this process (prefix {sys.prefix}, "
        f"executable {sys.executable or '?'}), which searched {os.pathsep.join(sys.path)}. It needs "
        f"{', '.join(REQUIRED)} (resources/requirements.txt); it was built with Python "
        f"{python.get('version', '?')} at {python.get('prefix', '?')}. Install them into this Python "
        "('pythonfmu deploy -f <fmu>') or set SSMM_FMU_SITE_PACKAGES to the site-packages folder(s) "
        "of an environment of the same Python version that has them.")
    print(message, file=sys.stderr, flush=True)
    return message


# -- 2. own code -----------------------------------------------------------------------------
def _cache_root() -> Path:
    if os.environ.get("SSMM_CACHE_DIR"):
        return Path(os.environ["SSMM_CACHE_DIR"])
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "ssmm"


def _cached_copy(src: Path, digest: str) -> Path:
    """``src`` copied once per digest into the user cache (atomic rename), with the compiled code
    shipped in its ``__pycache__``; ``src`` if unwritable."""
    try:
        target = _cache_root() / f"core-{digest}" / src.name
        if not target.is_dir():
            target.parent.parent.mkdir(parents=True, exist_ok=True)
            staging = Path(tempfile.mkdtemp(dir=target.parent.parent))
            shutil.copytree(src, staging / src.name, ignore=shutil.ignore_patterns("__pycache__"))
            if (src.parent / SHIPPED).is_dir():  # the compiled code, where numba looks for it
                _place_shipped(src.parent / SHIPPED, staging / src.name)
            try:
                staging.rename(target.parent)  # concurrent instances see all or nothing
            except OSError:
                shutil.rmtree(staging, ignore_errors=True)  # another instance won the race
        elif (src.parent / SHIPPED / COMPILED).is_file() and not (target / "__pycache__" / COMPILED).is_file():
            try:
                _complete_shipped(src.parent / SHIPPED, target)
            except OSError:
                pass  # a read-only copy: used as it is (the note says so)
        return target if target.is_dir() else src
    except OSError:
        return src


def _complete_shipped(shipped: Path, package: Path):
    """A copy made before this FMU's compiled code was shipped (by ``ssmm build``'s own first
    instantiation, whose cache is what it ships, or by an FMU of the same code without it): add
    the shipped files it lacks, and the shipped ``ssmm_compiled.json`` if every file it has of
    the same name is the shipped one (then it holds the shipped code). Never overwrites a file
    (another process may be loading it); each new file appears whole (written beside, renamed)."""
    same = True
    for f in sorted(shipped.rglob("*")):
        rel = f.relative_to(shipped)
        target = package / rel.parent / "__pycache__" / rel.name
        if not f.is_file() or f.name == COMPILED:
            continue
        if target.is_file():
            same = same and target.read_bytes() == f.read_bytes()
            continue
        target.parent.mkdir(parents=True, exist_ok=True)
        partial = target.with_name(f"{target.name}.{os.getpid()}.tmp")
        shutil.copy2(f, partial)
        os.replace(partial, target)
    if same:
        partial = package / "__pycache__" / f"{COMPILED}.{os.getpid()}.tmp"
        partial.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(shipped / COMPILED, partial)
        os.replace(partial, package / "__pycache__" / COMPILED)


def _place_shipped(shipped: Path, package: Path):
    """The shipped compiled code into the ``__pycache__`` of each folder of ``package``: the files
    of ``shipped`` into ``package/__pycache__``, those of ``shipped/<sub>`` (a subpackage's, as
    ``kernels``) into ``package/<sub>/__pycache__``."""
    for f in sorted(shipped.rglob("*")):
        if f.is_file():
            rel = f.relative_to(shipped)
            target = package / rel.parent / "__pycache__" / rel.name
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(f, target)


def _compiled_code_note(folder: Path, src: Path) -> str:
    """Whether the compiled code shipped with the FMU (``src``: its bundled ``ssmm_core``, the
    code in ``resources/ssmm_compiled``), placed in ``folder/__pycache__`` (the copy imported),
    fits this process; where numba's cache goes elsewhere ($NUMBA_CACHE_DIR), the shipped files
    are put there first."""
    shipped = folder / "__pycache__" / COMPILED
    if not (src.parent / SHIPPED / COMPILED).is_file():
        return "no compiled code shipped with this FMU: the first instantiation compiles its kernels"
    if folder == src:
        return (f"compiled code shipped with this FMU, not used: the per-user cache {_cache_root()} is not "
                "writable, so the code is imported in place and its kernels compiled at the first instantiation")
    if not shipped.is_file():
        return (f"compiled code shipped with this FMU, not used: the per-user copy of its code ({folder}) holds "
                "numba's cache of an earlier instantiation of the same code, which numba uses as it is "
                "(compiling what it lacks)")
    info = json.loads(shipped.read_text(encoding="utf-8"))
    if os.environ.get("NUMBA_CACHE_DIR"):
        _seed_numba_cache_dir(folder, Path(os.environ["NUMBA_CACHE_DIR"]))
    compiled = f"about {info.get('compile_seconds', 60):.0f} s at build"
    try:
        from llvmlite import binding
        from importlib.metadata import version
        here = binding.get_host_cpu_name(), binding.get_host_cpu_features().flatten(), version("numba")
    except Exception as exc:  # noqa: BLE001 - numba is checked with a clear message elsewhere
        return f"compiled code shipped, not checked ({exc!r})"
    chosen_cpu = os.environ.get("NUMBA_CPU_NAME")
    same_numba = here[2] == info.get("numba")
    if not chosen_cpu and same_numba and here[:2] == (info.get("cpu"), info.get("cpu_features")):
        return f"compiled code shipped for this CPU ({here[0]}) and numba {here[2]}: loaded, not compiled"
    if info.get("generic") and same_numba and (chosen_cpu == "generic" or (not chosen_cpu and "numba" not in sys.modules)):
        os.environ["NUMBA_CPU_NAME"] = "generic"  # read when numba is first imported, just after this
        return (f"this CPU ({here[0]}) is not the build's ({info.get('cpu')}): the compiled code shipped for a "
                f"generic x86-64 CPU is loaded (NUMBA_CPU_NAME=generic; slower than code for this CPU, which "
                f"'ssmm build' on this machine makes)")
    return (f"the compiled code shipped is for CPU {info.get('cpu')} and numba {info.get('numba')}; this "
            f"process has {chosen_cpu or here[0]} and numba {here[2]}: compiling the kernels once "
            f"({compiled}; cached afterwards)")


def _seed_numba_cache_dir(folder: Path, cache_dir: Path):
    """Copy the shipped cache where numba looks with $NUMBA_CACHE_DIR set: a folder named after the
    source folder and the SHA-1 of its path (numba.core.caching._CacheLocator.get_suitable_cache_subpath)."""
    import hashlib

    for pycache in sorted(folder.rglob("__pycache__")):  # the package's and each subpackage's
        source_dir = os.path.abspath(pycache.parent)
        target = cache_dir.absolute() / f"{os.path.basename(source_dir)}_{hashlib.sha1(source_dir.encode()).hexdigest()}"
        if target.is_dir():
            continue
        try:
            target.mkdir(parents=True, exist_ok=True)
            for f in pycache.iterdir():
                if f.suffix in (".nbi", ".nbc"):
                    shutil.copy2(f, target / f.name)
        except OSError:
            pass  # then numba compiles, as without a shipped cache


def _private_package(src: Path, name: str, digest: str, notes: list) -> str:
    if name not in sys.modules:
        folder = _cached_copy(src, digest)
        _code_notes[name] = _compiled_code_note(folder, src)
        _execute(importlib.util.spec_from_file_location(
            name, folder / "__init__.py", submodule_search_locations=[str(folder)]), name)
    if _code_notes.get(name) and _code_notes[name] not in notes:  # pythonfmu runs a script twice
        notes.append(_code_notes[name])
    return name


def _private_module(path: Path, name: str):
    if name not in sys.modules:
        _execute(importlib.util.spec_from_file_location(name, path), name)
    return sys.modules[name]


def _execute(spec, name):
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # before executing: the package's relative imports look it up
    try:
        spec.loader.exec_module(module)
    except BaseException:
        del sys.modules[name]
        raise
    return module


# -- 3. exit ---------------------------------------------------------------------------------
def _finalize_at_exit(resources: Path, model_identifier: str):
    import atexit
    import ctypes

    binary = resources.parent / "binaries" / "linux64" / f"{model_identifier}.so"
    if sys.platform.startswith("linux") and binary.is_file():
        finalize = getattr(ctypes.CDLL(str(binary)), "finalizePythonInterpreter", None)
        if finalize is not None and str(binary) not in _finalizers:
            _finalizers[str(binary)] = finalize
            atexit.register(finalize)
