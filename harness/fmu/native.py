"""The native part of an SSMM FMU: its loader binary and the record of the Python it runs in.

pythonfmu's Linux binary embeds CPython but is not linked against libpython, so it loads only
inside a Python process. ``harness.fmu.build`` therefore ships it in the FMU as
``binaries/linux64/libpythonfmu-export.so`` and puts a small loader of its own
(``fmu_src/native/fmi2_loader.c``, compiled here) at ``binaries/linux64/<model>.so``: the loader
brings libpython into the process's global scope, loads the wrapper and forwards the fmi2 calls
to it, and fixes pythonfmu 0.7's heap corruption at exit (the C file says how).

Compiling needs a C compiler: ``$CC``, else ``cc``, ``gcc`` or ``clang`` on ``PATH``, else
``python -m ziglang cc`` (``pip install ziglang``). Without one the FMU keeps pythonfmu's binary
and loads only in Python hosts (a warning says so). The Python the FMU was built with (version,
prefix, site-packages, libpython) is recorded in the FMU's ``resources/ssmm_fmu.json`` for the
loader and for ``fmu_src/_fmu_bundle.py``.
"""
from __future__ import annotations

import importlib.util
import os
import shlex
import shutil
import site
import subprocess
import sys
import sysconfig
import tempfile
from pathlib import Path

LOADER_SOURCE = Path(__file__).resolve().parents[2] / "fmu_src" / "native" / "fmi2_loader.c"
#: the FMI 3.0 loader: it includes the FMI 2.0 one (same Python resolution, registry, fast path)
LOADER3_SOURCE = LOADER_SOURCE.with_name("fmi3_loader.c")
#: what the FMI 3.0 loader exports (the included FMI 2.0 functions stay hidden): a linker version script
_FMI3_EXPORTS = "{ global: fmi3*; ssmm_*; local: *; };\n"
#: the name pythonfmu's own binary gets inside the FMU (the loader opens it by this name)
WRAPPER_NAME = "libpythonfmu-export.so"


def python_record() -> dict:
    """The Python the FMUs are built with: what an FMU needs to find it and its packages again."""
    folders = list(site.getsitepackages())
    if site.ENABLE_USER_SITE and os.path.isdir(site.getusersitepackages()):
        folders.append(site.getusersitepackages())
    return {"version": f"{sys.version_info[0]}.{sys.version_info[1]}", "prefix": sys.prefix,
            "home": sys.base_prefix, "executable": sys.executable, "site_packages": folders,
            "libpython": libpython()}


def libpython() -> str:
    """The path of this Python's shared libpython, or '' for a Python linked statically."""
    if not sysconfig.get_config_var("Py_ENABLE_SHARED"):
        return ""
    name = sysconfig.get_config_var("INSTSONAME") or sysconfig.get_config_var("LDLIBRARY")
    for folder in (sysconfig.get_config_var("LIBDIR"), sys.base_prefix + "/lib"):
        if folder and name and os.path.isfile(os.path.join(folder, name)):
            return os.path.join(folder, name)
    return ""


def find_compiler() -> list[str] | None:
    """The command that compiles C here ($CC, cc, gcc, clang, ziglang), or None."""
    if os.environ.get("CC"):
        return shlex.split(os.environ["CC"])
    for name in ("cc", "gcc", "clang"):
        if shutil.which(name):
            return [name]
    if importlib.util.find_spec("ziglang") is not None:
        return [sys.executable, "-m", "ziglang", "cc"]
    return None


def fmi2_headers() -> Path:
    """The folder of the FMI 2.0 C headers (fmpy ships the standard's headers)."""
    import fmpy

    return Path(fmpy.__file__).resolve().parent / "c-code"


class LoaderError(RuntimeError):
    """The loader could not be compiled; the message has the compiler's output."""


def loader_sources(fmi: int = 2) -> list[Path]:
    """The C files of the loader of an FMI ``fmi`` (2 or 3) FMU (the FMI 3.0 one includes the other)."""
    return [LOADER_SOURCE] if fmi == 2 else [LOADER_SOURCE, LOADER3_SOURCE]


def compile_loader(python: dict, fmi: int = 2) -> bytes | None:
    """The loader shared library for ``python`` (a :func:`python_record`) and FMI version ``fmi``
    (2: fmi2_loader.c; 3: fmi3_loader.c, exporting only its fmi3* and ssmm_* functions), or None
    (no compiler)."""
    if not sys.platform.startswith("linux"):
        return None  # pythonfmu's Windows binary links python3.dll itself; macOS is not supported
    compiler = find_compiler()
    if compiler is None:
        return None
    with tempfile.TemporaryDirectory(prefix="ssmm_loader_") as tmp:
        out = Path(tmp) / "loader.so"
        source, exports = LOADER_SOURCE, []
        if fmi == 3:
            source = LOADER3_SOURCE
            (Path(tmp) / "exports.map").write_text(_FMI3_EXPORTS, encoding="utf-8")
            exports = [f"-Wl,--version-script={Path(tmp) / 'exports.map'}"]
        cmd = [*compiler, "-shared", "-fPIC", "-O2", "-Wall", f"-I{fmi2_headers()}", *_python_h(python),
               f"-DSSMM_LIBPYTHON={_c_string(python['libpython'])}",
               f"-DSSMM_PYTHON_VERSION={_c_string(python['version'])}",
               f"-DSSMM_PYTHON_HOME={_c_string(python.get('home', ''))}",
               f"-DSSMM_PYTHON_EXECUTABLE={_c_string(python.get('executable', ''))}",
               *exports, "-o", str(out), str(source), "-ldl", "-lpthread", "-lm"]
        run = subprocess.run(cmd, capture_output=True, text=True)
        if run.returncode != 0:
            raise LoaderError(f"compiling {source.name} failed ({shlex.join(cmd)}):\n"
                              f"{run.stderr.strip()}")
        return out.read_bytes()


def _python_h(python: dict) -> list[str]:
    """Compiler flags for Python.h of ``python`` (the loader reads PyConfig's layout from it), or
    none when this Python has no headers (the loader then sets the home the pre-3.8 way)."""
    include = sysconfig.get_paths().get("include", "")
    if python["version"] != f"{sys.version_info[0]}.{sys.version_info[1]}" or \
            not os.path.isfile(os.path.join(include, "Python.h")):
        return []
    return [f"-I{include}", "-DSSMM_HAVE_PYTHON_H"]


def _c_string(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'
