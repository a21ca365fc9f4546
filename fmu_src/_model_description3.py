"""The FMI 3.0 model description of an SSMM FMU, from its FMI 2.0 one.

The FMI 2.0 description (``SsmmSlave.to_xml``: pythonfmu's, completed by ``_model_description``
from what each port declared: units, unit definitions, dependencies, and whatever else is added
there later, such as ranges) is the one place the variables are described. :func:`from_fmi2`
rewrites it for FMI 3.0: one element per variable named after its
type (Real -> Float64, Integer -> Int32; Boolean and String keep their names) carrying the type
element's attributes (unit, start, and min / max / nominal once declared: every attribute is
copied, so a range added to the FMI 2.0 description appears here unchanged); the String start as
a ``<Start value=...>`` child; TypeDefinitions likewise (SimpleType/Real -> Float64Type, ...); the
ModelStructure by value reference instead of index; the CoSimulation capabilities with FMI 3.0's
spelling and without event mode or intermediate update. The value references are the FMI 2.0
ones, so one slave serves both versions. Scalars only: per-wheel signals stay separate scalars
(docs/fmu-guide.md, "FMI 3.0"). Called when an FMU is built, never while it runs. Standard
library only (bundled in every FMU's ``resources`` folder).
"""
from __future__ import annotations

from xml.etree.ElementTree import Element, SubElement

__all__ = ["from_fmi2", "TYPE_NAMES", "CO_SIMULATION"]

#: FMI 2.0 type element -> FMI 3.0 variable element (and its type definition: name + "Type")
TYPE_NAMES = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean", "String": "String",
              "Enumeration": "Enumeration"}
#: FMI 2.0 CoSimulation attribute -> its FMI 3.0 name (the attributes FMI 3.0 keeps)
_CAPABILITIES = {"modelIdentifier": "modelIdentifier", "needsExecutionTool": "needsExecutionTool",
                 "canBeInstantiatedOnlyOncePerProcess": "canBeInstantiatedOnlyOncePerProcess",
                 "canGetAndSetFMUstate": "canGetAndSetFMUState", "canSerializeFMUstate": "canSerializeFMUState",
                 "providesDirectionalDerivative": "providesDirectionalDerivative",
                 "canHandleVariableCommunicationStepSize": "canHandleVariableCommunicationStepSize"}
#: what an SSMM FMI 3.0 FMU does not do: step mode only (no event mode, no intermediate update)
CO_SIMULATION = {"hasEventMode": "false", "providesIntermediateUpdate": "false",
                 "canReturnEarlyAfterIntermediateUpdate": "false", "providesAdjointDerivatives": "false"}
#: fmiModelDescription attributes FMI 3.0 keeps (guid becomes instantiationToken)
_ROOT = ("modelName", "description", "author", "version", "copyright", "license", "generationTool",
         "generationDateAndTime", "variableNamingConvention")
#: ScalarVariable attributes FMI 3.0 keeps on the variable element
_VARIABLE = ("name", "valueReference", "description", "causality", "variability", "initial")


def from_fmi2(root2: Element) -> Element:
    """The FMI 3.0 ``fmiModelDescription`` of the FMI 2.0 one ``root2`` (left unchanged)."""
    root = Element("fmiModelDescription", {"fmiVersion": "3.0", **{k: root2.get(k) for k in _ROOT if root2.get(k)}})
    root.set("instantiationToken", root2.get("guid"))
    variables = root2.find("ModelVariables").findall("ScalarVariable")
    vr_of = {str(i): sv.get("valueReference") for i, sv in enumerate(variables, 1)}  # FMI 2.0 index -> vr
    _co_simulation(root, root2.find("CoSimulation"))
    for name in ("UnitDefinitions",):
        if root2.find(name) is not None:
            root.append(root2.find(name))
    if root2.find("TypeDefinitions") is not None:
        _type_definitions(root, root2.find("TypeDefinitions"))
    for name in ("LogCategories", "DefaultExperiment"):
        if root2.find(name) is not None:
            root.append(root2.find(name))
    node = SubElement(root, "ModelVariables")
    for sv in variables:
        node.append(_variable(sv, vr_of))
    _independent_time(node, variables, root.find("UnitDefinitions"))
    _model_structure(root, root2.find("ModelStructure"), vr_of)
    return root


def _co_simulation(root: Element, cs2: Element):
    attributes = {_CAPABILITIES[k]: v for k, v in cs2.attrib.items() if k in _CAPABILITIES}
    SubElement(root, "CoSimulation", {**attributes, **CO_SIMULATION})


def _type_definitions(root: Element, types2: Element):
    node = SubElement(root, "TypeDefinitions")
    for simple in types2.findall("SimpleType"):
        kind = simple[0]
        typedef = SubElement(node, f"{TYPE_NAMES[kind.tag]}Type", {**simple.attrib, **kind.attrib})
        for item in kind.findall("Item"):  # an Enumeration's items
            typedef.append(item)


def _variable(sv: Element, vr_of: dict) -> Element:
    kind = sv[0]
    attributes = {k: sv.get(k) for k in _VARIABLE if sv.get(k) is not None}
    typed = dict(kind.attrib)
    start = typed.pop("start", None) if kind.tag == "String" else None
    if "derivative" in typed:  # an index in FMI 2.0, a value reference in FMI 3.0
        typed["derivative"] = vr_of[typed["derivative"]]
    variable = Element(TYPE_NAMES[kind.tag], {**attributes, **typed})
    if start is not None:
        SubElement(variable, "Start", value=start)
    return variable


def _independent_time(node: Element, variables, units):
    """FMI 3.0 requires the independent variable (time), after the others: its value reference
    follows theirs (the FMU's time is the host's; the slave does not serve it)."""
    vr = max((int(sv.get("valueReference")) for sv in variables), default=-1) + 1
    attributes = {"name": "time", "valueReference": str(vr), "causality": "independent",
                  "variability": "continuous", "description": "simulation time"}
    if units is not None and any(u.get("name") == "s" for u in units.findall("Unit")):
        attributes["unit"] = "s"
    SubElement(node, "Float64", attributes)


def _vrs(indices, vr_of: dict) -> str:
    return " ".join(vr_of[i] for i in (indices or "").split())


def _model_structure(root: Element, structure2: Element, vr_of: dict):
    node = SubElement(root, "ModelStructure")
    for group, tag in (("Outputs", "Output"), ("Derivatives", "ContinuousStateDerivative"),
                       ("InitialUnknowns", "InitialUnknown")):
        for unknown in structure2.findall(f"{group}/Unknown"):
            attributes = {"valueReference": vr_of[unknown.get("index")]}
            if unknown.get("dependencies") is not None:
                attributes["dependencies"] = _vrs(unknown.get("dependencies"), vr_of)
            if unknown.get("dependenciesKind") is not None:
                attributes["dependenciesKind"] = unknown.get("dependenciesKind")
            SubElement(node, tag, attributes)
