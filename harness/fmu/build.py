"""Build the SSMM FMUs (the command is ``ssmm build [--out build] [--no-validate] [names...]``).

Every ``fmu_src/ssmm_*.py`` script holds one pythonfmu ``Fmi2Slave`` class. For each script
:func:`build_fmu`

1. imports the script and finds its slave class (clear :class:`BuildError` if it is missing,
   broken or ambiguous);
2. stages a clean copy of the ``ssmm_core`` package (no caches), a ``requirements.txt``
   (numpy, scipy, numba: what ``pythonfmu deploy`` installs), the private helper modules
   ``_*.py`` next to the script (e.g. ``fmu_src/_slave_base.py``) and ``ssmm_fmu.json``, the
   manifest ``fmu_src/_fmu_bundle.py`` reads (the digest of the bundled Python code, its
   private import name; the Python it was built with; version and generation tool); all of
   them end up in the FMU's ``resources`` folder (on ``sys.path`` when the FMU runs);
3. writes ``documentation/index.html`` (:mod:`harness.fmu.description`) from the model
   description of an instance of the slave: ``SsmmSlave.to_xml`` completes pythonfmu's with
   the units and dependencies each variable declared when it was registered, and names every
   incomplete variable (a :class:`BuildError` here);
4. builds the FMU with ``pythonfmu.builder.FmuBuilder.build_FMU`` (which writes the model
   description from the same ``to_xml``, and the slave's ``FMI_OPTIONS`` capability flags);
5. installs the native loader (:mod:`harness.fmu.native`: the FMU then loads in C/C++ hosts too)
   and drops the binaries of platforms the tests do not run (:data:`TESTED_PLATFORMS`),
   dating every entry :data:`ZIP_DATE`: with the GUID derived from the sources digest and no
   build time in the model description (``fmu_src/_model_description.py``), identical sources
   give a byte-identical archive up to this step;
6. runs ``fmpy.validation.validate_fmu`` and fails on any problem;
7. ships the compiled code (:func:`ship_compiled_code`): a fresh process instantiates and steps
   the FMU as a host would, which compiles its numba kernels into the per-user copy of its core,
   and that cache goes into the FMU (``resources/ssmm_compiled/``), so the FMU's first
   instantiation on a machine with the build's CPU loads it instead of compiling for minutes.

:func:`build_all` (``ssmm build``) starts step 7 of each FMU as soon as it is built, in worker
processes (:mod:`harness.fmu.compiles`), the longest first, and validates the FMUs while they
compile.

``names`` on the command line select scripts: ``drivetrain``, ``ssmm_drivetrain`` or a path.
"""
from __future__ import annotations

import contextlib
import hashlib
import importlib.util
import inspect
import io
import json
import os
import shutil
import sys
import tempfile
import threading
import time
import zipfile
from pathlib import Path

import ssmm_core  # the repo's package: imported before any build puts a staging copy on sys.path

from harness.fmu import compiles, description, fmi3, native
from harness.fmu.progress import terminal_size

REPO = Path(__file__).resolve().parents[2]  # a checkout, or site-packages of an installed wheel
FMU_SRC = REPO / "fmu_src"  # in the wheel too (pyproject.toml)
CORE_DIR = Path(ssmm_core.__file__).resolve().parent


def _cache_root() -> Path:
    """The per-user cache: $SSMM_CACHE_DIR, else $XDG_CACHE_HOME/ssmm, else ~/.cache/ssmm (as the
    FMUs' own copy of the core, fmu_src/_fmu_bundle.py)."""
    if os.environ.get("SSMM_CACHE_DIR"):
        return Path(os.environ["SSMM_CACHE_DIR"])
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "ssmm"


def fmi_dir(fmu_dir, fmi: int = 2) -> Path:
    """The folder of the FMI ``fmi`` FMUs of the FMU folder ``fmu_dir``: itself for FMI 2.0, its
    subfolder ``fmi3/`` for FMI 3.0 (the FMUs have the same names in both versions)."""
    return Path(fmu_dir) if fmi == 2 else Path(fmu_dir) / fmi3.SUBFOLDER


def default_fmu_dir(machine=None) -> Path:
    """Where the FMUs of ``machine`` (a name, a file, a ``ssmm_core.parsers.machine.Machine``; None:
    the default Cat 262C) go by default: build/ of a checkout; for an installed package, a
    folder of the per-user cache per ssmm version (never inside the Python installation); the
    FMUs of another machine than the default in a subfolder named after its file
    (build/<machine>/)."""
    if (REPO / "pyproject.toml").is_file() and (REPO / "fmu_src").is_dir():
        root = REPO / "build"
    else:
        root = _cache_root() / "fmus" / _project_version()
    if machine is None:
        return root
    from ssmm_core.parsers import machine as machines

    m = machines.load(machine)
    return root if m.path == machines.resolve(None) else root / m.key
#: runtime requirements written to resources/requirements.txt (read by ``pythonfmu deploy``)
REQUIREMENTS = ("numpy>=1.24", "scipy>=1.10", "numba>=0.68,<0.69")  # numba: pyproject.toml's pin
MANIFEST = "ssmm_fmu.json"  # the name fmu_src/_fmu_bundle.py reads
COMPILED = "ssmm_compiled.json"  # beside the shipped compiled code (fmu_src/_fmu_bundle.py reads it)
#: the folder of resources/ the compiled code is shipped in: not ssmm_core/__pycache__, where a
#: plain "import ssmm_core" of the resources folder (pythonfmu puts it on a Python host's sys.path)
#: would find numba's cache of the FMU's private ssmm_core_<digest> and fail to load it
SHIPPED = "ssmm_compiled"
#: the manifest's key of the start values of the first instantiation's split (harness.fmu.compiles)
SPLIT = compiles.SPLIT

