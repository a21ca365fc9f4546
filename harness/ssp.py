"""Export the co-simulated system as an SSP 1.0 archive and run it with ``fmpy.ssp``.

:func:`export_ssp` writes a standard SSP 1.0 archive (a zip): ``SystemStructure.ssd`` at the
root and the FMUs under ``resources/``. The SSD holds one ``ssd:System`` with

* ``ssd:Connectors`` for the system inputs (kind ``input``, ``ssc:Real`` with their unit);
* ``ssd:Elements``: one ``ssd:Component`` per component (``source="resources/<fmu>"``,
  ``type="application/x-fmu-sharedlibrary"``) with its connectors, named exactly like the FMU
  variables (fmpy sets and gets connector values by variable name): every input and output
  used by a connection or a system input and, unless ``all_outputs=False``, every other output
  too (unconnected outputs are allowed by SSP; fmpy records connectors only, so without them
  the result of a run would lack e.g. the base position);
* ``ssd:ParameterBindings``: one binding per component with an inline ``ssv:ParameterSet``
  (its parameters, typed Real/Integer/Boolean/String as in the FMU's modelDescription, with
  their units);
* ``ssd:Connections``: system input -> component input, component output -> component input.

and, at the root, ``ssd:Units`` (the FMUs' unit definitions used by connectors; units without
a base unit, e.g. ``N/m1.5``, are left out and not referenced) and ``ssd:DefaultExperiment``
(start time, stop time when given; SSP 1.0 has no field for the communication step, so it is
kept in an ``ssc:Annotation`` of type :data:`ANNOTATION_TYPE`).

fmpy's SSP support (fmpy 0.3.x, ``fmpy.ssp``) and what :func:`run_ssp` does about it
--------------------------------------------------------------------------------------

* ``read_ssd`` validates against the SSP 1.0 XSD shipped with fmpy (``validate=True``, the
  default, also inside ``simulate_ssp``). That schema accepts anything (``xs:any lax``) inside
  ``ssd:ParameterValues``, so :func:`validate_ssd` additionally validates each inline
  ``ssv:ParameterSet`` against ``SystemStructureParameterValues.xsd``.
* ``read_ssd`` parses inline ParameterBindings, but ``simulate_ssp`` ignores them: it only
  applies its ``parameter_set`` argument (a ``ParameterSet`` whose parameter names are
  ``<component>.<variable>``). :func:`run_ssp` therefore reads the bindings from the archive
  (:func:`ssp_parameter_set`) and passes them as ``parameter_set``, with typed values (fmpy's
  ``set_value`` treats any non-zero value, hence the string ``"false"``, as Boolean true).
  fmpy sets them after ``setupExperiment``, before ``enterInitializationMode`` (our master sets
  them in initialisation mode; same result for these FMUs).
* ``set_value`` has no String support (``Unsupported type: String``): a ``terrain_file`` or
  ``parameter_file`` could not be set. ``set_parameters`` matches ``name.startswith(component)``
  (``arm`` would also take ``arm2.x``).
* All connectors start at 0.0 and a system input reaches its components one step late: in each
  step fmpy sets the system connectors from ``input`` at t, steps the components with the
  values propagated at the end of the previous step, then propagates. So at t = 0 every
  component input is 0.0 (this FMU plant refuses the terrain normal (0, 0, 0): the first step
  fails) and at t > 0 the components see the system inputs of t - step.
* Each result row is labelled with the time at the start of the step but holds the values at
  its end; the loop runs ``while time < stop_time`` with ``time += step_size`` (floating
  accumulation may add one step); no ``try/finally``: an error leaves FMU instances and
  extracted folders behind.

:func:`run_ssp` runs ``fmpy.ssp.simulate_ssp`` itself in one of two ``mode`` s:

``"fmpy"``
    plain ``simulate_ssp`` (only ``parameter_set`` and ``input`` passed), its array returned as
    it is. For this system the first plant step fails (terrain normal (0, 0, 0)).
``"outputs"`` (default)
    with scoped replacements (restored afterwards; not thread safe) of three module functions
    of ``fmpy.ssp.simulation``: ``set_value`` (adds String, reads Boolean literals),
    ``set_parameters`` (exact ``component.`` prefix) and ``do_step``, which before the first
    step initialises every connector: system input connectors to the inputs at the start time,
    component inputs along the connections, component outputs read from the initialised FMUs
    (the consistent initial values :mod:`harness.master` also starts from).

    The inputs are fed one step ahead (``input[name](t) = scenario.inputs_at(t + step)[name]``)
    so that every component sees the inputs of t when stepping from t, the stop time is nudged
    to give exactly ``round((stop - start) / step)`` steps, the time column is shifted by one
    step to the instant the values hold at, and the initial row (t = start) is prepended. The
    scheme is then the Jacobi scheme of :mod:`harness.master` (one residual difference: a
    direct-feedthrough output is read by fmpy right after its component's step, by our master
    after the next system inputs are set; the same here, where the PID reference is constant).
"""
from __future__ import annotations

