"""A scenario as a self-contained SSP 1.0 archive: export, read back, run with our master.

:func:`export_scenario_ssp` (``ssmm export-ssp SCENARIO``) writes one archive that carries the
whole scenario and runs unchanged in SSP tools (checked with OSP libcosim, Ecos and our master):

* ``resources/``: the four FMUs: the plant, the drivetrain, the arm PID and the scenario-signal
  FMU (``SsmmSignals``), which plays the scenario's joystick profile, arm reference and terrain
  plane from breakpoints (its String parameter ``signals``). Its outputs feed the other FMUs, so
  no connector is left at the system boundary;
* ``SystemStructure.ssd``: the components, their connectors (every connected input and, for
  recording, every output), the connections, and per component an inline parameter set named
  :data:`PARAMETER_SET` with the scenario's parameter values (units on every Real). A terrain
  of several planes travels as the plant's String parameter ``terrain`` (text), never a path,
  and so does a heightfield: its heights inline in that text (``[heightfield] heights``);
* ``ssd:DefaultExperiment`` with start and stop time, the communication step in the annotation
  libcosim reads (``com.opensimulationplatform``: ``osp:FixedStepAlgorithm baseStepSize``, its
  namespace declared on the root element) and in our own (:data:`ANNOTATION_TYPE`).

How the tools read it: libcosim applies the first parameter set of each component by default;
Ecos applies a parameter set only when it is named (``--parameterSet default`` for the ``ecos``
CLI, ``EcosSimulation.init(parameter_set="default")``), hence one shared name. fmpy's
``simulate_ssp`` cannot run it: it starts every connector at 0.0 and passes an output on only
after the first step, so the plant's first step sees the terrain normal (0, 0, 0) and refuses
it (fmi2Discard), and it ignores parameter bindings.

:func:`read_ssp` turns an archive back into a :class:`harness.cosim.system.System` (components,
parameters of the shared set, connections) and its experiment; :func:`run_ssp` runs that system
with :mod:`harness.cosim.master`. The SSD is written and read with lxml and validated against the SSP
1.0 schemas fmpy ships (:func:`validate_ssd`).
"""
from __future__ import annotations

import dataclasses
import datetime
import shutil
import tempfile
import zipfile
from pathlib import Path

from harness.cosim.system import FMU_FILES, Component, Connection, System
from ssmm_core.engine.contact import inline_terrain_text

NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations",
}
#: type of our ssc:Annotation that keeps the communication step (SSP 1.0 has no field for it)
ANNOTATION_TYPE = "org.ssmm.harness.cosim.experiment"
OSP_ANNOTATION_TYPE = "com.opensimulationplatform"
#: the name of every component's parameter set (Ecos applies a set only by name)
PARAMETER_SET = "default"
FMU_MIME = "application/x-fmu-sharedlibrary"
SSD_NAME = "SystemStructure.ssd"


class SspError(RuntimeError):
    """The system cannot be exported, or the archive cannot be read or run."""


def _q(tag: str) -> str:
    prefix, name = tag.split(":")
    return f"{{{NS[prefix]}}}{name}"


# -- the self-contained system -----------------------------------------------------------------
def scenario_signals(scenario):
    """The scenario's system inputs as breakpoint signals (``ssmm_core.components.signals.Signals``)."""
    from ssmm_core.components.signals import Signals

    table = {f"joystick.{ch}": list(zip(*scenario.joystick[ch])) for ch in ("accelerator", "linear", "turn")}
    t0 = [0.0]
    constants = {"arm.reference": scenario.arm_reference, "terrain.offset": scenario.terrain_offset,
                 **{f"terrain.normal.{a}": float(v) for a, v in zip("xyz", scenario.terrain_normal)}}
    table.update({name: [(t0[0], value)] for name, value in constants.items()})
    return Signals(table)