__all__ = ["BuildError", "build_fmu", "build_all", "find_scripts", "helper_modules",
           "load_slave_class", "BuildProgress", "build_estimate", "recorded_build_times"]


class BuildError(RuntimeError):
    """An FMU could not be built; the message names the script and the cause."""


def _project_version() -> str:
    """ssmm's version (the installed distribution's; 0.1.0 from a bare source tree)."""
    try:
        from importlib.metadata import version
        return version("ssmm")
    except Exception:  # noqa: BLE001 - not installed: run from the source tree
        return "0.1.0"


def find_scripts(names=None) -> list[Path]:
    """The FMU scripts to build: all ``fmu_src/ssmm_*.py``, or those selected by ``names``."""
    available = sorted(FMU_SRC.glob("ssmm_*.py"))
    if not names:
        if not available:
            raise BuildError(f"no FMU scripts fmu_src/ssmm_*.py in {FMU_SRC}")
        return available
    out = []
    for name in names:
        p = Path(name)
        if p.suffix == ".py" and p.exists():
            out.append(p.resolve())
            continue
        stem = name if name.startswith("ssmm_") else f"ssmm_{name}"
        cand = FMU_SRC / f"{stem}.py"
        if not cand.exists():
            have = ", ".join(s.stem for s in available) or "none"
            raise BuildError(f"no FMU script {cand} for {name!r} (available: {have})")
        out.append(cand)
    return out


def load_slave_class(script: Path):
    """Import ``script`` under a private module name; return (slave class, module docstring)."""
    from pythonfmu import Fmi2Slave

    script = Path(script).resolve()
    if not script.is_file():
        raise BuildError(f"FMU script {script} does not exist")
    if script.suffix != ".py":
        raise BuildError(f"FMU script {script} is not a .py file")
    mod_name = f"_ssmm_build_{script.stem}"
    spec = importlib.util.spec_from_file_location(mod_name, script)
    module = importlib.util.module_from_spec(spec)
    sys.path.insert(0, str(script.parent))  # helper modules next to the script
    try:
        spec.loader.exec_module(module)
    except Exception as exc:  # noqa: BLE001
        raise BuildError(f"{script.name}: importing the script failed: {exc!r}") from exc
    finally:
        sys.path.remove(str(script.parent))
    classes = [obj for _, obj in inspect.getmembers(module, inspect.isclass)
               if issubclass(obj, Fmi2Slave) and obj is not Fmi2Slave
               and obj.__module__ == mod_name and not inspect.isabstract(obj)]
    if len(classes) != 1:
        found = ", ".join(c.__name__ for c in classes) or "none"
        raise BuildError(f"{script.name}: expected exactly one concrete Fmi2Slave subclass, found {found}")
    return classes[0], module.__doc__


def helper_modules(script: Path) -> list[Path]:
    """Private helper modules ``_*.py`` next to ``script`` (e.g. a common slave base class):
    bundled into every FMU's resources folder beside the script."""
    return sorted(p for p in Path(script).resolve().parent.glob("_*.py")
                  if not p.name.startswith("__") and p.resolve() != Path(script).resolve())


#: the FMU's entry script, in place of the script: it only binds the slave class defined in the
#: script, bundled as ``_slave_<stem>.py`` (``_fmu_bundle.slave_class`` says why)
_ENTRY_SCRIPT = '''{docstring}
import os
import sys

if os.path.dirname(os.path.abspath(__file__)) not in sys.path:  # pythonfmu runs this at every instantiation
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _fmu_bundle import slave_class  # noqa: E402 - standard library only

{name} = slave_class(__file__, {name!r})
'''


def _entry_script(tmp: Path, script: Path, cls, module_doc) -> tuple[Path, Path]:
    """(entry script, the script as ``_slave_<stem>.py``) staged in ``tmp/entry``."""
    folder = tmp / "entry"
    folder.mkdir()
    entry = folder / script.name
    entry.write_text(_ENTRY_SCRIPT.format(docstring=repr(module_doc or cls.__doc__ or ""), name=cls.__name__),
                     encoding="utf-8")
    body = folder / f"_slave_{script.stem}.py"
    shutil.copy2(script, body)
    return entry, body


def _stage(tmp: Path, script: Path, manifest: dict, machine=None) -> list[Path]:
    """Stage the project files of ``script``'s FMU for ``machine`` (None: the default) in
    ``tmp``: the bundled core and helpers and the machine file as ``ssmm_machine.toml`` (what
    the FMU's variables are declared from, ``ssmm_core.parsers.machine.in_resources``); the manifest
    gets the digest of the others (the manifest itself is not part of it) and the machine."""
    from ssmm_core.parsers import machine as machines

    m = machines.load(machine)
    core = tmp / "ssmm_core"
    shutil.copytree(CORE_DIR, core, ignore=shutil.ignore_patterns(
        "__pycache__", "*.pyc", "*.nbi", "*.nbc", "*.so.tmp"))
    req = tmp / "requirements.txt"
    req.write_text("\n".join(REQUIREMENTS) + "\n", encoding="utf-8")
    machine_file = tmp / machines.RESOURCE_NAME
    machine_file.write_text(m.text, encoding="utf-8")
    files = [core, req, machine_file, *helper_modules(script)]
    digest = _digest([script, *files])
    (tmp / MANIFEST).write_text(json.dumps({**manifest, "digest": digest, "script": script.stem,
                                            "machine": m.key, "machine_name": m.name,
                                            "sources": _sources_digest(digest)}, indent=1), encoding="utf-8")
    return [*files, tmp / MANIFEST]