import contextlib
import datetime
import zipfile
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from .system import System

NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
}
#: type of the ssc:Annotation that keeps the communication step (SSP 1.0 has no field for it)
ANNOTATION_TYPE = "org.ssmm.harness.experiment"
FMU_MIME = "application/x-fmu-sharedlibrary"
SSD_NAME = "SystemStructure.ssd"


class SspError(RuntimeError):
    """The system cannot be exported, or the archive cannot be read or run."""


# -- export ------------------------------------------------------------------------------------
def _attr(**attrs) -> str:
    return "".join(f" {k.replace('_', '-')}={quoteattr(str(v))}" for k, v in attrs.items() if v is not None)


def _real(value) -> str:
    return repr(float(value))


def _units_xml(units: dict, names, prefix: str, indent: str) -> list[str]:
    """``<prefix:Units>`` for the unit names that have a definition (name -> base unit dict)."""
    names = sorted({n for n in names if n in units})
    if not names:
        return []
    lines = [f"{indent}<{prefix}:Units>"]
    for name in names:
        u = units[name]
        base = {k: int(v) for k, v in u.items() if k not in ("factor", "offset") and v != 0}
        if u["factor"] != 1.0:
            base["factor"] = _real(u["factor"])
        if u["offset"] != 0.0:
            base["offset"] = _real(u["offset"])
        lines += [f"{indent}  <ssc:Unit{_attr(name=name)}><ssc:BaseUnit{_attr(**base)}/></ssc:Unit>"]
    lines.append(f"{indent}</{prefix}:Units>")
    return lines


def _unit_definitions(md) -> dict:
    """name -> BaseUnit attributes of the units of a modelDescription that have a base unit."""
    out = {}
    for u in md.unitDefinitions:
        b = u.baseUnit
        if b is None:
            continue
        out[u.name] = {k: getattr(b, k) for k in ("kg", "m", "s", "A", "K", "mol", "cd", "rad")}
        out[u.name].update(factor=float(b.factor), offset=float(b.offset))
    return out


def _parameter_value_xml(var, value) -> str:
    if var.type == "Real":
        return f"<ssv:Real{_attr(value=_real(value), unit=var.unit)}/>"
    if var.type in ("Integer", "Enumeration"):
        if isinstance(value, float) and not value.is_integer():
            raise SspError(f"parameter {var.name!r} is an Integer, got {value!r}")
        return f"<ssv:Integer{_attr(value=int(value))}/>"
    if var.type == "Boolean":
        if isinstance(value, str):
            value = _parse_bool(value)
        return f"<ssv:Boolean{_attr(value='true' if value else 'false')}/>"
    if var.type == "String":
        return f"<ssv:String{_attr(value=str(value))}/>"
    raise SspError(f"parameter {var.name!r} has the unsupported type {var.type}")


