"""Complete the modelDescription.xml that pythonfmu writes, from what the slave declared.

pythonfmu 0.7's ``Fmi2Slave.to_xml`` writes no units, no unit definitions, no output
dependencies, no InitialUnknowns and leaves the version to class attributes.
:func:`complete` adds them to its element tree in place, from what each variable declared when
it was registered (``SsmmSlave.add(..., unit=, depends_on=, initial_depends_on=)``; the ranges
and nominals of its port: ``Port.fmi_range``, :func:`write_ranges`) and from the
FMU's manifest (version, generation tool, and the sources digest the GUID is derived from, so
that identical sources give an identical model description: :func:`reproducible`). Called by ``SsmmSlave.to_xml`` when an FMU is built,
never while it runs. Standard library only (bundled in every FMU's ``resources`` folder).

Strict: a variable without description, a Real variable without unit (or a unit the registry
does not know), a unit on a variable that is not Real, an output without declared dependencies
or a dependency naming something that is not an input (initial dependencies: not an input or
parameter) raises :class:`DescriptionError` naming every such variable.
"""
from __future__ import annotations

import datetime
import json
import os
import uuid
from pathlib import Path
from xml.etree.ElementTree import Element, SubElement

__all__ = ["DescriptionError", "unit_definitions", "complete", "manifest", "guid", "write_ranges"]

#: the uuid5 namespace of the GUIDs derived from an FMU's sources digest (any fixed UUID would do)
GUID_NAMESPACE = uuid.uuid5(uuid.NAMESPACE_URL, "https://ssmm/fmu-guid")

_BASE = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")  # FMI 2.0 BaseUnit exponents, schema order


class DescriptionError(ValueError):
    """What a slave declared is incomplete or inconsistent with its variables."""


def unit_definitions(units) -> dict[str, tuple[dict | None, dict[str, float]]]:
    """unit name -> (base-unit exponents or None for a name-only unit, display unit -> factor),
    from a unit registry module (``ssmm_core.engine.units``: ``SI`` and ``display_units``)."""
    return {name: (base, units.display_units(name)) for name, base in units.SI.items()}


def manifest(resources) -> dict:
    """The FMU manifest ``ssmm_fmu.json`` staged in ``resources`` ({} if there is none: a slave
    instantiated from the source tree)."""
    from _fmu_bundle import MANIFEST

    path = Path(resources or "") / MANIFEST
    return json.loads(path.read_text(encoding="utf-8")) if resources and path.is_file() else {}


def complete(root: Element, declared: dict, units: dict, info: dict, bounds: dict | None = None) -> Element:
    """Complete pythonfmu's ``fmiModelDescription`` element ``root`` in place and return it.

    declared: variable name -> (unit, depends_on, initial_depends_on) as registered;
    units: :func:`unit_definitions`; info: the manifest (``version``, ``generation_tool``);
    bounds: variable name -> (min, max, nominal), None where not written (:func:`write_ranges`)."""
    variables = {sv.get("name"): sv for sv in root.find("ModelVariables").findall("ScalarVariable")}
    index = {name: str(i) for i, name in enumerate(variables, 1)}
    problems = _check(variables, declared, units)
    if problems:
        raise DescriptionError("; ".join(problems))
    if info.get("version"):
        root.set("version", info["version"])
    if info.get("generation_tool"):
        root.set("generationTool", f"{info['generation_tool']} ({root.get('generationTool')})")
    if info.get("sources"):
        reproducible(root, info)
    used = set()
    for name, sv in variables.items():
        unit = declared[name][0]
        if unit is not None:
            sv.find("Real").set("unit", unit)
            used.add(unit)
    write_ranges(variables, bounds or {})
    _model_structure(root, variables, declared, index)
    if used:
        position = list(root).index(root.find("CoSimulation")) + 1  # the schema's place
        root.insert(position, _unit_definitions(sorted(used), units))
    return root


def write_ranges(variables: dict, bounds: dict):
    """Give each ScalarVariable of ``variables`` (name -> element) its ``min``, ``max`` and ``nominal``
    (on its <Real> or <Integer>) from ``bounds`` (name -> (min, max, nominal), None: not
    written; ``Port.fmi_range``: an open end written as its closed bound, the FMU refusing the
    bound itself at the set). A Real's as Python's float repr (round-trips exactly)."""
    for name, (lo, hi, nominal) in bounds.items():
        sv = variables.get(name)
        if sv is None or _kind(sv) not in ("Real", "Integer"):
            continue
        for key, value in (("min", lo), ("max", hi), ("nominal", nominal)):
            if value is not None:
                sv[0].set(key, repr(float(value)) if _kind(sv) == "Real" else str(int(value)))