def self_contained(system: System, scenario) -> System:
    """``system`` with its system inputs played by a scenario-signal component and a terrain
    file replaced by the plant's ``terrain`` text: nothing outside the components."""
    signals = Component("signals", FMU_FILES["signals"], {"signals": scenario_signals(scenario).to_json()})
    components = []
    for comp in system.components:
        params = dict(comp.parameters)
        if params.get("terrain_file"):
            path = Path(params.pop("terrain_file"))
            params["terrain"] = inline_terrain_text(path.read_text(encoding="utf-8"), str(path), path.parent)
        elif params.get("terrain"):  # a heightfield's grid inline: the archive needs no file
            params["terrain"] = inline_terrain_text(params["terrain"], "parameter 'terrain'")
        components.append(dataclasses.replace(comp, parameters=params))
    fed = tuple(Connection(("signals", name), target)
                for name, (_, targets) in system.inputs.items() for target in targets)
    return System((signals, *components), fed + tuple(system.connections), {}, system.step)


def export_scenario_ssp(scenario, fmu_dir, out_path, contact_points=None, machine=None) -> Path:
    """The self-contained archive of ``scenario`` on ``machine`` (None: the default; the FMUs in
    ``fmu_dir`` must be built for it) at ``out_path`` (stop time: its duration)."""
    from harness.cosim.experiment import system_for

    with tempfile.TemporaryDirectory(prefix="ssmm_ssp_") as tmp:
        system = self_contained(system_for(scenario, tmp, contact_points, machine=machine), scenario)
    return export_ssp(system, fmu_dir, out_path, stop_time=scenario.duration, name=scenario.name)


# -- writing -----------------------------------------------------------------------------------
def _real(value) -> str:
    return repr(float(value))


def _unit_definitions(md) -> dict:
    """name -> BaseUnit attributes of the units of a modelDescription that have a base unit."""
    out = {}
    for u in md.unitDefinitions:
        if u.baseUnit is None:
            continue
        b = u.baseUnit
        base = {k: str(int(getattr(b, k))) for k in ("kg", "m", "s", "A", "K", "mol", "cd", "rad") if getattr(b, k)}
        if float(b.factor) != 1.0:
            base["factor"] = _real(b.factor)
        if float(b.offset) != 0.0:
            base["offset"] = _real(b.offset)
        out[u.name] = base
    return out


def _units_element(parent, prefix, units: dict, names):
    from lxml import etree

    names = sorted(n for n in set(names) if n in units)
    if names:
        element = etree.SubElement(parent, _q(f"{prefix}:Units"))
        for name in names:
            unit = etree.SubElement(element, _q("ssc:Unit"), name=name)
            etree.SubElement(unit, _q("ssc:BaseUnit"), **units[name])


#: SSP 1.0 connector and parameter type of an FMI 3.0 variable type (FMI 2.0's are SSP's own)
SSP_TYPES = {"Float64": "Real", "Float32": "Real", "Int32": "Integer", "Int64": "Integer"}


def _ssp_type(var) -> str:
    """The SSP 1.0 type (Real, Integer, Boolean, String, Enumeration) of an FMI 2.0 or 3.0 variable."""
    return SSP_TYPES.get(var.type, var.type)


def _parameter_value(var, value):
    """(ssv element name, attributes) of one parameter value, typed as in the FMU."""
    kind = _ssp_type(var)
    if kind == "Real":
        return "ssv:Real", {"value": _real(value)}
    if kind in ("Integer", "Enumeration"):
        if isinstance(value, float) and not value.is_integer():
            raise SspError(f"parameter {var.name!r} is an Integer, got {value!r}")
        return "ssv:Integer", {"value": str(int(value))}
    if kind == "Boolean":
        value = _parse_bool(value) if isinstance(value, str) else bool(value)
        return "ssv:Boolean", {"value": "true" if value else "false"}
    if kind == "String":
        return "ssv:String", {"value": str(value)}
    raise SspError(f"parameter {var.name!r} has the unsupported type {var.type}")


def _parse_bool(text) -> bool:
    t = str(text).strip().lower()
    if t in ("true", "1"):
        return True
    if t in ("false", "0"):
        return False
    raise SspError(f"not a Boolean: {text!r}")