def export_ssp(system: System, fmu_dir, path, stop_time=None, start_time=0.0, name="ssmm",
               all_outputs=True, extra_resources=None, validate=True) -> Path:
    """Write ``system`` as an SSP 1.0 archive at ``path`` (FMUs copied from ``fmu_dir``).

    stop_time: ssd:DefaultExperiment stopTime (omitted when None). all_outputs: also expose
    every unconnected output as a connector (see the module docstring). extra_resources:
    files copied into ``resources/`` as well (e.g. a terrain file, for reference). validate:
    check the SSD with :func:`validate_ssd` (fmpy's XSD) after writing. Returns ``path``.
    """
    from fmpy import read_model_description

    fmu_dir, path = Path(fmu_dir), Path(path)
    mds, units = {}, {}
    for comp in system.components:
        fmu = fmu_dir / comp.fmu
        if not fmu.exists():
            raise SspError(f"{fmu} does not exist: build the FMUs first (python -m harness.build)")
        mds[comp.name] = md = read_model_description(str(fmu), validate=False)
        units.update(_unit_definitions(md))
    variables = {c: {v.name: v for v in md.modelVariables} for c, md in mds.items()}

    def var(comp, name, causality):
        if comp not in variables:
            raise SspError(f"no component {comp!r} in the system")
        v = variables[comp].get(name)
        if v is None or v.causality != causality:
            raise SspError(f"component {comp!r} has no {causality} {name!r}")
        return v

    # connectors of each component, in FMU order; connections
    used = {c.name: set() for c in system.components}
    connections = []  # (startElement or None, startConnector, endElement, endConnector)
    for sys_name, (_, targets) in system.inputs.items():
        for comp, variable in targets:
            var(comp, variable, "input")
            used[comp].add(variable)
            connections.append((None, sys_name, comp, variable))
    for c in system.connections:
        var(*c.source, "output")
        var(*c.target, "input")
        used[c.source[0]].add(c.source[1])
        used[c.target[0]].add(c.target[1])
        connections.append((*c.source, *c.target))
    fed = {}
    for _, _, comp, variable in connections:
        if (comp, variable) in fed:
            raise SspError(f"input {comp}.{variable} is fed twice")
        fed[comp, variable] = True
    for comp, md in mds.items():
        for v in md.modelVariables:
            if v.causality == "input" and v.name not in used[comp]:
                # fmpy's get_connections cannot handle an unconnected input connector, and the
                # FMU would then run on its start value: not exported as a connector
                continue
            if v.causality == "output" and all_outputs and v.type in ("Real", "Integer", "Boolean"):
                used[comp].add(v.name)

    ns_decl = "".join(f' xmlns:{p}="{u}"' for p, u in NS.items())
    now = datetime.datetime.now(datetime.timezone.utc).replace(microsecond=0).isoformat().replace("+00:00", "Z")
    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             f'<ssd:SystemStructureDescription{ns_decl}{_attr(version="1.0", name=name, generationTool="ssmm harness.ssp", generationDateAndTime=now)}>',
             f"  <ssd:System{_attr(name=name, description='SSMM co-simulation: drivetrain, arm PID, plant')}>"]
    used_units = set()
    if system.inputs:
        lines.append("    <ssd:Connectors>")
        for sys_name, (unit, _) in system.inputs.items():
            unit = unit if unit in units else None
            used_units.add(unit)
            lines.append(f'      <ssd:Connector{_attr(name=sys_name, kind="input")}><ssc:Real{_attr(unit=unit)}/></ssd:Connector>')
        lines.append("    </ssd:Connectors>")
    lines.append("    <ssd:Elements>")
    for comp in system.components:
        md = mds[comp.name]
        lines.append(f"      <ssd:Component{_attr(name=comp.name, type=FMU_MIME, source='resources/' + comp.fmu)}>")
        conns = [v for v in md.modelVariables if v.name in used[comp.name] and v.causality in ("input", "output")]
        if conns:
            lines.append("        <ssd:Connectors>")
            for v in conns:
                if v.type == "Real":
                    unit = v.unit if v.unit in units else None
                    used_units.add(unit)
                    typ = f"<ssc:Real{_attr(unit=unit)}/>"
                elif v.type in ("Integer", "Boolean", "String"):
                    typ = f"<ssc:{v.type}/>"
                else:
                    raise SspError(f"{comp.name}.{v.name}: connector type {v.type} not supported")
                lines.append(f"          <ssd:Connector{_attr(name=v.name, kind=v.causality)}>{typ}</ssd:Connector>")
            lines.append("        </ssd:Connectors>")
        if comp.parameters:
            lines += ["        <ssd:ParameterBindings>", "          <ssd:ParameterBinding>",
                      "            <ssd:ParameterValues>",
                      f'              <ssv:ParameterSet{_attr(version="1.0", name=comp.name)}>',
                      "                <ssv:Parameters>"]
            p_units = set()
            for pname, value in comp.parameters.items():
                v = variables[comp.name].get(pname)
                if v is None or v.causality == "output":
                    raise SspError(f"component {comp.name!r} has no parameter {pname!r}")
                if v.type == "Real" and v.unit is not None:
                    p_units.add(v.unit)
                item = _parameter_value_xml(v, value)
                if v.type == "Real" and v.unit not in units:  # a unit without base unit: not referenced
                    item = f"<ssv:Real{_attr(value=_real(value))}/>"
                lines.append(f"                  <ssv:Parameter{_attr(name=pname)}>{item}</ssv:Parameter>")
            lines.append("                </ssv:Parameters>")
            lines += _units_xml(units, p_units, "ssv", "                ")
            lines += ["              </ssv:ParameterSet>", "            </ssd:ParameterValues>",
                      "          </ssd:ParameterBinding>", "        </ssd:ParameterBindings>"]
        lines.append("      </ssd:Component>")
    lines.append("    </ssd:Elements>")
    if connections:
        lines.append("    <ssd:Connections>")
        for se, sc, ee, ec in connections:
            lines.append(f"      <ssd:Connection{_attr(startElement=se, startConnector=sc, endElement=ee, endConnector=ec)}/>")
        lines.append("    </ssd:Connections>")
    lines.append("  </ssd:System>")
    lines += _units_xml(units, used_units, "ssd", "  ")
    lines += [f"  <ssd:DefaultExperiment{_attr(startTime=_real(start_time), stopTime=None if stop_time is None else _real(stop_time))}>",
              "    <ssd:Annotations>",
              f"      <ssc:Annotation{_attr(type=ANNOTATION_TYPE)}>",
              f'        <ssmm:Experiment xmlns:ssmm="urn:ssmm:harness"{_attr(communicationStep=_real(system.step))}/>',
              "      </ssc:Annotation>",
              "    </ssd:Annotations>",
              "  </ssd:DefaultExperiment>",
              "</ssd:SystemStructureDescription>", ""]
    ssd = "\n".join(lines)

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr(SSD_NAME, ssd)
        for fmu in dict.fromkeys(c.fmu for c in system.components):
            zf.write(fmu_dir / fmu, f"resources/{fmu}", compress_type=zipfile.ZIP_STORED)
        for extra in extra_resources or ():
            zf.write(extra, f"resources/{Path(extra).name}")
    tmp.replace(path)
    if validate:
        validate_ssd(path)
    return path


