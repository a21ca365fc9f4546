"""Build the SSMM FMUs: ``python -m harness.build [--out build] [names...]``.

Every ``fmu_src/ssmm_*.py`` script holds one pythonfmu ``Fmi2Slave`` class. For each script
:func:`build_fmu`

1. imports the script and finds its slave class (clear :class:`BuildError` if it is missing,
   broken or ambiguous);
2. stages a clean copy of the ``ssmm_core`` package (no caches), a ``requirements.txt``
   (numpy, scipy, numba: what ``pythonfmu deploy`` installs) and the private helper modules
   ``_*.py`` next to the script (e.g. ``fmu_src/_slave_base.py``), and builds the FMU with
   ``pythonfmu.builder.FmuBuilder.build_FMU``; all of them end up in the FMU's ``resources``
   folder (on ``sys.path`` when the FMU runs), where the slave script imports them from;
3. post-processes modelDescription.xml with :mod:`harness.fmi_description` from the slave's
   ``FMI_*`` class attributes (units, dependencies, initial unknowns, default experiment,
   capabilities, metadata) and adds ``documentation/index.html``;
4. installs the native loader (:mod:`harness.native`: the FMU then loads in C/C++ hosts too)
   and ``resources/ssmm_fmu.json``, the manifest ``fmu_src/_fmu_bundle.py`` reads: the digest
   of the bundled Python code (its private import name) and the Python it was built with;
5. runs ``fmpy.validation.validate_fmu`` and fails on any problem.

``names`` on the command line select scripts: ``drivetrain``, ``ssmm_drivetrain`` or a path.
"""
from __future__ import annotations

import argparse
import hashlib
import importlib.util
import inspect
import json
import shutil
import sys
import tempfile
from pathlib import Path

import ssmm_core  # the repo's package: imported before any build puts a staging copy on sys.path

from . import fmi_description, native

REPO = Path(__file__).resolve().parents[1]
FMU_SRC = REPO / "fmu_src"
CORE_DIR = Path(ssmm_core.__file__).resolve().parent
DEFAULT_OUT = REPO / "build"
#: runtime requirements written to resources/requirements.txt (read by ``pythonfmu deploy``)
REQUIREMENTS = ("numpy>=1.24", "scipy>=1.10", "numba>=0.58")

__all__ = ["BuildError", "build_fmu", "build_all", "find_scripts", "helper_modules",
           "load_slave_class", "main"]


class BuildError(RuntimeError):
    """An FMU could not be built; the message names the script and the cause."""


def _project_version() -> str:
    try:
        from importlib.metadata import version
        return version("ssmm")
    except Exception:  # noqa: BLE001
        return fmi_description.DEFAULT_META["version"]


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


def _stage(tmp: Path, script: Path) -> list[Path]:
    core = tmp / "ssmm_core"
    shutil.copytree(CORE_DIR, core, ignore=shutil.ignore_patterns(
        "__pycache__", "*.pyc", "*.nbi", "*.nbc", "*.so.tmp"))
    req = tmp / "requirements.txt"
    req.write_text("\n".join(REQUIREMENTS) + "\n")
    return [core, req, *helper_modules(script)]


def build_fmu(script_path, out_dir=DEFAULT_OUT, validate: bool = True) -> Path:
    """Build one FMU from ``script_path`` into ``out_dir``; return the .fmu path.

    Raises :class:`BuildError` naming the script when it is missing, cannot be imported, has no
    unique slave class, declares incomplete FMI data, fails to build, or does not validate.
    """
    script = Path(script_path).resolve()
    saved_path = list(sys.path)
    saved_modules = set(sys.modules)
    try:
        fmu = _build(script, Path(out_dir))
    finally:
        # pythonfmu imports the script by its bare name and prepends paths: undo both (and drop
        # helper modules first imported here), so an FMU loaded later in this process imports
        # its own resources copy
        sys.path[:] = saved_path
        private = {script.stem, *(h.stem for h in helper_modules(script))}
        for name in set(sys.modules) - saved_modules:
            if name.split(".")[0] in private:
                del sys.modules[name]
    if validate:
        from fmpy.validation import validate_fmu
        problems = validate_fmu(str(fmu))
        if problems:
            raise BuildError(f"{script.name}: fmpy validation of {fmu.name} failed:\n  "
                             + "\n  ".join(problems))
    return fmu