def guid(model_identifier: str, sources: str) -> str:
    """The GUID of the FMU ``model_identifier`` built from sources of digest ``sources``: the same
    sources give the same GUID (pythonfmu's is a new uuid1 at every build)."""
    return str(uuid.uuid5(GUID_NAMESPACE, f"{model_identifier}:{sources}"))


def reproducible(root: Element, info: dict):
    """Make ``root`` a function of the sources alone: the GUID from the manifest's sources digest;
    generationDateAndTime (optional in FMI 2.0) from ``$SOURCE_DATE_EPOCH`` (s since 1970 UTC)
    when it is set, else left out (pythonfmu writes the build's wall-clock time)."""
    root.set("guid", guid(info.get("model_identifier") or root.get("modelName"), info["sources"]))
    epoch = os.environ.get("SOURCE_DATE_EPOCH", "").strip()
    if epoch.isdigit():
        when = datetime.datetime.fromtimestamp(int(epoch), datetime.timezone.utc)
        root.set("generationDateAndTime", when.isoformat(timespec="seconds").replace("+00:00", "Z"))
    elif "generationDateAndTime" in root.attrib:
        del root.attrib["generationDateAndTime"]


def _kind(sv: Element) -> str:
    return sv[0].tag if len(sv) else ""


def _initial_unknown(sv: Element) -> bool:
    return (sv.get("causality") == "output" and sv.get("initial") in (None, "approx", "calculated")) \
        or sv.get("causality") == "calculatedParameter"


def _check(variables: dict, declared: dict, units: dict) -> list[str]:
    inputs = {n for n, sv in variables.items() if sv.get("causality") == "input"}
    knowns = {n for n, sv in variables.items()
              if sv.get("causality") in ("input", "parameter", "structuralParameter")
              or sv.get("variability") == "constant"}
    problems = []
    for name, sv in variables.items():
        if name not in declared:
            problems.append(f"variable {name!r} was not registered with SsmmSlave.add")
            continue
        unit, depends_on, initial = declared[name]
        if not sv.get("description"):
            problems.append(f"variable {name!r} has no description")
        if _kind(sv) == "Real" and unit is None:
            problems.append(f"Real variable {name!r} has no unit (add(..., unit=))")
        elif unit is not None and _kind(sv) != "Real":
            problems.append(f"{_kind(sv)} variable {name!r} has a unit; FMI 2.0 gives units to Reals only")
        elif unit is not None and unit not in units:
            problems.append(f"unit {unit!r} of {name!r} is not in the unit registry (ssmm_core.engine.units)")
        output = sv.get("causality") == "output"
        if output and depends_on is None:
            problems.append(f"output {name!r} declares no dependencies (add(..., depends_on=[...]), [] for none)")
        if not output and depends_on is not None:
            problems.append(f"{name!r} declares depends_on but is not an output")
        problems += [f"output {name!r} depends on {d!r}, which is not an input"
                     for d in depends_on or () if d not in inputs]
        if initial is not None and not _initial_unknown(sv):
            problems.append(f"{name!r} declares initial_depends_on but is not an initial unknown")
        problems += [f"initial unknown {name!r} depends on {d!r}, which is not an input or parameter"
                     for d in initial or () if d not in knowns]
    return problems


def _dependencies(names, index) -> str:
    return " ".join(sorted((index[n] for n in names), key=int))


def _model_structure(root: Element, variables: dict, declared: dict, index: dict):
    """Replace pythonfmu's ModelStructure (outputs without dependencies) by the declared one."""
    root.remove(root.find("ModelStructure"))
    structure = SubElement(root, "ModelStructure")
    outputs = [n for n, sv in variables.items() if sv.get("causality") == "output"]
    if outputs:
        node = SubElement(structure, "Outputs")
        for n in outputs:
            SubElement(node, "Unknown", index=index[n], dependencies=_dependencies(declared[n][1], index))
    initial_unknowns = [n for n, sv in variables.items() if _initial_unknown(sv)]
    if initial_unknowns:
        node = SubElement(structure, "InitialUnknowns")
        for n in initial_unknowns:
            initial = declared[n][2]  # None: depends on all knowns (no attribute)
            SubElement(node, "Unknown", {"index": index[n]} if initial is None else
                       {"index": index[n], "dependencies": _dependencies(initial, index)})


def _unit_definitions(names, units: dict) -> Element:
    node = Element("UnitDefinitions")
    for name in names:
        base, display = units[name]
        unit = SubElement(node, "Unit", name=name)
        if base is not None:
            for key, exponent in base.items():
                if not float(exponent).is_integer():
                    raise DescriptionError(f"unit {name!r}: FMI 2.0 base-unit exponents are "
                                           f"integers, got {key}={exponent!r}")
            SubElement(unit, "BaseUnit", {k: str(int(base[k])) for k in _BASE if base.get(k)})
        for display_name, factor in display.items():
            SubElement(unit, "DisplayUnit", name=display_name, factor=repr(float(factor)))
    return node