def export_ssp(system: System, fmu_dir, path, stop_time=None, start_time=0.0, name="ssmm") -> Path:
    """Write a system as an SSP 1.0 archive, the FMUs copied in; validated (:func:`validate_ssd`).

    Parameters
    ----------
    system : System
        The connected FMUs, without system inputs (:func:`self_contained` makes a scenario's
        system so: the scenario-signal FMU drives the inputs).
    fmu_dir : str or path-like
        The folder of the FMUs the system names.
    path : str or path-like
        The archive to write (``.ssp``).
    stop_time : float, optional
        The default experiment's stop time (s; None: none written).
    start_time : float, optional
        Its start time (s).
    name : str, optional
        The system's name in the SSD.

    Returns
    -------
    Path
        ``path``.
    """
    from fmpy import read_model_description
    from lxml import etree

    if system.inputs:
        raise SspError(f"the system has inputs at its boundary ({', '.join(system.inputs)}): "
                       "export a self-contained system (harness.cosim.ssp.self_contained)")
    fmu_dir, path = Path(fmu_dir), Path(path)
    variables, units = {}, {}
    for comp in system.components:
        fmu = fmu_dir / comp.fmu
        if not fmu.exists():
            raise SspError(f"{fmu} does not exist: build the FMUs first (ssmm build)")
        md = read_model_description(str(fmu), validate=False)
        units.update(_unit_definitions(md))
        variables[comp.name] = {v.name: v for v in md.modelVariables}

    def var(comp, variable, causality):
        v = variables.get(comp, {}).get(variable)
        if v is None or v.causality != causality:
            raise SspError(f"component {comp!r} has no {causality} {variable!r}")
        return v

    used = {c.name: set() for c in system.components}
    fed = set()
    for c in system.connections:
        used[c.source[0]].add(var(*c.source, "output").name)
        used[c.target[0]].add(var(*c.target, "input").name)
        if c.target in fed:
            raise SspError(f"input {'.'.join(c.target)} is fed twice")
        fed.add(c.target)
    for comp, vs in variables.items():  # every output too: a tool records connectors
        used[comp] |= {v.name for v in vs.values() if v.causality == "output" and v.type != "String"}

    root = etree.Element(_q("ssd:SystemStructureDescription"), nsmap=NS, version="1.0", name=name,
                         generationTool="ssmm harness.cosim.ssp",
                         generationDateAndTime=datetime.datetime.now(datetime.timezone.utc)
                         .replace(microsecond=0).isoformat().replace("+00:00", "Z"))
    ssd_system = etree.SubElement(root, _q("ssd:System"), name=name,
                                  description="SSMM co-simulation: scenario signals, drivetrain, arm PID, plant")
    elements = etree.SubElement(ssd_system, _q("ssd:Elements"))
    used_units = set()
    for comp in system.components:
        element = etree.SubElement(elements, _q("ssd:Component"), name=comp.name, type=FMU_MIME,
                                   source=f"resources/{comp.fmu}")
        connectors = etree.SubElement(element, _q("ssd:Connectors"))
        for v in variables[comp.name].values():
            if v.name not in used[comp.name]:
                continue
            connector = etree.SubElement(connectors, _q("ssd:Connector"), name=v.name, kind=v.causality)
            unit = {"unit": v.unit} if _ssp_type(v) == "Real" and v.unit in units else {}
            used_units.update(unit.values())
            etree.SubElement(connector, _q(f"ssc:{_ssp_type(v)}"), **unit)
        if comp.parameters:
            _parameter_binding(element, comp, variables[comp.name], units)
    connections = etree.SubElement(ssd_system, _q("ssd:Connections"))
    for c in system.connections:
        etree.SubElement(connections, _q("ssd:Connection"), startElement=c.source[0],
                         startConnector=c.source[1], endElement=c.target[0], endConnector=c.target[1])
    _units_element(root, "ssd", units, used_units)
    _default_experiment(root, start_time, stop_time, system.step)
    ssd = etree.tostring(root, xml_declaration=True, encoding="UTF-8", pretty_print=True)

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr(SSD_NAME, ssd)
        for fmu in dict.fromkeys(c.fmu for c in system.components):
            zf.write(fmu_dir / fmu, f"resources/{fmu}", compress_type=zipfile.ZIP_STORED)
    tmp.replace(path)
    validate_ssd(path)
    return path