def _build(script: Path, out_dir: Path) -> Path:
    from pythonfmu.builder import FmuBuilder

    cls, module_doc = load_slave_class(script)
    meta = fmi_description.meta_from_class(cls, module_doc)
    version = _project_version()
    meta.attributes.setdefault("version", version)
    if meta.attributes.get("version") == fmi_description.DEFAULT_META["version"]:
        meta.attributes["version"] = version
    meta.generation_tool = f"ssmm harness.build {version}"
    python = native.python_record()
    try:
        loader = native.compile_loader(python)
    except native.LoaderError as exc:
        raise BuildError(f"{script.name}: {exc}") from exc
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="ssmm_fmu_") as tmp:
        project_files = _stage(Path(tmp), script)
        digest = _digest([script, *project_files])
        try:
            fmu = FmuBuilder.build_FMU(script, dest=out_dir, project_files=project_files,
                                       **meta.options)
        except Exception as exc:  # noqa: BLE001
            raise BuildError(f"{script.name}: pythonfmu build failed: {exc!r}") from exc
    fmu = Path(fmu)
    identifier = _model_identifier(fmu)
    manifest = {"model_identifier": identifier, "digest": digest, "loader": loader is not None,
                "python": python, "generation_tool": meta.generation_tool}
    extra = {"resources/ssmm_fmu.json": json.dumps(manifest, indent=1).encode()}
    rename = {}
    if loader is not None:
        binary = f"binaries/linux64/{identifier}.so"
        rename[binary] = f"binaries/linux64/{native.WRAPPER_NAME}"
        extra[binary] = loader
    else:
        print(f"warning: {script.name}: no C compiler (cc, gcc, clang, $CC or 'pip install ziglang'): "
              f"{fmu.name} keeps pythonfmu's binary and loads only in Python hosts such as fmpy",
              file=sys.stderr)
    if not python["libpython"]:
        print(f"warning: this Python has no shared libpython: {fmu.name} runs in C/C++ hosts only "
              "with SSMM_LIBPYTHON set to a libpython of the same version", file=sys.stderr)
    try:
        fmi_description.postprocess_fmu(fmu, meta, extra=extra, rename=rename)
    except fmi_description.DescriptionError as exc:
        fmu.unlink(missing_ok=True)
        raise BuildError(f"{script.name}: {exc}") from exc
    return fmu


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


def _model_identifier(fmu: Path) -> str:
    from fmpy import read_model_description

    return read_model_description(str(fmu)).coSimulation.modelIdentifier


def build_all(out_dir=DEFAULT_OUT, names=None, validate: bool = True) -> list[Path]:
    """Build every ``fmu_src/ssmm_*.py`` (or the selected ``names``); return the .fmu paths.

    All scripts are attempted; if any fails a :class:`BuildError` lists every failure (the
    FMUs that did build are left in ``out_dir``).
    """
    built, errors = [], []
    for script in find_scripts(names):
        try:
            built.append(build_fmu(script, out_dir, validate))
        except BuildError as exc:
            errors.append(str(exc))
    if errors:
        raise BuildError("FMU build failed:\n" + "\n".join(errors)
                         + (f"\nbuilt: {', '.join(p.name for p in built)}" if built else ""))
    return built


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m harness.build", description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(DEFAULT_OUT), help="output folder (default: build/)")
    parser.add_argument("--no-validate", action="store_true", help="skip fmpy validation")
    parser.add_argument("names", nargs="*", help="FMUs to build (default: every fmu_src/ssmm_*.py)")
    args = parser.parse_args(argv)
    try:
        for fmu in build_all(args.out, args.names, validate=not args.no_validate):
            print(fmu)
    except BuildError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