def export_scenario_ssp(scenario, fmu_dir, out_path, contact_points=None, **kwargs) -> Path:
    """Export the system of ``scenario`` (:func:`harness.experiment.system_for`) as an SSP
    archive at ``out_path``, with the scenario's duration as the default stop time.

    Limitation: a scenario with terrain planes makes ``system_for`` write ``terrain.toml`` next
    to ``out_path``, and the plant parameter ``terrain_file`` holds that file's *absolute* path
    (the FMU takes a file path, not an archive resource): the archive runs only where that file
    exists. A copy is stored in the archive as ``resources/terrain.toml`` for reference.
    """
    from .experiment import system_for

    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    system = system_for(scenario, out_path.parent.resolve(), contact_points)
    extra = [system.component("plant").parameters["terrain_file"]] if scenario.terrain_planes else None
    return export_ssp(system, fmu_dir, out_path, stop_time=scenario.duration, extra_resources=extra, **kwargs)


# -- reading ---------------------------------------------------------------------------------
def _ssd_root(path):
    from lxml import etree

    with zipfile.ZipFile(path) as zf:
        return etree.fromstring(zf.read(SSD_NAME))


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
    """``{"start": float, "stop": float or None, "step": float or None}`` from the archive's
    ssd:DefaultExperiment (fmpy's read_ssd does not parse it) and our step annotation."""
    root = _ssd_root(path)
    de = root.find("ssd:DefaultExperiment", NS)
    out = {"start": 0.0, "stop": None, "step": None}
    if de is not None:
        out["start"] = float(de.get("startTime", 0.0))
        out["stop"] = float(de.get("stopTime")) if de.get("stopTime") is not None else None
        for ann in de.iterfind("ssd:Annotations/ssc:Annotation", NS):
            if ann.get("type") == ANNOTATION_TYPE and len(ann) and ann[0].get("communicationStep"):
                out["step"] = float(ann[0].get("communicationStep"))
    return out