def _sources_digest(bundle_digest: str) -> str:
    """16 hex digits over everything an FMU is made of: its bundled code (``bundle_digest``), the
    native loader's source and the build code itself. An FMU whose manifest has another value is
    out of date (:func:`outdated`)."""
    h = hashlib.sha256(bundle_digest.encode())
    for path in (native.LOADER_SOURCE, Path(__file__), Path(native.__file__), Path(description.__file__)):
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


def current_sources(script: Path, machine=None) -> str:
    """The sources digest an FMU built from ``script`` for ``machine`` now would have."""
    with tempfile.TemporaryDirectory(prefix="ssmm_digest_") as tmp:
        _stage(Path(tmp), Path(script).resolve(), {}, machine)
        return json.loads((Path(tmp) / MANIFEST).read_text(encoding="utf-8"))["sources"]


def outdated(fmu_dir, fmu_names, machine=None, fmi: int = 2) -> dict:
    """The FMUs of ``fmu_names`` in ``fmu_dir`` that must be (re)built for ``machine`` (None: the
    default) in FMI version ``fmi``, with the reason: missing, unreadable, of the other FMI version,
    or built from other sources than those here (an edit, a pull, another version, another machine file)."""
    reasons = {}
    for name in fmu_names:
        path = Path(fmu_dir) / name
        try:
            with zipfile.ZipFile(path) as zf:
                manifest = json.loads(zf.read(f"resources/{MANIFEST}"))
            script = FMU_SRC / f"{manifest['script']}.py"
            if not script.is_file():
                reasons[name] = f"its script {script.name} is gone"
            elif int(manifest.get("fmi", 2)) != fmi:
                reasons[name] = f"an FMI {manifest.get('fmi', 2)} FMU, not FMI {fmi}"
            elif manifest.get("sources") != _expected_sources(script, machine, fmi):
                reasons[name] = ("built for another machine" if manifest.get("machine") not in (None, _key(machine))
                                 else "built from other sources than these")
        except FileNotFoundError:
            reasons[name] = "missing"
        except KeyError:
            reasons[name] = "built by an earlier ssmm (no record of its sources)"
        except (OSError, ValueError, zipfile.BadZipFile) as exc:
            reasons[name] = f"unreadable ({exc.__class__.__name__})"
    return reasons


def _expected_sources(script, machine, fmi: int) -> str:
    sources = current_sources(script, machine)
    return sources if fmi == 2 else fmi3.sources(sources)


def _key(machine) -> str:
    from ssmm_core.parsers import machine as machines

    return machines.load(machine).key


def build_fmu(script_path, out_dir=None, validate: bool = True, compiled: bool = True,
              portable: bool = False, machine=None, fmi: int = 2) -> Path:
    """Build one FMU of FMI version ``fmi`` from ``script_path`` for ``machine`` (a name or file;
    None: the default) into ``out_dir`` (default: :func:`default_fmu_dir` of the machine); return
    the .fmu path.
    ``compiled``: ship its compiled kernels (:func:`ship_compiled_code`; ``portable``: for a
    generic CPU too).

    Raises :class:`BuildError` naming the script when it is missing, cannot be imported, has no
    unique slave class, declares incomplete FMI data, fails to build, or does not validate.
    """
    out_dir = Path(default_fmu_dir(machine) if out_dir is None else out_dir)
    with _staging(out_dir) as stage:
        fmu = _build_validated(script_path, stage, validate, machine, fmi)
        if compiled:
            ship_compiled_code(fmu, portable)
        return _publish(fmu, out_dir)


#: the prefix of a build's staging folder inside the FMU folder (``.building-<pid>-<random>``)
STAGING_PREFIX = ".building-"


