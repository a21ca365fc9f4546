"""Post-process a pythonfmu modelDescription.xml so that ``fmpy validate`` reports no problems.

pythonfmu 0.7 writes no units, no InitialUnknowns, no output dependencies and no
documentation. This module adds them from data declared next to the slave class, so the same
code serves every SSMM FMU (drivetrain, arm PID, dynamics).

How a slave script declares its data (class attributes, all optional except FMI_UNITS and
FMI_OUTPUT_DEPENDENCIES when the FMU has Real variables / outputs)::

    class SsmmSomething(Fmi2Slave):
        description = "one line"                     # also read by pythonfmu itself
        FMI_UNITS = {"wheel[1].torque": "N.m", ...}  # EVERY Real variable -> unit name
        FMI_OUTPUT_DEPENDENCIES = {                  # EVERY output -> inputs it depends on
            "torque": ["reference", "angle", "rate"],  # directly (same instant); [] = none
        }
        FMI_INITIAL_DEPENDENCIES = {"torque": [...]}   # optional; initial unknown -> knowns
                                                       # (inputs/parameters); absent -> "all"
        FMI_DEFAULT_EXPERIMENT = {"startTime": 0.0, "stopTime": 10.0, "stepSize": 1e-3}
        FMI_OPTIONS = {"canGetAndSetFMUstate": True, "canSerializeFMUstate": True}
        FMI_UNIT_DEFINITIONS = {"N.s/m": {"kg": 1, "s": -1}}   # extra units: integer SI
                                            # exponents, optional "factor", "offset", "display"
        FMI_META = {"author": ..., "version": ..., "license": ..., "copyright": ...}

Unit names are those of :data:`UNIT_DEFINITIONS` (the SI units of :mod:`ssmm_core.units`,
Modelica-style names: ``N.m``, ``rad/s``, ``m/s2``, ``1`` for dimensionless ...) plus
``FMI_UNIT_DEFINITIONS``.
The post-processor is strict: a Real variable without unit, an undeclared output, an unknown
variable name in a dependency list or a variable without description raises
:class:`DescriptionError` (so a description cannot silently lose information).

Public API: :class:`FmuMeta`, :func:`meta_from_class`, :func:`postprocess_xml`,
:func:`documentation_html`, :func:`postprocess_fmu`.
"""
from __future__ import annotations

import dataclasses
import html
import io
import zipfile
from pathlib import Path
from xml.dom.minidom import parseString
from xml.etree import ElementTree as ET

from ssmm_core import units

__all__ = [
    "UNIT_DEFINITIONS", "DescriptionError", "FmuMeta", "meta_from_class", "postprocess_xml",
    "documentation_html", "postprocess_fmu", "DEFAULT_META",
]

#: unit name -> {"kg"|"m"|"s"|"A"|"K"|"mol"|"cd"|"rad": integer exponent, "factor", "offset",
#: "display": {display unit name: factor}}; {"base": None} for a name-only unit (no BaseUnit).
#: Built from the project's unit registry (:mod:`ssmm_core.units`).
UNIT_DEFINITIONS: dict[str, dict] = {
    name: {"base": None} if base is None else {**base, **({"display": d} if (d := units.display_units(name)) else {})}
    for name, base in units.SI.items()}
_BASE = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")

#: root attributes used when the slave class does not set them
DEFAULT_META = {
    "author": "SSMM co-simulation developers",
    "version": "0.1.0",
    "license": "BSD-3-Clause",
    "copyright": "Copyright (c) SSMM co-simulation developers",
}

# child order of fmiModelDescription in the FMI 2.0 schema
_ROOT_ORDER = ("CoSimulation", "ModelExchange", "UnitDefinitions", "TypeDefinitions",
               "LogCategories", "DefaultExperiment", "VendorAnnotations", "ModelVariables",
               "ModelStructure")


class DescriptionError(ValueError):
    """The declared FMU data is incomplete or inconsistent with modelDescription.xml."""