def _parameter_binding(element, comp, variables, units):
    from lxml import etree

    values = etree.SubElement(etree.SubElement(etree.SubElement(
        element, _q("ssd:ParameterBindings")), _q("ssd:ParameterBinding")), _q("ssd:ParameterValues"))
    pset = etree.SubElement(values, _q("ssv:ParameterSet"), version="1.0", name=PARAMETER_SET)
    parameters = etree.SubElement(pset, _q("ssv:Parameters"))
    p_units = set()
    for pname, value in comp.parameters.items():
        v = variables.get(pname)
        if v is None or v.causality not in ("parameter", "input"):
            raise SspError(f"component {comp.name!r} has no parameter {pname!r}")
        tag, attrs = _parameter_value(v, value)
        if _ssp_type(v) == "Real" and v.unit in units:
            attrs["unit"] = v.unit
            p_units.add(v.unit)
        etree.SubElement(etree.SubElement(parameters, _q("ssv:Parameter"), name=pname), _q(tag), **attrs)
    _units_element(pset, "ssv", units, p_units)


def _default_experiment(root, start_time, stop_time, step):
    from lxml import etree

    attrs = {"startTime": _real(start_time)}
    if stop_time is not None:
        attrs["stopTime"] = _real(stop_time)
    annotations = etree.SubElement(etree.SubElement(root, _q("ssd:DefaultExperiment"), **attrs),
                                   _q("ssd:Annotations"))
    osp = etree.SubElement(annotations, _q("ssc:Annotation"), type=OSP_ANNOTATION_TYPE)
    etree.SubElement(etree.SubElement(osp, _q("osp:Algorithm")), _q("osp:FixedStepAlgorithm"),
                     baseStepSize=_real(step))
    ours = etree.SubElement(annotations, _q("ssc:Annotation"), type=ANNOTATION_TYPE)
    etree.SubElement(ours, "{urn:ssmm:harness}Experiment", communicationStep=_real(step))


# -- reading -----------------------------------------------------------------------------------
def _ssd_root(path):
    from lxml import etree

    try:
        with zipfile.ZipFile(path) as zf:
            return etree.fromstring(zf.read(SSD_NAME))
    except (OSError, KeyError, zipfile.BadZipFile, etree.XMLSyntaxError) as exc:
        raise SspError(f"{path}: not an SSP archive with a readable {SSD_NAME} ({exc})") from exc


def validate_ssd(path) -> None:
    """Validate ``SystemStructure.ssd`` of an archive with fmpy's SSP 1.0 XSDs (the SSD schema,
    and each inline ssv:ParameterSet against the parameter values schema, which the SSD schema
    skips). Raises an Exception listing the problems."""
    from fmpy.ssp.ssd import validate_tree

    root = _ssd_root(path)
    validate_tree(root, "SystemStructureDescription.xsd")
    for ps in root.iterfind(".//ssd:ParameterValues/ssv:ParameterSet", NS):
        validate_tree(ps, "SystemStructureParameterValues.xsd")


def default_experiment(path) -> dict:
    """``{"start": float, "stop": float or None, "step": float or None}`` of an archive: its
    ssd:DefaultExperiment and the step of our annotation (else libcosim's)."""
    root = _ssd_root(path)
    de = root.find("ssd:DefaultExperiment", NS)
    out = {"start": 0.0, "stop": None, "step": None}
    if de is not None:
        out["start"] = float(de.get("startTime", 0.0))
        out["stop"] = float(de.get("stopTime")) if de.get("stopTime") is not None else None
        for ann in de.iterfind("ssd:Annotations/ssc:Annotation", NS):
            ours = ann.find("{urn:ssmm:harness}Experiment")
            fixed = ann.find("osp:Algorithm/osp:FixedStepAlgorithm", NS)
            if ann.get("type") == ANNOTATION_TYPE and ours is not None:
                out["step"] = float(ours.get("communicationStep"))
            elif ann.get("type") == OSP_ANNOTATION_TYPE and fixed is not None and out["step"] is None:
                out["step"] = float(fixed.get("baseStepSize"))
    return out