@contextlib.contextmanager
def _staging(out_dir: Path):
    """A folder inside ``out_dir`` (same file system: the rename is atomic) where FMUs are built,
    removed afterwards; staging folders of builds whose process is gone (killed) are removed first."""
    out_dir.mkdir(parents=True, exist_ok=True)
    for old in out_dir.glob(f"{STAGING_PREFIX}*"):
        pid = old.name[len(STAGING_PREFIX):].split("-")[0]
        if pid.isdigit() and not _alive(int(pid)):
            shutil.rmtree(old, ignore_errors=True)
    stage = Path(tempfile.mkdtemp(prefix=f"{STAGING_PREFIX}{os.getpid()}-", dir=out_dir))
    try:
        yield stage
    finally:
        shutil.rmtree(stage, ignore_errors=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's
        return True
    return True


def _publish(fmu: Path, out_dir: Path) -> Path:
    """Move a complete FMU (built, validated, its compiled code packed) from its staging folder
    to ``out_dir`` under its own name, in one rename: an FMU in the folder is always complete,
    so a build killed before the end leaves none that :func:`outdated` would take as up to date."""
    target = out_dir / fmu.name
    os.replace(fmu, target)
    return target


def _build_validated(script_path, out_dir: Path, validate: bool, machine=None, fmi: int = 2, loaders=None) -> Path:
    """Build one FMU of FMI version ``fmi`` into ``out_dir`` (a staging folder) and validate it; no
    compiled code yet. An FMI 3.0 FMU is made from the validated FMI 2.0 one (:mod:`harness.fmu.fmi3`).
    ``loaders``: the native loaders compiled so far in this build (:func:`_loader`)."""
    fmu2 = _build_validated2(script_path, out_dir, validate, machine, loaders)
    if fmi == 2:
        return fmu2
    try:
        fmu = fmi3.convert(fmu2, out_dir / fmi3.SUBFOLDER, ZIP_DATE)
    except (fmi3.Fmi3Error, native.LoaderError) as exc:
        raise BuildError(f"{Path(script_path).name}: FMI 3.0: {exc}") from exc
    if validate:
        _validate(Path(script_path), fmu)
    return fmu


def _validate(script: Path, fmu: Path):
    from fmpy.validation import validate_fmu

    problems = validate_fmu(str(fmu))
    if problems:
        raise BuildError(f"{script.name}: fmpy validation of {fmu.name} failed:\n  " + "\n  ".join(problems))


def _validate_built(script_path, fmu: Path, out_dir: Path, fmi: int = 2):
    """Validate ``fmu``, built by :func:`_build_validated` into ``out_dir`` without validation (for
    FMI 3.0, the FMI 2.0 FMU it was made from too)."""
    for built in ([out_dir / fmu.name] if fmi == 3 else []) + [fmu]:
        _validate(Path(script_path), built)


def _build_validated2(script_path, out_dir: Path, validate: bool, machine=None, loaders=None) -> Path:
    script = Path(script_path).resolve()
    saved_path = list(sys.path)
    saved_modules = set(sys.modules)
    try:
        fmu = _build(script, Path(out_dir), machine, loaders)
    finally:
        # pythonfmu imports the script by its bare name and prepends paths: undo both (and drop
        # helper modules and the staged copy's private ssmm_core_<digest>, _slave_base_<digest>
        # first imported here), so an FMU loaded later in this process imports its own resources copy
        sys.path[:] = saved_path
        private = {script.stem, *(h.stem for h in helper_modules(script))}
        for name in set(sys.modules) - saved_modules:
            top = name.split(".")[0]
            if top in private or top.startswith(("ssmm_core_", "_slave_base_", "_slave_")):
                del sys.modules[name]
    if validate:
        _validate(script, fmu)
    return fmu


def ship_compiled_code(fmu: Path, portable: bool = False) -> int:
    """Compile ``fmu``'s kernels as its first instantiation does, and pack numba's cache of them
    into the FMU with a ``ssmm_compiled.json`` (CPU, numba version, compile time); return the
    number of cache files shipped (0: the FMU has no compiled code, or the core was not cached).
    ``portable``: compile them a second time for a generic x86-64 CPU (``NUMBA_CPU_NAME=generic``),
    which a machine with another CPU loads instead of compiling (``_fmu_bundle``).

    The cache fits the same code only: numba keys it on the source file's contents (0.68+) and
    the function's module, which is the FMU's private ``ssmm_core_<digest>`` in any host; and on
    the CPU: another CPU without the generic code compiles once (the FMU's log says so)."""
    with zipfile.ZipFile(fmu) as zf:
        manifest = json.loads(zf.read(f"resources/{MANIFEST}"))
        if any(n.startswith(f"resources/{SHIPPED}/") for n in zf.namelist()):
            return 0  # shipped already
    with tempfile.TemporaryDirectory(prefix="ssmm_compile_") as tmp:
        unzip = _extracted(fmu, Path(tmp) / "fmu")
        runs = {target: _first_instantiations(fmu, unzip, manifest, target)
                for target in ("host", "generic")[:1 + portable]}
        return _pack(fmu, runs)


def _extracted(fmu: Path, unzip: Path) -> Path:
    with zipfile.ZipFile(fmu) as zf:
        zf.extractall(unzip)
    return unzip


def _pack(fmu: Path, runs: dict) -> int:
    """Pack numba's cache of the core copy the first instantiations ``runs`` compiled ({"host":
    (wall seconds, folder of the core copy)}, and "generic" the same for a portable build) into
    ``fmu``, with its ``ssmm_compiled.json``; the number of cache files (0: none)."""
    from importlib.metadata import version

    from llvmlite import binding

    core = runs["host"][1]  # numba caches each module's functions in its folder's __pycache__
    files = sorted(f for f in core.rglob("__pycache__/*") if f.suffix in (".nbi", ".nbc"))
    if not files:
        return 0
    portable = "generic" in runs
    info = {"cpu": binding.get_host_cpu_name(), "cpu_features": binding.get_host_cpu_features().flatten(),
            "numba": version("numba"), "compile_seconds": round(runs["host"][0], 1),
            "generic": portable, "generic_compile_seconds": round(runs["generic"][0], 1) if portable else None}
    with zipfile.ZipFile(fmu, "a", zipfile.ZIP_DEFLATED) as zf:
        for f in files:  # a subpackage's (ssmm_core/kernels/) in a folder of its name
            zf.write(f, f"resources/{SHIPPED}/{(f.parent.parent.relative_to(core) / f.name).as_posix()}")
        zf.writestr(f"resources/{SHIPPED}/{COMPILED}", json.dumps(info, indent=1))
    return len(files)


def _first_instantiations(fmu: Path, unzip: Path, manifest: dict, cpu_name: str) -> tuple[float, Path]:
    """(wall seconds, folder of the core copy) of the first instantiation of the extracted FMU in
    fresh processes, which compile its kernels into that copy's numba cache, for this CPU
    ("host") or for ``cpu_name`` (numba's NUMBA_CPU_NAME): its jobs (:func:`harness.fmu.
    compiles.jobs`; the plant's steps started with its split's start values)."""
    try:
        return compiles.run(compiles.jobs(unzip, manifest), cpu_name)
    except compiles.CompileError as exc:
        raise BuildError(_compile_failed(fmu, cpu_name, exc)) from None


def _compile_failed(fmu: Path, cpu_name: str, exc) -> str:
    return f"{fmu.name}: its first instantiation failed while compiling its kernels for the {cpu_name} CPU:\n{exc}"


def _build(script: Path, out_dir: Path, machine=None, loaders=None) -> Path:
    from pythonfmu.builder import FmuBuilder

    cls, module_doc = load_slave_class(script)
    if not any(base.__name__ == "SsmmSlave" for base in cls.__mro__):
        raise BuildError(f"{script.name}: {cls.__name__} does not derive from SsmmSlave "
                         "(fmu_src/_slave_base.py), whose to_xml writes the units and dependencies")
    version = _project_version()
    python = native.python_record()
    try:
        loader = _loader(python, {} if loaders is None else loaders)
    except native.LoaderError as exc:
        raise BuildError(f"{script.name}: {exc}") from exc
    manifest = {"model_identifier": cls.__name__,  # pythonfmu's modelIdentifier is the class name
                "loader": loader is not None, "python": python, "version": version,
                "generation_tool": f"ssmm harness.fmu.build {version}",
                SPLIT: getattr(cls, "SPLIT_FIRST_INSTANTIATION", None),
                compiles.AHEAD: list(getattr(cls, "COMPILED_AHEAD", ()))}
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="ssmm_fmu_") as tmp:
        project_files = _stage(Path(tmp), script, manifest, machine)
        docs = Path(tmp, "documentation")
        docs.mkdir()
        try:  # the model description as pythonfmu will write it: strict, names what is missing
            xml = cls(instance_name="documentation", resources=tmp).to_xml()
        except Exception as exc:  # noqa: BLE001
            raise BuildError(f"{script.name}: {exc}") from exc
        (docs / "index.html").write_text(description.documentation_html(
            xml, description.documentation_text(cls, module_doc)), encoding="utf-8")
        entry, body = _entry_script(Path(tmp), script, cls, module_doc)
        for f in project_files:  # the entry script imports what sits beside it
            (shutil.copytree if f.is_dir() else shutil.copy2)(f, entry.parent / f.name)
        try:
            fmu = Path(FmuBuilder.build_FMU(entry, dest=out_dir, project_files=[*project_files, body],
                                            documentation_folder=docs,
                                            **getattr(cls, "FMI_OPTIONS", {})))
        except Exception as exc:  # noqa: BLE001
            raise BuildError(f"{script.name}: pythonfmu build failed: {exc!r}") from exc
    _install_loader(fmu, cls.__name__, loader)
    if loader is None:
        print(f"warning: {script.name}: no C compiler (cc, gcc, clang, $CC or 'pip install ziglang'): "
              f"{fmu.name} keeps pythonfmu's binary and loads only in Python hosts such as fmpy",
              file=sys.stderr)
    if not python["libpython"]:
        print(f"warning: this Python has no shared libpython: {fmu.name} runs in C/C++ hosts only "
              "with SSMM_LIBPYTHON set to a libpython of the same version", file=sys.stderr)
    return fmu