@dataclasses.dataclass
class FmuMeta:
    """Everything the post-processor adds. See the module docstring for the meaning."""

    units: dict[str, str]
    output_dependencies: dict[str, list[str]]
    initial_dependencies: dict[str, list[str]] = dataclasses.field(default_factory=dict)
    default_experiment: dict[str, float] = dataclasses.field(default_factory=dict)
    options: dict[str, bool] = dataclasses.field(default_factory=dict)
    unit_definitions: dict[str, dict] = dataclasses.field(default_factory=dict)
    attributes: dict[str, str] = dataclasses.field(default_factory=dict)  # author, version, ...
    generation_tool: str = "ssmm harness.build"
    documentation: str = ""          # plain text (class and module docstrings)


def meta_from_class(cls, module_doc: str | None = None) -> FmuMeta:
    """Collect the ``FMI_*`` class attributes of a slave class into an :class:`FmuMeta`."""
    attrs = dict(DEFAULT_META)
    for key in DEFAULT_META:  # pythonfmu-style class attributes (author = "...") are honoured
        value = getattr(cls, key, None)
        if isinstance(value, str) and value:
            attrs[key] = value
    attrs.update(getattr(cls, "FMI_META", {}) or {})
    descr = getattr(cls, "description", None)
    if isinstance(descr, str) and descr:
        attrs.setdefault("description", descr)
    doc_parts = [p for p in (cls.__doc__, module_doc) if p]
    return FmuMeta(
        units=dict(getattr(cls, "FMI_UNITS", {}) or {}),
        output_dependencies={k: list(v) for k, v in (getattr(cls, "FMI_OUTPUT_DEPENDENCIES", {}) or {}).items()},
        initial_dependencies={k: (None if v is None else list(v))
                              for k, v in (getattr(cls, "FMI_INITIAL_DEPENDENCIES", {}) or {}).items()},
        default_experiment=dict(getattr(cls, "FMI_DEFAULT_EXPERIMENT", {}) or {}),
        options=dict(getattr(cls, "FMI_OPTIONS", {}) or {}),
        unit_definitions=dict(getattr(cls, "FMI_UNIT_DEFINITIONS", {}) or {}),
        attributes=attrs,
        documentation="\n\n".join(_dedent(p) for p in doc_parts),
    )


def _dedent(text: str) -> str:
    import inspect
    return inspect.cleandoc(text)


def _exponent(unit: str, key: str, x) -> str:
    if not float(x).is_integer():
        raise DescriptionError(f"unit {unit!r}: FMI 2.0 base-unit exponents are integers, got {key}={x!r}")
    return str(int(x))


def _variables(root):
    mv = root.find("ModelVariables")
    if mv is None:
        raise DescriptionError("modelDescription.xml has no ModelVariables")
    return list(mv.findall("ScalarVariable"))


