"""The FMI 3.0 co-simulation FMUs (``ssmm build --fmi 3``), made from the FMI 2.0 ones.

An FMI 3.0 FMU holds the same slave, the same bundled code and the same compiled kernels as the
FMI 2.0 FMU of its script (``harness.fmu.build`` builds that one first, validated); :func:`convert`
rewrites its archive:

- ``modelDescription.xml``: the FMI 2.0 one rewritten by ``fmu_src/_model_description3.py``
  (same variables, value references, units and dependencies; FMI 3.0 types and spelling), its
  instantiationToken derived from the FMI 3.0 sources digest;
- ``binaries/x86_64-linux/``: the FMI 3.0 native loader (``fmu_src/native/fmi3_loader.c``) as
  ``<model>.so`` and pythonfmu3's FMI 3.0 wrapper beside it as ``libpythonfmu-export.so`` (the one
  of the ``pythonfmu3`` package installed here); no other platform (only Linux is built and run);
- the entry script, as ``resources/<script>_fmi3.py`` (``slavemodule.txt`` names it): both
  wrappers import the entry script by its module name, so an FMI 2.0 and an FMI 3.0 FMU of the
  same script in one process would otherwise share one module, and one slave class. pythonfmu3's
  wrapper finds the class by a line ``class X(Fmi3Slave):`` of it (``findClassName``), so the class
  bound by ``_fmu_bundle.slave_class`` is named ``Fmi3Slave`` there and subclassed once;
- ``resources/ssmm_fmu.json``: ``"fmi": 3`` (``_fmu_bundle`` then serves the slave through
  ``_slave_base3``) and the FMI 3.0 sources digest (:func:`sources`).

The bundled ``pythonfmu`` package stays: the slave is pythonfmu's ``Fmi2Slave`` under pythonfmu3's
method names (``fmu_src/_slave_base3.py``); pythonfmu3 itself is needed only for its C++ wrapper.
"""
from __future__ import annotations

import hashlib
import importlib.util
import io
import json
import zipfile
from pathlib import Path
from xml.etree.ElementTree import fromstring, indent, tostring

from harness.fmu import native

FMU_SRC = Path(__file__).resolve().parents[2] / "fmu_src"
#: the platform folder of an FMI 3.0 FMU's binaries here
PLATFORM = "x86_64-linux"
#: the subfolder of an FMU folder the FMI 3.0 FMUs go to by default (their names are the FMI 2.0 ones)
SUBFOLDER = "fmi3"
MANIFEST = "resources/ssmm_fmu.json"

_ENTRY_SCRIPT = '''{docstring}
import os
import sys

if os.path.dirname(os.path.abspath(__file__)) not in sys.path:
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _fmu_bundle import slave_class  # noqa: E402 - standard library only

Fmi3Slave = slave_class(__file__, {name!r}, fmi=3)  # pythonfmu3's wrapper looks for 'class X(Fmi3Slave):'


class {name}(Fmi3Slave):
    pass
'''


class Fmi3Error(RuntimeError):
    """An FMI 3.0 FMU could not be made; the message says why."""


def wrapper_binary() -> Path:
    """pythonfmu3's FMI 3.0 C++ wrapper for this platform (Fmi3Error without pythonfmu3)."""
    spec = importlib.util.find_spec("pythonfmu3")
    if spec is None or not spec.origin:
        raise Fmi3Error("FMI 3.0 FMUs need pythonfmu3 (pip install 'ssmm[fmu]' or pip install pythonfmu3)")
    path = Path(spec.origin).parent / "resources" / "binaries" / PLATFORM / native.WRAPPER_NAME
    if not path.is_file():
        raise Fmi3Error(f"pythonfmu3 has no wrapper binary for {PLATFORM} ({path})")
    return path


def sources(fmi2_sources: str) -> str:
    """The sources digest of an FMI 3.0 FMU whose FMI 2.0 twin has ``fmi2_sources``: that one and
    what the conversion adds (the FMI 3.0 loader, the description rewriter, this module, the wrapper)."""
    h = hashlib.sha256(fmi2_sources.encode())
    for path in (native.LOADER3_SOURCE, FMU_SRC / "_model_description3.py", FMU_SRC / "_slave_base3.py",
                 Path(__file__)):
        h.update(path.read_bytes())
    try:
        h.update(wrapper_binary().read_bytes())
    except Fmi3Error:
        pass  # the build says so
    return h.hexdigest()[:16]


def _fmu_src_module(name: str):
    spec = importlib.util.spec_from_file_location(f"_ssmm_fmi3_{name}", FMU_SRC / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def model_description(xml2: bytes, identifier: str, digest: str) -> bytes:
    """The FMI 3.0 modelDescription.xml of the FMI 2.0 one ``xml2``; its token from ``digest``."""
    root = _fmu_src_module("_model_description3").from_fmi2(fromstring(xml2))
    root.set("instantiationToken", "{" + _fmu_src_module("_model_description").guid(f"{identifier}-fmi3", digest) + "}")
    indent(root)
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + tostring(root, encoding="utf-8") + b"\n"


def convert(fmu2: Path, out_dir: Path, zip_date) -> Path:
    """Write the FMI 3.0 FMU of the built FMI 2.0 FMU ``fmu2`` (no compiled code shipped yet) into
    ``out_dir`` under the same name; return its path."""
    python = native.python_record()
    loader = native.compile_loader(python, fmi=3)
    if loader is None:
        raise Fmi3Error("an FMI 3.0 FMU needs its native loader: no C compiler (cc, gcc, clang, $CC or "
                        "'pip install ziglang')")
    with zipfile.ZipFile(fmu2) as zf:
        entries = {info.filename: zf.read(info) for info in zf.infolist()}
    manifest = json.loads(entries[MANIFEST])
    identifier = manifest["model_identifier"]
    manifest.update(fmi=3, sources=sources(manifest["sources"]))
    script, module = f"resources/{manifest['script']}.py", f"{manifest['script']}_fmi3"
    docstring = _docstring(entries.pop(script).decode("utf-8"))
    replaced = {
        "modelDescription.xml": model_description(entries["modelDescription.xml"], identifier, manifest["sources"]),
        MANIFEST: json.dumps(manifest, indent=1).encode("utf-8"),
        f"resources/{module}.py": _ENTRY_SCRIPT.format(docstring=docstring, name=identifier).encode("utf-8"),
        "resources/slavemodule.txt": module.encode("utf-8"),
        f"binaries/{PLATFORM}/{identifier}.so": loader,
        f"binaries/{PLATFORM}/{native.WRAPPER_NAME}": wrapper_binary().read_bytes(),
    }
    kept = {n: d for n, d in entries.items() if not n.startswith("binaries/") and n not in replaced}
    out_dir.mkdir(parents=True, exist_ok=True)
    target = out_dir / fmu2.name
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as out:
        for name, data in sorted({**kept, **replaced}.items()):
            info = zipfile.ZipInfo(name, zip_date)
            info.compress_type, info.external_attr = zipfile.ZIP_DEFLATED, 0o600 << 16
            out.writestr(info, data)
    target.write_bytes(buf.getvalue())
    return target


def _docstring(entry_script: str) -> str:
    """The docstring literal the FMI 2.0 entry script starts with (its first line)."""
    return entry_script.split("\n", 1)[0]