def _loader(python: dict, loaders: dict) -> bytes | None:
    """The native loader for ``python`` (:func:`harness.fmu.native.compile_loader`), compiled once
    per build: ``loaders`` keeps it ({python record as JSON: its Future}) for the build's other
    FMUs (:func:`_compiling_loader`)."""
    key = json.dumps(python, sort_keys=True)
    if key not in loaders:
        loaders[key] = _compiling_loader(python)
    return loaders[key].result()


def _compiling_loader(python: dict):
    """A Future of :func:`harness.fmu.native.compile_loader` of ``python``, compiled in a thread:
    the C compiler, a process of its own, runs while the first FMU's script is imported."""
    from concurrent.futures import Future

    future = Future()

    def run():
        try:
            future.set_result(native.compile_loader(python))
        except BaseException as exc:  # noqa: BLE001 - the build raises it (a LoaderError)
            future.set_exception(exc)
    threading.Thread(target=run, daemon=True).start()
    return future


#: the date of every entry of a built FMU's archive (zip's earliest): not the build's time
ZIP_DATE = (1980, 1, 1, 0, 0, 0)
#: the FMI platforms whose binary the test suite builds and runs (docs/fmu-guide.md, "Platforms"):
#: the archive keeps these binaries/ folders only (pythonfmu also packs a win64 wrapper, never run
#: here, which made every tool list win64 as supported)
TESTED_PLATFORMS = ("linux64",)