def postprocess_xml(xml: bytes | str, meta: FmuMeta, generation_tool_suffix: str = "") -> bytes:
    """Return the completed modelDescription.xml (UTF-8 bytes). Raises DescriptionError."""
    root = ET.fromstring(xml if isinstance(xml, bytes) else xml.encode("utf-8"))
    for el in root.iter():  # drop the input's pretty-printing whitespace
        if el.text is not None and not el.text.strip():
            el.text = None
        if el.tail is not None and not el.tail.strip():
            el.tail = None
    variables = _variables(root)
    names = [sv.get("name") for sv in variables]
    index = {n: i + 1 for i, n in enumerate(names)}
    by_name = dict(zip(names, variables))
    problems: list[str] = []

    # -- root attributes
    for key, value in meta.attributes.items():
        if value is not None:
            root.set(key, str(value))
    tool = root.get("generationTool", "")
    root.set("generationTool", f"{meta.generation_tool} ({tool})" if tool else meta.generation_tool)
    if generation_tool_suffix:
        root.set("generationTool", root.get("generationTool") + generation_tool_suffix)

    # -- co-simulation capabilities
    cs = root.find("CoSimulation")
    if cs is not None:
        for key, value in meta.options.items():
            cs.set(key, str(bool(value)).lower() if isinstance(value, bool) else str(value))

    # -- units on every Real, descriptions on every variable
    unit_table = dict(UNIT_DEFINITIONS)
    unit_table.update(meta.unit_definitions)
    used_units: set[str] = set()
    for name in meta.units:
        if name not in by_name:
            problems.append(f"FMI_UNITS names an unknown variable {name!r}")
    for name, sv in by_name.items():
        if not sv.get("description"):
            problems.append(f"variable {name!r} has no description")
        real = sv.find("Real")
        if real is None:
            continue
        unit = meta.units.get(name)
        if unit is None:
            problems.append(f"Real variable {name!r} has no unit in FMI_UNITS")
            continue
        if unit not in unit_table:
            problems.append(f"unit {unit!r} of {name!r} is not defined (add it to FMI_UNIT_DEFINITIONS)")
            continue
        real.set("unit", unit)
        used_units.add(unit)

    # -- model structure
    outputs = [n for n in names if by_name[n].get("causality") == "output"]
    for n in outputs:
        if n not in meta.output_dependencies:
            problems.append(f"output {n!r} has no entry in FMI_OUTPUT_DEPENDENCIES")
    inputs = {n for n in names if by_name[n].get("causality") == "input"}
    for out, deps in meta.output_dependencies.items():
        if out not in outputs:
            problems.append(f"FMI_OUTPUT_DEPENDENCIES names {out!r}, which is not an output")
        for d in deps:
            if d not in inputs:
                problems.append(f"output {out!r} depends on {d!r}, which is not an input")
    initial_unknowns = []
    for n in names:
        sv = by_name[n]
        causality, initial = sv.get("causality"), sv.get("initial")
        if (causality == "output" and initial in (None, "approx", "calculated")) or causality == "calculatedParameter":
            initial_unknowns.append(n)
    knowns = {n for n in names
              if by_name[n].get("causality") in ("input", "parameter", "structuralParameter")
              or by_name[n].get("variability") == "constant"}
    for n, deps in meta.initial_dependencies.items():
        if n not in initial_unknowns:
            problems.append(f"FMI_INITIAL_DEPENDENCIES names {n!r}, which is not an initial unknown")
        for d in deps or ():
            if d not in knowns:
                problems.append(f"initial unknown {n!r} depends on {d!r}, which is not an input/parameter")
    if problems:
        raise DescriptionError("; ".join(problems))

    old = root.find("ModelStructure")
    if old is not None:
        root.remove(old)
    structure = ET.SubElement(root, "ModelStructure")
    if outputs:
        node = ET.SubElement(structure, "Outputs")
        for n in outputs:
            deps = sorted(index[d] for d in meta.output_dependencies[n])
            ET.SubElement(node, "Unknown", index=str(index[n]), dependencies=" ".join(map(str, deps)))
    if initial_unknowns:
        node = ET.SubElement(structure, "InitialUnknowns")
        for n in initial_unknowns:
            attrib = {"index": str(index[n])}
            deps = meta.initial_dependencies.get(n)
            if deps is not None:
                attrib["dependencies"] = " ".join(map(str, sorted(index[d] for d in deps)))
            ET.SubElement(node, "Unknown", attrib)

    # -- unit definitions
    for old in root.findall("UnitDefinitions"):
        root.remove(old)
    if used_units:
        ud = ET.SubElement(root, "UnitDefinitions")
        for unit in sorted(used_units):
            spec = unit_table[unit]
            u = ET.SubElement(ud, "Unit", name=unit)
            if "base" not in spec or spec["base"] is not None:
                base = {k: _exponent(unit, k, spec[k]) for k in _BASE if spec.get(k)}
                if spec.get("factor", 1.0) != 1.0:
                    base["factor"] = repr(float(spec["factor"]))
                if spec.get("offset", 0.0):
                    base["offset"] = repr(float(spec["offset"]))
                ET.SubElement(u, "BaseUnit", base)
            for dname, factor in (spec.get("display") or {}).items():
                ET.SubElement(u, "DisplayUnit", name=dname, factor=repr(float(factor)))

    # -- default experiment
    if meta.default_experiment:
        for old in root.findall("DefaultExperiment"):
            root.remove(old)
        ET.SubElement(root, "DefaultExperiment",
                      {k: repr(float(v)) for k, v in meta.default_experiment.items()})

    # -- schema order of the root's children
    children = list(root)
    for c in children:
        root.remove(c)
    rank = {tag: i for i, tag in enumerate(_ROOT_ORDER)}
    for c in sorted(children, key=lambda c: rank.get(c.tag, len(rank))):
        root.append(c)

    text = ET.tostring(root, encoding="utf-8")
    return parseString(text).toprettyxml(indent="  ", encoding="UTF-8")