def _parse_bool(text) -> bool:
    if isinstance(text, (bool, np.bool_)):
        return bool(text)
    t = str(text).strip().lower()
    if t in ("true", "1"):
        return True
    if t in ("false", "0"):
        return False
    raise SspError(f"not a Boolean: {text!r}")


_CONVERT = {"Real": float, "Integer": int, "Enumeration": int, "Boolean": _parse_bool, "String": str}


def ssp_parameter_set(path, ssd=None):
    """One ``fmpy.ssp.ssd.ParameterSet`` with the inline parameter bindings of every component
    (names ``<component>.<prefix><variable>``, values converted to their Python type): what
    ``fmpy.ssp.simulate_ssp(parameter_set=...)`` expects."""
    from fmpy.ssp.ssd import Parameter, ParameterSet, find_components, read_ssd

    ssd = ssd or read_ssd(str(path), validate=False)
    out = ParameterSet(name="bindings")
    for comp in find_components(ssd.system):
        prefix = comp.name
        parent = getattr(comp, "parent", None)
        while parent is not None and getattr(parent, "parent", None) is not None:
            prefix = f"{parent.name}.{prefix}"
            parent = parent.parent
        for binding in comp.parameterBindings:
            if binding.parameterMapping:
                raise SspError(f"{comp.name}: parameter mappings are not supported")
            for pset in binding.parameterValues:
                for p in pset.parameters:
                    if p.type not in _CONVERT:
                        raise SspError(f"{comp.name}.{p.name}: parameter type {p.type} not supported")
                    out.parameters.append(Parameter(name=f"{prefix}.{binding.prefix or ''}{p.name}",
                                                    type=p.type, value=_CONVERT[p.type](p.value), unit=p.unit))
    return out


# -- running ---------------------------------------------------------------------------------
@contextlib.contextmanager
def _fmpy_fixes(initial_inputs, record):
    """Scoped replacements of fmpy.ssp.simulation's set_value, set_parameters and do_step (see
    the module docstring); ``record["initial"]`` receives the connector values at the start."""
    from fmpy.ssp import simulation as sim
    from fmpy.ssp.ssd import Component, System as SsdSystem, find_connectors, get_connections

    saved = {n: getattr(sim, n) for n in ("set_value", "set_parameters", "do_step")}
    state = {"initialised": False}

    def set_value(component, name, value):
        variable = component.variables[name]
        vr = [variable.valueReference]
        if variable.type == "String":
            component.fmu.setString(vr, [str(value)])  # fmpy encodes
        elif variable.type == "Boolean":
            component.fmu.setBoolean(vr, [_parse_bool(value) if isinstance(value, str) else bool(value)])
        else:
            saved["set_value"](component, name, value)

    def set_parameters(component, parameter_set):
        path, parent = component.name, component.parent
        while parent.parent is not None:
            path, parent = f"{parent.name}.{path}", parent.parent
        for p in parameter_set.parameters:
            if p.name.startswith(path + "."):
                set_value(component, p.name[len(path) + 1:], p.value)

    def initialise(root):
        connections = []
        pairs = get_connections(root)
        reverse = {b: a for a, b in pairs}
        for a, b in pairs:
            while isinstance(a.parent, SsdSystem) and a.parent.parent is not None:
                a = reverse[a]  # as simulate_ssp: trace back through sub-system connectors
            connections.append((a, b))
        for a, b in connections:  # the system inputs first ...
            if a.parent is root and a.name in initial_inputs:
                b.value = a.value = initial_inputs[a.name]
        for a, b in connections:  # ... then the initial outputs
            if isinstance(a.parent, Component):
                b.value = a.value = sim.get_value(a.parent, a.name)
        row = []
        for c in find_connectors(root):
            if c.kind == "output" and isinstance(c.parent, Component):
                row.append(sim.get_value(c.parent, c.name))  # connector values left as propagated
            else:
                row.append(c.value)
        record["initial"] = row

    def do_step(component, time, step_size):
        if not state["initialised"]:
            root = component
            while root.parent is not None:
                root = root.parent
            initialise(root)
            state["initialised"] = True
        saved["do_step"](component, time, step_size)

    sim.set_value, sim.set_parameters, sim.do_step = set_value, set_parameters, do_step
    try:
        yield
    finally:
        for n, f in saved.items():
            setattr(sim, n, f)