def _tested_platform(filename: str) -> bool:
    """Whether an archive entry is outside binaries/ or in a :data:`TESTED_PLATFORMS` folder."""
    parts = filename.split("/")
    return parts[0] != "binaries" or len(parts) < 3 or parts[1] in TESTED_PLATFORMS


def _install_loader(fmu: Path, identifier: str, loader: bytes | None):
    """Put the native loader (None: no C compiler, none) where pythonfmu put its wrapper binary,
    and the wrapper beside it under the name the loader opens; drop the binaries of platforms
    not in :data:`TESTED_PLATFORMS`. The one edit of the finished archive: pythonfmu has no
    hook to choose the binaries it packs. Every entry gets the same date (:data:`ZIP_DATE`), so that
    identical sources give an identical archive until compiled code is packed into it."""
    binary = f"binaries/linux64/{identifier}.so"
    with zipfile.ZipFile(fmu) as zf:
        entries = [(info, zf.read(info)) for info in zf.infolist() if _tested_platform(info.filename)]
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as out:
        for info, data in entries:
            if info.filename == binary and loader is not None:
                info.filename = f"binaries/linux64/{native.WRAPPER_NAME}"
            info.compress_type = zipfile.ZIP_DEFLATED  # pythonfmu stores its entries uncompressed
            info.date_time = ZIP_DATE  # pythonfmu stamps the build's time
            out.writestr(info, data)
        if loader is not None:
            loader_info = zipfile.ZipInfo(binary, ZIP_DATE)
            loader_info.compress_type, loader_info.external_attr = zipfile.ZIP_DEFLATED, 0o600 << 16  # as writestr(name)
            out.writestr(loader_info, loader)
    fmu.write_bytes(buf.getvalue())


def _digest(paths) -> str:
    """16 hex digits of the SHA-256 of the bundled code and data (files and their names; not
    compiled caches). The data count: the FMU's copy of ``ssmm_core`` is cached per digest
    (``_fmu_bundle``), so an edited parameter file must give another digest, or the FMU would
    run the cached copy's old parameters."""
    h = hashlib.sha256()
    for path in paths:
        path = Path(path)
        files = sorted(path.rglob("*")) if path.is_dir() else [path]
        for f in files:
            if f.is_file() and "__pycache__" not in f.parts and f.suffix not in (".pyc", ".nbi", ".nbc"):
                h.update(str(f.relative_to(path.parent)).encode())
                h.update(f.read_bytes())
    return h.hexdigest()[:16]


def build_all(out_dir=None, names=None, validate: bool = True, portable: bool = False,
              machine=None, progress: bool = True, fmi: int = 2, also=()) -> list[Path]:
    """Build every ``fmu_src/ssmm_*.py`` (or the selected ones) for a machine, as ``ssmm build``,
    in FMI version ``fmi``.

    All scripts are attempted, the one whose compile is the longest first (:func:`_build_order`):
    each FMU's compile starts as soon as it is built, in worker processes (:mod:`harness.fmu.
    compiles`: the longest on a core of its own), while the next ones are built; the FMUs are
    validated while they compile. Each FMU is built in a staging folder and moved into
    ``out_dir`` once complete (:func:`_publish`).

    Parameters
    ----------
    out_dir : str or path-like, optional
        Where the FMUs go (None: :func:`default_fmu_dir` of the machine).
    names : list of str, optional
        The FMUs to build, e.g. ``["dynamics"]`` (None: all).
    validate : bool, optional
        Validate each built FMU with fmpy.
    portable : bool, optional
        Also ship the kernels compiled for a generic x86-64 CPU, which a machine with another
        CPU loads instead of compiling at its first instantiation (doubles the compile time).
    machine : str or path-like, optional
        A shipped machine's name or a machine file (None: the default).
    progress : bool, optional
        A bar on stderr (on a terminal only) against the estimate from the last build's times
        (:class:`BuildProgress`).
    fmi : int, optional
        The FMI version, 2 or 3 (3: the FMI 2.0 FMU rewritten, :mod:`harness.fmu.fmi3`).
    also : list of dict, optional
        :func:`harness.fmu.compiles.call_job` jobs run after the FMUs' compiles, in the workers
        (with one core to spare, in the worker beside the plant's: ``ssmm run`` compiles the
        host's code there, :func:`harness.cosim.warm.host_code_call`); the build waits for
        them. Their failures are not reported: they compile what a later process would
        otherwise compile itself.

    Returns
    -------
    list of Path
        The built ``.fmu`` files.

    Raises
    ------
    BuildError
        One or more FMUs failed; it lists every failure (those that did build are left in
        ``out_dir``).
    """
    out_dir = Path(default_fmu_dir(machine) if out_dir is None else out_dir)
    listed = find_scripts(names)
    scripts = _build_order(listed, recorded_build_times())
    bar = BuildProgress([s.stem for s in listed], enabled=progress)
    python = native.python_record()  # the native loader's, compiled once for the build (_loader)
    built, errors, staged, loaders = [], [], {}, {json.dumps(python, sort_keys=True): _compiling_loader(python)}
    try:
        with _staging(out_dir) as stage, tempfile.TemporaryDirectory(prefix="ssmm_compile_") as tmp:
            pipeline = _Pipeline(bar, Path(tmp), portable)
            try:
                for script in scripts:
                    try:
                        staged[script] = bar.timed(script.stem, "build", _build_validated, script, stage, False,
                                                   machine, fmi, loaders)
                    except BuildError as exc:
                        errors.append(str(exc))
                        continue
                    pipeline.start(script.stem, staged[script])
                calls = [pipeline.compiles.submit(job) for job in also]
                pipeline.close()
                if validate:  # all of them while they compile
                    _each(staged, errors, lambda script, fmu: bar.timed(script.stem, "validate", _validate_built,
                                                                        script, fmu, stage, fmi))
                _each(staged, errors, lambda script, fmu: pipeline.finish(fmu))
                built = [_publish(staged[s], out_dir) for s in listed if s in staged]
                for call in calls:
                    call.exception()  # waited for; a failure only costs its compile later
            finally:
                pipeline.stop()
    finally:
        bar.close(ok={s.stem for s in listed if s in staged and (out_dir / staged[s].name) in built})
    if errors:
        raise BuildError("FMU build failed:\n" + "\n".join(errors)
                         + (f"\nbuilt: {', '.join(p.name for p in built)}" if built else ""))
    return built