_CONVERT = {"Real": float, "Integer": int, "Boolean": _parse_bool, "String": str}


def read_ssp(path, parameter_set=PARAMETER_SET):
    """The :class:`harness.cosim.system.System` of an archive written by :func:`export_ssp` (its
    components with the values of the named parameter set, its connections, its step) and
    its :func:`default_experiment`."""
    root = _ssd_root(path)
    experiment = default_experiment(path)
    if experiment["step"] is None:
        raise SspError(f"{path}: no communication step in ssd:DefaultExperiment's annotations")
    system = root.find("ssd:System", NS)
    components = []
    for element in system.iterfind("ssd:Elements/ssd:Component", NS):
        source = element.get("source", "")
        if not source.startswith("resources/"):
            raise SspError(f"{path}: component {element.get('name')!r} has source {source!r}, "
                           "expected an FMU under resources/")
        params = {}
        for pset in element.iterfind("ssd:ParameterBindings/ssd:ParameterBinding/ssd:ParameterValues/ssv:ParameterSet", NS):
            if pset.get("name") != parameter_set:
                continue
            for p in pset.iterfind("ssv:Parameters/ssv:Parameter", NS):
                value = p[0]
                params[p.get("name")] = _CONVERT[value.tag.split("}")[1]](value.get("value"))
        components.append(Component(element.get("name"), source[len("resources/"):], params))
    connections = tuple(Connection((c.get("startElement"), c.get("startConnector")),
                                   (c.get("endElement"), c.get("endConnector")))
                        for c in system.iterfind("ssd:Connections/ssd:Connection", NS))
    if any(None in c.source or None in c.target for c in connections):
        raise SspError(f"{path}: a connection starts or ends at the system boundary; only "
                       "self-contained archives (ssmm export-ssp) can be run")
    return System(tuple(components), connections, {}, experiment["step"]), experiment


def run_ssp(path, out_dir, stop_time=None, progress=False, parameter_set=PARAMETER_SET):
    """Run an SSP archive with :mod:`harness.cosim.master` (fmpy) into ``out_dir``.

    Parameters
    ----------
    path : str or path-like
        The archive (``.ssp``, e.g. of :func:`export_ssp`).
    out_dir : str or path-like
        The run's folder: results.csv, run.json.
    stop_time : float, optional
        The stop time (s; None: the archive's default experiment's).
    progress : bool, optional
        A progress bar on stderr (on a terminal only).
    parameter_set : str, optional
        The archive's parameter set to apply.

    Returns
    -------
    RunResult
        The master's: folder, results.csv path, wall time (s), real-time factor, steps.
    """
    from harness.cosim.master import run_system
    from harness.scenarios import Scenario

    import numpy as np

    system, experiment = read_ssp(path, parameter_set)
    stop = stop_time if stop_time is not None else experiment["stop"]
    if stop is None:
        raise SspError(f"{path}: no stop time in the archive; give stop_time")
    if experiment["start"] != 0.0:
        raise SspError(f"{path}: start time {experiment['start']} s; our master starts at 0")
    # the run's settings; the archive's components play every signal themselves
    zero = (np.zeros(1), np.zeros(1))
    scenario = Scenario(name=Path(path).stem, description=f"SSP archive {Path(path).name}",
                        duration=float(stop), step=system.step, record_interval=max(5e-3, system.step),
                        joystick={ch: zero for ch in ("accelerator", "linear", "turn")}, arm_reference=0.0,
                        load_mass=0.0, terrain_normal=(0.0, 0.0, 1.0), terrain_offset=0.0,
                        terrain_planes=None, plant={}, pid={}, drivetrain={}, source=Path(path))
    with tempfile.TemporaryDirectory(prefix="ssmm_ssp_") as tmp:
        with zipfile.ZipFile(path) as zf:
            for comp in system.components:
                with zf.open(f"resources/{comp.fmu}") as src, open(Path(tmp) / comp.fmu, "wb") as dst:
                    shutil.copyfileobj(src, dst)
        return run_system(system, scenario, tmp, out_dir, progress=progress)