def documentation_html(xml: bytes, meta: FmuMeta) -> str:
    """A self-contained documentation/index.html: description, capabilities, variable table."""
    root = ET.fromstring(xml)
    title = root.get("modelName", "FMU")
    esc = html.escape
    rows = []
    for sv in _variables(root):
        typ = next(iter(sv)).tag if len(sv) else ""
        child = sv.find(typ) if typ else None
        start = child.get("start", "") if child is not None else ""
        unit = child.get("unit", "") if child is not None else ""
        rows.append("<tr>" + "".join(f"<td>{esc(x or '')}</td>" for x in (
            sv.get("name"), sv.get("causality"), sv.get("variability"), typ, unit, start,
            sv.get("description"))) + "</tr>")
    cs = root.find("CoSimulation")
    caps = "".join(f"<li>{esc(k)} = {esc(v)}</li>" for k, v in (cs.attrib.items() if cs is not None else ()))
    info = "".join(f"<tr><th>{esc(k)}</th><td>{esc(root.get(k, ''))}</td></tr>" for k in (
        "description", "author", "version", "license", "copyright", "generationTool", "guid"))
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{esc(title)}</title>
<style>body{{font-family:sans-serif;max-width:60em;margin:2em auto}}table{{border-collapse:collapse}}
td,th{{border:1px solid #ccc;padding:2px 6px;text-align:left;vertical-align:top}}</style></head>
<body><h1>{esc(title)}</h1>
<table>{info}</table>
<h2>Description</h2><pre>{esc(meta.documentation)}</pre>
<h2>Variables</h2>
<table><tr><th>name</th><th>causality</th><th>variability</th><th>type</th><th>unit</th><th>start</th><th>description</th></tr>
{''.join(rows)}</table>
<h2>Co-simulation capabilities</h2><ul>{caps}</ul>
<h2>Running it</h2>
<p>The model runs in CPython (pythonfmu) with the packages of <code>resources/requirements.txt</code>
(e.g. <code>pythonfmu deploy -f FMU</code>). In a host that is not a Python process the native
loader <code>binaries/linux64/&lt;model&gt;.so</code> opens the libpython recorded in
<code>resources/ssmm_fmu.json</code> (override: <code>SSMM_LIBPYTHON</code>=path of
libpython3.X.so.1.0) and finds the packages in the build environment recorded there (override:
<code>SSMM_FMU_SITE_PACKAGES</code>=site-packages folders separated by ':'). What is missing is
reported on stderr and through the FMI logger.</p>
</body></html>
"""


def postprocess_fmu(fmu_path, meta: FmuMeta, generation_tool_suffix: str = "", extra=None,
                    rename=None) -> Path:
    """Rewrite ``modelDescription.xml`` and add ``documentation/index.html`` in an FMU file;
    ``rename`` moves entries (old -> new name), ``extra`` adds or replaces entries (name -> bytes)."""
    fmu_path = Path(fmu_path)
    extra, rename = dict(extra or {}), dict(rename or {})
    with zipfile.ZipFile(fmu_path) as zf:
        entries = [(info, zf.read(info)) for info in zf.infolist()]
    md = [data for info, data in entries if info.filename == "modelDescription.xml"]
    if not md:
        raise DescriptionError(f"{fmu_path} has no modelDescription.xml")
    new_md = postprocess_xml(md[0], meta, generation_tool_suffix)
    extra["modelDescription.xml"] = new_md
    extra["documentation/index.html"] = documentation_html(new_md, meta).encode("utf-8")
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as out:
        for info, data in entries:
            name = rename.get(info.filename, info.filename)
            if info.is_dir() or (name in extra and name == info.filename):
                continue
            info.filename = name
            info.compress_type = zipfile.ZIP_DEFLATED
            out.writestr(info, data)
        for name, data in extra.items():
            out.writestr(name, data)
    fmu_path.write_bytes(buf.getvalue())
    return fmu_path