def _each(staged: dict, errors: list, step):
    """``step(script, fmu)`` for each of the ``staged`` FMUs ({script: FMU}); one that fails
    (BuildError) is dropped from ``staged``, its error added to ``errors``."""
    for script, fmu in list(staged.items()):
        try:
            step(script, fmu)
        except BuildError as exc:
            errors.append(str(exc))
            del staged[script]


def _build_order(scripts, times) -> list:
    """``scripts`` in the order to build them in, the longest compile first (it then runs while
    the others are built), by their recorded ``times`` ({script stem: {"compile": s}}); without
    a record, those whose first instantiation is split (the plant's, the longest) first."""
    return sorted(scripts, key=lambda s: (-times.get(s.stem, {}).get("compile", 0.0), not _splits(s)))


def _splits(script: Path) -> bool:
    """Whether the slave class of ``script`` splits its first instantiation (a class attribute
    ``SPLIT_FIRST_INSTANTIATION`` other than None: the plant's), read from its source: the
    build imports the script only when it builds it."""
    import ast

    for node in ast.walk(ast.parse(Path(script).read_text(encoding="utf-8"))):
        if isinstance(node, ast.ClassDef):
            for item in node.body:
                if (isinstance(item, ast.Assign) and any(getattr(t, "id", None) == "SPLIT_FIRST_INSTANTIATION"
                                                         for t in item.targets)
                        and not (isinstance(item.value, ast.Constant) and item.value.value is None)):
                    return True
    return False


class _Pipeline:
    """The compiles of :func:`build_all`'s FMUs (:class:`harness.fmu.compiles.Compiles`), each
    started as soon as its FMU is built, from a copy extracted into ``tmp``; then packed into it
    (:meth:`finish`). The bar shows an FMU's compile from its first job's start to its last's end."""

    def __init__(self, bar, tmp: Path, portable: bool):
        self.bar, self.tmp, self.portable = bar, tmp, portable
        self.compiles = compiles.Compiles(on_start=self._started, eager=True)
        self.fmus, self.lock = {}, threading.Lock()  # FMU path -> what its compile is

    def start(self, stem: str, fmu: Path):
        with zipfile.ZipFile(fmu) as zf:
            manifest = json.loads(zf.read(f"resources/{MANIFEST}"))
        unzip = _extracted(fmu, self.tmp / stem)
        entry = self.fmus[str(fmu)] = {"stem": stem, "manifest": manifest, "unzip": unzip, "started": None,
                                       "ended": None, "done": threading.Event()}
        job_list = compiles.jobs(unzip, manifest)
        entry["left"] = len(job_list)  # before any can end
        entry["futures"] = [self.compiles.submit({**job, "build_fmu": str(fmu)}) for job in job_list]
        for future in entry["futures"]:
            future.add_done_callback(lambda _, e=entry: self._ended(e))

    def close(self):
        """No more FMUs."""
        self.compiles.close()

    def finish(self, fmu: Path):
        """Wait for ``fmu``'s compiles and pack their code into it (a portable build: compiled for
        the generic CPU then, apart); BuildError if one failed."""
        entry = self.fmus[str(fmu)]
        try:
            results = [f.result() for f in entry["futures"]]
        except compiles.CompileError as exc:
            raise BuildError(_compile_failed(fmu, "host", exc)) from None
        entry["done"].wait()  # a Future's waiters wake before its callbacks (_ended) have run
        runs = {"host": (entry["ended"] - entry["started"], results[0][1])}
        if self.portable:
            runs["generic"] = self.bar.timed(entry["stem"], "compile", _first_instantiations, fmu, entry["unzip"],
                                             entry["manifest"], "generic")
        _pack(fmu, runs)

    def stop(self):
        """End the workers (at once, if a build failed or was interrupted)."""
        self.compiles.stop()

    def _started(self, job):
        if "build_fmu" not in job:  # a call job (build_all's ``also``)
            return
        entry = self.fmus[job["build_fmu"]]
        with self.lock:
            first, entry["started"] = entry["started"] is None, entry["started"] or time.perf_counter()
        if first:
            self.bar.begin(entry["stem"], "compile")

    def _ended(self, entry):
        with self.lock:
            entry["left"] -= 1
            last = entry["left"] == 0
            if last:
                entry["ended"] = time.perf_counter()
                entry["started"] = entry["started"] or entry["ended"]  # a worker that died before starting
        if last:
            try:
                self.bar.end(entry["stem"], "compile", entry["ended"] - entry["started"])
            finally:
                entry["done"].set()