#: run_ssp modes: how the connectors start (see the module docstring)
MODES = ("outputs", "fmpy")


def run_ssp(path, scenario, step=None, stop_time=None, start_time=None, mode="outputs") -> np.ndarray:
    """Run an SSP archive with ``fmpy.ssp.simulate_ssp``, the system inputs taken from
    ``scenario.inputs_at(t)``; returns the structured array of ``simulate_ssp`` (``"time"``
    and one field per connector, named by connector path: ``<system input>`` for the system
    connectors, ``<component>.<variable>`` for the component connectors).

    step: communication step (default: the archive's annotation, else ``scenario.step``).
    stop_time / start_time: default the archive's ssd:DefaultExperiment, else
    ``scenario.duration`` / 0. Parameters: the archive's inline ParameterBindings, passed as
    ``parameter_set`` (fmpy ignores the bindings itself). mode: one of :data:`MODES` (see the
    module docstring); with "outputs" the rows are at t = start, start + step, ...,
    stop, with "fmpy" they are fmpy's (labelled with the start of each step).
    """
    from fmpy.ssp.simulation import simulate_ssp
    from fmpy.ssp.ssd import read_ssd

    path = str(path)
    exp = default_experiment(path)
    step = float(step or exp["step"] or scenario.step)
    start = float(exp["start"] if start_time is None else start_time)
    stop = float(stop_time if stop_time is not None else exp["stop"] if exp["stop"] is not None else scenario.duration)
    ssd = read_ssd(path)  # validates against the SSD schema
    names = [c.name for c in ssd.system.connectors if c.kind == "input"]
    unknown = [n for n in names if n not in scenario.inputs_at(start)]
    if unknown:
        raise SspError(f"the scenario provides no value for the system inputs {unknown}")
    parameters = ssp_parameter_set(path, ssd)

    if mode not in MODES:
        raise SspError(f"mode must be one of {MODES}, got {mode!r}")
    if mode == "fmpy":
        inputs = {n: (lambda t, n=n: scenario.inputs_at(t)[n]) for n in names}
        return simulate_ssp(path, start_time=start, stop_time=stop, step_size=step,
                            parameter_set=parameters, input=inputs)

    n_steps = int(round((stop - start) / step))
    if n_steps < 1:
        raise SspError(f"nothing to run: start {start} s, stop {stop} s, step {step} s")
    # one step ahead: fmpy propagates system inputs after the step (see the module docstring)
    # (on the exact grid start + k step: fmpy accumulates its time as time += step_size)
    def ahead(t, n):
        return scenario.inputs_at(start + (round((t - start) / step) + 1) * step)[n]
    inputs = {n: (lambda t, n=n: ahead(t, n)) for n in names}
    record = {}
    with _fmpy_fixes(scenario.inputs_at(start), record):
        result = simulate_ssp(path, start_time=start, stop_time=start + (n_steps - 0.5) * step,
                              step_size=step, parameter_set=parameters, input=inputs)
    if len(result) != n_steps:
        raise SspError(f"fmpy ran {len(result)} steps, expected {n_steps}")
    result["time"] = start + step * np.arange(1, n_steps + 1)
    first = np.zeros(1, dtype=result.dtype)
    first["time"] = start
    for name, value in zip(result.dtype.names[1:], record["initial"]):
        first[name] = value
    # record["initial"] follows find_connectors(ssd.system), the column order of simulate_ssp
    return np.concatenate([first, result])


def connector_key(component, variable=None) -> str:
    """The field of :func:`run_ssp`'s array for a component variable (``connector_key("plant",
    "base.position.x")``) or a system input (``connector_key("joystick.linear")``)."""
    return component if variable is None else f"{component}.{variable}"