#: the per-user record of the last build's seconds per FMU (build, compile), in the cache folder
BUILD_TIMES = "build_times.json"
#: s between redraws of the build's progress bar
BUILD_TICK = 1.0


def recorded_build_times() -> dict:
    """{FMU script stem: {"build": s, "compile": s}} of the last builds ({} before the first)."""
    try:
        return json.loads((_cache_root() / BUILD_TIMES).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}


def build_estimate(stems, times=None, workers=None) -> float | None:
    """Wall seconds a build of the FMUs ``stems`` should take from the recorded ``times`` (None:
    :func:`recorded_build_times`), as :func:`build_all` runs it on ``workers`` cores (None: this
    machine's): the longest compile starts after its FMU's build, on a core of its own, while the
    others' builds and validations, then the rest of the compiles, share the other cores (one
    core: all of it one after the other); None if one of them was never built here."""
    times = recorded_build_times() if times is None else times
    if not stems or any(s not in times for s in stems):
        return None
    first, *rest = sorted(stems, key=lambda s: -times[s].get("compile", 0.0))
    before = {s: times[s].get("build", 0.0) + times[s].get("validate", 0.0) for s in stems}
    others = sum(before[s] for s in stems) + sum(times[s].get("compile", 0.0) for s in rest)
    workers = workers or os.cpu_count() or 1
    if workers == 1:
        return others + times[first].get("compile", 0.0)
    return max(times[first].get("build", 0.0) + times[first].get("compile", 0.0), others / (workers - 1))


class BuildProgress:
    """A build's progress on stderr (a tqdm bar, on a terminal only): wall seconds against the
    estimate of :func:`build_estimate`, the FMUs being built or compiled and their last times;
    "first build: a few minutes" with no record. Records the times of this build on close."""

    def __init__(self, stems, enabled=True, stream=None):
        from tqdm import tqdm

        self.stems, self.last, self.times = list(stems), recorded_build_times(), {}
        self.active, self.lock, self.t0 = {}, threading.Lock(), time.perf_counter()
        self.estimate = build_estimate(self.stems, self.last)
        stream = sys.stderr if stream is None else stream
        desc = f"building {len(self.stems)} FMU(s)" + ("" if self.estimate else " (first build: a few minutes)")
        self.bar = tqdm(total=round(self.estimate) if self.estimate else None, desc=desc, file=stream,
                        disable=None if enabled else True, leave=True, **terminal_size(stream),
                        bar_format=("{desc} {bar:20} {n:.0f}/{total:.0f} s, ETA {remaining}{postfix}" if self.estimate
                                    else "{desc} {elapsed}{postfix}"))
        self.done = threading.Event()
        self.ticker = threading.Thread(target=self._tick, daemon=True)
        if not self.bar.disable:
            self.ticker.start()

    def timed(self, stem, phase, func, *args):
        """``func(*args)``, shown as ``phase`` ("build", "validate" or "compile") of FMU ``stem``
        and timed (added to the phase's earlier time in this build)."""
        self.begin(stem, phase)
        started = time.perf_counter()
        try:
            return func(*args)
        finally:
            self.end(stem, phase, time.perf_counter() - started)

    def begin(self, stem, phase):
        """Show ``phase`` of FMU ``stem`` as under way (:meth:`end` ends it)."""
        with self.lock:
            self.active[(stem, phase)] = True

    def end(self, stem, phase, seconds: float):
        """``phase`` of ``stem`` is over; it took ``seconds`` (wall, added to its time)."""
        with self.lock:
            record = self.times.setdefault(stem, {})
            record[phase] = round(record.get(phase, 0.0) + seconds, 1)
            self.active.pop((stem, phase), None)

    def _state(self) -> str:
        """What is being built or compiled now, each with its last time: "compile plant ~74 s"."""
        with self.lock:
            busy = [f"{phase} {stem.removeprefix('ssmm_')}" + (f" ~{self.last[stem][phase]:.0f} s"
                                                               if phase in self.last.get(stem, {}) else "")
                    for stem, phase in self.active]
        return ", ".join(busy)

    def _tick(self):
        while not self.done.wait(BUILD_TICK):
            elapsed = time.perf_counter() - self.t0
            self.bar.n = min(elapsed, 0.99 * self.bar.total) if self.bar.total else elapsed
            self.bar.set_postfix_str(self._state(), refresh=True)

    def close(self, ok=()):
        """End the bar at the build's wall time; record the times of the FMUs in ``ok`` (built)."""
        self.done.set()
        if self.ticker.is_alive():
            self.ticker.join()
        elapsed = time.perf_counter() - self.t0
        if not self.bar.disable:
            self.bar.total = self.bar.total and round(elapsed)  # a full bar: the build's time
            self.bar.n = round(elapsed)
            self.bar.set_postfix_str("done", refresh=False)
        self.bar.close()
        record = {**self.last, **{s: t for s, t in self.times.items() if s in ok and "compile" in t}}
        try:
            path = _cache_root() / BUILD_TIMES
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(record, indent=1, sort_keys=True), encoding="utf-8")
        except OSError:
            pass  # an estimate less next time, not a failed build
